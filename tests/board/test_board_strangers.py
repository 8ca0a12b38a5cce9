"""The board path on problems unlike the MAV arrays (seeded ``random_qp`` / ``mpc_qp``: one variable, equality
rows, bound-only, an MPC), checked as a board designer checks a netlist before layout: the KiCad file is a
well-formed s-expression, every footprint comes from KiCad's standard libraries (the project's table), every
net joins >= 2 pins, no input/power/passive pin floats, references are unique, resistor values belong to the
stated E-series, power pins sit on the rails; the BOM is valid CSV whose quantities sum to the parts, states
the resistors' and capacitors' tolerances and has no cell a spreadsheet would evaluate; the QP error the real
values cause is certified against the QP; the board deck runs in stock ``ngspice -b`` and agrees with the
native engine."""
import csv
import io
import re
import subprocess

import numpy as np
import pytest
import sexpdata
from hypothesis import given, settings, strategies as st

from circuitqp.board import bom, eseries
from circuitqp.board.bom import FORMULA_LEAD, csv_cell
from circuitqp.board.deck import board_deck, board_netlist
from circuitqp.board.footprints import (DEFAULT_FOOTPRINTS, FootprintError, PARTS, _symbol_template,
                                        expand_footprint, merged_footprints)
from circuitqp.board.kicad import BoardWindowError, SnappedCircuitError, build_board, export, write_kicad
from circuitqp.errors import InputError, NetlistError
from circuitqp.names import safe_path
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.reference import solve_reference
from circuitqp.sim.dc import solve_dc
from circuitqp.sim.mna import Circuit
from circuitqp.sim.op import operating_point
from circuitqp.synth import ArrayConfig, synthesize
from circuitqp.testing import mpc_qp, random_qp
from kicad_sexp import _kids, _one, _sym

BOARD_ARRAY = ArrayConfig(v_rail=bom.board_rail())      # as `circuitqp kicad` synthesizes a problem file
# KiCad pin electrical types as SKiDL numbers them (skidl.pin.pin_types)
INPUT, OUTPUT, BIDIR, PASSIVE, POWER_IN = 1, 2, 3, 5, 7
RAILS = {"V+": "+5V", "VDD": "+5V", "AVDD": "+5V", "VREFIN": "+5V", "V-": "GND", "VSS": "GND", "GND": "GND"}
STRANGERS = {   # name -> QP (seeded); sizes and row kinds unlike the MAV arrays
    "one_variable": lambda: random_qp(np.random.default_rng(11), 1, 0, 0),
    "equality_and_rows": lambda: random_qp(np.random.default_rng(1), 2, 2, 1),
    "bound_only": lambda: random_qp(np.random.default_rng(5), 5, 0, 0),
    "ten_variables": lambda: random_qp(np.random.default_rng(3), 10, 5, 2),
    "mpc_12": lambda: mpc_qp(2, 1, 4, seed=0),
}


def parse_kicad(text: str) -> dict:
    """Components {ref: {value, footprint, lib, part, fields}} and nets {name: [(ref, pin)]} of a KiCad .net."""
    tree = sexpdata.loads(text)
    assert _sym(tree[0]) == "export"
    comps = {}
    for c in _kids(_one(tree, "components"), "comp"):
        ref = _one(c, "ref")[1]
        assert ref not in comps, f"duplicate reference {ref}"
        src = _one(c, "libsource")
        fields = {_one(f, "name")[1]: f[2] for f in _kids(_one(c, "fields"), "field") if len(f) > 2}
        comps[ref] = {"value": _one(c, "value")[1], "footprint": _one(c, "footprint")[1],
                      "lib": _one(src, "lib")[1], "part": _one(src, "part")[1], "fields": fields}
    nets = {}
    for n in _kids(_one(tree, "nets"), "net"):
        name = _one(n, "name")[1]
        assert name not in nets, f"duplicate net {name}"
        nets[name] = [(_one(nd, "ref")[1], _one(nd, "pin")[1]) for nd in _kids(n, "node")]
    return {"components": comps, "nets": nets, "source": _one(_one(tree, "design"), "source")[1]}


def _value_ohm(v: str) -> float:
    m = re.fullmatch(r"([0-9.]+)([kM]?)", v)
    assert m, f"resistor value {v!r} is not a plain number with an SI prefix"
    return float(m.group(1)) * {"": 1.0, "k": 1e3, "M": 1e6}[m.group(2)]


def _pin_table(lib: str, part: str) -> dict:
    """pin number -> (name, KiCad electrical type) of the KiCad symbol, from SKiDL's bundled library (not from
    the exporter's own pin map)."""
    return {str(p.num): (p.name, int(p.func)) for p in _symbol_template(lib, part).pins}


def check_board(text: str, bom_text: str, series: str) -> dict:
    """Every designer's check of the module docstring; returns the parsed netlist."""
    k = parse_kicad(text)
    comps, nets = k["components"], k["nets"]
    std_libs = {fp.split(":")[0] for fp in DEFAULT_FOOTPRINTS.values()}
    table = {(s.lib, s.symbol): DEFAULT_FOOTPRINTS[cls] for cls, s in PARTS.items()}
    for ref, c in comps.items():
        lib = c["footprint"].split(":")[0]
        assert lib in std_libs, f"{ref}: footprint library {lib} is not one of KiCad's standard ones"
        if c["lib"] == "Connector_Generic":
            n = int(c["part"].split("x")[1])
            assert c["footprint"] == expand_footprint(DEFAULT_FOOTPRINTS["connector"], n)
        else:
            want = table.get((c["lib"], c["part"]))
            # R and C share a symbol between two classes (bulk capacitor, chip resistor): either table entry
            alts = {DEFAULT_FOOTPRINTS[cls] for cls, s in PARTS.items() if (s.lib, s.symbol) == (c["lib"], c["part"])}
            assert want is not None and c["footprint"] in alts, f"{ref}: {c['footprint']} not in the table"
    on = {}
    for name, pins in nets.items():
        assert len(pins) >= 2, f"net {name} connects {len(pins)} pin(s)"
        for ref, pin in pins:
            assert ref in comps, f"net {name} names unknown part {ref}"
            assert (ref, pin) not in on, f"{ref}.{pin} on two nets"
            on[(ref, pin)] = name
    allowed_values = eseries.decade_values(series, 1.0, 10e6)
    for ref, c in comps.items():
        pins = _pin_table(c["lib"], c["part"])
        for num, (pname, ptype) in pins.items():
            net = on.get((ref, num))
            if pname in RAILS and ptype == POWER_IN:
                assert net == RAILS[pname], f"{ref} power pin {pname} on {net}, expected {RAILS[pname]}"
            if net is None:
                open_strap = pname == "ADDR0" and "ADDR0 open" in c["fields"].get("Function", "")
                assert ptype == OUTPUT or open_strap, f"{ref} pin {num} ({pname}, type {ptype}) is floating"
        if c["lib"] == "Device" and c["part"] == "R":
            v = _value_ohm(c["value"])
            assert any(abs(v - a) <= 1e-9 * a for a in allowed_values), f"{ref} = {c['value']} is not {series}"
    rows = list(csv.DictReader(io.StringIO(bom_text)))
    assert rows and set(rows[0]) == set(bom.BOM_COLUMNS)
    refs = [r for row in rows for r in row["Reference"].split()]
    assert sorted(refs) == sorted(comps) and sum(int(r["Quantity"]) for r in rows) == len(comps)
    for row in rows:
        assert len(row["Reference"].split()) == int(row["Quantity"])
        assert not any(v.startswith(FORMULA_LEAD) for v in row.values())
        if row["Kind"] in ("resistor", "capacitor"):
            assert re.fullmatch(r"[0-9.]+%", row["Tolerance"]), row
    return k


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    """name -> (design, summary, net text, BOM text) of every stranger exported in E96 (module scope: SKiDL)."""
    d = tmp_path_factory.mktemp("strangers")
    out = {}
    for name, make in STRANGERS.items():
        design = synthesize(make(), config=BOARD_ARRAY)
        net, csvf = d / f"{name}.net", d / f"{name}.csv"
        summ = export(design.netlist, str(net), series="E96", bom_path=str(csvf), design=design)
        out[name] = (design, summ, net.read_text(), csvf.read_text())
    return out


@pytest.mark.parametrize("name", list(STRANGERS))
def test_stranger_board_passes_the_designers_checks(boards, name):
    design, summ, text, bom_text = boards[name]
    k = check_board(text, bom_text, "E96")
    assert len(k["components"]) == summ["parts"]
    adc = [c for c in k["components"].values() if c["fields"].get("Function", "").startswith("ADC")]
    nodes = {n for n in design.netlist.readout.nodes if n != "0"}
    assert len(adc) >= 1 and nodes <= set(k["nets"])             # every readout node reaches the ADC header


@pytest.mark.parametrize("name", list(STRANGERS))
def test_stranger_qp_error_is_certified_against_the_qp(boards, name):
    """The printed error is recomputed here from the snapped netlist and the reference solver; the ideal
    circuit's own answer passes its certificate."""
    design, summ, _, _ = boards[name]
    e = summ["qp_error"]
    assert e["status"] == "ok" and e["certified"] and e["ideal_certificate"]["ok"]
    board = build_board(design.netlist, series="E96")
    x1 = np.asarray(design.netlist.readout.apply(solve_dc(bom.snapped_netlist(design.netlist,
                                                                               board.realizations)).voltages))
    ref = solve_reference(design.qp).x
    assert e["vs_reference"]["max_abs"] == pytest.approx(float(np.max(np.abs(x1 - ref))), rel=1e-6, abs=1e-9)
    assert e["reference"]["x"] == pytest.approx(list(ref), rel=1e-9, abs=1e-12)
    assert set(e["by_source"]) == set(bom.SOURCE_GROUPS)
    assert summ["window"]["ok"]


def test_regenerating_a_stranger_is_byte_identical(boards):
    design, _, text, _ = boards["equality_and_rows"]
    again = synthesize(STRANGERS["equality_and_rows"](), config=BOARD_ARRAY)
    assert write_kicad(build_board(again.netlist, series="E96")) == text


@pytest.mark.parametrize("series", ["E24", "E96", "E192"])
def test_board_infrastructure_values_are_in_the_stated_series(series):
    """Regression: the I2C pull-ups were 4.7k on an E96 board (E96 has 4.75k)."""
    design = synthesize(STRANGERS["equality_and_rows"]())
    b = build_board(design.netlist, series=series)
    vals = eseries.decade_values(series, 1.0, 10e6)
    for p in b.parts:
        if p.spec.cls == "resistor":
            v = _value_ohm(p.value)
            assert any(abs(v - a) <= 1e-9 * a for a in vals), (p.key, p.value)


def test_nic_ratio_must_give_a_feedback_resistor_of_the_series():
    nl = synthesize(STRANGERS["one_variable"]()).netlist
    with pytest.raises(InputError, match="E96"):
        build_board(nl, series="E96", nic_ratio=0.47)             # 4.7k is not E96
    b = build_board(nl, series="E24", nic_ratio=0.47)
    rf1 = [p for p in b.parts if p.key.endswith("/RF1")]
    assert rf1 and all(p.value == "4.7k" for p in rf1)


def test_readout_of_another_circuit_is_named():
    nl = synthesize(STRANGERS["one_variable"]()).netlist.copy()
    nl.readout.nodes = ["nope"] + list(nl.readout.nodes[1:])
    with pytest.raises(NetlistError, match="'nope'"):
        build_board(nl)


@pytest.mark.parametrize("fps, needle", [
    ({"resistr": "Resistor_SMD:R_0603_1608Metric"}, "unknown part class"),
    ({"resistor": "Lib:{n"}, "placeholder"),
    ({"connector": "Lib:X{n.__class__}"}, "placeholder"),
    ({"resistor": "+Lib:X"}, "Library:Footprint"),
    ({"resistor": "=cmd:X"}, "Library:Footprint"),
    ({"name:RNOPE": "Resistor_SMD:R_0805_2012Metric"}, "no component named"),
    ({"role:nope": "Resistor_SMD:R_0805_2012Metric"}, "no component with role"),
])
def test_footprint_overrides_that_cannot_be_right_are_refused(fps, needle):
    nl = synthesize(STRANGERS["one_variable"]()).netlist
    with pytest.raises(FootprintError, match=needle):
        build_board(nl, footprints=fps)


def test_connector_placeholder_and_name_override_apply():
    nl = synthesize(STRANGERS["one_variable"]()).netlist
    r = next(c for c in nl.components if c.kind == "R")
    b = build_board(nl, footprints={"connector": "Connector_PinHeader_2.54mm:PinHeader_1x{n}_P2.54mm_Vertical",
                                    f"name:{r.name}": "Resistor_SMD:R_0805_2012Metric"})
    conns = [p for p in b.parts if p.spec.cls == "connector"]
    assert all(p.footprint.endswith(f"1x{len(p.pins)}_P2.54mm_Vertical") for p in conns)
    assert [p.footprint for p in b.parts if p.key == r.name] == ["Resistor_SMD:R_0805_2012Metric"]


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.text())
def test_csv_cell_law(s):
    """No BOM cell starts with a formula character or holds a control character, every cell reads back through
    a CSV reader as written, and text without either is kept as it is (after the leading quote)."""
    c = csv_cell(s)
    assert not c.startswith(FORMULA_LEAD) and not re.search(r"[\x00-\x1f\x7f]", c)
    assert next(csv.reader(io.StringIO(_csv_line(c)))) == [c]
    if not re.search(r"[\x00-\x1f\x7f]", s):
        assert (c[1:] if s.startswith(FORMULA_LEAD) else c) == s


def _csv_line(cell: str) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([cell])
    return buf.getvalue()


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.text())
def test_footprint_text_is_never_a_format_string(s):
    """Any footprint override either expands only {n} or is refused by name; nothing else is evaluated."""
    try:
        merged_footprints({"connector": s})
    except FootprintError:
        return
    fp = expand_footprint(s, 7)
    assert "{" not in fp and "}" not in fp
    assert re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.+\-]*:[A-Za-z0-9_][A-Za-z0-9_.+\-,]*", fp)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.text())
def test_safe_path_law(s):
    p = safe_path(s)
    assert p and re.fullmatch(r"[A-Za-z0-9_./+\-]+", p)
    if re.fullmatch(r"[A-Za-z0-9_./+\-]{1,200}", s):
        assert p == s                                     # an ordinary path is quoted as it is


def test_bom_of_a_part_with_a_formula_like_value_is_neutralised():
    """A footprint library or value that starts with '-' (legal in KiCad names) reaches the CSV quoted."""
    nl = synthesize(STRANGERS["one_variable"]()).netlist
    b = build_board(nl)
    b.parts[0].value = "-1+2"
    b.parts[0].mpn = "@SUM(A1)"
    rows = list(csv.DictReader(io.StringIO(bom.bom_csv(b))))
    cells = [v for r in rows for v in r.values()]
    assert "'-1+2" in cells and "'@SUM(A1)" in cells
    assert not any(v.startswith(FORMULA_LEAD) for v in cells)


def test_coarse_series_without_dc_point_writes_nothing(tmp_path):
    """E6 values leave this array (seed 2) without a DC operating point: exit-4 error, no file."""
    design = synthesize(random_qp(np.random.default_rng(2), 2, 2, 1), config=BOARD_ARRAY)
    with pytest.raises(SnappedCircuitError, match="without a DC operating point"):
        export(design.netlist, str(tmp_path / "b.net"), series="E6", bom_path=str(tmp_path / "b.csv"),
               design=design)
    assert list(tmp_path.iterdir()) == []


def test_board_outside_the_window_writes_nothing(tmp_path):
    """The 12-variable MPC synthesized for synth's +-2.5 V rails (not the board's, :func:`bom.board_rail`): NIC
    op-amp outputs of conducting rows beyond the supply at the snapped operating point, so the computed QP error
    is not what the board would give: BoardWindowError, no file. With the board's rail it exports (fixture)."""
    design = synthesize(STRANGERS["mpc_12"]())
    with pytest.raises(BoardWindowError, match="analog window"):
        export(design.netlist, str(tmp_path / "b.net"), series="E96", design=design)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------ board deck in ngspice -b
def _ngspice_op(path) -> dict:
    p = subprocess.run(["ngspice", "-b", str(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-500:]
    out, sec = {}, False
    for ln in p.stdout.splitlines():
        t = ln.split()
        if t[:2] == ["Node", "Voltage"]:
            sec = True
        elif sec and t[:1] == ["Source"]:
            break
        elif sec and len(t) == 2 and not t[0].startswith("-"):
            out[t[0].lower()] = float(t[1])
    assert out, "no node voltages in ngspice's output"
    return out


@pytest.mark.parametrize("make", [lambda: random_qp(np.random.default_rng(1), 2, 2, 1),
                                  lambda: mpc_qp(4, 2, 5, seed=0)], ids=["n2_equality", "mpc30"])
def test_board_deck_in_stock_ngspice_agrees_with_native_and_certifies(tmp_path, make):
    """Stock ``ngspice -b`` on the written board deck (op-amp macro-models, .op) against the native operating
    point of the same deck read back; the ngspice answer passes the op-amp realization's certificate. On the
    30-variable MPC, ngspice's default GMIN moved the point by 14 mV and failed the certificate; the deck now
    sets ``gmin``."""
    design = synthesize(make())
    text = board_deck(board_netlist(design.netlist), design.netlist)
    path = tmp_path / "board.cir"
    path.write_text(text)
    ng = _ngspice_op(path)
    ckt = Circuit(read_spice(str(path)))
    x = operating_point(ckt)
    nat = {n: float(x[i]) for i, n in enumerate(ckt.names) if n in ng}
    assert len(nat) >= len(design.netlist.nodes())
    worst = max(abs(ng[n] - v) for n, v in nat.items())
    assert worst <= 1e-4
    ref = solve_reference(design.qp).x
    ans = design.answer({**ng, "0": 0.0}, reference_x=ref, engine="transient-opamp")
    assert ans.certificate.ok, ans.certificate.message()


def test_an_unused_digipot_channel_is_tied_not_floating(tmp_path):
    """Digipot rows (three star resistors flagged, plus their NIC set resistors, grouped by R_AB): an MCP4251
    with one channel in use left the other's P1A/P1W/P1B floating; they are now tied to VMID. The designer's
    checks pass on the whole board."""
    design = synthesize(STRANGERS["ten_variables"](), config=BOARD_ARRAY)
    nl = design.netlist.copy()
    stars = [c for c in nl.components if c.role == "star" and c.value < 100e3][:3]
    assert len(stars) == 3
    for c in stars:
        c.meta = {**(c.meta or {}), "digipot": True}
    b = build_board(nl, series="E96")
    k = check_board(write_kicad(b), bom.bom_csv(b), "E96")
    used = {}
    for ref, chan, _, _ in b.digipot_channels.values():      # the row's NIC set resistor is a channel too
        used.setdefault(ref, set()).add(chan)
    half = [ref for ref, ch in used.items() if ch == {"P0"}]
    assert half                                               # at least one IC with one channel in use
    on = {(ref, pin): net for net, pins in k["nets"].items() for ref, pin in pins}
    for ref in half:
        assert [on[(ref, p)] for p in ("5", "6", "7")] == ["VMID"] * 3          # P1B, P1W, P1A
