"""circuitqp.sim.reduce: one reduction algorithm over dense or sparse matrices. Laws: both backends give the same
reduced system, and that system solves the MNA equations C x' + G x = U w exactly (every branch current
reconstructed)."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.errors import SingularCircuitError
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.sim.mna import Circuit
from circuitqp.sim.reduce import HigherIndexError, reduce_descriptor

MODELS = {"DI": ("D", {"IS": 1e-14, "N": 1e-4})}


@st.composite
def circuits(draw):
    """Random RC networks with a V source, VCVS, inductors and ideal diodes in random states (index 1: every
    net has a capacitor to ground or a resistor path)."""
    n = draw(st.integers(2, 6))
    nets = [f"n{k}" for k in range(n)]
    comps = [Component("V", "V1", (nets[0], "0"), 1.0, wave=("SIN", 0.0, 1.0, 1e3))]
    for k in range(1, n):
        comps.append(Component("R", f"RS{k}", (nets[k], nets[k - 1]), draw(st.floats(100.0, 1e4))))
        comps.append(Component("C", f"CG{k}", (nets[k], "0"), draw(st.floats(1e-12, 1e-9))))
    pick = st.sampled_from(nets + ["0"])
    for k in range(draw(st.integers(0, 6))):
        kind = draw(st.sampled_from("RCDDLE"))
        a, b = draw(pick), draw(pick)
        if a == b:
            continue
        if kind in "RC":
            comps.append(Component(kind, f"{kind}X{k}", (a, b), draw(st.floats(1e-12, 1e4))))
        elif kind == "L":
            comps.append(Component("L", f"LX{k}", (a, b), draw(st.floats(1e-9, 1e-6))))
        elif kind == "E":
            comps.append(Component("E", f"EX{k}", (f"e{k}", "0", a, b), draw(st.floats(-2.0, 2.0))))
            comps.append(Component("R", f"RE{k}", (f"e{k}", draw(pick)), 1e3))
        else:
            comps.append(Component("D", f"DX{k}", (a, b), model="DI"))
    ckt = Circuit(Netlist(components=comps, models=dict(MODELS)), diode="ideal")
    ckt.set_states([draw(st.integers(0, 1)) for _ in ckt.pl])
    return ckt


def _reduce(ckt, dense):
    branches = np.flatnonzero(~ckt.is_node)
    return reduce_descriptor(ckt, ckt.G, ckt.C, want_currents=branches, dense=dense)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ckt=circuits(), data=st.data())
def test_dense_and_sparse_backends_agree_and_solve_the_mna(ckt, data):
    try:
        red = {d: _reduce(ckt, d) for d in (True, False)}
    except (SingularCircuitError, HigherIndexError) as exc:
        # a singular state set (a diode loop, a floating net): both backends refuse it with the same error type
        with pytest.raises(type(exc)):
            _reduce(ckt, False)
        return
    a, b = red[True], red[False]
    assert a.info == b.info and np.array_equal(a.ysel, b.ysel)
    for f in ("A", "B", "Bd", "Oy", "Ow", "Od", "Odd"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape
        assert np.abs(x - y).max(initial=0.0) <= 1e-9 * max(np.abs(x).max(initial=0.0), 1e-300), f
    rng = np.random.default_rng(data.draw(st.integers(0, 2 ** 31)))
    G, C, U = ckt.G.toarray(), ckt.C.toarray(), ckt.U.toarray()
    for red_ in (a, b):
        y = rng.standard_normal(red_.r)
        w, wd, wdd = (rng.standard_normal(ckt.m) for _ in range(3))
        x = red_.x_of(y, w, wd, wdd)
        yd = red_.A @ y + red_.B @ w + red_.Bd @ wd
        xd = red_.Oy @ yd + red_.Ow @ wd + red_.Od @ wdd
        res = C @ xd + G @ x - U @ w
        scale = np.abs(C).max() * np.abs(xd).max(initial=0.0) + np.abs(G).max() * np.abs(x).max() + np.abs(U @ w).max()
        assert np.abs(res).max() <= 1e-8 * scale
