"""Index-2 circuits: node voltages that are algebraic multipliers of capacitive nets (an ideal negative resistor
cancelling its row's resistors exactly, no capacitance on the row)."""
import numpy as np
import pytest

from circuitqp.errors import SingularCircuitError
from circuitqp.netlist.ir import Component as K
from circuitqp.netlist.ir import Netlist
from circuitqp.realize import Parasitics, realize
from circuitqp.sim.mna import Circuit, HigherIndexError
from circuitqp.sim.stability import analyze_netlist
from circuitqp.sim.transient import transient
from simcircuits import from_rest

R, C, I1 = 1e3, 1e-9, 1e-3


def index2_netlist(g=2.0 / R):
    """z1, z2 with C to ground, R from each to c, -g from c to ground (g = 2/R: the conductances at c cancel),
    DC current I1 into z1. The constraint z1 + z2 = 0 holds; d = z1 - z2 obeys C d' + d/R = I1."""
    return Netlist(title="index2", components=[
        K("C", "C1", ("z1", "0"), C), K("C", "C2", ("z2", "0"), C),
        K("R", "R1", ("z1", "c"), R), K("R", "R2", ("z2", "c"), R),
        K("G", "GN", ("c", "0", "c", "0"), -g), K("I", "I1", ("0", "z1"), I1)])


def test_exact_reduction_reports_index_2_naming_the_nets():
    ckt = Circuit(index2_netlist())
    with pytest.raises(HigherIndexError) as exc:
        ckt.reduce()
    assert exc.value.nets == ["c"]
    assert set(exc.value.coupled) <= {"z1", "z2"} and exc.value.coupled
    assert "index-2" in str(exc.value) and "c" in exc.value.nets
    with pytest.raises(HigherIndexError):
        transient(index2_netlist(), 1e-8, 1e-5, method="exact", uic=True)


def test_auto_falls_back_to_bdf_and_matches_the_analytic_solution():
    res = transient(index2_netlist(), 2e-8, 6e-6, uic=True)
    assert res.engine == "native-bdf" and "index 2" in res.counters["fallback"]
    t = res.time
    d = I1 * R * (1.0 - np.exp(-t / (R * C)))             # z1 - z2, zero state at t = 0
    z1, z2, c = res.nodes["z1"], res.nodes["z2"], res.nodes["c"]
    assert np.abs(z1 + z2).max() < 1e-9                    # the algebraic constraint
    assert np.abs((z1 - z2) - d)[5:].max() < 5e-3 * I1 * R  # BDF2 at 2e-8 s steps (tau = 1e-6 s)
    assert np.abs(c[5:] + I1 * R / 2).max() < 1e-6 * I1 * R
    # the pencil verdict: the one finite mode -1/(RC) on the difference z1 - z2
    assert res.stable
    v = analyze_netlist(index2_netlist())
    assert v.dynamic_order == 1
    assert v.dominant()["re"] == pytest.approx(-1.0 / (R * C), rel=1e-8)
    assert set(v.dominant()["nets"]) >= {"z1", "z2"}


def test_floating_node_is_still_reported_as_floating():
    # net f is reached only through a current source: its voltage is undetermined, not a multiplier
    nl = Netlist(components=[K("V", "V1", ("a", "0"), 1.0), K("R", "R1", ("a", "b"), 1e3),
                             K("C", "C1", ("b", "0"), 1e-9), K("I", "I1", ("b", "f"), 1e-3)])
    with pytest.raises(SingularCircuitError) as exc:
        Circuit(nl).reduce()
    assert not isinstance(exc.value, HigherIndexError)
    assert "f" in str(exc.value)


def test_ideal_mav_array_with_variable_capacitance_only(mav_design):
    """The case that raised a bare singular-matrix error: now BDF2 settles it to the QP solution."""
    nl = from_rest(realize(mav_design.netlist, "ideal", parasitics=Parasitics(c_variable=5e-12)))
    with pytest.raises(HigherIndexError) as exc:
        Circuit(nl).reduce()
    assert {"c12", "c13", "c14", "c15"} <= set(exc.value.nets)     # the equality rows of the MAV QP
    res = transient(nl, 1e-7, 2e-5)
    assert res.engine == "native-bdf" and res.stable
    x = res.readout(nl.readout)[:, -1]
    assert np.abs(x - mav_design.solve_ideal()).max() < 1e-4
