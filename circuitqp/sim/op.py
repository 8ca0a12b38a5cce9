"""DC operating point of a device-stamped circuit (circuitqp.sim.mna.Circuit; C open, L short).

Ideal diodes: single flips from a hint, block principal pivoting for many devices, then linear complementarity
on the diode ports (Lemke); smooth devices: Newton with junction limiting, then gmin stepping, then source
stepping. Used by the transient engines, the stability verdict, the board model and the realizations."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.errors import SimulationError, SingularCircuitError
from circuitqp.sim.events import _event_rows, _event_tols, _factor, _scales, switching_table
from circuitqp.sim.mna import Circuit


def operating_point(ckt: Circuit, t: float = 0.0, x_guess=None, hint=None) -> np.ndarray:
    """DC solution x (N,) at time t (sources at their t values; C open, L short). Sets the PL device states.

    ``hint``: diode states to try first (then single flips from there) before Lemke's method — circuits with
    positive feedback (NICs) can have several operating points, and the hint selects the intended one. Without
    one, a large circuit (more than BLOCK_PIVOT_MIN PL devices) tries its netlist's ``meta["op_hint"]`` first
    ({device name: 1} for the conducting devices, the others off; set by ``circuitqp.realize.realize`` from the
    ideal array's DC); small circuits keep Lemke's method, whose operating point they had before."""
    u = ckt.u(t)
    if ckt.nl:
        return _op_newton(ckt, u, x_guess)
    if not ckt.pl:
        return _factor(ckt, ckt.G).solve(u)
    if hint is None and len(ckt.pl) > BLOCK_PIVOT_MIN:
        meta_hint = _meta_hint(ckt)
        if meta_hint is not None:
            x = _op_greedy(ckt, u, meta_hint)
            if x is not None:
                return x
    if hint is not None:
        x = _op_greedy(ckt, u, hint)
        if x is not None:
            return x
    if len(ckt.pl) > BLOCK_PIVOT_MIN:
        if hint is None:
            sparse_hint = _sparse_dc_states(ckt)
            if sparse_hint is not None:
                x = _op_greedy(ckt, u, sparse_hint)
                if x is not None:
                    return x
        x = _op_block(ckt, u, hint)
        if x is not None:
            return x
    return _op_lcp(ckt, u)


def _meta_hint(ckt: Circuit):
    """Diode states (list, ckt.pl order) from the netlist's ``meta["op_hint"]`` ({device name: 1}), or None."""
    nl = getattr(ckt, "netlist", None)
    on = getattr(nl, "meta", {}).get("op_hint") if nl is not None else None
    if not on:
        return None
    on = {str(k).upper() for k, v in on.items() if v}
    return [int(d.name.upper() in on) for d in ckt.pl]


def _sparse_dc_states(ckt: Circuit):
    """Diode states (list, ckt.pl order) from the sparse active-set DC of the circuit's netlist
    (:func:`circuitqp.sim.dc.solve_dc`: interior-point classification, guided pivoting; linear in nnz), or None.
    A hint only (the netlist's DC source values; ``_op_greedy`` checks it at the actual time): for large op-amp
    arrays block pivoting from all-off stalls on a singular state set, and the Lemke fallback needs dense
    (N x p) port solves (21 GB at 10,000 variables)."""
    nl = getattr(ckt, "netlist", None)
    if nl is None:
        return None
    from circuitqp.sim.dc import solve_dc
    try:
        on = solve_dc(nl, check=False).diode_on
    except Exception:  # noqa: BLE001 - only a hint: the other methods remain
        return None
    if not all(d.name in on for d in ckt.pl):
        return None
    return [int(on[d.name]) for d in ckt.pl]


LCP_MAX_ENTRIES = 2.5e8   # N x p entries above which Lemke's dense port solves are refused (2 GB of doubles)
BLOCK_PIVOT_MIN = 400   # PL devices above which the DC first tries block pivoting (Lemke is dense, O(p^2) memory)


def _violations(ckt, u):
    """DC solution x of the current PL states, their switching functions g, tolerances and the indices of the
    violating devices (g < -tol); all None when the state set is singular."""
    try:
        x = _factor(ckt, ckt.G).solve(u)
    except SingularCircuitError:
        return None, None, None, None
    g = _event_rows(ckt) @ x
    tol = _event_tols(ckt, *_scales(ckt, x))
    return x, g, tol, np.flatnonzero(g < -tol)


def _op_block(ckt, u, states=None, max_iter: int = 60):
    """Consistent PL states by block principal pivoting: solve, switch every violating device at once, repeat;
    one sparse LU per iteration. None when it stalls (the violation count does not drop for 5 iterations, or
    a state set repeats) or hits a singular state set; the caller then uses Lemke."""
    ckt.set_states(states if states is not None else [0] * len(ckt.pl))
    seen = set()
    best, stall = None, 0
    for _ in range(max_iter):
        x, g, tol, bad = _violations(ckt, u)
        if x is None:
            return None
        if not bad.size:
            return x
        if best is None or bad.size < best:
            best, stall = bad.size, 0
        else:
            stall += 1
            if stall >= 5:
                return None
        key = ckt.states()
        if key in seen:
            return None
        seen.add(key)
        for k in bad:
            ckt.pl[k].switch()
        ckt.sync()
    return None


def _op_greedy(ckt, u, states, max_flips=None):
    """Consistent diode states by single flips from ``states`` (None when it cycles or gives up); above
    BLOCK_PIVOT_MIN devices the vectorized low-rank form of the same rule (:func:`_op_greedy_sparse`)."""
    if len(ckt.pl) > BLOCK_PIVOT_MIN:
        return _op_greedy_sparse(ckt, u, states, max_flips)
    return _op_greedy_loop(ckt, u, states, max_flips)


def _op_greedy_loop(ckt, u, states, max_flips=None):
    """The single-flip rule device by device: one factorization per flip."""
    ckt.set_states(states)
    seen = {ckt.states()}
    for _ in range(max_flips or 2 * len(ckt.pl) + 10):
        x, g, tol, bad = _violations(ckt, u)
        if x is None:
            return None
        if not bad.size:
            return x
        k = int(bad[np.argmax(-g[bad] / tol[bad])])
        ckt.pl[k].switch()
        ckt.sync()
        key = ckt.states()
        if key in seen:
            return None
        seen.add(key)
    return None


class _Switches:
    """Vectorized PL-device bookkeeping for the large-circuit DC: states (int8), the switching-function rows of
    both states on one pattern and which of them measure a current (tolerance class), so that evaluating every
    device's switching function and tolerance costs one sparse product, not a Python loop over the devices."""

    def __init__(self, ckt):
        self.ckt = ckt
        pl = ckt.pl
        n = len(pl)
        self.st = np.fromiter((int(d.state) for d in pl), dtype=np.int8, count=n)
        r, c, v0, v1, self.cur = switching_table(ckt)
        shape = (n, ckt.N)
        self.E0 = sp.csr_matrix((v0, (r, c)), shape=shape)
        self.E1 = sp.csr_matrix((v1, (r, c)), shape=shape)

    def g(self, x):
        """Switching functions (n_pl,) of the present states at x."""
        return np.where(self.st == 1, self.E1 @ x, self.E0 @ x)

    def tol(self, x):
        vs, is_ = _scales(self.ckt, x)
        cur = np.where(self.st == 1, self.cur[1], self.cur[0])
        return np.where(cur, 1e-9 * is_ + 1e-15, 1e-9 * vs + 1e-12)

    def set(self, states):
        self.st[:] = np.asarray(states, np.int8)
        self.ckt.set_states(self.st)

    def flip(self, k):
        d = self.ckt.pl[k]
        d.switch()
        self.st[k] ^= 1
        self.ckt.restamp([d])


class _LowRankDC:
    """DC solves G(s) x = u for state sets near a base set: one sparse LU of the base G0 and a
    Woodbury correction on the rows of G that differ (a switched ideal diode changes its own branch row); more
    than ``max_rank`` rows, or a near-singular capacitance matrix of the correction, refactor."""

    def __init__(self, ckt, max_rank: int = 48):
        self.ckt, self.max_rank = ckt, max_rank
        self.lu = None
        self.Zc = {}

    def _refactor(self):
        ckt = self.ckt
        self.lu = _factor(ckt, ckt.G)
        self.G0 = ckt.G.copy()
        self.Zc = {}
        self.factorizations = getattr(self, "factorizations", 0) + 1

    def solve(self, u):
        """x (N,) for the present states; SingularCircuitError when the state set is singular."""
        import scipy.linalg as sla
        ckt = self.ckt
        if self.lu is None:
            self._refactor()
            return self.lu.solve(u)
        D = (ckt.G - self.G0).tocsr()
        D.eliminate_zeros()
        rows = np.flatnonzero(np.diff(D.indptr) > 0)
        if rows.size == 0:
            return self.lu.solve(u)
        if rows.size > self.max_rank:
            self._refactor()
            return self.lu.solve(u)
        miss = [r for r in rows if r not in self.Zc]
        if miss:
            Em = np.zeros((ckt.N, len(miss)))
            Em[miss, np.arange(len(miss))] = 1.0
            Zm = self.lu.solve(Em)
            for j, r in enumerate(miss):
                self.Zc[r] = Zm[:, j]
        V = D[rows]
        Z = np.column_stack([self.Zc[r] for r in rows])
        S = np.eye(rows.size) + V @ Z
        S_lu = sla.lu_factor(S)
        piv = np.abs(np.diag(S_lu[0]))
        if not np.all(np.isfinite(piv)) or piv.min() <= 1e-12 * max(piv.max(), 1e-300):
            self._refactor()            # raises SingularCircuitError when the state set itself is singular
            return self.lu.solve(u)
        def apply(b):
            y = self.lu.solve(b)
            return y - Z @ sla.lu_solve(S_lu, V @ y)
        x = apply(u)
        return x + apply(u - ckt.G @ x)           # one step of iterative refinement


def _op_greedy_sparse(ckt, u, states, max_flips=None):
    """``_op_greedy`` for many PL devices: the same single-flip rule (most violated device first, None on a
    repeated state set, a singular one, or after ``max_flips``), with the switching functions and tolerances
    vectorized (:class:`_Switches`) and each flipped state solved by a low-rank update of one LU
    (:class:`_LowRankDC`) instead of a factorization per flip."""
    sw = _Switches(ckt)
    sw.set(states)
    solver = _LowRankDC(ckt)
    seen = {sw.st.tobytes()}
    for _ in range(max_flips or 2 * len(ckt.pl) + 10):
        try:
            x = solver.solve(u)
        except SingularCircuitError:
            return None
        g = sw.g(x)
        tol = sw.tol(x)
        bad = np.flatnonzero(g < -tol)
        if not bad.size:
            return x
        k = int(bad[np.argmax(-g[bad] / tol[bad])])
        sw.flip(k)
        key = sw.st.tobytes()
        if key in seen:
            return None
        seen.add(key)
    return None


def _op_lcp(ckt: Circuit, u: np.ndarray) -> np.ndarray:
    from circuitqp.sim.dc import lemke
    p = len(ckt.pl)
    if p * ckt.N > LCP_MAX_ENTRIES:
        raise SimulationError(f"DC operating point: no consistent state of the {p} ideal diodes found by single "
                              f"flips or block pivoting, and Lemke's method would need {p * ckt.N * 8 / 2**30:.3g} "
                              f"GiB of dense port solves (limit {LCP_MAX_ENTRIES:.3g} entries)")
    ckt.set_states([0] * len(ckt.pl))
    lu = _factor(ckt, ckt.G)
    x0 = lu.solve(u)
    E = np.zeros((ckt.N, p))
    for k, d in enumerate(ckt.pl):
        E[d.find_branch(), k] = 1.0
    Xe = lu.solve(E)
    Ev = _event_rows(ckt)          # OFF state: reverse voltage
    q = Ev @ x0
    M = Ev @ Xe
    i_d, _ = lemke(M, q)
    vs, is_ = _scales(ckt, x0)
    on = i_d > 1e-13 * max(1.0, is_)
    ckt.set_states(on.astype(int))
    x = _factor(ckt, ckt.G).solve(u)
    g = _event_rows(ckt) @ x
    tol = _event_tols(ckt, *_scales(ckt, x))
    if np.any(g < -1e3 * tol):
        # degenerate vertex: keep Lemke's currents (exact for the complementarity solution)
        ckt.set_states([0] * p)
        x = x0 + Xe @ i_d
        for k, d in enumerate(ckt.pl):
            x[d.find_branch()] = i_d[k]
        ckt.set_states(on.astype(int))
    return x


def _newton(ckt, u, x, gshunt=0.0, scale=1.0, maxit=200):
    """Newton on G x + f(x) + gshunt*x_nodes = scale*u. Returns (x, converged, iterations)."""
    Gs = ckt.G
    if gshunt:
        Gs = Gs + sp.diags(np.where(ckt.is_node, gshunt, 0.0))
    for it in range(maxit):
        f, J = ckt.nonlinear(x)
        F = Gs @ x + f - scale * u
        try:
            lu = spla.splu(sp.csc_matrix(Gs + J))
        except RuntimeError:
            return x, False, it
        dx = -lu.solve(F)
        xn = x + dx
        for d in ckt.nl:
            d.limit(xn, x)
        step = xn - x
        x = xn
        vs, is_ = _scales(ckt, x)
        if np.all(np.abs(step[ckt.is_node]) <= 1e-9 * vs + 1e-12) and \
                np.all(np.abs(step[~ckt.is_node]) <= 1e-9 * is_ + 1e-15):
            return x, True, it + 1
    return x, False, maxit


def _op_newton(ckt: Circuit, u: np.ndarray, x_guess=None) -> np.ndarray:
    x = np.zeros(ckt.N) if x_guess is None else np.array(x_guess, float)
    if ckt.pl:
        return _op_mixed(ckt, u, x)
    xs, ok, _ = _newton(ckt, u, x)
    if ok:
        return xs
    # gmin stepping
    xg = np.zeros(ckt.N)
    ok = True
    for gs in 10.0 ** np.arange(-2, -13, -1):
        xg, ok, _ = _newton(ckt, u, xg, gshunt=gs)
        if not ok:
            break
    if ok:
        xs, ok, _ = _newton(ckt, u, xg)
        if ok:
            return xs
    # source stepping
    xs = np.zeros(ckt.N)
    for sc in np.linspace(0.05, 1.0, 20):
        xs, ok, _ = _newton(ckt, u, xs, scale=sc)
        if not ok:
            break
    if ok:
        return xs
    f, _ = ckt.nonlinear(xs)
    res = np.abs(ckt.G @ xs + f - u)
    worst = [ckt.names[i] for i in np.argsort(-res)[:5]]
    raise SimulationError("DC operating point: Newton, gmin stepping and source stepping failed; largest "
                          f"residuals at {', '.join(worst)}")


def _op_mixed(ckt, u, x):
    seen = set()
    for _ in range(4 * len(ckt.pl) + 10):
        xs, ok, _ = _newton(ckt, u, x)
        if not ok:
            xs = _op_newton_states(ckt, u)
        g = _event_rows(ckt) @ xs
        tol = _event_tols(ckt, *_scales(ckt, xs))
        bad = g < -tol
        if not bad.any():
            return xs
        k = int(np.argmax(-g / tol))
        ckt.pl[k].switch()
        ckt.sync()
        key = ckt.states()
        if key in seen:
            break
        seen.add(key)
        x = xs
    raise SimulationError("DC operating point: no consistent ideal-diode state with the smooth devices")


def _op_newton_states(ckt, u):
    saved = list(ckt.nl)
    try:
        pl = ckt.pl
        ckt.pl = []
        return _op_newton(ckt, u)
    finally:
        ckt.pl = pl
        ckt.nl = saved
