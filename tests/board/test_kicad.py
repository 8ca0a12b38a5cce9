"""KiCad netlist export: parse the written .net back with a real s-expression parser and check it against the IR."""
from __future__ import annotations

import os
import re
import uuid

import pytest
import sexpdata

from circuitqp.errors import InputError, NetlistError
from circuitqp.board import kicad
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.board.eseries import UnknownSeriesError
from circuitqp.board.footprints import DEFAULT_FOOTPRINTS, parse_footprint
from circuitqp.netlist.ir import GROUND, Component, Netlist, Readout
from kicad_sexp import _kids, _one, _sym

KICAD_STD_LIBS = {"Resistor_SMD", "Capacitor_SMD", "Inductor_SMD", "Package_TO_SOT_SMD", "Diode_SMD", "Package_SO",
                  "Connector_PinHeader_2.54mm"}


# ------------------------------------------------------------------------------------------------ fixtures
def array_netlist(digipot_row: int | None = 2, extra: int = 0) -> Netlist:
    """Hand-built QP array: variables z1 z2 and their sign-split copies zn1 zn2, three rows (two equality rows
    z_j + zn_j = 0 straight to their source, one inequality row z1 + 2 z2 <= 0.3 through a diode in series with its
    negative resistor, as synth builds it: c -D- m -G- s), ground and cancel resistors, a linear-term source.
    ``digipot_row`` flags that row's star resistors as state dependent; ``extra`` adds resistors z1 -> ground."""
    R0 = 1e3
    comps = []
    rows = [(0, {"z1": 1.0, "zn1": 1.0}, 0.0, False), (1, {"z2": 1.0, "zn2": 1.0}, 0.0, False),
            (2, {"z1": 1.0, "z2": 2.0}, 0.3, True)]
    for i, coef, bi, ineq in rows:
        s = sum(coef.values())
        for node, a in coef.items():
            meta = {"row": i, "node": node}
            if i == digipot_row:
                meta["digipot"] = True
            comps.append(Component("R", f"RS{i}_{node}", (f"c{i}", node), R0 / a, role="star", meta=meta))
        tail = f"c{i}"
        if ineq:
            tail = f"m{i}"
            comps.append(Component("D", f"DR{i}", (f"c{i}", tail), model="DQP", role="diode", meta={"row": i}))
        comps.append(Component("G", f"GN{i}", (tail, f"s{i}", tail, f"s{i}"), -s / R0, role="negres",
                               meta={"row": i}))
        comps.append(Component("V", f"VIN{i}", (f"s{i}", GROUND), bi / s, role="rowsrc", meta={"row": i}))
    comps.append(Component("V", "VLIN", ("sl", GROUND), 0.8, role="rowsrc"))
    for node, r in (("z1", 2.2e3), ("z2", 3.3e3), ("zn1", 2.2e3), ("zn2", 3.3e3)):
        comps.append(Component("R", f"RG_{node}", (node, GROUND), r, role="ground"))
    comps.append(Component("R", "RC_z1", ("z1", "sl"), 4.7e3, role="cancel"))
    comps.append(Component("R", "RC_zn2", ("zn2", "sl"), 5.1e3, role="cancel"))
    for k in range(extra):
        comps.append(Component("R", f"RX{k}", ("z1", GROUND), 100e3 + 1e3 * k, role="ground"))
    ro = Readout(["z1", "z2", "zn1", "zn2"], [[.5, 0, -.5, 0], [0, .5, 0, -.5]], [0, 0])
    return Netlist("test array", comps, models={"DQP": ("D", {"IS": 1e-12, "N": 1e-5})}, readout=ro)


def synth_netlist() -> Netlist:
    from circuitqp.qp import QP
    from circuitqp.synth import synthesize
    qp = QP(H=[[2, 0.5], [0.5, 1]], f=[-1, -1], A_ineq=[[1, 1]], b_ineq=[0.5], A_eq=[[1, -1]], b_eq=[0.1],
            lb=[-1, -1], ub=[1, 1], name="small")
    return synthesize(qp).netlist


def parse_net(text: str) -> dict:
    """Parsed .net: ``comps`` ref -> {value, footprint, tstamp, fields}, ``nets`` name -> [(ref, pin), ...]."""
    tree = sexpdata.loads(text)
    assert _sym(tree[0]) == "export"
    assert _one(tree, "version")[1] == "D"
    comps = {}
    refs = []
    for c in _kids(_one(tree, "components"), "comp"):
        ref = _one(c, "ref")[1]
        refs.append(ref)
        fields = {}
        for f in _kids(_one(c, "fields"), "field"):
            name = _one(f, "name")[1]
            fields[name] = f[2] if len(f) > 2 else ""
        comps[ref] = {"value": _one(c, "value")[1], "footprint": _one(c, "footprint")[1],
                      "tstamp": _one(c, "tstamps")[1], "fields": fields,
                      "libsource": (_one(_one(c, "libsource"), "lib")[1], _one(_one(c, "libsource"), "part")[1])}
    nets = {}
    for n in _kids(_one(tree, "nets"), "net"):
        name = _one(n, "name")[1]
        assert name not in nets, f"net {name} listed twice"
        nets[name] = [(_one(x, "ref")[1], _one(x, "pin")[1]) for x in _kids(n, "node")]
    return {"comps": comps, "nets": nets, "refs": refs}


@pytest.fixture(scope="module")
def array_board():
    nl = array_netlist()
    board = kicad.build_board(nl, "E96")
    return nl, board, parse_net(kicad.write_kicad(board))


def _ir_fields(parsed) -> dict:
    """IR component name -> list of refs whose IR field names it."""
    out = {}
    for ref, c in parsed["comps"].items():
        for name in filter(None, c["fields"].get("IR", "").split(",")):
            out.setdefault(name, []).append(ref)
    return out


def _check_board_file(nl: Netlist, board, parsed) -> None:
    nets = {k: set(v) for k, v in parsed["nets"].items()}
    on = _ir_fields(parsed)
    for c in nl.components:
        assert len(on.get(c.name, [])) == 1, f"{c.name} appears {len(on.get(c.name, []))} times in IR fields"
        place = board.placement[c.name]
        if c.name in board.commuted or c.name in board.commuted.values():
            d = c.name if c.name in board.commuted else next(k for k, v in board.commuted.items() if v == c.name)
            g = board.commuted[d]
            ends_ir = set(nl[d].nodes) ^ set(nl[g].nodes[:2])        # series pair: the shared node drops out
            ends_board = set(board.placement[d]) ^ set(board.placement[g][:2])
            assert ends_ir == ends_board
        else:
            assert tuple(place) == tuple(c.nodes), c.name
        pinmap = board.ir_map[c.name]
        assert on[c.name][0] in {ref for lst in pinmap.values() for ref, _ in lst}
        for i, lst in pinmap.items():
            want = kicad.kicad_net(place[i])
            for ref, pin in lst:
                assert (ref, pin) in nets[want], f"{c.name}: {ref}.{pin} not on net {want}"
        # every distinct node the component touches on the board is reached by at least one pin
        assert {kicad.kicad_net(place[i]) for i in pinmap} >= (
            {kicad.kicad_net(n) for n in set(place) if c.kind != "V" or n != GROUND})


# ------------------------------------------------------------------------------------------------ tests
def test_every_ir_component_once_with_its_nets(array_board):
    nl, board, parsed = array_board
    _check_board_file(nl, board, parsed)
    # the diode/NIC pair of the inequality row was commuted so the superdiode references the DAC node
    assert board.commuted == {"DR2": "GN2"}


def test_nets_have_two_pins_refs_unique_footprints_lib_name(array_board):
    _, board, parsed = array_board
    assert all(len(pins) >= 2 for pins in parsed["nets"].values()), \
        [n for n, p in parsed["nets"].items() if len(p) < 2]
    assert len(parsed["refs"]) == len(set(parsed["refs"])) == len(board.parts)
    assert all(re.fullmatch(r"[A-Z]+[0-9]+", r) for r in parsed["refs"])
    for ref, c in parsed["comps"].items():
        lib, name = parse_footprint(c["footprint"])
        assert lib in KICAD_STD_LIBS and name, (ref, c["footprint"])
        assert c["fields"]["Footprint"] == c["footprint"]
        uuid.UUID(c["tstamp"])
    assert len({c["tstamp"] for c in parsed["comps"].values()}) == len(parsed["comps"])
    # each (ref, pin) sits on exactly one net
    pins = [rp for v in parsed["nets"].values() for rp in v]
    assert len(pins) == len(set(pins))


def test_regeneration_is_byte_identical_and_tstamps_follow_names():
    t1 = kicad.write_kicad(kicad.build_board(array_netlist(), "E96"))
    t2 = kicad.write_kicad(kicad.build_board(array_netlist(), "E96"))
    assert t1 == t2
    assert "date \"\"" in t1 and os.getcwd() not in t1
    # a changed design: the parts that were already there keep their tstamps (KiCad updates them in place)
    t3 = kicad.write_kicad(kicad.build_board(array_netlist(extra=2), "E96"))
    p1, p3 = parse_net(t1), parse_net(t3)

    def by_tag(p):
        return {c["fields"]["SKiDL Tag"]: c["tstamp"] for c in p["comps"].values()}

    a, b = by_tag(p1), by_tag(p3)
    assert set(a) < set(b)
    assert all(a[k] == b[k] for k in a)


@pytest.mark.parametrize("nic_port", ["ocs", "scs"])
def test_nic_and_superdiode_parts_realize_the_ir(nic_port):
    nl = array_netlist()
    board = kicad.build_board(nl, "E96", nic_port=nic_port)
    parsed = parse_net(kicad.write_kicad(board))
    comps, nets = parsed["comps"], {k: set(v) for k, v in parsed["nets"].items()}

    def ohms(s):
        m = re.fullmatch(r"([0-9.]+)([kM]?)", s)
        return float(m.group(1)) * {"": 1, "k": 1e3, "M": 1e6}[m.group(2)]

    def net_of(ref, pin):
        return next(n for n, v in nets.items() if (ref, pin) in v)

    for g in nl.by_role("negres"):
        u = next(r for r, c in comps.items() if c["fields"].get("IR") == g.name)
        assert comps[u]["libsource"] == ("Amplifier_Operational", "OPA376xxDBV")
        out = net_of(u, "1")
        port, inv = (net_of(u, "4"), net_of(u, "3")) if nic_port == "ocs" else (net_of(u, "3"), net_of(u, "4"))
        assert net_of(u, "5") == "+5V" and net_of(u, "2") == "GND"
        rs = {r: c for r, c in comps.items() if c["fields"].get("SKiDL Tag", "").startswith(g.name + "/R")}
        r1 = next(r for r in rs if {net_of(r, "1"), net_of(r, "2")} == {out, inv})
        r2 = next(r for r in rs if inv in {net_of(r, "1"), net_of(r, "2")} and r != r1)
        ref_net = ({net_of(r2, "1"), net_of(r2, "2")} - {inv}).pop()
        assert {port, ref_net} == {kicad.kicad_net(n) for n in board.placement[g.name][:2]}
        chain = [r for r in rs if r not in (r1, r2)]
        if chain:   # fixed set resistor(s) from the output to the port
            rset = sum(ohms(comps[r]["value"]) for r in chain)
            ends = set()
            for r in chain:
                ends ^= {net_of(r, "1"), net_of(r, "2")}
            assert ends == {out, port}
        else:       # digipot set resistor
            chans = [r for r, c in comps.items() if c["fields"].get("Channels", "").find(f"={g.name}/RSET") >= 0]
            assert len(chans) == 1
            rset = board.realizations[g.name].extra["rset"]
        g_board = -ohms(comps[r1]["value"]) / (ohms(comps[r2]["value"]) * rset)
        assert g_board == pytest.approx(float(comps[u]["fields"]["IR_values"]), rel=1e-12)
    # superdiode: op-amp follows the DAC node s2, its diode sinks current from the row node (cathode stiff)
    u = next(r for r, c in comps.items() if c["fields"].get("IR") == "DR2")
    d = next(r for r, c in comps.items() if c["fields"].get("SKiDL Tag") == "DR2/D")
    assert comps[d]["libsource"] == ("Diode", "1N4148W")
    assert net_of(u, "3") == "s2" and net_of(u, "4") == "m2"
    assert net_of(d, "2") == "m2" and net_of(d, "1") == net_of(u, "1")   # A on the row node, K on the op-amp


def test_dac_channels_adc_connector_and_digipots(array_board):
    nl, board, parsed = array_board
    nets = {k: set(v) for k, v in parsed["nets"].items()}
    assert set(board.dac_channels) == {c.name for c in nl.by_kind("V")}
    dacs = {ref for ref, _ in board.dac_channels.values()}
    assert len(dacs) == 1
    for v, (ref, ch) in board.dac_channels.items():
        pin = kicad.PARTS["dac"].pins[ch][0]
        assert (ref, pin) in nets[nl[v].nodes[0]]
    for node, (ref, pin) in board.adc_channels.items():
        assert (ref, pin) in nets[node]
    assert set(board.adc_channels) == set(nl.readout.nodes)
    j = board.adc_channels["z1"][0]
    assert any(ref == j for ref, _ in nets["VMID"]) and any(ref == j for ref, _ in nets["GND"])
    # row 2 is state dependent: its two stars share one MCP4251, its NIC set resistor is a digipot channel too
    dp = board.digipot_channels
    assert set(dp) == {"RS2_z1", "RS2_z2", "GN2/RSET"}
    assert dp["RS2_z1"][0] == dp["RS2_z2"][0] != dp["GN2/RSET"][0]


def test_nine_sources_need_two_dacs():
    nl = array_netlist()
    for k in range(5):
        nl.add(Component("V", f"VX{k}", (f"x{k}", GROUND), 0.1 * k, role="rowsrc"))
        nl.add(Component("R", f"RXL{k}", (f"x{k}", "z1"), 10e3, role="cancel"))
    board = kicad.build_board(nl)
    refs = sorted({ref for ref, _ in board.dac_channels.values()})
    assert len(board.dac_channels) == 9 and len(refs) == 2
    per = [sum(1 for r, _ in board.dac_channels.values() if r == x) for x in refs]
    assert sorted(per) == [1, 8]
    straps = {board.part(r).pins.get(kicad.PARTS["dac"].pins["addr0"][0]) for r in refs}
    assert straps == {"GND", "+5V"}   # distinct I2C addresses on the shared bus


def test_synthesized_design_exports(tmp_path):
    nl = synth_netlist()
    path = tmp_path / "board.net"
    summ = kicad.export(nl, str(path), "E96", bom_path=str(tmp_path / "bom.csv"))
    board = kicad.build_board(nl, "E96")
    parsed = parse_net(path.read_text())
    _check_board_file(nl, board, parsed)
    assert all(len(p) >= 2 for p in parsed["nets"].values())
    assert set(board.commuted) == {c.name for c in nl.by_kind("D")}   # every inequality row gets a superdiode
    assert summ["qp_error"]["status"] == "ok"


def test_spice_round_trip_gives_the_same_board(tmp_path):
    nl = synth_netlist()
    cir = tmp_path / "d.cir"
    nl.write(str(cir))
    back = read_spice(str(cir))
    assert [(c.kind, c.name, c.nodes) for c in back.components] == [(c.kind, c.name, c.nodes) for c in nl.components]
    # the SPICE text lowers conducting rows' sources by their diode drop; the readout map carries that trim, and
    # the reader takes it off again: the read IR has the synthesized values and the same meta["diode_trim"]
    trim = nl.meta.get("diode_trim", {})
    assert trim and back.meta["diode_trim"] == pytest.approx(trim, rel=1e-15)
    for a, b in zip(back.components, nl.components):
        if b.value is None:
            assert a.value is None
        else:
            assert a.value == pytest.approx(b.value, rel=1e-15, abs=1e-15)
    assert back.readout.nodes == nl.readout.nodes
    b1, b2 = kicad.build_board(nl), kicad.build_board(back)
    assert b1.nets() == b2.nets()
    assert [(p.ref, p.value, p.footprint) for p in b1.parts] == [(p.ref, p.value, p.footprint) for p in b2.parts]


def test_discrete_diode_fallback_warns():
    nl = Netlist("diode", [Component("V", "V1", ("a", GROUND), 1.0), Component("R", "R1", ("a", "b"), 1e3),
                           Component("D", "D1", ("b", "c"), model="DQP"), Component("R", "R2", ("c", GROUND), 1e3)],
                 models={"DQP": ("D", {"IS": 1e-12, "N": 1e-5})})
    board = kicad.build_board(nl)
    assert any("D1" in w and "discrete" in w for w in board.warnings)
    d = next(p for p in board.parts if p.key == "D1/D")
    assert d.pins == {"2": "b", "1": "c"}


def test_bad_inputs_leave_no_files(tmp_path):
    out = tmp_path / "x.net"
    with pytest.raises(InputError, match="nic_port='x'"):
        kicad.export(array_netlist(), str(out), nic_port="x")
    with pytest.raises(UnknownSeriesError, match="E13"):
        kicad.export(array_netlist(), str(out), "E13", bom_path=str(tmp_path / "x.csv"))
    with pytest.raises(NetlistError, match="floating"):
        kicad.export(Netlist("f", [Component("R", "R1", ("a", "b"), 1e3), Component("R", "R2", ("a", GROUND), 1)]),
                     str(out))
    assert list(tmp_path.iterdir()) == []
    assert issubclass(UnknownSeriesError, InputError)


def test_default_footprints_are_lib_name():
    for cls, fp in DEFAULT_FOOTPRINTS.items():
        lib, name = parse_footprint(fp.format(n=4))
        assert lib in KICAD_STD_LIBS and name, cls
