"""The flying board's deck (`deck.model_board_deck`): every digipot at its code with this board's drawn wiper
and end-to-end resistances, every DAC channel at its code; the deck reads back to the board's own circuit and
runs in ngspice to the same operating point."""
from __future__ import annotations

import re

import numpy as np
import pytest

from circuitqp.board.deck import model_board_deck
from circuitqp.board.design import mav_like_qp
from circuitqp.board.model import OPEN, Board, BoardConfig, dac_names
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.sim.mna import Circuit
from circuitqp.sim.ngspice_proc import run_deck_isolated
from circuitqp.sim.op import operating_point

SETTING = re.compile(r"^\* setting: (\S+) rheostat (\S+) code (\d+) of (\d+) R_W (\S+) ohm R_AB (\S+) ohm R (\S+) ohm")


@pytest.fixture(scope="module")
def flying():
    """(board, program, deck text): board seed 7, a MAV-shaped QP with an active CBF row."""
    cfg = BoardConfig()
    board = Board(cfg, seed=7)
    prog = board.program(*mav_like_qp(np.random.default_rng(0), cfg.h_design, cfg.n_dyn - 1, push=-8.0))
    return board, prog, model_board_deck(board, prog)


def _cards(text):
    return {ln.split()[0]: ln.split() for ln in text.splitlines() if ln and ln[0] not in "*.+"}


def test_digipots_at_their_codes(flying):
    board, prog, text = flying
    cards = _cards(text)
    lines = text.splitlines()
    codes = prog.code_dict(board.pot_names)
    seen = 0
    for name, code in codes.items():
        i = next(k for k, ln in enumerate(lines) if ln.startswith(name + " "))
        note = lines[i - 1]
        value = float(cards[name][3])
        assert value == board.pot_value(name, code)          # the board's rheostat at this code
        if code < 0:
            assert note.endswith(f"rheostat {name} TCON open {OPEN!r} ohm") and value == OPEN
            continue
        m = SETTING.match(note)
        assert m and m.group(2) == name and int(m.group(3)) == code
        steps, r_w, r_ab, r = int(m.group(4)), float(m.group(5)), float(m.group(6)), float(m.group(7))
        assert r_w == board.parts.r_wiper[name] and r_ab == board.parts.r_ab[name]   # drawn, not nominal
        assert r == pytest.approx(r_w + r_ab * code / steps, rel=1e-15) and r == value
        seen += 1
    assert seen >= 10 and any(c < 0 for c in codes.values())


def test_dac_channels_at_their_codes(flying):
    board, prog, text = flying
    cards = _cards(text)
    lines = text.splitlines()
    for name, code in zip(dac_names(board.cfg), prog.dac.tolist()):
        i = next(k for k, ln in enumerate(lines) if ln.startswith(name + " "))
        assert lines[i - 1].startswith(f"* setting: {board.cfg.dac.part} channel {name} code {int(code)} of "
                                       f"{2 ** board.cfg.dac.bits} ")
        assert float(cards[name][-1]) == board.fw.dac_volts(float(code))


def _op(nl):
    ckt = Circuit(nl)
    x = operating_point(ckt)
    return {n: float(x[i]) for i, n in enumerate(ckt.node_names())}


def test_reads_back_to_the_board_and_agrees_with_ngspice(flying):
    board, prog, text = flying
    nl = board.netlist_for(prog)
    mine = _op(nl)
    back = _op(read_spice(text, readout=False))
    inner = {n for n, k in nl.meta["net_class"].items() if k == "internal"}     # inside the op-amp subckts
    outer = [n for n in mine if n not in inner]
    assert len(outer) >= 80 and set(outer) <= set(back)
    assert max(abs(mine[n] - back[n]) for n in outer) <= 1e-12
    vec = run_deck_isolated(text, timeout=120)["vectors"]
    err = {n: abs(back[n] - float(np.ravel(vec[n])[0])) for n in back if n in vec}
    assert len(err) >= len(outer)
    worst = max(err, key=err.get)
    assert err[worst] < 1e-3, f"{worst} differs by {err[worst]:.3g} V"
