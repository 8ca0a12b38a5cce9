"""K (mutual inductance) cards and diode models with charge storage / breakdown in the SPICE reader: the IR row,
the writer round trip, file:line refusals, and the law that random K/diode cards give a circuit or an InputError,
never another exception."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError, NetlistError
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.netlist.spice import write_spice
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.sim.mna import Circuit, PortSystem

BASE = "t\nV1 in 0 PULSE(0 1 0 1n 1n 1u 2u)\nR1 in a 10\nL1 a 0 10u\nL2 b 0 40u\nR2 b 0 100\n"


def test_k_card_reads_into_the_ir_and_writes_back():
    nl = read_spice(BASE + "K1 L1 L2 {0.3*3}\n.tran 1n 1u\n.end\n")
    k = nl["K1"]
    assert (k.kind, k.nodes, k.meta["refs"]) == ("K", (), ("L1", "L2"))
    assert k.value == pytest.approx(0.9)
    text = write_spice(nl)
    assert f"K1 L1 L2 {k.value!r}" in text.splitlines()
    back = read_spice(text)
    assert back["K1"].meta["refs"] == ("L1", "L2") and back["K1"].value == k.value
    nl.check()                                         # K has no nets: the DC-path check is unaffected


def test_k_inside_a_subcircuit_couples_the_instance_inductors():
    deck = ("t\n.subckt xf p s\nL1 p 0 1u\nL2 s 0 4u\nK1 L1 L2 0.5\nR1 s 0 10\n.ends\n"
            "V1 in 0 DC 0 PULSE(0 1 0 1n 1n 1u 2u)\nR0 in a 1\nX1 a b xf\nX2 a c xf\nR9 b 0 1k\nR8 c 0 1k\n"
            ".tran 1n 100n\n.end\n")
    nl = read_spice(deck)
    ks = nl.by_kind("K")
    assert sorted(k.meta["refs"] for k in ks) == [("Lx1_1", "Lx1_2"), ("Lx2_1", "Lx2_2")]
    for k in ks:
        assert all(nl[r].kind == "L" for r in k.meta["refs"])


@pytest.mark.parametrize("card,needle", [
    ("K1 L1 L2 1.0001", "coupling coefficient"), ("K1 L1 L2 -2", "coupling coefficient"),
    ("K1 L1 L1 0.5", "with itself"), ("K1 L1 L3 0.5", "no inductor named L3"), ("K1 L1 R1 0.5", "couples inductors"),
    ("K1 L1 L2", "needs two inductor names"), ("K1 L1 L2 0.5 0.2", "needs two inductor names"),
    ("K1 L1 L2 0.5\nK2 L2 L1 0.1", "again"),
])
def test_bad_k_cards_are_refused_with_file_and_line(card, needle):
    with pytest.raises(NetlistError, match=needle) as exc:
        read_spice(BASE + card + "\n.tran 1n 1u\n.end\n")
    assert "<netlist>:7" in str(exc.value) or "<netlist>:8" in str(exc.value)


def test_ir_validates_k_components():
    with pytest.raises(NetlistError, match=r"\[-1, 1\]"):
        Component("K", "K1", (), 1.5, meta={"refs": ("L1", "L2")})
    with pytest.raises(NetlistError, match="refs"):
        Component("K", "K1", (), 0.5)
    with pytest.raises(NetlistError, match="twice"):
        Component("K", "K1", (), 0.5, meta={"refs": ("L1", "l1")})
    nl = Netlist(components=[Component("V", "V1", ("a", "0"), 1.0), Component("R", "R1", ("a", "0"), 1.0),
                             Component("K", "K1", (), 0.5, meta={"refs": ("L1", "L2")})])
    with pytest.raises(NetlistError, match="L1"):
        nl.check()


def test_k_stamps_the_mutual_inductance_and_nothing_at_dc():
    nl = read_spice(BASE + "K1 L1 L2 0.9\n.tran 1n 1u\n.end\n")
    ckt = Circuit(nl)
    j1, j2 = ckt.index["I(L1)"], ckt.index["I(L2)"]
    m = 0.9 * math.sqrt(10e-6 * 40e-6)
    assert ckt.C[j1, j2] == pytest.approx(-m) and ckt.C[j2, j1] == pytest.approx(-m)
    assert ckt.C[j1, j1] == pytest.approx(-10e-6)
    ps = PortSystem.from_netlist(nl)                   # the DC port form: K leaves it out
    ref = PortSystem.from_netlist(read_spice(BASE + ".tran 1n 1u\n.end\n"))
    assert (ps.Y != ref.Y).nnz == 0


def test_diode_charge_and_breakdown_parameters_reach_the_device():
    nl = read_spice("t\nV1 a 0 DC 1\nR1 a b 1k\nD1 b 0 dm\n"
                    ".model dm D(IS=2n N=1.7 RS=0.5 CJ0=4p PB=0.6 MJ=0.4 FC=0.4 TT=20n BV=100 IBV=100u)\n"
                    ".tran 1n 10n\n.end\n")
    d = Circuit(nl).device("D1")
    assert (d.CJO, d.VJ, d.M, d.FC, d.TT) == (4e-12, 0.6, 0.4, 0.4, 20e-9)
    assert d.charged and d.bv and 0 < d.BV < 100          # BV' moved so that the current at -BV' is IBV
    # BV' solves SPICE's matching condition IS (exp((BV - BV')/(NBV Vt)) - 1 + BV'/Vt) = IBV (diotemp.c), to
    # its reltol (1e-3 by default); the load's breakdown branch then gives IS exp((BV - BV')/(NBV Vt)) at -BV
    from circuitqp.devices.diode import VT
    match = d.IS * (math.exp((100.0 - d.BV) / d.nbvt) - 1.0 + d.BV / VT)
    assert match == pytest.approx(100e-6, rel=1e-3)
    i_bv, _ = d.iv(-100.0)
    assert -i_bv == pytest.approx(d.IS * math.exp((100.0 - d.BV) / d.nbvt) + 1e-12 * 100.0, rel=1e-12)
    # charge: continuous with a continuous capacitance across FC*VJ, and dq/dv = C (finite differences)
    for v in (-5.0, 0.0, d.FC * d.VJ - 1e-9, d.FC * d.VJ + 1e-9, 0.5):
        q, c = d.qv(v)
        h = 1e-6
        assert (d.qv(v + h)[0] - d.qv(v - h)[0]) / (2 * h) == pytest.approx(c, rel=1e-5)
    assert d.qv(d.FC * d.VJ - 1e-12)[1] == pytest.approx(d.qv(d.FC * d.VJ + 1e-12)[1], rel=1e-9)


# ------------------------------------------------------------------------------------------ the law (hypothesis)
_NUM = ["0", "1", "-1", "0.5", "0.99", "1.01", "1e-3", "2p", "100n", "5.1", "1e300", "-1e300", "nan", "inf", "1k",
        "{0.3}", "{1/0}", "x", "", "1e", "0.7", "-0.2", "40", "0.95", "0.9", "1meg"]
_PARAMS = ["IS", "N", "RS", "CJO", "CJ0", "CJ", "VJ", "PB", "M", "MJ", "FC", "TT", "BV", "IBV", "NBV", "EG", "XTI",
           "LEVEL", "TNOM", "AREA", "FOO", "KF", "AF"]
_KTOK = ["L1", "L2", "L3", "l1", "R1", "K1", "Lx", "L_1", "0", "a", "{1}", "=", "(", ")"]


@st.composite
def _device_deck(draw):
    lines = ["fuzz devices", "V1 in 0 SIN(0 1 1meg)", "R1 in a 100", "L1 a b 1u", "L2 b 0 2u", "R2 b 0 50"]
    for _ in range(draw(st.integers(0, 3))):
        head = draw(st.sampled_from(["K1", "K2", "Kab", "K"]))
        if draw(st.booleans()):          # well-formed fields, random names and values
            toks = [draw(st.sampled_from(["L1", "L2", "l2", "L3", "R1"])), draw(st.sampled_from(["L2", "L1", "L3"])),
                    draw(st.sampled_from(["0.5", "0.99", "1", "-1", "1.01", "0", "{0.3}", "2p", "x"]))]
        else:
            toks = draw(st.lists(st.sampled_from(_KTOK + _NUM), min_size=0, max_size=5))
        lines.append(" ".join([head] + toks))
    ps = draw(st.lists(st.tuples(st.sampled_from(_PARAMS), st.sampled_from(_NUM)), max_size=6,
                       unique_by=lambda kv: kv[0]))
    body = " ".join(f"{k}={v}" for k, v in ps)
    lines.append(f".model dm D({body})")
    lines.append(draw(st.sampled_from(["D1 a 0 dm", "D1 0 a dm", "D1 a 0 dm 2", "D1 a 0 dm off", "D1 a 0"])))
    lines += [".tran 1n 20n", ".end"]
    return "\n".join(lines) + "\n"


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(deck=_device_deck())
def test_random_k_and_diode_cards_give_a_circuit_or_an_input_error(deck):
    try:
        nl = read_spice(deck)
        back = read_spice(write_spice(nl))
        assert back.counts() == nl.counts()
        ckt = Circuit(nl)                              # the device models validate their parameters here
        q, dq = ckt.charge(np.zeros(ckt.N))           # and evaluate at x = 0
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(dq.data))
    except InputError:
        return
