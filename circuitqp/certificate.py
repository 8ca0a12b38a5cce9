"""KKT answer certificates against the original QP, in its own units.

    cert = certify(qp, x, y_ineq, y_eq, y_lb, y_ub, reference_x=x_ref)
    cert.ok, cert.failures, cert.as_dict()
    cert.raise_if_failed()            # CertificateError (CLI exit code 4) naming the condition and the row

The QP is ``min 1/2 x'Hx + f'x  s.t.  A_ineq x <= b_ineq, A_eq x = b_eq, lb <= x <= ub`` (circuitqp.qp.QP; rows with
``b_ineq = +inf`` and infinite bounds are vacuous). Multiplier convention (the one casadi's conic interface uses,
with its ``lam_x`` split into ``y_ub - y_lb``)::

    H x + f + A_ineq' y_ineq + A_eq' y_eq + y_ub - y_lb = 0,    y_ineq, y_lb, y_ub >= 0.

Every figure is dimensionless (relative to the size of the terms it is made of, so a QP in other units gets the
same figures; see docs/reliability.md, "Certificates"):

* primal infeasibility: max over rows of violation_i / s_i, ``s_i = max(|a_i|_1 |x|_inf, |b_i|)`` (the largest
  magnitude row i's terms can have at this answer's scale; bounds: ``max(|x|_inf, |bound_j|)``), i.e. a
  violation measured as a move of x relative to |x|_inf;
* stationarity: ``|r|_inf / S`` with r the residual above and S the largest term magnitude
  ``max(| |H||x| |_inf, |f|_inf, | |A_ineq|'|y| |_inf, | |A_eq|'|y_eq| |_inf, |y_lb|_inf, |y_ub|_inf)``;
* dual infeasibility: max over inequality rows and bounds of ``max(0, -y_i) * |a_i|_1 / S`` (the force a wrong-sign
  multiplier contributes, relative to S);
* complementarity: max over inequality rows and bounds of ``(|y_i| |a_i|_1 / S) * (|slack_i| / s_i)``;
* relative error (when ``reference_x`` is given): ``|x - x_ref|_inf / max(|x_ref|_inf, |x|_inf)``.

When no multipliers are given, they are estimated by non-negative least squares on the rows that are (nearly)
active at x (``duals_source`` says so); a wrong x then fails stationarity or complementarity instead.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from circuitqp.errors import CertificateError, InputError

CONDITIONS = ("primal_infeasibility", "stationarity", "dual_infeasibility", "complementarity", "rel_error")

# Default tolerance (dimensionless, every condition) per engine; docs/reliability.md "Certificates" says why.
ENGINE_TOL = {"ideal": 1e-8, "ngspice": 1e-5, "transient": 1e-6, "transient-opamp": 1e-3, "montecarlo": 1e-2}
TINY = 1e-300


def default_tol(engine: str = "ideal") -> dict:
    """Per-condition tolerances {condition: tol} for answers of ``engine`` ("ideal", "ngspice", "transient" (ideal
    realization), "transient-opamp" (op-amp NIC realization), "montecarlo"); the reasons are in
    docs/reliability.md, "Certificates". No allowance is made for the paper Hessian method's stated O(1/d) error:
    its answers are off by that much and fail unless the caller passes a wider ``tol`` on purpose."""
    if engine not in ENGINE_TOL:
        raise InputError(f"certificate engine {engine!r}: use one of {sorted(ENGINE_TOL)}")
    return {c: ENGINE_TOL[engine] for c in CONDITIONS}


def _tol_dict(tol) -> dict:
    if tol is None:
        return default_tol("ideal")
    if isinstance(tol, dict):
        out = default_tol("ideal")
        bad = set(tol) - set(CONDITIONS)
        if bad:
            raise InputError(f"certificate tolerance: unknown condition(s) {sorted(bad)}; use {list(CONDITIONS)}")
        out.update({k: _float(v, k) for k, v in tol.items()})
    else:
        out = {c: _float(tol, c) for c in CONDITIONS}
    for k, v in out.items():
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"certificate tolerance {k} = {v}: must be a positive finite number")
    return out


def _float(v, what: str) -> float:
    if isinstance(v, bool):
        raise InputError(f"certificate tolerance {what} = {v!r}: must be a positive finite number")
    try:
        return float(v)
    except (TypeError, ValueError):
        raise InputError(f"certificate tolerance {what} = {v!r}: must be a positive finite number") from None


@dataclass
class Certificate:
    """KKT figures of one answer (dimensionless; see the module docstring). ``failures``: one dict per failed
    condition {condition, index, where, value, tol, count} (worst entry; ``count`` entries exceed ``tol``);
    ``duals_source``: where the multipliers came from ("given", "circuit", "least-squares ...")."""

    ok: bool
    primal_infeasibility: float
    stationarity: float
    dual_infeasibility: float
    complementarity: float
    rel_error: float | None
    failures: list
    tol: dict
    duals_source: str = "given"
    objective: float | None = None
    meta: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """JSON-safe dict (non-finite figures as strings "inf"/"nan")."""
        def num(v):
            if v is None:
                return None
            v = float(v)
            return v if np.isfinite(v) else str(v)
        return {"ok": bool(self.ok), "primal_infeasibility": num(self.primal_infeasibility),
                "stationarity": num(self.stationarity), "dual_infeasibility": num(self.dual_infeasibility),
                "complementarity": num(self.complementarity), "rel_error": num(self.rel_error),
                "objective": num(self.objective), "tol": {k: float(v) for k, v in self.tol.items()},
                "duals_source": self.duals_source,
                "failures": [{**f, "value": num(f["value"]), "tol": float(f["tol"])} for f in self.failures],
                **({"meta": self.meta} if self.meta else {})}

    def message(self) -> str:
        """'answer failed its certificate: <condition> at <where> = <value> > <tol>' (first failure), or 'ok'."""
        if self.ok:
            return "answer passed its certificate"
        f = self.failures[0]
        more = f" ({len(self.failures) - 1} more condition(s) failed)" if len(self.failures) > 1 else ""
        return (f"answer failed its certificate: {f['condition']} at {f['where']} = {f['value']:.3g} > "
                f"{f['tol']:.3g}{more}")

    def raise_if_failed(self) -> "Certificate":
        """Return self when ok, else raise :class:`CertificateError` (exit code 4) with :meth:`message`."""
        if not self.ok:
            raise CertificateError(self.message(), certificate=self)
        return self


def _vec(v, n, name, default=0.0):
    if v is None:
        return np.full(n, default, dtype=float)
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size != n:
        from circuitqp.errors import ShapeError
        raise ShapeError(f"certify: {name} has {a.size} entries, expected {n}")
    return a


def _labels(kind: str, i: int) -> str:
    return {"ineq": f"A_ineq row {i}", "eq": f"A_eq row {i}", "lb": f"lower bound of x{i}",
            "ub": f"upper bound of x{i}", "x": f"x{i}", "all": f"x{i}"}[kind]


def estimate_duals(qp, x, active_rel: float = 1e-4):
    """Multipliers (y_ineq (p,), y_eq (q,), y_lb (n,), y_ub (n,)) minimizing the stationarity residual at ``x`` over
    the rows whose relative slack is <= ``active_rel`` (all equality rows), with y >= 0 on inequality rows and
    bounds (bounded least squares: dense BVLS up to 2000 unknowns, else the sparse LSMR-based 'trf'). Inactive
    rows get 0."""
    from scipy.optimize import lsq_linear
    x = np.asarray(x, dtype=float)
    n, p, q = qp.n, qp.p, qp.q
    xs = float(np.abs(x).max(initial=0.0))
    absA = abs(qp.A_ineq)
    ax = qp.A_ineq @ x if p else np.zeros(0)
    s_in = np.maximum(np.asarray(absA.sum(axis=1)).reshape(-1) * xs,
                      np.where(np.isfinite(qp.b_ineq), np.abs(qp.b_ineq), 0.0)) if p else np.zeros(0)
    act_in = np.isfinite(qp.b_ineq) & (qp.b_ineq - ax <= active_rel * np.maximum(s_in, TINY)) if p else \
        np.zeros(0, bool)
    sb_lo = np.maximum(xs, np.where(np.isfinite(qp.lb), np.abs(qp.lb), 0.0))
    sb_hi = np.maximum(xs, np.where(np.isfinite(qp.ub), np.abs(qp.ub), 0.0))
    act_lb = np.isfinite(qp.lb) & (x - qp.lb <= active_rel * np.maximum(sb_lo, TINY))
    act_ub = np.isfinite(qp.ub) & (qp.ub - x <= active_rel * np.maximum(sb_hi, TINY))
    ii, jl, ju = np.flatnonzero(act_in), np.flatnonzero(act_lb), np.flatnonzero(act_ub)
    eye = sp.identity(n, format="csr")
    cols = [qp.A_ineq[ii].T, qp.A_eq.T, -eye[:, jl], eye[:, ju]]
    M = sp.hstack(cols).tocsr()
    g = qp.H @ x + qp.f
    y_ineq, y_eq, y_lb, y_ub = np.zeros(p), np.zeros(q), np.zeros(n), np.zeros(n)
    if M.shape[1]:
        lo = np.concatenate([np.zeros(ii.size), np.full(q, -np.inf), np.zeros(jl.size + ju.size)])
        if M.shape[1] <= 2000:
            res = lsq_linear(M.toarray(), -g, bounds=(lo, np.full(lo.size, np.inf)), method="bvls", tol=1e-14)
        else:
            res = lsq_linear(M, -g, bounds=(lo, np.full(lo.size, np.inf)), method="trf", lsmr_tol="auto", tol=1e-12)
        y = res.x
        k = 0
        y_ineq[ii] = y[k:k + ii.size]
        k += ii.size
        y_eq[:] = y[k:k + q]
        k += q
        y_lb[jl] = y[k:k + jl.size]
        k += jl.size
        y_ub[ju] = y[k:k + ju.size]
    return y_ineq, y_eq, y_lb, y_ub


def certify(qp, x, y_ineq=None, y_eq=None, y_lb=None, y_ub=None, reference_x=None, tol=None,
            duals_source: str | None = None) -> Certificate:
    """KKT certificate of the answer ``x`` (n,) with multipliers y_ineq (p,), y_eq (q,), y_lb (n,), y_ub (n,)
    (sign convention and figures: module docstring) against ``qp``; ``reference_x`` (n,) adds the relative error.
    When every multiplier is None they are estimated (:func:`estimate_duals`). ``tol``: one float for every
    condition, a {condition: float} dict (others default), or None (the ideal engine's 1e-8). A non-finite x fails
    every condition. Returns a :class:`Certificate`; it never raises for a bad answer (see raise_if_failed)."""
    tols = _tol_dict(tol)
    n, p, q = qp.n, qp.p, qp.q
    x = _vec(x, n, "x")
    if reference_x is not None:
        reference_x = _vec(reference_x, n, "reference_x")
    if not np.all(np.isfinite(x)):
        j = int(np.flatnonzero(~np.isfinite(x))[0])
        fails = [{"condition": c, "index": j, "where": f"x{j}", "value": float("inf"), "tol": tols[c], "count": 1}
                 for c in CONDITIONS if c != "rel_error" or reference_x is not None]
        return Certificate(False, np.inf, np.inf, np.inf, np.inf, None if reference_x is None else np.inf, fails,
                           tols, duals_source or "none")
    if all(v is None for v in (y_ineq, y_eq, y_lb, y_ub)):
        y_ineq, y_eq, y_lb, y_ub = estimate_duals(qp, x, active_rel=max(np.sqrt(tols["complementarity"]), 1e-6))
        src = duals_source or "least-squares estimate on the active set (no multipliers given)"
    else:
        src = duals_source or "given"
    y_ineq, y_eq = _vec(y_ineq, p, "y_ineq"), _vec(y_eq, q, "y_eq")
    y_lb, y_ub = _vec(y_lb, n, "y_lb"), _vec(y_ub, n, "y_ub")
    fin_in, fin_lb, fin_ub = np.isfinite(qp.b_ineq), np.isfinite(qp.lb), np.isfinite(qp.ub)
    # multipliers of vacuous rows/bounds must be 0: count them as dual infeasibility (force on nothing)
    xs = float(np.abs(x).max(initial=0.0))
    ax = np.asarray(qp.A_ineq @ x).reshape(-1)
    absx = np.abs(x)
    absA_in, absA_eq = abs(qp.A_ineq), abs(qp.A_eq)
    rown_in = np.asarray(absA_in.sum(axis=1)).reshape(-1)
    # ---- primal -------------------------------------------------------------------------------------------
    groups = []     # (kind, relative violation array)
    b_in = np.where(fin_in, qp.b_ineq, 0.0)
    s_in = np.maximum(rown_in * xs, np.abs(b_in))
    slack_in = np.where(fin_in, b_in - ax, np.inf)
    groups.append(("ineq", np.where(fin_in, np.maximum(-slack_in, 0.0), 0.0) / np.maximum(s_in, TINY)))
    ex = np.asarray(qp.A_eq @ x).reshape(-1) - qp.b_eq
    s_eq = np.maximum(np.asarray(absA_eq.sum(axis=1)).reshape(-1) * xs, np.abs(qp.b_eq))
    groups.append(("eq", np.abs(ex) / np.maximum(s_eq, TINY)))
    lbv, ubv = np.where(fin_lb, qp.lb, 0.0), np.where(fin_ub, qp.ub, 0.0)
    s_lb, s_ub = np.maximum(xs, np.abs(lbv)), np.maximum(xs, np.abs(ubv))
    slack_lb = np.where(fin_lb, x - lbv, np.inf)
    slack_ub = np.where(fin_ub, ubv - x, np.inf)
    groups.append(("lb", np.where(fin_lb, np.maximum(-slack_lb, 0.0), 0.0) / np.maximum(s_lb, TINY)))
    groups.append(("ub", np.where(fin_ub, np.maximum(-slack_ub, 0.0), 0.0) / np.maximum(s_ub, TINY)))
    # ---- stationarity -------------------------------------------------------------------------------------
    r = qp.H @ x + qp.f + qp.A_ineq.T @ y_ineq + qp.A_eq.T @ y_eq + y_ub - y_lb
    terms = [abs(qp.H) @ absx, np.abs(qp.f), absA_in.T @ np.abs(y_ineq), absA_eq.T @ np.abs(y_eq),
             np.abs(y_lb), np.abs(y_ub)]
    S = max(float(np.max(t, initial=0.0)) for t in terms)
    S = max(S, TINY)
    stat = np.abs(r) / S
    # ---- dual feasibility & complementarity ---------------------------------------------------------------
    dual = [("ineq", np.where(fin_in, np.maximum(-y_ineq, 0.0), np.abs(y_ineq)) * rown_in / S),
            ("lb", np.where(fin_lb, np.maximum(-y_lb, 0.0), np.abs(y_lb)) / S),
            ("ub", np.where(fin_ub, np.maximum(-y_ub, 0.0), np.abs(y_ub)) / S)]
    def fin(v, m):
        return np.abs(np.where(m, v, 0.0))
    comp = [("ineq", np.abs(y_ineq) * rown_in / S * fin(slack_in, fin_in) / np.maximum(s_in, TINY)),
            ("lb", np.abs(y_lb) / S * fin(slack_lb, fin_lb) / np.maximum(s_lb, TINY)),
            ("ub", np.abs(y_ub) / S * fin(slack_ub, fin_ub) / np.maximum(s_ub, TINY))]
    rel = None
    if reference_x is not None:
        den = max(float(np.abs(reference_x).max(initial=0.0)), xs)
        d = np.abs(x - reference_x)
        rel_vec = d / den if den > 0 else np.where(d > 0, np.inf, 0.0)
    failures, figures = [], {}
    for cond, grp in (("primal_infeasibility", groups), ("stationarity", [("x", stat)]),
                      ("dual_infeasibility", dual), ("complementarity", comp),
                      ("rel_error", [("all", rel_vec)] if reference_x is not None else [])):
        if not grp:
            continue
        t = tols[cond]
        worst, where, idx, count = 0.0, None, None, 0
        for kind, v in grp:
            if not v.size:
                continue
            count += int(np.sum(v > t))
            k = int(np.argmax(v))
            if where is None or v[k] > worst:
                worst, where, idx = float(v[k]), _labels(kind, k), k
        figures[cond] = worst
        if worst > t:
            failures.append({"condition": cond, "index": idx, "where": where, "value": worst, "tol": t,
                             "count": count})
    meta = {}
    if reference_x is not None:
        rel = figures["rel_error"]
        meta = _alternative_optimum(qp, x, reference_x, failures, tols)
        if meta:
            failures = [f for f in failures if f["condition"] != "rel_error"]
    return Certificate(ok=not failures, primal_infeasibility=figures.get("primal_infeasibility", 0.0),
                       stationarity=figures.get("stationarity", 0.0),
                       dual_infeasibility=figures.get("dual_infeasibility", 0.0),
                       complementarity=figures.get("complementarity", 0.0), rel_error=rel, failures=failures,
                       tol=tols, duals_source=src, objective=qp.objective(x), meta=meta)


def _alternative_optimum(qp, x, reference_x, failures, tols) -> dict:
    """``{"alternative_optimum": {...}}`` when x passes every KKT condition, differs from the reference only along
    a direction the objective cannot see, i.e. x is another optimum of a QP whose optimum is not unique (an LP, a
    singular H), else ``{}``. Every optimum of a convex QP has the same gradient H x + f and the same f'x, so the
    test is ``max_j |(H d)_j| / G_j <= tol`` and ``|f'd + d'H(x + x_ref)/2| / O <= tol`` for d = x - x_ref, with
    G_j variable j's own gradient term scale (``max((|H||x|)_j, (|H||x_ref|)_j, |f_j|)``: a badly scaled variable
    whose curvature is tiny only next to the others' is not waived) and O the objective's
    (``max(|f|'|x|, |x|'|H||x|)`` at both)."""
    if any(f["condition"] != "rel_error" for f in failures) or not any(f["condition"] == "rel_error"
                                                                         for f in failures):
        return {}
    d = x - reference_x
    absH = abs(qp.H)
    ax, ar = np.abs(x), np.abs(reference_x)
    G = np.maximum(np.maximum(absH @ ax, absH @ ar), np.maximum(np.abs(qp.f), TINY))
    O = max(float(np.abs(qp.f) @ ax), float(np.abs(qp.f) @ ar), float(ax @ (absH @ ax)), float(ar @ (absH @ ar)),
            TINY)
    hres = float(np.max(np.abs(qp.H @ d) / G, initial=0.0))
    gap = abs(float(qp.f @ d) + 0.5 * float(d @ (qp.H @ (x + reference_x)))) / O
    t = min(tols["stationarity"], tols["rel_error"])
    if hres <= t and gap <= t:
        return {"alternative_optimum": {
            "hessian_residual": hres, "objective_gap": gap,
            "note": "x differs from the reference along a direction of zero curvature and zero objective change "
                    "(the optimum is not unique); x passes every KKT condition, so rel_error is reported, not "
                    "failed"}}
    return {}


def duals_from_readout(qp, readout, voltages, x, tol=None, exact: bool = True, why_not: str = ""):
    """(y_ineq, y_eq, y_lb, y_ub, source) for the answer ``x`` (n,) read through ``readout`` (a netlist Readout) from
    ``voltages`` ({node: V}). Uses the readout's dual map (row centre voltages) when ``exact`` and the map and
    every node it reads are there; otherwise a least-squares estimate on the active set (:func:`estimate_duals`),
    with ``source`` saying why (``why_not`` names the reason when ``exact`` is False)."""
    n = qp.n
    groups = None
    if not exact:
        source = f"least-squares estimate on the active set ({why_not or 'circuit multipliers not exact'})"
    elif readout is None or not readout.duals:
        source = "least-squares estimate on the active set (the readout has no dual map)"
    else:
        try:
            groups = readout.apply_duals(voltages)
            source = "circuit (row centre voltages through the dual readout map)"
        except KeyError as exc:
            source = f"least-squares estimate on the active set (voltages lack node {exc})"
    if groups is not None:
        fixed = groups.get("fixed", np.zeros(n))
        return (groups.get("ineq", np.zeros(qp.p)), groups.get("eq", np.zeros(qp.q)),
                groups.get("lb", np.zeros(n)) + np.maximum(-fixed, 0.0),
                groups.get("ub", np.zeros(n)) + np.maximum(fixed, 0.0), source)
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)):
        return np.zeros(qp.p), np.zeros(qp.q), np.zeros(n), np.zeros(n), source
    t = _tol_dict(tol)
    return (*estimate_duals(qp, x, active_rel=max(np.sqrt(t["complementarity"]), 1e-6)), source)


def certify_voltages(qp, readout, voltages, x=None, reference_x=None, tol=None, exact: bool = True,
                     why_not: str = ""):
    """(x, duals {"ineq", "eq", "lb", "ub"}, Certificate) of the answer a circuit gives: x = ``readout`` applied to
    ``voltages`` ({node: V}) unless ``x`` (n,) is given (e.g. after ADC quantization), multipliers from
    :func:`duals_from_readout`, certified against ``qp`` (:func:`certify`)."""
    if x is None:
        x = readout.apply(voltages)
    x = np.asarray(x, dtype=float)
    y_in, y_eq, y_lb, y_ub, source = duals_from_readout(qp, readout, voltages, x, tol, exact, why_not)
    cert = certify(qp, x, y_in, y_eq, y_lb, y_ub, reference_x=reference_x, tol=tol, duals_source=source)
    duals = {"ineq": np.asarray(y_in, float), "eq": np.asarray(y_eq, float), "lb": np.asarray(y_lb, float),
             "ub": np.asarray(y_ub, float)}
    return x, duals, cert


def certify_transient(design, result, reference_x=None, tol=None, netlist=None):
    """Answer (x, duals, certificate) of a QP transient's final value: ``design`` (circuitqp.synth.Design),
    ``result`` (a TransientResult of its netlist or of a realization of it, which keeps the array's node names),
    ``netlist``: the simulated netlist (its ``meta["realization"]["type"] == "opamp"`` selects the
    "transient-opamp" tolerance, else "transient"), unless ``tol`` is given. A run that did not complete fails
    (condition "completed"), non-finite final values fail every condition."""
    real = ((getattr(netlist, "meta", None) or {}).get("realization") or {}).get("type")
    engine = "transient-opamp" if real == "opamp" else "transient"
    final = result.final()
    ans = design.answer(final, reference_x=reference_x, tol=tol, engine=engine)
    if not getattr(result, "completed", True) and ans.certificate.ok:
        ans.certificate.ok = False
        ans.certificate.failures.append({"condition": "completed", "index": None, "where": "transient run",
                                         "value": float("inf"), "tol": 0.0, "count": 1})
    ans.certificate.meta.update({"t_final_s": float(result.time[-1]) if len(result.time) else None,
                                 "transient_engine": getattr(result, "engine", None)})
    return ans
