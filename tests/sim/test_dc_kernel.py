"""The ideal DC solver and the transient engines share one MNA kernel: ``PortSystem`` (the DC's port form) is
assembled from the same device stamps as ``Circuit``; its batched (per device class, vectorized) assembly equals the
per-device one; and solve_dc agrees with the device-stamped operating point of circuitqp.sim.op."""
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.errors import NetlistError
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.sim.dc import solve_dc
from circuitqp.sim.mna import Circuit, PortSystem
from circuitqp.sim.op import operating_point

MODELS = {"DI": ("D", {"IS": 1e-14, "N": 1e-4})}


@st.composite
def netlists(draw):
    """Random connected circuits of every kind the ideal DC accepts: a resistor spine from ground (so every node
    has a DC path), then R, G, V, I, E, L, C and D cards between random nets, in random order."""
    n = draw(st.integers(2, 7))
    nets = [f"n{k}" for k in range(n)]
    comps = [Component("R", f"RSP{k}", (nets[k], "0" if k == 0 else nets[k - 1]),
                       draw(st.floats(10.0, 1e5))) for k in range(n)]
    pick = st.sampled_from(nets + ["0"])
    for k in range(draw(st.integers(1, 14))):
        kind = draw(st.sampled_from("RRGVIELCDD"))
        a, b = draw(pick), draw(pick)
        if a == b:
            continue
        if kind in "RLC":
            comps.append(Component(kind, f"{kind}X{k}", (a, b), draw(st.floats(1e-6, 1e4))))
        elif kind in "VI":
            comps.append(Component(kind, f"{kind}X{k}", (a, b), draw(st.floats(-3.0, 3.0))))
        elif kind in "GE":
            comps.append(Component(kind, f"{kind}X{k}", (a, b, draw(pick), draw(pick)), draw(st.floats(-0.01, 0.01))))
        else:
            comps.append(Component("D", f"DX{k}", (a, b), model="DI"))
    perm = draw(st.permutations(list(range(len(comps)))))
    return Netlist(components=[comps[i] for i in perm], models=dict(MODELS))


def _maxabs(M) -> float:
    M = sp.csr_matrix(M)
    return float(np.abs(M.data).max()) if M.nnz else 0.0


def _same(a: PortSystem, b: PortSystem):
    assert a.nodes == b.nodes and list(a.bidx.items()) == list(b.bidx.items())
    assert [d.name for d in a.diodes] == [d.name for d in b.diodes]
    assert a.N == b.N and a.fixed_sources == b.fixed_sources
    assert (a.Y != b.Y).nnz == 0 and (a.B != b.B).nnz == 0
    assert np.array_equal(a.u, b.u)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(nl=netlists(), scale=st.sampled_from([1.0, 0.5]))
def test_batched_assembly_equals_the_per_device_assembly(nl, scale):
    """Law: the per-class batch stamps give the very matrices (entry for entry) of stamping device by device."""
    _same(PortSystem.from_netlist(nl, scale), PortSystem.from_netlist(nl, scale, batch=False))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(nl=netlists())
def test_port_form_is_the_transient_kernel_with_the_diodes_cut_out(nl):
    """Law: Y is the device-stamped G of circuitqp.sim.mna.Circuit (ideal diodes, any state) without the diode
    branch rows and columns, B the negated diode branch columns, u the DC excitation U w(0)."""
    ps = PortSystem.from_netlist(nl)
    ckt = Circuit(nl, diode="ideal")
    port = np.zeros(ckt.N, bool)
    for d in ckt.pl:
        port[d.find_branch()] = True
    keep = np.flatnonzero(~port)
    cols = [d.find_branch() for d in ckt.pl]
    G = sp.csr_matrix(ckt.G)
    assert ps.N == keep.size and [d.name for d in ps.diodes] == [d.name for d in ckt.pl]
    tol = 1e-14 * _maxabs(G)                   # the two assemblies may sum duplicate entries in another order
    assert _maxabs(ps.Y - G[keep][:, keep]) <= tol
    assert _maxabs(ps.B + G[keep][:, cols]) <= tol
    assert np.array_equal(ps.u, ckt.u(0.0)[keep])


def test_solve_dc_agrees_with_the_device_stamped_operating_point():
    """An NIC-free diode clamp network: the PL DC (Lemke on the port form) and the transient kernel's operating
    point (circuitqp.sim.op on Circuit) find the same voltages."""
    nl = Netlist(components=[
        Component("V", "V1", ("a", "0"), 2.0), Component("R", "R1", ("a", "b"), 1e3),
        Component("D", "D1", ("b", "c"), model="DI"), Component("V", "V2", ("c", "0"), 0.5),
        Component("R", "R2", ("b", "0"), 2e3), Component("E", "E1", ("e", "0", "b", "0"), 2.0),
        Component("R", "R3", ("e", "f"), 1e3), Component("D", "D2", ("0", "f"), model="DI"),
        Component("L", "L1", ("f", "g"), 1e-6), Component("R", "R4", ("g", "0"), 1e3),
        Component("C", "C1", ("g", "0"), 1e-9), Component("I", "I1", ("0", "g"), 1e-4)], models=dict(MODELS))
    r = solve_dc(nl)
    ckt = Circuit(nl, diode="ideal")
    x = operating_point(ckt)
    for n in ("a", "b", "c", "e", "f", "g"):
        assert r.voltages[n] == pytest.approx(x[ckt.index[n]], abs=1e-12)
    assert r.diode_on == {d.name: bool(d.state) for d in ckt.pl}
    assert r.currents["L1"] == pytest.approx(x[ckt.device("L1").find_branch()], abs=1e-15)


def test_unsupported_card_is_named():
    nl = Netlist(components=[Component("R", "R1", ("a", "0"), 1e3), Component("X", "X1", ("a", "0"), model="sub")])
    with pytest.raises(NetlistError, match="X1"):
        solve_dc(nl, check=False)


def test_elementwise_classes_are_stamped_as_batches_the_rest_per_device():
    """R, V and ideal-diode cards form one batch device each (their stamps are elementwise); current sources,
    whose ``sources()`` branches on the terminal indices, and a waveform source are stamped one by one."""
    from circuitqp.sim.mna import _batch_devices
    nl = Netlist(components=[Component("R", f"R{k}", (f"a{k}", "0"), 1e3 * (k + 1)) for k in range(3)]
                 + [Component("V", "V1", ("a0", "a1"), 1.0), Component("V", "V2", ("a2", "0"), 2.0),
                    Component("V", "V3", ("a1", "0"), 0.0, wave=("SIN", 0.0, 1.0, 1e3)),
                    Component("I", "I1", ("a0", "0"), 1e-3), Component("I", "I2", ("a1", "0"), 2e-3),
                    Component("D", "D1", ("a0", "a2"), model="DI"), Component("D", "D2", ("a1", "a2"), model="DI")],
                 models=dict(MODELS))
    devs = _batch_devices(nl)
    batched = sorted(tuple(np.atleast_1d(d.name).tolist()) for d, pos in devs if np.ndim(pos) == 1)
    single = sorted(d.name for d, pos in devs if np.ndim(pos) == 0)
    assert batched == [("D1", "D2"), ("R0", "R1", "R2"), ("V1", "V2")]
    assert single == ["I1", "I2", "V3"]
    _same(PortSystem.from_netlist(nl), PortSystem.from_netlist(nl, batch=False))
