"""The SPICE reader on strangers' decks (issue 11 item 5, generality): F/H current-controlled sources, nested
``.subckt`` definitions, repeating/delayed PWL, LTspice's ``.tran 0``; hostile decks (shell metacharacters, include
loops and non-regular files, absurd values, 100k cards) give a correct netlist or a NetlistError naming file and
line, never another exception and never a hang."""
import os
import stat

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError, NetlistError, SingularCircuitError
from circuitqp.netlist.spice import write_spice
from circuitqp.netlist.spice_reader import pwl_points, read_spice
from circuitqp.netlist.waveforms import PWL
from circuitqp.sim.dc import solve_dc
from circuitqp.sim.mna import Circuit, PortSystem
from circuitqp.sim.op import operating_point


# ------------------------------------------------------------------------------------------ F and H
FH = """f and h
V1 a 0 {va}
R1 a s {r1}
Vsense s 0 0
F1 0 o Vsense {k}
R2 o 0 {r2}
H1 h 0 Vsense {rm}
Rh h 0 1k
V2 b 0 2
V3 c 0 3
R3 b c 1k
.end
"""


@settings(max_examples=40, deadline=None, derandomize=True)
@given(va=st.floats(-5, 5), r1=st.floats(10, 1e5), k=st.floats(-50, 50), r2=st.floats(10, 1e5),
       rm=st.floats(-1e4, 1e4))
def test_f_and_h_stamp_the_controlling_current_in_every_dc_form(va, r1, k, r2, rm):
    """I(Vsense) = va / r1 (it flows from s through the source to ground); F injects k I into o, H sets
    v(h) = rm I. The same in the transient kernel's operating point and in the batched port form of the exact DC
    (where V1..V3 are one vectorized batch and F/H look their controller up inside it)."""
    nl = read_spice(FH.format(va=va, r1=r1, k=k, r2=r2, rm=rm))
    i = va / r1
    want = {"o": k * i * r2, "h": rm * i, "s": 0.0}
    ckt = Circuit(nl)
    x = operating_point(ckt)
    dc = solve_dc(nl)
    for node, v in want.items():
        assert x[ckt.index[node]] == pytest.approx(v, rel=1e-9, abs=1e-12)
        assert dc.voltages[node] == pytest.approx(v, rel=1e-9, abs=1e-12)
    from circuitqp.sim.mna import _batch_devices
    assert any(isinstance(d.name, np.ndarray) and "Vsense" in d.name.tolist() for d, _ in _batch_devices(nl))
    ps, one = PortSystem.from_netlist(nl), PortSystem.from_netlist(nl, batch=False)
    assert abs(ps.Y - one.Y).max() == 0 and np.array_equal(ps.u, one.u)


def test_f_h_cards_read_with_subcircuit_prefixes_and_write_back():
    text = """vendor
.subckt amp in out
Vs in m 0
Rm m 0 1k
F1 out 0 Vs 5
H2 out2 0 Vs 100
R2 out2 0 1k
.ends
V1 x 0 1
XU x y amp
Ry y 0 1k
.end
"""
    nl = read_spice(text)
    f, h = nl["FXU_1"], nl["HXU_2"]
    assert f.meta["refs"] == ("Vxu_s",) and h.meta["refs"] == ("Vxu_s",)
    deck = write_spice(nl)
    assert "Fxu_1 y 0 Vxu_s 5.0" in deck and "Hxu_2 xu_out2 0 Vxu_s 100.0" in deck
    back = read_spice(deck)
    assert back.counts() == nl.counts() and back["FXU_1"].meta["refs"] == ("Vxu_s",)


@pytest.mark.parametrize("card, what", [
    ("F1 0 a R1 2", "controlling element 'R1' must be a voltage source"),
    ("F1 0 a Vx 2", "no controlling element named Vx"),
    ("F1 0 a V1", "needs two nodes, a controlling element and a current gain"),
    ("H1 a 0 V1 1k 2", "needs two nodes, a controlling element and a transresistance"),
    ("F1 0 a POLY(1) V1 0 1", "nonlinear controlled source F1"),
])
def test_bad_f_h_cards_are_refused_with_the_line(card, what):
    with pytest.raises(NetlistError, match=f"<netlist>:4: .*{what}"):
        read_spice(f"t\nV1 in 0 1\nR1 in a 1k\n{card}\nR2 a 0 1k\n.end\n")


def test_h_controlled_by_an_inductor_and_f_by_an_e_source():
    nl = read_spice("""chain
V1 a 0 1
L1 a b 1m
R1 b 0 1k
H1 h 0 L1 1k
Rh h 0 1k
E1 e 0 h 0 2
Re e 0 500
F1 0 f E1 3
Rf f 0 100
.end
""")
    ckt = Circuit(nl)
    x = operating_point(ckt)
    i_l = 1.0 / 1e3                    # L is a short at DC
    v_e = 2 * 1e3 * i_l
    # E1's branch current flows from e+ through E1 to ground: it feeds Re, so it is -v_e / 500
    assert x[ckt.index["h"]] == pytest.approx(1e3 * i_l)
    assert x[ckt.index["f"]] == pytest.approx(3 * (-v_e / 500) * 100)


# ------------------------------------------------------------------------------------------ nested definitions
NESTED = """scopes
.subckt one a b
.subckt stage p q
R1 p q {rv}
.ends stage
.param rv=1k
X1 a b stage
.ends one
.subckt two a b
.subckt stage p q
R1 p q 2k
R2 p q 2k
.ends
X1 a b stage
.ends two
V1 in 0 1
XA in 0 one
XB in 0 two
.end
"""


def test_nested_definitions_are_local_to_their_subcircuit():
    nl = read_spice(NESTED)
    assert nl["RXA_x1_1"].value == 1e3              # the local .param of "one" reaches its nested stage
    assert {c.name for c in nl.components if c.name.startswith("Rxb")} == {"Rxb_x1_1", "Rxb_x1_2"}
    with pytest.raises(NetlistError, match=r"<netlist>:19: subcircuit 'stage' is not defined"):
        read_spice(NESTED.replace(".end\n", "XC in 0 stage\n.end\n"))


@pytest.mark.parametrize("text, what", [
    (".subckt a x\n.subckt b y\nR1 y 0 1k\n.ends b\nV1 in 0 1\n.end\n", r"<netlist>:7: .end inside .subckt a \(opened at <netlist>:2; missing .ends\?\)"),
    (".subckt a x\n.subckt b y\nR1 y 0 1k\n.ends b\n", r"<netlist>:2: .subckt a without .ends"),
    (".subckt a x\nR1 x 0 1k\n.end\n", r"<netlist>:4: .end inside .subckt a"),
    (".subckt a x\nR1 x 0 1k\n.ends\n.subckt a y\nR1 y 0 1k\n.ends\n", r"<netlist>:5: .subckt a defined twice"),
    (".subckt a x\nX1 x a\n.ends\nX1 n a\nR1 n 0 1\n", r"nested more than 20 deep"),
])
def test_broken_subcircuit_structure_is_named(text, what):
    with pytest.raises(NetlistError, match=what):
        read_spice("t\n" + text)


def test_deep_nesting_of_definitions_is_bounded():
    depth = 30
    text = "t\n" + "".join(f".subckt s{k} a\n" for k in range(depth)) + "R1 a 0 1k\n" + \
        "".join(f".ends s{k}\n" for k in reversed(range(depth))) + ".end\n"
    with pytest.raises(NetlistError, match="nested more than 20 deep"):
        read_spice(text)


# ------------------------------------------------------------------------------------------ PWL r= / td=
@settings(max_examples=60, deadline=None, derandomize=True)
@given(times=st.lists(st.floats(1e-7, 1e-5), min_size=2, max_size=6), vals=st.lists(st.floats(-2, 2), min_size=7,
                                                                                       max_size=7),
       rk=st.integers(0, 5), td=st.sampled_from([0.0, 3e-7, 2e-6]), frac=st.floats(0, 1))
def test_repeating_pwl_is_its_first_period_shifted(times, vals, rk, td, frac):
    """For t past the list, value(t) = value(r + (t - td - r) mod P) of the undelayed list, P = t_last - r; before
    the list ends, the delayed list itself (SPICE's PWL r= td=)."""
    ts = list(np.cumsum(times))
    pts = [(0.0, vals[0])] + list(zip(ts, vals[1:len(ts) + 1]))
    rk = min(rk, len(pts) - 2)
    r = pts[rk][0]
    period = pts[-1][0] - r
    wave = PWL(pwl_points(pts, r, td, until=td + pts[-1][0] + 5 * period))
    base = PWL(pts)
    for n in range(1, 5):
        t = td + pts[-1][0] + (n - 1) * period + frac * period
        phase = r + ((t - td - r) % period)
        if abs(phase - r) < 1e-18 * period or abs(phase - pts[-1][0]) < 1e-12 * period:
            continue          # the corner itself (a jump may sit there): both sides are right
        assert wave.value(t) == pytest.approx(base.value(phase), abs=1e-9)
    inside = 0.999 * frac * pts[-1][0]       # within the first period (its end may hold the jump to the repeat)
    assert wave.value(td + inside) == pytest.approx(base.value(inside), abs=1e-9)
    long = pwl_points(pts, r, td, until=td + pts[-1][0] + 500 * period)
    assert all(b[0] >= a[0] for a, b in zip(long, long[1:])) and long[-1][0] >= td + pts[-1][0] + 500 * period


def test_pwl_repeat_beyond_the_point_budget_is_refused():
    with pytest.raises(NetlistError, match="<netlist>:2: PWL r=0 repeats"):
        read_spice("t\nV1 a 0 PWL(0 0 1p 1 2p 0) r=0\nR1 a 0 1k\n.tran 1n 1\n.end\n")


@pytest.mark.parametrize("card, what", [
    ("V1 a 0 PWL(0 0 1u 1) r=2u", "r=2e-06 must be one of the time points before the last"),
    ("V1 a 0 PWL(0 0 1u 1) td=-1u", "td=-1e-06 must be a finite delay"),
    ("V1 a 0 PWL(0 0 1u 1) r=0 r=0", "r= given twice"),
    ("V1 a 0 SIN(0 1 1k) r=0", "unexpected token 'r'"),
])
def test_bad_pwl_options_are_named(card, what):
    with pytest.raises(NetlistError, match=f"<netlist>:2: .*{what}"):
        read_spice(f"t\n{card}\nR1 a 0 1k\n.tran 1u 10u\n.end\n")


# ------------------------------------------------------------------------------------------ LTspice and co
def test_ltspice_tran_zero_is_refused_with_a_hint_and_backanno_ignored():
    nl = read_spice("* C:\\x.asc\nV1 N001 0 1\nR1 N001 0 1k\n.tran 10n 50u\n.backanno\n.end\n")
    assert nl.analyses[-1]["step"] == 1e-8 and nl.analyses[-1]["stop"] == 5e-5
    for bad, what in (("0 50u 0 10n", "step must be > 0, got 0 \\(LTspice's"), ("-1u 1m", "step must be > 0"),
                      ("1u inf", "'inf' is not a number")):
        with pytest.raises(NetlistError, match=f"<netlist>:4: .*{what}"):
            read_spice(f"t\nV1 a 0 1\nR1 a 0 1k\n.tran {bad}\n.end\n")


# ------------------------------------------------------------------------------------------ hostile decks
def test_shell_metacharacters_in_names_titles_and_paths_stay_text(tmp_path):
    folder = tmp_path / "a b;$(touch PWNED)`id`'\""
    folder.mkdir()
    (folder / "m$(x) q.inc").write_text(".model dq D(IS=1e-14)\n")
    deck = folder / "deck;rm -rf ~.cir"
    deck.write_text("""title $(touch PWNED) `id` "quoted" 'single' | & > /tmp/x
.include "m$(x) q.inc"
V1 in$x 0 1
R`id` in$x out|x&y 1k
D1 out|x&y 0 dq
.end
""")
    nl = read_spice(str(deck))
    text = write_spice(nl)
    for bad in ("$(", "`", "|", "\"", "'", ";", "&"):
        assert bad not in text.split("\n", 1)[1], bad      # only safe names reach the written cards
    assert nl.meta["net_names"]["in_x"] == "in$x" and nl.meta["net_names"]["out_x_y"] == "out|x&y"
    assert not any(p.name == "PWNED" for p in tmp_path.rglob("*"))
    assert not os.path.exists("PWNED")


def test_include_of_itself_and_of_a_loop_is_named(tmp_path):
    (tmp_path / "self.cir").write_text("t\n.include self.cir\nR1 a 0 1\n")
    with pytest.raises(NetlistError, match="self.cir:2: .include self.cir includes itself"):
        read_spice(str(tmp_path / "self.cir"))
    (tmp_path / "p.inc").write_text(".inc q.inc\n")
    (tmp_path / "q.inc").write_text("* q\n.lib p.inc\n")
    with pytest.raises(NetlistError, match="q.inc:2: .lib p.inc includes itself"):
        read_spice(f"t\n.include {tmp_path / 'p.inc'}\n.end\n")


@pytest.mark.parametrize("target", ["fifo", "/dev/stdin", "/dev/zero", "/proc/self/mem", "dir"])
def test_include_of_non_regular_files_never_blocks(tmp_path, target):
    if target == "fifo":
        os.mkfifo(tmp_path / "fifo")
        assert stat.S_ISFIFO(os.stat(tmp_path / "fifo").st_mode)
        target = str(tmp_path / "fifo")
    elif target == "dir":
        target = str(tmp_path)
    with pytest.raises(NetlistError, match=r"<netlist>:2: (.* is not a readable regular file|cannot read .*)"):
        read_spice(f"t\n.include {target}\nR1 a 0 1\n.end\n", base_dir=str(tmp_path))


@pytest.mark.parametrize("value, ok", [("1e308", True), ("1e-308", True), ("1e309", False), ("nan", False),
                                       ("-inf", False), ("{1e308*10}", False), ("{0/0}", False)])
def test_absurd_values_read_exactly_or_are_named(value, ok):
    text = f"t\nV1 a 0 1\nR1 a 0 {value}\nR2 a 0 1k\n.end\n"
    if ok:
        assert read_spice(text)["R1"].value == float(value)
    else:
        with pytest.raises(InputError, match="<netlist>:3"):
            read_spice(text)


def test_a_huge_value_resistor_is_an_open_circuit_and_a_tiny_one_a_named_error():
    nl = read_spice("t\nV1 a 0 1\nR1 a b 1k\nR2 b 0 1e308\n.end\n")
    assert solve_dc(nl).voltages["b"] == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(SingularCircuitError, match="singular MNA matrix"):      # 1e-300 ohm beside 1 kohm
        solve_dc(read_spice("t\nV1 a 0 1\nR1 a b 1k\nR2 b 0 1e-300\n.end\n"))


def test_a_deck_of_100k_cards_reads_completely(tmp_path):
    n = 100_000
    lines = ["ladder", "V1 n0 0 1"] + [f"R{k} n{k} n{k + 1} 1k" for k in range(n - 2)] + [f"R{n} n{n - 2} 0 1k",
                                                                                          ".op", ".end"]
    path = tmp_path / "big.cir"
    path.write_text("\n".join(lines) + "\n")
    nl = read_spice(str(path))
    assert nl.counts()["components"] == n and nl.counts()["nodes"] == n - 1
    dc = solve_dc(nl)
    # a series chain of n - 1 equal resistors: node k sits at 1 - k / (n - 1)
    assert dc.voltages[f"n{n // 2}"] == pytest.approx(1 - (n // 2) / (n - 1), rel=1e-9)


# ------------------------------------------------------------------------------------------ LTspice text details
def test_ltspice_micro_and_ohm_signs_and_utf16_files(tmp_path):
    nl = read_spice("t\nV1 a 0 1\nC1 a 0 4.7\u00b5\nR1 a 0 10k\u03a9\nL1 a 0 2\u03bcH\nR2 a 0 1\u2126\n.end\n")
    assert [c.value for c in nl.components] == [1.0, 4.7e-6, 1e4, 2e-6, 1.0]
    p = tmp_path / "draft.net"
    p.write_bytes("* C:\\draft.asc\r\nV1 N001 0 PULSE(0 1 0 1n 1n 1u 2u)\r\nC1 N001 0 1\u00b5\r\nR1 N001 0 1k\r\n"
                  ".tran 10n 4u\r\n.backanno\r\n.end\r\n".encode("utf-16"))
    nl = read_spice(str(p))
    assert nl["C1"].value == 1e-6 and nl.analyses[-1]["stop"] == 4e-6 and nl.nodes() == ["n001"]
    p.write_bytes(b"\xef\xbb\xbft\nV1 a 0 1\nR1 a 0 1k\n.end\n")
    assert read_spice(str(p)).title == "t"


def test_a_controller_defined_after_its_f_and_h_cards():
    nl = read_spice("fwd\nF1 0 o Vs 2\nH1 h 0 Vs 10\nR2 o 0 1k\nRh h 0 1k\nV1 a 0 1\nR1 a s 1k\nVs s 0 0\n.end\n")
    ckt = Circuit(nl)
    x = operating_point(ckt)
    assert x[ckt.index["o"]] == pytest.approx(2 * 1e-3 * 1e3) and x[ckt.index["h"]] == pytest.approx(10 * 1e-3)
    assert solve_dc(nl).voltages["o"] == pytest.approx(2.0)


@pytest.mark.parametrize("card, value", [("R1 a 0 1k\t$comment", 1e3), ("R1 a 0 2k $no space after", 2e3),
                                         ("R1 a 0 3k;x", 3e3), ("R$1 a 0 4k", 4e3)])
def test_comment_marks_after_white_space(card, value):
    nl = read_spice(f"t\nV1 a 0 1\n{card}\n.end\n")
    assert nl.components[1].value == value


def test_two_value_pulse_and_sin_read_as_sources():
    nl = read_spice("t\nV1 a 0 pulse(0 1)\nV2 b 0 sin(0.5 1)\nR1 a b 1k\nR2 b 0 1k\n.tran 1n 1u\n.end\n")
    assert nl["V1"].wave == ("PULSE", 0.0, 1.0) and nl["V2"].wave == ("SIN", 0.5, 1.0) and not nl["V1"].meta


def test_pyspice_writer_emits_the_f_and_h_cards_the_text_writer_does():
    from circuitqp.netlist.pyspice_writer import to_pyspice
    from circuitqp.netlist.spice import component_card
    nl = read_spice("fh\nV1 a 0 1\nR1 a s 1k\nVs s 0 0\nF1 0 o Vs 3\nR2 o 0 1k\nH1 h 0 Vs 2k\nRh h 0 1k\n.end\n")
    cards = [ln for ln in str(to_pyspice(nl)).splitlines() if ln[:1] in "FH"]
    assert cards == [component_card(nl["F1"]), component_card(nl["H1"])] == ["F1 0 o Vs 3.0", "H1 h 0 Vs 2000.0"]
