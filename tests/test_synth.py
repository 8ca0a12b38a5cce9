"""Synthesis spine: reductions invert exactly, the ideal circuit's DC point is the QP optimum."""
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings, strategies as st

from circuitqp.errors import RangeError
from circuitqp.reference import solve_reference
from circuitqp.reductions import Chain, ChangeOfVariables, OneSidedRows, ShiftLinearTerm
from circuitqp.qp import QP
from circuitqp.sim.dc import solve_dc
from circuitqp.synth import ArrayConfig, synthesize

from circuitqp.testing import random_qp


def rel_err(x, ref):
    return float(np.max(np.abs(x - ref)) / max(1.0, np.max(np.abs(ref))))


def test_200_random_qps_exact_method_ideal_circuit_matches_casadi(acceptance_set):
    errs, unrealizable = [], []
    for qp, ref, design in acceptance_set:
        if isinstance(design, RangeError):   # a row whose coefficients span > 1e5 cannot fit 100 ohm..10 Mohm
            unrealizable.append(str(design))
            continue
        assert design.hessian_error < 1e-12
        errs.append(rel_err(design.solve_ideal(), ref.x))
    assert len(errs) >= 180, unrealizable[:3]
    assert max(errs) < 1e-6, max(errs)


def test_paper_method_error_falls_like_one_over_d():
    rng = np.random.default_rng(7)
    cfg = ArrayConfig(r_min=1e-7, r_max=1e7, min_signal=0.0)     # room for large d (ideal solve only)
    ds = np.array([1e3, 1e4, 1e5])
    sol, hes = [], []
    for k in range(6):
        qp = random_qp(rng, n=4, p=6, q=1)
        ref = solve_reference(qp)
        des = [synthesize(qp, hessian="paper", d=d, config=cfg) for d in ds]
        sol.append([rel_err(x.solve_ideal(), ref.x) for x in des])
        hes.append([x.hessian_error for x in des])
    hes = np.array(hes)
    # Hessian realization error: falls with d, and ~1/d asymptotically (last decade)
    assert np.all(hes[:, 0] / hes[:, 1] > 4), hes
    assert np.all(hes[:, 1] / hes[:, 2] > 8) and np.all(hes[:, 1] / hes[:, 2] < 12), hes
    # solution error: log-log slope of the median over problems is -1
    med = np.median(np.array(sol), axis=0)
    slope = np.polyfit(np.log10(ds), np.log10(med), 1)[0]
    assert -1.3 < slope < -0.7, (slope, med)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_qp_reductions_invert_exactly(seed):
    rng = np.random.default_rng(seed)
    qp = random_qp(rng, n=int(rng.integers(2, 8)), p=int(rng.integers(0, 8)))
    chain = Chain([OneSidedRows(), ChangeOfVariables(allow_dominant=False), ShiftLinearTerm()])
    red, inv = chain.apply(qp)
    assert not np.any(red.f)
    ref = solve_reference(qp)
    y = solve_reference(red).x
    x = chain.invert(y, inv)
    assert rel_err(x, ref.x) < 1e-7
    # the composed affine map equals the step-by-step inverse
    assert np.allclose(Chain.compose(inv)(y), x, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_circuit_optimum_equals_qp_optimum(seed):
    rng = np.random.default_rng(seed)
    qp = random_qp(rng, n=int(rng.integers(2, 7)), p=int(rng.integers(0, 10)))
    try:
        design = synthesize(qp)
    except RangeError:
        return
    assert rel_err(design.solve_ideal(), solve_reference(qp).x) < 1e-8


def test_diagonally_dominant_hessian_is_realized_without_change_of_variables():
    n = 6
    H = sp.diags([4.0] * n) + sp.diags([1.0] * (n - 1), 1) + sp.diags([1.0] * (n - 1), -1) \
        + sp.diags([-0.5] * (n - 2), 2) + sp.diags([-0.5] * (n - 2), -2)
    qp = QP(H.tocsr(), np.arange(n, dtype=float), np.ones((1, n)), [1.0], lb=-np.ones(n), ub=np.ones(n))
    design = synthesize(qp)
    # readout uses only the variable's own two nodes: no Cholesky mixing
    P = design.readout_map.P
    assert np.count_nonzero(np.abs(P) > 1e-15) == 2 * n
    assert design.hessian_error < 1e-12
    assert rel_err(design.solve_ideal(), solve_reference(qp).x) < 1e-9


def test_rails_and_resistor_range_hold(mm_dir):
    rng = np.random.default_rng(3)
    for _ in range(10):
        qp = random_qp(rng)
        try:
            design = synthesize(qp)
        except RangeError:
            continue
        cfg = design.config
        op = solve_dc(design.netlist)
        assert max(abs(v) for v in op.voltages.values()) <= cfg.v_rail * (1 + 1e-9)
        for c in design.netlist.components:
            if c.kind == "R":
                assert cfg.r_min * (1 - 1e-9) <= c.value <= cfg.r_max * (1 + 1e-9), c
            if c.kind == "G":
                assert cfg.r_min * (1 - 1e-9) <= -1 / c.value <= cfg.r_max * (1 + 1e-9), c
            if c.kind == "V":
                assert abs(c.value) <= cfg.v_rail


def test_kappa_option_and_too_small_kappa():
    rng = np.random.default_rng(11)
    qp = random_qp(rng, n=3, p=3, q=0)
    cfg = ArrayConfig(balance_iterations=0)
    d0 = synthesize(qp, config=cfg)
    kmin = d0.array.info["kappa_min"]
    d1 = synthesize(qp, kappa=2 * kmin, config=cfg)
    assert d1.kappa == pytest.approx(2 * kmin)
    assert rel_err(d1.solve_ideal(), solve_reference(qp).x) < 1e-8
    with pytest.raises(RangeError, match="too small"):
        synthesize(qp, kappa=0.5 * kmin, config=cfg)


def test_declared_row_roles_name_the_netlist_elements():
    """ArrayProblem.roles() is where the array's names are made: each row's diode, negative resistor, source and
    centre in the netlist are the ones the role map declares (found by Component.role + meta["row"], not by name)."""
    qp = random_qp(np.random.default_rng(11), n=4, p=5, q=1)
    design = synthesize(qp)
    arr, nl = design.array, design.netlist
    vin = {c.meta["row"]: c.value for c in nl.by_role("rowsrc")}
    roles = arr.roles(np.array([vin.get(i, 0.0) for i in range(arr.rows)]), stars=True)
    by_row = {}
    for c in nl.components:
        if "row" in c.meta:
            by_row.setdefault((c.role, c.meta["row"]), []).append(c)
    for i in range(arr.rows):
        g = by_row[("negres", i)][0]
        assert g.name == roles.negres[i] and g.nodes[0] == roles.tail[i] and g.nodes[1] == roles.source_node[i]
        diodes = by_row.get(("diode", i), [])
        assert [d.name for d in diodes] == ([roles.diode[i]] if roles.diode[i] else [])
        for d in diodes:
            assert d.nodes == (roles.centre[i], roles.tail[i])
        assert [v.name for v in by_row.get(("rowsrc", i), [])] == ([roles.source[i]] if roles.source[i] else [])
        assert sorted(r.name for r in by_row[("star", i)]) == sorted(roles.stars[i])
        assert all(r.nodes[0] == roles.centre[i] for r in by_row[("star", i)])
    assert sum(1 for d in roles.diode if d) == arr.rows - int(np.sum(arr.kind == 0))
    assert design.netlist.readout.nodes == roles.variables
    assert roles.row_of()[roles.centre[0]] == 0


def test_declared_net_classes_are_the_classes_realize_used_to_parse_from_names():
    """to_netlist declares every array net's class in meta["net_class"] (read first by realize.net_class); it is
    exactly what the name patterns (z<j>/zn<j>, c<i>/m<i>, s<i>) gave, so realizations are unchanged."""
    import re

    from circuitqp.realize import net_class
    patterns = [("variable", r"^zn?\d+$"), ("row", r"^[cm]\d+$"), ("source", r"^s\d+$")]
    rng = np.random.default_rng(5)
    for _ in range(3):
        design = synthesize(random_qp(rng, n=5, p=6, q=2))
        nl = design.netlist
        declared = nl.meta["net_class"]
        for net in nl.nodes():
            by_name = next((c for c, pat in patterns if re.match(pat, net)), "other")
            assert declared[net] == by_name == net_class(nl, net)
        assert set(declared) == set(nl.nodes())
