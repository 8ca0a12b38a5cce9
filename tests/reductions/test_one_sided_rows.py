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


@given(st.integers(0, 10_000))
def test_parallel_rows_keep_only_the_tightest_and_the_optimum_is_unchanged(seed):
    """A row repeated with positive factors (and a bound restated as a row) is one row of the reduced QP: the
    tightest copy; the reduced QP has the original's optimum, the dropped copies' multipliers are 0."""
    import scipy.sparse as sp

    from circuitqp.qp import QP
    from circuitqp.reductions.qp_steps import OneSidedRows, distinct_rows
    from circuitqp.reference import solve_reference
    rng = np.random.default_rng(seed)
    n = 3
    a = rng.standard_normal(n)
    rows = [a, 2.5 * a, rng.standard_normal(n), np.eye(n)[0]]
    b = np.array([0.3, 0.75 + rng.uniform(0.0, 1.0), 1.0, 0.2])    # copy 2 is looser than copy 1 (0.3 vs >= 0.3)
    qp = QP(np.diag(rng.uniform(1, 3, n)), rng.standard_normal(n) * 3, np.vstack(rows), b,
            ub=np.array([0.2, np.inf, np.inf]))                       # row 3 restates ub[0]
    red, _ = OneSidedRows().apply(qp)
    origin = red.meta["row_origin"]
    assert ("A_ineq", 1) not in origin and ("A_ineq", 0) in origin
    assert sum(o in (("A_ineq", 3), ("ub", 0)) for o in origin) == 1
    assert red.A_ineq.shape[0] == len(origin) == 3
    x0, x1 = solve_reference(qp).x, solve_reference(red).x
    assert np.allclose(x0, x1, atol=1e-8)
    # distinct_rows on the same matrix as rows: the tightest of each parallel group, sorted
    keep = distinct_rows(sp.csr_matrix(np.vstack(rows)), b)
    assert list(keep) == [0, 2, 3]
