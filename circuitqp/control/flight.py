"""One Fig. 5 flight with a chosen loop rate and QP backend, as ``circuitqp mav`` flies it.

    from circuitqp.control.flight import fly, fly_with_comparison
    res = fly(1000.0, "analog-model", duration=4.0)          # SimResult; res.summary has the figures
"""
from __future__ import annotations

import math
import os
import time

from circuitqp.errors import InputError

#: The comparison flights of ``--compare``: (rate Hz, backend).
COMPARE = ((100.0, "digital"), (1000.0, "analog-model"))
#: Backends that take ``--rounds`` K > 0.
ROUND_BACKENDS = ("analog-model", "analog-circuit")
#: Board designs a board flight can name (``fly_board(config=NAME)``, ``tools/bench_mav.py --board NAME``):
#: "default" = ``BoardConfig()`` (whatever the board model's default is), "previous" = ``BoardConfig.previous()``
#: (``realize.PREVIOUS_REFERENCE``: OPA2365, 1 nF across R2), "reference" = ``BoardConfig.reference()``
#: (``realize.REFERENCE``: ADA4807, C_Z auto across each set resistor).
BOARD_PRESETS = ("default", "previous", "reference")


def board_config(config=None) -> tuple:
    """(name, ``circuitqp.board.model.BoardConfig``) of a board design: None or "default" -> ``BoardConfig()``,
    "previous" / "reference" -> that preset, a BoardConfig passes through (name "custom", or the preset's name
    when it equals one). Unknown names raise InputError listing :data:`BOARD_PRESETS`."""
    from circuitqp.board.model import BoardConfig
    if config is None or isinstance(config, str):
        name = "default" if config is None else config
        makers = {"default": BoardConfig, "previous": BoardConfig.previous, "reference": BoardConfig.reference}
        if name not in makers:
            raise InputError(f"--board {config!r}: use one of {', '.join(BOARD_PRESETS)}")
        return name, makers[name]()
    if not isinstance(config, BoardConfig):
        raise InputError(f"board config {type(config).__name__}: need a BoardConfig or one of "
                         f"{', '.join(BOARD_PRESETS)}")
    for name in ("previous", "reference"):
        if config == board_config(name)[1]:
            return name, config
    return "custom", config


class _RoundStats:
    """Passes solves to a RefinedBackend and counts its rounds (accepted / rejected, scale factors)."""

    def __init__(self, be):
        self.be, self.name, self.latency_s = be, be.name, be.latency_s
        self.steps = self.accepted = self.rejected = 0
        self.sigmas = []
        self.reasons = {}

    def solve(self, qp):
        r = self.be.solve(qp)
        self.steps += 1
        for e in r.info.get("rounds", ()):
            if e["accepted"]:
                self.accepted += 1
                self.sigmas.append(e["sigma"])
            else:
                self.rejected += 1
                self.reasons[e.get("rejected", "?")] = self.reasons.get(e.get("rejected", "?"), 0) + 1
        return r

    def describe(self) -> dict:
        return self.be.describe()

    def summary(self) -> dict:
        import numpy as np
        sg = np.asarray(self.sigmas, float)
        return {"extra_rounds": self.be.rounds, "steps": self.steps, "rounds_accepted": self.accepted,
                "rounds_rejected": self.rejected, "rejected_why": self.reasons,
                "sigma_median": float(np.median(sg)) if sg.size else None,
                "sigma_min": float(sg.min()) if sg.size else None}


def fly(rate: float, backend: str, duration: float | None = None, seed: int = 0, sigma_pct: float = 1.0,
        bias_pct: float = 0.0, budget_ms: float | None = None, error_model: str | None = None, rounds: int = 0):
    """Fly the Fig. 5 scenario at ``rate`` Hz with QP ``backend`` (digital, analog-model, analog-ideal,
    analog-circuit) for ``duration`` s (default the scenario's 10 s). analog-model: Gaussian error ``sigma_pct``
    and bias ``bias_pct`` (% of each output's range) seeded by ``seed``, or drawn from a fitted ``error_model``
    file. ``budget_ms`` overrides the timing model's computation budget (ms). ``rounds`` K >= 0: extra
    refinement rounds per step (:mod:`circuitqp.control.rounds`; analog-model and analog-circuit only), charged
    to the timing budget (K x (DAC + settling + ADC + residual arithmetic)); 0 = the backend alone. Returns the
    SimResult with ``summary["budget_breakdown_s"]``, ``["backend"]``, ``["seed"]`` (and ``["rounds"]`` for
    K > 0). Raises InputError naming the option."""
    from circuitqp.control.backends import BACKENDS, make_backend
    from circuitqp.control.crazyflie import accel_bounds
    from circuitqp.control.scenario import fig5_scenario, simulate
    from circuitqp.control.rounds import check_rounds
    from circuitqp.control.timing import TimingModel, format_budget
    rounds = check_rounds(rounds)
    if rounds and backend not in ROUND_BACKENDS:
        raise InputError(f"--rounds applies to --backend {' or '.join(ROUND_BACKENDS)}, not {backend!r}")
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"--rate {rate!r}: must be > 0 Hz")
    if backend not in BACKENDS:
        raise InputError(f"--backend {backend!r}: unknown; use one of {', '.join(BACKENDS)}")
    if duration is not None and not (duration > 0 and duration < 1e5):
        raise InputError(f"--duration {duration!r}: must be a positive number of seconds")
    sc = fig5_scenario(duration=duration or 10.0)
    bnd = accel_bounds(sc.params)
    if error_model is not None:
        if backend != "analog-model":
            raise InputError(f"--error-model applies to --backend analog-model, not {backend!r}")
        if not os.path.isfile(error_model):
            raise InputError(f"--error-model {error_model!r}: no such file")
        from circuitqp.control.backends import AnalogModelBackend
        be = AnalogModelBackend.from_error_model(error_model, seed=seed)
    else:
        be = make_backend(backend, ranges=bnd.mu_max - bnd.mu_min, sigma_pct=sigma_pct, bias_pct=bias_pct,
                          seed=seed, n_obstacles=sc.obstacles.shape[0])
    if error_model is not None and float(getattr(be, "latency_s", 0.0) or 0.0) > 0:
        # the fitted model's latency IS the simulated settling (p95 of the report's dynamic samples): it replaces
        # the timing model's calibrated settle term instead of adding to it (settling counted once); a model
        # without one (report run with --settling-samples 0) keeps the calibrated term
        tm = TimingModel(n_obstacles=sc.obstacles.shape[0], settle_s=float(be.latency_s), refine_rounds=rounds)
    else:
        tm = TimingModel(n_obstacles=sc.obstacles.shape[0],
                         extra_latency_s=getattr(be, "latency_s", 0.0) if backend != "digital" else 0.0,
                         refine_rounds=rounds)
    if budget_ms is not None:
        if not (budget_ms >= 0 and math.isfinite(budget_ms)):
            raise InputError(f"--budget-ms {budget_ms!r}: must be >= 0")
        b = {"override": budget_ms * 1e-3, "total": budget_ms * 1e-3}
        if b["total"] > 1.0 / rate:
            raise InputError(f"--rate {rate:g} Hz: period {1e3 / rate:.3f} ms is shorter than the budget "
                             f"{format_budget(b)}")
    else:
        b = tm.check_rate(rate, backend)
    if rounds:
        from circuitqp.control.rounds import RefinedBackend
        be = RefinedBackend(be, rounds)
        stats = _RoundStats(be)
        res = simulate(sc, rate, stats, b["total"])
        res.summary["rounds"] = stats.summary()
    else:
        res = simulate(sc, rate, be, b["total"])
    res.summary["budget_breakdown_s"] = b
    res.summary["backend"] = be.describe()
    res.summary["seed"] = seed
    return res


def fly_with_comparison(rate: float, backend: str, compare: bool = False, **kw):
    """(result, [(comparison result, label), ...]): the flight of :func:`fly` and, with ``compare``, the
    :data:`COMPARE` flights (same duration, seed and error level) it is not already one of.
    ``res.summary["total_wall_time_s"]`` covers all of them."""
    t0 = time.perf_counter()
    res = fly(rate, backend, **kw)
    others = []
    if compare:
        kw2 = {k: v for k, v in kw.items() if k not in ("budget_ms", "error_model", "rounds")}
        for r2, bk in COMPARE:
            if (r2, bk) != (float(rate), backend):
                others.append((fly(r2, bk, **kw2), f"{r2:g} Hz {bk}"))
    res.summary["total_wall_time_s"] = time.perf_counter() - t0
    return res, others
