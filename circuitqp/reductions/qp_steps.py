"""QP-level reductions: one-sided rows, change of variables to a realizable Hessian, linear-term shift.

They know QPs, never devices. Each returns an :class:`AffineMap` x = P y + o as its inverse data.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.errors import InfeasibleError, NotPositiveDefiniteError, RangeError
from circuitqp.qp import QP
from circuitqp.reductions.base import AffineMap, Reduction

DENSE_LIMIT = 3000


def is_diagonal(H: sp.spmatrix) -> bool:
    H = sp.coo_matrix(H)
    return bool(np.all(H.row == H.col)) if H.nnz else True


def dominance_margin(H: sp.spmatrix) -> np.ndarray:
    """Per-row H_pp - sum_{q != p} |H_pq| (> 0 everywhere: strictly diagonally dominant)."""
    H = sp.csr_matrix(H)
    d = H.diagonal()
    off = np.asarray(abs(H).sum(axis=1)).reshape(-1) - np.abs(d)
    return d - off


def _peel_triangular(A: sp.csr_matrix) -> bool:
    """True when the rows of A are structurally and numerically independent because a row/column permutation
    makes a q x q submatrix triangular with nonzero diagonal: repeatedly take a column with exactly one nonzero
    among the remaining rows and remove that row (O(nnz)). False means "not shown", not "dependent"."""
    q = A.shape[0]
    if q == 0:
        return True
    C = sp.csc_matrix(A)
    R = sp.csr_matrix(A)
    alive = np.ones(q, bool)
    count = np.diff(C.indptr).astype(np.int64)        # nonzeros per column among alive rows
    stack = list(np.flatnonzero(count == 1))
    removed = 0
    while stack:
        j = stack.pop()
        if count[j] != 1:
            continue
        rows = C.indices[C.indptr[j]:C.indptr[j + 1]]
        live = rows[alive[rows]]
        if live.size != 1:
            continue
        i = int(live[0])
        alive[i] = False
        removed += 1
        cols = R.indices[R.indptr[i]:R.indptr[i + 1]]
        count[cols] -= 1
        stack.extend(int(c) for c in cols if count[c] == 1)
    return removed == q


def independent_rows(A: sp.csr_matrix, b: np.ndarray, tol: float = 1e-10) -> np.ndarray:
    """Indices of a maximal set of linearly independent rows of A (q, n); raises InfeasibleError when a dependent
    row is inconsistent with the others. Redundant equality rows would make the array's negative-resistor loops
    singular, so they are dropped (the optimum is unchanged).

    Sparse first: a triangular structure (e.g. MPC dynamics rows, each with its own next-state column) proves
    full row rank in O(nnz). Otherwise pivoted dense QR on A' for q <= DENSE_LIMIT, and for larger q a sparse LU
    of the Gram matrix A A' whose pivots must all be non-negligible (RangeError names the first dependent-looking
    row when they are not: remove redundant equality rows)."""
    q = A.shape[0]
    if q == 0:
        return np.arange(0)
    A = sp.csr_matrix(A)
    if _peel_triangular(A):
        return np.arange(q)
    if q > DENSE_LIMIT:
        G = sp.csc_matrix(A @ A.T)
        scale = max(float(np.abs(G.diagonal()).max(initial=0.0)), 1e-300)
        try:
            lu = spla.splu(G, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
            d = np.abs(lu.U.diagonal())
            k = int(np.argmin(d)) if d.size else 0
            ok = d.size and d[k] > tol * scale
        except RuntimeError:
            ok, k, lu = False, 0, None
        if ok:
            return np.arange(q)
        row = int(lu.perm_c[k]) if lu is not None else -1
        raise RangeError(f"A_eq ({q} rows) looks rank deficient (row {row} nearly dependent on the others); the "
                         f"dense rank test that drops redundant rows is limited to {DENSE_LIMIT} rows: remove "
                         f"redundant equality rows")
    Ad = A.toarray()
    _, R, piv = sla.qr(Ad.T, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > tol * max(d.max(initial=0.0), 1e-300)))
    keep = np.sort(piv[:rank])
    if rank < q:
        sol, *_ = np.linalg.lstsq(Ad[keep].T, Ad.T, rcond=None)   # dependent rows as combos of kept ones
        resid = np.abs(sol.T @ b[keep] - b)
        bad = np.flatnonzero(resid > 1e-8 * max(1.0, np.abs(b).max()))
        if bad.size:
            raise InfeasibleError(f"A_eq row {int(bad[0])} is a combination of other equality rows but its "
                                  f"right-hand side differs by {resid[bad[0]]:.3g}: the equalities are infeasible")
    return keep


class OneSidedRows(Reduction):
    """Bounds and two-sided data to one-sided rows: A_ineq x <= b_ineq (finite rows only), A_eq x = b_eq,
    no bounds. Identity solution map."""

    name = "one-sided rows"

    def apply(self, qp: QP):
        n = qp.n
        keep = np.flatnonzero(np.isfinite(qp.b_ineq))
        blocks, rhs = [qp.A_ineq[keep]], [qp.b_ineq[keep]]
        origin = [("A_ineq", int(i)) for i in keep]
        ju = np.flatnonzero(np.isfinite(qp.ub))
        jl = np.flatnonzero(np.isfinite(qp.lb))
        eqb = np.intersect1d(ju, jl)
        eqb = eqb[qp.lb[eqb] == qp.ub[eqb]]
        ju = np.setdiff1d(ju, eqb)
        jl = np.setdiff1d(jl, eqb)
        if ju.size:
            blocks.append(sp.csr_matrix((np.ones(ju.size), (np.arange(ju.size), ju)), shape=(ju.size, n)))
            rhs.append(qp.ub[ju])
            origin += [("ub", int(j)) for j in ju]
        if jl.size:
            blocks.append(sp.csr_matrix((-np.ones(jl.size), (np.arange(jl.size), jl)), shape=(jl.size, n)))
            rhs.append(-qp.lb[jl])
            origin += [("lb", int(j)) for j in jl]
        keep_eq = independent_rows(qp.A_eq, qp.b_eq)
        eq_blocks, eq_rhs = [qp.A_eq[keep_eq]], [qp.b_eq[keep_eq]]
        eq_origin = [("A_eq", int(i)) for i in keep_eq]
        if eqb.size:
            eq_blocks.append(sp.csr_matrix((np.ones(eqb.size), (np.arange(eqb.size), eqb)), shape=(eqb.size, n)))
            eq_rhs.append(qp.ub[eqb])
            eq_origin += [("fixed", int(j)) for j in eqb]
            if keep_eq.size:
                # a fixed variable can make kept A_eq rows dependent (e.g. x_j = c stated twice): drop those too,
                # or the array's negative-resistor loops are singular
                both = independent_rows(sp.vstack(eq_blocks).tocsr(), np.concatenate(eq_rhs))
                if both.size < len(eq_origin):
                    M, r = sp.vstack(eq_blocks).tocsr(), np.concatenate(eq_rhs)
                    eq_blocks, eq_rhs, eq_origin = [M[both]], [r[both]], [eq_origin[i] for i in both]
        A_all, b_all = sp.vstack(blocks).tocsr(), np.concatenate(rhs)
        distinct = distinct_rows(A_all, b_all)
        if distinct.size < A_all.shape[0]:
            # parallel rows (the same row up to a positive factor, e.g. a bound also stated as a row): only the
            # tightest can be active alone, and two active copies make the row multipliers non-unique (the array's
            # row loops singular); the dropped rows' multipliers are 0 in the original QP (selection maps)
            A_all, b_all, origin = A_all[distinct], b_all[distinct], [origin[i] for i in distinct]
        out = QP(qp.H, qp.f, A_all, b_all, sp.vstack(eq_blocks).tocsr(),
                 np.concatenate(eq_rhs), c0=qp.c0, name=qp.name,
                 meta={**qp.meta, "row_origin": origin, "eq_origin": eq_origin})
        return out, AffineMap.identity(n)


def distinct_rows(A: sp.csr_matrix, b: np.ndarray, digits: int = 12) -> np.ndarray:
    """Indices (sorted) of the rows of ``A x <= b`` left when every group of parallel rows (equal after dividing
    each by its largest |entry|, to ``digits`` decimals) is reduced to its tightest member (smallest b / scale;
    the first on ties). All-zero rows are kept. O(nnz log) time."""
    A = sp.csr_matrix(A, copy=True)
    A.sort_indices()
    best = {}
    keep = []
    for i in range(A.shape[0]):
        lo, hi = A.indptr[i], A.indptr[i + 1]
        vals = A.data[lo:hi]
        scale = float(np.abs(vals).max(initial=0.0))
        if scale == 0.0:
            keep.append(i)
            continue
        key = (A.indices[lo:hi].tobytes(), np.round(vals / scale, digits).tobytes())
        r = float(b[i]) / scale
        j = best.get(key)
        if j is None or r < j[0]:
            best[key] = (r, i)
    keep.extend(i for _, i in best.values())
    return np.array(sorted(keep), dtype=int)


class ChangeOfVariables(Reduction):
    """Make the Hessian realizable by a resistor array.

    A passive array realizes only (weakly) diagonally dominant Hessians, so: a diagonal H is kept; a strictly
    diagonally dominant H is kept when ``allow_dominant`` (the exact shaping realizes it directly, sparse);
    otherwise H = L L' (Cholesky) and x = L^-T w, giving the identity Hessian in w (dense L: n <= 3000)."""

    name = "change of variables"

    def __init__(self, allow_dominant: bool = True):
        self.allow_dominant = allow_dominant

    def apply(self, qp: QP):
        n = qp.n
        if is_diagonal(qp.H):
            return qp, AffineMap.identity(n)
        if self.allow_dominant and np.all(dominance_margin(qp.H) > 1e-9 * abs(qp.H).max()):
            return qp, AffineMap.identity(n)
        if n > DENSE_LIMIT:
            raise RangeError(f"H ({n}x{n}) is neither diagonal nor diagonally dominant; the Cholesky change of "
                             f"variables is dense and limited to n <= {DENSE_LIMIT}")
        try:
            L = sla.cholesky(qp.H.toarray(), lower=True)
        except np.linalg.LinAlgError:
            raise NotPositiveDefiniteError("H is not positive definite (Cholesky failed)") from None
        Linv_T = sla.solve_triangular(L, np.eye(n), lower=True).T   # L^-T
        A_in = sp.csr_matrix(qp.A_ineq @ Linv_T) if qp.p else qp.A_ineq
        A_eq = sp.csr_matrix(qp.A_eq @ Linv_T) if qp.q else qp.A_eq
        f = Linv_T.T @ qp.f
        out = QP(sp.identity(n, format="csr"), f, A_in, qp.b_ineq, A_eq, qp.b_eq, c0=qp.c0, name=qp.name,
                 meta=dict(qp.meta))
        return out, AffineMap(Linv_T, np.zeros(n))


class ShiftLinearTerm(Reduction):
    """x = y + x0 with x0 = -H^-1 f removes the linear term (H positive definite): the array needs f = 0."""

    name = "shift linear term"

    def apply(self, qp: QP):
        n = qp.n
        if not np.any(qp.f):
            return qp, AffineMap.identity(n)
        if is_diagonal(qp.H):
            x0 = -qp.f / qp.H.diagonal()
        else:
            x0 = -spla.splu(sp.csc_matrix(qp.H)).solve(qp.f)
        c0 = qp.c0 + 0.5 * x0 @ (qp.H @ x0) + qp.f @ x0
        out = QP(qp.H, None, qp.A_ineq, qp.b_ineq - qp.A_ineq @ x0 if qp.p else qp.b_ineq, qp.A_eq,
                 qp.b_eq - qp.A_eq @ x0 if qp.q else qp.b_eq, c0=c0, name=qp.name, meta=dict(qp.meta))
        return out, AffineMap(sp.identity(n, format="csr"), x0)


def original_multiplier_maps(qp: QP, row_origin: list) -> dict:
    """Selection maps from the multipliers of the reduced rows (the array's rows, labelled by ``row_origin`` as
    OneSidedRows and SignSplit label them) to the original QP's: {group: sparse (size, len(row_origin))} for the
    groups "ineq" (p), "eq" (q), "lb" (n), "ub" (n), "fixed" (n) that have rows.

    Steps: ShiftLinearTerm and ChangeOfVariables keep every row's multiplier (the rows are the same constraints
    in shifted / reparametrized variables: w = L'x turns H x + f + A'y = 0 into L^-1 (H x + f + A'y) = 0 with the
    same y). OneSidedRows: a finite A_ineq row keeps its multiplier (rows with b = +inf get 0); the row x_j <= ub_j
    is y_ub[j], the row -x_j <= -lb_j is y_lb[j]; a kept A_eq row keeps its multiplier, a dropped (linearly
    dependent) one gets 0 (the kept rows carry its force); a fixed variable (lb = ub) gets the free-sign
    multiplier of x_j = ub_j in "fixed" (y_ub = max(fixed, 0), y_lb = max(-fixed, 0)). The sign split's rows
    [I I] nu = 0 are internal to the array (no constraint of the QP) and map nowhere."""
    sizes = {"ineq": qp.p, "eq": qp.q, "lb": qp.n, "ub": qp.n, "fixed": qp.n}
    key = {"A_ineq": "ineq", "A_eq": "eq", "lb": "lb", "ub": "ub", "fixed": "fixed"}
    rows = {g: ([], []) for g in sizes}
    for i, (kind, idx) in enumerate(row_origin):
        g = key.get(kind)
        if g is not None:
            rows[g][0].append(int(idx))
            rows[g][1].append(i)
    out = {}
    for g, (dst, src) in rows.items():
        if sizes[g] and dst:
            out[g] = sp.csr_matrix((np.ones(len(dst)), (dst, src)), shape=(sizes[g], len(row_origin)))
    return out
