"""The fast-board design: per-NIC compensation across the set resistor (realize nic_comp="auto"), the design
search (circuitqp.board.design) and the REFERENCE board it chose."""
import numpy as np
import pytest

from circuitqp.errors import InputError
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.realize import (COMP_EXCESS, PREVIOUS_REFERENCE, REFERENCE, AutoComp, Parasitics, port_capacitance,
                               realize)
from circuitqp.sim.stability import analyze_netlist


def one_nic(h, g=1e-4, ca=10e-12, **kw):
    """Port net a with conductance (1 - h) g and capacitance ca to ground, a NIC of -g: DC headroom h."""
    nl = Netlist(title="one nic")
    nl.add(Component("R", "RX", ("a", "0"), 1.0 / (g * (1.0 - h)), role="star"))
    nl.add(Component("C", "CA", ("a", "0"), ca, role="parasitic"))
    nl.add(Component("G", "GN0", ("a", "0", "a", "0"), -g, role="negres", meta={"row": 0}))
    return realize(nl, "opamp", **kw)


@pytest.mark.parametrize("h", [0.05, 0.2, 0.5])
@pytest.mark.parametrize("excess", [0.25, 0.75, 2.0])
def test_auto_compensation_is_stable(h, excess):
    g, ca = 1e-4, 10e-12
    nl = one_nic(h, g, ca, nic_comp=AutoComp(excess))
    r1, r2 = nl["RN0_1"].value, nl["RN0_2"].value
    assert nl["CN0_Z"].value == pytest.approx((1 + excess) * ca / (r1 / r2), rel=1e-12)
    assert analyze_netlist(nl).stable


@pytest.mark.parametrize("h, excess", [(0.02, 0.25), (0.05, 0.75), (0.15, 0.75), (0.05, 2.0), (0.2, 2.0),
                                       (0.5, 2.0), (0.01, -0.2)])
def test_slow_pole_follows_the_first_order_law(h, excess):
    """s = -h g / (excess C_port + (1 + r)^2 g / (r w_T)) (port capacitance C_port, R1/R2 = r, op-amp unity-gain
    frequency w_T: its finite gain acts as that much extra compensation, so a slightly under-compensated NIC is
    still stable) while the pole is at most 1/5 of the op-amp loop's pole w_T r e / ((1 + r)(1 + e + r))."""
    from circuitqp.devices.opamp import opamp_model
    g, ca, r = 1e-4, 10e-12, 0.1
    wt = 2 * np.pi * opamp_model("OPA2365").gbw
    e = max(excess, 0.25)
    assert h * g / (excess * ca + (1 + r) ** 2 * g / (r * wt)) <= wt * r * e / ((1 + r) * (1 + e + r)) / 5
    pred = -h * g / (excess * ca + (1 + r) ** 2 * g / (r * wt))
    lam = analyze_netlist(one_nic(h, g, ca, nic_comp=AutoComp(excess), part="OPA2365")).eigenvalues
    assert lam.real.max() == pytest.approx(pred, rel=0.15)


def test_uncompensated_nic_with_port_capacitance_is_unstable_auto_is_not():
    assert not analyze_netlist(one_nic(0.2, nic_comp=0.0)).stable
    assert analyze_netlist(one_nic(0.2, nic_comp="auto")).stable


def test_auto_sizes_each_nic_from_its_port_and_row_net(mav_array):
    par = Parasitics(c_variable=5e-12, c_row=7e-12, c_nic=2e-12)
    nl = realize(mav_array.netlist, "opamp", nic_comp="auto", nic_margin="auto", parasitics=par)
    sizes = nl.meta["realization"]["nic_comp_z"]
    diodes = {c.meta["row"]: c.nodes for c in mav_array.netlist.components if c.role == "diode"}
    assert len(sizes) == sum(1 for c in mav_array.netlist.components if c.role == "negres")
    for c in mav_array.netlist.components:
        if c.role != "negres":
            continue
        row, port = c.meta["row"], c.nodes[0]
        partner = [n for n in diodes.get(row, ()) if n != port]
        # every parasitic capacitor here goes to ground: 7 pF on the port net, 7 pF on the row net behind a diode
        cp = sum(e.value for e in nl.components if e.kind == "C" and e.role == "parasitic"
                 and (e.nodes[0] in [port, *partner]))
        assert port_capacitance(nl, port, tuple(partner)) == pytest.approx(cp, rel=1e-12)
        ratio = nl[f"RN{row}_1"].value / nl[f"RN{row}_2"].value
        assert nl[f"CN{row}_Z"].value == pytest.approx((1 + COMP_EXCESS) * cp / ratio, rel=1e-12)
        assert sizes[row] == nl[f"CN{row}_Z"].value


def test_meta_ratio_and_digipot_ratio():
    nl = Netlist(title="ratio")
    nl.add(Component("R", "RX", ("a", "0"), 2e4, role="star"))
    nl.add(Component("C", "CA", ("a", "0"), 5e-12, role="parasitic"))
    nl.add(Component("G", "GN0", ("a", "0", "a", "0"), -1e-4, role="negres",
                     meta={"row": 0, "nic_ratio": 0.3}))
    nl.add(Component("R", "RY", ("b", "0"), 2e4, role="star"))
    nl.add(Component("C", "CB", ("b", "0"), 5e-12, role="parasitic"))
    nl.add(Component("G", "GN1", ("b", "0", "b", "0"), -1e-4, role="negres", meta={"row": 1, "digipot": True}))
    out = realize(nl, "opamp", nic_comp=AutoComp(1.0, digipot_ratio=0.25))
    assert out["RN0_1"].value / out["RN0_2"].value == pytest.approx(0.3, rel=1e-12)
    assert out["CN0_Z"].value == pytest.approx(2 * 5e-12 / 0.3, rel=1e-12)
    assert out["RN1_1"].value / out["RN1_2"].value == pytest.approx(0.1, rel=1e-12)   # realized at nic_ratio
    assert out["CN1_Z"].value == pytest.approx(2 * 5e-12 / 0.25, rel=1e-12)          # sized for the board's R1


@pytest.mark.parametrize("kw", [{"nic_comp": "bogus"}, {"nic_comp": -1e-9}, {"nic_comp": "auto", "nic_port": "scs"},
                                {"nic_comp": AutoComp(-1.0)}, {"nic_comp": AutoComp(0.5, floor=-1.0)},
                                {"nic_comp": AutoComp(0.5, digipot_ratio=0.0)}])
def test_bad_compensation_raises(kw):
    with pytest.raises(InputError):
        one_nic(0.2, **kw)


# --------------------------------------------------------------------------------------------- design search
def test_candidate_validation():
    from circuitqp.board.design import Candidate, DesignError, evaluate
    for bad in [dict(part="LM741X"), dict(box_scale=0.0), dict(mirror_scale=-1.0), dict(c_row=-1e-12),
                dict(nic_margin_mirror=0.7), dict(nic_comp="manual"), dict(nic_comp=-1.0)]:
        with pytest.raises(DesignError):
            Candidate("bad", **bad)
    with pytest.raises(DesignError):
        evaluate(Candidate("ok"), draws=0)
    assert issubclass(DesignError, InputError)


def test_port_capacitance_variant_keeps_the_compensation():
    from circuitqp.board.design import reference_candidate
    from circuitqp.board.model import realize_board
    c = reference_candidate()
    a = realize_board(c.config()).meta["realization"]["nic_comp_z"]
    b = realize_board(c.with_port_capacitance(1.4).config()).meta["realization"]["nic_comp_z"]
    assert a.keys() == b.keys()
    for row in a:
        assert b[row] == pytest.approx(a[row], rel=1e-12)


def test_reference_board_is_the_searched_design_and_settles_fast():
    """REFERENCE vs the previous design on the same 3 boards: stable by the transient and the eigen-analysis on
    each, settling p95 within the target (the previous design was ~40x slower), power within the budget, DC error
    not larger."""
    from circuitqp.board.design import (POWER_BUDGET_W, TARGET_P95_S, board_config, evaluate,
                                        reference_candidate, search_design)
    cfg = board_config()
    assert cfg.part == REFERENCE["part"] and isinstance(cfg.nic_comp, AutoComp)
    assert cfg.r_box == pytest.approx(30e3 * REFERENCE["board"]["box_scale"])
    res = search_design([reference_candidate(PREVIOUS_REFERENCE), reference_candidate()], draws=3, c_factors=())
    prev, new = res.rows
    assert new["stable"] == new["draws"] == 3 and prev["stable"] == 3
    assert new["settle_p95_s"] <= TARGET_P95_S < prev["settle_p95_s"]
    assert new["power_w_max"] <= POWER_BUDGET_W
    assert new["dc_rms_pct"] <= prev["dc_rms_pct"] * 1.05
    assert res.chosen is new
    assert "**chosen**" in res.table().splitlines()[3]
    direct = evaluate(cfg, draws=3)
    assert direct["settling_s"] == new["settling_s"]     # board_config() is the REFERENCE candidate's board


def test_board_power_counts_every_nic_opamp():
    from circuitqp.board.design import PART_IQ, board_config, board_power, step_qps
    from circuitqp.board.model import Board, board_template
    from circuitqp.devices.opamp import opamp_model
    cfg = board_config()
    bd = Board(cfg, seed=1)
    (h, A, b), _ = step_qps(cfg)
    bd.reset(bd.program(h, A, b))
    p = board_power(bd)
    n_nic = sum(1 for c in board_template(cfg).components if c.role == "negres")
    m = opamp_model(cfg.part)
    assert p["opamps"] == n_nic
    assert p["quiescent_w"] == pytest.approx(n_nic * PART_IQ[m.part][0] * (m.v_pos - m.v_neg), rel=1e-12)
    assert p["total_w"] >= p["quiescent_w"] + p["opamp_output_w"]
    assert np.isfinite(p["resistors_w"]) and p["resistors_w"] >= 0


@pytest.fixture(scope="module")
def mav_array():
    from circuitqp.control.qp_builder import mav_qp_example
    from circuitqp.synth import synthesize
    return synthesize(mav_qp_example())
