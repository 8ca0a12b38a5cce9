"""RowBalancing (Hessian shaping, then rows rescaled after the exact operating point): each row keeps its constraint
(scaled by a positive factor) and its input voltage, the Hessian stays kappa*Ht, the operating point it returns is
its array's, and the solution map is the identity on the node values."""
import numpy as np
import scipy.sparse as sp
from hypothesis import assume, given, settings, strategies as st
from reductions_common import array_in_siemens, small_qp

from circuitqp.errors import RangeError
from circuitqp.reductions import HessianShaping, IdentityMap, RowBalancing
from circuitqp.sim.dc import solve_dc_array
from circuitqp.synth import ArrayConfig


@settings(max_examples=12)
@given(seed=st.integers(0, 2**31 - 1))
def test_row_balancing_invert_exactly(seed):
    try:
        arr = array_in_siemens(small_qp(seed))
        step = RowBalancing(HessianShaping("exact"), solve_dc_array, ArrayConfig())
        bal, inv = step.apply(arr)
    except RangeError:
        assume(False)
    out = bal.arr
    assert isinstance(inv, IdentityMap) and inv.o.size == 2 * arr.n
    nu = np.random.default_rng(seed).normal(size=2 * arr.n)
    assert np.array_equal(step.invert(nu, inv), nu)
    before = sp.csr_matrix(arr.W) @ nu - arr.b
    after = sp.csr_matrix(out.W) @ nu - out.b
    factor = out.info["row_scale"] / arr.info["row_scale"]
    assert np.all(factor > 0)
    assert np.allclose(after, factor * before, rtol=1e-10, atol=1e-12 * np.abs(factor * before).max(initial=1.0))
    assert np.allclose(out.v_in(), arr.v_in(), rtol=1e-10, atol=1e-15)
    assert out.hessian_error() < 1e-12
    again = solve_dc_array(out, initial_on=bal.op.diode_on)
    assert again.diode_on == bal.op.diode_on
    names = out.roles().variables + out.roles().centre
    assert np.allclose([again.voltages[k] for k in names], [bal.op.voltages[k] for k in names], rtol=1e-9,
                       atol=1e-12 * max(abs(v) for v in bal.op.voltages.values()))
