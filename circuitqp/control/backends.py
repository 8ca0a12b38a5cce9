"""QP backends for the safety filter, one interface: ``backend.solve(qp) -> BackendResult(x, latency_s, info)``.

``qp`` is a :class:`circuitqp.qp.QP` or, on the closed-loop hot path, a
:class:`circuitqp.control.qp_builder.FilterData` (the same numbers without validation; every backend accepts
both). ``info["status"]`` is ``"optimal"`` or ``"infeasible"`` (the loop then applies its documented fallback).
``latency_s`` is the modelled time the solve takes on the vehicle (not the host's wall time, which is in
``info["wall_s"]``).

* ``digital``       casadi ``conic`` (daqp), the reference; the solver is set up once for the fixed MAV structure
                    (diagonal H, dense (K+1) x 4 rows) and called through one packed-parameter casadi Function.
* ``analog-model``  the exact steady state plus the default analog error model (below).
* ``analog-ideal``  the synthesized circuit's exact steady state (``circuitqp.synth``; thin, needs that module).
* ``analog-circuit``one fixed board in the loop (:class:`BoardCircuitBackend`, ``circuitqp.board``): codes
                    restamped per step, transient from the previous state until settled, ADC at the sample
                    instant. :class:`AnalogCircuitBackend` (re-synthesizes and realizes every step) stays as the
                    legacy per-step-synthesis reference.

Default analog error model (until the fitted model from the error-model issue lands): additive Gaussian error on
each output mu_qp,j with standard deviation ``sigma_pct`` % of that output's range (the acceleration-box width
mu_max,j - mu_min,j, the range the converter chain spans), plus an optional constant bias ``bias_pct`` % of the
range, iid per solve from ``numpy.random.default_rng(seed)``; delta is exact (it is not fed back). Default
sigma_pct = 1 % (the paper's Section V prototype measured 4-5 % RMS, attributed to crosstalk in the tethered
prototype; 1 % is a target for an integrated board — sweep it to see the tolerance). Optional ``latency_s`` adds to
the hybrid timing budget's settling term.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from circuitqp.errors import InputError, SimulationError
from circuitqp.qp import QP
from circuitqp.control.fastqp import solve_diag_qp
from circuitqp.control.qp_builder import FilterData

BACKENDS = ("digital", "analog-model", "analog-ideal", "analog-circuit")


@dataclass
class BackendResult:
    """x (n,) the solution [mu_qp (3), delta]; latency_s modelled solve latency [s]; info dict (status, wall_s...)."""

    x: np.ndarray
    latency_s: float
    info: dict = field(default_factory=dict)


def _dense(qp):
    """(h, f, A, b, lb, ub) dense arrays for a QP with diagonal H or FilterData."""
    if isinstance(qp, FilterData):
        return qp.h, np.zeros(qp.h.size), qp.A, qp.b, qp.lb, qp.ub
    if isinstance(qp, QP):
        H = qp.H.tocoo()
        if np.any(H.row != H.col):
            raise InputError(f"{qp.name}: this backend's fast path needs a diagonal Hessian")
        A = np.vstack([qp.A_ineq.toarray(), qp.A_eq.toarray(), -qp.A_eq.toarray()]) if qp.q else qp.A_ineq.toarray()
        b = np.concatenate([qp.b_ineq, qp.b_eq, -qp.b_eq]) if qp.q else qp.b_ineq
        return qp.H.diagonal(), qp.f, A, b, qp.lb, qp.ub
    raise InputError(f"backend: expected a QP or FilterData, got {type(qp).__name__}")


class QPBackend:
    """Base class. Subclasses implement :meth:`solve`."""

    name = "base"
    latency_s = 0.0

    def solve(self, qp) -> BackendResult:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> dict:
        """JSON-ready description for the run summary."""
        return {"name": self.name}


class ExactBackend(QPBackend):
    """Exact solution by the small dense solver :func:`circuitqp.control.fastqp.solve_diag_qp` (diagonal H)."""

    name = "exact"

    def solve(self, qp) -> BackendResult:
        t0 = time.perf_counter()
        h, f, A, b, lb, ub = _dense(qp)
        z, st, lam = solve_diag_qp(h, f, A, b, lb, ub)
        if st == 2:
            raise SimulationError("fast QP solver hit its iteration limit")
        return BackendResult(x=z, latency_s=self.latency_s,
                             info={"status": "infeasible" if st == 1 else "optimal", "lam": lam,
                                   "wall_s": time.perf_counter() - t0})


class DigitalBackend(QPBackend):
    """casadi ``conic`` (daqp) set up once for a fixed structure of n variables and p dense rows; the numbers are
    passed as one packed vector to a casadi Function wrapping the conic (one call per solve).

    ``latency_s``: modelled on-board solve time (default: the paper's CVXGEN measurement, 8.9 ms; the loop uses
    the timing model, this value is informational)."""

    name = "digital"

    def __init__(self, n: int = 4, p: int = 5, solver: str = "daqp", latency_s: float = 8.9e-3):
        import casadi as ca
        from circuitqp.reference import ALLOWED, REFUSED, _options, _quiet
        if solver in REFUSED or solver not in ALLOWED:
            raise InputError(f"digital backend: solver {solver!r} not allowed; use one of {ALLOWED}")
        self.n, self.p, self.solver, self.latency_s = n, p, solver, latency_s
        with _quiet():
            conic = ca.conic("mavqp", solver, {"h": ca.Sparsity.diag(n), "a": ca.Sparsity.dense(p, n)},
                             _options(solver))
        P = ca.MX.sym("P", 2 * n + p * n + p + 2 * n)
        h = P[0:n]
        g = P[n:2 * n]
        a = ca.reshape(P[2 * n:2 * n + p * n], n, p).T      # row-major packing
        o = 2 * n + p * n
        uba = P[o:o + p]
        lbx = P[o + p:o + p + n]
        ubx = P[o + p + n:o + p + 2 * n]
        r = conic(h=ca.diag(h), g=g, a=a, lba=-ca.inf * ca.DM.ones(p), uba=uba, lbx=lbx, ubx=ubx)
        self._conic = conic
        self._fun = ca.Function("mavqp_packed", [P], [r["x"]])
        self._buf = np.zeros(2 * n + p * n + p + 2 * n)
        self._quiet = _quiet
        self.calls = 0
        self.notes = 0

    def describe(self) -> dict:
        return {"name": self.name, "solver": self.solver, "n": self.n, "p": self.p}

    def solve(self, qp) -> BackendResult:
        t0 = time.perf_counter()
        h, f, A, b, lb, ub = _dense(qp)
        n, p = self.n, self.p
        if h.size != n or A.shape[0] > p:
            raise InputError(f"digital backend set up for n={n}, p<={p}; got n={h.size}, p={A.shape[0]}")
        buf = self._buf
        buf[0:n] = h
        buf[n:2 * n] = f
        blk = np.zeros((p, n))
        blk[:A.shape[0]] = A
        buf[2 * n:2 * n + p * n] = blk.ravel()
        o = 2 * n + p * n
        ub_rows = np.full(p, np.inf)
        ub_rows[:A.shape[0]] = b
        buf[o:o + p] = np.where(np.isfinite(ub_rows), ub_rows, 1e20)
        buf[o + p:o + p + n] = np.where(np.isfinite(lb), lb, -1e20)
        buf[o + p + n:] = np.where(np.isfinite(ub), ub, 1e20)
        x = np.asarray(self._fun(buf)).reshape(-1)
        self.calls += 1
        st = self._fun.stats()
        ok = bool(st.get("success", False))
        viol = max(float(np.max(A @ x - b, initial=0.0)), float(np.max(lb - x, initial=0.0)),
                   float(np.max(x - ub, initial=0.0)))
        status = "optimal"
        note = None
        if not ok or not (viol <= 1e-7 * max(1.0, float(np.max(np.abs(b), initial=0.0)))):
            # never trust a failed or infeasible-looking answer: decide with the exact small solver
            z, st2, _ = solve_diag_qp(h, f, A, b, lb, ub)
            if st2 == 1:
                status = "infeasible"
            elif st2 == 0:
                x = z
                note = f"{self.solver} returned {st.get('return_status')} (violation {viol:.3g}); exact solver used"
                self.notes += 1
            else:
                raise SimulationError(f"digital backend ({self.solver}) failed: {st.get('return_status')}")
        info = {"status": status, "wall_s": time.perf_counter() - t0}
        if note:
            info["note"] = note
        return BackendResult(x=x, latency_s=self.latency_s, info=info)


class AnalogModelBackend(QPBackend):
    """Exact steady state + the default analog error model (module docstring). ``ranges`` (3,) [m/s^2] is the
    output range of each mu_qp channel (the acceleration-box width); ``exact`` chooses the exact solver
    ("fast" = :func:`solve_diag_qp`, "casadi" = :class:`DigitalBackend`). ``check_tol`` (m/s^2): the MCU's
    answer check of the board (:class:`BoardCircuitBackend`): a row or bound violated by more than it (rows
    scaled to unit mu_qp gradient) makes the status "infeasible" (the loop's fallback); None = no check."""

    name = "analog-model"

    def __init__(self, ranges, sigma_pct: float = 1.0, bias_pct=0.0, latency_s: float = 0.0, seed: int = 0,
                 exact: str = "fast", cov=None, source: str | None = None, check_tol: float | None = None):
        ranges = np.asarray(ranges, float).reshape(-1)
        if check_tol is not None and not (np.isfinite(check_tol) and check_tol > 0):
            raise InputError(f"analog-model: check_tol = {check_tol!r} must be > 0 m/s^2 (or None: no check)")
        self.check_tol = None if check_tol is None else float(check_tol)
        if ranges.size != 3 or np.any(~np.isfinite(ranges)) or np.any(ranges <= 0):
            raise InputError(f"analog-model: ranges must be 3 positive numbers [m/s^2], got {ranges.tolist()}")
        if not (np.isfinite(sigma_pct) and sigma_pct >= 0):
            raise InputError(f"analog-model: sigma_pct = {sigma_pct!r} must be >= 0")
        bias = np.broadcast_to(np.asarray(bias_pct, float), (3,)).copy()
        if not np.all(np.isfinite(bias)):
            raise InputError(f"analog-model: bias_pct = {bias_pct!r} must be finite")
        if not (np.isfinite(latency_s) and latency_s >= 0):
            raise InputError(f"analog-model: latency_s = {latency_s!r} must be >= 0")
        if exact not in ("fast", "casadi"):
            raise InputError(f"analog-model: exact = {exact!r}; use 'fast' or 'casadi'")
        self.ranges, self.sigma_pct, self.bias_pct, self.latency_s, self.seed = ranges, sigma_pct, bias, latency_s, seed
        self._sigma = sigma_pct / 100.0 * ranges
        self._chol = None
        if cov is not None:
            C = np.asarray(cov, float)
            if C.shape != (3, 3) or not np.all(np.isfinite(C)) or not np.allclose(C, C.T, rtol=1e-9, atol=0):
                raise InputError(f"analog-model: cov must be a finite symmetric 3x3 matrix [(m/s^2)^2], got {C.shape}")
            w, V = np.linalg.eigh(C)
            if w.min() < -1e-9 * max(w.max(), 1e-300):
                raise InputError(f"analog-model: cov is not positive semidefinite (smallest eigenvalue {w.min():.3g})")
            self._chol = V * np.sqrt(np.clip(w, 0.0, None))   # C = F F^T, works for singular C too
        self.cov = None if cov is None else np.asarray(cov, float)
        self.source = source
        self._bias = bias / 100.0 * ranges
        self._rng = np.random.default_rng(seed)
        self._exact = ExactBackend() if exact == "fast" else DigitalBackend()
        self.exact = exact
        self._sampler = None          # set by from_model: a fitted model's per-flight ErrorSampler
        self.terms = None

    def describe(self) -> dict:
        return {"name": self.name, "sigma_pct": self.sigma_pct, "bias_pct": self.bias_pct.tolist(),
                "ranges": self.ranges.tolist(), "latency_s": self.latency_s, "seed": self.seed, "exact": self.exact,
                "cov": None if self.cov is None else self.cov.tolist(), "error_model": self.source,
                "terms": None if self.terms is None else list(self.terms)}

    @classmethod
    def from_error_model(cls, path, outputs=(0, 1, 2), seed: int = 0, exact: str = "fast",
                         latency_s: float | None = None) -> "AnalogModelBackend":
        """Backend drawing its error from a fitted error model (JSON written by ``circuitqp report``,
        :class:`circuitqp.errormodel.ErrorModel`): bias (m/s^2) and the full noise covariance of the
        three mu_qp outputs ``outputs`` (indices into the model's outputs), latency = its settling-time p95 (s)
        unless ``latency_s`` is given. ``ranges`` are the model's output ranges. A file with structured terms
        (fitted from closed-loop flights) goes through :meth:`from_model` with all its terms."""
        from circuitqp.errormodel import ErrorModel
        m = ErrorModel.load(str(path))
        if m.structure is not None:
            be = cls.from_model(m, outputs, seed, exact, latency_s)
            be.source = str(path)
            return be
        idx = list(outputs)
        if len(idx) != 3 or max(idx) >= m.n or min(idx) < 0:
            raise InputError(f"error model {path}: outputs {idx} must be 3 indices below {m.n}")
        p = m.backend_params(tuple(idx))
        r = np.asarray(p["ranges"], float)
        cov = np.asarray(m.cov, float)[np.ix_(idx, idx)]
        lat = p["latency_s"] if latency_s is None else latency_s
        return cls(ranges=r, sigma_pct=0.0, bias_pct=p["bias_pct"], latency_s=lat, seed=seed, exact=exact,
                   cov=cov, source=str(path))

    @classmethod
    def from_model(cls, model, outputs=(0, 1, 2), seed: int = 0, exact: str = "fast", latency_s: float | None = None,
                   terms=None, check_tol: float | None = None) -> "AnalogModelBackend":
        """Backend drawing every step's error from a fitted :class:`circuitqp.errormodel.ErrorModel` (or its JSON
        file) through its per-flight :class:`circuitqp.errormodel.ErrorSampler` seeded by ``seed``: with a
        structured model (``model.structure``, fitted from closed-loop flights) the error is state-dependent
        (bias + gain x_ref where the exact output is active), carries a per-board bias/gain drawn once per flight
        and AR(1)-correlated residuals; ``terms`` picks them (subset of ``errormodel.TERMS``; "iid" = the
        unstructured bias + gain x_ref + N(0, cov) per step, also the behaviour for a model without structure).
        ``outputs``: the model's 3 mu_qp outputs; latency = its settling-time p95 unless ``latency_s``;
        ``check_tol``: the MCU's answer check (class docstring). A per-active-set model
        (:func:`circuitqp.errormodel.fit_set_error_model`) perturbs all four variables, delta too, by the map of
        the exact answer's active set and multipliers (:class:`circuitqp.errormodel.SetSampler`)."""
        from circuitqp.errormodel import ErrorModel
        src = None
        if not isinstance(model, ErrorModel):
            src = str(model)
            model = ErrorModel.load(src)
        idx = list(outputs)
        if len(idx) != 3 or max(idx) >= model.n or min(idx) < 0:
            raise InputError(f"error model {src or ''}: outputs {idx} must be 3 indices below {model.n}")
        if idx != list(range(model.n)):
            model = _sub_model(model, idx)
        p = model.backend_params((0, 1, 2))
        lat = p["latency_s"] if latency_s is None else latency_s
        be = cls(ranges=p["ranges"], sigma_pct=0.0, bias_pct=p["bias_pct"], latency_s=lat, seed=seed, exact=exact,
                 cov=model.cov, source=src, check_tol=check_tol)
        be._sampler = model.sampler(be._rng, terms)
        be.terms = be._sampler.terms if model.structure is not None else ("iid",)
        return be

    def solve(self, qp) -> BackendResult:
        t0 = time.perf_counter()
        r = self._exact.solve(qp)
        x = r.x.copy()
        if self._sampler is not None and hasattr(self._sampler, "draw4"):
            # per-active-set model: the error of all 4 variables (delta too) from the exact answer's active set
            from circuitqp.errormodel import active_key
            _h, _f, A, b, lb, ub = _dense(qp)
            e4 = (self._sampler.draw4(x, active_key(A, b, lb, ub, x), r.info.get("lam"))
                  if r.info.get("status") == "optimal" else np.zeros(4))
            x[3:4] += e4[3:4]
            err = e4[:3]
        elif self._sampler is not None:
            err = self._sampler.draw(x[:3])
        else:
            z = self._rng.standard_normal(3)
            err = self._bias + (self._sigma * z if self._chol is None else self._chol @ z)
        x[:3] += err
        info = dict(r.info, error=err, wall_s=time.perf_counter() - t0, x_qp_exact=r.x,
                    exact_status=r.info.get("status"))
        if self.check_tol is not None and info.get("status") == "optimal":
            h, f, A, b, lb, ub = _dense(qp)
            nrm = np.sqrt(np.einsum("ij,ij->i", A[:, :3], A[:, :3]))
            viol = max(float(np.max((A @ x - b) / np.where(nrm > 0, nrm, 1.0), initial=-np.inf)),
                       float(np.max(x - ub, initial=-np.inf)), float(np.max(lb - x, initial=-np.inf)))
            info["violation"] = viol
            if viol > self.check_tol:
                info["status"] = "infeasible"
        return BackendResult(x=x, latency_s=self.latency_s, info=info)


def _sub_model(m, idx):
    """The error model restricted to outputs ``idx`` (structure included)."""
    from circuitqp.errormodel import ErrorModel
    ix = np.ix_(idx, idx)
    st = None
    if m.structure is not None:
        st = {k: (np.asarray(v)[idx].tolist() if isinstance(v, list) and len(v) == m.n and k != "cov" else v)
              for k, v in m.structure.items()}
        st["cov"] = np.asarray(m.structure["cov"], float)[ix].tolist()
        if isinstance(st.get("saturation"), dict):
            st["saturation"] = {k: ([v[i] for i in idx] if isinstance(v, list) and len(v) == m.n else v)
                                for k, v in st["saturation"].items()}
    return ErrorModel(m.bias[idx], m.gain[idx], np.asarray(m.cov, float)[ix], m.gain_identifiable[idx], m.samples,
                      m.valid_fraction, None if m.out_range is None else m.out_range[idx], m.settling_time_s,
                      m.provenance, {}, m.dynamic, st)


class AnalogIdealBackend(QPBackend):
    """The synthesized circuit's exact steady state (``circuitqp.synth.synthesize(qp).solve_ideal()``), so the
    Hessian-realization error of the array is included. Synthesizes per solve (the numbers change every step)."""

    name = "analog-ideal"

    def __init__(self, bounds_as_rows: bool = True, **synth_kw):
        try:
            from circuitqp import synth  # noqa: F401
        except ImportError as exc:
            raise SimulationError(f"backend analog-ideal needs circuitqp.synth, which is not available ({exc})") \
                from None
        self._synth = synth
        self.bounds_as_rows = bounds_as_rows
        self.synth_kw = synth_kw

    def solve(self, qp) -> BackendResult:
        t0 = time.perf_counter()
        q = qp.to_qp(bounds_as_rows=self.bounds_as_rows) if isinstance(qp, FilterData) else qp
        try:
            x = np.asarray(self._synth.synthesize(q, **self.synth_kw).solve_ideal(), float).reshape(-1)
        except Exception as exc:  # infeasible arrays do not settle to a feasible point
            from circuitqp.errors import InfeasibleError
            if isinstance(exc, InfeasibleError):
                return BackendResult(x=np.zeros(q.n), latency_s=0.0, info={"status": "infeasible"})
            raise
        return BackendResult(x=x[:q.n], latency_s=0.0, info={"status": "optimal", "wall_s": time.perf_counter() - t0})


class AnalogCircuitBackend(QPBackend):
    """Native transient of the synthesized array per control step: the array is synthesized for the step's QP,
    realized with op-amp NICs and the reference parasitics (``circuitqp.realize.REFERENCE``), its row sources step
    from the previous step's DAC values to the new ones at t = 0 (a DAC update; resistor values are taken as
    reprogrammed at the same instant), and the readout is sampled after ``settle_s`` seconds (the ADC sample).
    A circuit that the eigen-analysis finds unstable, or that has not settled, is reported in ``info``."""

    name = "analog-circuit"

    def __init__(self, settle_s: float = 5e-4, points: int = 100, **synth_kw):
        from circuitqp import realize, synth
        from circuitqp.sim import transient
        self._synth, self._tr, self._rz = synth, transient, realize
        self.settle_s = settle_s
        self.points = points
        kw = {"config": synth.ArrayConfig(balance_iterations=0, nodeset=False)}
        kw.update(synth_kw)
        self.synth_kw = kw
        self._prev = {}

    def solve(self, qp) -> BackendResult:
        q = qp.to_qp(bounds_as_rows=True) if isinstance(qp, FilterData) else qp
        rz = self._rz
        design = self._synth.synthesize(q, **self.synth_kw)
        ref = rz.REFERENCE
        par = rz.Parasitics(c_variable=ref["c_variable"], c_row=ref["c_row"], c_nic=ref["c_nic"])
        nl = rz.realize(design.netlist, "opamp", nic_comp=ref["nic_comp"], nic_margin=ref["nic_margin"],
                        nic_min_headroom=ref["nic_min_headroom"], parasitics=par)
        new = {c.name: c.value for c in nl.by_role("rowsrc")}
        start = rz.copy_netlist(nl)
        for name in new:
            start[name].value = self._prev.get(name, 0.0)
        nl = rz.input_step(start, new)
        self._prev = new
        res = self._tr.transient(nl, self.settle_s / self.points, self.settle_s)
        x = np.asarray(res.readout(nl.readout)[:, -1], float).reshape(-1)
        info = {"status": "optimal" if res.stable else "unstable", "settling_time_s": res.settling_time,
                "engine": res.engine}
        return BackendResult(x=x[:q.n], latency_s=self.settle_s, info=info)


class BoardCircuitBackend(QPBackend):
    """``analog-circuit``: one fixed board (:class:`circuitqp.board.model.Board`, part tolerances drawn once from
    ``board_seed``) in the loop. Per solve the firmware map turns the QP into rheostat and DAC codes, only the
    changed values are restamped, and the board's transient runs from the previous step's state until the ADC
    nets settle to one ADC LSB or the ADC sample instant ``sample_s`` (s after the update); the ADC reads there.
    ``latency_s`` = the board's interface time (digipot SPI + DAC I2C + ADC, :func:`circuitqp.control.board_timing.
    interface_times`) + the simulated settling (``sample_s`` when not settled). The MCU checks the answer: a row
    violated by more than ``check_tol`` (m/s^2, rows scaled to unit mu_qp gradient) makes the status "infeasible"
    (the loop's relaxed fallback), an unstable step "unstable". ``info``: settling_time_s, stable, violation,
    clamped rows, x_exact (unquantized readout)."""

    name = "analog-circuit"

    def __init__(self, board_seed: int = 0, sample_s: float = 5e-4, config=None, settle_stop: bool = True,
                 window_s: float = 20e-6, check_tol: float = 0.5):
        from circuitqp.board.model import Board, BoardConfig
        from circuitqp.control.board_timing import interface_times
        if not (np.isfinite(sample_s) and sample_s > 0):
            raise InputError(f"analog-circuit: sample_s = {sample_s!r} must be > 0 s")
        self.cfg = config or BoardConfig()
        self.board = Board(self.cfg, seed=board_seed, window_s=window_s)
        self.board_seed, self.sample_s, self.settle_stop = int(board_seed), float(sample_s), bool(settle_stop)
        if not (np.isfinite(check_tol) and check_tol > 0):
            raise InputError(f"analog-circuit: check_tol = {check_tol!r} must be > 0 m/s^2")
        self.check_tol = float(check_tol)
        self._iface = interface_times(self.cfg)
        self._prev_codes = None
        self._A = self._b = None

    def describe(self) -> dict:
        return {"name": self.name, "board_seed": self.board_seed, "sample_s": self.sample_s,
                "settle_stop": self.settle_stop, "n_obstacles": self.cfg.n_obstacles,
                "digipot": self.cfg.pot.part, "dac": self.cfg.dac.part, "adc": self.cfg.adc.part,
                "op_amp": self.cfg.part, "diodes": self.cfg.diodes}

    def _rows(self, qp):
        if isinstance(qp, FilterData):
            from circuitqp.board.model import BOX_ROWS
            nd = qp.A.shape[0]
            if self._A is None or self._A.shape[0] != nd + 7:
                self._A = np.zeros((nd + 7, 4))
                self._b = np.zeros(nd + 7)
                for r, (j, sg) in enumerate(BOX_ROWS):
                    self._A[nd + r, j] = sg
                self._box = np.array([j for j, _ in BOX_ROWS])
                self._sg = np.array([sg for _, sg in BOX_ROWS], float)
            A, b = self._A, self._b
            A[:nd] = qp.A
            b[:nd] = qp.b
            bound = np.where(self._sg > 0, qp.ub[self._box], -qp.lb[self._box])
            if not np.all(np.isfinite(bound)):
                j = int(self._box[np.flatnonzero(~np.isfinite(bound))[0]])
                raise InputError(f"analog-circuit: variable {j} needs finite bounds (the board has box rows)")
            b[nd:] = bound
            return qp.h, A, b
        h, f, A, b, lb, ub = _dense(qp)
        if np.any(f != 0):
            raise InputError("analog-circuit: the board realizes f = 0 only")
        return h, A, b

    def solve(self, qp) -> BackendResult:
        from circuitqp.board.kernels import row_violation
        t0 = time.perf_counter()
        h, A, b = self._rows(qp)
        prog = self.board.program(h, A, b)
        r = self.board.step(prog, self.sample_s, settle_stop=self.settle_stop)
        n_pots = prog.codes.size if self._prev_codes is None else int(np.count_nonzero(prog.codes != self._prev_codes))
        self._prev_codes = prog.codes
        ts = r["settling_time_s"]
        lat = self._iface.step_s(n_pots) + (self.sample_s if ts is None else ts)
        x = np.asarray(r["x"], float)
        # the MCU's check of the answer (the board cannot say "infeasible"): the largest row violation, each row
        # scaled to a unit mu_qp gradient (m/s^2); above check_tol the loop takes its documented fallback
        viol = float(row_violation(A, b, x, 3))
        status = "optimal" if r["stable"] else "unstable"
        if status == "optimal" and viol > self.check_tol:
            status = "infeasible"
        info = {"status": status, "violation": viol, "settling_time_s": ts, "stable": r["stable"], "clamped": prog.clamped,
                "message": r.get("message", ""),
                "x_exact": r["x_exact"], "pots_written": n_pots, "wall_s": time.perf_counter() - t0}
        return BackendResult(x=x, latency_s=lat, info=info)


def make_backend(name: str, *, ranges=None, sigma_pct: float = 1.0, bias_pct=0.0, latency_s: float = 0.0,
                 seed: int = 0, n_obstacles: int = 4) -> QPBackend:
    """Backend by CLI name (see :data:`BACKENDS`). Raises InputError for an unknown name."""
    if name == "digital":
        return DigitalBackend(n=4, p=n_obstacles + 1)
    if name == "analog-model":
        return AnalogModelBackend(ranges=ranges, sigma_pct=sigma_pct, bias_pct=bias_pct, latency_s=latency_s,
                                  seed=seed)
    if name == "analog-ideal":
        return AnalogIdealBackend()
    if name == "analog-circuit":
        return BoardCircuitBackend(board_seed=seed)
    if name == "exact":
        return ExactBackend()
    raise InputError(f"--backend {name!r}: unknown; use one of {', '.join(BACKENDS)}")
