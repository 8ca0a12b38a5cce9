"""The error model proven in closed loop: fixed boards (``analog-circuit``) and the error model (``analog-model``)
fly the same Fig. 5 scenario, and their flights are compared per board and in distribution.

    from circuitqp.control.validate import fly_circuit, fly_model, compare
    c = fly_circuit(board_seed=3, duration=4.0)            # one board in the loop, every step's error logged
    m = fly_model(model, flight_seed=3, duration=4.0)      # the error model (ErrorModel or file) in the loop
    table = compare([c, ...], [m, ...])

Every flight logs, per control step k, the QP backend's mu_qp (3,) and the exact solution of the same QP
(:class:`circuitqp.control.backends.ExactBackend`), so ``err[k] = mu_qp_backend - mu_qp_exact`` (m/s^2) is the
solver error at the operating point the loop actually visited (NaN where the exact QP is infeasible). It is logged
also on the steps the MCU's answer check rejects (``rejected``: the loop then falls back), since those are the
solver's largest errors; the model flights apply the same check to their own answers. Both kinds of flight use the same computation delay (``budget_s``, default the timing model's
hybrid budget), so the only difference between them is the QP answer.

Board seeds: board i of a run with seed S is the board with part seed S + i (:func:`circuitqp.board.model.Board`).
"""
from __future__ import annotations

import math
import time

import numpy as np

from circuitqp.errors import InputError

#: Lags (control steps) of the error autocorrelation compared between circuit and model.
LAGS = (1, 10, 100)
#: Flight figures compared in distribution (SimResult.summary keys + fallbacks), all from the flight's own log.
FIGURES = ("min_barrier", "min_distance_m", "tracking_rms_m", "fallbacks")
#: The MCU's answer check of the board (m/s^2, ``BoardCircuitBackend.check_tol``), applied to the model too.
CHECK_TOL = 0.5


class ValidateError(InputError):
    """Bad ``circuitqp validate-model`` arguments (boards, seed, duration, rate, model file)."""


def check_args(boards: int, seed: int, duration: float, rate_hz: float = 1000.0, min_boards: int = 1) -> None:
    """Validate the run's options before any work; ValidateError names the option."""
    if isinstance(boards, bool) or not isinstance(boards, (int, np.integer)) or boards < min_boards:
        raise ValidateError(f"--boards {boards!r}: need an integer >= {min_boards}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValidateError(f"--seed {seed!r}: need an integer >= 0")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and 0 < duration <= 1e4):
        raise ValidateError(f"--duration {duration!r}: need a number of seconds in (0, 1e4]")
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ValidateError(f"--rate {rate_hz!r}: need a positive number of Hz")
    if int(round(duration * rate_hz)) < 2 * max(LAGS) + 2:
        raise ValidateError(f"--duration {duration!r} s: need at least {2 * max(LAGS) + 2} control steps at "
                            f"{rate_hz:g} Hz for the error autocorrelation up to lag {max(LAGS)}")


class _Logged:
    """QP backend wrapper: passes ``inner``'s results on and logs mu_qp, the exact mu_qp of the same QP, the
    status and the board's settling time per solve."""

    def __init__(self, inner):
        from circuitqp.control.backends import ExactBackend
        self.inner = inner
        self.name = inner.name
        self.latency_s = getattr(inner, "latency_s", 0.0)
        self._exact = ExactBackend()
        self.x, self.x_exact, self.ok, self.rejected, self.settling = [], [], [], [], []

    def solve(self, qp):
        r = self.inner.solve(qp)
        if "x_qp_exact" in r.info:            # the model backend solved the same QP exactly already
            xe, feasible = r.info["x_qp_exact"], r.info["exact_status"] == "optimal"
        else:
            e = self._exact.solve(qp)
            xe, feasible = e.x, e.info.get("status") == "optimal"
        self.x.append(np.asarray(r.x[:3], float).copy())
        self.x_exact.append(np.asarray(xe[:3], float).copy())
        self.ok.append(feasible)
        self.rejected.append(feasible and r.info.get("status") != "optimal")
        ts = r.info.get("settling_time_s")
        self.settling.append(np.nan if ts is None else float(ts))
        return r

    def describe(self):
        return self.inner.describe()


def default_budget(rate_hz: float, n_obstacles: int = 4) -> float:
    """Computation delay [s] of both kinds of flight: the timing model's hybrid budget (the one
    ``circuitqp.control.fleet.fly_board`` uses), so circuit and model fly with the same delay."""
    from circuitqp.control.timing import TimingModel
    return TimingModel(n_obstacles=n_obstacles).check_rate(rate_hz, "analog-circuit")["total"]


def _fly(backend, kind: str, seed: int, duration: float, rate_hz: float, budget_s: float | None) -> dict:
    from circuitqp.control.scenario import fig5_scenario, simulate
    sc = fig5_scenario(duration=duration)
    lg = _Logged(backend)
    budget = default_budget(rate_hz, sc.obstacles.shape[0]) if budget_s is None else float(budget_s)
    t0 = time.perf_counter()
    res = simulate(sc, rate_hz, lg, budget)
    wall = time.perf_counter() - t0
    X, XE = np.array(lg.x), np.array(lg.x_exact)
    err = X - XE
    err[~np.array(lg.ok, bool)] = np.nan          # the exact QP is infeasible: no error defined
    bmin = res.barrier.min(axis=1)
    s = res.summary
    return {"kind": kind, "seed": int(seed), "duration_s": float(duration), "rate_hz": float(rate_hz),
            "budget_s": budget, "collisions": int(s["collisions"]), "min_barrier": float(s["min_barrier"]),
            "min_distance_m": float(s["min_distance_m"]), "tracking_rms_m": float(s["tracking_rms_m"]),
            "fallbacks": int(s["qp"]["fallbacks"]), "rejected": int(np.sum(lg.rejected)), "err": err, "x_exact": XE,
            "settling_s": np.array(lg.settling, float), "t": np.asarray(res.t, float), "barrier_min": bmin,
            "wall_s": wall, "backend": backend.describe()}


def fly_circuit(board_seed: int, duration: float = 20.0, rate_hz: float = 1000.0, sample_s: float = 5e-4,
                budget_s: float | None = None) -> dict:
    """Fly board ``board_seed`` (``analog-circuit``, :class:`circuitqp.control.backends.BoardCircuitBackend`) in
    the Fig. 5 scenario for ``duration`` s at ``rate_hz``. Returns the flight dict: collisions, min_barrier,
    min_distance_m, tracking_rms_m, fallbacks, err (M, 3) [m/s^2], x_exact (M, 3), settling_s (M,) [s, NaN =
    not settled], t (L,) [s] and barrier_min (L,) (min over obstacles at every attitude tick), wall_s."""
    from circuitqp.control.backends import BoardCircuitBackend
    return _fly(BoardCircuitBackend(board_seed=board_seed, sample_s=sample_s), "circuit", board_seed, duration,
                rate_hz, budget_s)


def fly_model(model, flight_seed: int, duration: float = 20.0, rate_hz: float = 1000.0,
              budget_s: float | None = None, terms=None, check_tol: float | None = CHECK_TOL) -> dict:
    """Fly the error model ``model`` (:class:`circuitqp.errormodel.ErrorModel` or its JSON file) as
    ``analog-model`` (:meth:`AnalogModelBackend.from_model`, seeded by ``flight_seed``) in the same scenario.
    ``terms``: the model terms switched on (default all the model has; see ``AnalogModelBackend``);
    ``check_tol``: the MCU's answer check, the board's by default (a step whose answer violates a row by more
    falls back, as on the board). Returns the flight dict of :func:`fly_circuit` (settling_s all NaN)."""
    from circuitqp.control.backends import AnalogModelBackend
    be = AnalogModelBackend.from_model(model, seed=flight_seed, terms=terms, latency_s=0.0, check_tol=check_tol)
    return _fly(be, "model", flight_seed, duration, rate_hz, budget_s)


# ------------------------------------------------------------------------------------------------ calibration
#: Part seed of the first calibration board: the per-active-set model is fitted on boards S_cal .. S_cal + N - 1,
#: disjoint from the validated boards (seeds 0 .. 999), from their answers to the reference QP sequence.
CAL_SEED = 1000


class _Recorder:
    """QP backend wrapper recording each step's FilterData numbers (copies) while ``inner`` flies."""

    def __init__(self, inner):
        self.inner, self.name, self.latency_s = inner, inner.name, getattr(inner, "latency_s", 0.0)
        self.qps = []

    def solve(self, qp):
        self.qps.append((qp.h.copy(), qp.A.copy(), qp.b.copy(), qp.lb.copy(), qp.ub.copy(), qp.mu_d.copy()))
        return self.inner.solve(qp)

    def describe(self):
        return self.inner.describe()


def reference_qps(duration: float = 20.0, rate_hz: float = 1000.0, budget_s: float | None = None) -> list:
    """The QP sequence of the Fig. 5 flight with the exact solver in the loop (deterministic): a list of
    :class:`circuitqp.control.qp_builder.FilterData`, one per control step. It is the input of the calibration
    boards (:func:`replay_board`), so the error model is fitted from circuit answers, not from the flights it is
    validated against."""
    from circuitqp.control.backends import ExactBackend
    from circuitqp.control.qp_builder import FilterData
    from circuitqp.control.scenario import fig5_scenario, simulate
    sc = fig5_scenario(duration=duration)
    rec = _Recorder(ExactBackend())
    budget = default_budget(rate_hz, sc.obstacles.shape[0]) if budget_s is None else float(budget_s)
    simulate(sc, rate_hz, rec, budget)
    return [FilterData(h, A, b, lb, ub, mu) for h, A, b, lb, ub, mu in rec.qps]


def replay_board(board_seed: int, qps, sample_s: float = 5e-4, skip_inactive: bool = True) -> dict:
    """Board ``board_seed`` (``analog-circuit``, :class:`circuitqp.control.backends.BoardCircuitBackend`) answers
    the QP sequence ``qps`` (:func:`reference_qps`) in order, open loop: each step is programmed and its transient
    runs from the previous step's state until settled or the ADC sample, as in flight. Returns {"seed", "err"
    (M, 4) = board answer - exact answer of [mu_qp, delta] (NaN where the exact QP is infeasible), "x_exact" (M, 4),
    "keys" (M,) the exact answer's :func:`circuitqp.errormodel.active_key`, "features" (M, p + 8) its multipliers
    (rows, upper, lower bounds; NaN where infeasible), "rejected" (M,) bool: the MCU's check
    rejected the board's answer, "board_steps", "wall_s"}. ``skip_inactive``: a step whose exact answer is 0 (the filter
    does not act: mu_qp = 0, delta = 0), like the step before it, is not sent to the board and gets error 0, which
    is what the board answers there (both nets of every output read the same ADC code;
    ``tests/control/test_validate_setmodel.py`` checks it on a replay without skipping); the next active step then
    starts from the state the board had at the last step it answered."""
    from circuitqp.control.backends import BoardCircuitBackend, ExactBackend
    from circuitqp.errormodel import active_key
    be = BoardCircuitBackend(board_seed=board_seed, sample_s=sample_s)
    ex = ExactBackend()
    t0 = time.perf_counter()
    M = len(qps)
    E = np.full((M, 4), np.nan)
    XE = np.zeros((M, 4))
    keys, rej = [], np.zeros(M, bool)
    feats = None
    prev_inactive = False
    sent = 0
    for i, q in enumerate(qps):
        e = ex.solve(q)
        XE[i] = e.x[:4]
        if feats is None:
            feats = np.full((M, np.asarray(e.info["lam"]).size), np.nan)
        if e.info["status"] == "optimal":
            feats[i] = e.info["lam"]
        key = active_key(q.A, q.b, q.lb, q.ub, e.x) if e.info["status"] == "optimal" else "infeasible"
        inactive = e.info["status"] == "optimal" and not np.any(np.abs(e.x[:4]) > 1e-12)
        if skip_inactive and inactive and prev_inactive:
            E[i] = 0.0
            keys.append(key)
            continue
        prev_inactive = inactive
        r = be.solve(q)
        sent += 1
        if e.info["status"] == "optimal":
            E[i] = np.asarray(r.x[:4], float) - e.x[:4]
            keys.append(key)
            rej[i] = r.info.get("status") != "optimal"
        else:
            keys.append("infeasible")
    return {"seed": int(board_seed), "err": E, "x_exact": XE, "keys": np.array(keys), "rejected": rej,
            "features": np.zeros((M, 0)) if feats is None else feats, "board_steps": sent,
            "wall_s": time.perf_counter() - t0}


def adc_step(config=None) -> np.ndarray:
    """The board's readout grid (4,) [units of mu_qp, delta]: every output is the difference of two ADC nets, so
    its answers are multiples of lsb / (2 k_j) (``config``: default ``BoardConfig()``)."""
    from circuitqp.board.model import BoardConfig
    c = config or BoardConfig()
    return c.adc.lsb / (2.0 * c.k)


def design_tag(config=None) -> str:
    """Short fingerprint (8 hex digits) of the board design ``config`` (default ``BoardConfig()``, the flying
    board), part of every cache file name: flights of another design are never reused."""
    import hashlib
    from circuitqp.board.model import BoardConfig
    return hashlib.sha256(repr(config or BoardConfig()).encode()).hexdigest()[:8]


def design_name(config=None) -> str:
    """"previous" / "reference" when ``config`` (default ``BoardConfig()``) equals that named design, else
    "custom"."""
    from circuitqp.board.model import BoardConfig
    c = config or BoardConfig()
    if repr(c) == repr(BoardConfig.previous()):
        return "previous"
    if repr(c) == repr(BoardConfig.reference()):
        return "reference"
    return "custom"


def _multipliers(qps) -> np.ndarray:
    """(M, p + 8) multipliers of the exact answers of ``qps`` (NaN where infeasible)."""
    from circuitqp.control.backends import ExactBackend
    ex = ExactBackend()
    rows = []
    for q in qps:
        e = ex.solve(q)
        lam = np.asarray(e.info["lam"], float)
        rows.append(lam if e.info["status"] == "optimal" else np.full(lam.size, np.nan))
    return np.array(rows)


def _replay_cached(board_seed, duration, rate_hz, cache):
    """replay_board on the reference QP sequence of (duration, rate_hz), recorded in / resumed from ``cache``."""
    import os
    p = None
    if cache is not None:
        p = os.path.join(cache, f"replay_b{int(board_seed)}_{duration:g}s_{rate_hz:g}hz_{design_tag()}.npz")
        if os.path.isfile(p):
            with np.load(p, allow_pickle=False) as z:
                return {"seed": int(z["seed"]), "err": np.array(z["err"]), "x_exact": np.array(z["x_exact"]),
                        "keys": np.array(z["keys"]).astype(str), "rejected": np.array(z["rejected"]),
                        "board_steps": int(z["board_steps"]), "wall_s": float(z["wall_s"]), "cached": True,
                        "features": np.array(z["features"]) if "features" in z.files else
                        _multipliers(reference_qps(duration, rate_hz))}
    f = replay_board(board_seed, reference_qps(duration, rate_hz))
    if p is not None:
        import io
        from circuitqp.fileio import atomic_write_many
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in f.items()})
        atomic_write_many({p: buf.getvalue()})
    return f


# ------------------------------------------------------------------------------------------------ statistics
def autocorr(err, lags=LAGS) -> np.ndarray:
    """Autocorrelation (len(lags), 3) of each output's error series err (M, 3) over control steps (NaN steps
    dropped pairwise; the series' own mean removed); NaN where a lag has < 3 pairs or the error is constant."""
    E = np.asarray(err, float)
    out = np.full((len(lags), E.shape[1]), np.nan)
    for j in range(E.shape[1]):
        e = E[:, j]
        mu = np.nanmean(e) if np.isfinite(e).any() else np.nan
        d = e - mu
        for i, L in enumerate(lags):
            if L >= d.size:
                continue
            a, b = d[:-L], d[L:]
            m = np.isfinite(a) & np.isfinite(b)
            if m.sum() < 3:
                continue
            den = math.sqrt(float(np.sum(a[m] ** 2)) * float(np.sum(b[m] ** 2)))
            if den > 0:
                out[i, j] = float(np.sum(a[m] * b[m]) / den)
    return out


def flight_stats(f: dict, ranges=None) -> dict:
    """Per-flight comparison figures: collisions, min_barrier, min_distance_m, tracking_rms_m, err_rms (m/s^2,
    over the 3 outputs and the valid steps), err_rms_pct (% of ``ranges``), err_bias (3,), autocorr
    {lag: mean over outputs}."""
    E = f["err"]
    m = np.all(np.isfinite(E), axis=1)
    rms = float(np.sqrt(np.mean(E[m] ** 2))) if m.any() else float("nan")
    ac = autocorr(E)
    out = {k: f[k] for k in ("collisions", "min_barrier", "min_distance_m", "tracking_rms_m", "fallbacks")}
    out["rejected"] = int(f.get("rejected", 0))
    out.update(seed=f["seed"], kind=f["kind"], err_rms=rms, valid_steps=int(m.sum()),
               err_bias=(E[m].mean(axis=0).tolist() if m.any() else [float("nan")] * 3),
               autocorr={int(L): float(np.nanmean(ac[i])) if np.isfinite(ac[i]).any() else float("nan")
                         for i, L in enumerate(LAGS)})
    if ranges is not None:
        r = np.asarray(ranges, float)
        out["err_rms_pct"] = float(np.sqrt(np.mean((E[m] / r) ** 2)) * 100) if m.any() else float("nan")
    return out


def _dist(vals) -> dict:
    v = np.asarray([x for x in vals if x is not None and np.isfinite(x)], float)
    if not v.size:
        return {"n": 0, "mean": None, "std": None, "median": None, "min": None, "max": None}
    return {"n": int(v.size), "mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


#: Tolerances of the comparison (see :func:`compare`).
TOL = {"spread_factor": 1.0, "err_rms_ratio": (0.8, 1.25), "autocorr_abs": 0.15}


def compare(circuit: list, model: list, ranges=None, tol: dict | None = None) -> dict:
    """Compare circuit flights with model flights (lists of flight dicts, board order). Criteria (``tol``,
    default :data:`TOL`):

    * collisions: the number of colliding flights equal;
    * min_barrier, min_distance_m, tracking_rms_m: |mean_circuit - mean_model| <= spread_factor * the larger
      seed-to-seed standard deviation of the two (with >= 2 flights each; else the values must be equal);
    * err_rms (mu_qp error RMS): median(model) / median(circuit) within err_rms_ratio;
    * autocorrelation of the error at each lag of :data:`LAGS`: |mean_circuit - mean_model| <= autocorr_abs.

    Returns {"per_board": [{board, circuit: stats, model: stats}], "distribution": {figure: {circuit, model,
    diff, limit, ok}}, "ok"}."""
    tol = {**TOL, **(tol or {})}
    if not circuit or len(circuit) != len(model):
        raise ValidateError(f"compare: {len(circuit)} circuit flights vs {len(model)} model flights")
    cs = [flight_stats(f, ranges) for f in circuit]
    ms = [flight_stats(f, ranges) for f in model]
    dist = {}
    nc, nm = sum(s["collisions"] > 0 for s in cs), sum(s["collisions"] > 0 for s in ms)
    dist["colliding_flights"] = {"circuit": nc, "model": nm, "diff": nm - nc, "limit": 0, "ok": nc == nm}
    for k in FIGURES:
        dc, dm = _dist([s[k] for s in cs]), _dist([s[k] for s in ms])
        lim = tol["spread_factor"] * max(dc["std"] or 0.0, dm["std"] or 0.0)
        diff = dm["mean"] - dc["mean"]
        dist[k] = {"circuit": dc, "model": dm, "diff": diff, "limit": lim, "ok": bool(abs(diff) <= lim)}
    dc, dm = _dist([s["err_rms"] for s in cs]), _dist([s["err_rms"] for s in ms])
    lo, hi = tol["err_rms_ratio"]
    if dc["median"] == 0 and dm["median"] == 0:           # no error at all in either: equal
        ratio, ok = 1.0, True
    else:
        ratio = dm["median"] / dc["median"] if dc["median"] else float("nan")
        ok = bool(np.isfinite(ratio) and lo <= ratio <= hi)
    dist["err_rms"] = {"circuit": dc, "model": dm, "ratio": ratio, "limit": [lo, hi], "ok": ok}
    for L in LAGS:
        dc, dm = _dist([s["autocorr"][L] for s in cs]), _dist([s["autocorr"][L] for s in ms])
        both = dc["mean"] is not None and dm["mean"] is not None
        diff = (dm["mean"] - dc["mean"]) if both else float("nan")
        # undefined in both (no error varies in any flight) counts as equal; in one only, as different
        ok = bool(abs(diff) <= tol["autocorr_abs"]) if both else (dc["mean"] is None and dm["mean"] is None)
        dist[f"autocorr_lag{L}"] = {"circuit": dc, "model": dm, "diff": diff, "limit": tol["autocorr_abs"],
                                    "ok": ok}
    per = [{"board": c["seed"], "circuit": c, "model": m} for c, m in zip(cs, ms)]
    return {"per_board": per, "distribution": dist, "ok": all(v["ok"] for v in dist.values()), "tolerance": tol}


# ------------------------------------------------------------------------------------------------ the run
#: The model variants flown, each a set of :data:`circuitqp.errormodel.TERMS` ("iid": the unstructured per-step
#: model of the same flight data), in the order the terms are added; the first that passes is what is needed.
VARIANTS = (("iid",), ("state",), ("state", "board"), ("state", "board", "ar1"), ("state", "board", "ar1", "sat"))
#: The per-active-set model's variants (:data:`circuitqp.errormodel.SET_TERMS`), fitted from the calibration boards'
#: answers to the reference QP sequence (:func:`replay_board`), never from the validated flights; the first that
#: passes is what is needed (``summary["needed"]``).
SET_VARIANTS = (("set",), ("set", "board"), ("set", "board", "adc"), ("set", "board", "adc", "ar1"))
SCHEDULERS = ("processes", "threads", "synchronous", "inline")


def variant_name(terms) -> str:
    return "+".join(terms)


def _compute(fn, jobs, scheduler: str, workers: int):
    """[fn(*job) for job in jobs] on a dask local scheduler (``inline``: a plain loop), results in job order.
    Jobs run in ``workers``-sized batches in job order, so an interrupted run has cached (see ``cache``) a
    prefix of the boards, not a scattered subset."""
    if scheduler == "inline":
        return [fn(*j) for j in jobs]
    import dask
    out = []
    if scheduler != "processes":
        for i in range(0, len(jobs), workers):
            tasks = [dask.delayed(fn)(*j) for j in jobs[i:i + workers]]
            out += list(dask.compute(*tasks, scheduler=scheduler, num_workers=workers))
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:   # one pool
        for i in range(0, len(jobs), workers):
            tasks = [dask.delayed(fn)(*j) for j in jobs[i:i + workers]]
            out += list(dask.compute(*tasks, scheduler="processes", pool=pool, chunksize=1))
    return out


_ARRAYS = ("err", "x_exact", "settling_s", "t", "barrier_min")


def cache_path(cache: str, board_seed: int, duration: float, rate_hz: float) -> str:
    """File of one cached circuit flight in folder ``cache``."""
    import os
    return os.path.join(cache, f"circuit_b{int(board_seed)}_{duration:g}s_{rate_hz:g}hz_{design_tag()}.npz")


def save_flight(path: str, f: dict) -> None:
    """Write flight dict ``f`` (arrays + JSON metadata) to ``path`` (.npz) atomically."""
    import io
    import json
    from circuitqp.fileio import atomic_write_many
    meta = {k: v for k, v in f.items() if k not in _ARRAYS}
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta, default=_json)), **{k: np.asarray(f[k]) for k in _ARRAYS})
    atomic_write_many({path: buf.getvalue()})


def load_flight(path: str) -> dict:
    """A flight dict written by :func:`save_flight`."""
    import json
    with np.load(path, allow_pickle=False) as z:
        f = json.loads(str(z["meta"]))
        f.update({k: np.array(z[k]) for k in _ARRAYS})
    return f


def _fly_circuit_cached(board_seed, duration, rate_hz, cache):
    """fly_circuit, resumed from / recorded in the folder ``cache`` (None: no cache)."""
    import os
    if cache is None:
        return fly_circuit(board_seed, duration, rate_hz)
    p = cache_path(cache, board_seed, duration, rate_hz)
    if os.path.isfile(p):
        f = load_flight(p)
        f["cached"] = True
        return f
    f = fly_circuit(board_seed, duration, rate_hz)
    save_flight(p, f)
    return f


def _fly_variant(model, seed, duration, rate_hz, terms, budget_s):
    return fly_model(model, seed, duration, rate_hz, budget_s=budget_s, terms=terms)


def _fly_given(path, seed, duration, rate_hz, budget_s):
    return fly_model(path, seed, duration, rate_hz, budget_s=budget_s, terms="iid")


def _ranges():
    from circuitqp.control.crazyflie import accel_bounds
    from circuitqp.control.scenario import fig5_scenario
    b = accel_bounds(fig5_scenario(duration=1.0).params)
    return (b.mu_max - b.mu_min).tolist()


def validate_model(boards: int, seed: int = 0, duration: float = 20.0, out: str | None = None,
                   rate_hz: float = 1000.0, error_model: str | None = None, scheduler: str = "processes",
                   workers: int = 2, variants=VARIANTS, command: str | None = None,
                   cache: str | None = None, calibration_boards: int = 10, calibration_seed: int = CAL_SEED,
                   set_variants=SET_VARIANTS) -> dict:
    """Fly ``boards`` boards (part seeds seed .. seed + boards - 1, ``analog-circuit``) and, for each model
    variant of ``variants``, the error model fitted on the OTHER boards' flights (leave-one-out,
    :func:`circuitqp.errormodel.fit_flight_error_model`) with flight seed seed + i; with ``error_model`` (a JSON
    file, e.g. the one ``circuitqp report`` writes) also that model as given ("report", iid per step). Compare
    every variant with the circuit (:func:`compare`). ``out``: write DIR/report.md, summary.json, flights.json,
    error_model.json (fitted on all boards), barrier_margin.png — all or nothing. ``cache``: a folder where each
    circuit flight is recorded as it finishes (:func:`save_flight`) and from which a re-run resumes (the flights
    are deterministic in board seed, duration and rate; ``summary["cached_flights"]`` counts the reused ones).
    The per-active-set model (``set_variants``, :func:`circuitqp.errormodel.fit_set_error_model`) is fitted from
    ``calibration_boards`` other boards (part seeds ``calibration_seed`` ..) answering the QP sequence of the
    exact-solver flight (:func:`replay_board`), not from any validated flight; it is the model written as
    DIR/error_model.json, and the first of its variants that passes is ``summary["needed"]`` (the flight-fitted
    ladder's is ``summary["needed_flight_fitted"]``). Returns the summary."""
    from circuitqp.errormodel import ErrorModel, fit_flight_error_model, fit_set_error_model
    check_args(boards, seed, duration, rate_hz, min_boards=2)
    if scheduler not in SCHEDULERS:
        raise ValidateError(f"--scheduler {scheduler!r}: use one of {', '.join(SCHEDULERS)}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValidateError(f"--workers {workers!r}: need an integer >= 1")
    if set_variants and (isinstance(calibration_boards, bool) or not isinstance(calibration_boards, (int, np.integer))
                         or calibration_boards < 2):
        raise ValidateError(f"--calibration-boards {calibration_boards!r}: need an integer >= 2")
    if isinstance(calibration_seed, bool) or not isinstance(calibration_seed, (int, np.integer)) or \
            calibration_seed < 0 or calibration_seed < seed + boards and calibration_seed + calibration_boards > seed:
        raise ValidateError(f"--calibration-seed {calibration_seed!r}: need an integer >= 0 whose boards "
                            f"({calibration_boards}) do not overlap the validated boards {seed}..{seed + boards - 1}")
    from circuitqp.errormodel import SET_TERMS
    for v in set_variants:
        if "set" not in v or any(t not in SET_TERMS for t in v):
            raise ValidateError(f"set variant {v!r}: terms must be 'set' plus a subset of {SET_TERMS}")
    from circuitqp.errormodel import TERMS
    for v in variants:
        if tuple(v) != ("iid",) and any(t not in TERMS for t in v):
            raise ValidateError(f"variant {v!r}: terms must be 'iid' or a subset of {TERMS}")
    if error_model is not None:
        import os
        if not os.path.isfile(str(error_model)):
            raise ValidateError(f"--error-model {error_model!r}: no such file")
        given = ErrorModel.load(str(error_model))          # ErrorModelError (exit 2) when unreadable
        if given.n < 3:
            raise ValidateError(f"--error-model {error_model!r}: {given.n} outputs, need the 3 mu_qp outputs")
    if out is not None:
        from circuitqp.fileio import check_output_dir
        check_output_dir(out, "--out")
    if cache is not None:
        import os
        from circuitqp.fileio import check_output_dir
        check_output_dir(cache, "--cache")
        os.makedirs(cache, exist_ok=True)
    ranges = _ranges()
    t0 = time.perf_counter()
    seeds = [int(seed) + i for i in range(boards)]
    circuit = _compute(_fly_circuit_cached, [(s, duration, rate_hz, cache) for s in seeds], scheduler, workers)
    t_circ = time.perf_counter() - t0
    loo = [fit_flight_error_model(circuit, out_range=ranges, exclude=(s,)) for s in seeds]   # leave-one-out
    models = {}
    for v in variants:
        terms = "iid" if tuple(v) == ("iid",) else tuple(v)
        jobs = [(loo[i], s, duration, rate_hz, terms, circuit[i]["budget_s"]) for i, s in enumerate(seeds)]
        models[variant_name(v)] = _compute(_fly_variant, jobs, scheduler, workers)
    cal_seeds = [int(calibration_seed) + i for i in range(calibration_boards)] if set_variants else []
    t1 = time.perf_counter()
    cal = _compute(_replay_cached, [(s, duration, rate_hz, cache) for s in cal_seeds], scheduler, workers)
    t_cal = time.perf_counter() - t1
    set_model = None
    if cal:
        set_model = fit_set_error_model(cal, out_range=ranges, adc_step=adc_step(), provenance={
            "calibration_boards": cal_seeds, "duration_s": duration, "rate_hz": rate_hz, "command": command,
            "design": design_name(), "design_tag": design_tag(),
            "source": "calibration boards' answers to the exact-solver flight's QP sequence (replay_board)"})
    for v in set_variants:
        jobs = [(set_model, s, duration, rate_hz, tuple(v), circuit[i]["budget_s"]) for i, s in enumerate(seeds)]
        models[variant_name(v)] = _compute(_fly_variant, jobs, scheduler, workers)
    if error_model is not None:
        models["report"] = _compute(_fly_given, [(str(error_model), s, duration, rate_hz, circuit[i]["budget_s"])
                                                 for i, s in enumerate(seeds)], scheduler, workers)
    comps = {k: compare(circuit, m, ranges) for k, m in models.items()}
    ladder = [variant_name(v) for v in variants]
    set_ladder = [variant_name(v) for v in set_variants]
    needed_flight = next((k for k in ladder if comps[k]["ok"]), None)
    needed = next((k for k in set_ladder if comps[k]["ok"]), None)
    full = fit_flight_error_model(circuit, out_range=ranges,
                                  provenance={"boards": seeds, "duration_s": duration, "rate_hz": rate_hz,
                                              "command": command})
    st = np.concatenate([f["settling_s"] for f in circuit])
    summary = {"boards": boards, "seed": seed, "board_seeds": seeds, "duration_s": duration, "rate_hz": rate_hz,
               "budget_s": circuit[0]["budget_s"], "ranges": ranges, "tolerance": TOL, "lags": list(LAGS),
               "variants": ladder + set_ladder + (["report"] if error_model is not None else []),
               "flight_fitted_variants": ladder, "set_variants": set_ladder,
               "needed_flight_fitted": needed_flight, "calibration_seeds": cal_seeds,
               "calibration_wall_s": t_cal, "cached_replays": sum(bool(f.get("cached")) for f in cal),
               "calibration_rejected": [int(np.sum(f["rejected"])) for f in cal],
               "design": design_name(), "design_tag": design_tag(),
               "set_model": None if set_model is None else set_model.structure,
               "comparison": {k: {"ok": c["ok"], "distribution": c["distribution"]} for k, c in comps.items()},
               "needed": needed, "error_model_given": None if error_model is None else str(error_model),
               "fitted_model": full.structure, "circuit_wall_s": t_circ, "wall_s": time.perf_counter() - t0,
               "settling": _settle_stats(st), "command": command,
               "cached_flights": sum(bool(f.get("cached")) for f in circuit),
               "circuit_flight_wall_s": [float(f["wall_s"]) for f in circuit]}
    per = [{"board": s, "circuit": comps[(ladder or set_ladder)[-1]]["per_board"][i]["circuit"],
            **{k: comps[k]["per_board"][i]["model"] for k in comps}} for i, s in enumerate(seeds)]
    summary["per_board"] = per
    summary["table_i"] = table_i(circuit)
    if out is not None:
        write_outputs(out, summary, circuit, models, set_model if set_model is not None else full)
    summary["_flights"] = {"circuit": circuit, "models": models}     # in-memory only (not written)
    return summary


def table_i(circuit: list, quantiles=(0.95, 0.99)) -> dict:
    """Table I's hybrid row per board from its flight's simulated per-step settling
    (:func:`circuitqp.control.timing.table_i_from_board`: arithmetic + digipot SPI + DAC + settling quantile +
    ADC, settling counted once, no calibrated term): {"paper_ms", "per_board": [{board, q: {time_ms, loop_hz,
    max_hz}}], "pooled": the same over all boards' steps}. A quantile that falls on a step that did not settle by
    the ADC sample is None (no safe rate from it)."""
    from circuitqp.control.timing import PAPER_HYBRID_S, table_i_from_board

    def row(st):
        out = {}
        for q in quantiles:
            r = table_i_from_board(st, quantile=q)
            out[f"p{round(q * 100):d}"] = {"time_ms": r["time_ms"], "loop_hz": r["loop_hz"], "max_hz": r["max_hz"],
                                           "settle_ms": r["breakdown_ms"]["settle"],
                                           "interface_ms": None if r["time_ms"] is None else
                                           r["time_ms"] - (r["breakdown_ms"]["settle"] or 0.0)}
        return out
    per = [{"board": int(f["seed"]), **row(f["settling_s"])} for f in circuit]
    pooled = row(np.concatenate([f["settling_s"] for f in circuit]))
    return {"paper_ms": PAPER_HYBRID_S * 1e3, "per_board": per, "pooled": pooled, "quantiles": list(quantiles)}


def _settle_stats(st) -> dict:
    st = np.asarray(st, float)
    fin = st[np.isfinite(st)]
    q = lambda p: float(np.quantile(fin, p)) if fin.size else None
    return {"steps": int(st.size), "settled": int(fin.size), "not_settled": int(st.size - fin.size),
            "median": q(0.5), "p95": q(0.95), "p99": q(0.99), "max": float(fin.max()) if fin.size else None}


def _json(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, (np.bool_,)):
        return bool(o)
    raise TypeError(type(o).__name__)


def write_outputs(out: str, summary: dict, circuit: list, models: dict, full_model) -> list:
    """Write DIR (replaced as a whole, :func:`circuitqp.fileio.atomic_replace_dir`): report.md, summary.json,
    error_model.json (``full_model``: the per-active-set model when one was fitted; the flight-fitted structure is
    ``summary["fitted_model"]``), barrier_margin.png."""
    import json
    from circuitqp.fileio import atomic_replace_dir
    files = {"summary.json": json.dumps(summary, indent=1, default=_json) + "\n",
             "error_model.json": json.dumps(full_model.to_json(), indent=1) + "\n",
             "barrier_margin.png": plot_png(circuit, models, summary),
             "report.md": markdown(summary, "barrier_margin.png")}
    return atomic_replace_dir(out, files)


def _main_variant(summary: dict) -> str:
    """The variant shown in the plot and the per-board table: the first per-active-set variant that passes
    (``summary["needed"]``), else the full per-active-set model when flown, else the last flight-fitted variant."""
    if summary.get("needed") and summary["needed"] in summary.get("variants", [summary["needed"]]):
        return summary["needed"]
    sv = summary.get("set_variants") or []
    if sv:
        return sv[-1]
    fv = summary.get("flight_fitted_variants") or summary["variants"]
    return fv[-1] if fv else summary["variants"][-1]


def plot_png(circuit: list, models: dict, summary: dict) -> bytes:
    """PNG: barrier margin min_k B_k vs time of every circuit flight and of the full model's flights (top), and
    board 0's mu_qp error series, circuit vs model (bottom)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from circuitqp.fileio import figure_png
    from circuitqp.names import safe_text
    key = _main_variant(summary)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 6.5))
    for i, f in enumerate(circuit):
        ax.plot(f["t"], f["barrier_min"], color="tab:blue", lw=0.6, alpha=0.6, label="circuit" if i == 0 else None)
    for i, f in enumerate(models[key]):
        ax.plot(f["t"], f["barrier_min"], color="tab:orange", lw=0.6, alpha=0.6, ls="--",
                label=f"model {key}" if i == 0 else None)
    ax.axhline(0.0, color="r", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("barrier margin min_k B_k")
    ax.set_yscale("symlog", linthresh=0.05)
    ax.legend(fontsize=7)
    ax.set_title(safe_text(f"Fig. 5 flights, {summary['boards']} boards: circuit vs model {key}", limit=90))
    f0, m0 = circuit[0], models[key][0]
    tc = np.arange(f0["err"].shape[0]) / summary["rate_hz"]
    ax2.plot(tc, f0["err"][:, 2], color="tab:blue", lw=0.7, label=f"circuit board {f0['seed']}")
    ax2.plot(np.arange(m0["err"].shape[0]) / summary["rate_hz"], m0["err"][:, 2], color="tab:orange", lw=0.7,
             ls="--", label=f"model flight {m0['seed']}")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("mu_qp,z error (m/s^2)")
    ax2.legend(fontsize=7)
    ax2.set_title(safe_text("z output solver error per control step - gaps where the exact QP is infeasible",
                            limit=90))
    fig.tight_layout()
    return figure_png(fig, dpi=90)


def _f(v, fmt=".4g"):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)


def markdown(summary: dict, plot: str) -> str:
    """DIR/report.md: the distribution table per model variant, the per-board table, the plot."""
    s = summary
    lines = [f"# Error model in closed loop: {s['boards']} boards, Fig. 5, {s['duration_s']:g} s at "
             f"{s['rate_hz']:g} Hz", ""]
    if s.get("command"):
        lines += [f"Command: `{s['command']}`", ""]
    lines += [f"Boards (part seeds) {s['board_seeds'][0]}..{s['board_seeds'][-1]} fly `analog-circuit`; each model "
              f"flight i uses the model fitted on the other {s['boards'] - 1} boards' flights (leave-one-out) with "
              f"flight seed {s['board_seeds'][0]} + i. Same computation delay ({s['budget_s'] * 1e3:.3f} ms) and the "
              "same MCU answer check (0.5 m/s^2) in both.", "",
              f"Tolerance: colliding flights equal; min barrier, min distance, tracking RMS and fallback steps: "
              f"|mean difference| <= {s['tolerance']['spread_factor']:g} x the larger seed-to-seed standard "
              f"deviation; mu_qp error RMS: median ratio model/circuit in {s['tolerance']['err_rms_ratio']}; error "
              f"autocorrelation at lags {s['lags']} steps: |mean difference| <= {s['tolerance']['autocorr_abs']:g}.",
              "", f"Board design: `BoardConfig()` = **{s.get('design', 'n/a')}** (tag {s.get('design_tag', 'n/a')}).",
              "", "Per-active-set variants (`set...`): fitted from the answers of calibration boards "
              f"{_seed_range(s.get('calibration_seeds'))} (disjoint from the validated boards) to the QP sequence of "
              "the exact-solver flight, open loop (`replay_board`); no validated flight enters them. Flight-fitted "
              "variants (`iid` .. `state+board+ar1+sat`): leave-one-out fits of the other validated boards' flights.",
              "", f"**Terms needed (per-active-set model): {s['needed'] or 'none of the variants passes'}**; "
              f"flight-fitted ladder: {s.get('needed_flight_fitted') or 'none passes'}", "",
              "| criterion | circuit | " + " | ".join(s["variants"]) + " |",
              "|---|---|" + "---|" * len(s["variants"])]
    comp = s["comparison"]
    first = comp[s["variants"][0]]["distribution"]
    for crit in first:
        c = first[crit]["circuit"]
        cell_c = str(c) if not isinstance(c, dict) else f"{_f(c['mean'])} ± {_f(c['std'])}"
        cells = []
        for v in s["variants"]:
            d = comp[v]["distribution"][crit]
            m = d["model"]
            val = str(m) if not isinstance(m, dict) else f"{_f(m['mean'])} ± {_f(m['std'])}"
            if crit == "err_rms":
                val = f"median ratio {_f(d['ratio'], '.3g')}"
            cells.append(f"{val} {'ok' if d['ok'] else '**FAIL**'}")
        if crit == "err_rms":
            cell_c = f"median {_f(c['median'])} m/s^2"
        lines.append(f"| {crit} | {cell_c} | " + " | ".join(cells) + " |")
    lines.append("| all criteria | | " + " | ".join("**pass**" if comp[v]["ok"] else "fail" for v in s["variants"])
                 + " |")
    st = s["settling"]
    lines += ["", f"Board settling per step (all {st['steps']} steps of all boards): median {_f(st['median'])} s, "
              f"p95 {_f(st['p95'])} s, p99 {_f(st['p99'])} s, {st['not_settled']} not settled by the ADC sample.",
              "", "## Per board", "", "| board | circuit: collisions, min B, err RMS, autocorr lag 1/10/100 | "
              f"model {_main_variant(s)}: same |", "|---|---|---|"]
    key = _main_variant(s)
    row = lambda q: (f"{q['collisions']}, {_f(q['min_barrier'])}, {_f(q['err_rms'])}, "
                     + "/".join(_f(q['autocorr'][L], '.2f') for L in s["lags"]))
    for p in s["per_board"]:
        lines.append(f"| {p['board']} | {row(p['circuit'])} | {row(p[key])} |")
    ti = s.get("table_i")
    if ti:
        lines += ["", "## Table I from the simulation", "",
                  f"Hybrid step time = arithmetic + circuit parameters + digipot SPI (all rheostats written) + DAC "
                  f"I2C + the board's simulated settling quantile over its flight's steps + ADC "
                  f"(`control.timing.table_i_from_board`; settling counted once). Paper: {ti['paper_ms']:g} ms.", "",
                  "| board | p95: step time ms, highest loop rate Hz | p99: step time ms, highest loop rate Hz |",
                  "|---|---|---|"]
        cell = lambda r: f"{_f(r['time_ms'])} ms, {r['loop_hz'] if r['loop_hz'] is not None else 'none'}"
        for r in ti["per_board"] + [{"board": "all steps of all boards", **ti["pooled"]}]:
            lines.append(f"| {r['board']} | {cell(r['p95'])} | {cell(r['p99'])} |")
    fm = s["fitted_model"]
    lines += ["", "## Fitted model (all boards; `error_model.json`)", "",
              "| output | gain | board gain std | bias | board bias std | residual std | AR(1) phi | boards active |",
              "|---|---|---|---|---|---|---|---|"]
    for j in range(len(fm["gain"])):
        lines.append(f"| {j} | {_f(fm['gain'][j])} | {_f(fm['board_gain_std'][j])} | {_f(fm['bias'][j])} | "
                     f"{_f(fm['board_bias_std'][j])} | {_f(float(np.sqrt(fm['cov'][j][j])))} | {_f(fm['phi'][j])} | "
                     f"{fm['boards_per_output'][j]} |")
    sm = s.get("set_model")
    if sm:
        lines += ["", "## Per-active-set model (`error_model.json`)", "",
                  "Key: `B` a CBF row active, `L` the CLF row active, then per mu_qp output x, y, z `u`/`l` at its "
                  "upper/lower bound. e = J [x_exact; multipliers; 1] per set; rows mu_z and delta of the mean map J "
                  "(the x_exact and constant columns; the multiplier columns are in `error_model.json`), their board "
                  "spread, and the residual spread. Terms: `board` = the board's own map drawn once per flight, `adc` "
                  "= the answer on the board's ADC readout grid, `ar1` = AR(1) residual.", "",
                  "| set | steps | boards | J(mu_z) [x, y, z, delta, 1] | J(delta) [x, y, z, delta, 1] | board sd of "
                  "J(mu_z) z/1 | residual sd mu_z, delta |", "|---|---|---|---|---|---|---|"]
        for k, v in sorted(sm["sets"].items(), key=lambda kv: -kv[1]["steps"]):
            J, Js, r = np.asarray(v["J"]), np.asarray(v["J_std"]), v["res_std"]
            row = lambda a: ", ".join(_f(float(x), ".3g") for x in list(a[:4]) + [a[-1]])
            lines.append(f"| `{k}` | {v['steps']} | {v['boards']} | {row(J[2])} | {row(J[3])} | "
                         f"{_f(float(Js[2, 2]), '.3g')} / {_f(float(Js[2, -1]), '.3g')} | {_f(r[2], '.3g')}, "
                         f"{_f(r[3], '.3g')} |")
        lines += ["", f"AR(1) phi of the residual (x, y, z, delta): {', '.join(_f(p, '.3g') for p in sm['phi'])}."]
    lines += ["", f"![barrier margin]({plot})", ""]
    return "\n".join(lines)


def _seed_range(seeds) -> str:
    if not seeds:
        return "(none)"
    return f"{seeds[0]}..{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
