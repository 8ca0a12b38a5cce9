"""Stability verdicts and fault reporting."""
import numpy as np
import pytest

from circuitqp.errors import InputError, NetlistError, SimulationError, SingularCircuitError, UnstableCircuitError
from circuitqp.netlist.ir import Component as K
from circuitqp.netlist.ir import Netlist
from circuitqp.realize import PREVIOUS_REFERENCE, REFERENCE, Parasitics, realize
from circuitqp.sim.mna import Circuit
from circuitqp.sim.stability import analyze, analyze_netlist
from circuitqp.sim.transient import BDFEngine, check_tran, operating_point, transient
from simcircuits import from_rest, rc_netlist

PAR = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])


def test_negative_resistor_on_capacitor_is_a_growing_mode():
    # C v' = +g v: one real eigenvalue g/C, reported with the net
    nl = Netlist(components=[K("G", "GN", ("a", "0", "a", "0"), -1e-3), K("C", "C1", ("a", "0"), 1e-9),
                             K("R", "R1", ("a", "0"), 2e3)])
    v = analyze_netlist(nl)
    assert not v.stable
    m = v.dominant()
    assert m["re"] == pytest.approx((1e-3 - 0.5e-3) / 1e-9, rel=1e-9)
    assert m["nets"] == ["a"]
    with pytest.raises(UnstableCircuitError) as exc:
        v.raise_if_unstable()
    assert exc.value.modes and exc.value.exit_code == 3


def test_ideal_array_with_row_capacitance_is_a_saddle(mav_design):
    """Parasitic C on the row nodes with ideal negative resistors: an unstable (positive real) mode on row nets."""
    nl = realize(mav_design.netlist, "ideal", parasitics=PAR)
    v = analyze_netlist(nl)
    assert not v.stable
    m = v.dominant()
    assert m["im"] == 0.0 and m["re"] > 0
    assert any(n.startswith(("c", "m")) for n in m["nets"])
    # and the transient reports it instead of a settled value
    res = transient(from_rest(nl), 1e-8, 2e-6)
    assert res.stable is False and res.settling_time is None and res.modes
    assert "diverged" in res.message or "UNSTABLE" in res.message


def test_reference_opamp_design_is_stable_and_scs_is_not(mav_design):
    ok = realize(mav_design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], parasitics=PAR)
    v = analyze_netlist(ok)
    assert v.stable and v.dynamic_order > 50
    assert v.dominant()["re"] < 0
    # the same NICs with the port at the non-inverting input: inactive rows leave the port open -> unstable
    # (nic_comp="auto" is defined for the ocs port only: the scs check uses the previous 1 nF compensation)
    bad = realize(mav_design.netlist, "opamp", nic_port="scs", nic_comp=PREVIOUS_REFERENCE["nic_comp"],
                  parasitics=PAR)
    vb = analyze_netlist(bad)
    assert not vb.stable
    assert any("n" in n for n in vb.dominant()["nets"])


def test_uncompensated_ocs_nic_with_port_capacitance_is_unstable(mav_design):
    nl = realize(mav_design.netlist, "opamp", nic_comp=0.0, parasitics=PAR)
    v = analyze_netlist(nl)
    assert not v.stable
    assert any(n.startswith("un") for n in v.dominant()["nets"])   # the NIC op-amps take part


def test_per_state_verdicts_differ():
    # a diode switches a negative resistor onto a capacitor: stable when off, unstable when on
    nl = Netlist(components=[K("V", "V1", ("in", "0"), 0.0), K("R", "R1", ("in", "a"), 1e3),
                             K("C", "C1", ("a", "0"), 1e-9), K("D", "D1", ("a", "b"), model="DI"),
                             K("G", "GN", ("b", "0", "b", "0"), -2e-3), K("R", "R2", ("b", "0"), 1e6)],
                 models={"DI": ("D", {"IS": 1e-12, "N": 1e-5})})
    ckt = Circuit(nl)
    off, on = analyze(ckt, states=(0,)), analyze(ckt, states=(1,))
    assert off.stable and not on.stable


def test_singular_matrix_names_the_floating_node():
    nl = Netlist(components=[K("V", "V1", ("a", "0"), 1.0), K("R", "R1", ("a", "0"), 1e3),
                             K("C", "C1", ("a", "f"), 1e-9), K("C", "C2", ("f", "0"), 1e-9)])
    with pytest.raises(SingularCircuitError, match="f"):
        operating_point(Circuit(nl))
    with pytest.raises(SingularCircuitError, match="f"):
        transient(nl, 1e-8, 1e-6)


def test_voltage_source_loop_is_named():
    nl = Netlist(components=[K("V", "V1", ("a", "0"), 1.0), K("V", "V2", ("a", "0"), 2.0),
                             K("R", "R1", ("a", "0"), 1e3)])
    with pytest.raises(SingularCircuitError):
        transient(nl, 1e-8, 1e-6)


@pytest.mark.parametrize("step,stop,start", [(0.0, 1e-6, 0.0), (-1e-9, 1e-6, 0.0), (1e-9, 0.0, 0.0),
                                             (1e-9, 1e-6, 2e-6), (1e-9, float("nan"), 0.0), (2e-6, 1e-6, 0.0)])
def test_nonsensical_tran_is_an_input_error(step, stop, start):
    with pytest.raises(InputError):
        check_tran(step, stop, start)
    with pytest.raises(InputError):
        transient(rc_netlist(), step, stop, start)


def test_tran_card_errors_from_the_reader():
    from circuitqp.netlist.spice_reader import read_spice
    with pytest.raises(NetlistError, match=":3:"):
        read_spice("t\nR1 a 0 1k\n.tran 0 1u\n")
    with pytest.raises(NetlistError, match="stop"):
        read_spice("t\nR1 a 0 1k\n.tran 1n 0\n")


def test_newton_non_convergence_reports_time_and_nets():
    nl = Netlist(components=[K("V", "V1", ("in", "0"), 0.0, wave=("PULSE", 0, 5, 1e-7, 1e-9, 1e-9, 1e-6, 2e-6)),
                             K("R", "R1", ("in", "a"), 1.0), K("D", "D1", ("a", "0"), model="DX"),
                             K("C", "C1", ("a", "0"), 1e-12)],
                 models={"DX": ("D", {"IS": 1e-14, "N": 1.0})})
    ckt = Circuit(nl)
    x0 = operating_point(ckt)
    eng = BDFEngine(ckt, maxit=1)       # one Newton iteration per step can never converge on the junction
    t = np.linspace(0, 1e-6, 101)
    with pytest.raises(SimulationError) as exc:
        eng.integrate(t, x0, np.arange(ckt.n_nets))
    msg = str(exc.value)
    assert "t = " in msg and "a" in msg.split("nets:")[1]


def test_missing_ngspice_gives_the_install_command(monkeypatch):
    from circuitqp.errors import NgspiceError
    from circuitqp.sim import ngspice
    monkeypatch.setenv("NGSPICE_LIBRARY_PATH", "/nonexistent/libngspice.so")
    with pytest.raises(NgspiceError, match="apt-get install"):
        ngspice._find_library()
