"""DC operating point of a device-stamped circuit (circuitqp.sim.mna.Circuit; C open, L short).

Ideal diodes: single flips from a hint, block principal pivoting for many devices, then linear complementarity
on the diode ports (Lemke); smooth devices: Newton with junction limiting, then gmin stepping, then source
stepping. Used by the transient engines, the stability verdict, the board model and the realizations."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.errors import SimulationError, SingularCircuitError
from circuitqp.sim.events import _event_rows, _event_tols, _factor, _scales
from circuitqp.sim.mna import Circuit


def operating_point(ckt: Circuit, t: float = 0.0, x_guess=None, hint=None) -> np.ndarray:
    """DC solution x (N,) at time t (sources at their t values; C open, L short). Sets the PL device states.

    ``hint``: diode states to try first (then single flips from there) before Lemke's method — circuits with
    positive feedback (NICs) can have several operating points, and the hint selects the intended one."""
    u = ckt.u(t)
    if ckt.nl:
        return _op_newton(ckt, u, x_guess)
    if not ckt.pl:
        return _factor(ckt, ckt.G).solve(u)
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
    """Consistent diode states by single flips from ``states`` (None when it cycles or gives up)."""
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
