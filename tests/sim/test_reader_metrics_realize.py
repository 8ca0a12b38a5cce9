"""SPICE reader, settling metrics, realizations and parasitics, MNA restamping."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError, NetlistError
from circuitqp.netlist.ir import Component as K
from circuitqp.netlist.ir import Netlist
from circuitqp.netlist.spice import write_spice
from circuitqp.netlist.spice_reader import parse_number, read_spice
from circuitqp.realize import (REFERENCE, Aggressor, Parasitics, add_parasitics, input_step, net_class, qp_step,
                               realize)
from circuitqp.sim.metrics import final_error, overshoot, settling_time, tolerance
from circuitqp.sim.mna import Circuit
from circuitqp.sim.transient import operating_point, transient


# ------------------------------------------------------------------------------------------------ reader
def test_writer_reader_round_trip_of_an_opamp_array(mav_design):
    par = Parasitics(c_variable=5e-12, c_row=5e-12, c_nic=2e-12, adjacency=[(["z0", "z1", "z2"], 1e-12)])
    nl = input_step(realize(mav_design.netlist, "opamp", nic_comp=1e-9, parasitics=par),
                    {"VIN1": 0.5}, t_rise=1e-8)
    # the writer lowers row sources by their diode's forward drop in ngspice (meta["diode_trim"], for ngspice's
    # Shockley diodes); the native engine reads near-ideal diodes as ideal switches, so the round trip is checked
    # on the untrimmed deck
    nl.meta["diode_trim"] = {}
    back = read_spice(write_spice(nl, tran={"step": 1e-6, "stop": 1e-3}))
    assert back.counts() == nl.counts()
    for a, b in zip(nl.components, back.components):
        assert (a.kind, a.name, a.nodes) == (b.kind, b.name, b.nodes)
        if a.value is not None:
            assert b.value == a.value
        assert (a.wave is None) == (b.wave is None)
    assert back["VIN1"].wave == ("PWL", [(0.0, nl["VIN1"].value), (1e-8, 0.5)])
    assert back.analyses[-1]["stop"] == 1e-3
    # a deck whose sources follow waveforms gets no .nodeset (ngspice: "timestep too small" from one)
    assert "nodeset" not in back.meta and "nodeset" in nl.meta
    # and it simulates natively to the same DC point
    c1, c2 = Circuit(nl), Circuit(back)
    assert np.allclose(operating_point(c1)[:c1.n_nets], operating_point(c2)[:c2.n_nets], atol=1e-12)


def test_reader_restores_array_roles_for_realization(mav_design, tmp_path):
    """Roles are not in SPICE text; the reader infers them so a read netlist can be realized with NICs."""
    nl = mav_design.netlist
    p = tmp_path / "mav.cir"
    nl.write(str(p))
    back = read_spice(str(p))
    for role in ("negres", "diode", "rowsrc", "star"):
        assert len(back.by_role(role)) == len(nl.by_role(role)) > 0
    assert back.readout is not None and back.readout.nodes == nl.readout.nodes
    op = realize(back, "opamp")
    assert not op.by_role("negres") and len(op.by_role("nic_opamp")) > 0


def test_reader_standard_cards_suffixes_continuations_subckt(tmp_path):
    text = """deck title
* a comment
V1 in 0 DC 0 PULSE(0 1 1n 1n 1n 5u 10u) ; inline comment
R1 in out 1k
C1 out 0 1nF
L1 out x
+ 10uH
R2 x 0 4.7kohm
I1 0 x 1m
D1 x 0 dmod
.model dmod D (IS=1e-14 N=1.05 RS=1)
.subckt buf a b
E1 b 0 a 0 1
Rint a 0 1meg
.ends
X1 out y buf
Ry y 0 1k
G1 0 y out 0 2m
.options reltol=1e-6
.tran 1n 20u
.print tran v(out)
.end
"""
    p = tmp_path / "deck.cir"
    p.write_text(text)
    nl = read_spice(str(p))
    assert nl.title == "deck title"
    vals = {c.name: c.value for c in nl.components}
    assert vals["C1"] == 1e-9 and vals["L1"] == 1e-5 and vals["R2"] == 4700.0 and vals["Rx1_int"] == 1e6
    assert vals["I1"] == 1e-3 and vals["G1"] == 2e-3
    assert nl["Ex1_1"].nodes == ("y", "0", "out", "0")
    assert nl.models["dmod"] == ("D", {"IS": 1e-14, "N": 1.05, "RS": 1.0})
    assert nl.analyses == [{"type": "tran", "step": 1e-9, "stop": 2e-5, "start": 0.0, "uic": False}]
    assert nl.options["reltol"] == 1e-6
    res = transient(nl)
    assert res.engine == "native-bdf" and res.completed


@pytest.mark.parametrize("bad,match", [
    ("t\nR1 a 0 0\n", ":2:"), ("t\nQ1 a b c m\n", ":2:.*not supported"), ("t\n.tran 0 1\n", ":2:"),
    ("t\nR1 a 0 1x2\n", "not a number"), ("t\nV1 a 0 PULSE(0 1\n", "parenthesis"),
    ("t\nR1 a 0 1k\nR1 b 0 1k\n", ":3:.*duplicate"), ("t\nX1 a b nosub\n", "not defined"),
    ("t\nD1 a 0 dm\n.model dm Q(IS=1)\n", "not supported"), ("t\n+ R1 a 0 1\n", "continuation"),
    ("t\n.foo\n", "unknown control card")])
def test_reader_errors_name_the_line(bad, match):
    with pytest.raises(NetlistError, match=match):
        read_spice(bad)


@given(st.floats(min_value=1e-3, max_value=999.0), st.sampled_from(list("tgkmunpf") + ["meg", "mil"]))
@settings(max_examples=60, deadline=None)
def test_number_suffixes(x, suf):
    scale = {"t": 1e12, "g": 1e9, "meg": 1e6, "k": 1e3, "m": 1e-3, "u": 1e-6, "n": 1e-9, "p": 1e-12,
             "f": 1e-15, "mil": 25.4e-6}[suf]
    tok = f"{x!r}{suf.upper() if len(suf) == 1 else suf}"
    assert parse_number(tok) == pytest.approx(x * scale, rel=1e-12)


# ------------------------------------------------------------------------------------------------ metrics
def test_settling_time_of_exponentials():
    t = np.linspace(0, 10e-6, 10001)
    tau = 1e-6
    y = 1 - np.exp(-t / tau)
    ts = settling_time(t, y, eps=0.01, final=np.array([1.0]))
    assert ts == pytest.approx(tau * np.log(100), abs=2e-9)
    # one LSB of a 12-bit ADC over a 5 V range
    ts12 = settling_time(t, 5 * y, full_range=5.0, final=np.array([5.0]))
    assert ts12 == pytest.approx(tau * np.log(4096), abs=2e-9)
    # a waveform still moving at the end is not settled
    ramp = t / t[-1]
    assert settling_time(t, ramp) is None


@given(st.floats(min_value=1e-4, max_value=0.2), st.floats(min_value=1e-4, max_value=0.2))
@settings(max_examples=40, deadline=None)
def test_settling_time_is_monotone_in_the_band(e1, e2):
    t = np.linspace(0, 3, 6001)
    y = np.vstack([1 - np.exp(-8 * t) * np.cos(30 * t), 0.5 * (1 - np.exp(-5 * t))])
    fin = np.array([1.0, 0.5])
    lo, hi = sorted((e1, e2))
    a, b = settling_time(t, y, eps=lo, final=fin), settling_time(t, y, eps=hi, final=fin)
    assert a is not None and b is not None and b <= a


def test_overshoot_and_final_error():
    t = np.linspace(0, 20, 20001)
    z, wn = 0.3, 1.0
    wd = wn * np.sqrt(1 - z ** 2)
    y = 1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / np.sqrt(1 - z ** 2) * np.sin(wd * t))
    ov = overshoot(y, final=np.array([1.0]))[0]
    assert ov == pytest.approx(np.exp(-np.pi * z / np.sqrt(1 - z ** 2)), rel=1e-4)
    fe = final_error([1.0, 2.001], [1.0, 2.0])
    assert fe["max_abs"] == pytest.approx(1e-3) and fe["rel"] == pytest.approx(5e-4)
    with pytest.raises(InputError):
        tolerance(np.ones((2, 3)), eps=[-1.0, 1.0])


# ------------------------------------------------------------------------------------------------ realizations
def test_opamp_realization_solves_the_qp(mav_design, mav_reference):
    nl = realize(mav_design.netlist, "opamp", parasitics=Parasitics(c_row=5e-12))
    assert not nl.by_role("negres") and len(nl.by_role("nic")) == 3 * len(mav_design.netlist.by_role("negres"))
    assert nl.meta["realization"]["part"] == "OPA2365" and "SBOS365" in nl.meta["realization"]["source"]
    ckt = Circuit(nl)
    x = operating_point(ckt)
    xs = nl.readout.apply({ckt.names[i]: x[i] for i in range(ckt.n_nets)})
    # finite open-loop gain (120 dB) leaves a small error
    assert np.abs(xs - mav_reference).max() < 1e-4 * max(1.0, np.abs(mav_reference).max())


def test_superdiode_realization_replaces_row_diodes(mav_design):
    nl = realize(mav_design.netlist, "opamp", diodes="superdiode")
    n_rows = len(mav_design.netlist.by_role("diode"))
    assert len(nl.by_role("superdiode")) == 3 * n_rows and not nl.by_role("diode")
    assert all(c.model == "DMACRO" for c in nl.by_kind("D"))


def test_parasitics_builder_classes_coupling_and_aggressors(mav_design):
    base = realize(mav_design.netlist, "opamp")
    par = Parasitics(c_variable=1e-12, c_row=2e-12, c_nic=3e-12, coupling=[("z0", "zn0", 0.5e-12)],
                     adjacency=[(["z0", "z1", "z2", "z3"], 0.2e-12)],
                     aggressors=[Aggressor(["z0", "c1"], 3.3, 100e3, 0.1e-12)])
    nl = add_parasitics(base, par)
    caps = {c.meta.get("net"): c.value for c in nl.by_role("parasitic") if "net" in c.meta}
    for net, cval in caps.items():
        assert cval == {"variable": 1e-12, "row": 2e-12, "nic": 3e-12}[net_class(base, net)]
    assert sum(1 for c in nl.by_role("parasitic") if "pair" in c.meta) == 1 + 3
    assert len([c for c in nl.by_role("aggressor") if c.kind == "C"]) == 2
    wave = nl["VAGG0"].wave
    assert wave[0] == "PULSE" and wave[2] == 3.3 and wave[-1] == pytest.approx(1e-5)
    with pytest.raises(NetlistError):
        add_parasitics(base, Parasitics(coupling=[("z0", "nope", 1e-12)]))
    with pytest.raises(InputError):
        Parasitics(c_row=-1.0)


def test_input_step_and_qp_step(mav_design):
    nl = mav_design.netlist
    st_ = input_step(nl, {"VIN0": 0.1}, t_step=1e-6, t_rise=1e-8)
    assert st_["VIN0"].wave == ("PWL", [(0.0, nl["VIN0"].value), (1e-6, nl["VIN0"].value), (1e-6 + 1e-8, 0.1)])
    other = realize(nl, "ideal")
    for c in other.by_role("rowsrc"):
        c.value *= 0.5
    q = qp_step(nl, other)
    assert all(c.wave is not None for c in q.by_role("rowsrc"))
    with pytest.raises(NetlistError):
        input_step(nl, {"RS0_z0": 1.0})


def test_restamp_keeps_the_pattern_and_changes_values():
    nl = Netlist(components=[K("V", "V1", ("a", "0"), 1.0), K("R", "R1", ("a", "b"), 1e3),
                             K("R", "R2", ("b", "0"), 1e3)])
    ckt = Circuit(nl)
    pat = (ckt.G.indptr.copy(), ckt.G.indices.copy())
    assert operating_point(ckt)[ckt.index["b"]] == pytest.approx(0.5)
    ckt.set_values({"R2": 3e3, "V1": 2.0})
    assert np.array_equal(ckt.G.indptr, pat[0]) and np.array_equal(ckt.G.indices, pat[1])
    assert operating_point(ckt)[ckt.index["b"]] == pytest.approx(1.5)
