"""Issue 10, item 1: the exported SPICE deck, run by stock ``ngspice -b``, gives the QP's answer (<= 1e-5 relative).

Every deck here is the text ``circuitqp synth`` writes (``write_spice`` of ``synthesize(qp).netlist``), run by the
Debian ``ngspice`` program in a temporary directory (``tools/ngspice_accuracy.py: stock_op``; node voltages read
from the binary rawfile at full precision). Errors are max|x - x_ref| / max(1, max|x_ref|) against casadi.
"""
import importlib.util
import os
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from circuitqp.errors import RangeError
from circuitqp.netlist.spice import write_spice
from circuitqp.qp import QP
from circuitqp.reference import solve_reference
from circuitqp.synth import synthesize

_spec = importlib.util.spec_from_file_location(
    "ngspice_accuracy", os.path.join(os.path.dirname(__file__), "..", "..", "tools", "ngspice_accuracy.py"))
acc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(acc)

pytestmark = pytest.mark.skipif(shutil.which("ngspice") is None, reason="the ngspice program is not installed")
GOAL = 1e-5

# the QP (3.2 % off before: the .nodeset on the equality row's centre) and two like it (3.5 %, 1.2 %)
REGRESSION = [
    ([[4, 2], [2, 4]], [-6, -8], [[1, -1]], [0]),
    ([[3, 1], [1, 2]], [-2, -4], [[1, -1]], [0.5]),
    ([[2, 1], [1, 2]], [-1, -3], [[1, 1]], [1]),
]


def stock_x(design) -> np.ndarray:
    """x read from stock ``ngspice -b`` on the deck as written for ``design``."""
    volts, _ = acc.stock_op(write_spice(design.netlist), timeout=20)
    return design.netlist.readout.apply(volts)


@pytest.mark.parametrize("H, f, E, b", REGRESSION)
def test_two_variable_equality_qps_through_stock_ngspice(H, f, E, b):
    qp = QP(H, f, A_eq=E, b_eq=b, name="eq2")
    design = synthesize(qp)
    ref = solve_reference(qp).x
    assert acc.rel_error(stock_x(design), ref) <= GOAL
    # the deck carries no .nodeset on an equality row's centre (its matrix diagonal is exactly zero)
    centres = {f"c{i}" for i in range(len(b))}
    assert not centres & set(design.netlist.meta.get("nodeset", {}))


@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 5), data=st.data())
def test_property_offdiagonal_qps_through_stock_ngspice(seed, n, data):
    """Equality-only (p = 0) and mixed QPs with a dense off-diagonal H: stock ngspice -b within 1e-5."""
    q = data.draw(st.integers(1, n - 1), label="q")
    p = data.draw(st.integers(0, 4), label="p")
    qp = acc.offdiag_qp(seed, n, q, p)
    try:
        design = synthesize(qp)
    except RangeError:
        assume(False)      # outside the default resistor range: not a circuit to test
    ref = solve_reference(qp).x
    assert acc.rel_error(stock_x(design), ref) <= GOAL


def test_mixed_qp_with_active_rows_reaches_the_goal_and_engines_agree():
    """A 4-variable QP with two inequality rows (the issue's 1.6e-3 case was of this kind): stock ngspice -b, the
    killable worker and the in-process library run the same deck and agree; the printed table agrees to its
    6 digits; the active rows' sources carry the diode-drop trim."""
    from circuitqp.sim import ngspice
    from circuitqp.sim.ngspice_proc import run_op_isolated
    qp = acc.offdiag_qp(4, 4, 1, 2)
    design = synthesize(qp)
    ref = solve_reference(qp).x
    active = [k for k, on in design.dc_on.items() if on]
    assert active                                   # the case exercises conducting diodes
    assert set(design.netlist.meta["diode_trim"]) == {f"VIN{k[2:]}" for k in active}
    deck = write_spice(design.netlist)
    stock, text = acc.stock_op(deck, timeout=20, table=True)
    x_stock = design.netlist.readout.apply(stock)
    assert acc.rel_error(x_stock, ref) <= GOAL
    table = acc.parse_op_table(text)
    assert set(table) == set(stock) - {"0"}
    for node, v in table.items():
        assert abs(v - stock[node]) <= 1e-5 * max(1.0, abs(stock[node]))
    for other in (run_op_isolated(design.netlist, timeout=20), ngspice.run_op(design.netlist, timeout=20)):
        assert max(abs(other[k] - stock[k]) for k in stock) <= 1e-9


def test_trim_is_spice_only_and_the_ideal_engine_is_unchanged():
    """The IR keeps the ideal source values (the exact PL engine still gives the optimum to rounding); only the
    SPICE text carries the trimmed values."""
    qp = acc.offdiag_qp(4, 4, 1, 2)
    design = synthesize(qp)
    ref = solve_reference(qp).x
    assert acc.rel_error(design.solve_ideal(), ref) <= 1e-9
    trim = design.netlist.meta["diode_trim"]
    deck = write_spice(design.netlist).splitlines()
    for name, dv in trim.items():
        card = next(ln for ln in deck if ln.startswith(name + " "))
        assert float(card.split()[-1]) == pytest.approx(design.netlist[name].value + dv, rel=0, abs=1e-15)
        assert dv < 0       # the source (n+ at the row, n- at ground) is lowered by the forward drop
