"""Descriptor-system reduction (one algorithm over dense or sparse matrices): C x' + G x = U w  ->  an explicit ODE
y' = A y + B w + Bd w' on the dynamic subspace, every unknown an affine function of (y, w, w', w'').

1. *Voltage constraints are eliminated* (V sources, VCVS outputs, ideal diodes that conduct): rows that fix a node
   combination, whose branch current enters only node equations. The constrained nodes are substituted
   (x_nodes = P x_free + Q w) and the branch currents drop out of the combined node equations (L^T): the
   "supernode" of nodal analysis.
2. *Index-1 split*: the reduced capacitance matrix is factored (SVD on its nonzero block); its range gives the
   dynamic coordinates y, its null space and the capacitor-free unknowns are algebraic and solved by LU.
3. *Output maps*, and the eliminated branch currents wanted by the caller from the pivot node rows.

The algorithm is written once (:func:`reduce_descriptor`); an *ops* object supplies the matrix operations:
:class:`_DenseOps` (numpy arrays, LAPACK LU; no sparse-call overhead, for circuits up to DENSE_MAX unknowns) or
:class:`_SparseOps` (CSR, SuperLU). The circuit is read through ``N, m, U, is_node, owner, names, pl, devices,
dense(), null_names()`` only (circuitqp.sim.mna.Circuit), so this module does not import the kernel.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.errors import SingularCircuitError

DENSE_MAX = 1200   # unknowns up to which the reduction works on dense arrays (no sparse-call overhead)


class HigherIndexError(SingularCircuitError):
    """The circuit is a differential-algebraic system of index >= 2: some node voltages (``nets``) are fixed by
    no conductance or capacitance of their own and act as algebraic multipliers of capacitive nets (``coupled``).
    Not a floating node: the MNA matrices G + s C are regular, but the exact engine's index-1 split does not
    apply (``transient(method="auto")`` falls back to BDF and the stability verdict to the (G, C) pencil)."""

    def __init__(self, message, nets=(), coupled=()):
        super().__init__(message)
        self.nets = list(nets)
        self.coupled = list(coupled)


@dataclass
class Reduced:
    """y' = A y + B w + Bd w' (r dynamic coordinates); full unknowns x = Oy y + Ow w + Od w' + Odd w''.

    ``ysel``/``yproj``: y = yproj @ x[ysel] maps a full solution to these coordinates (continuity at switches)."""

    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    Oy: np.ndarray
    Ow: np.ndarray
    Od: np.ndarray
    Odd: np.ndarray
    ysel: np.ndarray
    yproj: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def r(self) -> int:
        return self.A.shape[0]

    def y_from_x(self, x: np.ndarray) -> np.ndarray:
        return self.yproj @ x[self.ysel]

    def x_of(self, y, w, wd, wdd) -> np.ndarray:
        return self.Oy @ y + self.Ow @ w + self.Od @ wd + self.Odd @ wdd


def _dense(M):
    return M.toarray() if sp.issparse(M) else np.asarray(M)


def _pivot_columns(K: np.ndarray, tol: float = 1e-10):
    """Column pivots (c,) of a full-row-rank K (c, n) by QR with column pivoting; None when rank-deficient."""
    c = K.shape[0]
    if c == 0:
        return np.zeros(0, int)
    _, R, piv = sla.qr(K, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    if d.size < c or d.min() <= tol * max(d.max(), 1e-300):
        return None
    return piv[:c]


def _splu(M):
    """Sparse LU or None when (numerically) singular."""
    try:
        lu = spla.splu(sp.csc_matrix(M))
    except RuntimeError:
        return None
    d = np.abs(lu.U.diagonal())
    if d.size and d.min() <= 1e-13 * max(d.max(), 1e-300):
        return None
    return lu


def _solve(lu, B):
    """lu.solve for a dense or sparse right-hand side block (returns dense)."""
    B = _dense(B)
    if B.size == 0:
        return np.zeros(B.shape)
    return lu.solve(B) if B.ndim == 1 else lu.solve(np.asfortranarray(B))


def constraint_rows(ckt, G: sp.csr_matrix, C: sp.csr_matrix) -> np.ndarray:
    """Branch rows that are pure voltage constraints (no capacitance, own current absent from its row, current
    entering node equations only)."""
    is_node = ckt.is_node
    Gd = G.copy()
    Gd.eliminate_zeros()
    Gdc = Gd.tocsc()
    Cd = C.copy()
    Cd.eliminate_zeros()
    c_rows = np.diff(Cd.indptr) > 0
    c_cols = np.diff(Cd.tocsc().indptr) > 0
    rc = []
    for r in np.flatnonzero(~is_node):
        if c_rows[r] or c_cols[r]:
            continue
        cols = Gd.indices[Gd.indptr[r]:Gd.indptr[r + 1]]
        if cols.size == 0 or r in cols or not np.all(is_node[cols]):
            continue
        rows = Gdc.indices[Gdc.indptr[r]:Gdc.indptr[r + 1]]
        if rows.size == 0 or not np.all(is_node[rows]):
            continue
        rc.append(r)
    return np.array(rc, dtype=int)


def _constraint_rows_dense(is_node, Gd, Cd):
    br = np.flatnonzero(~is_node)
    if br.size == 0:
        return np.zeros(0, int)
    nz = Gd[br] != 0                                   # (nb, N)
    ok = ~np.any(Cd[br] != 0, axis=1) & ~np.any(Cd[:, br] != 0, axis=0)
    ok &= ~nz[np.arange(br.size), br]                  # own current absent from its row
    ok &= np.any(nz, axis=1) & ~np.any(nz[:, ~is_node], axis=1)
    colnz = Gd[:, br] != 0                             # (N, nb)
    ok &= np.any(colnz, axis=0) & ~np.any(colnz[~is_node], axis=0)
    return br[ok]


# ============================================================================================================
# the two ops backends
class _DenseOps:
    """Dense numpy arrays; LAPACK LU."""

    def __init__(self, ckt, G, C):
        N, m = ckt.N, ckt.m
        if G is ckt.G and C is ckt.C:
            self.G, self.C = ckt.dense()
        else:
            self.G, self.C = _dense(G), _dense(C)
        Ud = ckt.__dict__.get("_Ud")
        if Ud is None or Ud.shape != (N, m):
            Ud = ckt._Ud = _dense(ckt.U)
        self.U = Ud
        self.is_node = ckt.is_node

    def constraint_rows(self, ckt):
        return _constraint_rows_dense(self.is_node, self.G, self.C)

    def elim_key(self, rc):
        return ("dense", rc.tobytes(), self.G[rc].tobytes())

    @staticmethod
    def sub(M, r, c):
        return M[np.ix_(r, c)]

    @staticmethod
    def rows(M, r):
        return M[r]

    @staticmethod
    def nz_rows(M):
        return np.any(M != 0, axis=1)

    @staticmethod
    def nz_cols(M):
        return np.any(M != 0, axis=0)

    @staticmethod
    def matrix(A):
        return A

    @staticmethod
    def zero_cols(M, cols):
        M = M.copy()
        M[:, cols] = 0.0
        return M

    @staticmethod
    def lu(M):
        """Solve function ``f(B, trans=False)`` of M, or None when M is (numerically) singular."""
        try:
            with warnings.catch_warnings():      # an exactly singular M is detected just below
                warnings.simplefilter("ignore", sla.LinAlgWarning)
                lu = sla.lu_factor(M, check_finite=False)
        except (ValueError, np.linalg.LinAlgError):
            return None
        dg = np.abs(np.diag(lu[0]))
        if dg.size and dg.min() <= 1e-13 * max(dg.max(), 1e-300):
            return None
        return lambda B, trans=False: sla.lu_solve(lu, _dense(B), trans=1 if trans else 0, check_finite=False)

    def maps(self, N, nodes, keep, free, nonp, piv, prow, PK, W):
        """(right, left, pm): X -> X Pm, X -> Lt X and X -> Pm X of the elimination, by index operations."""
        nf, c = free.size, piv.size
        colsel = np.concatenate([nodes[free], keep])       # x_hat -> full: identity part of Pm
        rowsel = np.concatenate([nodes[nonp], keep])       # Lt identity part
        pivn, prown = nodes[piv], nodes[prow]

        def right(X):      # X @ Pm   (X: (k, N)) -> (k, nh)
            out = X[:, colsel].copy()
            if c:
                out[:, :nf] += X[:, pivn] @ PK
            return out

        def left(X):       # Lt @ X   (X: (N, k)) -> (nh, k)
            out = X[rowsel].copy()
            if c and nonp.size:
                out[:nf] -= W @ X[prown]
            return out

        def pm(X):         # Pm @ X  (X: (nh, k)) -> (N, k)
            out = np.zeros((N, X.shape[1]))
            out[colsel] = X
            if c:
                out[pivn] = PK @ X[:nf]
            return out

        return right, left, pm


class _SparseOps:
    """CSR matrices; SuperLU."""

    def __init__(self, ckt, G, C):
        self.G = sp.csr_matrix(G)
        self.C = sp.csr_matrix(C)
        self.U = ckt.U.tocsr()

    def constraint_rows(self, ckt):
        return constraint_rows(ckt, self.G, self.C)

    def elim_key(self, rc):
        if not rc.size:
            return (rc.tobytes(), b"", b"")
        Gr = self.G[rc].tocsr()
        return (rc.tobytes(), Gr.data.tobytes(), Gr.indices.tobytes())

    @staticmethod
    def sub(M, r, c):
        return M[r][:, c]

    @staticmethod
    def rows(M, r):
        return M[r]

    @staticmethod
    def nz_rows(M):
        M = sp.csr_matrix(M, copy=True)
        M.eliminate_zeros()
        return np.diff(M.indptr) > 0

    @staticmethod
    def nz_cols(M):
        M = sp.csc_matrix(M, copy=True)
        M.eliminate_zeros()
        return np.diff(M.indptr) > 0

    @staticmethod
    def matrix(A):
        return sp.csr_matrix(A)

    @staticmethod
    def zero_cols(M, cols):
        mask = np.ones(M.shape[1])
        mask[cols] = 0.0
        return sp.csr_matrix(M @ sp.diags(mask))

    @staticmethod
    def lu(M):
        lu = _splu(M)
        if lu is None:
            return None
        return lambda B, trans=False: _solve_t(lu, B, trans)

    def maps(self, N, nodes, keep, free, nonp, piv, prow, PK, W):
        """(right, left, pm) as sparse products with Pm (N, nh) and Lt (nh, N)."""
        nf, nk, c = free.size, keep.size, piv.size
        nh = nf + nk
        if c:
            PKs = sp.csr_matrix(np.where(np.abs(PK) > 1e-300, PK, 0.0))
            pm_rows = np.concatenate([nodes[free], keep, np.repeat(nodes[piv], PKs.getnnz(axis=1))])
            pm_cols = np.concatenate([np.arange(nf), nf + np.arange(nk), PKs.indices])
            pm_vals = np.concatenate([np.ones(nf + nk), PKs.data])
            Pm = sp.csr_matrix((pm_vals, (pm_rows, pm_cols)), shape=(N, nh))
            Ws = sp.csr_matrix(np.where(np.abs(W) > 1e-300, W, 0.0))       # (nonp, c)
            lt_rows = np.concatenate([np.arange(nf), nf + np.arange(nk), np.repeat(np.arange(nf), Ws.getnnz(axis=1))])
            lt_cols = np.concatenate([nodes[nonp], keep, nodes[prow][Ws.indices]])
            lt_vals = np.concatenate([np.ones(nf + nk), -Ws.data])
            Lt = sp.csr_matrix((lt_vals, (lt_rows, lt_cols)), shape=(nh, N))
        else:
            Pm = sp.csr_matrix((np.ones(nh), (np.concatenate([nodes[free], keep]), np.arange(nh))), shape=(N, nh))
            Lt = Pm.T.tocsr()
        return (lambda X: sp.csr_matrix(X @ Pm)), (lambda X: Lt @ X), (lambda X: Pm @ X)


def _solve_t(lu, B, trans):
    B = _dense(B)
    if B.size == 0:
        return np.zeros(B.shape)
    if B.ndim > 1:
        B = np.asfortranarray(B)
    return lu.solve(B, trans="T") if trans else lu.solve(B)


# ============================================================================================================
def _eliminate(ckt, ops, rc):
    """Constraint elimination (depends only on the constraint rows and their values; cached per circuit):
    (nodes, keep, piv, prow, free, nonp, PK, QK, W, Bp solve, (right, left, pm))."""
    N = ckt.N
    is_node = ckt.is_node
    G, U = ops.G, ops.U
    nodes = np.flatnonzero(is_node)
    kmask = ~is_node                                   # branch unknowns that are not constraints (sorted)
    kmask[rc] = False
    keep = np.flatnonzero(kmask)
    nn, c = nodes.size, rc.size
    if c:
        K = ops.sub(G, rc, nodes)                                  # (c, nn)
        active = np.flatnonzero(ops.nz_cols(K))
        pv = _pivot_columns(_dense(K[:, active]))
        if pv is None:
            raise SingularCircuitError("voltage constraints are not independent (a loop of voltage sources, "
                                       "VCVS outputs or conducting ideal diodes) among: "
                                       + ", ".join(dict.fromkeys(ckt.owner[r] for r in rc[:8])))
        piv = active[pv]
        Bj = ops.sub(G, nodes, rc)                                 # (nn, c)
        activer = np.flatnonzero(ops.nz_rows(Bj))
        pr = _pivot_columns(_dense(Bj[activer]).T)
        if pr is None:
            raise SingularCircuitError("branch currents of voltage constraints are not independent: "
                                       + ", ".join(ckt.owner[r] for r in rc[:6]))
        prow = activer[pr]
        free = np.setdiff1d(np.arange(nn), piv)
        nonp = np.setdiff1d(np.arange(nn), prow)
        Kp = ops.lu(K[:, piv])
        Bp = ops.lu(Bj[prow])
        if Kp is None or Bp is None:
            raise SingularCircuitError("singular voltage-constraint block among: "
                                       + ", ".join(dict.fromkeys(ckt.owner[r] for r in rc[:8])))
        PK = -Kp(K[:, free])                                       # (c, nf)
        QK = Kp(ops.rows(U, rc))                                   # (c, m)
        W = Bp(_dense(Bj[nonp]).T, trans=True).T if nonp.size else np.zeros((0, c))   # (nonp, c)
    else:
        piv = prow = np.zeros(0, int)
        free = nonp = np.arange(nn)
        PK = np.zeros((0, nn))
        QK = np.zeros((0, ckt.m))
        W = np.zeros((nn, 0))
        Bp = None
    return (nodes, keep, piv, prow, free, nonp, PK, QK, W, Bp,
            ops.maps(N, nodes, keep, free, nonp, piv, prow, PK, W))


def _want(ckt, want_currents) -> set:
    if want_currents is not None:
        return set(want_currents)
    want = ckt.__dict__.get("_want")
    if want is None:
        want = {d.find_branch() for d in ckt.pl if d.find_branch() is not None}
        want |= {d.find_branch() for d in ckt.devices if d.branch_kind == "source"}
        ckt._want = want
    return want


MEMO_SIZE = 16     # reductions remembered per circuit (``reduce_descriptor``'s value-keyed memo) ...
MEMO_BYTES = 64 * 2**20   # ... and at most this many bytes of their arrays (the newest one is always kept)


def _memo_key(ckt, G, C, want_currents, use_dense):
    """Key of the reduction memo: the exact values and pattern of sparse G and C (the reduction is a function of
    them, the source incidence U and the wanted currents only), or None (dense inputs: not memoized)."""
    if not (sp.issparse(G) and sp.issparse(C)):
        return None
    G, C = G.tocsr(), C.tocsr()
    return (bool(use_dense), None if want_currents is None else frozenset(want_currents), id(ckt.U), G.shape,
            G.data.tobytes(), G.indices.tobytes(), G.indptr.tobytes(),
            C.data.tobytes(), C.indices.tobytes(), C.indptr.tobytes())


def reduce_descriptor(ckt, G, C, want_currents=None, dense: bool | None = None) -> Reduced:
    """See ``Circuit.reduce``. ``want_currents``: eliminated branch currents to reconstruct (default: those of
    piecewise-linear devices and V sources). Small circuits (<= DENSE_MAX unknowns, or ``dense=True``) run the
    algorithm on dense arrays, larger ones on sparse matrices. Raises SingularCircuitError naming the nets of a
    floating node or a source loop (HigherIndexError for an index-2 circuit).

    Dense-path results are remembered per circuit (the last ``MEMO_SIZE``, at most ``MEMO_BYTES``), keyed by the
    exact values and
    pattern of G and C: the same state set reduced again (the stability verdict after an exact-engine run, a
    board's repeated code set) returns the same ``Reduced`` object (treat it as read-only)."""
    use_dense = bool(dense or (dense is None and ckt.N <= DENSE_MAX))
    key = _memo_key(ckt, G, C, want_currents, use_dense) if use_dense else None
    if key is not None:
        memo = ckt.__dict__.setdefault("_reduce_memo", {})
        hit = memo.pop(key, None)
        if hit is not None:
            memo[key] = hit                       # most recently used last
            return hit[0]
        red = _reduce_descriptor(ckt, G, C, want_currents, use_dense)
        memo[key] = (red, sum(getattr(red, f).nbytes for f in ("A", "B", "Bd", "Oy", "Ow", "Od", "Odd", "yproj")))
        total = sum(v[1] for v in memo.values())
        while len(memo) > 1 and (len(memo) > MEMO_SIZE or total > MEMO_BYTES):
            total -= memo.pop(next(iter(memo)))[1]
        if MEMO_SIZE <= 0:
            memo.clear()
        return red
    return _reduce_descriptor(ckt, G, C, want_currents, use_dense)


def _reduce_descriptor(ckt, G, C, want_currents, use_dense: bool) -> Reduced:
    ops = _DenseOps(ckt, G, C) if use_dense else _SparseOps(ckt, G, C)
    N, m = ckt.N, ckt.m
    G, C, U = ops.G, ops.C, ops.U
    rc = ops.constraint_rows(ckt)
    key = ops.elim_key(rc)
    cache = ckt.__dict__.setdefault("_elim_cache", {})
    hit = cache.get(key)
    if hit is None:
        hit = _eliminate(ckt, ops, rc)
        if len(cache) > 256:
            cache.clear()
        cache[key] = hit
    nodes, keep, piv, prow, free, nonp, PK, QK, W, Bp, (right, left, pm) = hit
    c, nf = rc.size, free.size
    nh = nf + keep.size
    colsel = np.concatenate([nodes[free], keep])
    prown = nodes[prow]
    Qm = np.zeros((N, m))
    if c:
        Qm[nodes[piv]] = QK
    Qmo = ops.matrix(Qm)
    Gh = left(right(G))
    Ch = left(right(C))
    Uh = _dense(left(U - G @ Qmo)) if c else _dense(left(U))
    Udh = -_dense(left(C @ Qmo)) if c else np.zeros((nh, m))
    # ---- 2. index-1 split -----------------------------------------------------------------------------------
    Dm = ops.nz_rows(Ch) | ops.nz_cols(Ch)
    D = np.flatnonzero(Dm)
    Nn = np.flatnonzero(~Dm)
    CDD = _dense(ops.sub(Ch, D, D))
    U1, S1, V1, U0, V0 = _split_capacitance(CDD)
    r = S1.size
    n0 = V0.shape[1]
    nz = nh - r
    GDD, GDN = _dense(ops.sub(Gh, D, D)), _dense(ops.sub(Gh, D, Nn))
    GND = _dense(ops.sub(Gh, Nn, D))
    # algebraic block (rows: U0^T D-rows, N-rows; cols: V0 D-cols, N-cols)
    if n0 == 0:
        Mzz, Mzy, LzU, LzUd = ops.sub(Gh, Nn, Nn), GND @ V1, Uh[Nn], Udh[Nn]
    else:
        GNN = _dense(ops.sub(Gh, Nn, Nn))
        Mzz = ops.matrix(np.block([[U0.T @ GDD @ V0, U0.T @ GDN], [GND @ V0, GNN]]))
        Mzy = np.vstack([U0.T @ GDD @ V1, GND @ V1])
        LzU = np.vstack([U0.T @ Uh[D], Uh[Nn]])
        LzUd = np.vstack([U0.T @ Udh[D], Udh[Nn]])
    Gyz = (U1.T @ (np.hstack([GDD @ V0, GDN]) if n0 else GDN)) if r else np.zeros((0, nz))
    if nz:
        solve = ops.lu(Mzz)
        if solve is None:
            cols = [int(colsel[Nn[j]]) for j in range(Nn.size)]
            if n0:
                cols = [int(colsel[D[np.argmax(np.abs(V0[:, j]))]]) for j in range(n0)] + cols
            ycols = [int(colsel[D[np.argmax(np.abs(V1[:, i]))]]) for i in range(r)]
            _raise_singular(ckt, Mzz, cols, Gyz if nz <= 4000 else None, ycols)
        Z = solve(np.hstack([Mzy, LzU, LzUd]))
        Zy, Zw, Zd = Z[:, :r], Z[:, r:r + m], Z[:, r + m:]
    else:
        Zy, Zw, Zd = np.zeros((0, r)), np.zeros((0, m)), np.zeros((0, m))
    # dynamic rows: U1^T (Gh_D x_hat)
    if r:
        Sinv = (1.0 / S1)[:, None]
        A = -Sinv * (U1.T @ GDD @ V1 - Gyz @ Zy)
        B = Sinv * (U1.T @ Uh[D] - Gyz @ Zw)
        Bd = Sinv * (U1.T @ Udh[D] - Gyz @ Zd)
    else:
        A = np.zeros((0, 0))
        B = Bd = np.zeros((0, m))
    # ---- 3. output maps: x_hat = Xy y + Xw w + Xd w'
    Xy = np.zeros((nh, r))
    Xw = np.zeros((nh, m))
    Xd = np.zeros((nh, m))
    if r:
        Xy[D] = V1
    if n0:
        Xy[D] -= V0 @ Zy[:n0]
        Xw[D] += V0 @ Zw[:n0]
        Xd[D] += V0 @ Zd[:n0]
    Xy[Nn] = -Zy[n0:]
    Xw[Nn] = Zw[n0:]
    Xd[Nn] = Zd[n0:]
    Oy, Ow, Od = pm(Xy), pm(Xw) + Qm, pm(Xd)
    Odd = np.zeros((N, m))
    if c:
        want = _want(ckt, want_currents)
        sel = np.array([k for k, rr in enumerate(rc) if rr in want], dtype=int)
        if sel.size:
            # C_p x' + G_p x = U_p w on the pivot rows gives the branch currents; x' = Oy y' + Ow w' + Od w''
            # with y' = A y + B w + Bd w'. Products are associated as (C_p Oy) A (c x N x r, then c x r x r)
            # instead of C_p (Oy A) (N x r x r): same quantity, a fraction of the flops.
            Cp = ops.rows(C, prown)
            Gp = ops.zero_cols(ops.rows(G, prown), rc)
            Up = _dense(ops.rows(U, prown))
            Ox = np.hstack([Oy, Ow, Od])
            CO = _dense(Cp @ Ox)
            COy, COw, COd = CO[:, :r], CO[:, r:r + m], CO[:, r + m:]
            GO = _dense(Gp @ Ox)
            GOy, GOw, GOd = GO[:, :r], GO[:, r:r + m], GO[:, r + m:]
            if r:
                cdy, cdw, cdd = COy @ A, COy @ B, COy @ Bd + COw
            else:
                cdy, cdw, cdd = np.zeros((c, 0)), np.zeros((c, m)), COw
            J = Bp(np.hstack([-cdy - GOy, Up - cdw - GOw, -cdd - GOd, -COd]))
            Oy[rc[sel]] = J[sel, :r]
            Ow[rc[sel]] = J[sel, r:r + m]
            Od[rc[sel]] = J[sel, r + m:r + 2 * m]
            Odd[rc[sel]] = J[sel, r + 2 * m:]
    ysel = colsel[D] if D.size else np.zeros(0, int)
    yproj = V1.T if r else np.zeros((0, D.size))
    return Reduced(A=A, B=B, Bd=Bd, Oy=Oy, Ow=Ow, Od=Od, Odd=Odd, ysel=ysel, yproj=yproj,
                   info={"constraints": int(c), "dynamic": int(r), "algebraic": int(nz), "unknowns": int(N)})


def reduce_dense(ckt, G, C, want_currents=None) -> Reduced:
    """``reduce_descriptor`` on dense arrays."""
    return reduce_descriptor(ckt, G, C, want_currents, dense=True)


def _split_capacitance(CDD: np.ndarray) -> tuple:
    """SVD split of the dynamic block CDD (k, k) = U1 diag(S1) V1^T + (rank-deficient part spanned by U0, V0):
    returns (U1, S1, V1, U0, V0); a diagonal CDD is split by its entries without an SVD."""
    k = CDD.shape[0]
    if k == 0:
        z = np.zeros((0, 0))
        return z, np.zeros(0), z, z, z
    if np.count_nonzero(CDD - np.diag(np.diag(CDD))) == 0:
        dv = np.diag(CDD)
        ok = np.abs(dv) > 1e-14 * np.abs(CDD).max(initial=0.0)
        E = np.eye(k)
        return E[:, ok], dv[ok], E[:, ok], E[:, ~ok], E[:, ~ok]
    Uc, sv, Vt = np.linalg.svd(CDD)
    ok = sv > 1e-12 * sv.max()
    return Uc[:, ok], sv[ok], Vt[ok].T, Uc[:, ~ok], Vt[~ok].T


def _singular_msg(ckt, M, cols) -> str:
    names = ckt.null_names(M, cols)
    return ("singular circuit matrix: floating node or a node connected only through capacitors/current sources"
            f" with no defined voltage; involved: {', '.join(names) or '?'}")


def _raise_singular(ckt, Mzz, cols, Gyz, ycols, top: int = 8):
    """Raise for a singular algebraic block: HigherIndexError when its null vectors drive the dynamic equations
    (the algebraic unknowns are multipliers of capacitive nets: index 2), SingularCircuitError otherwise."""
    Md = _dense(Mzz)
    if Gyz is not None and Gyz.size and 0 < Md.shape[0] <= 4000:
        _, sv, Vt = np.linalg.svd(Md)
        null = sv <= 1e-11 * max(sv.max(initial=0.0), 1e-300)
        if null.any():
            Vn = Vt[null].T                                       # (nz, k) null space of the algebraic block
            T = Gyz @ Vn                                          # its effect on the dynamic equations
            scale = np.abs(Gyz).max(initial=0.0)
            if scale > 0 and np.abs(T).max() > 1e-9 * scale:
                wz = np.abs(Vn).max(axis=1)
                nets = [ckt.names[cols[j]] for j in np.argsort(-wz)[:top] if wz[j] > 0.05 * wz.max()]
                wy = np.abs(T).max(axis=1)
                coupled = [ckt.names[ycols[i]] for i in np.argsort(-wy)[:top] if wy[i] > 0.05 * wy.max()]
                raise HigherIndexError(
                    "index-2 circuit (not a floating node): the voltages of " + ", ".join(nets)
                    + " are fixed by no conductance or capacitance of their own (the conductances at these nets "
                    "cancel exactly, e.g. an ideal negative resistor against its row's resistors) and act as "
                    "algebraic multipliers of the capacitive nets " + ", ".join(coupled)
                    + "; the exact piecewise-linear engine needs index 1: add capacitance on these nets "
                    "(Parasitics(c_row=...)), use the opamp realization, or integrate with method='bdf'",
                    nets=nets, coupled=coupled)
    raise SingularCircuitError(_singular_msg(ckt, Mzz, cols))
