"""Hypothesis strategies for adversarial SPICE decks, shared by tests/netlist/test_fuzz_spice.py and tools/fuzz.py.

Decks are drawn from a card grammar (every element and control card the reader knows plus unknown ones, hostile
numbers, expressions, names, parentheses, continuations, comments, unbalanced blocks, includes of missing files
and devices) and from line/byte mutations of valid decks."""
from __future__ import annotations

import re

from hypothesis import strategies as st

VALID_DECK = """fuzz base deck
.param rb=1k g={2/rb}
.func half(x) {x/2}
.subckt div a b params: r=1k
R1 a b {r}
R2 b 0 {half(r)}
.ends
V1 in 0 DC 1 PULSE(0 1 1n 1n 1n 5u 10u)
V2 s 0 SIN(0 1 1k)
I1 0 x EXP(0 1m 1u 1u 5u 1u)
R1 in out {rb}
R2 s 0 1k m=2
C1 out 0 1n IC=0.1
L1 out x 10u
R3 x 0 4.7k
Rn x 0 -20k
D1 x 0 dmod
.model dmod D(IS=1e-14 N=1.05 CJO=1p VJ=0.7 M=0.5 BV=50)
E1 y 0 out 0 2
G1 0 y out 0 1m
Ry y 0 1k
X1 out z div r=2k
.ic V(out)=0.5
.nodeset V(x)=0.1
.options reltol=1e-4 method=gear
.tran 1n 20u 0 1n uic
.control
tran 1n 10u
run
.endc
.end
"""
# a second base deck in the styles strangers bring: vendor macro with F/H sources, a nested definition, a repeating
# PWL, LTspice's ".tran 0 ..." and ".backanno"
STRANGER_DECK = """* vendor style
.SUBCKT AMP 1 2 3
.subckt stage a b
Rs a b 1k
Cs b 0 1n
.ends stage
VS1 1 4 0
F1 0 5 VS1 10
H1 6 0 VS1 1k
R4 4 2 1k
R5 5 0 1k
X1 6 3 stage
.ENDS AMP
V1 in 0 PWL(0 0 1u 1 2u 0) r=0 td=1u
XA in 0 out AMP
Rl out 0 10k
.tran 10n 20u 0 10n
.backanno
.end
"""
_NUMS = ["1", "0", "-1", "1k", "2.2u", "1meg", "10mil", "1e-3", "1e400", "-1e400", "nan", "inf", "1x2", "1e", ".5",
         "5.", "+3", "--1", "1e308k", "0.0", "1f", "{1+1}", "{rb*2}", "{1/0}", "{", "}", "'2*3'", "{half(4)}",
         "{x}", "{9^9^9}", "{sqrt(-1)}", "1T", "3p", "{(1)}", "{" + "(" * 50 + "1" + ")" * 50 + "}"]
_NAMES = ["a", "b", "0", "gnd", "in", "out", "x", "y", "n+1", "n.1", "A-B", "é", "node(1)", "v", "{a}", "=", "(",
          ")", "\"q\"", "x" * 80]
_KW = ["DC", "AC", "PULSE(", "PWL(", "SIN(", "EXP(", "SFFM(", "AM(", ")", "(", "=", "IC=", "m=", "tc=", "temp=",
       "POLY(1)", "VALUE", "uic", "params:", "r=", "off", "scale=", ",", "td=", "VS1", "L1"]
_DOT = [".op", ".tran", ".options", ".option", ".model", ".param", ".func", ".subckt", ".ends", ".control",
        ".endc", ".include", ".lib", ".endl", ".ic", ".nodeset", ".temp", ".global", ".print", ".end", ".ac",
        ".foo", ".inc", ".params", ".meas", ".backanno", ".ENDS"]
_ELEM = ["R1", "R2", "C1", "L1", "V1", "I1", "D1", "E1", "G1", "X1", "Q1", "M1", "K1", "B1", "Rx", "r_é", "1R", "F1",
         "H1", "VS1"]
_FILES = ["missing.inc", "/dev/zero", "/dev/null", ".", "/", "../x", "'q'", "\"\"", "/proc/self/status"]


@st.composite
def _card(draw):
    k = draw(st.integers(0, 9))
    tok = st.one_of(st.sampled_from(_NUMS), st.sampled_from(_NAMES), st.sampled_from(_KW))
    if k <= 4:
        head = draw(st.sampled_from(_ELEM))
        return " ".join([head] + draw(st.lists(tok, max_size=9)))
    if k <= 7:
        head = draw(st.sampled_from(_DOT))
        if head in (".include", ".inc", ".lib"):
            return " ".join([head, draw(st.sampled_from(_FILES))] + draw(st.lists(st.sampled_from(_NAMES), max_size=2)))
        if head == ".func":
            return f".func {draw(st.sampled_from(['f', 'g', 'sqrt', '1x']))}({draw(st.sampled_from(['x', 'x,y', '', '1']))}) " \
                   f"{draw(st.sampled_from(['{x*2}', '{f(x)}', '{y}', 'x+1', '{', '']))}"
        return " ".join([head] + draw(st.lists(tok, max_size=8)))
    if k == 8:
        return draw(st.sampled_from(["*", "+", ";", "$", "+ 1k", "* comment", "", "  ", "\t+x"])) + \
            draw(st.text(max_size=8))
    return draw(st.text(max_size=30))


def _mutate(draw, text: str, rounds: int) -> str:
    lines = text.splitlines()
    for _ in range(rounds):
        op = draw(st.integers(0, 6))
        if not lines:
            lines = [""]
        i = draw(st.integers(0, len(lines) - 1))
        if op == 0:
            del lines[i]
        elif op == 1:
            lines.insert(i, lines[i])
        elif op == 2:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == 3:
            toks = lines[i].split(" ")
            toks[draw(st.integers(0, len(toks) - 1))] = draw(st.sampled_from(_NUMS + _NAMES + _KW))
            lines[i] = " ".join(toks)
        elif op == 4:
            lines.insert(i, draw(_card()))
        elif op == 5:
            lines = lines[:i + 1]
        else:
            pos = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:pos] + draw(st.text(max_size=3)) + lines[i][pos:]
    return "\n".join(lines) + "\n"


@st.composite
def spice_deck(draw) -> str:
    """An adversarial deck (text)."""
    kind = draw(st.integers(0, 5))
    if kind == 5:     # mutations of the strangers' deck
        return _mutate(draw, STRANGER_DECK, draw(st.integers(0, 6)))
    if kind == 0:
        return "fuzz\n" + "\n".join(draw(st.lists(_card(), max_size=20))) + "\n"
    if kind == 1:
        return draw(st.text(max_size=300))
    if kind == 2:     # the valid structure with other numbers (mostly ordinary, sometimes hostile)
        num = st.one_of(st.floats(1e-3, 1e3).map(lambda v: f"{v:.4g}"), st.sampled_from(_NUMS))
        out = []
        for line in VALID_DECK.splitlines():
            if line[:1] in "RCLEG" and draw(st.integers(0, 3)) == 0:
                toks = line.split()
                k = draw(st.integers(3, len(toks) - 1))
                toks[k] = draw(num)
                line = " ".join(toks)
            out.append(line)
        return "\n".join(out) + "\n"
    return _mutate(draw, VALID_DECK, draw(st.integers(0 if kind == 3 else 1, 6)))


def read_and_use(text: str, folder: str) -> None:
    """What a user does with a deck: read it, write it back, read that again (same circuit), check it."""
    from circuitqp.netlist.spice import write_spice
    from circuitqp.netlist.spice_reader import read_spice
    nl = read_spice(text, base_dir=folder)
    out = write_spice(nl)
    back = read_spice(out, base_dir=folder)
    assert back.counts() == nl.counts(), f"round trip changed the circuit: {nl.counts()} -> {back.counts()}"
    nl.check()
