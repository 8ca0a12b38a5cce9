"""circuitqp.sim.agreement: the native/ngspice agreement that certifies a waveform."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from circuitqp.sim.agreement import waveform_agreement
from circuitqp.sim.ngspice_proc import run_transient_isolated
from circuitqp.sim.result import TransientResult
from circuitqp.sim.transient import transient
from simcircuits import OPT, rc_netlist


def _res(t, **nodes):
    return TransientResult("test", np.asarray(t, float), {k: np.asarray(v, float) for k, v in nodes.items()})


def test_native_and_ngspice_rc_agree_and_a_wrong_capacitor_is_caught():
    nl = rc_netlist()
    nl.options = dict(OPT)
    nat = transient(nl, 1e-8, 5e-6)
    ng = run_transient_isolated(nl, 1e-8, 5e-6, tmax=1e-9, timeout=60)
    ag = waveform_agreement(nat, ng)
    assert ag.ok and ag.compared == 2 and ag.max_diff_v < 1e-3
    wrong = rc_netlist(c=1.05e-9)                       # a 5 % wrong time constant
    wrong.options = dict(OPT)
    bad = waveform_agreement(transient(wrong, 1e-8, 5e-6), ng)
    assert not bad.ok and bad.node == "out"
    # the largest difference of two RC responses with tau and 1.05 tau is at the rising edge's knee
    t = nat.time
    tau = 1e-6
    diff = np.abs(np.exp(-t / tau) - np.exp(-t / (1.05 * tau)))
    assert bad.max_diff_v == pytest.approx(diff.max(), rel=0.05)


@given(st.floats(1e-4, 10.0), st.floats(-5.0, 5.0), st.integers(5, 60))
def test_offset_beyond_tolerance_is_reported_where_it_is(offset, level, k):
    t = np.linspace(0.0, 1e-3, 61)
    v = level + np.sin(t * 1e4)
    w = v.copy()
    w[k] += offset
    ag = waveform_agreement(_res(t, a=v, b=v), _res(t, a=w, b=v), abs_tol=1e-3, rel_tol=0.0)
    assert ag.max_diff_v == pytest.approx(offset)
    assert ag.node == "a" and ag.time_s == pytest.approx(t[k])
    assert ag.ok == (offset <= 1e-3)


def test_different_grids_are_compared_by_interpolation_on_the_first():
    ta, tb = np.linspace(0, 1, 11), np.linspace(0, 1, 101)
    ag = waveform_agreement(_res(ta, x=2 * ta), _res(tb, x=2 * tb))
    assert ag.ok and ag.max_diff_v < 1e-12
    # the tolerance grows with the net's swing: 1 mV + 0.1 % of 200 V
    ag = waveform_agreement(_res(ta, x=200 * ta + 0.15), _res(tb, x=200 * tb))
    assert ag.tolerance_v == pytest.approx(1e-3 + 0.2) and ag.ok


def test_nothing_to_compare_is_an_error_not_an_agreement():
    t = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="no net"):
        waveform_agreement(_res(t, a=t), _res(t, b=t))
    with pytest.raises(ValueError, match="overlap"):
        waveform_agreement(_res(t, a=t), _res(t + 5, a=t))
    ag = waveform_agreement(_res(t, a=t, c=t), _res(t, a=t))
    assert ag.missing == ("c",) and ag.compared == 1


def test_a_nan_where_the_other_engine_has_a_value_fails():
    t = np.linspace(0, 1, 5)
    v = t.copy()
    v[2] = np.nan
    ag = waveform_agreement(_res(t, a=v), _res(t, a=t))
    assert not ag.ok and ag.time_s == pytest.approx(t[2])


def test_consistent_uic_start_holds_charges_and_solves_the_algebraic_rows():
    """circuitqp.sim.transient.consistent_uic_start: C_i x = q0_i on rows with capacitance, G_i x = u_i elsewhere;
    a capacitor across a voltage source (an IC the circuit cannot hold at t = 0) gives None."""
    from circuitqp.netlist.ir import Component as K
    from circuitqp.netlist.ir import Netlist
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.transient import consistent_uic_start, uic_state
    nl = Netlist(title="rlc", components=[K("L", "L1", ("a", "b"), 1e-3, meta={"ic": 0.0}),
                                          K("R", "R1", ("b", "c"), 5.0),
                                          K("C", "C1", ("c", "0"), 1e-6, meta={"ic": 1.0}),
                                          K("R", "R2", ("a", "0"), 1e-3)])
    ckt = Circuit(nl)
    x0, q0 = uic_state(ckt, nl)
    x = consistent_uic_start(ckt, q0)
    v = {n: x[ckt.index[n]] for n in ("a", "b", "c")}
    # no current in L1 at t = 0: none in R1 (b at c's 1 V) nor in R2 (a at 0 V)
    assert v["c"] == pytest.approx(1.0) and v["b"] == pytest.approx(1.0) and abs(v["a"]) < 1e-12
    bad = Netlist(title="c on v", components=[K("V", "V1", ("a", "0"), 2.0), K("C", "C1", ("a", "0"), 1e-9,
                                                                                 meta={"ic": 1.0})])
    ckt = Circuit(bad)
    assert consistent_uic_start(ckt, uic_state(ckt, bad)[1]) is None
