"""E-series tables, value snapping, the BOM CSV and the QP error caused by real part values."""
from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from circuitqp.errors import InputError, NetlistError, RangeError
from circuitqp.board import bom, eseries, kicad
from circuitqp.board.footprints import (DIGIPOT_RAB, DIGIPOT_RW, DIGIPOT_STEPS, FootprintError,
                                          MissingFootprintError)
from circuitqp.netlist.ir import GROUND, Component, Netlist
from circuitqp.sim.dc import solve_dc

try:
    from test_kicad import array_netlist, parse_net, synth_netlist
except ImportError:  # tests collected as a package
    from tests.test_kicad import array_netlist, parse_net, synth_netlist


# ------------------------------------------------------------------------------------------------ E-series
@pytest.mark.parametrize("name,count", [("E3", 3), ("E6", 6), ("E12", 12), ("E24", 24), ("E48", 48), ("E96", 96),
                                        ("E192", 192)])
def test_series_counts_per_decade(name, count):
    vals = eseries.series_values(name)
    assert len(vals) == len(set(vals)) == count
    assert vals[0] == 1.0 and all(1.0 <= v < 10.0 for v in vals) and list(vals) == sorted(vals)
    # three full decades in [10, 10k): 3 * count values
    assert len([v for v in eseries.decade_values(name, 10.0, 9999.0)]) == 3 * count


def test_series_known_values_and_irregularities():
    e24, e96, e192 = (eseries.series_values(s) for s in ("E24", "E96", "E192"))
    for v in (2.7, 3.0, 3.3, 3.6, 3.9, 4.3, 4.7, 5.1, 5.6, 6.2, 6.8, 8.2, 9.1):
        assert v in e24
    # the published E24 differs from round(10**(i/24), 1) exactly at these members
    formula = [round(10 ** (i / 24), 1) for i in range(24)]
    assert {t for t, f in zip(e24, formula) if abs(t - f) > 1e-9} == {2.7, 3.0, 3.3, 3.6, 3.9, 4.3, 4.7, 8.2}
    # E192: only 9.20 departs from the 3-digit formula; E96 is every second E192 member
    f192 = [round(10 ** (i / 192), 2) for i in range(192)]
    assert [(t, f) for t, f in zip(e192, f192) if abs(t - f) > 1e-9] == [(9.2, 9.19)]
    assert list(e96) == list(e192[::2])
    assert 9.2 in e192 and 9.19 not in e192 and 9.09 in e96 and 4.99 in e96 and 1.02 in e96
    assert eseries.series_values("e12") == tuple(e24[::2])


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(min_value=1.0, max_value=10e6), st.sampled_from(["E24", "E96", "E192"]))
def test_snap_is_the_nearest_member_within_the_worst_case(value, series):
    got = eseries.snap(value, series)
    members = eseries.decade_values(series)
    assert got in members
    best = min(members, key=lambda m: abs(math.log(m / value)))
    assert abs(math.log(got / value)) <= abs(math.log(best / value)) + 1e-12
    assert abs(got - value) / value <= eseries.worst_case_error(series) + 1e-12


def test_worst_case_error_is_the_widest_gap():
    # E24's widest ratio gap is 1.3 -> 1.5 (15.4 %); at its log midpoint sqrt(1.3*1.5) the error is 7.4 %
    mid = math.sqrt(1.3 * 1.5)
    assert eseries.worst_case_error("E24") == pytest.approx((1.5 - mid) / mid, rel=1e-12)
    assert eseries.snap(mid * 1e3 * (1 - 1e-9), "E24") == 1300.0
    assert eseries.snap(mid * 1e3 * (1 + 1e-9), "E24") == 1500.0
    assert eseries.worst_case_error("E192") < eseries.worst_case_error("E96") < eseries.worst_case_error("E24")


def test_format_si():
    assert [eseries.format_si(v) for v in (10200.0, 4990.0, 1e6, 499.0, 1.0, 2.2e-7)] == \
        ["10.2k", "4.99k", "1M", "499", "1", "220n"]
    assert eseries.format_si(999.9e3) == "1M"


# ------------------------------------------------------------------------------------------------ bad input
def test_unknown_series_is_named():
    with pytest.raises(eseries.UnknownSeriesError, match=r"'E25'.*E24") as ei:
        bom.choose_parts(array_netlist(), "E25")
    assert isinstance(ei.value, InputError)


def test_value_no_series_can_approximate():
    with pytest.raises(eseries.SnapError, match="resistor R1: 0.001 has no E24 value"):
        eseries.snap(1e-3, "E24", what="resistor R1")
    with pytest.raises(eseries.SnapError, match="1e.09"):
        eseries.snap(1e9, "E192")
    # within range, but the stated tolerance is tighter than E24 can reach (2.55k lies between 2.4k and 2.7k)
    with pytest.raises(eseries.SnapError, match="within 0.01 relative error"):
        eseries.snap(2550.0, "E24", max_rel_error=0.01)
    assert eseries.snap(2550.0, "E96", max_rel_error=0.01) == 2550.0
    nl = array_netlist()
    nl.add(Component("R", "RHUGE", ("z1", GROUND), 50e6, role="ground"))
    with pytest.raises(eseries.SnapError, match="resistor RHUGE"):
        bom.choose_parts(nl, "E96")
    # a digipot row resistor above the largest MCP4251 (100k + wiper)
    nl = array_netlist()
    nl["RS2_z1"].value = 200e3
    with pytest.raises(eseries.SnapError, match="RS2_z1.*largest digipot"):
        bom.choose_parts(nl)
    assert issubclass(eseries.SnapError, RangeError) and issubclass(eseries.SnapError, InputError)


def test_missing_or_malformed_footprint_mapping():
    with pytest.raises(MissingFootprintError, match="component GN0 .*part class 'opamp'"):
        kicad.build_board(array_netlist(), footprints={"opamp": None})
    with pytest.raises(MissingFootprintError, match="RG_z1.*role ground"):
        kicad.build_board(array_netlist(), footprints={"role:ground": None})
    with pytest.raises(FootprintError, match="'R_0603' is not a KiCad footprint"):
        kicad.build_board(array_netlist(), footprints={"resistor": "R_0603"})
    nl = array_netlist()
    nl.add(Component("E", "E1", ("z1", GROUND, "z2", GROUND), 2.0))
    with pytest.raises(MissingFootprintError, match="E1 .*kind E"):
        kicad.build_board(nl)
    assert issubclass(MissingFootprintError, NetlistError) and issubclass(FootprintError, InputError)
    # overrides by class / role / name are honoured
    b = kicad.build_board(array_netlist(), footprints={"role:cancel": "Resistor_SMD:R_1206_3216Metric",
                                                       "name:RG_z1": "Resistor_SMD:R_0805_2012Metric"})
    fps = {p.key: p.footprint for p in b.parts}
    assert fps["RC_z1"] == fps["RC_zn2"] == "Resistor_SMD:R_1206_3216Metric"
    assert fps["RG_z1"] == "Resistor_SMD:R_0805_2012Metric" and fps["RG_z2"] == "Resistor_SMD:R_0603_1608Metric"


def test_source_outside_dac_range():
    nl = array_netlist()
    nl["VLIN"].value = 3.0
    with pytest.raises(eseries.SnapError, match="source VLIN: 3 V is outside the DAC range"):
        bom.choose_parts(nl)


# ------------------------------------------------------------------------------------------------ realizations
def test_realized_values():
    nl = array_netlist()
    real = bom.choose_parts(nl, "E96")
    e96 = set(eseries.decade_values("E96"))
    for c in nl.by_kind("R"):
        r = real[c.name]
        if c.meta.get("digipot"):
            rab, code = r.extra["rab"], r.extra["code"]
            assert rab in DIGIPOT_RAB and 0 <= code <= DIGIPOT_STEPS
            assert r.value == pytest.approx(rab * code / DIGIPOT_STEPS + DIGIPOT_RW, rel=1e-15)
            assert abs(r.value - c.value) <= 0.5 * rab / DIGIPOT_STEPS + 1e-9
        else:
            assert r.value in e96
    for c in nl.by_kind("V"):
        r = real[c.name]
        lsb = bom.DEFAULT_VREF / 4096
        assert abs(r.value - c.value) <= lsb / 2 + 1e-15
        assert (r.value + bom.DEFAULT_VREF / 2) / lsb == pytest.approx(r.extra["code"], abs=1e-9)
    # NIC: matched to the realized resistors at its centre, never below them (centre net conductance >= 0)
    for c in nl.by_role("negres"):
        r = real[c.name]
        centre = {"GN0": "c0", "GN1": "c1", "GN2": "c2"}[c.name]
        g_r = sum(1 / real[x.name].value for x in nl.by_kind("R") if centre in x.nodes)
        net = g_r + r.value
        assert net >= -1e-15
        assert r.extra["ratio"] == (1.0 if r.extra.get("digipot") else 0.1)
        if not r.extra.get("digipot"):
            assert all(p in e96 for p in r.extra["parts"])
            assert net / g_r < 2.5e-3   # two series E96 resistors: a fraction of one E96 step


def test_nic_single_resistor_option_is_coarser():
    nl = synth_netlist()
    pair = bom.choose_parts(nl, "E96", nic="pair")
    single = bom.choose_parts(nl, "E96", nic="single")
    for c in nl.by_role("negres"):
        assert len(single[c.name].extra["parts"]) == 1
        assert single[c.name].extra["rset"] >= single[c.name].extra["target"] * 0.1 * (1 - 1e-12)
    worst = {k: max(abs(r.extra["rset"] - 0.1 * r.extra["target"]) / (0.1 * r.extra["target"])
                    for r in real.values() if r.part == "nic") for k, real in (("pair", pair), ("single", single))}
    assert worst["pair"] < worst["single"]
    with pytest.raises(InputError, match="nic='triple'"):
        bom.choose_parts(nl, nic="triple")
    with pytest.raises(InputError, match="nic_ratio=0.123"):
        bom.choose_parts(nl, nic_ratio=0.123)


# ------------------------------------------------------------------------------------------------ BOM CSV
def test_bom_csv_columns_and_quantities():
    board = kicad.build_board(array_netlist(), "E96")
    rows = list(csv.DictReader(io.StringIO(bom.bom_csv(board))))
    assert tuple(rows[0]) == bom.BOM_COLUMNS
    refs = [r for row in rows for r in row["Reference"].split()]
    assert sorted(refs) == sorted(p.ref for p in board.parts)
    assert sum(int(row["Quantity"]) for row in rows) == len(board.parts)
    for row in rows:
        assert int(row["Quantity"]) == len(row["Reference"].split())
        parts = [board.part(r) for r in row["Reference"].split()]
        assert {(p.value, p.footprint, p.kind) for p in parts} == {(row["Value"], row["Footprint"], row["Kind"])}
    kinds = {row["Kind"] for row in rows}
    assert kinds == {"resistor", "capacitor", "opamp", "diode", "digipot", "dac", "connector"}
    res = [row for row in rows if row["Kind"] == "resistor" and row["Tolerance"] == "1%"]
    assert res and all(row["Value"] for row in res)


# ------------------------------------------------------------------------------------------------ QP error
def _snapped_from_kicad_file(nl: Netlist, text: str) -> Netlist:
    """Rebuild the snapped circuit from the values the KiCad file states (IR / IR_values fields)."""
    values = {}
    for c in parse_net(text)["comps"].values():
        names = [n for n in c["fields"].get("IR", "").split(",") if n]
        vals = [v for v in c["fields"].get("IR_values", "").split(",") if v]
        for n, v in zip(names, vals):
            values[n] = float(v)
    comps = []
    for c in nl.components:
        kw = {"value": values[c.name]} if c.name in values else {}
        comps.append(Component(c.kind, c.name, c.nodes, kw.get("value", c.value), c.model, c.wave, c.role,
                               dict(c.meta)))
    assert set(values) == {c.name for c in nl.components if c.kind != "D"}
    return Netlist(nl.title, comps, dict(nl.models), readout=nl.readout)


@pytest.mark.parametrize("make,series", [(array_netlist, "E96"), (synth_netlist, "E24"), (synth_netlist, "E192")])
def test_snapped_design_reproduces_the_stated_error(tmp_path, make, series):
    nl = make()
    net = tmp_path / "b.net"
    summ = kicad.export(nl, str(net), series)
    err = summ["qp_error"]
    assert err["status"] == "ok"
    snapped = _snapped_from_kicad_file(nl, net.read_text())
    x0 = solve_dc(nl).readout(nl)
    x1 = solve_dc(snapped).readout(snapped)
    assert np.allclose(x0, err["x_ideal"], rtol=0, atol=1e-12)
    assert np.allclose(x1, err["x_snapped"], rtol=0, atol=1e-12)
    assert np.max(np.abs(x1 - x0)) == pytest.approx(err["max_abs"], rel=1e-9, abs=1e-15)
    assert err["max_rel"] == pytest.approx(err["max_abs"] / np.max(np.abs(x0)), rel=1e-12)
    assert 0 < err["max_abs"] and err["max_rel"] < 0.05


def test_snapped_error_matches_ngspice(tmp_path):
    from circuitqp.sim.ngspice import run_op
    nl = array_netlist()
    summ = kicad.export(nl, str(tmp_path / "b.net"), "E96")
    snapped = bom.snapped_netlist(nl, kicad.build_board(nl, "E96").realizations)
    x0 = nl.readout.apply(run_op(nl))
    x1 = snapped.readout.apply(run_op(snapped))
    # ngspice's near-ideal diodes (N = 1e-5) differ from the ideal ones by microvolts
    assert np.max(np.abs(x1 - x0)) == pytest.approx(summ["qp_error"]["max_abs"], rel=1e-3, abs=1e-6)


def test_summary_counts_and_maps():
    nl = array_netlist()
    board = kicad.build_board(nl, "E96")
    s = bom.summary(nl, board, solve=False)
    assert "qp_error" not in s
    assert s["parts"] == len(board.parts) == sum(s["by_kind"].values())
    assert s["dac"]["channels"] == len(nl.by_kind("V")) and s["dac"]["ics"] == 1
    assert s["adc"]["map"]["z1"].startswith("J")
    assert s["digipots"]["channels"] == 3 and s["digipots"]["ics"] == 2
    assert s["resistors"]["max_rel_snap_error"] <= eseries.worst_case_error("E96") + 1e-12
