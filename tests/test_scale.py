"""Sparse, large-problem paths: active-set ideal DC vs Lemke, a 1,000-variable MPC QP through the whole spine,
sparse readout JSON, sparse rank / convexity checks, the sparse reference path."""
import json

import numpy as np
import pytest
import scipy.sparse as sp

from circuitqp.errors import InfeasibleError, NetlistError, NotPositiveDefiniteError, RangeError
from circuitqp.netlist.ir import Readout, readout_path
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.qp import QP
from circuitqp.reductions.qp_steps import DENSE_LIMIT, independent_rows
from circuitqp.reference import ReferenceSolver, solve_reference
from circuitqp.sim.dc import solve_dc
from circuitqp.synth import ArrayConfig, synthesize
from circuitqp.testing import mpc_qp, random_qp

FAST = ArrayConfig(balance_iterations=0, nodeset=False)


def rel_err(x, ref):
    return float(np.max(np.abs(x - ref)) / max(1.0, np.max(np.abs(ref))))


def _complementarity(nl, r):
    """Largest forward voltage of an off diode (V) and most negative current of an on diode (A)."""
    vmax, imin = -np.inf, np.inf
    for d in nl.by_kind("D"):
        a, c = d.nodes
        if r.diode_on[d.name]:
            imin = min(imin, r.currents[d.name])
        else:
            vmax = max(vmax, r.voltages[a] - r.voltages[c])
    return vmax, imin


def test_active_set_dc_agrees_with_lemke_on_random_qps():
    rng = np.random.default_rng(4242)
    done = 0
    for k in range(40):
        qp = random_qp(rng, name=f"r{k}")
        try:
            design = synthesize(qp, config=FAST)
        except RangeError:
            continue
        nl = design.netlist
        a = solve_dc(nl, check=False, method="lemke")
        b = solve_dc(nl, check=False, method="active_set")
        xa, xb = a.readout(nl), b.readout(nl)
        assert rel_err(xb, xa) < 1e-9, (k, rel_err(xb, xa))
        vscale = max(abs(v) for v in b.voltages.values())
        vmax, imin = _complementarity(nl, b)
        assert vmax <= 1e-7 * vscale and imin >= 0.0
        done += 1
        if done == 20:
            break
    assert done == 20


def test_active_set_warm_start_from_the_solution_takes_one_solve():
    qp = mpc_qp(4, 2, 30, seed=3)
    nl = synthesize(qp, config=FAST).netlist
    cold = solve_dc(nl, check=False, method="active_set")
    warm = solve_dc(nl, check=False, method="active_set", initial_on=cold.diode_on)
    assert warm.pivots == 1 and cold.pivots >= 1
    assert np.array_equal(warm.readout(nl), cold.readout(nl))


@pytest.fixture(scope="module")
def mpc1k():
    qp = mpc_qp(6, 4, 100, seed=0)        # 1,000 variables, 600 equalities, 2,000 bound rows
    design = synthesize(qp)
    return qp, design, solve_reference(qp)


def test_1k_variable_mpc_ideal_circuit_matches_reference(mpc1k):
    qp, design, ref = mpc1k
    assert qp.n == 1000 and design.summary()["diodes"] == 2000
    assert ref.polished
    x = design.solve_ideal()
    assert rel_err(x, ref.x) < 1e-6
    assert design.hessian_error < 1e-12
    # the sparse DC is exact at its final state
    r = solve_dc(design.netlist, check=False)
    vscale = max(abs(v) for v in r.voltages.values())
    vmax, imin = _complementarity(design.netlist, r)
    assert vmax <= 1e-7 * vscale and imin >= 0.0


def test_sparse_readout_round_trips_through_json(mpc1k, tmp_path):
    qp, design, _ = mpc1k
    ro = design.netlist.readout
    assert ro.is_sparse and ro.matrix.nnz == 2 * qp.n
    path = str(tmp_path / "mpc.cir")
    design.netlist.write(path)
    d = json.load(open(readout_path(path)))
    assert {"nodes", "matrix", "offset"} <= set(d) and d["matrix"]["format"] == "csr"
    back = Readout.from_json(d)
    assert back.nodes == ro.nodes and (back.matrix != ro.matrix).nnz == 0
    assert np.array_equal(back.dense(), ro.matrix.toarray())
    assert np.array_equal(back.offset, ro.offset)
    op = solve_dc(design.netlist, check=False)
    assert np.array_equal(back.apply(op.voltages), ro.apply(op.voltages))
    # the SPICE reader picks the sparse sidecar up too
    nl = read_spice(path)
    assert nl.readout.is_sparse and np.array_equal(nl.readout.apply(op.voltages), ro.apply(op.voltages))


def test_readout_json_forms():
    dense = Readout(["a", "b"], [[1.0, -1.0]], [0.5])
    assert dense.to_json()["matrix"] == [[1.0, -1.0]]
    coo = Readout.from_json({"nodes": ["a", "b"], "offset": [0.5],
                             "matrix": {"format": "coo", "shape": [1, 2], "row": [0, 0], "col": [0, 1],
                                        "data": [1.0, -1.0]}})
    assert np.array_equal(coo.apply({"a": 2.0, "b": 1.0}), dense.apply({"a": 2.0, "b": 1.0}))
    with pytest.raises(NetlistError, match="bad sparse matrix"):
        Readout.from_json({"nodes": ["a"], "offset": [0.0],
                           "matrix": {"format": "csr", "shape": [1, 1], "indptr": [0, 1], "indices": [3],
                                      "data": [1.0]}})
    with pytest.raises(NetlistError, match="format"):
        Readout.from_json({"nodes": ["a"], "offset": [0.0], "matrix": {"format": "dok", "shape": [1, 1]}})


def test_independent_rows_sparse_paths():
    qp = mpc_qp(6, 4, 400, seed=1)            # 2,400 dynamics rows: triangular structure, no dense QR
    assert independent_rows(qp.A_eq, qp.b_eq).size == qp.q
    q = DENSE_LIMIT + 1
    A = sp.vstack([sp.identity(q, format="csr"), sp.csr_matrix(np.ones((1, q)))]).tocsr()   # last = sum
    with pytest.raises(RangeError, match="rank deficient"):
        independent_rows(A, np.ones(q + 1))
    # the dense path still drops a consistent dependent row and rejects an inconsistent one
    rng = np.random.default_rng(0)
    E = sp.csr_matrix(rng.normal(size=(3, 6)))
    E2 = sp.vstack([E, E[0] + E[1]]).tocsr()
    b = E2 @ np.ones(6)
    assert independent_rows(E2, b).size == 3
    b[3] += 1.0
    with pytest.raises(InfeasibleError):
        independent_rows(E2, b)


def test_check_convex_large_sparse_hessians():
    n = 2500
    T = sp.diags([np.full(n - 1, -1.0), np.full(n, 2.0), np.full(n - 1, -1.0)], [-1, 0, 1], format="csr")
    QP(T).check_convex()                                         # PD, not diagonally dominant: sparse LDL'
    QP(sp.diags(np.linspace(1, 2, n), format="csr")).check_convex()   # diagonal
    bad = (T - sp.diags(np.r_[1.2, np.zeros(n - 2), 1.2])).tocsr()
    with pytest.raises(NotPositiveDefiniteError, match="smallest eigenvalue -0.0333"):
        QP(bad).check_convex()


def test_sparse_reference_agrees_with_daqp(mpc1k):
    qp, _, ref = mpc1k
    sp_ref = ReferenceSolver(qp, "piqp").solve(qp)
    assert sp_ref.polished and sp_ref.solver == "piqp"
    assert rel_err(sp_ref.x, ref.x) < 1e-9


def test_active_set_on_an_infeasible_circuit_raises_the_named_error():
    qp = QP(np.eye(2), [0.0, 0.0], A_eq=[[1.0, 1.0]], b_eq=[0.5], lb=[-1.0, -1.0], ub=[1.0, 1.0])
    design = synthesize(qp, config=FAST)
    nl = design.netlist
    row = design.array.row_origin.index(("A_eq", 0))
    ok = solve_dc(nl, check=False, method="active_set").readout(nl)
    assert rel_err(ok, np.array([0.25, 0.25])) < 1e-9
    nl[f"VIN{row}"].value *= 100.0          # x0 + x1 = 50 with |x| <= 1: no consistent diode state
    with pytest.raises(InfeasibleError):
        solve_dc(nl, check=False, method="active_set")
