"""analog-ideal and analog-circuit backends on the MAV QP: the circuit's answer, not a QP solver's."""
import numpy as np

from circuitqp.control.backends import AnalogCircuitBackend, AnalogIdealBackend
from circuitqp.control.qp_builder import mav_qp_example
from circuitqp.reference import solve_reference


def test_analog_ideal_is_the_exact_steady_state():
    qp = mav_qp_example()
    res = AnalogIdealBackend().solve(qp)
    assert np.abs(res.x - solve_reference(qp).x).max() < 1e-9


def test_analog_circuit_settles_to_the_optimum_with_a_longer_window():
    qp = mav_qp_example()
    ref = solve_reference(qp).x
    short = AnalogCircuitBackend(settle_s=2e-6).solve(qp)      # the REFERENCE board settles in ~15 us
    long = AnalogCircuitBackend(settle_s=2e-3).solve(qp)
    assert short.info["status"] == long.info["status"] == "optimal"
    assert short.latency_s == 2e-6
    e_short, e_long = np.abs(short.x - ref).max(), np.abs(long.x - ref).max()
    # the transient approaches the optimum: the 2 ms sample is closer than the 2 us one, and within 1e-3
    assert e_long < e_short and e_long < 1e-3
