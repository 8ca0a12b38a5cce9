"""Device-blind sparse modified nodal analysis and the descriptor-system reduction used by the exact engine.

``Circuit(netlist)`` builds the devices (``circuitqp.devices``), lets each allocate its unknowns, records the
sparse pattern of G (conductance) and C (capacitance) once, and restamps only values afterwards
(``restamp``; piecewise-linear state changes and value variants reuse the pattern). The system is

    C x'(t) + G x(t) + f(x) = U w(t),       w(t) = source waveforms (m,), f = nonlinear device currents.

``Circuit.reduce(states)`` turns the linear (or piecewise-linear, for fixed device states) system into an explicit
ODE on its dynamic subspace, y' = A y + B w + Bd w', with every unknown an affine function of (y, w, w', w''):

1. *Voltage constraints are eliminated* (V sources, VCVS outputs, ideal diodes that conduct): rows that fix a node
   combination, whose branch current enters only node equations. The constrained nodes are substituted
   (x_nodes = P x_free + Q w) and the branch currents drop out of the combined node equations (L^T). This is the
   "supernode" of nodal analysis; it removes the capacitor/voltage-source loops that an ideal diode closing
   between two capacitive nets would otherwise create (index-2).
2. *Index-1 split*: the reduced capacitance matrix is factored (SVD on its nonzero block); its range gives the
   dynamic coordinates y, its null space and the capacitor-free unknowns are algebraic and solved by sparse LU.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp import devices as devmod
from circuitqp.devices.base import JacobianStamper, SetupContext, Stamper
from circuitqp.errors import SimulationError, SingularCircuitError


class HigherIndexError(SingularCircuitError):
    """The circuit is a differential-algebraic system of index >= 2: some node voltages (``nets``) are fixed by
    no conductance or capacitance of their own and act as algebraic multipliers of capacitive nets (``coupled``).
    Not a floating node: the MNA matrices G + s C are regular, but the exact engine's index-1 split does not
    apply (``transient(method="auto")`` falls back to BDF and the stability verdict to the (G, C) pencil)."""

    def __init__(self, message, nets=(), coupled=()):
        super().__init__(message)
        self.nets = list(nets)
        self.coupled = list(coupled)


def _pattern(rows, cols, n):
    """CSR pattern (explicit zeros kept) and the map triplet -> data slot."""
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    key = rows * n + cols
    uniq, inv = np.unique(key, return_inverse=True)
    r, c = uniq // n, uniq % n
    indptr = np.searchsorted(r, np.arange(n + 1))
    return indptr, c.astype(np.int32), inv, uniq.size


class _Sparse:
    """A sparse matrix with a fixed pattern, restamped from triplet values."""

    def __init__(self, rows, cols, n):
        self.n = n
        self.indptr, self.indices, self.map, self.nnz = _pattern(rows, cols, n)

    def matrix(self, vals) -> sp.csr_matrix:
        data = np.bincount(self.map, weights=np.asarray(vals, float), minlength=self.nnz) if self.nnz else \
            np.zeros(0)
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


class Circuit:
    """MNA of a netlist. Unknowns: node voltages (in ``netlist.nodes()`` order), then device branch currents and
    internal nodes. ``names[k]`` labels unknown k."""

    def __init__(self, netlist, diode: str = "auto", tstep: float = 1e-9, tstop: float = float("inf")):
        self.netlist = netlist
        self.devices = devmod.build(netlist, diode=diode, tstep=tstep, tstop=tstop)
        nets = netlist.nodes()
        ctx = SetupContext(nets)
        for d in self.devices:
            d.setup(ctx)
        self.names = ctx.names
        self.kinds = ctx.kinds
        self.owner = ctx.owner
        self.N = ctx.size
        self.n_nets = len(nets)
        self.index = ctx.index
        self.is_node = np.array([k != "branch" for k in self.kinds])
        self.by_name = {d.name.upper(): d for d in self.devices}
        self.pl = [d for d in self.devices if d.piecewise]
        self.nl = [d for d in self.devices if d.nonlinear]
        self._pos = {id(d): k for k, d in enumerate(self.devices)}
        self._plpos = {id(d): k for k, d in enumerate(self.pl)}
        self._stamped = [int(d.state) for d in self.pl]
        # ---- pattern, recorded once
        st = Stamper()
        self._g_slots, self._c_slots = [], []
        for d in self.devices:
            g0, c0 = len(st.G[0]), len(st.C[0])
            d.stamp(st)
            self._g_slots.append((g0, len(st.G[0])))
            self._c_slots.append((c0, len(st.C[0])))
        self._Gs = _Sparse(st.G[0], st.G[1], self.N)
        self._Cs = _Sparse(st.C[0], st.C[1], self.N)
        self._gvals = np.array(st.G[2], float)
        self._cvals = np.array(st.C[2], float)
        # ---- sources
        rows, cols, vals, self.waves, self.source_names = [], [], [], [], []
        self._src_index = {}
        for d in self.devices:
            for r, co, w in d.sources():
                s = len(self.waves)
                self._src_index.setdefault(id(d), []).append(s)
                self.waves.append(w)
                self.source_names.append(d.name)
                rows += list(r)
                cols += [s] * len(r)
                vals += list(co)
        self.m = len(self.waves)
        self.U = sp.csr_matrix((vals, (rows, cols)), shape=(self.N, self.m))
        # ---- nonlinear Jacobian pattern
        if self.nl:
            js = JacobianStamper()
            x0 = np.zeros(self.N)
            for d in self.nl:
                d.load(x0, js)
            self._Js = _Sparse(js.rows, js.cols, self.N)
        self.G = self._Gs.matrix(self._gvals)
        self.C = self._Cs.matrix(self._cvals)
        self._dense_cache = None
        self.version = 0

    def dense(self):
        """(G, C) as dense arrays (cached until the next restamp)."""
        if self._dense_cache is None:
            self._dense_cache = (self.G.toarray(), self.C.toarray())
        return self._dense_cache

    # ------------------------------------------------------------------------------------------- stamping
    def restamp(self, devices=None) -> None:
        """Recompute the values of ``devices`` (default: all) and rebuild G and C (same pattern)."""
        targets = self.devices if devices is None else devices
        pos = self._pos
        for d in targets:
            k = pos[id(d)]
            st = Stamper()
            d.stamp(st)
            (g0, g1), (c0, c1) = self._g_slots[k], self._c_slots[k]
            if len(st.G[2]) != g1 - g0 or len(st.C[2]) != c1 - c0:
                raise SimulationError(f"device {d.name} changed its stamp pattern")
            self._gvals[g0:g1] = st.G[2]
            self._cvals[c0:c1] = st.C[2]
            if d.piecewise:
                self._stamped[self._plpos[id(d)]] = int(d.state)
        self.G = self._Gs.matrix(self._gvals)
        self.C = self._Cs.matrix(self._cvals)
        self._dense_cache = None
        self.version = getattr(self, "version", 0) + 1

    def set_values(self, values: dict) -> None:
        """Change element values {name: value} (SI) and restamp those elements."""
        ds = []
        for name, v in values.items():
            d = self.device(name)
            d.set_value(v)
            ds.append(d)
            for s, (_, _, w) in zip(self._src_index.get(id(d), []), d.sources()):
                self.waves[s] = w
        self.restamp(ds)

    def device(self, name: str):
        try:
            return self.by_name[name.upper()]
        except KeyError:
            raise KeyError(f"no device named {name!r}") from None

    # ------------------------------------------------------------------------------------------- PL states
    def states(self) -> tuple:
        return tuple([int(d.state) for d in self.pl])

    def set_states(self, states) -> None:
        """Set piecewise-linear device states and restamp the devices whose stamped state differs."""
        changed = []
        for k, (d, s) in enumerate(zip(self.pl, states)):
            d.state = int(s)
            if self._stamped[k] != d.state:
                changed.append(d)
        if changed:
            self.restamp(changed)

    def sync(self) -> None:
        """Restamp devices whose state was changed directly (``device.switch()``)."""
        self.set_states(self.states())

    # ------------------------------------------------------------------------------------------- evaluation
    def w(self, t: float, order: int = 0) -> np.ndarray:
        """Source waveform values (order 0) or right derivatives (order >= 1) at time t (s), shape (m,)."""
        if order == 0:
            return self._w_fast(float(t))
        return np.array([wave.deriv(t, order) for wave in self.waves])

    def _w_fast(self, t: float) -> np.ndarray:
        """Waveform values with DC sources and PWL sources past their last corner taken from tables."""
        from circuitqp.netlist.waveforms import PWL, Waveform
        prep = self.__dict__.get("_w_prep")
        if prep is None or prep[0] is not self.waves or prep[1] != len(self.waves) or \
                prep[5] != [id(w) for w in self.waves]:
            const = np.array([type(w) is Waveform for w in self.waves], bool)
            base = np.array([w.dc if c else 0.0 for w, c in zip(self.waves, const)])
            var = np.flatnonzero(~const)
            tend = np.array([self.waves[k].t[-1] if isinstance(self.waves[k], PWL) else np.inf for k in var])
            vend = np.array([self.waves[k].v[-1] if isinstance(self.waves[k], PWL) else 0.0 for k in var])
            prep = (self.waves, len(self.waves), base, var, (tend, vend), [id(w) for w in self.waves])
            self._w_prep = prep
        _, _, base, var, (tend, vend), _ = prep
        out = base.copy()
        if var.size:
            done = t >= tend
            out[var[done]] = vend[done]
            for k in var[~done]:
                out[k] = self.waves[k].value(t)
        return out

    def u(self, t: float) -> np.ndarray:
        return self.U @ self.w(t)

    def nonlinear(self, x: np.ndarray):
        """Nonlinear currents f(x) (N,) and Jacobian df/dx (CSR)."""
        f = np.zeros(self.N)
        js = JacobianStamper()
        for d in self.nl:
            for r, i in d.load(x, js):
                f[r] += i
        J = self._Js.matrix(js.vals) if self.nl else sp.csr_matrix((self.N, self.N))
        return f, J

    def nonlinear_dense(self, x: np.ndarray):
        """Nonlinear currents f(x) (N,) and the Jacobian as a dense (N, N) array."""
        f = np.zeros(self.N)
        js = JacobianStamper()
        for d in self.nl:
            for r, i in d.load(x, js):
                f[r] += i
        if not self.nl:
            return f, np.zeros((self.N, self.N))
        flat = np.asarray(js.rows, dtype=np.int64) * self.N + np.asarray(js.cols, dtype=np.int64)
        J = np.bincount(flat, weights=js.vals, minlength=self.N * self.N).reshape(self.N, self.N)
        return f, J

    def node_names(self) -> list:
        return self.names[:self.n_nets]

    def label(self, k: int) -> str:
        return self.names[k]

    def null_names(self, M, cols=None, top: int = 5) -> list:
        """Unknowns taking part most in the (near) null space of M (names of columns ``cols``)."""
        cols = list(range(M.shape[1])) if cols is None else list(cols)
        A = M.toarray() if sp.issparse(M) else np.asarray(M)
        if A.size == 0:
            return []
        if A.shape[0] <= 2500:
            _, s, vt = np.linalg.svd(A)
            v = np.abs(vt[-1])
        else:  # pragma: no cover - large circuits: inverse iteration with a shift
            lu = spla.splu(sp.csc_matrix(M) + 1e-12 * sp.identity(M.shape[0], format="csc"))
            v = np.abs(lu.solve(np.random.default_rng(0).standard_normal(M.shape[0])))
        order = np.argsort(-v)
        return [self.names[cols[i]] for i in order[:top] if v[i] > 0.05 * v[order[0]]]

    # ------------------------------------------------------------------------------------------- reduction
    def reduce(self, states=None) -> "Reduced":
        """Explicit ODE of the linear system for the given piecewise-linear ``states`` (see module docstring)."""
        if states is not None:
            self.set_states(states)
        if self.nl:
            raise SimulationError("the exact piecewise-linear engine needs a circuit without smooth nonlinear "
                                  f"devices ({', '.join(d.name for d in self.nl[:5])}); use method='bdf'")
        return reduce_descriptor(self, self.G, self.C)


# ============================================================================================================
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


def constraint_rows(ckt: Circuit, G: sp.csr_matrix, C: sp.csr_matrix) -> np.ndarray:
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


DENSE_MAX = 1200   # unknowns up to which the reduction works on dense arrays (no sparse-call overhead)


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


def reduce_dense(ckt: Circuit, G, C, want_currents=None) -> "Reduced":
    """``reduce_descriptor`` on dense arrays (same algorithm; for circuits up to DENSE_MAX unknowns)."""
    N, m = ckt.N, ckt.m
    is_node = ckt.is_node
    if G is ckt.G and C is ckt.C:
        Gd, Cd = ckt.dense()
    else:
        Gd, Cd = _dense(G), _dense(C)
    Ud = ckt.__dict__.get("_Ud")
    if Ud is None or Ud.shape != (N, m):
        Ud = ckt._Ud = _dense(ckt.U)
    rc = _constraint_rows_dense(is_node, Gd, Cd)
    nodes = np.flatnonzero(is_node)
    kmask = ~is_node                                   # branch unknowns that are not constraints (sorted)
    kmask[rc] = False
    keep = np.flatnonzero(kmask)
    nn, c = nodes.size, rc.size
    key = ("dense", rc.tobytes(), Gd[rc].tobytes())
    cache = ckt.__dict__.setdefault("_elim_cache", {})
    hit = cache.get(key)
    if hit is None:
        if c:
            K = Gd[np.ix_(rc, nodes)]
            active = np.flatnonzero(np.any(K != 0, axis=0))
            pv = _pivot_columns(K[:, active])
            if pv is None:
                raise SingularCircuitError("voltage constraints are not independent (a loop of voltage sources, "
                                           "VCVS outputs or conducting ideal diodes) among: "
                                           + ", ".join(dict.fromkeys(ckt.owner[r] for r in rc[:8])))
            piv = active[pv]
            Bj = Gd[np.ix_(nodes, rc)]
            activer = np.flatnonzero(np.any(Bj != 0, axis=1))
            pr = _pivot_columns(Bj[activer].T)
            if pr is None:
                raise SingularCircuitError("branch currents of voltage constraints are not independent: "
                                           + ", ".join(ckt.owner[r] for r in rc[:6]))
            prow = activer[pr]
            free = np.setdiff1d(np.arange(nn), piv)
            nonp = np.setdiff1d(np.arange(nn), prow)
            Kp_lu = sla.lu_factor(K[:, piv])
            Bp = Bj[prow]
            Bp_lu = sla.lu_factor(Bp)
            PK = -sla.lu_solve(Kp_lu, K[:, free])
            QK = sla.lu_solve(Kp_lu, Ud[rc])
            W = sla.lu_solve(Bp_lu, Bj[nonp].T, trans=1).T if nonp.size else np.zeros((0, c))
        else:
            piv = prow = np.zeros(0, int)
            free = nonp = np.arange(nn)
            PK = np.zeros((0, nn))
            QK = np.zeros((0, m))
            W = np.zeros((nn, 0))
            Bp_lu = None
        hit = (piv, prow, free, nonp, PK, QK, W, Bp_lu)
        if len(cache) > 256:
            cache.clear()
        cache[key] = hit
    piv, prow, free, nonp, PK, QK, W, Bp_lu = hit
    nf, nk = free.size, keep.size
    nh = nf + nk
    colsel = np.concatenate([nodes[free], keep])       # x_hat -> full: identity part of Pm
    rowsel = np.concatenate([nodes[nonp], keep])       # Lt identity part
    pivn, prown = nodes[piv], nodes[prow]

    def right(X):          # X @ Pm   (X: (k, N)) -> (k, nh)
        out = X[:, colsel].copy()
        if c:
            out[:, :nf] += X[:, pivn] @ PK
        return out

    def left(X):           # Lt @ X   (X: (N, k)) -> (nh, k)
        out = X[rowsel].copy()
        if c and nonp.size:
            out[:nf] -= W @ X[prown]
        return out

    Qm = np.zeros((N, m))
    if c:
        Qm[pivn] = QK
    Gh = left(right(Gd))
    Ch = left(right(Cd))
    Uh = left(Ud - Gd @ Qm) if c else Ud[rowsel].copy()
    Udh = -left(Cd @ Qm) if c else np.zeros((nh, m))
    # ---- index-1 split
    Dm = np.any(Ch != 0, axis=0) | np.any(Ch != 0, axis=1)
    D = np.flatnonzero(Dm)
    Nn = np.flatnonzero(~Dm)
    CDD = Ch[np.ix_(D, D)]
    U1, S1, V1, U0, V0 = _split_capacitance(CDD)
    r = S1.size
    n0 = V0.shape[1]
    nz = nh - r
    GDD, GDN = Gh[np.ix_(D, D)], Gh[np.ix_(D, Nn)]
    GND, GNN = Gh[np.ix_(Nn, D)], Gh[np.ix_(Nn, Nn)]
    if n0 == 0:
        Mzz, Mzy, LzU, LzUd = GNN, GND @ V1, Uh[Nn], Udh[Nn]
    else:
        Mzz = np.block([[U0.T @ GDD @ V0, U0.T @ GDN], [GND @ V0, GNN]])
        Mzy = np.vstack([U0.T @ GDD @ V1, GND @ V1])
        LzU = np.vstack([U0.T @ Uh[D], Uh[Nn]])
        LzUd = np.vstack([U0.T @ Udh[D], Udh[Nn]])
    if nz:
        try:
            lu, pivs = sla.lu_factor(Mzz, check_finite=False)
            dg = np.abs(np.diag(lu))
            bad = dg.min() <= 1e-13 * max(dg.max(), 1e-300)
        except (ValueError, np.linalg.LinAlgError):
            bad = True
        if bad:
            cols = [int(colsel[Nn[j]]) for j in range(Nn.size)]
            if n0:
                cols = [int(colsel[D[np.argmax(np.abs(V0[:, j]))]]) for j in range(n0)] + cols
            Gyz = (U1.T @ (np.hstack([GDD @ V0, GDN]) if n0 else GDN)) if S1.size else np.zeros((0, nz))
            ycols = [int(colsel[D[np.argmax(np.abs(V1[:, i]))]]) for i in range(S1.size)]
            _raise_singular(ckt, Mzz, cols, Gyz, ycols)
        Z = sla.lu_solve((lu, pivs), np.hstack([Mzy, LzU, LzUd]), check_finite=False)
        Zy, Zw, Zd = Z[:, :r], Z[:, r:r + m], Z[:, r + m:]
    else:
        Zy, Zw, Zd = np.zeros((0, r)), np.zeros((0, m)), np.zeros((0, m))
    if r:
        GyD = U1.T @ GDD
        GyN = U1.T @ GDN
        Gyz = np.hstack([GyD @ V0, GyN]) if n0 else GyN
        Sinv = (1.0 / S1)[:, None]
        A = -Sinv * (GyD @ V1 - Gyz @ Zy)
        B = Sinv * (U1.T @ Uh[D] - Gyz @ Zw)
        Bd = Sinv * (U1.T @ Udh[D] - Gyz @ Zd)
    else:
        A = np.zeros((0, 0))
        B = Bd = np.zeros((0, m))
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

    def pm(X):             # Pm @ X  (X: (nh, k)) -> (N, k)
        out = np.zeros((N, X.shape[1]))
        out[colsel] = X
        if c:
            out[pivn] = PK @ X[:nf]
        return out

    Oy, Ow, Od = pm(Xy), pm(Xw) + Qm, pm(Xd)
    Odd = np.zeros((N, m))
    if c:
        if want_currents is None:
            want = ckt.__dict__.get("_want")
            if want is None:
                want = {d.find_branch() for d in ckt.pl if d.find_branch() is not None}
                want |= {d.find_branch() for d in ckt.devices if d.branch_kind == "source"}
                ckt._want = want
        else:
            want = set(want_currents)
        sel = np.array([k for k, rr in enumerate(rc) if rr in want], dtype=int)
        if sel.size:
            # C_p x' + G_p x = U_p w on the pivot rows gives the branch currents; x' = Oy y' + Ow w' + Od w''
            # with y' = A y + B w + Bd w'. Products are associated as (C_p Oy) A (c x N x r, then c x r x r)
            # instead of C_p (Oy A) (N x r x r): same quantity, a fraction of the flops.
            Cp = Cd[prown]
            Gp = Gd[prown].copy()
            Gp[:, rc] = 0.0
            Up = Ud[prown]
            Ox = np.hstack([Oy, Ow, Od])
            CO = Cp @ Ox
            COy, COw, COd = CO[:, :r], CO[:, r:r + m], CO[:, r + m:]
            GO = Gp @ Ox
            GOy, GOw, GOd = GO[:, :r], GO[:, r:r + m], GO[:, r + m:]
            if r:
                cdy, cdw, cdd = COy @ A, COy @ B, COy @ Bd + COw
            else:
                cdy, cdw, cdd = np.zeros((c, 0)), np.zeros((c, m)), COw
            rhs = np.hstack([-cdy - GOy, Up - cdw - GOw, -cdd - GOd, -COd])
            J = sla.lu_solve(Bp_lu, rhs)
            Oy[rc[sel]] = J[sel, :r]
            Ow[rc[sel]] = J[sel, r:r + m]
            Od[rc[sel]] = J[sel, r + m:r + 2 * m]
            Odd[rc[sel]] = J[sel, r + 2 * m:]
    ysel = colsel[D] if D.size else np.zeros(0, int)
    yproj = V1.T if r else np.zeros((0, D.size))
    return Reduced(A=A, B=B, Bd=Bd, Oy=Oy, Ow=Ow, Od=Od, Odd=Odd, ysel=ysel, yproj=yproj,
                   info={"constraints": int(c), "dynamic": int(r), "algebraic": int(nz), "unknowns": int(N)})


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


def _eliminate(ckt, G, U, rc):
    """Constraint elimination (depends only on the constraint rows and their values; cached per circuit)."""
    N, m = ckt.N, ckt.m
    is_node = ckt.is_node
    nodes = np.flatnonzero(is_node)
    keep = np.setdiff1d(np.flatnonzero(~is_node), rc)
    nn, c = nodes.size, rc.size
    Gn = G[nodes]
    Bp_lu = None
    # ---- 1. eliminate voltage constraints: x_nodes = P xf + Q w, node equations combined by L^T -------------
    if c:
        K = G[rc][:, nodes].tocsc()                          # (c, nn)
        active = np.flatnonzero(np.diff(K.indptr) > 0)
        pv = _pivot_columns(_dense(K[:, active]))
        if pv is None:
            raise SingularCircuitError("voltage constraints are not independent (a loop of voltage sources, "
                                       "VCVS outputs or conducting ideal diodes) among: "
                                       + ", ".join(dict.fromkeys(ckt.owner[r] for r in rc[:8])))
        piv = active[pv]
        Bj = Gn[:, rc].tocsr()                                 # (nn, c)
        activer = np.flatnonzero(np.diff(Bj.indptr) > 0)
        pr = _pivot_columns(_dense(Bj[activer]).T)
        if pr is None:
            raise SingularCircuitError("branch currents of voltage constraints are not independent: "
                                       + ", ".join(ckt.owner[r] for r in rc[:6]))
        prow = activer[pr]
    else:
        piv = prow = np.zeros(0, int)
    free = np.setdiff1d(np.arange(nn), piv)
    nonp = np.setdiff1d(np.arange(nn), prow)
    nf, nk = free.size, keep.size
    nh = nf + nk
    full_of_hat = np.concatenate([nodes[free], keep])
    if c:
        Kp_lu = _splu(K[:, piv])
        Bp_lu = _splu(Bj[prow])
        if Kp_lu is None or Bp_lu is None:
            raise SingularCircuitError("singular voltage-constraint block among: "
                                       + ", ".join(dict.fromkeys(ckt.owner[r] for r in rc[:8])))
        PK = -_solve(Kp_lu, K[:, free])                      # (c, nf)
        QK = _solve(Kp_lu, U[rc])                            # (c, m)
        WT = Bp_lu.solve(np.asfortranarray(_dense(Bj[nonp]).T), trans="T") if nonp.size else np.zeros((c, 0))
        PKs = sp.csr_matrix(np.where(np.abs(PK) > 1e-300, PK, 0.0))
        # Pm (N, nh)
        pm_rows = np.concatenate([nodes[free], keep, np.repeat(nodes[piv], PKs.getnnz(axis=1))])
        pm_cols = np.concatenate([np.arange(nf), nf + np.arange(nk), PKs.indices])
        pm_vals = np.concatenate([np.ones(nf + nk), PKs.data])
        Pm = sp.csr_matrix((pm_vals, (pm_rows, pm_cols)), shape=(N, nh))
        Qm = np.zeros((N, m))
        Qm[nodes[piv]] = QK
        WTs = sp.csr_matrix(np.where(np.abs(WT) > 1e-300, WT, 0.0))   # (c, nf): W = WT.T
        W = WTs.T.tocsr()
        lt_rows = np.concatenate([np.arange(nf), nf + np.arange(nk), np.repeat(np.arange(nf), W.getnnz(axis=1))])
        lt_cols = np.concatenate([nodes[nonp], keep, nodes[prow][W.indices]])
        lt_vals = np.concatenate([np.ones(nf + nk), -W.data])
        Lt = sp.csr_matrix((lt_vals, (lt_rows, lt_cols)), shape=(nh, N))
    else:
        Pm = sp.csr_matrix((np.ones(nh), (full_of_hat, np.arange(nh))), shape=(N, nh))
        Lt = Pm.T.tocsr()
        Qm = np.zeros((N, m))
    return (nodes, keep, nn, c, piv, prow, free, nonp, nf, nk, nh, full_of_hat, Pm, Lt, Qm, Bp_lu)


def reduce_descriptor(ckt: Circuit, G: sp.csr_matrix, C: sp.csr_matrix, want_currents=None,
                      dense: bool | None = None) -> Reduced:
    """See ``Circuit.reduce``. ``want_currents``: eliminated branch currents to reconstruct (default: those of
    piecewise-linear devices and V sources). Small circuits (<= DENSE_MAX unknowns, or ``dense=True``) use the
    dense implementation of the same algorithm. Raises SingularCircuitError naming the nets of a floating node or
    a source loop."""
    if dense or (dense is None and ckt.N <= DENSE_MAX):
        return reduce_dense(ckt, G, C, want_currents)
    N, m = ckt.N, ckt.m
    U = ckt.U.tocsr()
    is_node = ckt.is_node
    G = sp.csr_matrix(G)
    C = sp.csr_matrix(C)
    rc = constraint_rows(ckt, G, C)
    key = (rc.tobytes(), G[rc].tocsr().data.tobytes() if rc.size else b"",
           G[rc].tocsr().indices.tobytes() if rc.size else b"")
    cache = ckt.__dict__.setdefault("_elim_cache", {})
    hit = cache.get(key)
    if hit is None:
        hit = _eliminate(ckt, G, U, rc)
        if len(cache) > 256:
            cache.clear()
        cache[key] = hit
    (nodes, keep, nn, c, piv, prow, free, nonp, nf, nk, nh, full_of_hat, Pm, Lt, Qm, Bp_lu) = hit
    Qms = sp.csr_matrix(Qm)
    Gh = (Lt @ G @ Pm).tocsr()
    Ch = (Lt @ C @ Pm).tocsr()
    Ch.eliminate_zeros()
    Uh = _dense(Lt @ (U - G @ Qms))
    Udh = -_dense(Lt @ (C @ Qms))
    # ---- 2. index-1 split -----------------------------------------------------------------------------------
    Dm = np.zeros(nh, bool)
    Dm[np.diff(Ch.indptr) > 0] = True
    Dm[np.diff(Ch.tocsc().indptr) > 0] = True
    D = np.flatnonzero(Dm)
    Nn = np.flatnonzero(~Dm)
    CDD = _dense(Ch[D][:, D])
    U1, S1, V1, U0, V0 = _split_capacitance(CDD)
    r = S1.size
    n0 = V0.shape[1]
    nz = nh - r
    GhD = Gh[D]
    GhN = Gh[Nn]
    # algebraic block (rows: U0^T D-rows, N-rows; cols: V0 D-cols, N-cols)
    if n0 == 0:
        Mzz = GhN[:, Nn]
        Mzy = _dense(GhN[:, D]) @ V1 if r else np.zeros((Nn.size, 0))
        LzU = Uh[Nn]
        LzUd = Udh[Nn]
    else:
        GDD, GDN = _dense(GhD[:, D]), _dense(GhD[:, Nn])
        GND, GNN = _dense(GhN[:, D]), _dense(GhN[:, Nn])
        Mzz = sp.csr_matrix(np.block([[U0.T @ GDD @ V0, U0.T @ GDN], [GND @ V0, GNN]]))
        Mzy = np.vstack([U0.T @ GDD @ V1, GND @ V1])
        LzU = np.vstack([U0.T @ Uh[D], Uh[Nn]])
        LzUd = np.vstack([U0.T @ Udh[D], Udh[Nn]])
    if nz:
        lu = _splu(Mzz)
        if lu is None:
            cols = [int(full_of_hat[Nn[j]]) for j in range(Nn.size)]
            if n0:
                cols = [int(full_of_hat[D[np.argmax(np.abs(V0[:, j]))]]) for j in range(n0)] + cols
            Gyz = None
            if r and nz <= 4000:
                GyN_ = U1.T @ _dense(GhD[:, Nn]) if Nn.size else np.zeros((r, 0))
                Gyz = np.hstack([U1.T @ _dense(GhD[:, D]) @ V0, GyN_]) if n0 else GyN_
            ycols = [int(full_of_hat[D[np.argmax(np.abs(V1[:, i]))]]) for i in range(r)]
            _raise_singular(ckt, Mzz, cols, Gyz, ycols)
        Z = _solve(lu, np.hstack([Mzy, LzU, LzUd]))
        Zy, Zw, Zd = Z[:, :r], Z[:, r:r + m], Z[:, r + m:]
    else:
        Zy, Zw, Zd = np.zeros((0, r)), np.zeros((0, m)), np.zeros((0, m))
    # dynamic rows: U1^T (Gh_D x_hat)
    if r:
        GyD = U1.T @ _dense(GhD[:, D])
        GyN = U1.T @ _dense(GhD[:, Nn]) if Nn.size else np.zeros((r, 0))
        Gyy = GyD @ V1
        Gyz = np.hstack([GyD @ V0, GyN]) if n0 else GyN
        Sinv = (1.0 / S1)[:, None]
        A = -Sinv * (Gyy - Gyz @ Zy)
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
    zD, zN = (slice(0, n0), slice(n0, nz))
    if n0:
        Xy[D] -= V0 @ Zy[zD]
        Xw[D] += V0 @ Zw[zD]
        Xd[D] += V0 @ Zd[zD]
    Xy[Nn] = -Zy[zN]
    Xw[Nn] = Zw[zN]
    Xd[Nn] = Zd[zN]
    Oy = Pm @ Xy
    Ow = Pm @ Xw + Qm
    Od = Pm @ Xd
    Odd = np.zeros((N, m))
    if c:
        if want_currents is None:
            want = {d.find_branch() for d in ckt.pl if d.find_branch() is not None}
            want |= {d.find_branch() for d in ckt.devices if d.branch_kind == "source"}
        else:
            want = set(want_currents)
        sel = np.array([k for k, rr in enumerate(rc) if rr in want], dtype=int)
        if sel.size:
            # Bj[prow] j = U[prow] w - C[prow] x' - G[prow, not rc] x
            rowsP = nodes[prow]
            Cp = C[rowsP]
            Gp = G[rowsP].tolil()
            Gp[:, rc] = 0.0
            Gp = Gp.tocsr()
            Up = _dense(U[rowsP])
            dy_y, dy_w, dy_d = (Oy @ A, Oy @ B, Oy @ Bd + Ow) if r else (np.zeros((N, 0)), 0 * Ow, Ow)
            rhs = np.hstack([-(Cp @ dy_y) - Gp @ Oy, Up - Cp @ dy_w - Gp @ Ow, -(Cp @ dy_d) - Gp @ Od,
                             -(Cp @ Od)])
            J = Bp_lu.solve(np.asfortranarray(rhs))
            Oy[rc[sel]] = J[sel, :r]
            Ow[rc[sel]] = J[sel, r:r + m]
            Od[rc[sel]] = J[sel, r + m:r + 2 * m]
            Odd[rc[sel]] = J[sel, r + 2 * m:]
    ysel = full_of_hat[D] if D.size else np.zeros(0, int)
    yproj = V1.T if r else np.zeros((0, D.size))
    return Reduced(A=A, B=B, Bd=Bd, Oy=Oy, Ow=Ow, Od=Od, Odd=Odd, ysel=ysel, yproj=yproj,
                   info={"constraints": int(c), "dynamic": int(r), "algebraic": int(nz), "unknowns": int(N)})


def _zcols_names(ckt, Pm, Tz, nodes, free, keep, nf):
    full_of_hat = np.concatenate([nodes[free], keep])
    out = []
    for j in range(Tz.shape[1]):
        k = int(np.argmax(np.abs(Tz[:, j])))
        out.append(int(full_of_hat[k]))
    return out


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
