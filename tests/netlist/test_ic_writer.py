"""Initial conditions written by the SPICE writer (issue 10 item 4): ``IC=`` on C/L, ``.ic`` cards, ``uic`` and
tstart, honoured by the native engine and by ngspice for netlists built in memory (IR, not text)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.netlist.ir import Component as K
from circuitqp.netlist.ir import Netlist
from circuitqp.netlist.spice import write_spice
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.sim.ngspice_proc import run_transient_isolated
from circuitqp.sim.transient import transient

R, C = 1e3, 1e-9          # RC = 1 us
STEP, STOP = 1e-8, 5e-6
OPT = {"reltol": 1e-6, "vntol": 1e-9, "abstol": 1e-13}


def rc(ic_on_cap: bool) -> Netlist:
    """R from a 0 V source to `out`, C from `out` to ground; the 1 V start is IC= on C or a .ic on `out`."""
    cap = K("C", "C1", ("out", "0"), C, meta={"ic": 1.0} if ic_on_cap else {})
    nl = Netlist(title="rc ic", options=dict(OPT), components=[K("V", "V1", ("in", "0"), 0.0),
                                                                K("R", "R1", ("in", "out"), R), cap])
    if not ic_on_cap:
        nl.meta["ic"] = {"out": 1.0}
    return nl


def exact(t):
    return np.exp(-t / (R * C))


def test_writer_emits_ic_cards():
    deck = write_spice(rc(True), tran={"step": STEP, "stop": STOP, "uic": True})
    card = next(ln for ln in deck.splitlines() if ln.startswith("C1 "))
    assert card.split()[-1].upper() == "IC=1.0"
    assert ".tran" in deck and deck.splitlines()[-2].endswith(" uic")
    deck = write_spice(rc(False), tran={"step": STEP, "stop": STOP})
    assert [ln for ln in deck.splitlines() if ln.startswith(".ic")] == [".ic V(out)=1.0"]


def test_ic_cards_are_chunked_by_eight():
    nl = Netlist(title="chain", components=[K("V", "V1", ("n0", "0"), 1.0)])
    for k in range(19):
        nl.add(K("R", f"R{k}", (f"n{k}", f"n{k + 1}"), 1e3))
    nl.meta["ic"] = {f"n{k + 1}": 0.1 * k for k in range(19)}
    cards = [ln for ln in write_spice(nl).splitlines() if ln.startswith(".ic")]
    assert [ln.count("V(") for ln in cards] == [8, 8, 3]
    assert read_spice(write_spice(nl)).meta["ic"] == pytest.approx(nl.meta["ic"])


@pytest.mark.parametrize("how", ["cap_ic_uic", "dot_ic"])
def test_rc_initial_condition_both_engines(how):
    nl = rc(how == "cap_ic_uic")
    uic = how == "cap_ic_uic"
    nat = transient(nl, STEP, STOP, uic=uic)
    ng = run_transient_isolated(nl, STEP, STOP, uic=uic, timeout=60)
    for res in (nat, ng):
        v = np.asarray(res.nodes["out"])
        assert np.max(np.abs(v - exact(res.time))) < 1e-3, res.engine
        assert v[-1] < 0.01                      # it did decay: the IC was not a DC solution


def test_without_the_ic_writer_the_cap_stays_at_zero():
    """Control: the same RC with no IC stays at 0 V in ngspice, so the 1 V start above comes from the cards."""
    nl = rc(True)
    nl["C1"].meta = {}
    ng = run_transient_isolated(nl, STEP, STOP, uic=True, timeout=60)
    assert np.max(np.abs(ng.nodes["out"])) < 1e-9


def test_round_trip_ic_uic_tstart_tmax():
    nl = rc(True)
    nl.meta["ic"] = {"in": 0.0, "out": 0.5}
    nl.add(K("L", "L1", ("in", "x"), 1e-6, meta={"ic": 2e-3}))
    nl.add(K("R", "R2", ("x", "0"), 1e3))
    nl.analyses = [{"type": "tran", "step": STEP, "stop": STOP, "start": 1e-6, "tmax": 2e-9, "uic": True}]
    back = read_spice(write_spice(nl))
    assert back["C1"].meta["ic"] == 1.0 and back["L1"].meta["ic"] == 2e-3
    assert back.meta["ic"] == nl.meta["ic"]
    tr = [a for a in back.analyses if a["type"] == "tran"]
    assert len(tr) == 1
    assert {k: tr[0][k] for k in ("type", "step", "stop", "start", "tmax", "uic")} == nl.analyses[0]


@settings(max_examples=40, deadline=None)
@given(ics=st.dictionaries(st.sampled_from(["in", "out"]), st.floats(-10, 10, allow_nan=False), min_size=1),
       cap=st.floats(-5, 5, allow_nan=False), start=st.floats(0, 4e-6), uic=st.booleans())
def test_round_trip_property(ics, cap, start, uic):
    nl = rc(True)
    nl["C1"].meta["ic"] = cap
    nl.meta["ic"] = ics
    nl.analyses = [{"type": "tran", "step": STEP, "stop": STOP, "start": start, "uic": uic}]
    back = read_spice(write_spice(nl))
    assert back["C1"].meta["ic"] == cap          # repr() of a double reads back exactly
    assert back.meta["ic"] == ics
    tr = back.analyses[-1]
    assert (tr["start"], tr["uic"]) == (start, uic)
