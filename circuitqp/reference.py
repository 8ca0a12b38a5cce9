"""Reference (digital) QP solves with casadi's ``conic``: daqp by default, qpoases as the cross-check.

daqp and qpoases are dense (n x n); above ``SPARSE_LIMIT`` variables the reference switches to casadi's sparse
interior-point plugin piqp (``ReferenceSolution.solver`` says so), whose point is then made exact by the same
active-set KKT polish (sparse LU, repaired for up to 12 rounds).

qrqp and highs are refused: both return wrong points while reporting success on some problems.
After the solver returns, the point is polished by one exact KKT solve on the solver's active set, so the
reference is accurate to rounding when the active set is right (the polish is rejected if it is not).
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.errors import InputError, SimulationError
from circuitqp.qp import QP

ALLOWED = ("daqp", "qpoases", "piqp")
DENSE_SOLVERS = ("daqp", "qpoases")
SPARSE_SOLVER = "piqp"
SPARSE_LIMIT = 2000      # n above which the dense plugins are replaced by SPARSE_SOLVER
REFUSED = {"qrqp": "returns wrong points while reporting success on some problems",
           "highs": "returns wrong points while reporting success on some problems"}


@dataclass
class ReferenceSolution:
    """x (n,), objective value, multipliers of the stacked rows [A_ineq; A_eq] (lam_a) and bounds (lam_x)."""

    x: np.ndarray
    objective: float
    solver: str
    success: bool
    status: str
    lam_a: np.ndarray = field(default=None, repr=False)
    lam_x: np.ndarray = field(default=None, repr=False)
    polished: bool = False


@contextlib.contextmanager
def _quiet():
    """Silence C-level stdout (qpOASES prints a banner)."""
    try:
        fd = os.dup(1)
    except OSError:  # pragma: no cover
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    import io
    import sys
    sys.stdout.flush()
    os.dup2(devnull, 1)
    try:
        # casadi can print through Python's sys.stdout (e.g. when the caller captured it): silence that too
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(fd, 1)
        os.close(fd)
        os.close(devnull)


def _pattern(M: sp.spmatrix) -> ca.Sparsity:
    """casadi sparsity of the nonzero pattern of M (indices sorted, as casadi requires)."""
    M = sp.csc_matrix(M)
    M.sum_duplicates()
    M.sort_indices()
    return ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())


def _options(solver: str) -> dict:
    if solver == "daqp":
        return {"error_on_fail": False}
    if solver == "qpoases":
        return {"printLevel": "none", "error_on_fail": False, "sparse": False, "schur": False}
    if solver == "piqp":
        return {"error_on_fail": False, "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "verbose": False}}
    return {"error_on_fail": False}


class ReferenceSolver:
    """Set up once for a problem structure (sparsity of H and A), then :meth:`solve` many times.

    ``structure``: a QP whose H/A sparsity patterns are reused; later QPs must have patterns contained in them."""

    def __init__(self, structure: QP, solver: str = "daqp"):
        if solver in REFUSED:
            raise InputError(f"reference solver {solver!r} refused: {REFUSED[solver]}; use one of {ALLOWED}")
        if solver not in ALLOWED:
            raise InputError(f"unknown reference solver {solver!r}; use one of {ALLOWED}")
        if solver in DENSE_SOLVERS and structure.n > SPARSE_LIMIT:
            solver = SPARSE_SOLVER     # dense n x n plugins do not scale: sparse IPM + exact KKT polish
        self.solver = solver
        self.n = structure.n
        A = sp.vstack([structure.A_ineq, structure.A_eq]).tocsc() if (structure.p + structure.q) else \
            sp.csc_matrix((0, structure.n))
        self._Hsp = _pattern(abs(structure.H) + sp.identity(structure.n))
        self._Asp = _pattern(abs(A)) if A.shape[0] else ca.Sparsity(A.shape[0], self.n)
        with _quiet():
            self._f = ca.conic("ref", solver, {"h": self._Hsp, "a": self._Asp}, _options(solver))

    def solve(self, qp: QP, polish: bool = True) -> ReferenceSolution:
        """Solve ``qp`` (same n as the structure). Raises InfeasibleError when the solver reports infeasibility."""
        if qp.n != self.n:
            raise InputError(f"QP has {qp.n} variables, the solver was set up for {self.n}")
        A = sp.vstack([qp.A_ineq, qp.A_eq]).tocsc() if (qp.p + qp.q) else sp.csc_matrix((0, qp.n))
        H = ca.DM(self._Hsp, _project(qp.H, self._Hsp))
        Ad = ca.DM(self._Asp, _project(A, self._Asp)) if A.shape[0] else ca.DM(0, qp.n)
        inf = np.inf
        lba = np.concatenate([np.full(qp.p, -inf), qp.b_eq])
        uba = np.concatenate([qp.b_ineq, qp.b_eq])
        with _quiet():
            r = self._f(h=H, g=ca.DM(qp.f), a=Ad, lba=ca.DM(lba), uba=ca.DM(uba),
                        lbx=ca.DM(qp.lb), ubx=ca.DM(qp.ub))
        st = self._f.stats()
        x = np.asarray(r["x"]).reshape(-1)
        lam_a = np.asarray(r["lam_a"]).reshape(-1)
        lam_x = np.asarray(r["lam_x"]).reshape(-1)
        status = str(st.get("return_status", ""))
        ok = bool(st.get("success", False))
        if not ok:
            qp.check_feasible()       # raises InfeasibleError when the constraints admit no point
            qp.check_bounded()        # an unbounded (dual infeasible) QP is bad input, not a solver failure
            if qp.H.nnz == 0:
                # an LP (H = 0; also a pure feasibility problem, f = 0) that daqp and qpoases cannot start on:
                # HiGHS' simplex through scipy, then the same KKT polish
                sol = _lp_reference(qp, f"highs-lp (after {self.solver} failed: {status})")
                return _polish(qp, sol, A) if polish else sol
            raise SimulationError(f"reference solver {self.solver} failed on {qp.name}: {status}")
        if qp.max_violation(x) > 1e-6 * max(1.0, float(np.abs(x).max(initial=0.0))):
            # daqp has been seen to report success at a point violating a constraint by 6e-6 (QPCBLEND)
            raise SimulationError(f"reference solver {self.solver} reported success on {qp.name} at a point "
                                  f"violating the constraints by {qp.max_violation(x):.3g}")
        sol = ReferenceSolution(x=x, objective=qp.objective(x), solver=self.solver, success=ok, status=status,
                                lam_a=lam_a, lam_x=lam_x)
        if polish:
            sol = _polish(qp, sol, A)
        return sol


def _lp_reference(qp: QP, label: str) -> "ReferenceSolution":
    """The LP ``min f'x + c0`` over the constraints of ``qp`` (H = 0) by scipy's HiGHS simplex; multipliers in
    casadi's convention (lam_a >= 0 on active upper rows, lam_x > 0 at ub, < 0 at lb). SimulationError when
    HiGHS does not report an optimum."""
    from scipy.optimize import linprog
    fin = np.isfinite(qp.b_ineq)
    A_ub = qp.A_ineq[fin] if qp.p and fin.any() else None
    res = linprog(qp.f, A_ub=A_ub, b_ub=None if A_ub is None else qp.b_ineq[fin],
                  A_eq=qp.A_eq if qp.q else None, b_eq=qp.b_eq if qp.q else None,
                  bounds=list(zip(np.where(np.isfinite(qp.lb), qp.lb, None), np.where(np.isfinite(qp.ub), qp.ub,
                                                                                      None))), method="highs")
    if res.status != 0 or res.x is None:
        raise SimulationError(f"reference LP solve failed on {qp.name}: {str(res.message).strip()}")
    lam_in = np.zeros(qp.p)
    if A_ub is not None:
        lam_in[fin] = -np.asarray(res.ineqlin.marginals)
    lam_eq = -np.asarray(res.eqlin.marginals) if qp.q else np.zeros(0)
    lam_x = -(np.asarray(res.lower.marginals) + np.asarray(res.upper.marginals))
    x = np.asarray(res.x, float)
    return ReferenceSolution(x=x, objective=qp.objective(x), solver=label, success=True, status=str(res.message),
                             lam_a=np.concatenate([lam_in, lam_eq]), lam_x=lam_x)


def _project(M, spars: ca.Sparsity) -> list:
    """Values of sparse matrix M on casadi sparsity ``spars`` (column-major nonzeros)."""
    M = sp.csc_matrix(M)
    rows = np.asarray(spars.row())
    colind = np.asarray(spars.colind())
    cols = np.repeat(np.arange(spars.size2()), np.diff(colind))
    if rows.size == 0:
        return []
    return np.asarray(M[rows, cols]).reshape(-1).tolist()


def _polish(qp: QP, sol: ReferenceSolution, A: sp.csc_matrix, rounds: int = 12) -> ReferenceSolution:
    """Solve the KKT system on the active set suggested by the multipliers (one sparse LU), then repair the set
    (add violated rows/bounds, drop those with a wrong-sign multiplier) for up to ``rounds`` solves; keep the
    result only if it is a KKT point (feasible to 1e-9 relative, multiplier signs right) at least as good as the
    solver's point (or the solver's point is infeasible beyond that tolerance)."""
    x0 = sol.x
    scale = max(1.0, float(np.abs(x0).max(initial=0.0)))
    tol = 1e-7 * scale
    fin_in = np.isfinite(qp.b_ineq)
    # equality rows always, inequality rows where active
    r_ineq = qp.A_ineq @ x0 - qp.b_ineq if qp.p else np.zeros(0)
    # an active-set solver returns exact zeros for inactive multipliers; an interior-point one tiny values
    lam_scale = max(float(np.abs(sol.lam_a).max(initial=0.0)), float(np.abs(sol.lam_x).max(initial=0.0)))
    lthr = (1e-6 if sol.solver == SPARSE_SOLVER else 0.0) * lam_scale
    act = np.zeros(qp.p, bool)
    if qp.p:
        act = ((sol.lam_a[:qp.p] > lthr) | (np.abs(r_ineq) <= tol)) & fin_in
    lo = np.isfinite(qp.lb) & ((sol.lam_x < -lthr) | (np.abs(x0 - qp.lb) <= tol))
    hi = np.isfinite(qp.ub) & ((sol.lam_x > lthr) | (np.abs(x0 - qp.ub) <= tol)) & ~lo
    seen = set()
    for _ in range(rounds):
        key = (np.packbits(act).tobytes(), np.packbits(lo).tobytes(), np.packbits(hi).tobytes())
        if key in seen:
            return sol
        seen.add(key)
        act_in, at_lb, at_ub = np.flatnonzero(act), np.flatnonzero(lo), np.flatnonzero(hi)
        blocks, rhs = [], []
        if act_in.size:
            blocks.append(qp.A_ineq[act_in])
            rhs.append(qp.b_ineq[act_in])
        if qp.q:
            blocks.append(qp.A_eq)
            rhs.append(qp.b_eq)
        fixed = np.concatenate([at_lb, at_ub])
        if fixed.size:
            E = sp.csr_matrix((np.ones(fixed.size), (np.arange(fixed.size), fixed)), shape=(fixed.size, qp.n))
            blocks.append(E)
            rhs.append(np.concatenate([qp.lb[at_lb], qp.ub[at_ub]]))
        C = sp.vstack(blocks).tocsc() if blocks else sp.csc_matrix((0, qp.n))
        d = np.concatenate(rhs) if rhs else np.zeros(0)
        k = C.shape[0]
        K = sp.bmat([[qp.H, C.T], [C, sp.csc_matrix((k, k))]], format="csc")
        try:
            z = spla.splu(K).solve(np.concatenate([-qp.f, d]))
        except RuntimeError:
            return sol
        if not np.all(np.isfinite(z)):
            return sol
        x = z[:qp.n]
        mult = z[qp.n:]
        # KKT sign checks: multipliers of inequality rows / bounds must have the right sign, x must be feasible
        ni = act_in.size
        nb0 = ni + qp.q
        mtol = 1e-9 * max(1, np.abs(mult).max(initial=0))
        ptol = 1e-9 * scale
        m_in, mb = mult[:ni], mult[nb0:]
        m_lb, m_ub = mb[:at_lb.size], mb[at_lb.size:]
        ok = qp.max_violation(x) <= ptol
        ok &= bool(np.all(m_in >= -mtol)) and bool(np.all(m_lb <= mtol)) and bool(np.all(m_ub >= -mtol))
        if ok:
            better = qp.objective(x) <= sol.objective + 1e-9 * max(1.0, abs(sol.objective))
            if better or qp.max_violation(x0) > ptol:
                return ReferenceSolution(x=x, objective=qp.objective(x), solver=sol.solver, success=True,
                                         status=sol.status + " (polished)", lam_a=sol.lam_a, lam_x=sol.lam_x,
                                         polished=True)
            return sol
        # repair the active set: drop wrong-sign multipliers, add violated rows and bounds
        act[act_in[m_in < -mtol]] = False
        lo[at_lb[m_lb > mtol]] = False
        hi[at_ub[m_ub < -mtol]] = False
        if qp.p:
            act |= fin_in & ~act & (qp.A_ineq @ x - qp.b_ineq > ptol)
        lo |= np.isfinite(qp.lb) & (x < qp.lb - ptol)
        hi |= np.isfinite(qp.ub) & (x > qp.ub + ptol) & ~lo
    return sol


def solve_reference(qp: QP, solver: str = "daqp", polish: bool = True, fallback: bool = True) -> ReferenceSolution:
    """One-shot reference solve of ``qp`` with casadi ``conic`` (daqp or qpoases). When daqp fails without
    reporting infeasibility (it does on degenerate problems, e.g. redundant equality rows) and ``fallback`` is
    set, qpoases solves it and ``solver`` says so."""
    try:
        return ReferenceSolver(qp, solver).solve(qp, polish=polish)
    except SimulationError:
        if not fallback or solver == "qpoases":
            raise
        sol = ReferenceSolver(qp, "qpoases").solve(qp, polish=polish)
        sol.solver = f"qpoases (after {solver} failed)"
        return sol
