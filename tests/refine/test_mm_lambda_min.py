"""refine._lambda_min_estimate: the smallest-eigenvalue estimate behind `accelerate="auto"`'s choice for positive
definite Hessians with a proximal term (an upper bound of lambda_min(H), tight after the inverse iteration)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.refine import _lambda_min_estimate


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 30), spread=st.floats(0.0, 4.0))
def test_estimate_is_an_upper_bound_of_lambda_min_and_close_to_it(seed, n, spread):
    """Law: the Rayleigh quotient never falls below lambda_min; with a spectral gap lambda_2 >= 2 lambda_1 the
    inverse iteration has converged to 0.1 % when it stops."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    ev = np.exp(rng.uniform(-spread, spread, n))
    ev[0] = 0.5 * ev[1:].min()                      # lambda_2 / lambda_1 >= 2
    H = sp.csr_matrix((Q * ev) @ Q.T)
    H = (H + H.T) * 0.5
    est = _lambda_min_estimate(H)
    lmin = float(np.linalg.eigvalsh(H.toarray()).min())
    assert est >= lmin - 1e-9 * ev.max()
    assert est <= lmin * (1 + 1e-3) + 1e-9 * ev.max()


def test_estimate_of_a_singular_h_is_zero():
    H = sp.diags([0.0, 1.0, 2.0]).tocsr()
    assert _lambda_min_estimate(H) == 0.0            # singular: the LU fails, no estimate above 0
