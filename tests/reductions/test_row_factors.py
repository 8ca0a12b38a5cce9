"""RowFactors (rows named by row_origin made stronger, e.g. for NIC headroom): the solution map is the identity on
the 2n node values, each listed row's constraint is scaled by its (clipped) factor and keeps its input voltage,
unlisted rows are untouched, every conductance stays in the resistor range; bad factors are an InputError."""
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import assume, given, settings, strategies as st
from reductions_common import reduced, small_qp

from circuitqp.errors import InputError, RangeError
from circuitqp.reductions import IdentityMap, RowFactors, RowScaling, SignSplit


@settings(max_examples=25)
@given(seed=st.integers(0, 2**31 - 1), factor=st.floats(1.0, 50.0))
def test_row_factors_invert_exactly_and_keep_constraints(seed, factor):
    arr, _ = SignSplit().apply(reduced(small_qp(seed)))
    try:
        arr, _ = RowScaling(100.0, 10e6).apply(arr)
    except RangeError:
        assume(False)
    listed = tuple(arr.row_origin[0])
    step = RowFactors({listed: factor})
    out, inv = step.apply(arr)
    assert isinstance(inv, IdentityMap)
    nu = np.random.default_rng(seed).normal(size=2 * arr.n)
    assert np.array_equal(step.invert(nu, inv), nu)
    f = out.info["row_scale"] / arr.info["row_scale"]
    for i, o in enumerate(arr.row_origin):
        if tuple(o) != listed:
            assert f[i] == 1.0
    assert 1.0 <= f[0] <= factor * (1 + 1e-12)
    before = sp.csr_matrix(arr.W) @ nu - arr.b
    after = sp.csr_matrix(out.W) @ nu - out.b
    assert np.allclose(after, f * before, rtol=1e-12, atol=1e-12 * np.abs(f * before).max(initial=1.0))
    assert np.allclose(out.v_in(), arr.v_in(), rtol=1e-12, atol=1e-15)
    gmin, gmax = out.info["g_range"]
    assert sp.csr_matrix(out.W).data.min() >= gmin * (1 - 1e-9) and out.row_sums().max() <= gmax * (1 + 1e-9)


@pytest.mark.parametrize("bad", [0.0, -2.0, float("nan"), float("inf")])
def test_bad_row_factor_is_an_input_error(bad):
    with pytest.raises(InputError, match="row factors"):
        RowFactors({("ineq", 0): bad})
