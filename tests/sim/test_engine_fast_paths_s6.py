"""Laws for the exact engine's session-6 fast paths, each against the plain computation it replaces: the modal
state split into real and complex modes, the compiled one-row switching function, the table-built switching
rows, the value-keyed reduction memo, the no-copy subnormal flush and the cached OpenBLAS scan."""
import ctypes

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.sim.events import _event_rows, _event_rows_plain
from circuitqp.sim.mna import Circuit
from circuitqp.sim.reduce import MEMO_SIZE, Reduced, _reduce_descriptor, reduce_descriptor
from circuitqp.sim.transient import (_SER, ExactEngine, _Model, _row_modal_numpy, _row_value, _Split,
                                     blas_threads, _flush, operating_point, transient)
from simcircuits import from_rest, opamp_circuits


# ------------------------------------------------------------------------------------------------------------
# modal state split
def _random_model(seed: int, r: int, n_cplx_pairs: int, m: int = 3, n_ev: int = 4, n_out: int = 6):
    """A _Model of a random reduced system whose A has ``n_cplx_pairs`` complex pairs (decaying modes)."""
    rng = np.random.default_rng(seed)
    D = np.zeros((r, r))
    k = 0
    for _ in range(min(n_cplx_pairs, r // 2)):
        a, b = -rng.uniform(1e5, 1e7), rng.uniform(1e5, 1e7)
        D[k:k + 2, k:k + 2] = [[a, b], [-b, a]]
        k += 2
    for j in range(k, r):
        D[j, j] = -rng.uniform(1e4, 1e8)
    S = rng.standard_normal((r, r)) + 3 * np.eye(r)
    A = S @ D @ np.linalg.inv(S)
    N = n_out
    red = Reduced(A=A, B=rng.standard_normal((r, m)) * 1e5, Bd=rng.standard_normal((r, m)) * 1e-3,
                  Oy=rng.standard_normal((N, r)), Ow=rng.standard_normal((N, m)), Od=rng.standard_normal((N, m)),
                  Odd=np.zeros((N, m)), ysel=np.arange(r), yproj=np.eye(r))
    E = sp.csr_matrix(rng.standard_normal((n_ev, N)) * (rng.random((n_ev, N)) < 0.5))
    mdl = _Model(red, E)
    mdl.prepare()
    return mdl, rng


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 9), st.integers(0, 3), st.integers(1, 40),
       st.sampled_from([0.0, -3e5, 2e4 + 1e6j, -1e6 - 5e5j]))
def test_split_modal_state_equals_the_complex_state(seed, r, pairs, T, mu):
    """``state_split`` (real modes in real arithmetic) gives the switching functions, the outputs (all rows and a
    row subset, with and without the built output map) and, on the complex modes, the states of the plain complex
    ``state``; on the real modes the real part (the only part any output reads: their columns are real)."""
    mdl, rng = _random_model(seed, r, pairs)
    assert mdl.modal
    xi0 = mdl.xi_of(rng.standard_normal(r))
    forcing = {(0, 0j): mdl.Bm @ rng.standard_normal(3), (1, 0j): mdl.Bm @ rng.standard_normal(3),
               (0, complex(mu)): mdl.Bdm @ (rng.standard_normal(3) + 1j * rng.standard_normal(3))}
    tau = np.sort(rng.uniform(0, 3e-6, T))
    W, Wd, Wdd = (rng.standard_normal((3, T)) for _ in range(3))
    plain = mdl.state(xi0, forcing, tau)
    split = mdl.state_split(xi0, forcing, tau)
    assert isinstance(split, _Split)
    R, Cx, _, _ = mdl.modes()
    assert np.all(np.imag(mdl.V[:, R]) == 0)
    full = split.full()
    scale = np.abs(plain).max() + 1e-300
    assert np.allclose(full[R], plain[R].real, rtol=1e-12, atol=1e-13 * scale)
    assert np.allclose(full[Cx], plain[Cx], rtol=1e-12, atol=1e-13 * scale)
    g0, g1 = mdl.g_at(plain, W, Wd, Wdd), mdl.g_at(split, W, Wd, Wdd)
    assert np.allclose(g1, g0, rtol=1e-11, atol=1e-12 * (np.abs(g0).max() + 1e-300))
    rows = np.array([0, 2, 5])
    for rr in (None, rows):
        x0_, x1_ = mdl.x_at(plain, W, Wd, Wdd, rr), mdl.x_at(split, W, Wd, Wdd, rr)
        assert np.allclose(x1_, x0_, rtol=1e-11, atol=1e-12 * (np.abs(x0_).max() + 1e-300))
    cols = np.arange(0, T, 2)
    sub = split[:, cols]
    assert np.array_equal(sub.full(), full[:, cols])


@pytest.mark.parametrize("case", ["integrator_saturating", "nic_ocs"])
def test_split_state_on_opamp_circuits_equals_the_plain_state(case):
    """The same law on the reduced models of real op-amp circuits (their first segment)."""
    name, nl, step, stop, _ = next(c for c in opamp_circuits() if c[0] == case)
    ckt = Circuit(nl, tstep=step, tstop=stop)
    x0 = operating_point(ckt, 0.0)
    eng = ExactEngine(ckt)
    from circuitqp.sim.transient import _event_tols, _scales, _Sources
    m, x = eng.consistent(0.0, x0, stop, _event_tols(ckt, *_scales(ckt, x0)))
    m.prepare()
    tb = stop
    seg = [(w.terms(0.0, tb, 0), w.terms(0.0, tb, 1), w.terms(0.0, tb, 2)) for w in ckt.waves]
    forcing = m.forcing([(s_[0], s_[1]) for s_ in seg])
    xi0 = m.xi_of(m.red.y_from_x(x))
    tau = np.geomspace(1e-12, tb, 50)
    W, Wd, Wdd = _Sources(seg)(tau)
    g0 = m.g_at(m.state(xi0, forcing, tau), W, Wd, Wdd)
    g1 = m.g_at(m.state_split(xi0, forcing, tau), W, Wd, Wdd)
    assert np.allclose(g1, g0, rtol=1e-11, atol=1e-12 * (np.abs(g0).max() + 1e-300))
    x0_ = m.x_at(m.state(xi0, forcing, tau), W, Wd, Wdd)
    x1_ = m.x_at(m.state_split(xi0, forcing, tau), W, Wd, Wdd)
    assert np.allclose(x1_, x0_, rtol=1e-11, atol=1e-12 * (np.abs(x0_).max() + 1e-300))


# ------------------------------------------------------------------------------------------------------------
# compiled one-row function
cplx = st.tuples(st.floats(-40.0, 2.0), st.floats(-40.0, 40.0))


@settings(max_examples=80, deadline=None)
@given(st.lists(cplx, min_size=1, max_size=7), st.lists(st.tuples(st.integers(0, 1), cplx), max_size=3),
       st.floats(1e-12, 1e-5), st.integers(0, 2**31 - 1))
def test_compiled_row_function_equals_the_numpy_sum(lams, terms, tau, seed):
    """``_row_value`` (numba) = ``_row_modal_numpy`` (the numpy modal sum of ``_row_fn``), also on the series
    branch (|mu - lambda| tau < 0.5: mu = lambda is drawn too) and on underflowing exponents."""
    rng = np.random.default_rng(seed)
    lam = np.array([complex(a, b) for a, b in lams]) / tau
    c0 = rng.standard_normal(lam.size) + 1j * rng.standard_normal(lam.size)
    tl = []
    for p, (a, b) in terms:
        mu = complex(a, b) / tau if rng.random() < 0.7 else complex(lam[rng.integers(lam.size)])
        tl.append((p, mu, rng.standard_normal(lam.size) + 1j * rng.standard_normal(lam.size)))
    P = np.array([p for p, _, _ in tl], np.int64)
    MU = np.array([mu for _, mu, _ in tl], complex)
    CA = np.array([ca for _, _, ca in tl], complex) if tl else np.zeros((0, lam.size), complex)
    want = _row_modal_numpy(lam, c0, tl, tau)
    got = _row_value(lam, c0, P, MU, CA, float(tau), _SER[0], _SER[1])
    mag = (np.abs(c0) @ np.abs(np.exp(np.minimum((lam * tau).real, 0)))
           + sum(np.abs(ca).sum() for _, _, ca in tl) * tau * 10 + 1e-300)
    assert abs(got - want) <= 1e-11 * mag, (got, want)


# ------------------------------------------------------------------------------------------------------------
# switching rows from the table
@pytest.fixture(scope="module")
def mav_circuit(mav_design):
    from circuitqp.realize import REFERENCE, Parasitics, realize
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    nl = from_rest(realize(mav_design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"],
                           nic_ratio=REFERENCE["nic_ratio"], nic_r2=REFERENCE["nic_r2"],
                           nic_margin=REFERENCE["nic_margin"], nic_min_headroom=REFERENCE["nic_min_headroom"],
                           parasitics=par))
    return nl


def test_table_switching_rows_equal_the_per_device_rows(mav_circuit):
    """For random state tuples of the MAV op-amp array (and all-off / all-on) the table-built switching rows equal
    the per-device COO rows entry for entry (explicit zeros of the shared pattern aside)."""
    ckt = Circuit(mav_circuit, tstep=5e-7, tstop=6e-4)
    rng = np.random.default_rng(3)
    p = len(ckt.pl)
    keys = [tuple([0] * p), tuple([1] * p)] + [tuple(rng.integers(0, 2, p)) for _ in range(6)]
    for key in keys:
        ckt.set_states(key)
        a, b = _event_rows(ckt), _event_rows_plain(ckt)
        assert a.shape == b.shape
        assert np.array_equal(a.toarray(), b.toarray())
        assert _event_rows(ckt) is a                                    # cached per state tuple


# ------------------------------------------------------------------------------------------------------------
# reduction memo
def _same(r1, r2):
    return all(np.array_equal(getattr(r1, f), getattr(r2, f)) for f in
               ("A", "B", "Bd", "Oy", "Ow", "Od", "Odd", "ysel", "yproj"))


def test_memoized_reduction_equals_a_fresh_one_and_follows_the_values(mav_circuit):
    """The memo returns, for the same G and C values, a result equal to a fresh (unmemoized) reduction; a
    different state set or a changed element value is a new entry equal to its own fresh reduction; the memo
    holds at most MEMO_SIZE entries."""
    ckt = Circuit(mav_circuit, tstep=5e-7, tstop=6e-4)
    operating_point(ckt, 0.0)
    r1 = reduce_descriptor(ckt, ckt.G, ckt.C)
    assert reduce_descriptor(ckt, ckt.G, ckt.C) is r1
    assert _same(r1, _reduce_descriptor(ckt, ckt.G, ckt.C, None, True))
    key = ckt.states()
    flip = list(key)
    k = next(i for i in range(len(flip)) if flip[i] == 0)
    flip[k] = 1
    ckt.set_states(flip)
    try:
        r2 = reduce_descriptor(ckt, ckt.G, ckt.C)
    except Exception as exc:                    # a degenerate flip: nothing memoized for it
        assert type(exc).__name__ in ("SingularCircuitError", "HigherIndexError")
    else:
        assert r2 is not r1 and _same(r2, _reduce_descriptor(ckt, ckt.G, ckt.C, None, True))
    ckt.set_states(key)
    assert reduce_descriptor(ckt, ckt.G, ckt.C) is r1
    res = next(c for c in mav_circuit.components if c.kind == "R")
    ckt.set_values({res.name: res.value * 1.01})
    r3 = reduce_descriptor(ckt, ckt.G, ckt.C)
    assert r3 is not r1 and _same(r3, _reduce_descriptor(ckt, ckt.G, ckt.C, None, True))
    assert not np.array_equal(r3.A, r1.A)
    assert len(ckt._reduce_memo) <= MEMO_SIZE


def test_reduction_memo_is_bounded_in_bytes(mav_circuit, monkeypatch):
    """With a byte budget below one reduction the memo keeps only the newest entry (and still returns it)."""
    import circuitqp.sim.reduce as R
    monkeypatch.setattr(R, "MEMO_BYTES", 1)
    ckt = Circuit(mav_circuit, tstep=5e-7, tstop=6e-4)
    operating_point(ckt, 0.0)
    res = [c for c in mav_circuit.components if c.kind == "R"][:3]
    for c in res:
        ckt.set_values({c.name: c.value * 1.02})
        red = reduce_descriptor(ckt, ckt.G, ckt.C)
        assert len(ckt._reduce_memo) == 1
        assert reduce_descriptor(ckt, ckt.G, ckt.C) is red


def test_transient_with_the_memo_equals_the_transient_without_it(mav_circuit, monkeypatch):
    """A whole from-rest run (events, stability verdict) gives the same waveforms, counters and verdict with the
    memo as with every reduction computed afresh."""
    import circuitqp.sim.reduce as R
    a = transient(mav_circuit, 5e-7, 2e-5)
    monkeypatch.setattr(R, "MEMO_SIZE", 0)
    b = transient(mav_circuit, 5e-7, 2e-5)
    assert a.counters["events"] == b.counters["events"] > 0
    assert a.counters["reductions"] == b.counters["reductions"]
    assert a.stable == b.stable and a.modes == b.modes
    for n in a.nodes:
        assert np.array_equal(a.nodes[n], b.nodes[n])


# ------------------------------------------------------------------------------------------------------------
# flush, BLAS scan
def _flush_plain(M, rel=1e-30):
    thr = rel * np.abs(M).max()
    return np.where(np.abs(M) < max(thr, 1e-290), 0.0, M).astype(M.dtype, copy=False)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.booleans(), st.booleans())
def test_flush_equals_the_plain_flush(seed, tiny, complex_):
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((5, 7)) * (rng.random((5, 7)) < 0.7)
    if complex_:
        M = M + 1j * rng.standard_normal((5, 7))
    if tiny:
        M[rng.integers(5), rng.integers(7)] = 1e-300
    got, want = _flush(M), _flush_plain(M)
    assert got.dtype == want.dtype and np.array_equal(got, want)


def test_cached_openblas_scan_matches_a_fresh_scan_and_sets_threads():
    addr = (lambda f: ctypes.cast(f, ctypes.c_void_p).value)
    blas_threads._cache = None
    fresh = [(addr(g), addr(s)) for g, s in blas_threads._libs()]
    cached = [(addr(g), addr(s)) for g, s in blas_threads._libs()]
    assert fresh == cached and len(fresh) >= 1
    before = [g() for g, _ in blas_threads._libs()]
    with blas_threads(1):
        assert all(g() == 1 for g, _ in blas_threads._libs())
    assert [g() for g, _ in blas_threads._libs()] == before
