"""SignSplit (nu = [z; -z], A -> [A+, A-] plus the rows [I I] nu = 0): the inverse map takes the embedded point back
bit for bit, and the array's rows at nu are the QP's rows at z."""
import numpy as np
import scipy.sparse as sp
from hypothesis import given, settings, strategies as st
from reductions_common import reduced, small_qp

from circuitqp.array import EQ, INEQ
from circuitqp.reductions import SignSplit


@settings(max_examples=30)
@given(seed=st.integers(0, 2**31 - 1))
def test_sign_split_invert_exactly(seed):
    qp = reduced(small_qp(seed))
    step = SignSplit()
    arr, inv = step.apply(qp)
    n = qp.n
    z = np.random.default_rng(seed).normal(size=n) * 2
    nu = np.concatenate([z, -z])
    assert np.array_equal(step.invert(nu, inv), z)                    # (z - (-z)) / 2 = z exactly
    W = sp.csr_matrix(arr.W)
    assert W.data.min(initial=1.0) > 0                                # star conductances are non-negative weights
    A = sp.vstack([qp.A_ineq, qp.A_eq]).tocsr()
    rows = qp.p + qp.q
    lhs = W[:rows] @ nu
    assert np.allclose(lhs, A @ z, rtol=0, atol=1e-12 * max(1.0, np.abs(A @ z).max(initial=0)))
    assert np.array_equal(arr.b[:rows], np.concatenate([qp.b_ineq, qp.b_eq]))
    assert np.array_equal(W[rows:] @ nu, np.zeros(n)) and np.array_equal(arr.b[rows:], np.zeros(n))
    assert list(arr.kind) == [INEQ] * qp.p + [EQ] * (qp.q + n)
    assert [k for k, _ in arr.row_origin[rows:]] == ["split"] * n
