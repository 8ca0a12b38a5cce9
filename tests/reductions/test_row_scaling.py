"""RowScaling (per-row factors into the resistor range, weights become siemens): the solution map is the identity
on the 2n node values, every row keeps its constraint (scaled by its positive factor) and its input voltage, and
every conductance lies in the range."""
import numpy as np
import scipy.sparse as sp
from hypothesis import assume, given, settings, strategies as st
from reductions_common import reduced, small_qp

from circuitqp.errors import RangeError
from circuitqp.reductions import IdentityMap, RowScaling, SignSplit


@settings(max_examples=30)
@given(seed=st.integers(0, 2**31 - 1))
def test_row_scaling_invert_exactly(seed):
    arr, _ = SignSplit().apply(reduced(small_qp(seed)))
    step = RowScaling(100.0, 10e6)
    try:
        out, inv = step.apply(arr)
    except RangeError:
        assume(False)
    assert isinstance(inv, IdentityMap) and inv.o.size == 2 * arr.n
    nu = np.random.default_rng(seed).normal(size=2 * arr.n)
    assert np.array_equal(step.invert(nu, inv), nu)
    alpha = out.info["row_scale"]
    assert np.all(alpha > 0)
    before = sp.csr_matrix(arr.W) @ nu - arr.b
    after = sp.csr_matrix(out.W) @ nu - out.b
    assert np.allclose(after, alpha * before, rtol=1e-12, atol=1e-12 * np.abs(alpha * before).max(initial=1.0))
    assert np.allclose(out.v_in(), arr.v_in(), rtol=1e-12, atol=1e-15)
    gmin, gmax = out.info["g_range"]
    W = sp.csr_matrix(out.W)
    assert W.data.min() >= gmin * (1 - 1e-12) and out.row_sums().max() <= gmax * (1 + 1e-12)
