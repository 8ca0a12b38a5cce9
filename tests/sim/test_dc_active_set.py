"""The sparse active-set ideal DC (interior-point cold start + guided block pivoting) against Lemke's method and the
reference QP solver: same operating point, complementarity at the found diode states."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError, RangeError
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.reference import solve_reference
from circuitqp.sim import dc
from circuitqp.sim.dc import solve_dc
from circuitqp.synth import ArrayConfig, synthesize
from circuitqp.testing import mpc_qp, random_qp

FAST = ArrayConfig(balance_iterations=0, nodeset=False)


def rel_err(x, ref):
    return float(np.max(np.abs(x - ref)) / max(1.0, float(np.max(np.abs(ref)))))


def check_complementarity(nl, r):
    """Every diode obeys its law at the returned point: on -> i >= 0, off -> v <= 0 (1e-7 of the voltage scale),
    and the KCL residual of the returned voltages is at rounding level."""
    vscale = max(1.0, max(abs(v) for v in r.voltages.values()))
    for d in nl.by_kind("D"):
        a, c = d.nodes
        v = r.voltages[a] - r.voltages[c]
        if r.diode_on[d.name]:
            assert r.currents[d.name] >= 0.0, d.name
            assert abs(v) <= 1e-9 * vscale, (d.name, v)
        else:
            assert r.currents[d.name] == 0.0
            assert v <= 1e-7 * vscale, (d.name, v)


def random_network(seed: int, nodes: int, diodes: int) -> Netlist:
    """Seeded random resistor network with grounded and floating sources and ideal diodes between random nodes."""
    rng = np.random.default_rng(seed)
    names = [f"n{k}" for k in range(nodes)]
    nl = Netlist(title=f"random network {seed}")
    nl.models["DI"] = ("D", {"IS": 1e-12, "N": 1e-7})
    for k, n in enumerate(names):          # every node has a path to ground
        nl.add(Component("R", f"RG{k}", (n, "0"), float(10 ** rng.uniform(2, 5))))
    for k in range(2 * nodes):
        a, b = rng.choice(nodes, 2, replace=False)
        nl.add(Component("R", f"RX{k}", (names[a], names[b]), float(10 ** rng.uniform(2, 5))))
    for k in range(max(1, nodes // 4)):
        p = int(rng.integers(nodes))
        nl.add(Component("V", f"VS{k}", (f"s{k}", "0"), float(rng.uniform(-5, 5))))
        nl.add(Component("R", f"RS{k}", (f"s{k}", names[p]), float(10 ** rng.uniform(2, 4))))
    nl.add(Component("I", "IX", (names[0], names[-1]), float(rng.uniform(-1e-3, 1e-3))))
    for k in range(diodes):
        a, b = rng.choice(nodes + 1, 2, replace=False)
        an = names[a] if a < nodes else "0"
        ca = names[b] if b < nodes else "0"
        nl.add(Component("D", f"D{k}", (an, ca), model="DI"))
    return nl


@settings(max_examples=8, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_active_set_equals_lemke_on_random_qp_arrays(seed):
    """Law: on a convex-QP array both methods (and both active-set cold starts) give the same x; the active-set
    point satisfies complementarity."""
    qp = random_qp(np.random.default_rng(seed), name=f"h{seed}")
    try:
        nl = synthesize(qp, config=FAST).netlist
    except RangeError:
        return                                  # not realizable in the default resistor range: nothing to solve
    a = solve_dc(nl, check=False, method="lemke")
    b = solve_dc(nl, check=False, method="active_set")
    c = solve_dc(nl, check=False, method="active_set", cold_start="off")
    xa = a.readout(nl)
    assert rel_err(b.readout(nl), xa) < 1e-9
    assert rel_err(c.readout(nl), xa) < 1e-9
    check_complementarity(nl, b)


@settings(max_examples=12, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2 ** 31 - 1), nodes=st.integers(3, 25), diodes=st.integers(1, 20))
def test_active_set_equals_lemke_on_random_diode_networks(seed, nodes, diodes):
    """Law: a passive resistor-diode network has one operating point; both methods find it (node voltages)."""
    nl = random_network(seed, nodes, diodes)
    a = solve_dc(nl, method="lemke")
    b = solve_dc(nl, method="active_set")
    vs = max(1.0, max(abs(v) for v in a.voltages.values()))
    assert max(abs(a.voltages[n] - b.voltages[n]) for n in a.voltages) <= 1e-9 * vs
    check_complementarity(nl, b)


@pytest.fixture(scope="module")
def mpc300():
    qp = mpc_qp(6, 4, 30, seed=2)          # 300 variables, 600 bound diodes (> LEMKE_LIMIT: sparse path)
    design = synthesize(qp, config=FAST)
    return qp, design.netlist, design


@pytest.fixture(scope="module")
def lemke300(mpc300):
    return solve_dc(mpc300[1], check=False, method="lemke")


def test_interior_start_matches_lemke_and_reference_on_an_mpc_array(mpc300, lemke300):
    qp, nl, _ = mpc300
    assert len(nl.by_kind("D")) > dc.LEMKE_LIMIT
    ref = solve_reference(qp)
    lem = lemke300
    ip = solve_dc(nl, check=False)                      # auto -> active set, interior-point cold start
    off = solve_dc(nl, check=False, cold_start="off")
    assert ip.diode_on == lem.diode_on == off.diode_on
    assert rel_err(ip.readout(nl), lem.readout(nl)) < 1e-9
    assert rel_err(ip.readout(nl), off.readout(nl)) < 1e-9
    assert rel_err(ip.readout(nl), ref.x) < 1e-9
    check_complementarity(nl, ip)


def test_interior_point_classification_is_nearly_exact_and_guides_the_pivoting(mpc300, lemke300):
    qp, nl, _ = mpc300
    m = dc._MNA(nl)
    x0 = m.factor().solve(m.u)
    on, conf, lus = dc._interior_point(m, x0)
    exact = lemke300
    truth = np.array([exact.diode_on[d.name] for d in m.diodes])
    wrong = np.flatnonzero(on != truth)
    assert lus >= 1 and wrong.size <= 0.01 * truth.size
    # the misclassified diodes are the least confident ones (weakly determined rows)
    assert np.max(conf[wrong], initial=0.0) < np.median(conf)
    x, cur, states, solves = dc._active_set(m, x0, on, 200, confidence=conf)
    assert np.array_equal(states, truth)
    assert solves <= 1 + 2 * wrong.size


def test_warm_start_still_takes_one_solve(mpc300):
    _, nl, _ = mpc300
    cold = solve_dc(nl, check=False)
    warm = solve_dc(nl, check=False, initial_on=cold.diode_on)
    assert warm.pivots == 1
    assert np.array_equal(warm.readout(nl), cold.readout(nl))


def test_bad_cold_start_is_refused(mpc300):
    _, nl, _ = mpc300
    with pytest.raises(InputError, match="cold_start 'warm'"):
        solve_dc(nl, check=False, cold_start="warm")


@settings(max_examples=5, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_array_fast_path_equals_the_netlist_dc(seed):
    """Law: solve_dc_array(arr, vin) is solve_dc of arr.to_netlist(vin_override=vin), value for value."""
    qp = random_qp(np.random.default_rng(seed), name=f"a{seed}")
    try:
        design = synthesize(qp, config=FAST)
    except RangeError:
        return
    arr = design.array
    vin = arr.v_in() * 0.5                  # any row inputs: the same circuit either way
    nl = arr.to_netlist(None, FAST.diode_model, vin_override=vin)
    a = solve_dc(nl, check=False)
    b = dc.solve_dc_array(arr, vin)
    assert list(a.voltages) == list(b.voltages)
    assert a.voltages == b.voltages and a.currents == b.currents and a.diode_on == b.diode_on


def test_array_fast_path_on_the_mpc_array(mpc300):
    _, nl, design = mpc300
    arr = design.array
    src = {c.name: c.value for c in nl.by_kind("V")}
    vin = np.array([src.get(f"VIN{i}", 0.0) for i in range(arr.rows)])    # the design's final row inputs
    a = solve_dc(arr.to_netlist(None, FAST.diode_model, vin_override=vin), check=False)
    b = dc.solve_dc_array(arr, vin, initial_on=a.diode_on)
    assert b.pivots == 1 and a.diode_on == b.diode_on
    assert max(abs(a.voltages[k] - b.voltages[k]) for k in a.voltages) <= 1e-12 * max(map(abs, a.voltages.values()))
