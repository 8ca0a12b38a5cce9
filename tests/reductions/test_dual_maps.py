"""Inverse maps of the reductions for multipliers (circuitqp.reductions): the row multipliers of every reduced
form push the same force on x as the original QP's multipliers they map to (a linear identity), and the array's
circuit multipliers are the reduced QP's."""
import numpy as np
import scipy.sparse as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from circuitqp.errors import RangeError
from circuitqp.qp import QP
from circuitqp.reductions import OneSidedRows, RowScaling, SignSplit
from circuitqp.reductions.array_steps import row_multiplier_readout
from circuitqp.reductions.qp_steps import original_multiplier_maps
from circuitqp.sim.dc import solve_dc
from circuitqp.synth import reduce_qp, synthesize
from circuitqp.testing import random_qp


def mixed_qp(rng, n):
    """Random QP with every row kind OneSidedRows handles: finite and +inf A_ineq rows, a dependent A_eq row,
    finite / infinite / equal (fixed) bounds."""
    M = rng.normal(size=(n, n))
    A = rng.normal(size=(4, n))
    x0 = rng.normal(size=n)
    b = A @ x0 + 0.5
    b[rng.integers(0, 4)] = np.inf
    E = rng.normal(size=(2, n))
    E = np.vstack([E, E[0] - 3 * E[1]])                   # third row dependent
    lb = np.where(rng.random(n) < 0.5, x0 - 1, -np.inf)
    ub = np.where(rng.random(n) < 0.5, x0 + 1, np.inf)
    j = int(rng.integers(0, n))
    lb[j] = ub[j] = x0[j]                                 # fixed variable
    return QP(M @ M.T + np.eye(n), rng.normal(size=n), A, b, E, E @ x0, lb=lb, ub=ub)


def force(qp, y):
    """A_ineq' y_ineq + A_eq' y_eq + y_ub - y_lb + fixed (n,)."""
    n = qp.n
    return (qp.A_ineq.T @ y.get("ineq", np.zeros(qp.p)) + qp.A_eq.T @ y.get("eq", np.zeros(qp.q))
            + y.get("ub", np.zeros(n)) - y.get("lb", np.zeros(n)) + y.get("fixed", np.zeros(n)))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 7))
def test_one_sided_rows_multiplier_map_preserves_force(seed, n):
    rng = np.random.default_rng(seed)
    qp = mixed_qp(rng, n)
    red, _ = OneSidedRows().apply(qp)
    origin = red.meta["row_origin"] + red.meta["eq_origin"]
    y_red = rng.normal(size=len(origin))
    maps = original_multiplier_maps(qp, origin)
    y = {g: M @ y_red for g, M in maps.items()}
    f_red = red.A_ineq.T @ y_red[:red.p] + red.A_eq.T @ y_red[red.p:]
    assert np.allclose(force(qp, y), f_red, rtol=1e-12, atol=1e-12)
    # each reduced row lands in exactly one original slot; vacuous rows and the dependent row get nothing
    assert sum(M.nnz for M in maps.values()) == len(origin)
    assert np.all(y["ineq"][~np.isfinite(qp.b_ineq)] == 0.0)
    kept_eq = [i for k, i in origin if k == "A_eq"]
    assert len(kept_eq) <= qp.q - 1                        # the dependent row is dropped
    assert np.count_nonzero(y["eq"]) == len(kept_eq)       # dropped rows get 0


def test_split_rows_map_nowhere_and_row_scaling_is_undone():
    """The sign split's rows are internal; RowScaling's factors are divided back out of the multipliers."""
    qp = random_qp(np.random.default_rng(2), n=4, p=3, q=1)
    red, _ = reduce_qp(qp)
    arr, _ = SignSplit().apply(red)
    maps = original_multiplier_maps(qp, arr.row_origin)
    split = [i for i, (k, _) in enumerate(arr.row_origin) if k == "split"]
    assert len(split) == qp.n and all(M[:, split].nnz == 0 for M in maps.values())
    scaled, _ = RowScaling().apply(arr)
    alpha = scaled.info["row_scale"]
    assert not np.allclose(alpha, 1.0)
    # the readout of a unit-kappa, unit-volt array: y_i = alpha_i (W_i v / S_i - c_i); check on a random voltage
    nodes, M = row_multiplier_readout(scaled, 1.0)
    v = np.random.default_rng(0).normal(size=len(nodes))
    W, S = sp.csr_matrix(scaled.W), scaled.row_sums()
    lam = (W @ v[:2 * scaled.n]) / S - v[2 * scaled.n:]
    assert np.allclose(M @ v, alpha * lam / scaled.kappa, rtol=1e-13, atol=1e-15)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 7))
def test_circuit_multipliers_satisfy_reduced_stationarity(seed, n):
    """At the ideal circuit's operating point, the array's row multipliers make the reduced QP (the one SignSplit
    took: f = 0, no bounds) stationary: Ht z + A' y = 0 (the KCL derivation in row_multiplier_readout)."""
    rng = np.random.default_rng(seed)
    qp = mixed_qp(rng, n)
    try:
        design = synthesize(qp)
    except RangeError:          # not realizable in the resistor range / rails: the law is about realized arrays
        assume(False)
    arr = design.array
    op = solve_dc(design.netlist, check=False, initial_on=design.dc_on)
    nodes, M = row_multiplier_readout(arr, design.volts_per_unit)
    y = M @ np.array([op.voltages[k] for k in nodes])
    red, _ = reduce_qp(design.qp)
    s = design.volts_per_unit
    z = np.array([(op.voltages[f"z{j}"] - op.voltages[f"zn{j}"]) / (2 * s) for j in range(arr.n)])
    rows = [i for i, (k, _) in enumerate(arr.row_origin) if k != "split"]
    A = sp.vstack([red.A_ineq, red.A_eq]).tocsr()
    r = red.H @ z + A.T @ y[rows]
    scale = max(np.abs(red.H @ z).max(), np.abs(A.T @ y[rows]).max(), 1e-300)
    assert np.abs(r).max() <= 1e-9 * scale
    ineq = [i for i in rows if arr.kind[i] == 1]
    assert np.all(y[ineq] >= -1e-12 * max(1.0, np.abs(y).max()))


def test_fixed_variable_restated_as_equality_is_dropped_not_singular():
    """x0 fixed by lb = ub and again by an A_eq row: consistent but dependent. Before, the array's negative-resistor
    loops were singular (SingularCircuitError); now one row is dropped and the answer certifies."""
    from circuitqp.reference import solve_reference
    qp = QP(2 * np.eye(2), [1.0, -1.0], A_eq=[[1.0, 0.0]], b_eq=[1.0], lb=[1.0, -5.0], ub=[1.0, 5.0])
    red, _ = OneSidedRows().apply(qp)
    assert red.q == 1
    design = synthesize(qp)
    op = solve_dc(design.netlist, check=False)
    ans = design.answer(op.voltages, reference_x=solve_reference(qp).x)
    assert ans.certificate.ok, ans.certificate.failures
    assert np.allclose(ans.x, [1.0, 0.5], rtol=1e-12)
