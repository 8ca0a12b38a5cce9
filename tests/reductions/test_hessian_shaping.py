"""HessianShaping: the exact method realizes kappa*Ht (the array's quadratic form at nu = [z; -z] is kappa times
the QP's at z, for every z), the paper method approximates it, both leave the rows alone and the solution map is
the identity on the node values."""
import numpy as np
import scipy.sparse as sp
from hypothesis import assume, given, settings, strategies as st
from reductions_common import array_in_siemens, small_qp

from circuitqp.errors import RangeError
from circuitqp.reductions import HessianShaping, IdentityMap


@settings(max_examples=30)
@given(seed=st.integers(0, 2**31 - 1), method=st.sampled_from(["exact", "paper"]))
def test_hessian_shaping_invert_exactly(seed, method):
    try:
        arr = array_in_siemens(small_qp(seed), hessian=method)
        step = HessianShaping(method)
        out, inv = step.apply(arr)
    except RangeError:
        assume(False)
    n = arr.n
    assert isinstance(inv, IdentityMap) and inv.o.size == 2 * n
    z = np.random.default_rng(seed).normal(size=n)
    nu = np.concatenate([z, -z])
    assert np.array_equal(step.invert(nu, inv), nu)
    assert out.W is arr.W and out.b is arr.b                                  # rows untouched
    quad_array = nu @ (out.natural_hessian_nodes() @ nu)                      # nu' H_nodes nu
    quad_qp = out.kappa * (z @ (sp.csr_matrix(arr.Ht) @ z))                   # kappa z' Ht z
    if method == "exact":
        assert out.hessian_error() < 1e-12
        assert abs(quad_array - quad_qp) <= 1e-11 * abs(quad_qp)
    else:   # eq. 15: O(1/d), d = 1e3 at most
        assert out.hessian_error() < 0.5
    assert out.branches.g.min() >= arr.info["g_range"][0] * (1 - 1e-9)
