"""Section V / Fig. 6 reproduction: the input-saturation-only safety filter flown through position steps, with the
analog solver (the fixed synthesized circuit + the physical crosstalk model of :mod:`circuitqp.analysis.crosstalk`)
in the loop and the digital solution (casadi ``conic`` / daqp, ``circuitqp.control.backends.DigitalBackend``)
computed on the same QP at every step, as the paper compares its tethered measurement with the real-time digital
QP solution.

Loop (as :func:`circuitqp.control.scenario.simulate`, without obstacles): at t_k = k / rate the digital side reads
the state, forms mu_d = LQR (eq. 17) towards the step reference (v_ref = a_ref = 0), the QP box
mu_min - mu_d <= mu_qp <= mu_max - mu_d (eq. 6 with the CLF/CBF rows disconnected, Section V), the DAC sets the
six row sources, the ADC samples the readout at t_k + sample_delay (+ jitter) — at a PWM phase of the motor
aggressors — and mu = clip(mu_d + mu_qp, mu_min, mu_max) takes effect after the computation budget on the
1 kHz attitude loop (quaternion attitude control, motor mixing, RK4 plant, ``circuitqp.control.dynamics``). The
motor PWM duties that drive the aggressors come from the plant's motor thrusts at t_k.

Refinement rounds (``Fig6Config.rounds`` K, :class:`circuitqp.control.rounds.RefinedBackend`): the crosstalk model
is a closed-form evaluator, not a backend, so the rounds are applied at that level: the evaluator is wrapped as a
backend (:class:`CrosstalkBackend`) whose k-th solve of a step is the same fixed circuit with the k-th box as its
DAC values, sampled at t_k + k * round_s + sample_delay + its own jitter (each round is one more DAC update,
settling window and ADC read; the PWM phase moves on), and RefinedBackend forms the residual box problems exactly
as for any backend. The budget is 0.6 ms + K x round_s (:func:`round_time_s`) and the loop runs at the largest
standard rate whose period holds it (:func:`rate_for_rounds`).

Error: e_k = mu_qp,analog - mu_qp,digital (3,) [m/s^2]; RMS over all steps and axes, and as a percentage of the
solver output range (the full-scale span 2 * full_scale of each mu_qp channel, 10 m/s^2 by default; the paper's
0.4-0.5 m/s^2 = 4-5 % implies a ~10 m/s^2 range).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from circuitqp.analysis import crosstalk as xt
from circuitqp.errors import InputError, SimulationError

#: Position steps (t [s], x, y, z [m]): hover at 0.5 m, then x, y, z steps and back, each big enough that
#: the LQR command (K_p = sqrt(40) = 6.3 1/s^2) leaves the acceleration box, so the filter intervenes.
FIG6_STEPS = ((0.0, 0.0, 0.0, 0.5), (1.0, 1.5, 0.0, 0.5), (3.0, 1.5, 1.5, 0.5), (5.0, 1.5, 1.5, 1.8),
              (7.0, 0.0, 0.0, 1.8), (9.0, 0.0, 0.0, 0.5))


@dataclass
class Fig6Config:
    """Flight settings: steps ((t, x, y, z), ...) [s, m]; duration [s]; rate_hz position loop [Hz];
    attitude_hz [Hz]; budget_s computation delay [s] (Table I hybrid: 0.6 ms); full_scale [m/s^2] of mu_qp;
    seed of the ADC trigger jitter."""

    steps: tuple = FIG6_STEPS
    duration: float = 12.0
    rate_hz: float = 1000.0
    attitude_hz: float = 1000.0
    budget_s: float = 0.6e-3
    full_scale: float = 5.0
    seed: int = 0
    H_qp: tuple = (1.0, 1.0, 1.0)
    rounds: int = 0
    error_pct: float = 4.5

    def validate(self) -> "Fig6Config":
        """Raise InputError for bad numbers; return self. ``rounds``: extra refinement rounds per step (int >= 0);
        ``error_pct``: the rounds' prior one-shot error, % of the output range (default 4.5 = the prototype's
        calibrated RMS error)."""
        from circuitqp.control.rounds import check_rounds
        check_rounds(self.rounds, "fig6 rounds")
        if not (math.isfinite(self.error_pct) and 0 < self.error_pct <= 100):
            raise InputError(f"fig6 error_pct = {self.error_pct!r}: must be in (0, 100] %")
        st = np.asarray(self.steps, float)
        if st.ndim != 2 or st.shape[1] != 4 or st.shape[0] < 1 or not np.all(np.isfinite(st)):
            raise InputError(f"fig6 steps: need finite rows (t, x, y, z), got shape {st.shape}")
        if np.any(np.diff(st[:, 0]) <= 0):
            raise InputError("fig6 steps: times must increase")
        for k in ("duration", "rate_hz", "attitude_hz", "full_scale"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"fig6 {k} = {v!r}: must be a finite positive number")
        if not (math.isfinite(self.budget_s) and 0 <= self.budget_s <= 1.0 / self.rate_hz * (1 + 1e-9)):
            raise InputError(f"fig6 budget_s = {self.budget_s!r}: must be in [0, 1/rate_hz]")
        if int(round(self.duration * self.rate_hz)) < 1:
            raise InputError(f"fig6 duration {self.duration} s is shorter than one control period")
        return self


@dataclass
class Fig6Result:
    """Logs per control step (M,): t [s]; r, r_ref (M, 3) [m]; mu_d, mu_qp_analog, mu_qp_digital, ripple
    (M, 3) [m/s^2]; phase (M,) PWM phase at the ADC sample [0, 1); flip_risk (M,) bool; duty (M, motors) PWM
    duties; plus metrics dict."""

    preset: str
    t: np.ndarray
    r: np.ndarray
    r_ref: np.ndarray
    mu_d: np.ndarray
    mu_qp_analog: np.ndarray
    mu_qp_digital: np.ndarray
    ripple: np.ndarray
    phase: np.ndarray
    flip_risk: np.ndarray
    duty: np.ndarray = None
    metrics: dict = field(default_factory=dict)


def step_reference(t: float, steps: np.ndarray) -> np.ndarray:
    """Piecewise-constant position reference (3,) [m] at time t [s] from rows (t_i, x, y, z)."""
    i = int(np.searchsorted(steps[:, 0], t, side="right")) - 1
    return steps[max(i, 0), 1:4].copy()


def metrics(err: np.ndarray, output_range: float, digital: np.ndarray) -> dict:
    """RMS error figures for errors err (M, 3) [m/s^2]: overall and per axis, in m/s^2 and % of ``output_range``
    [m/s^2]; also % of each axis's flight span (peak-to-peak of the digital mu_qp (M, 3))."""
    rms_axis = np.sqrt(np.mean(err ** 2, axis=0))
    rms = float(np.sqrt(np.mean(err ** 2)))
    span = np.ptp(digital, axis=0)
    return {"rms_error_mps2": rms, "rms_error_pct_range": 100.0 * rms / output_range,
            "rms_error_xyz_mps2": rms_axis.tolist(),
            "rms_error_xyz_pct_range": (100 * rms_axis / output_range).tolist(),
            "max_abs_error_mps2": float(np.abs(err).max(initial=0.0)),
            "digital_span_xyz_mps2": span.tolist(),
            "rms_error_xyz_pct_span": [float(100 * a / s) if s > 0 else None for a, s in zip(rms_axis, span)],
            "output_range_mps2": float(output_range)}


#: Row sources and read outputs of the Section V array (rows [I; -I], mu_qp (3,)).
FIG6_ROWS, FIG6_OUTPUTS = 6, 3


def round_time_s(n_rows: int = FIG6_ROWS, n_outputs: int = FIG6_OUTPUTS) -> dict:
    """Time of one extra refinement round of the Section V array [s], from the Table I timing model
    (:class:`circuitqp.control.timing.TimingModel` defaults): DAC frames of ``n_rows`` row sources, one settling
    window (0.5435 ms, the Table I allocation), ``n_outputs`` ADC conversions and the residual arithmetic
    (:func:`circuitqp.control.timing.refine_round_ops`). Returns the breakdown with "total"."""
    from circuitqp.control.timing import MCU, TimingModel, refine_round_ops
    tm = TimingModel()
    ops = refine_round_ops(n_rows, n_outputs)
    mcu = MCU()
    b = {"round_dac": n_rows * (tm.dac_bits_per_frame / tm.spi_hz + tm.spi_gap_s),
         "round_settle": tm.default_settle_s(), "round_adc": n_outputs * tm.adc_s_per_channel,
         "round_arithmetic": (ops["mac"] * mcu.cycles_mac + ops["div"] * mcu.cycles_div) / mcu.f_clk}
    b["total"] = sum(b.values())
    return b


def rate_for_rounds(rounds: int, base_budget_s: float = 0.6e-3) -> tuple:
    """(budget [s], loop rate [Hz]) for ``rounds`` extra rounds: base budget + rounds x :func:`round_time_s`,
    and the largest standard rate (2000, 1000, 500, ... Hz) whose period holds it."""
    from circuitqp.control.rounds import check_rounds
    from circuitqp.control.timing import position_loop_rate
    k = check_rounds(rounds, "fig6 rounds")
    b = base_budget_s + k * round_time_s()["total"]
    return b, position_loop_rate({"total": b})


class CrosstalkBackend:
    """The crosstalk evaluator as a QP backend for :class:`circuitqp.control.rounds.RefinedBackend`: the k-th
    ``solve`` after :meth:`start` is sampled at t0 + k * round_s + jitter_k (jitter_0 given, the others drawn
    from ``rng``); answers (3,) [m/s^2] of the box of the FilterData passed (A rows are ignored: the Section V
    array has none). ``infos`` holds the evaluator's info of every solve of the step."""

    name = "analog-crosstalk"
    latency_s = 0.0

    def __init__(self, ev, round_s: float, jitter_rms: float, rng, check: bool = True):
        self.ev, self.round_s, self.jitter_rms, self.rng, self.check = ev, float(round_s), jitter_rms, rng, check
        self.ranges = np.full(3, ev.circ.output_range)

    def start(self, duties, t0: float, jitter0: float) -> None:
        self.duties, self.t0, self.k, self.jitter0 = duties, float(t0), 0, float(jitter0)
        self.infos = []

    def solve(self, data):
        from circuitqp.control.backends import BackendResult
        jit = self.jitter0 if self.k == 0 else self.jitter_rms * float(self.rng.standard_normal())
        z, info = self.ev.solve(data.lb, data.ub, self.duties, self.t0 + self.k * self.round_s + jit,
                                check=self.check)
        self.k += 1
        self.infos.append(info)
        return BackendResult(x=np.asarray(z, float), latency_s=0.0, info={"status": "optimal"})

    def describe(self) -> dict:
        return {"name": self.name, "preset": self.ev.preset.name}


def fly(preset="prototype", cfg: Fig6Config | None = None, circ: xt.SaturationCircuit | None = None,
        progress=None, check: bool = True) -> Fig6Result:
    """Fly the Fig. 6 step sequence with the analog filter under crosstalk ``preset`` (name or
    :class:`~circuitqp.analysis.crosstalk.CrosstalkPreset`) in the loop; return logs and metrics
    (see :func:`metrics`; also ``flip_risk_steps``, ``rms_error_unflagged_mps2`` (RMS over the steps without
    flip risk, where the evaluator is exact), ``dc_state_sets``, ``wall_s``)."""
    from circuitqp.control.backends import DigitalBackend
    from circuitqp.control.crazyflie import CrazyflieParams, accel_bounds
    from circuitqp.control.dynamics import NX, param_vector, run_ticks
    from circuitqp.control.qp_builder import FilterData, design_lqr
    cfg = (cfg or Fig6Config()).validate()
    preset = xt.get_preset(preset)
    wall0 = time.perf_counter()
    params = CrazyflieParams()
    circ = circ or xt.saturation_circuit(h=cfg.H_qp, full_scale=cfg.full_scale)
    ev = xt.CrosstalkEvaluator(circ, preset)
    dig = DigitalBackend(n=3, p=1)
    lqr = design_lqr()
    bounds = accel_bounds(params)
    mu_min, mu_max = bounds.mu_min.copy(), bounds.mu_max.copy()
    steps = np.asarray(cfg.steps, float)
    period = 1.0 / cfg.rate_hz
    n_per = max(1, int(math.ceil(cfg.attitude_hz / cfg.rate_hz - 1e-9)))
    dt = period / n_per
    delay_ticks = int(math.ceil(cfg.budget_s / dt - 1e-9))
    n = int(round(cfg.duration * cfg.rate_hz))
    P = param_vector(params)
    OB = np.zeros((0, 13))
    x = np.zeros(NX)
    x[0:3] = steps[0, 1:4]
    x[6] = 1.0
    x[13:17] = params.hover_thrust / 4.0
    work = np.zeros((5, NX))
    fdv, fc, ost, bvals = np.zeros(3), np.zeros(4), np.zeros((0, 9)), np.zeros(0)
    log_x = np.zeros((n * n_per + 1, NX))
    log_t = np.zeros(n * n_per + 1)
    log_b = np.zeros((n * n_per + 1, 0))
    rng = np.random.default_rng(cfg.seed)
    jitter = preset.sample_jitter * rng.standard_normal(n)
    h = np.asarray(cfg.H_qp, float)
    data = FilterData(h=h, A=np.zeros((1, 3)), b=np.array([np.inf]), lb=np.zeros(3), ub=np.zeros(3),
                      mu_d=np.zeros(3))
    L = {k: np.zeros((n, 3)) for k in ("r", "r_ref", "mu_d", "an", "dg", "rip")}
    L["duty"] = np.zeros((n, preset.n_motors))
    phase = np.zeros(n)
    flip = np.zeros(n, bool)
    mu_now = np.zeros(3)
    K = lqr.K
    refined = None
    if cfg.rounds:
        from circuitqp.control.rounds import RefinedBackend
        xb = CrosstalkBackend(ev, round_time_s()["total"], preset.sample_jitter,
                              np.random.default_rng([cfg.seed, 1]), check=check)
        refined = RefinedBackend(xb, cfg.rounds, ranges=xb.ranges, error_pct=cfg.error_pct)
        n_acc = 0
    for k in range(n):
        t = k * period
        r_ref = step_reference(t, steps)
        xe = np.concatenate([x[0:3] - r_ref, x[3:6]])
        mu_d = -K @ xe
        lb = mu_min - mu_d
        ub = mu_max - mu_d
        data.lb, data.ub, data.mu_d = lb, ub, mu_d
        z_dig = dig.solve(data).x
        duties = xt.motor_duty(x[13:17], params.f_max)
        if refined is None:
            z_an, info = ev.solve(lb, ub, duties, t + preset.sample_delay + jitter[k], check=check)
        else:
            xb.start(duties, t + preset.sample_delay, jitter[k])
            rr = refined.solve(data)
            z_an = rr.x
            n_acc += rr.info.get("rounds_accepted", 0)
            info = dict(xb.infos[0], flip_risk=any(i["flip_risk"] for i in xb.infos))
        mu_c = np.minimum(np.maximum(mu_d + z_an, mu_min), mu_max)
        L["r"][k], L["r_ref"][k], L["mu_d"][k] = x[0:3], r_ref, mu_d
        L["an"][k], L["dg"][k], L["rip"][k] = z_an, z_dig, info["ripple"]
        phase[k], flip[k], L["duty"][k] = info["phase"], info["flip_risk"], duties
        run_ticks(x, mu_now, mu_c, delay_ticks, n_per, t, dt, P, OB, work, fdv, fc, ost, bvals, log_x, log_t,
                  log_b, 1 + k * n_per)
        mu_now = mu_c.copy()
        if not np.all(np.isfinite(x[:6])):
            raise InputError(f"fig6: the flight diverged at t = {t:.4f} s")
        if progress is not None and k % 500 == 0:
            progress(k, n)
    res = Fig6Result(preset=preset.name, t=np.arange(n) * period, r=L["r"], r_ref=L["r_ref"], mu_d=L["mu_d"],
                     mu_qp_analog=L["an"], mu_qp_digital=L["dg"], ripple=L["rip"], phase=phase, flip_risk=flip,
                     duty=L["duty"])
    m = metrics(L["an"] - L["dg"], circ.output_range, L["dg"])
    err = L["an"] - L["dg"]
    m.update(preset=preset.name, c_agg_F=preset.c_agg, c_adj_F=preset.c_adj, steps=n,
             flip_risk_steps=int(flip.sum()), dc_state_sets=len(ev._cache),
             rms_error_unflagged_mps2=float(np.sqrt(np.mean(err[~flip] ** 2))) if (~flip).any() else None,
             saturated_steps=int(np.count_nonzero(np.abs(L["dg"]).max(axis=1) > 1e-9)),
             tracking_rms_m=float(np.sqrt(np.mean(np.sum((L["r"] - L["r_ref"]) ** 2, axis=1)))),
             rounds=int(cfg.rounds), rate_hz=float(cfg.rate_hz), budget_s=float(cfg.budget_s),
             wall_s=time.perf_counter() - wall0)
    if refined is not None:
        m.update(rounds_accepted=int(n_acc), rounds_total=int(n * cfg.rounds), error_pct_prior=cfg.error_pct,
                 round_s=round_time_s()["total"])
    res.metrics = m
    return res


def calibrate(target_pct: float = 4.5, cfg: Fig6Config | None = None, c0: float | None = None,
              tol_pct: float = 0.02, max_iter: int = 8, log=None) -> tuple[float, list]:
    """CALIBRATION of the prototype's aggressor coupling c_agg [F]: secant iteration on log c_agg vs log RMS %
    (the error is close to proportional to c_agg) until the default flight's RMS error of mu_qp is within
    ``tol_pct`` (absolute %) of ``target_pct`` % of the output range. Returns (c_agg, [(c_agg, pct), ...])."""
    cfg = cfg or Fig6Config()
    base = xt.get_preset("prototype")
    circ = xt.saturation_circuit(h=cfg.H_qp, full_scale=cfg.full_scale)
    c = float(c0 or base.c_agg)
    hist = []
    for _ in range(max_iter):
        pct = fly(base.replace(c_agg=c), cfg, circ=circ, check=False).metrics["rms_error_pct_range"]
        hist.append((c, pct))
        if log:
            log(f"c_agg = {c * 1e12:.4f} pF -> {pct:.4f} %")
        if abs(pct - target_pct) <= tol_pct:
            break
        if len(hist) >= 2 and hist[-1][1] != hist[-2][1]:
            (c1, p1), (c2, p2) = hist[-2], hist[-1]
            slope = (math.log(p2) - math.log(p1)) / (math.log(c2) - math.log(c1))
            slope = slope if slope > 0.2 else 1.0
        else:
            slope = 1.0
        c = c * math.exp((math.log(target_pct) - math.log(pct)) / slope)
    return c, hist


def validate_steps(res: Fig6Result, preset=None, circ: xt.SaturationCircuit | None = None, n_each: int = 3,
                   seed: int = 0, periods_settle: float = 100.0, timeout_s: float = 120.0, log=None) -> dict:
    """Check the fast evaluator against the native transient engine on steps of a flight: ``n_each`` random steps
    with and ``n_each`` without the flip-risk flag (seeded). For each, the step's box and motor duties are run
    through :func:`circuitqp.analysis.crosstalk.transient_reference` (exact engine, ``periods_settle`` PWM
    periods; the BDF engine when the exact one refuses, e.g. on chattering diodes; each run is abandoned after
    ``timeout_s`` s of wall time, main thread only) and compared at 8 phases. Returns {"flagged": [...],
    "unflagged": [...]} with per-step max |diff| [m/s^2] and peak-to-peak ripple, plus summary maxima."""
    from circuitqp.control.crazyflie import accel_bounds
    preset = xt.get_preset(preset or res.preset)
    circ = circ or xt.saturation_circuit()
    ev = xt.CrosstalkEvaluator(circ, preset)
    b = accel_bounds()
    rng = np.random.default_rng(seed)
    out = {}
    for label, mask in (("flagged", res.flip_risk), ("unflagged", ~res.flip_risk)):
        idx = np.flatnonzero(mask)
        pick = rng.choice(idx, size=min(n_each, idx.size), replace=False) if idx.size else []
        rows = []
        for k in sorted(int(i) for i in pick):
            lb, ub = b.mu_min - res.mu_d[k], b.mu_max - res.mu_d[k]
            row = {"step": k, "t": float(res.t[k])}
            for method in ("exact", "bdf"):
                try:
                    with _time_limit(timeout_s):
                        ph, yt, ye = xt.transient_reference(ev, lb, ub, res.duty[k], periods_settle=periods_settle,
                                                            method=method)
                except (SimulationError, _Timeout) as exc:  # e.g. the exact engine's Zeno guard on chattering
                    row[f"{method}_error"] = str(exc) or type(exc).__name__
                    continue
                row.update(engine=method, max_abs_diff_mps2=float(np.abs(yt - ye).max()),
                           ripple_ptp_mps2=float(np.ptp(ye, axis=1).max()))
                break
            rows.append(row)
            if log:
                log(f"validate {label} step {k}: {row}")
        out[label] = rows
        out[f"{label}_max_abs_diff_mps2"] = max((r["max_abs_diff_mps2"] for r in rows if "engine" in r),
                                                default=None)
    return out


class _Timeout(Exception):
    """A validation run exceeded its wall-time limit."""


class _time_limit:
    """SIGALRM-based wall-time limit (s) for a block; a no-op off the main thread or without SIGALRM."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.armed = False

    def __enter__(self):
        import signal
        import threading
        if self.seconds and hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread():
            def _raise(*_):
                raise _Timeout(f"timed out after {self.seconds:g} s")
            self.old = signal.signal(signal.SIGALRM, _raise)
            signal.setitimer(signal.ITIMER_REAL, self.seconds)
            self.armed = True
        return self

    def __exit__(self, *exc):
        if self.armed:
            import signal
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self.old)
        return False


# ------------------------------------------------------------------------------------------------ reproduction
def rounds_table(cfg: Fig6Config | None = None, presets=("prototype",), rounds=(0, 1, 2), check: bool = True,
                 circ: xt.SaturationCircuit | None = None, log=None) -> list:
    """RMS mu_qp error with K extra refinement rounds (each K in ``rounds``) against the budget they cost: for
    every preset and K, the flight of ``cfg`` (its duration, seed, error_pct) at the budget 0.6 ms + K x
    :func:`round_time_s` and the largest standard rate that holds it (:func:`rate_for_rounds`). Rows: preset,
    rounds, rate_hz, budget_ms, round_ms, rms_error_mps2, rms_error_pct_range, rms_error_unflagged_mps2,
    flip_risk_steps, steps, rounds_accepted, tracking_rms_m, wall_s."""
    cfg = (cfg or Fig6Config()).validate()
    circ = circ or xt.saturation_circuit(h=cfg.H_qp, full_scale=cfg.full_scale)
    log = log or (lambda s: None)
    rows = []
    for name in presets:
        p = xt.get_preset(name) if isinstance(name, str) else name
        for k in rounds:
            b, rate = rate_for_rounds(k)
            c = Fig6Config(**{**cfg.__dict__, "rounds": int(k), "rate_hz": rate, "budget_s": b})
            m = fly(p, c, circ=circ, check=check).metrics
            row = {"preset": p.name, "rounds": int(k), "rate_hz": rate, "budget_ms": b * 1e3,
                   "round_ms": round_time_s()["total"] * 1e3, "rms_error_mps2": m["rms_error_mps2"],
                   "rms_error_pct_range": m["rms_error_pct_range"],
                   "rms_error_unflagged_mps2": m["rms_error_unflagged_mps2"], "flip_risk_steps": m["flip_risk_steps"],
                   "steps": m["steps"], "rounds_accepted": m.get("rounds_accepted", 0),
                   "tracking_rms_m": m["tracking_rms_m"], "wall_s": m["wall_s"]}
            rows.append(row)
            log(f"{p.name:10s} K={k}: {rate:g} Hz, budget {b * 1e3:.3f} ms, RMS {m['rms_error_mps2']:.4f} m/s^2 = "
                f"{m['rms_error_pct_range']:.3f} % of range, {m['wall_s']:.1f} s")
    return rows


def reproduce(cfg: Fig6Config | None = None, presets=("prototype", "improved"), check: bool = True,
              validate: int = 0, log=None, rounds=()) -> tuple:
    """Fly every crosstalk preset through the Fig. 6 steps; returns (summary dict, {preset: Fig6Result}).
    With ``rounds`` (e.g. (0, 1, 2)) also ``summary["rounds"]`` = :func:`rounds_table` for the same presets.

    summary: RMS error of mu_qp per preset (m/s^2 and % of the output range, per axis), flip-risk steps, c_agg (F),
    output range (m/s^2), steps, duration (s), seed, rate (Hz), wall time (s); with ``validate`` N > 0 also the
    evaluator-vs-native-transient check on N flagged and N unflagged steps per flight. ``log(str)`` gets
    progress lines. Raises the InputError family for bad presets or configuration."""
    cfg = (cfg or Fig6Config()).validate()
    log = log or (lambda s: None)
    names = [p.strip() if isinstance(p, str) else p for p in presets]
    presets = [xt.get_preset(n) if isinstance(n, str) else n for n in names if n != ""]
    t0 = time.perf_counter()
    circ = xt.saturation_circuit(h=cfg.H_qp, full_scale=cfg.full_scale)
    results = {}
    for p in presets:
        results[p.name] = fly(p, cfg, circ=circ, check=check)
        m = results[p.name].metrics
        log(f"{p.name:10s} RMS {m['rms_error_mps2']:.4f} m/s^2 = {m['rms_error_pct_range']:.3f} % of range "
            f"(x/y/z {', '.join(f'{v:.3f}' for v in m['rms_error_xyz_mps2'])} m/s^2), flip-risk steps "
            f"{m['flip_risk_steps']}/{m['steps']}, {m['wall_s']:.1f} s")
    summary = {
        "rms_error_pct_range": {k: r.metrics["rms_error_pct_range"] for k, r in results.items()},
        "rms_error_mps2": {k: r.metrics["rms_error_mps2"] for k, r in results.items()},
        "rms_error_xyz_mps2": {k: r.metrics["rms_error_xyz_mps2"] for k, r in results.items()},
        "flip_risk_steps": {k: r.metrics["flip_risk_steps"] for k, r in results.items()},
        "rms_error_unflagged_mps2": {k: r.metrics["rms_error_unflagged_mps2"] for k, r in results.items()},
        "c_agg_F": {k: r.metrics["c_agg_F"] for k, r in results.items()},
        "output_range_mps2": circ.output_range, "volts_per_unit_alpha": circ.alpha,
        "steps": int(round(cfg.duration * cfg.rate_hz)), "duration_s": cfg.duration, "seed": cfg.seed,
        "rate_hz": cfg.rate_hz, "wall_s": time.perf_counter() - t0,
        "calibration": "prototype c_agg CALIBRATED to the paper's 4-5 % (target 4.5 %); see docs/fig6.md",
    }
    if rounds:
        summary["rounds"] = rounds_table(cfg, presets, rounds, check=check, circ=circ, log=log)
    if validate > 0:
        summary["validation"] = {}
        for p in presets:
            v = validate_steps(results[p.name], p, circ, n_each=validate, seed=cfg.seed, log=log)
            summary["validation"][p.name] = v
            log(f"{p.name:10s} evaluator vs native transient: max |diff| flagged "
                f"{v['flagged_max_abs_diff_mps2']}, unflagged {v['unflagged_max_abs_diff_mps2']} m/s^2")
    return summary, results


def figure_png(results: dict, dpi: int = 110) -> bytes:
    """PNG bytes of the Fig. 6 figure: per preset a column with (a) position vs reference, (b) mu_qp analog vs
    digital, (c) their difference (m/s^2)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from circuitqp.fileio import figure_png as _png
    names = list(results)
    fig, axes = plt.subplots(3, len(names), figsize=(6.2 * len(names), 9.0), sharex=True, squeeze=False)
    col = ["tab:red", "tab:green", "tab:blue"]
    lab = "xyz"
    for c, name in enumerate(names):
        r = results[name]
        m = r.metrics
        ax = axes[0, c]
        for j in range(3):
            ax.plot(r.t, r.r[:, j], color=col[j], lw=1.2, label=f"$r_{lab[j]}$")
            ax.plot(r.t, r.r_ref[:, j], color=col[j], lw=0.8, ls="--")
        ax.set_ylabel("position [m]")
        ax.set_title(f"{name}: c_agg = {m['c_agg_F'] * 1e12:.3g} pF, c_adj = {m['c_adj_F'] * 1e12:.3g} pF")
        ax.legend(loc="upper right", fontsize=8, ncol=3)
        ax = axes[1, c]
        for j in range(3):
            ax.plot(r.t, r.mu_qp_analog[:, j], color=col[j], lw=0.4, alpha=0.45, label=f"analog $\\mu_{{qp,{lab[j]}}}$")
        for j in range(3):
            ax.plot(r.t, r.mu_qp_digital[:, j], color=col[j], lw=1.3, ls="-", label=f"digital $\\mu_{{qp,{lab[j]}}}$")
            ax.plot(r.t, r.mu_qp_digital[:, j], color="k", lw=0.5, ls="-")
        ax.set_ylabel(r"$\mu_{qp}$ [m/s$^2$]")
        ax.legend(loc="upper right", fontsize=7, ncol=2)
        ax = axes[2, c]
        err = r.mu_qp_analog - r.mu_qp_digital
        for j in range(3):
            ax.plot(r.t, err[:, j], color=col[j], lw=0.4, alpha=0.7,
                    label=f"{lab[j]}: RMS {m['rms_error_xyz_mps2'][j]:.3f} m/s$^2$")
        ax.set_ylabel(r"analog $-$ digital [m/s$^2$]")
        ax.set_xlabel("t [s]")
        ax.set_title(f"RMS {m['rms_error_mps2']:.3f} m/s$^2$ = {m['rms_error_pct_range']:.2f} % of the "
                     f"{m['output_range_mps2']:.0f} m/s$^2$ output range", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    fig.suptitle("Fig. 6 reproduction: saturation-only filter, analog (crosstalk model) vs digital (daqp)")
    fig.tight_layout()
    return _png(fig, dpi=dpi)
