"""The board deck's diodes, native vs ngspice: where the settled 1.8 mV came from and that it is gone.

Bisection (issue 13, session 5): on the settled `.op` deck of the 3-variable board the native engine with Shockley
diodes equals ngspice to < 1 uV, so the op-amp macro-model, the NICs and the deck writer are the same circuit in
both engines; the whole difference was the synthesis' near-ideal row diode (N = 1e-4, a 58 uV forward drop in
ngspice, an ideal switch natively), amplified ~30x by this problem into its multiplier nodes. The board's row
diodes now carry the flying board's N (`deck.ROW_DIODE_N`)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.qp import QP
from circuitqp.board.deck import ROW_DIODE_N, board_deck, board_netlist, sharpen_row_diodes
from circuitqp.devices.opamp import MacroBuilder, opamp_model
from circuitqp.netlist.ir import GROUND, Component, Netlist
from circuitqp.netlist.spice import fmt, write_spice
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.sim.mna import Circuit
from circuitqp.sim.ngspice_proc import run_deck_isolated, run_transient_isolated
from circuitqp.sim.op import operating_point
from circuitqp.sim.transient import transient
from circuitqp.synth import synthesize
from circuitqp.testing import random_qp

TOL = 1e-3          # V: the cross-validation tolerance (tests/sim/test_crossval_ngspice.py)


@pytest.fixture(scope="module")
def design():
    """The board of tests/cli/test_cli_synth_board.py (its problem file carries H, f and the rows, no bounds)."""
    qp = random_qp(np.random.default_rng(1), 3, 2, 1)
    return synthesize(QP(qp.H, qp.f, A_ineq=qp.A_ineq, b_ineq=qp.b_ineq, A_eq=qp.A_eq, b_eq=qp.b_eq, name="p"))


def _native_op(text: str, diode: str = "auto") -> dict:
    ckt = Circuit(read_spice(text, readout=False), diode=diode)
    x = operating_point(ckt)
    return {n: float(x[i]) for i, n in enumerate(ckt.node_names())}


def _ngspice_op(text: str) -> dict:
    vec = run_deck_isolated(text, timeout=60)["vectors"]
    return {k: float(np.ravel(v)[0]) for k, v in vec.items() if "#" not in k}


def _worst(a: dict, b: dict) -> tuple:
    d = {n: abs(a[n] - b[n]) for n in a if n in b}
    w = max(d, key=d.get)
    return w, d[w], len(d)


def _deck(design, synthesis_diodes: bool = False) -> str:
    """The settled (.op) board deck; ``synthesis_diodes``: with the synthesis' row-diode model, trim and nodeset
    (the deck before the board's own row diodes)."""
    nl = board_netlist(design.netlist)
    if synthesis_diodes:
        ideal = design.netlist
        nl.models = {**nl.models, "DQP": ideal.models["DQP"]}
        nl.meta["diode_trim"] = dict(ideal.meta["diode_trim"])
        nl.meta["nodeset"] = dict(ideal.meta["nodeset"])
    return board_deck(nl, design.netlist)


def test_settled_deck_native_equals_ngspice(design):
    """Native (ideal diodes) vs ngspice on the settled deck within 1 mV on every net."""
    text = _deck(design)
    assert f".model DQP D(IS=1e-12 N={fmt(ROW_DIODE_N)})" in text.splitlines()
    ng = _ngspice_op(text)
    w, err, n = _worst(_native_op(text), ng)
    assert n >= len(design.netlist.nodes())
    assert err < TOL, f"{w} differs by {err:.3g} V"


def test_the_row_diode_drop_was_the_discrepancy(design):
    """With the synthesis' N = 1e-4 on the row diodes the ideal native engine misses ngspice by more than 1 mV,
    while native Shockley diodes still equal ngspice: the row diodes' forward drop, nothing in the op-amps."""
    text = _deck(design, synthesis_diodes=True)
    ng = _ngspice_op(text)
    _, err_ideal, _ = _worst(_native_op(text), ng)
    _, err_shockley, _ = _worst(_native_op(text, diode="shockley"), ng)
    assert err_ideal > TOL
    assert err_shockley < 1e-6


def test_nic_alone_at_2v3_output_is_the_same_in_both_engines():
    """One OCS NIC (-1/11.3 mS, R1/R2 = 0.1) with its OPA2365 macro-model, port held at 2.118 V through 100 ohm
    so the op-amp output sits at ~2.33 V (row 3 of the board): native vs ngspice .op."""
    nl = Netlist("nic alone")
    g, rs, va = 1 / 883.468, 100.0, 2.1176
    nl.add(Component("V", "VA", ("s", GROUND), va * (1 - g * rs)))      # V(a) = va with the NIC's -g at a
    nl.add(Component("R", "RA", ("s", "a"), rs))
    mb = MacroBuilder(nl, opamp_model("OPA2365"))
    mb.nic("n3", "a", GROUND, g, ratio=0.1, r2=10e3)
    text = write_spice(nl)
    ng = _ngspice_op(text)
    nat = _native_op(text)
    assert 2.2 < ng["n3_o"] < 2.4
    w, err, _ = _worst(nat, ng)
    assert err < 1e-6, f"{w} differs by {err:.3g} V"
    w, err, _ = _worst(_native_op(text, diode="shockley"), ng)
    assert err < 1e-9, f"{w} differs by {err:.3g} V"


def test_board_netlist_sharpens_and_leaves_the_design_alone(design):
    ideal = design.netlist
    n0 = float(ideal.models["DQP"][1]["N"])
    nl = board_netlist(ideal)
    assert nl.models["DQP"][1]["N"] == ROW_DIODE_N and ideal.models["DQP"][1]["N"] == n0
    assert set(nl.meta["diode_trim"]) == set(ideal.meta["diode_trim"]) != set()
    again = sharpen_row_diodes(nl.copy())          # idempotent
    assert again.meta["diode_trim"] == nl.meta["diode_trim"] and again.models["DQP"] == nl.models["DQP"]


@settings(max_examples=25)
@given(n=st.floats(1e-10, 1e-5))
def test_sharpening_rescales_trim_and_nodeset_exactly(design, n):
    """The drop N Vt ln(1 + I/IS) is linear in N: trim and the cathode nodesets of conducting rows scale by
    N_new / N_old; anodes and non-conducting rows' cathodes keep their values."""
    ideal = design.netlist
    n0 = float(ideal.models["DQP"][1]["N"])
    nl = ideal.copy()
    nl.meta = {**ideal.meta, "nodeset": dict(ideal.meta["nodeset"]), "diode_trim": dict(ideal.meta["diode_trim"])}
    sharpen_row_diodes(nl, n)
    r = n / n0
    assert nl.models["DQP"][1]["N"] == n
    trim0, trim = ideal.meta["diode_trim"], nl.meta["diode_trim"]
    assert all(trim[k] == pytest.approx(v * r, rel=1e-12) for k, v in trim0.items())
    ns0, ns = ideal.meta["nodeset"], nl.meta["nodeset"]
    on = 0
    for d in (c for c in ideal.components if c.role == "diode"):
        a, k = d.nodes
        assert ns[a] == ns0[a]
        if ns0[a] > ns0[k]:
            on += 1
            assert ns[a] - ns[k] == pytest.approx((ns0[a] - ns0[k]) * r, rel=1e-6, abs=1e-15)
        else:
            assert ns[k] == ns0[k]
    assert on >= 1


def test_superdiode_board_has_no_diode_trim(design):
    """The trim compensates a row diode's junction drop; a superdiode board has none, so its row sources keep
    their ideal values (the synthesis trims row 0 by its diode's drop)."""
    assert design.netlist.meta["diode_trim"]
    nl = board_netlist(design.netlist, diodes="superdiode")
    assert nl.meta["diode_trim"] == {}
    text = board_deck(nl, design.netlist)
    for name in design.netlist.meta["diode_trim"]:
        card = next(ln for ln in text.splitlines() if ln.startswith(name + " "))
        assert float(card.split()[-1]) == design.netlist[name].value


def test_row_diode_n_is_the_flying_boards():
    from circuitqp.board.model import DIODE_MODEL
    assert ROW_DIODE_N == DIODE_MODEL[1]["N"]


def test_superdiode_deck_against_ngspice(design):
    """--diodes superdiode, from rest, 20 us: native vs ngspice within 1 mV on a common grid."""
    step, stop = 2e-7, 2e-5
    mem = board_netlist(design.netlist, diodes="superdiode", from_rest=True)
    text = board_deck(mem, design.netlist, tran={"step": step, "stop": stop})
    nat = transient(read_spice(text, readout=False), step, stop)
    ng = run_transient_isolated(text, step, stop, timeout=120)
    assert np.allclose(nat.time, ng.time)
    err = {k: float(np.abs(nat.nodes[k] - ng.nodes[k]).max()) for k in nat.nodes if k in ng.nodes}
    assert len(err) >= len(design.netlist.nodes())
    w = max(err, key=err.get)
    assert err[w] < TOL, f"{w} differs by {err[w]:.3g} V"


def test_superdiode_board_solves_the_qp(design):
    from circuitqp.reference import solve_reference
    nl = board_netlist(design.netlist, diodes="superdiode")
    res = transient(nl, 2e-7, 1e-4)
    x = res.readout(nl.readout)[:, -1]
    ref = solve_reference(design.qp).x
    assert np.abs(x - ref).max() < 1e-3 * max(1.0, np.abs(ref).max())
