"""OneSidedRows (bounds and A_ineq rows to one-sided rows): inverts exactly (identity map), keeps the objective and
every row's residual, and the reduced optimum is the original's."""
import numpy as np
from hypothesis import given, settings, strategies as st
from reductions_common import rel, small_qp

from circuitqp.reductions import IdentityMap, OneSidedRows
from circuitqp.reference import solve_reference


@settings(max_examples=30)
@given(seed=st.integers(0, 2**31 - 1))
def test_one_sided_rows_invert_exactly(seed):
    qp = small_qp(seed)
    red, inv = OneSidedRows().apply(qp)
    assert isinstance(inv, IdentityMap) and inv.o.size == qp.n
    x = np.random.default_rng(seed).normal(size=qp.n) * 3
    assert np.array_equal(OneSidedRows().invert(x, inv), x)             # the solution map is x = y, bit for bit
    assert red.objective(x) == qp.objective(x)
    assert not np.isfinite(red.lb).any() and not np.isfinite(red.ub).any()
    # each reduced row is one original condition, with the same residual (A x - b, x - ub, lb - x)
    resid = red.A_ineq @ x - red.b_ineq
    want = []
    for kind, i in red.meta["row_origin"]:
        want.append({"A_ineq": lambda: float((qp.A_ineq[i] @ x)[0]) - qp.b_ineq[i], "ub": lambda: x[i] - qp.ub[i],
                     "lb": lambda: qp.lb[i] - x[i]}[kind]())
    assert np.allclose(resid, np.ravel(want), rtol=0, atol=1e-12 * max(1.0, np.abs(resid).max(initial=0)))
    # the reduced problem's optimum, mapped back, is the original optimum
    assert rel(OneSidedRows().invert(solve_reference(red).x, inv), solve_reference(qp).x) < 1e-7
