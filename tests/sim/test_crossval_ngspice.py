"""Native engine vs ngspice (PySpice shared library): waveforms agree within 1 mV on a common time grid.

ngspice runs with its internal step capped (tmax) so that both engines are at the accuracy compared; near-ideal
diodes (N = 1e-5) are ideal switches natively, a few microvolts of forward drop in ngspice."""
import numpy as np
import pytest

from circuitqp.netlist.ir import Component as K
from circuitqp.netlist.ir import Netlist
from circuitqp.realize import REFERENCE, Parasitics, realize
from circuitqp.sim import ngspice
from circuitqp.sim.transient import transient
from simcircuits import OPT, from_rest, opamp_circuits, random_qp, rc_netlist

TOL = 1e-3  # V


def agree(nl, step, stop, tmax=None, **kw):
    nat = transient(nl, step, stop, **kw)
    # the same circuit in both engines: without the writer's row-source trim for ngspice's diode drop
    # (synth meta["diode_trim"]), which the native engine does not apply
    from circuitqp.realize import copy_netlist
    same = copy_netlist(nl)
    same.meta["diode_trim"] = {}
    # .nodeset is an operating-point hint for the final inputs (synth); these runs start from rest, where it
    # only misleads ngspice (seed 1: "timestep too small" at 1 ns with it, fine without); the native engine
    # takes no hint
    same.meta["nodeset"] = {}
    ng = ngspice.run_transient(same, step, stop, tmax=tmax)
    assert np.allclose(nat.time, ng.time)
    assert set(nat.nodes) <= set(ng.nodes)
    err = {k: float(np.abs(nat.nodes[k] - ng.nodes[k]).max()) for k in nat.nodes}
    worst = max(err, key=err.get)
    assert err[worst] < TOL, f"{nl.title}: {worst} differs by {err[worst]:.3g} V"
    assert nat.completed
    return nat, ng


def test_rc_against_ngspice_and_analytic():
    nl = rc_netlist()
    nl.options = dict(OPT)
    nat, ng = agree(nl, 1e-8, 5e-6, tmax=1e-9)
    tau = 1e-6
    t = nat.time
    ana = np.where(t < 1e-9, (t - tau * (1 - np.exp(-t / tau))) / 1e-9,
                   1 - (1 - (1e-9 - tau * (1 - np.exp(-1e-9 / tau))) / 1e-9) * np.exp(-(t - 1e-9) / tau))
    assert np.abs(nat.node("out") - ana).max() < 1e-9
    assert np.abs(ng.node("out") - ana).max() < TOL


def test_rlc_against_ngspice():
    nl = Netlist(title="rlc", options=dict(OPT), components=[
        K("V", "V1", ("in", "0"), 0.0, wave=("PULSE", 0, 1, 0, 1e-9, 1e-9, 1, 2)),
        K("R", "R1", ("in", "a"), 20.0), K("L", "L1", ("a", "b"), 1e-6), K("C", "C1", ("b", "0"), 1e-9)])
    agree(nl, 2e-9, 3e-6, tmax=2e-10)


def test_shockley_rectifier_bdf_against_ngspice():
    nl = Netlist(title="rect_1n4148", options=dict(OPT), components=[
        K("V", "V1", ("in", "0"), 0.0, wave=("SIN", 0, 2, 1e5)),
        K("D", "D1", ("in", "out"), model="D1N4148"), K("R", "R1", ("out", "0"), 1e3),
        K("C", "C1", ("out", "0"), 100e-9)],
        models={"D1N4148": ("D", {"IS": 2.52e-9, "N": 1.752, "RS": 0.568})})
    nat, _ = agree(nl, 2e-8, 20e-6, tmax=2e-8)
    assert nat.engine == "native-bdf"
    assert nat.node("out").max() > 1.0   # the diode conducts: a real forward drop of ~0.6 V below the 2 V peak
    assert nat.node("out").max() < 1.6


def test_near_ideal_peak_detector_against_ngspice():
    nl = Netlist(title="peak", options=dict(OPT), components=[
        K("V", "V1", ("in", "0"), 0.0, wave=("SIN", 0, 1, 1e6)),
        K("D", "D1", ("in", "out"), model="DI"), K("R", "R1", ("out", "0"), 1e3),
        K("C", "C1", ("out", "0"), 1e-9)], models={"DI": ("D", {"IS": 1e-12, "N": 1e-5})})
    nat, _ = agree(nl, 1e-9, 4e-6, tmax=1e-9)
    assert nat.engine == "native-exact" and nat.counters["events"] >= 6


def test_pwm_aggressor_coupling_against_ngspice():
    from circuitqp.realize import Aggressor, add_parasitics
    nl = Netlist(title="pwm_coupling", options=dict(OPT), components=[
        K("V", "V1", ("in", "0"), 0.5), K("R", "R1", ("in", "v"), 10e3), K("C", "C1", ("v", "0"), 10e-12)])
    nl = add_parasitics(nl, Parasitics(aggressors=[Aggressor(["v"], 3.3, 200e3, 1e-12)]))
    nat, _ = agree(nl, 1e-9, 20e-6, tmax=1e-9)
    # the victim is kicked by C_c/(C_c + C) * 3.3 V at every edge, then recovers with tau = R (C + C_c)
    kick = nat.node("v").max() - 0.5
    assert 0.1 < kick <= 3.3 * 1e-12 / 11e-12 + 1e-6


@pytest.mark.parametrize("name,nl,step,stop,tmax", opamp_circuits(), ids=[c[0] for c in opamp_circuits()])
def test_opamp_circuits_against_ngspice(name, nl, step, stop, tmax):
    nat, _ = agree(nl, step, stop, tmax=tmax)
    if name == "integrator_saturating":
        assert nat.node("out").min() < -2.4          # clamped near the -2.5 V rail
        assert nat.counters["events"] >= 1
    if name == "nic_scs":
        # -10 kohm NIC fed through 1 kohm: V(p) = V(in) * (-10k) / (1k - 10k)
        k = int(round(2e-6 / step))
        assert nat.node("p")[k] == pytest.approx(0.2 * 10 / 9, rel=1e-3)


def test_mav_ideal_array_against_ngspice(mav_design, mav_reference):
    nl = from_rest(mav_design.netlist)
    nat, ng = agree(nl, 1e-9, 1e-6, tmax=1e-9)
    x = nat.readout(nl.readout)[:, -1]
    assert np.abs(x - mav_reference).max() < 1e-6
    assert np.abs(ng.readout(nl.readout)[:, -1] - mav_reference).max() < 1e-3


def test_mav_opamp_array_against_ngspice(mav_design, mav_reference):
    ref = REFERENCE
    par = Parasitics(c_variable=ref["c_variable"], c_row=ref["c_row"], c_nic=ref["c_nic"])
    nl = from_rest(realize(mav_design.netlist, "opamp", nic_comp=ref["nic_comp"], nic_margin=ref["nic_margin"],
                           nic_min_headroom=ref["nic_min_headroom"], parasitics=par))
    assert nl.meta["realization"]["nic_margin"]          # the reference strengthens the weak row's NIC
    nat, _ = agree(nl, 5e-7, 6e-4, tmax=5e-7)
    assert nat.stable
    x = nat.readout(nl.readout)[:, -1]
    assert np.abs(x - mav_reference).max() < 2e-3 * np.abs(mav_reference).max()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_ideal_arrays_against_ngspice(seed):
    """Same diode model in both engines (native Shockley/BDF, N from the netlist) within 1 mV; the exact
    piecewise-linear engine (ideal diodes) reaches the QP optimum."""
    from circuitqp.reference import solve_reference
    from circuitqp.synth import ArrayConfig, synthesize
    qp = random_qp(seed)
    # N = 1e-3: the .op default (N = 1e-5) is too stiff for ngspice's transient time-step control
    d = synthesize(qp, config=ArrayConfig(diode_model=("DQP", {"IS": 1e-12, "N": 1e-3})))
    nl = from_rest(d.netlist)
    nat, _ = agree(nl, 1e-9, 5e-7, tmax=1e-9, diode="shockley")
    assert nat.engine == "native-bdf"
    ex = transient(nl, 1e-9, 5e-7)
    assert ex.engine == "native-exact"
    assert np.abs(ex.readout(nl.readout)[:, -1] - solve_reference(qp).x).max() < 1e-6


def test_random_opamp_array_against_ngspice():
    from circuitqp.synth import synthesize
    d = synthesize(random_qp(0))
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    nl = from_rest(realize(d.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], parasitics=par))
    agree(nl, 5e-7, 3e-4, tmax=5e-7)
