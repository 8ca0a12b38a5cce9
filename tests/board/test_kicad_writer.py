"""The direct KiCad ``.net`` writer (``kicad.write_kicad``) against the SKiDL KiCad-8 writer it replaces
(``kicad._write_kicad_skidl``): same components, nets and nodes (parsed with sexpdata, an independent reader), and
the same bytes; KiCad's string escaping; a 200-variable board. Speed is measured by ``tools/bench_kicad.py``."""
from __future__ import annotations

import numpy as np
import pytest
import sexpdata
from hypothesis import given, settings, strategies as st

from circuitqp.board import kicad
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.synth import synthesize
from circuitqp.testing import mpc_qp, random_qp

from kicad_sexp import _kids, _one, _sym
from test_kicad import array_netlist, synth_netlist

#: a stranger's deck: quotes, backslashes, a command substitution and non-ASCII in the title and names (the SPICE
#: reader renames them; the title passes names.safe_text)
HOSTILE_DECK = """* "q" \\back\\slash (paren) $(touch PWNED)
V"1 n+1 0 0.5
Ra# n+1 out\\1 1k
R<b> out\\1 0 2.2k
R\\c out\\1 x"y 3.3k
Rd-\u00e9 x"y 0 4.7k
.end
"""


def parse(text: str) -> dict:
    """``comps``: ref -> (value, footprint, (lib, part), tstamp, fields); ``nets``: name -> set of (ref, pin,
    pintype); ``header``: (version, source, date); ``order``: refs and net names in file order."""
    tree = sexpdata.loads(text)
    assert _sym(tree[0]) == "export"
    design = _one(tree, "design")
    comps, nets, refs, names = {}, {}, [], []
    for c in _kids(_one(tree, "components"), "comp"):
        ref = _one(c, "ref")[1]
        assert ref not in comps, f"reference {ref} listed twice"
        refs.append(ref)
        lib = _one(c, "libsource")
        fields = tuple((_one(f, "name")[1], f[2] if len(f) > 2 else "") for f in _kids(_one(c, "fields"), "field"))
        comps[ref] = (_one(c, "value")[1], _one(c, "footprint")[1], (_one(lib, "lib")[1], _one(lib, "part")[1]),
                      _one(c, "tstamps")[1], fields)
    for code, n in enumerate(_kids(_one(tree, "nets"), "net"), 1):
        name = _one(n, "name")[1]
        assert name not in nets, f"net {name} listed twice"
        assert _one(n, "code")[1] == code
        names.append(name)
        nets[name] = {(_one(x, "ref")[1], _one(x, "pin")[1], _one(x, "pintype")[1]) for x in _kids(n, "node")}
    header = (_one(tree, "version")[1], _one(design, "source")[1], _one(design, "date")[1])
    return {"comps": comps, "nets": nets, "header": header, "order": (refs, names)}


def _board_nets(board) -> dict:
    return {n: {(r, p) for r, p in pins} for n, pins in board.nets().items()}


def _hostile_netlist(tmp_path):
    path = tmp_path / "stranger.cir"
    path.write_text(HOSTILE_DECK, encoding="utf-8")
    return read_spice(str(path), readout=False)


BOARDS = {
    "array_digipots_E96": (lambda tmp: array_netlist(), "E96"),
    "synth_small_E24": (lambda tmp: synth_netlist(), "E24"),
    "random_qp_n6_E192": (lambda tmp: synthesize(random_qp(np.random.default_rng(7), n=6, p=5, q=1)).netlist,
                          "E192"),
    "hostile_deck_E96": (_hostile_netlist, "E96"),
}


@pytest.mark.parametrize("name", sorted(BOARDS))
def test_direct_writer_equals_the_skidl_writer(tmp_path, name):
    make, series = BOARDS[name]
    board = kicad.build_board(make(tmp_path), series=series)
    direct, ref = kicad.write_kicad(board), kicad._write_kicad_skidl(board)
    a, b = parse(direct), parse(ref)
    assert a["comps"] == b["comps"]
    assert a["nets"] == b["nets"]
    assert a["header"] == b["header"]
    assert a["order"] == b["order"]
    # ... and the Board data itself: every part once, every net with its (ref, pin) nodes
    assert {r: c[:2] for r, c in a["comps"].items()} == {p.ref: (p.value, p.footprint) for p in board.parts}
    assert {n: {(r, p) for r, p, _ in nodes} for n, nodes in a["nets"].items()} == _board_nets(board)
    assert direct == ref                      # the same bytes: KiCad imports it exactly as before


def test_hostile_title_reaches_the_header_only_as_safe_text(tmp_path):
    board = kicad.build_board(_hostile_netlist(tmp_path))
    source = parse(kicad.write_kicad(board))["header"][1]
    assert source == "circuitqp: q back slash paren touch PWNED"


@pytest.mark.parametrize("text", ['a "quoted" value', "back\\slash\\", "two\nlines\r\n", '(x) ") (y', "\u00fcn\u00efc"])
def test_field_text_is_escaped_as_kicad_reads_it(text):
    """Board fields are safe by construction; the writer still round-trips any text (SKiDL's writer left a
    backslash unescaped and dropped line breaks)."""
    board = kicad.build_board(synth_netlist())
    before = parse(kicad.write_kicad(board))
    part = board.parts[0]
    part.fields["Function"] = text
    part.value = text
    after = parse(kicad.write_kicad(board))
    value, fp, lib, tstamp, fields = after["comps"][part.ref]
    assert value == text and dict(fields)["Function"] == text
    assert after["nets"] == before["nets"]
    assert {r: c for r, c in after["comps"].items() if r != part.ref} == \
        {r: c for r, c in before["comps"].items() if r != part.ref}


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.text(st.characters(blacklist_categories=("Cs",)), max_size=40))
def test_kicad_quote_round_trips(s):
    q = kicad.kicad_quote(s)
    assert "\n" not in q and "\r" not in q
    assert sexpdata.loads(f"(f {q})")[1] == s


def test_a_200_variable_board_writes_completely():
    """mpc_qp(6, 4, 20): 200 variables, ~7,750 parts (the SKiDL writer took 132 s on it under load)."""
    nl = synthesize(mpc_qp(6, 4, 20)).netlist
    board = kicad.build_board(nl, series="E96")
    assert len(board.parts) > 7000
    got = parse(kicad.write_kicad(board))
    assert {r: c[:2] for r, c in got["comps"].items()} == {p.ref: (p.value, p.footprint) for p in board.parts}
    assert {n: {(r, p) for r, p, _ in nodes} for n, nodes in got["nets"].items()} == _board_nets(board)
    assert all(len(nodes) >= 2 for nodes in got["nets"].values())
