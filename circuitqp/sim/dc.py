"""Exact piecewise-linear DC operating point: linear elements plus IDEAL diodes.

The linear system comes from the one MNA kernel (:class:`circuitqp.sim.mna.PortSystem`: the devices' own stamps,
C open, L short): a sparse MNA system Y x = u. Each diode is a port (anode a, cathode c) carrying current i >= 0
from a to c. The port voltages are affine in the port
currents, v = v0 + Z i (Z from sparse solves), and an ideal diode requires

    i >= 0,   w = -v >= 0,   i * w = 0,

a linear complementarity problem  w = q + M i  with q = -v0, M = -Z. Two methods, neither a QP solver:

* ``lemke`` (small diode counts, default up to ``LEMKE_LIMIT`` diodes): Lemke's complementary pivoting on the
  dense port matrix Z (#diodes^2 memory). Ray termination means no consistent diode state exists (for a QP
  array: the QP is infeasible).
* ``active_set`` (large diode counts): block principal pivoting (Judice & Pires) on the diode states directly in
  the sparse MNA: each iteration solves the MNA with on-diodes as 0-V branches and off-diodes open (one sparse LU),
  then flips every diode that violates its law (off with v > 0, on with i < 0) while the number of violations
  falls, and one diode at a time (Murty's least-index rule, finite for P-matrix LCPs) when it stalls. Memory and
  time scale with the MNA's nonzeros. Without a warm start it starts from an interior-point classification
  (:func:`_interior_point`: a primal-dual path on the same MNA, one sparse LU per Newton step, 9-15 steps at any
  size) and flips the least confident violated diodes first; an all-off start is the fallback. It falls back to
  Lemke on cycling or a singular state when the diode count allows, else raises SimulationError.
  :func:`solve_dc_array` solves a synthesis array without building its Netlist (same result).

The diode states found are used for one final exact linear solve and checked (i >= 0 on, v <= 0 off: the
active-set method to ACTIVE_SET_TOL = 1e-9 of the diode's local voltage scale and the circuit's current scale,
both methods to 1e-7 relative at the end). No QP solver is involved.
"""
from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.errors import InfeasibleError, InputError, SimulationError, SingularCircuitError
from circuitqp.netlist.ir import GROUND, Netlist
from circuitqp.sim.mna import PortSystem, no_gc
from circuitqp.sim.result import Branches, DCResult, branch_key  # noqa: F401 (DCResult re-export)


def _MNA(nl, source_scale: float = 1.0) -> PortSystem:
    """The DC port form of the MNA kernel for ``nl`` (:class:`circuitqp.sim.mna.PortSystem`: device stamps, C open,
    L short, every diode a port)."""
    return PortSystem.from_netlist(nl, source_scale)


def lemke(M: np.ndarray, q: np.ndarray, max_pivots: int | None = None, tol: float = 1e-11):
    """Solve the LCP  w = q + M z >= 0, z >= 0, w'z = 0  by Lemke's method (covering vector of ones).

    Returns (z, pivots). Raises InfeasibleError on ray termination."""
    n = q.size
    if n == 0 or np.all(q >= 0):
        return np.zeros(n), 0
    max_pivots = max_pivots or 50 * n + 1000
    scale = max(1.0, float(np.abs(M).max(initial=0.0)), float(np.abs(q).max()))
    # tableau columns: [w (n) | z (n) | z0 | q]; rows: w - M z - e z0 = q
    T = np.zeros((n, 2 * n + 2))
    T[:, :n] = np.eye(n)
    T[:, n:2 * n] = -M
    T[:, 2 * n] = -1.0
    T[:, -1] = q
    basis = np.arange(n)  # w basic
    r = int(np.argmin(q))
    entering = 2 * n      # z0
    pivots = 0

    def pivot(row, col):
        T[row] /= T[row, col]
        others = np.arange(n) != row
        T[others] -= np.outer(T[others, col], T[row])

    while True:
        pivot(r, entering)
        leaving = basis[r]
        basis[r] = entering
        pivots += 1
        if leaving == 2 * n:
            break
        if pivots > max_pivots:
            raise SimulationError(f"Lemke: no convergence after {pivots} pivots")
        # complement of the leaving variable enters
        entering = leaving + n if leaving < n else leaving - n
        col = T[:, entering]
        pos = col > tol * scale
        if not np.any(pos):
            raise InfeasibleError("no consistent diode state (ray termination): the circuit's constraints are "
                                  "inconsistent (an infeasible QP, or a feasible QP whose realized circuit, with its "
                                  "part values and scaling, has no operating point)")
        ratios = np.full(n, np.inf)
        ratios[pos] = T[pos, -1] / col[pos]
        rmin = ratios.min()
        ties = np.flatnonzero(ratios <= rmin + 1e-12 * max(1.0, abs(rmin)))
        # prefer z0 leaving; otherwise the largest pivot element
        z0_rows = [t for t in ties if basis[t] == 2 * n]
        r = int(z0_rows[0]) if z0_rows else int(ties[np.argmax(col[ties])])
    z = np.zeros(n)
    for i, b in enumerate(basis):
        if n <= b < 2 * n:
            z[b - n] = T[i, -1]
    return np.maximum(z, 0.0), pivots


LEMKE_LIMIT = 300          # method="auto": Lemke up to this many diodes, the sparse active-set method above
LEMKE_FALLBACK_LIMIT = 3000   # the active-set method falls back to Lemke (dense Z) up to this many diodes
LEMKE_FALLBACK_ENTRIES = 25_000_000   # ... and while the dense (MNA size x diodes) port solve fits (~200 MB)
BLOCK_BUDGET = 10             # active set: block steps allowed without a new fewest-violations record
GUIDED_STEPS = 60             # active set from an interior-point start: least-confident-first steps before the
                              # ordinary block rule takes over
IP_MAX_ITER = 60              # interior-point classification: Newton steps (one sparse LU each)
IP_MU_TOL = 1e-15             # ... stops at mean complementarity i*w below this x (voltage scale)^2
ACTIVE_SET_TOL = 1e-9         # active set: relative violation (of i >= 0, v <= 0) accepted as satisfied


def solve_dc(nl: Netlist, source_scale: float = 1.0, check: bool = True, method: str = "auto",
             initial_on=None, max_iter: int = 1000, cold_start: str = "interior") -> DCResult:
    """Exact DC operating point of ``nl`` with every D treated as an ideal diode (SI units).

    ``source_scale`` multiplies every independent source (the operating point is then scaled exactly, since the
    diode states of a piecewise-linear network are scale invariant). ``method``: "lemke" (dense port matrix,
    #diodes^2 memory), "active_set" (sparse, one MNA LU per iteration) or "auto" (Lemke up to LEMKE_LIMIT
    diodes). ``initial_on``: starting diode states for the active-set method (dict D name -> bool, or a bool
    array in netlist order), e.g. a previous operating point of a similar circuit; ``max_iter`` bounds its
    iterations. ``cold_start`` (active-set method without ``initial_on``): "interior" (default) classifies the
    diodes by a primal-dual interior-point path on the same MNA (:func:`_interior_point`) and pivots from there,
    least confident diodes first; "off" starts from all diodes off. Raises InfeasibleError when no consistent
    diode state exists (Lemke's ray), SimulationError when the active-set method does not converge and the
    circuit is too large for Lemke."""
    if method not in ("auto", "lemke", "active_set"):
        raise InputError(f"solve_dc method {method!r}: use 'auto', 'lemke' or 'active_set'")
    if cold_start not in ("interior", "off"):
        raise InputError(f"solve_dc cold_start {cold_start!r}: use 'interior' or 'off'")
    if check:
        nl.check()
    m = _MNA(nl, source_scale)
    nd = len(m.diodes)
    use_lemke = nd > 0 and (method == "lemke" or (method == "auto" and nd <= LEMKE_LIMIT))
    lu = x0 = None
    if nd == 0 or use_lemke or initial_on is None:
        # the all-off solution (a warm-started active-set solve factors its own start state instead; a singular
        # circuit raises SingularCircuitError there as here)
        lu = m.factor()
        x0 = lu.solve(m.u)
    pivots = 0
    if nd:
        res = None
        if not use_lemke:
            if initial_on is None and cold_start == "interior":
                ip = _interior_point(m, x0)
                if ip is not None:
                    res = _active_set(m, x0, ip[0], min(max_iter, 2 * GUIDED_STEPS), confidence=ip[1])
                    if res is not None:
                        res = res[:3] + (res[3] + ip[2],)
            if res is None:
                res = _active_set(m, x0, _initial_states(m, initial_on), max_iter)
            if res is None:
                if nd > LEMKE_FALLBACK_LIMIT or nd * m.N > LEMKE_FALLBACK_ENTRIES:
                    raise SimulationError(f"ideal DC: the active-set method found no consistent state of the {nd} "
                                          f"diodes in {max_iter} iterations (cycling or singular states); too many "
                                          f"diodes for the Lemke fallback (limit {LEMKE_FALLBACK_LIMIT} diodes, "
                                          f"{LEMKE_FALLBACK_ENTRIES:.3g} port-solve entries)")
                if lu is None:
                    lu = m.factor()
                    x0 = lu.solve(m.u)
                use_lemke = True
        if use_lemke:
            x, cur, on, pivots = _lemke_dc(m, lu, x0)
        else:
            x, cur, on, pivots = res
    else:
        on = np.zeros(0, bool)
        x = x0
        cur = np.zeros(0)
    volts = {GROUND: 0.0}
    for n, i in m.idx.items():
        volts[n] = float(x[i])
    currents = Branches()
    for name, j in m.bidx.items():
        dict.__setitem__(currents, branch_key(name), float(x[j]))
    for k, d in enumerate(m.diodes):
        dict.__setitem__(currents, branch_key(d.name), float(cur[k]))
    return DCResult(voltages=volts, currents=currents,
                    diode_on={d.name: bool(on[k]) for k, d in enumerate(m.diodes)}, pivots=pivots, x=x[:m.N])


def _initial_states(m: PortSystem, initial_on) -> np.ndarray:
    nd = len(m.diodes)
    if initial_on is None:
        return np.zeros(nd, bool)
    if isinstance(initial_on, dict):
        return np.array([bool(initial_on.get(d.name, False)) for d in m.diodes], bool)
    on = np.asarray(initial_on, bool).reshape(-1)
    if on.size != nd:
        raise InputError(f"initial_on: {on.size} states for {nd} diodes")
    return on


REGULARIZED_LEMKE_EPS = 1e-12   # degenerate route: Lemke on M + eps max|M_kk| I (a series resistor per diode)


def degenerate_lcp_state(M: np.ndarray, q: np.ndarray, eps: float = REGULARIZED_LEMKE_EPS):
    """Conducting set (n,) bool of a solution of the LCP w = q + M z >= 0, z >= 0, z'w = 0 with a symmetric
    positive semidefinite, singular M (a convex array at a degenerate vertex: more active rows than the solution
    needs, so the currents are not unique and plain Lemke's pivots lose the basis), or None.

    Lemke on M + eps max|M_kk| I (positive definite: no ray in exact arithmetic; physically a tiny series
    resistance per diode) gives the support S; a basic solution of {z_S >= 0 : M_SS z_S = -q_S} (HiGHS dual
    simplex, rows scaled to unit max) drops the dependent ports (for a PSD M their voltages follow the kept ones,
    so the off-rows' w is unchanged). Returns its support; the caller solves and checks that state exactly
    (nothing here is trusted). None when M is not symmetric, Lemke fails or the purification LP is infeasible."""
    from scipy.optimize import linprog
    n = q.size
    mmax = float(np.abs(M).max(initial=0.0))
    if n == 0 or mmax == 0 or np.abs(M - M.T).max() > 1e-8 * mmax:
        return None
    dm = max(float(np.abs(np.diag(M)).max()), 1e-300)
    try:
        z, _ = lemke(M + eps * dm * np.eye(n), q)
    except (InfeasibleError, SimulationError):
        return None
    S = np.flatnonzero(z > 0)
    on = np.zeros(n, bool)
    if S.size == 0:
        return on
    MS = M[np.ix_(S, S)]
    rs = 1.0 / np.maximum(np.abs(MS).max(axis=1), 1e-300)
    sol = linprog(np.zeros(S.size), A_eq=MS * rs[:, None], b_eq=-q[S] * rs, bounds=(0, None), method="highs-ds")
    if sol.status != 0:
        return None
    on[S[sol.x > 0]] = True
    return on


def _lemke_dc(m: PortSystem, lu, x0: np.ndarray):
    """Lemke on the dense port matrix, then the exact solve with the found states: (x, currents, on, pivots).
    When plain Lemke ends on a ray or does not converge and the port matrix is symmetric (a convex array), the
    degenerate route (:func:`degenerate_lcp_state`) proposes a state, which the sparse active-set method solves,
    corrects and checks exactly; InfeasibleError when that fails too."""
    Bd = m.B.toarray()
    YiB = lu.solve(Bd)
    Z = -(Bd.T @ YiB)         # v = v0 + Z i ; v = V(anode) - V(cathode) = -B^T x
    v0 = -(Bd.T @ x0)
    try:
        i_d, pivots = lemke(-Z, -v0)
    except (InfeasibleError, SimulationError) as exc:
        on = degenerate_lcp_state(-Z, -v0)
        res = None if on is None else _active_set(m, x0, on, 200)
        if res is None:
            raise exc
        x, cur, on, solves = res
        return x, cur, on, solves
    on = i_d > 0
    # final exact solve with the found states: on-diodes are 0-V sources, off-diodes open
    try:
        x = _solve_with_states(m, on)
        cur = _diode_currents(m, x, on)
    except SingularCircuitError:   # degenerate vertex (dependent active rows): keep the Lemke point
        x = x0 + YiB @ i_d
        cur = i_d
    # verify; on a degenerate vertex tiny negative currents can appear: fall back to the Lemke currents
    v = -(m.B.T @ x[:m.N])
    vscale = max(1.0, float(np.abs(x[:len(m.nodes)]).max(initial=0.0)))
    iscale = max(1e-12, float(np.abs(cur).max(initial=0.0)))
    if np.any(v[~on] > 1e-7 * vscale) or np.any(cur[on] < -1e-7 * iscale):
        x = x0 + YiB @ i_d
        cur = i_d
    return x, cur, on, pivots


def _active_set(m: PortSystem, x0: np.ndarray | None, on: np.ndarray, max_iter: int,
                confidence: np.ndarray | None = None, solver=None):
    """Block principal pivoting on the diode states in the sparse MNA (module docstring).

    Every diode violating its law is flipped while the number of violations falls (Judice-Pires; BLOCK_BUDGET
    extra block steps are allowed without a new record, then the most violated diode alone is flipped); a block
    whose state is singular (dependent conducting rows) is halved, most violated diodes first; a repeated state
    switches to Murty's least-index single flips. With ``confidence`` (nd,) (an interior-point classification's
    |log10 i/w|, :func:`_interior_point`) the start is trusted: only the least confident violated diodes are flipped
    (those within one decade of the least confident one) for up to GUIDED_STEPS steps, after which (or on a repeated
    state) the rules above take over. States are solved by :class:`_StateSolver` (few LUs); the final
    state is re-solved with its own LU and re-checked. Returns (x (N,), currents (nd,), on, state solves) at a
    state satisfying i >= 0 (on) and v <= 0 (off) to ACTIVE_SET_TOL, or None when it cycles, meets only singular
    states, or exceeds ``max_iter`` state solves. ``solver``: a :class:`_StateSolver` of ``m`` whose base is
    already factored (:meth:`_StateSolver.adopt`, e.g. a cached LU of the start state): no factorization at the
    start, and states near its base are bordered solves of it; after the call its base is the final state's LU."""
    nd = len(m.diodes)
    nn = len(m.nodes)
    ss = solver if solver is not None else _StateSolver(m)
    try:
        if solver is not None and solver.base is not None:
            x, cur = ss.solve(on)
            if not np.array_equal(ss.base, on):
                x, cur = ss.exact(on)
        else:
            x, cur = ss.exact(on)
    except SingularCircuitError:
        # dependent conducting ports (a degenerate vertex: more active rows than the solution needs): keep an
        # independent subset, most confident first; the dropped ports then carry 0 A at 0 V (see independent)
        red = ss.independent(on, None if confidence is None else -confidence)
        try:
            if red is None:
                raise SingularCircuitError("singular diode state")
            on = red
            x, cur = ss.exact(on)
        except SingularCircuitError:
            on = np.zeros(nd, bool)
            x, cur = ss.exact(on)
    # voltage scale: the all-off solution x0, or (warm start, x0 None) the start state's solution
    vs = max(float(np.abs((x if x0 is None else x0)[:nn]).max(initial=0.0)), float(np.abs(m.u).max(initial=0.0)),
             1e-300)
    gs = max(float(np.abs(m.Y.data).max(initial=0.0)), 1e-300)
    # flip / acceptance thresholds: violations below ACTIVE_SET_TOL are rounding-level and accepted. The current
    # test uses the circuit's current scale; the voltage test is local: an off diode's v is its row's constraint
    # violation over the row's conductance sum, so it is compared with the voltages at its own terminals (rhs and
    # star average), floored at 1e-3 of the circuit's voltage scale
    Bt = sp.csr_matrix(abs(m.B.T))
    ti = ACTIVE_SET_TOL * vs * gs
    best, budget, murty = nd + 1, BLOCK_BUDGET, False
    guided = GUIDED_STEPS if confidence is not None else 0
    seen = set()
    exact = True
    solves = 1
    while solves <= max_iter:
        v = -(m.B.T @ x)
        tv = ACTIVE_SET_TOL * np.maximum(Bt.multiply(np.abs(x)[None, :]).max(axis=1).toarray().reshape(-1),
                                         1e-3 * vs)
        viol = np.where(on, -cur / ti, v / tv)
        bad = np.flatnonzero((~on & (v > tv)) | (on & (cur < -ti)))
        if bad.size == 0:
            if not exact:          # bordered solve: confirm with the state's own factorization
                x, cur = ss.exact(on)
                exact = True
                solves += 1
                continue
            vscale = max(1.0, float(np.abs(x[:nn]).max(initial=0.0)))
            iscale = max(1e-12, float(np.abs(cur).max(initial=0.0)))
            if np.any(v[~on] > 1e-7 * vscale) or np.any(cur[on] < -1e-7 * iscale):   # pragma: no cover
                return None
            cur = np.where(on, np.maximum(cur, 0.0), 0.0)
            return x, cur, on, solves
        key = np.packbits(on).tobytes()
        if key in seen:
            murty = True           # a repeated state: cycling -> least-index single flips from here
        seen.add(key)
        order = bad[np.argsort(-viol[bad], kind="stable")]   # most violated first
        if guided > 0 and not murty:
            # near-correct start: a flip of a confidently classified diode would cascade along whole arcs (the
            # violations there are caused by the few misclassified, weakly determined diodes): flip those first
            guided -= 1
            order = bad[np.argsort(confidence[bad], kind="stable")]
            block = int(np.searchsorted(np.sort(confidence[bad]), confidence[order[0]] + 1.0, side="right"))
        elif murty:
            order = bad[::-1]                          # largest index first
            block = 1
        elif bad.size < best:
            best, budget = bad.size, BLOCK_BUDGET
            block = bad.size
        elif budget > 0:
            budget -= 1
            block = bad.size
        else:
            block = 1                                  # stalled: the most violated diode alone
        # try the block; halve it on a singular state; single flips try the next candidate
        start = 0
        while True:
            if solves > max_iter or start >= order.size:
                return None
            flip = order[start:start + block] if block == 1 else order[:block]
            trial = on.copy()
            trial[flip] = ~trial[flip]
            solves += 1
            try:
                x, cur = ss.solve(trial)
            except SingularCircuitError:
                if block > 1:
                    block //= 2
                else:
                    start += 1
                continue
            on = trial
            exact = ss.base is not None and np.array_equal(ss.base, on)
            break
    return None


def _interior_point(m: PortSystem, x0: np.ndarray, max_iter: int | None = None, mu_tol: float | None = None):
    """Classify the ideal diodes by a primal-dual interior-point path (Mehrotra predictor-corrector) on the MNA.

    Unknowns: MNA vector x (N,), diode currents i (nd,) and reverse voltages w (nd,) (V; currents scaled by the
    median node conductance so both are in V); equations Y x - B i = u, w = -v = B' x, i * w = mu -> 0 with i, w > 0.
    Each Newton step is one sparse LU of Y + B diag(i/w) B' (a diode becomes its companion conductance i/w, as in
    SPICE's Newton step), so the cost is (steps) x (one MNA factorization) -- independent of how many diodes switch.
    Monotone LCPs (the port matrix of a convex-QP array is PSD) keep Y + B G B' nonsingular for G > 0. The path is
    followed until mu < IP_MU_TOL (voltage scale)^2 or it stalls. Returns (on, confidence, LUs): on = i > w,
    confidence = |log10(i / w)| (nd,), or None when the first step fails (singular or non-finite). The result is
    only a starting state: :func:`_active_set` makes it exact."""
    max_iter = IP_MAX_ITER if max_iter is None else max_iter
    mu_tol = IP_MU_TOL if mu_tol is None else mu_tol
    nd, nn = len(m.diodes), len(m.nodes)
    vs = max(float(np.abs(x0[:nn]).max(initial=0.0)), float(np.abs(m.u).max(initial=0.0)), 1e-300)
    dg = np.abs(m.Y.diagonal()[:nn])
    gs = float(np.median(dg[dg > 0])) if np.any(dg > 0) else 1.0
    # grounded voltage sources fix their node: that node's row and the source's branch row drop out (known
    # voltage to the right-hand side; the branch current only appears in that node's row)
    keep = np.ones(m.N, bool)
    fixed = np.zeros(m.N)
    for r, j, sign in m.fixed_sources:
        keep[r] = keep[j] = False
        fixed[r] = sign * m.u[j]
    kk = np.flatnonzero(keep)
    kn = kk < nn                                          # kept node rows (A) scaled to V; branch rows are in V
    Yf = sp.csr_matrix(m.Y)
    Ys = sp.csc_matrix(sp.diags(np.where(kn, 1.0 / gs, 1.0)) @ Yf[kk][:, kk])
    us = (m.u[kk] - Yf[kk] @ fixed) * np.where(kn, 1.0 / gs, 1.0)
    Bf = sp.csr_matrix(m.B)
    B = sp.csc_matrix(Bf[kk])
    Bt = sp.csr_matrix(B.T)
    wc = Bf.T @ fixed                                     # w = B' x: the fixed nodes' part
    x = x0[kk].copy()
    w = np.maximum(Bt @ x + wc, 0.0) + vs
    i = np.full(nd, vs)
    lus = 0
    mu_prev = np.inf
    stall = 0

    def max_step(v, dv):
        neg = dv < 0
        return min(1.0, float(np.min(-v[neg] / dv[neg]))) if np.any(neg) else 1.0

    for _ in range(max_iter):
        r1 = Ys @ x - B @ i - us
        r2 = w - Bt @ x - wc
        mu = float(i @ w) / nd
        res = max(float(np.abs(r1).max(initial=0.0)), float(np.abs(r2).max(initial=0.0)))
        if mu < mu_tol * vs * vs and res < 1e-9 * vs:
            break
        stall = stall + 1 if mu > 0.5 * mu_prev else 0
        if stall >= 3:
            break
        mu_prev = mu
        K = sp.csc_matrix(Ys + B @ sp.diags(i / w) @ Bt)
        try:
            lu = spla.splu(K, permc_spec="COLAMD")
        except RuntimeError:
            break
        lus += 1

        def direction(rc):
            dx = lu.solve(-r1 + B @ ((rc + i * r2) / w))
            dw = Bt @ dx - r2
            return dx, (rc - i * dw) / w, dw

        dx, di, dw = direction(-i * w)                       # predictor (affine scaling)
        a = min(max_step(i, di), max_step(w, dw))
        sigma = (float((i + a * di) @ (w + a * dw)) / nd / mu) ** 3
        dx, di, dw = direction(sigma * mu - i * w - di * dw)  # centring + second-order corrector
        a = 0.995 * min(max_step(i, di), max_step(w, dw))
        if not (np.all(np.isfinite(dx)) and a > 0):
            break
        x, i, w = x + a * dx, i + a * di, w + a * dw
    if lus == 0 or not (np.all(np.isfinite(i)) and np.all(np.isfinite(w))):
        return None
    return i > w, np.abs(np.log10(i / w)), lus


class _StateSolver:
    """Solves of the MNA for successive diode states with few LUs: a base state is factored once and a state
    that differs from it in p diodes is solved through the bordered system [[K, C1], [C2', 0]] (p extra solves
    with the base LU, cached per diode, and a dense p x p Schur complement). A diode switched on adds its port
    (current column -B_k, constraint B_k' x = 0); one switched off adds i_k = 0 (its voltage becomes free). The
    base is refactored when p exceeds ``max_border``. ``exact(on)`` always factors."""

    def __init__(self, m: PortSystem, max_border: int = 64):
        self.m, self.max_border = m, max_border
        self.base = None

    def _factor(self, on):
        m = self.m
        k_on = np.flatnonzero(on)
        if k_on.size:
            Bon = m.B[:, k_on]
            K = sp.bmat([[m.Y, -Bon], [Bon.T, None]], format="csc")
        else:
            K = sp.csc_matrix(m.Y)
        lu = m.factor(K)
        self.base = on.copy()
        self.lu = lu
        self.size = K.shape[0]
        self.pos = np.full(on.size, -1)
        self.pos[k_on] = m.N + np.arange(k_on.size)
        self.x0 = lu.solve(np.concatenate([m.u, np.zeros(k_on.size)]))
        self.cache = {}
        return self.x0

    def _split(self, x, on):
        m = self.m
        cur = np.zeros(on.size)
        k = np.flatnonzero(on & self.base)
        cur[k] = x[self.pos[k]]
        return x[:m.N], cur

    def exact(self, on):
        x = self._factor(on)
        return self._split(x, on)

    def adopt(self, on, lu):
        """Take ``lu`` (the LU of state ``on``'s bordered matrix, as :meth:`_factor` builds it) as the base without
        factoring: one back-solve for the base solution with the current ``m.u``."""
        m = self.m
        k_on = np.flatnonzero(on)
        self.base = np.asarray(on, bool).copy()
        self.lu = lu
        self.size = m.N + k_on.size
        self.pos = np.full(on.size, -1)
        self.pos[k_on] = m.N + np.arange(k_on.size)
        self.x0 = lu.solve(np.concatenate([m.u, np.zeros(k_on.size)]))
        self.cache = {}
        return self

    def independent(self, on, rank_key=None, rtol: float = 1e-9):
        """The largest subset of the conducting diodes ``on`` (nd,) bool whose ports are independent, or None when
        the all-off matrix Y is singular. The state's bordered matrix is singular exactly when the port matrix
        G = B_on' Y^-1 B_on (p x p, ohm) is; G's columns are taken greedily in the order of ``rank_key`` (nd,),
        ascending (default: diode order), and one is kept when its pivoted-Cholesky remainder exceeds ``rtol`` x
        the largest diagonal of G. For a positive semidefinite port matrix (a convex array) a dropped port's
        voltage is a fixed combination of the kept ones': 0 V with them, so it is consistent as an off diode
        carrying 0 A (a degenerate vertex, where the LCP's currents are not unique)."""
        m = self.m
        k_on = np.flatnonzero(on)
        if k_on.size <= 1:
            return on.copy()
        if getattr(self, "ylu", None) is None:
            try:
                self.ylu = m.factor()
            except SingularCircuitError:
                self.ylu = False
        if self.ylu is False:
            return None
        Bon = m.B[:, k_on].toarray()
        G = Bon.T @ self.ylu.solve(Bon)
        G = 0.5 * (G + G.T)
        order = (np.arange(k_on.size) if rank_key is None else
                 np.argsort(np.asarray(rank_key, float)[k_on], kind="stable"))
        tol = rtol * max(float(np.abs(np.diag(G)).max()), 1e-300)
        keep = []
        L = np.zeros((k_on.size, k_on.size))        # Cholesky factor of G[keep, keep], grown column by column
        for j in order:
            r = len(keep)
            g = G[keep, j] if r else np.zeros(0)
            ell = sla.solve_triangular(L[:r, :r], g, lower=True) if r else g
            dj = float(G[j, j] - ell @ ell)
            if dj > tol:
                L[r, :r] = ell
                L[r, r] = np.sqrt(dj)
                keep.append(j)
        out = np.zeros(on.size, bool)
        out[k_on[keep]] = True
        return out

    def solve(self, on):
        if self.base is None:
            return self.exact(on)
        ch = np.flatnonzero(on != self.base)
        if ch.size == 0:
            return self._split(self.x0, on)
        if ch.size > self.max_border:
            return self.exact(on)
        m = self.m
        cols = []
        rows = []
        for k in ch:
            if k not in self.cache:
                if on[k]:        # newly on: current column -B_k, constraint B_k' x = 0
                    c1 = np.zeros(self.size)
                    c1[:m.N] = -m.B[:, k].toarray().reshape(-1)
                    self.cache[k] = (self.lu.solve(c1), ("on", k))
                else:            # newly off: i_k = 0, its voltage row gets a free unknown
                    e = np.zeros(self.size)
                    e[self.pos[k]] = 1.0
                    self.cache[k] = (self.lu.solve(e), ("off", k))
            cols.append(self.cache[k][0])
            rows.append(k)
        X = np.column_stack(cols)                          # K^-1 C1
        # C2 (size, p): B_k for a newly-on diode (B_k' x = 0), e_pos for a newly-off one (i_k = 0)
        r_i, c_i, v_i = [], [], []
        Bc = sp.csc_matrix(m.B[:, ch])
        for r, k in enumerate(ch):
            if on[k]:
                lo, hi = Bc.indptr[r], Bc.indptr[r + 1]
                r_i.extend(Bc.indices[lo:hi]), c_i.extend([r] * (hi - lo)), v_i.extend(Bc.data[lo:hi])
            else:
                r_i.append(self.pos[k]), c_i.append(r), v_i.append(1.0)
        C2t = sp.csr_matrix((v_i, (c_i, r_i)), shape=(ch.size, self.size))

        def c2t(v):                                        # C2' v for a vector or the columns of a matrix
            return C2t @ v

        S = c2t(X)
        try:
            with warnings.catch_warnings():      # a singular Schur complement is detected just below
                warnings.simplefilter("ignore", sla.LinAlgWarning)
                lu_s = sla.lu_factor(S)
        except (ValueError, np.linalg.LinAlgError):
            raise SingularCircuitError("singular diode state") from None
        d = np.abs(np.diag(lu_s[0]))
        if d.min() <= 1e-12 * max(d.max(), 1e-300):
            raise SingularCircuitError("singular diode state")
        y = sla.lu_solve(lu_s, c2t(self.x0))
        x = self.x0 - X @ y
        xn, cur = self._split(x, on)
        for r, k in enumerate(ch):
            if on[k]:
                cur[k] = y[r]                              # newly on: the border unknown is its current
        return xn, cur


def _solve_with_states(m: PortSystem, on: np.ndarray) -> np.ndarray:
    """Solve the MNA with on-diodes as ideal shorts (extra branch unknowns)."""
    k_on = np.flatnonzero(on)
    if k_on.size == 0:
        return m.factor().solve(m.u)
    Bon = m.B[:, k_on]
    # unknown i_on: Y x - Bon i = u ; Bon^T x = 0  (v = -B^T x = 0)
    K = sp.bmat([[m.Y, -Bon], [Bon.T, None]], format="csc")
    rhs = np.concatenate([m.u, np.zeros(k_on.size)])
    lu = m.factor(K)
    return lu.solve(rhs)


def _diode_currents(m: PortSystem, x: np.ndarray, on: np.ndarray) -> np.ndarray:
    cur = np.zeros(len(m.diodes))
    k_on = np.flatnonzero(on)
    if k_on.size:
        cur[k_on] = x[m.N:m.N + k_on.size]
    return cur


class _Part:
    """A netlist element as the kernel's device factory reads it (kind, name, nodes, value, model; no waveform),
    without Component's validation: for circuits generated here from validated data (:func:`solve_dc_array`)."""

    __slots__ = ("kind", "name", "nodes", "value", "model")
    wave = None

    def __init__(self, kind, name, nodes, value, model=None):
        self.kind, self.name, self.nodes, self.value, self.model = kind, name, nodes, value, model


_IDEAL_MODEL = "DIDEAL"


class _PartList:
    """Duck-typed stand-in for a Netlist with ``components`` (and the one diode model its D parts name: every
    diode is ideal in the DC solver)."""

    def __init__(self, components):
        self.components = components
        self.models = {_IDEAL_MODEL: ("D", {})}
        self.options = {}


def solve_dc_array(arr, vin: np.ndarray | None = None, initial_on=None, method: str = "auto",
                   max_iter: int = 1000, cold_start: str = "interior") -> DCResult:
    """Exact ideal DC of the array ``arr`` (a :class:`circuitqp.array.ArrayProblem` in siemens) with row inputs
    ``vin`` (V, (rows,); default ``arr.v_in()``), without building its Netlist: the same elements, names and order
    as ``arr.to_netlist(None, model, vin_override=vin)``, so the result equals ``solve_dc`` of that netlist (same
    node and diode names: ``c<i>``, ``z<k>``/``zn<k>``, ``DR<i>``). For synthesis loops that only need the
    operating point of each trial array (Component construction and validation dominate ``to_netlist``)."""
    W = sp.csr_matrix(arr.W)
    S = (-np.asarray(arr.row_sums(), float)).tolist()
    vin = (arr.v_in() if vin is None else np.asarray(vin, float)).astype(float)
    r = arr.roles(vin, stars=True)            # the array's declared names (the ones to_netlist gives)
    vin = vin.tolist()
    names = r.variables
    ptr, cols, gs = W.indptr.tolist(), W.indices.tolist(), W.data.tolist()
    parts = []
    add = parts.append
    with no_gc():           # ~10^5 small objects: automatic collections would traverse the heap many times
        for i in range(arr.rows):
            c = r.centre[i]
            for name, k, g in zip(r.stars[i], cols[ptr[i]:ptr[i + 1]], gs[ptr[i]:ptr[i + 1]]):
                add(_Part("R", name, (c, names[k]), 1.0 / g))
            tail = r.tail[i]
            if r.diode[i] is not None:
                add(_Part("D", r.diode[i], (c, tail), None, _IDEAL_MODEL))
            src = r.source_node[i]
            add(_Part("G", r.negres[i], (tail, src, tail, src), S[i]))
            if r.source[i] is not None:
                add(_Part("V", r.source[i], (src, GROUND), vin[i]))
        br = arr.branches
        for name, a, b, g in zip(r.branches, br.a.tolist(), br.b.tolist(), br.g.tolist()):
            add(_Part("R", name, (names[a] if a >= 0 else GROUND, names[b] if b >= 0 else GROUND), 1.0 / g))
    return solve_dc(_PartList(parts), check=False, method=method, initial_on=initial_on, max_iter=max_iter,
                    cold_start=cold_start)
