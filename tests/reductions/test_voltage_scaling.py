"""VoltageScaling (volts per unit s, inputs into the rails): every node and input of the scaled circuit lies within
the rails with headroom, and the inverse map V / s takes the scaled circuit's operating point back to the unit-scale
one (the same diode states, the same node values)."""
import numpy as np
from hypothesis import assume, given, settings, strategies as st
from reductions_common import array_in_siemens, small_qp

from circuitqp.errors import RangeError
from circuitqp.reductions import HessianShaping, RowBalancing, UniformScale, VoltageScaling
from circuitqp.sim.dc import solve_dc_array
from circuitqp.synth import ArrayConfig


@settings(max_examples=12)
@given(seed=st.integers(0, 2**31 - 1), guard=st.sampled_from([0.0, 1e-4]))
def test_voltage_scaling_invert_exactly(seed, guard):
    cfg = ArrayConfig(off_guard=guard)
    try:
        arr = array_in_siemens(small_qp(seed))
        bal, _ = RowBalancing(HessianShaping("exact"), solve_dc_array, cfg).apply(arr)
        step = VoltageScaling(cfg, solve_dc_array)
        built, inv = step.apply(bal)
    except RangeError:
        assume(False)
    s = built.arr.volts_per_unit
    assert isinstance(inv, UniformScale) and inv.divisor == s and inv.o.size == 2 * arr.n
    nodes = built.arr.roles().variables
    op = solve_dc_array(built.arr, built.vin, initial_on=built.diode_on)
    assert op.diode_on == bal.op.diode_on
    target = cfg.v_rail * (1 - cfg.headroom)
    assert max(abs(v) for v in op.voltages.values()) <= target * (1 + 1e-9)
    assert np.abs(built.vin).max() <= target * (1 + 1e-9)
    V = np.array([op.voltages[k] for k in nodes])
    unit = np.array([bal.op.voltages[k] for k in nodes])
    back = step.invert(V, inv)
    assert np.allclose(back, unit, rtol=1e-9, atol=1e-9 * np.abs(unit).max(initial=1.0))
    assert np.array_equal(inv(V), V / s)
