"""ChangeOfVariables (H = L L', x = L^-T w, or kept when diagonal / dominant): the objective and the rows of the
reduced QP at w are the original's at x(w), so the optimum maps back exactly."""
import numpy as np
from hypothesis import given, settings, strategies as st
from reductions_common import rel, small_qp

from circuitqp.reductions import ChangeOfVariables, OneSidedRows
from circuitqp.reference import solve_reference


@settings(max_examples=30)
@given(seed=st.integers(0, 2**31 - 1), dominant=st.booleans())
def test_change_of_variables_invert_exactly(seed, dominant):
    qp, _ = OneSidedRows().apply(small_qp(seed))
    step = ChangeOfVariables(allow_dominant=dominant)
    red, inv = step.apply(qp)
    w = np.random.default_rng(seed).normal(size=qp.n)
    x = step.invert(w, inv)
    scale = max(1.0, abs(qp.objective(x)))
    assert abs(red.objective(w) - qp.objective(x)) <= 1e-10 * scale          # same objective along the map
    if qp.p:
        assert rel(red.A_ineq @ w, qp.A_ineq @ x) < 1e-11                      # same rows
    if qp.q:
        assert rel(red.A_eq @ w, qp.A_eq @ x) < 1e-11
    if not dominant:
        assert np.allclose(red.H.toarray(), np.eye(qp.n), atol=0)            # the random H is not diagonal
    assert rel(step.invert(solve_reference(red).x, inv), solve_reference(qp).x) < 1e-7
