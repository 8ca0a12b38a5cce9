"""ShiftLinearTerm (x = y + x0, x0 = -H^-1 f): removes f, keeps the objective (c0 carries the constant) and the
rows' residuals, so the optimum maps back exactly."""
import numpy as np
from hypothesis import given, settings, strategies as st
from reductions_common import rel, small_qp

from circuitqp.reductions import ChangeOfVariables, OneSidedRows, ShiftLinearTerm
from circuitqp.reference import solve_reference


@settings(max_examples=30)
@given(seed=st.integers(0, 2**31 - 1))
def test_shift_linear_term_invert_exactly(seed):
    qp = small_qp(seed)
    for step in (OneSidedRows(), ChangeOfVariables()):
        qp, _ = step.apply(qp)
    step = ShiftLinearTerm()
    red, inv = step.apply(qp)
    assert not np.any(red.f)
    y = np.random.default_rng(seed).normal(size=qp.n)
    x = step.invert(y, inv)
    assert abs(red.objective(y) - qp.objective(x)) <= 1e-10 * max(1.0, abs(qp.objective(x)))
    if qp.p:
        assert rel(red.A_ineq @ y - red.b_ineq, qp.A_ineq @ x - qp.b_ineq) < 1e-11
    if qp.q:
        assert rel(red.A_eq @ y - red.b_eq, qp.A_eq @ x - qp.b_eq) < 1e-11
    assert rel(step.invert(solve_reference(red).x, inv), solve_reference(qp).x) < 1e-7
