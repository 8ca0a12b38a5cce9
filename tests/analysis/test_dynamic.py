"""Realized-stage variation sources (op-amp GBW, offset, rails, crosstalk), the linear crosstalk model against the
native transient, and the per-sample stability / settling fields of a Monte Carlo sweep."""
import math

import numpy as np
import pytest

from circuitqp.analysis import errormodel as EM
from circuitqp.board import variations as V
from circuitqp.analysis.dynamic import DynamicConfig, DynamicConfigError, quiet, realize_sample, ripple
from circuitqp.analysis.montecarlo import evaluate_sample, run_sweep
from circuitqp.devices.opamp import PARTS, MacroBuilder, opamp_model
from circuitqp.errors import InputError
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.sim.mna import Circuit
from circuitqp.sim.transient import operating_point, transient

from analysis_common import one_row_netlist

MAV_DYN = [{"name": "resistor_tol", "tol_pct": 1.0},
           {"name": "nic_mismatch", "tol_pct": 0.1, "matched": True, "margin": -0.01},
           {"name": "opamp_gbw", "spread_pct": 20}, {"name": "opamp_offset"}, {"name": "opamp_rails"}]


def _follower(vin=0.3):
    nl = Netlist(title="follower")
    nl.add(Component("V", "VIN", ("inp", "0"), vin))
    MacroBuilder(nl, opamp_model("OPA2365")).opamp("u1", "inp", "out", "out")
    nl.add(Component("R", "RL", ("out", "0"), 10e3))
    nl.meta["realization"] = {"type": "opamp", "part": "OPA2365"}
    return nl


def _v(nl, net):
    ck = Circuit(nl)
    x = operating_point(ck)
    return x[ck.names.index(net)]


def test_offset_shifts_a_follower_by_its_drawn_value():
    nl = _follower()
    v0 = _v(nl, "out")
    a0 = PARTS["OPA2365"].a0
    for seed in range(3):
        out = V.apply_realized(V.copy_for_variation(nl), [V.OpAmpOffset(vos_v=1e-3)], np.random.default_rng(seed))
        vos = out["IOS_U1"].meta["vos_v"]
        assert abs(vos) <= 1e-3
        assert _v(out, "out") - v0 == pytest.approx(vos * a0 / (1 + a0), rel=1e-6, abs=1e-12)


def test_gbw_and_rail_spread_bounds(mav_problem):
    cfg = DynamicConfig()
    nom = realize_sample(mav_problem.netlist, cfg, [], np.random.default_rng(0))
    ps = V.opamps(nom)
    assert len(ps) >= 16
    gbw = PARTS[cfg.part].gbw                      # the default part (realize.REFERENCE)
    gm = MacroBuilder.GM
    out = V.apply_realized(V.copy_for_variation(nom), [V.OpAmpGBW(10.0), V.RailSpread(5.0)], np.random.default_rng(1))
    g = np.array([gm / (2 * math.pi * out[f"C{p.upper()}_Y"].value) for p in ps])
    assert np.all(np.abs(g / gbw - 1) <= 0.1 * (1 + 1e-12)) and g.std() > 0
    sw = PARTS[cfg.part].swing
    for c in nom.by_role("opamp_rail"):
        if c.name.endswith(("_OH", "_OL")):
            rail, new = c.value + (sw if c.name.endswith("_OH") else -sw), out[c.name].value
            new_rail = new + (sw if c.name.endswith("_OH") else -sw)
            assert abs(new_rail / rail - 1) <= 0.05 * (1 + 1e-12) and new != c.value
    assert [(c.name, c.value) for c in nom.components if c.kind == "C"] != \
           [(c.name, c.value) for c in out.components if c.kind == "C"]


def test_crosstalk_ripple_model_matches_transient():
    """Linear periodic-steady-state ripple vs the native transient after 40 aggressor periods (one-row array with
    an OPA2365 NIC, 1 pF from a 3.3 V, 200 kHz PWM into the variable net), away from the edges."""
    xt = V.Crosstalk(c_pair=0.0, c_aggressor=1e-12, amplitude=3.3, frequency=200e3, victims=["z0"],
                     adjacency=["z0"], edge=100e-9)
    r = realize_sample(one_row_netlist(), DynamicConfig(), [xt], np.random.default_rng(0))
    per = 1 / 200e3
    res = transient(r, per / 200, 40 * per)
    q, _ = quiet(r)
    x_dc = q.readout.apply({**{n: _v(q, n) for n in q.readout.nodes}})
    tt = res.time[res.time >= 39 * per - 1e-15]
    y = res.readout(r.readout)[0][res.time >= 39 * per - 1e-15] - x_dc[0]
    ph = np.array([0.1, 0.25, 0.4, 0.75, 0.9])
    k = [int(np.argmin(np.abs((tt - 39 * per) / per - p))) for p in ph]
    pred = ripple(r, ["VAGG0"], tt[k] - 39 * per)[0]
    assert np.ptp(y) > 1e-3                                     # a real ripple, far above the solver noise
    assert np.all(np.abs(pred - y[k]) <= 0.01 * np.ptp(y))


def test_dynamic_fields_computed_and_reproducible(mav_problem, tmp_path):
    dyn = {"samples": 2, "step": 0.1, "waves": 1}
    res = run_sweep(mav_problem, MAV_DYN, 3, str(tmp_path / "d.jsonl"), scheduler="inline", progress=False,
                    dynamic=dyn)
    r0, r1, r2 = res.records
    for r in (r0, r1):
        assert r["dynamic"] and r["stable"] is True and r["max_re_1_per_s"] < 0
        assert 0 < r["settling_time_s"] < 2e-3
        assert len(r["err_dyn"]) == mav_problem.x_ref.size and np.all(np.isfinite(r["err_dyn"]))
    assert "wave" in r0 and "wave" not in r1 and "dynamic" not in r2
    lat = EM.latency(res.records)
    st = np.array([r0["settling_time_s"], r1["settling_time_s"]])
    assert lat["evaluated"] == 2 and lat["median"] == pytest.approx(np.median(st)) and lat["max"] == st.max()
    assert EM.stable_fraction(res.records) == 1.0
    assert evaluate_sample(mav_problem, res.header["config"]["variations"], r1["seed"], 1,
                           dynamic=res.header["config"]["dynamic"]) == r1
    # the DC fields do not depend on the dynamic evaluation
    plain = evaluate_sample(mav_problem, MAV_DYN[:2], r0["seed"], 0)
    assert plain["x"] == r0["x"]


@pytest.mark.parametrize("spec, exc, words", [
    ({"name": "opamp_gain"}, V.UnknownVariationError, "unknown variation 'opamp_gain'"),
    ({"name": "opamp_gbw", "spread_pct": -5}, V.ToleranceError, "-5"),
    ({"name": "opamp_offset", "vos_v": -1e-4}, V.NegativeValueError, "vos_v = -0.0001"),
    ({"name": "opamp_rails", "tol_pct": -1}, V.ToleranceError, "-1"),
    ({"name": "crosstalk", "c_pair": -1e-12}, V.NegativeValueError, "c_pair = -1e-12"),
    ({"name": "crosstalk", "c_aggressor": -2e-12}, V.NegativeValueError, "c_aggressor"),
    ({"name": "crosstalk", "frequency": 0}, V.NegativeValueError, "frequency"),
    ({"name": "crosstalk", "amplitude": -3.3}, V.NegativeValueError, "amplitude"),
    ({"name": "crosstalk", "sample_phase": 1.5}, V.VariationError, "sample_phase"),
    ({"name": "crosstalk", "victims": ["znope"]}, V.VariationError, "znope"),
    ({"name": "opamp_gbw", "gbw": 1}, V.VariationError, "gbw"),
])
def test_bad_realized_input_before_work(mav_problem, tmp_path, spec, exc, words):
    out = tmp_path / "bad.jsonl"
    with pytest.raises(exc) as ei:
        run_sweep(mav_problem, [spec], 4, str(out), scheduler="inline", progress=False, dynamic={"samples": 1})
    assert isinstance(ei.value, InputError) and words in str(ei.value)
    assert not out.exists()


def test_realized_source_needs_dynamic_and_bad_config(mav_problem, tmp_path):
    out = tmp_path / "x.jsonl"
    with pytest.raises(V.VariationError, match="enable the dynamic evaluation"):
        run_sweep(mav_problem, [{"name": "opamp_offset"}], 4, str(out), scheduler="inline", progress=False)
    for bad, words in (({"samples": -1}, "samples -1"), ({"part": "LM358"}, "LM358"), ({"step": 2}, "step 2"),
                       ({"settle_bits": 0}, "settle_bits 0"), ({"stop": -1}, "stop -1"), ({"speed": 1}, "speed")):
        with pytest.raises(DynamicConfigError, match=words):
            run_sweep(mav_problem, [{"name": "opamp_offset"}], 4, str(out), scheduler="inline", progress=False,
                      dynamic=bad)
    assert not out.exists()


def test_defaults_are_the_reference_design_and_round_trip(mav_problem):
    """DynamicConfig() realizes ``realize.REFERENCE``: its part, a C_Z across every NIC's set resistor (auto
    compensation) and its "auto" margins; an AutoComp survives the JSON round trip; a capacitance across R2 (the
    previous design) gives no per-NIC C_Z."""
    from circuitqp.realize import PREVIOUS_REFERENCE, REFERENCE, AutoComp
    cfg = DynamicConfig().check()
    assert (cfg.part, cfg.nic_comp, cfg.nic_margin) == (REFERENCE["part"], REFERENCE["nic_comp"],
                                                        REFERENCE["nic_margin"])
    r = realize_sample(mav_problem.netlist, cfg, [], np.random.default_rng(0))
    meta = r.meta["realization"]
    nics = {c.meta["row"] for c in mav_problem.netlist.components if c.kind == "G" and c.value < 0}
    assert meta["part"] == REFERENCE["part"] and set(meta["nic_comp_z"]) == nics
    assert all(v > 0 for v in meta["nic_comp_z"].values())
    ac = DynamicConfig(nic_comp=AutoComp(excess=0.5)).check()
    back = DynamicConfig.from_json(ac.to_json())
    assert back.nic_comp == AutoComp(excess=0.5)
    old = DynamicConfig(part=PREVIOUS_REFERENCE["part"], nic_comp=PREVIOUS_REFERENCE["nic_comp"], nic_margin=0.0)
    r_old = realize_sample(mav_problem.netlist, old.check(), [], np.random.default_rng(0))
    assert not r_old.meta["realization"].get("nic_comp_z") and r_old.meta["realization"]["part"] == "OPA2365"


@pytest.mark.parametrize("bad, words", [
    ({"nic_comp": "fast"}, "nic_comp 'fast'"), ({"nic_comp": -1e-9}, "nic_comp = -1e-09"),
    ({"nic_comp": "auto", "nic_port": "scs"}, "'ocs'"), ({"nic_comp": {"speed": 1}}, "AutoComp"),
    ({"nic_comp_excess": -2.0}, "nic_comp_excess"), ({"nic_margin": "some"}, "nic_margin 'some'"),
    ({"nic_margin": 1.5}, "nic_margin = 1.5"), ({"nic_min_headroom": 1.0}, "nic_min_headroom")])
def test_bad_nic_design_names_the_field(bad, words):
    with pytest.raises(DynamicConfigError, match=words):
        DynamicConfig.from_json(bad)
