"""The native transient engines are registered by name with one protocol (circuitqp.sim.engines); ``method=`` is
a registry lookup and ``method="auto"`` is the one rule ``choose_method``."""
import numpy as np
import pytest

from circuitqp.errors import InputError
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.sim.engines import ENGINES, engine
from circuitqp.sim.mna import Circuit
from circuitqp.sim.op import operating_point
from circuitqp.sim.transient import V_LIMIT, choose_method, output_grid, transient


def _clamp():
    """RC low-pass driven by a step, an ideal diode clamping the output at 0.3 V: one switching event."""
    return Netlist(components=[
        Component("V", "V1", ("a", "0"), 0.0, wave=("PULSE", 0.0, 1.0, 1e-7, 1e-8, 1e-8, 1.0, 2.0)),
        Component("R", "R1", ("a", "b"), 1e3), Component("C", "C1", ("b", "0"), 1e-9),
        Component("D", "D1", ("b", "c"), model="DI"), Component("V", "V2", ("c", "0"), 0.3)],
        models={"DI": ("D", {"N": 1e-4})})


def test_every_registered_engine_follows_the_protocol_and_they_agree():
    nl = _clamp()
    t = output_grid(2e-8, 4e-6)
    out = {}
    for name, spec in ENGINES.items():
        ckt = Circuit(nl, diode="ideal", tstep=2e-8, tstop=4e-6)
        x0 = operating_point(ckt, 0.0)
        rows = np.arange(ckt.n_nets)
        eng = spec.make(ckt)
        Y, x_end, info = eng.integrate(t, x0, rows, V_LIMIT, q0=None)
        assert Y.shape == (rows.size, t.size) and x_end.shape == (ckt.N,)
        assert info["diverged"] is False and info["t_end"] == pytest.approx(t[-1]) and isinstance(eng.counters, dict)
        out[name] = Y[ckt.index["b"]]
    # the clamp holds b at 0.3 V after the event; all engines agree to the integrators' accuracy
    for name, yb in out.items():
        assert yb[-1] == pytest.approx(0.3, abs=1e-3), name
        assert np.max(np.abs(yb - out["exact"])) <= 0.01, name


def test_method_is_a_registry_lookup():
    nl = _clamp()
    for name, spec in ENGINES.items():
        res = transient(nl, 2e-8, 2e-6, method=name, stability=False)
        assert res.engine == f"native-{spec.result_label}"
    with pytest.raises(InputError, match="'exact'.*'bdf'"):
        transient(nl, 2e-8, 2e-6, method="euler")
    with pytest.raises(InputError, match="method 'euler'"):
        engine("euler")


def test_auto_is_the_choose_method_rule():
    nl = _clamp()
    ckt = Circuit(nl, tstep=2e-8, tstop=2e-6)
    res = transient(nl, 2e-8, 2e-6, stability=False)
    assert res.engine == f"native-{engine(choose_method(ckt)).result_label}"
    smooth = Netlist(components=nl.components, models={"DI": ("D", {"N": 1.0})})   # a Shockley diode
    assert choose_method(Circuit(smooth)) == "bdf"
    assert transient(smooth, 2e-8, 2e-6, stability=False).engine == "native-bdf"
    not_smooth = [n for n, s in ENGINES.items() if not s.smooth]
    assert not_smooth
    for name in not_smooth:
        with pytest.raises(InputError, match="smooth"):
            transient(smooth, 2e-8, 2e-6, method=name)
