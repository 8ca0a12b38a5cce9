"""Internals of the exact engine that have a law: the batched source evaluation equals the per-source sum."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.netlist.waveforms import from_wave
from circuitqp.sim.transient import _eval_terms, _Sources


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 3e-6), st.floats(1e-8, 2e-6), st.integers(0, 2**31 - 1))
def test_batched_source_terms_equal_the_per_source_sum(ta, span, seed):
    rng = np.random.default_rng(seed)
    waves = [from_wave(("PWL", [(0.0, 0.0), (1e-6, rng.uniform(-1, 1)), (2e-6, rng.uniform(-1, 1))]), None),
             from_wave(("PULSE", 0.0, 1.0, 2e-7, 1e-7, 1e-7, 5e-7, 1.5e-6), None),
             from_wave(("SIN", 0.1, 0.5, 1e6, 0.0, 1e5), None),
             from_wave(None, rng.uniform(-2, 2))]
    tb = ta + span
    seg = [(w.terms(ta, tb, 0), w.terms(ta, tb, 1), w.terms(ta, tb, 2)) for w in waves]
    tau = np.sort(rng.uniform(0, span, 17))
    got = _Sources(seg)(tau)
    for order in range(3):
        want = np.array([_eval_terms(s_[order], tau) for s_ in seg])
        assert np.allclose(got[order], want, rtol=1e-12, atol=1e-12 * (1 + np.abs(want).max()))


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 12), st.integers(1, 40), st.integers(0, 2**31 - 1))
def test_output_map_real_split_equals_the_complex_product(r, T, seed):
    """Law: ``_Model._re_product`` (one real product plus one over the complex modes) equals Re(OyV[rows] @ Xi),
    also when the cached split is reused for another Xi and rebuilt for other rows."""
    from circuitqp.sim.transient import _Model
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((9, r)) + 0j
    cplx = rng.random(r) < 0.3
    M[:, cplx] += 1j * rng.standard_normal((9, int(cplx.sum())))
    m = object.__new__(_Model)
    m._OyV = M
    sel = np.array([0, 3, 5, 8])
    for rows in (sel, sel, None, sel):          # the same array twice: the cached split serves the second
        Xi = rng.standard_normal((r, T)) + 1j * rng.standard_normal((r, T))
        want = (M @ Xi).real if rows is None else (M[rows] @ Xi).real
        got = m._re_product(rows, Xi)
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
