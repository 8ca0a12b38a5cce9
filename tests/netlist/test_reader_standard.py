"""Standard decks in (issue 10 items 4 and 8, issue 11 item 5): negative R, IC=, .ic, .tran tstart/tmax/uic,
.options, .param/{expr}/.func, .include/.lib, tran inside .control, EXP/SFFM/AM, diode junction parameters.
Where ngspice can say what a card means, the reader's interpretation is checked against stock ngspice."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.netlist.waveforms import from_wave
from circuitqp.errors import InputError, NetlistError
from circuitqp.netlist.spice import write_spice
from circuitqp.netlist.spice_expr import Evaluator
from circuitqp.netlist.spice_reader import parse_number, read_spice
from circuitqp.sim.dc import solve_dc
from circuitqp.sim.ngspice_proc import run_deck_isolated, run_op_isolated
from circuitqp.units import parse_quantity


def _op_ngspice(text):
    return run_op_isolated(text, timeout=30)


# ------------------------------------------------------------------------------------ negative R (item 8)
NEG_R = """negative resistor divider
V1 a 0 DC 1
R1 a b 1k
R2 b 0 3k
R3 b 0 -6k
.op
.end
"""


def test_negative_r_card_is_the_negative_conductance_ngspice_simulates():
    nl = read_spice(NEG_R)
    g = nl["GR3"]
    assert g.kind == "G" and g.nodes == ("b", "0", "b", "0") and g.role == "negres"
    assert g.value == pytest.approx(-1 / 6e3) and g.meta["spice_name"] == "R3"
    ours = solve_dc(nl).voltages["b"]
    theirs = _op_ngspice(NEG_R)["b"]                 # ngspice reads the original R card
    assert ours == pytest.approx(theirs, rel=1e-9)
    # written back (as G a b a b -g) ngspice gives the same point again
    assert _op_ngspice(write_spice(nl))["b"] == pytest.approx(theirs, rel=1e-9)


@pytest.mark.parametrize("card,match", [("R1 a 0 0", "value is 0"), ("C1 a 0 -1n", "negative C"),
                                        ("L1 a 0 -1u", "negative L"), ("R1 a 0 1k ic=1", "C and L only"),
                                        ("R1 a 0 1k tc=1e-3 temp=50", "temperature"),
                                        ("R1 a 0 1k m=0", "multiplier"), ("R1 a 0 1k foo=2", "unexpected")])
def test_refused_passive_cards_name_the_line(card, match):
    with pytest.raises(NetlistError, match=rf"<netlist>:3: .*{match}"):
        read_spice(f"t\nV1 a 0 1\n{card}\n")


def test_multiplier_and_scale_follow_ngspice():
    deck = "m and scale\nV1 a 0 DC 1\nR1 a b 1k m=2\nR2 b 0 1k scale=3\n.op\n.end\n"
    nl = read_spice(deck)
    assert nl["R1"].value == pytest.approx(500.0) and nl["R2"].value == pytest.approx(3000.0)
    assert solve_dc(nl).voltages["b"] == pytest.approx(_op_ngspice(deck)["b"], rel=1e-9)


# ------------------------------------------------------------------------------------ IC, .ic, .tran, .options
def test_initial_conditions_tran_fields_and_options():
    nl = read_spice("""ic deck
V1 a 0 DC 1
R1 a b 1k
C1 b 0 1n IC=0.5
L1 b c 1u ic = 2m
R2 c 0 1
.ic V(b)=0.25 v(c)=0
.options reltol=1e-4 method=gear noacct
.tran 1n 10u 2u 5n uic
.end
""")
    assert nl["C1"].meta["ic"] == 0.5 and nl["L1"].meta["ic"] == pytest.approx(2e-3)
    assert nl.meta["ic"] == {"b": 0.25, "c": 0.0}
    assert nl.analyses == [{"type": "tran", "step": 1e-9, "stop": 1e-5, "start": 2e-6, "tmax": 5e-9, "uic": True}]
    assert nl.options == {"reltol": 1e-4, "method": "gear", "noacct": 1}
    text = write_spice(nl)
    assert ".tran 1e-09 1e-05 2e-06 5e-09 uic" in text


def test_tran_inside_a_control_block_is_an_analysis_and_nothing_runs():
    nl = read_spice("t\nV1 a 0 1\nR1 a 0 1k\n.control\nshell touch PWNED\ntran 1u 1m 0 uic\nrun\n.endc\n.end\n")
    assert nl.analyses == [{"type": "tran", "step": 1e-6, "stop": 1e-3, "start": 0.0, "uic": True}]


# ------------------------------------------------------------------------------------ .param, {expr}, .func
PARAM_DECK = """params
.param rbase = 1k  gain={2*rbase}  half='rbase/2'
.func par(x, y) {x*y/(x+y)}
.param rp = {par(gain, 2k)} vin=sqrt(4)*0.5
V1 a 0 DC {vin}
R1 a b {gain}
R2 b 0 {rp + half}
R3 b 0 rbase
.op
.end
"""


def test_param_expressions_and_func_match_ngspice():
    nl = read_spice(PARAM_DECK)
    assert nl["R1"].value == 2000.0 and nl["R2"].value == pytest.approx(1000.0 + 500.0)
    assert nl["R3"].value == 1000.0 and nl["V1"].value == 1.0
    assert solve_dc(nl).voltages["b"] == pytest.approx(_op_ngspice(PARAM_DECK)["b"], rel=1e-9)


def test_subcircuit_parameters_defaults_and_overrides():
    deck = """sub params
.subckt div in out params: rt=1k rb={2*rt}
R1 in out {rt}
R2 out 0 {rb}
.ends
V1 a 0 DC 3
X1 a b div
X2 a c div rt=2k
.op
.end
"""
    nl = read_spice(deck)
    assert nl["Rx1_1"].value == 1000.0 and nl["Rx1_2"].value == 2000.0
    assert nl["Rx2_1"].value == 2000.0 and nl["Rx2_2"].value == 4000.0
    ours = solve_dc(nl).voltages
    theirs = _op_ngspice(deck)
    assert ours["b"] == pytest.approx(theirs["b"], rel=1e-9) and ours["c"] == pytest.approx(theirs["c"], rel=1e-9)


@pytest.mark.parametrize("expr,match", [
    ("{__import__('os').system('touch PWNED')}", "not allowed|unknown|unsupported"),
    ("{open('x')}", "not allowed|unknown function"), ("{1/0}", "cannot be evaluated"),
    ("{9^9^9}", "cannot be evaluated|not finite"), ("{(1,2)}", "unsupported"), ("{a.b}", "unsupported|parse"),
    ("{x}", "unknown parameter"), ("{" + "(" * 300 + "1" + ")" * 300 + "}", "parse|deep"),
    ("{1 ? 2 : 3}", "ternary"), ("{sqrt(-1)}", "cannot be evaluated"), ("{[1]}", "not allowed"),
    ("{lambda: 1}", "not allowed|parse|unsupported"), ("{1 if 1 else 2}", "unsupported|parse")])
def test_hostile_expressions_are_refused_with_the_line(expr, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(NetlistError, match=rf"<netlist>:3: .*({match})"):
        read_spice(f"t\nV1 a 0 1\nR1 a 0 {expr}\n")
    assert not (tmp_path / "PWNED").exists()


def test_recursive_func_is_bounded():
    with pytest.raises(NetlistError, match="nested more than"):
        read_spice("t\n.func f(x) {f(x)+1}\nV1 a 0 1\nR1 a 0 {f(1)}\n")


# ------------------------------------------------------------------------------------ .include / .lib
def test_include_and_lib_relative_to_the_deck(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "parts.lib").write_text(
        "* lib\n.lib fast\n.model dfast D(IS=1e-12 CJO=2p VJ=0.7 M=0.5 FC=0.5 TT=5n BV=50 IBV=1e-10 RS=10)\n"
        ".endl\n.lib slow\n.model dslow D(IS=1e-15)\n.endl\n")
    (tmp_path / "models" / "load.inc").write_text("* load\nRload b 0 {rl}\n.include nested.inc\n")
    (tmp_path / "models" / "nested.inc").write_text("Cload b 0 1n\n")
    deck = tmp_path / "top.cir"
    deck.write_text("top\n.param rl=2k\n.lib models/parts.lib fast\n.include 'models/load.inc'\n"
                    "V1 a 0 1\nR1 a b 1k\nD1 b 0 dfast\n.op\n.end\n")
    nl = read_spice(str(deck))
    assert nl["Rload"].value == 2000.0 and nl["Cload"].value == 1e-9
    assert set(nl.models) == {"dfast"}
    assert nl.models["dfast"][1] == {"IS": 1e-12, "CJO": 2e-12, "VJ": 0.7, "M": 0.5, "FC": 0.5, "TT": 5e-9,
                                     "BV": 50.0, "IBV": 1e-10, "RS": 10.0}


def test_include_loops_missing_files_and_devices_are_refused(tmp_path):
    (tmp_path / "a.inc").write_text(".include b.inc\n")
    (tmp_path / "b.inc").write_text(".include a.inc\n")
    (tmp_path / "top.cir").write_text("t\n.include a.inc\n")
    with pytest.raises(NetlistError, match="includes itself|nested more than"):
        read_spice(str(tmp_path / "top.cir"))
    for target, match in (("missing.inc", "not a readable regular file"), ("/dev/zero", "not a readable"),
                          (str(tmp_path), "not a readable")):
        (tmp_path / "bad.cir").write_text(f"t\n.include {target}\n")
        with pytest.raises(NetlistError, match=rf"bad.cir:2: .*{match}"):
            read_spice(str(tmp_path / "bad.cir"))


# ------------------------------------------------------------------------------------ EXP / SFFM / AM
WAVE_DECK = """waves
V1 a 0 EXP(0.1 1 1m 0.5m 3m 1m)
R1 a 0 1k
V2 b 0 SFFM(0.5 2 1k 3 100)
R2 b 0 1k
V3 c 0 AM(1.5 0.3 100 1k 1m)
R3 c 0 1k
.tran 10u 6m
.end
"""


def test_exp_sffm_am_sources_match_ngspice():
    nl = read_spice(WAVE_DECK)
    assert nl["V1"].wave == ("EXP", 0.1, 1.0, 1e-3, 5e-4, 3e-3, 1e-3) and nl["V1"].value == 0.1
    assert nl["V2"].wave[0] == "SFFM" and nl["V3"].wave[0] == "AM" and nl["V3"].value == 0.0
    vec = run_deck_isolated(WAVE_DECK, timeout=60)["vectors"]
    t = np.real(vec["time"])
    for src, node in (("V1", "a"), ("V2", "b"), ("V3", "c")):
        c = nl[src]
        w = from_wave(c.wave, c.value, 1e-5, 6e-3)
        ref = np.real(vec[node] if node in vec else vec[f"v({node})"])
        assert np.max(np.abs(w.values(t) - ref)) < 1e-6 * max(1.0, np.max(np.abs(ref)))
    # the writer writes them back and ngspice reads the same waveforms
    vec2 = run_deck_isolated(write_spice(nl), timeout=60)["vectors"]
    assert np.max(np.abs(np.interp(t, np.real(vec2["time"]), np.real(vec2["b"])) - np.real(vec["b"]))) < 1e-3


def test_waveform_terms_reproduce_values_and_slopes():
    rng = np.random.default_rng(7)
    for wave in (("EXP", 0.1, 1.0, 1e-3, 5e-4, 3e-3, 1e-3), ("SFFM", 0.5, 2.0, 1e3, 3.0, 100.0),
                 ("AM", 1.5, 0.3, 100.0, 1e3, 1e-3)):
        w = from_wave(wave, None, 1e-5, 6e-3)
        for _ in range(40):
            ta = rng.uniform(0, 6e-3)
            tb = ta + 1e-4
            if w.breakpoints(ta, tb):
                continue
            t = ta + rng.uniform(0, 1e-4)

            def ev(order):
                return np.real(sum(c * (t - ta) ** p * np.exp(mu * (t - ta)) for c, p, mu in w.terms(ta, tb, order)))
            assert ev(0) == pytest.approx(w.value(t), abs=1e-9)
            h = 1e-8
            assert ev(1) == pytest.approx((w.value(t + h) - w.value(t - h)) / (2 * h), rel=1e-5, abs=1e-3)


# ------------------------------------------------------------------------------------ numbers
@pytest.mark.parametrize("text,want", [("1u", 1e-6), ("2.5meg", 2.5e6), ("10k", 1e4), ("4.7kohm", 4700.0),
                                       ("1e-3", 1e-3), (" 3 ", 3.0), ("10mil", 254e-6), (2, 2.0)])
def test_parse_quantity(text, want):
    assert parse_quantity(text, "--step") == pytest.approx(want, rel=1e-15)


@pytest.mark.parametrize("text", ["", "abc", "1x2", "nan", "inf", "1e999", "1e400k", True, "--1"])
def test_parse_quantity_names_the_option(text):
    with pytest.raises(InputError, match="--step"):
        parse_quantity(text, "--step")


def test_parse_number_refuses_overflow():
    with pytest.raises(NetlistError, match="range"):
        parse_number("1e308k", "x")


# ------------------------------------------------------------------------------------ the evaluator's law
_SUFFIXES = {"": 1.0, "k": 1e3, "meg": 1e6, "m": 1e-3, "u": 1e-6, "n": 1e-9, "p": 1e-12}


@st.composite
def _expr(draw, depth=0):
    """(text, value) of a random arithmetic expression over SPICE numbers and two parameters."""
    if depth > 3 or draw(st.integers(0, 2)) == 0:
        kind = draw(st.integers(0, 2))
        if kind == 0:
            mant = draw(st.integers(1, 999))
            suf = draw(st.sampled_from(sorted(_SUFFIXES)))
            return f"{mant}{suf}", parse_number(f"{mant}{suf}")
        if kind == 1:
            return "ra", 2.5
        return "rb", -0.75
    a, va = draw(_expr(depth + 1))
    b, vb = draw(_expr(depth + 1))
    op = draw(st.sampled_from(["+", "-", "*", "/", "max", "abs"]))
    if op == "/" and vb == 0:
        op = "+"
    if op == "max":
        return f"max({a}, {b})", max(va, vb)
    if op == "abs":
        return f"abs({a})", abs(va)
    val = {"+": va + vb, "-": va - vb, "*": va * vb, "/": va / vb if vb else 0.0}[op]
    return f"({a} {op} {b})", val


@settings(max_examples=200, deadline=None, derandomize=True)
@given(e=_expr())
def test_expressions_evaluate_like_floating_point_arithmetic(e):
    text, want = e
    got = Evaluator({"ra": 2.5, "rb": -0.75}).evaluate(text, "t")
    assert got == pytest.approx(want, rel=1e-12, abs=1e-300)
    # and the same value arrives on an element card through {expr}
    nl = read_spice(f"t\n.param ra=2.5 rb=-0.75\nV1 a 0 DC {{{text}}}\nR1 a 0 1k\n")
    assert nl["V1"].value == pytest.approx(want, rel=1e-12, abs=1e-300)
