"""One branch-current naming across the engines (circuitqp.sim.result): ``i(<name>)`` natively, from ngspice
(converted from ``v1#branch`` at its boundary) and in DC results; the other spellings work as lookup aliases."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.netlist.ir import Component, Netlist
from circuitqp.sim.dc import solve_dc
from circuitqp.sim.ngspice_proc import run_transient_isolated
from circuitqp.sim.result import Branches, DCResult, TransientResult, branch_key
from circuitqp.sim.transient import transient

NAMES = st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,10}", fullmatch=True)


@settings(max_examples=40, suppress_health_check=[HealthCheck.too_slow])
@given(name=NAMES)
def test_every_spelling_maps_to_one_key(name):
    key = branch_key(name)
    assert key == f"i({name.lower()})"
    for alias in (name, name.upper(), f"{name.lower()}#branch", f"I({name.upper()})", key):
        assert branch_key(alias) == key
    b = Branches({f"{name}#branch": 1.5})
    assert list(b) == [key]
    assert b[name] == b[f"{name.lower()}#branch"] == b[key] == 1.5 and name in b and b.get(name.upper()) == 1.5
    with pytest.raises(KeyError):
        b[name + "x"]


def _rc():
    return Netlist(components=[
        Component("V", "V1", ("a", "0"), 0.0, wave=("PULSE", 0.0, 1.0, 1e-6, 1e-7, 1e-7, 1.0, 2.0)),
        Component("R", "R1", ("a", "b"), 1e3), Component("C", "C1", ("b", "0"), 1e-9)])


def test_native_and_ngspice_transients_name_the_source_current_the_same():
    nl = _rc()
    nat = transient(nl, 1e-7, 6e-6, branches=True, stability=False)
    ng = run_transient_isolated(nl, 1e-7, 6e-6, timeout=60)
    assert set(nat.branches) == set(ng.branches) == {"i(v1)"}
    assert np.array_equal(ng.branch("v1#branch"), ng.branches["i(v1)"])
    # the same physical current: V1 delivers (C1 charging through R1), SPICE sign: into the + terminal
    i_nat, i_ng = nat.branch("V1"), ng.branch("V1")
    assert np.max(np.abs(i_nat - i_ng)) <= 0.02 * np.max(np.abs(i_nat))
    assert np.min(i_nat) < -1e-4
    assert isinstance(nat.on_grid(nat.time[::2]).branches, Branches)


def test_dc_currents_use_the_same_naming():
    nl = Netlist(components=[Component("V", "V1", ("a", "0"), 2.0), Component("R", "R1", ("a", "b"), 1e3),
                             Component("D", "D1", ("b", "0"), model="DI")],
                 models={"DI": ("D", {"N": 1e-4})})
    r = solve_dc(nl)
    assert isinstance(r, DCResult) and set(r.currents) == {"i(v1)", "i(d1)"}
    assert r.currents["D1"] == pytest.approx(2e-3) and r.currents["v1#branch"] == pytest.approx(-2e-3)


def test_a_missing_branch_is_named():
    res = TransientResult(engine="x", time=np.zeros(1), nodes={}, branches={"i(v1)": np.zeros(1)})
    with pytest.raises(KeyError, match="v9"):
        res.branch("v9")
