"""Laws for the exact engine's fast paths: the one-offset Phi evaluation, the one-row switching function used by
event location, the lazily built modal output map, and the branch currents of the reduction (re-associated
products) — each against an independent computation."""
import numpy as np
import pytest
from scipy.integrate import quad
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.sim.mna import Circuit, reduce_descriptor
from circuitqp.sim.transient import ExactEngine, _phi, _phi1, _Sources, _scales, _event_tols, operating_point
from simcircuits import from_rest, opamp_circuits

cplx = st.tuples(st.floats(-30.0, 2.0), st.floats(-30.0, 30.0))


@settings(max_examples=60, deadline=None)
@given(st.lists(cplx, min_size=1, max_size=6), cplx, st.integers(0, 1), st.floats(1e-12, 1e-6))
def test_phi_at_one_offset_equals_quadrature(lams, mu, p, tau):
    """Phi_p(lambda, mu, tau) = int_0^tau exp(lambda (tau - s)) s^p exp(mu s) ds
    = tau^(p+1) int_0^1 exp(a (1 - u)) u^p exp(b u) du (a = lambda tau, b = mu tau, moderate exponents), by
    adaptive quadrature; the (r, T) path gives the same numbers. (scipy's expm is no reference here: its
    triangular fast path loses accuracy for nearly equal complex eigenvalues.)"""
    lam = np.array([complex(a, b) for a, b in lams]) / tau
    mu_ = complex(*mu) / tau
    got = _phi1(lam, mu_, p, tau)
    vec = _phi(lam, mu_, p, np.array([tau, 0.5 * tau]))[:, 0]          # the (r, T) path
    b = mu_ * tau
    for k, lk in enumerate(lam):
        a = lk * tau
        f = (lambda u: np.exp(a * (1 - u) + b * u) * u ** p)
        m1 = quad(lambda u: abs(f(u)), 0.0, 1.0, limit=400)[0]             # cancellation scale
        re = quad(lambda u: f(u).real, 0.0, 1.0, epsabs=1e-12 * m1, epsrel=1e-12, limit=400)[0]
        im = quad(lambda u: f(u).imag, 0.0, 1.0, epsabs=1e-12 * m1, epsrel=1e-12, limit=400)[0]
        want = complex(re, im) * tau ** (p + 1)
        mag = m1 * tau ** (p + 1)
        assert abs(got[k] - want) <= 1e-9 * mag, (a, b, p, tau, got[k], want)
        assert abs(vec[k] - got[k]) <= 1e-12 * mag


def _segment(nl, step, stop):
    """A consistent state set of ``nl`` at t = 0 and its first segment (model, xi0, forcing, sources, t0)."""
    ckt = Circuit(nl, tstep=step, tstop=stop)
    x0 = operating_point(ckt, 0.0)
    eng = ExactEngine(ckt)
    tol = _event_tols(ckt, *_scales(ckt, x0))
    m, x = eng.consistent(0.0, x0, stop, tol)
    m.prepare()
    bps = sorted({b for w in ckt.waves for b in w.breakpoints(0.0, stop)})
    tb = next((b for b in bps if b > 0), stop)
    seg = [(w.terms(0.0, tb, 0), w.terms(0.0, tb, 1), w.terms(0.0, tb, 2)) for w in ckt.waves]
    forcing = m.forcing([(s_[0], s_[1]) for s_ in seg])
    return ckt, eng, m, m.xi_of(m.red.y_from_x(x)), forcing, _Sources(seg), tb


CASES = [c for c in opamp_circuits() if c[0] in ("integrator_saturating", "nic_ocs")]


@pytest.mark.parametrize("name, nl, step, stop, tmax", CASES, ids=[c[0] for c in CASES])
def test_one_row_switching_function_equals_the_full_evaluation(name, nl, step, stop, tmax):
    ckt, eng, m, xi0, forcing, seg, tb = _segment(nl, step, stop)
    assert m.modal and m.r and len(ckt.pl)
    taus = np.concatenate([[0.0], np.geomspace(1e-3, 1.0, 9) * tb])
    W, Wd, Wdd = seg(taus)
    full = m.g_at(m.state(xi0, forcing, taus), W, Wd, Wdd)           # (n_pl, T)
    for e in range(len(ckt.pl)):
        g = eng._row_fn(m, xi0, forcing, seg, e, 0.0)
        got = np.array([g(t) for t in taus])
        scale = np.abs(full).max() + 1e-12
        assert np.allclose(got, full[e], rtol=1e-10, atol=1e-11 * scale), ckt.pl[e].name


@pytest.mark.parametrize("name, nl, step, stop, tmax", CASES, ids=[c[0] for c in CASES])
def test_lazy_modal_output_map_equals_the_built_one(name, nl, step, stop, tmax):
    ckt, eng, m, xi0, forcing, seg, tb = _segment(nl, step, stop)
    tau = np.array([0.3 * tb])
    Xi = m.state(xi0, forcing, tau)
    W, Wd, Wdd = seg(tau)
    assert m._OyV is None
    lazy = m.x_at(Xi, W, Wd, Wdd)                                     # Oy @ (V @ Xi), map not built
    rows = np.arange(ckt.n_nets)
    lazy_rows = m.x_at(Xi, W, Wd, Wdd, rows)
    assert m._OyV is None
    built = m.x_at(np.repeat(Xi, m.r + 1, axis=1), *(np.repeat(a, m.r + 1, axis=1) for a in (W, Wd, Wdd)))
    assert m._OyV is not None                                         # many columns: the map is built
    scale = np.abs(built).max() + 1e-12
    assert np.allclose(lazy[:, 0], built[:, 0], rtol=1e-12, atol=1e-12 * scale)
    assert np.allclose(lazy_rows[:, 0], built[rows, 0], rtol=1e-12, atol=1e-12 * scale)


def _mna_residual(ckt, red, rng, rows_ok):
    """|C x' + G x - U w| on rows_ok for random (y, w, w', w'', w''') through the reduced model, and its scale."""
    r, m = red.r, ckt.m
    y = rng.standard_normal(r)
    w, wd, wdd, wddd = (rng.standard_normal(m) for _ in range(4))
    x = red.Oy @ y + red.Ow @ w + red.Od @ wd + red.Odd @ wdd
    yd = red.A @ y + red.B @ w + red.Bd @ wd
    xd = red.Oy @ yd + red.Ow @ wd + red.Od @ wdd + red.Odd @ wddd
    G, C, U = ckt.G.toarray(), ckt.C.toarray(), ckt.U.toarray()
    res = C @ xd + G @ x - U @ w
    scale = np.abs(C) @ np.abs(xd) + np.abs(G) @ np.abs(x) + np.abs(U) @ np.abs(w)
    return np.abs(res[rows_ok]), scale[rows_ok]


def test_reduction_with_branch_currents_satisfies_the_mna_equations(mav_design):
    """Every state set the engine visits on the MAV op-amp array from rest: the reduced model with all eliminated
    branch currents reconstructed satisfies C x' + G x = U w on every row (dense and sparse implementations);
    with the default currents (diodes, V sources), on the rows those currents enter."""
    from circuitqp.realize import REFERENCE, Parasitics, realize
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    nl = from_rest(realize(mav_design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"],
                           nic_ratio=REFERENCE["nic_ratio"], nic_r2=REFERENCE["nic_r2"],
                           nic_margin=REFERENCE["nic_margin"], nic_min_headroom=REFERENCE["nic_min_headroom"],
                           parasitics=par))
    from circuitqp.sim.transient import transient
    res = transient(nl, 5e-7, 2e-6, stability=False)
    assert res.counters["events"] > 0
    ckt = Circuit(nl, tstep=5e-7, tstop=2e-6)
    eng = ExactEngine(ckt)
    x0 = operating_point(ckt, 0.0)
    tol = _event_tols(ckt, *_scales(ckt, x0))
    eng.consistent(0.0, x0, 2e-6, tol)
    keys = [ckt.states()]
    rng = np.random.default_rng(5)
    # the visited sets: the start set and single flips of it that are regular (the kind an event produces)
    for k in rng.choice(len(ckt.pl), 6, replace=False):
        cand = list(keys[0])
        cand[k] = 1 - cand[k]
        keys.append(tuple(cand))
    branch = np.flatnonzero(~ckt.is_node)
    done = 0
    for key in keys:
        ckt.set_states(key)
        try:
            reds = [reduce_descriptor(ckt, ckt.G, ckt.C, want_currents=branch, dense=d) for d in (True, False)]
        except Exception as exc:      # a flip can make the set degenerate (SingularCircuitError): not visited
            assert type(exc).__name__ in ("SingularCircuitError", "HigherIndexError")
            continue
        for red in reds:
            err, scale = _mna_residual(ckt, red, rng, np.arange(ckt.N))
            assert np.all(err <= 1e-9 * scale + 1e-15), (key, float((err / (scale + 1e-300)).max()))
        red = reduce_descriptor(ckt, ckt.G, ckt.C)
        G = ckt.G.toarray()
        unwanted = [j for j in branch if not np.any(red.Oy[j]) and not np.any(red.Ow[j]) and not np.any(red.Od[j])]
        rows_ok = np.flatnonzero(~np.any(G[:, unwanted] != 0, axis=1)) if unwanted else np.arange(ckt.N)
        err, scale = _mna_residual(ckt, red, rng, rows_ok)
        assert np.all(err <= 1e-9 * scale + 1e-15)
        done += 1
    assert done >= 3
