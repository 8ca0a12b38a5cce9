"""ngspice in a killable worker process: a run past its timeout is killed and the next run works."""
import time

import pytest

from circuitqp.errors import NetlistError, NgspiceError
from circuitqp.sim import ngspice_proc
from circuitqp.sim.ngspice_proc import run_deck_isolated, run_op_isolated

DIVIDER = "* divider\nV1 a 0 DC {v}\nR1 a b 1k\nR2 b 0 3k\n.op\n.end\n"
ENDLESS = "* endless transient\nV1 a 0 PULSE(0 1 0 1n 1n 1u 2u)\nR1 a b 1k\nC1 b 0 1n\n.tran 1p 1\n.end\n"


def test_timeout_kills_the_worker_and_the_next_run_works():
    assert run_op_isolated(DIVIDER.format(v=1.0), timeout=20)["b"] == pytest.approx(0.75)
    t0 = time.monotonic()
    with pytest.raises(NgspiceError, match="halted"):       # ngspice honours bg_halt in a transient
        run_deck_isolated(ENDLESS, timeout=1.0)
    assert time.monotonic() - t0 < 30
    # a run that ignores the halt (as gmin stepping does): the worker process is killed at the outer timeout
    t0 = time.monotonic()
    with pytest.raises(NgspiceError, match="killed"):
        ngspice_proc._WORKER.run_deck(ENDLESS, timeout=1.0, inner_timeout=600.0)
    assert time.monotonic() - t0 < 30          # bounded: timeout + the grace period, not the run's length
    assert run_op_isolated(DIVIDER.format(v=2.0), timeout=30)["b"] == pytest.approx(1.5)


def test_errors_keep_their_type_across_the_process_boundary():
    with pytest.raises(NetlistError, match="rejected"):
        run_op_isolated("* bad\nQ1 a b\n.op\n.end\n", timeout=20)
    assert run_op_isolated(DIVIDER.format(v=4.0), timeout=20)["b"] == pytest.approx(3.0)


# ---------------------------------------------------------------- transients in the worker (issue 10 item 7)
def _rc(pulse_width=None):
    """V1 -> R1 (1 kOhm) -> C1 (1 nF) to ground; a step (or an endless fast pulse train) on V1."""
    from circuitqp.netlist.ir import Component, Netlist
    wave = ("PULSE", 0.0, 1.0, 0.0, 1e-12, 1e-12, pulse_width, 2 * pulse_width) if pulse_width else \
        ("PULSE", 0.0, 1.0, 0.0, 1e-12, 1e-12, 1.0, 2.0)
    return Netlist(title="rc", components=[Component("V", "V1", ("a", "0"), 0.0, wave=wave),
                                           Component("R", "R1", ("a", "b"), 1e3),
                                           Component("C", "C1", ("b", "0"), 1e-9)])


def _rc_matches_the_analytic_step_response():
    import numpy as np
    from circuitqp.sim.ngspice_proc import run_transient_isolated
    res = run_transient_isolated(_rc(), step=1e-7, stop=5e-6, timeout=60)
    assert res.engine == "ngspice" and res.counters["isolated"]
    tau = 1e3 * 1e-9
    want = 1.0 - np.exp(-res.time / tau)
    assert np.max(np.abs(res.node("b") - want)) < 5e-3      # linear interpolation of ngspice's own steps
    return res


def test_transient_timeout_kills_the_worker_and_the_next_transient_works():
    from circuitqp.sim.ngspice_proc import run_transient_isolated
    _rc_matches_the_analytic_step_response()
    pid = ngspice_proc._WORKER._proc.pid
    t0 = time.monotonic()
    with pytest.raises(NgspiceError, match="killed"):
        run_transient_isolated(_rc(pulse_width=1e-9), step=1e-6, stop=1.0, timeout=1.0, inner_timeout=600.0)
    assert time.monotonic() - t0 < 30
    assert ngspice_proc._WORKER._proc is None              # the stuck worker is gone
    _rc_matches_the_analytic_step_response()
    assert ngspice_proc._WORKER._proc.pid != pid            # ... and a fresh one served the next run


def test_a_crash_inside_the_worker_does_not_take_the_caller_down():
    """SIGSEGV delivered to the worker during a transient (what ngspice did in-process on mpc_qp(6, 4, 10))."""
    import os
    import signal
    import threading
    from circuitqp.sim.ngspice_proc import run_transient_isolated
    _rc_matches_the_analytic_step_response()
    pid = ngspice_proc._WORKER._proc.pid
    threading.Timer(1.0, os.kill, (pid, signal.SIGSEGV)).start()
    with pytest.raises(NgspiceError, match="died"):
        run_transient_isolated(_rc(pulse_width=1e-9), step=1e-6, stop=1.0, timeout=60.0)
    _rc_matches_the_analytic_step_response()


def test_transient_errors_keep_their_type_and_bad_arguments_are_named():
    from circuitqp.errors import InputError
    from circuitqp.sim.ngspice_proc import run_transient_isolated
    with pytest.raises(NetlistError, match="rejected"):
        run_transient_isolated("* bad\nQ1 a b\n.tran 1n 1u\n.end\n", step=1e-9, stop=1e-6, timeout=20)
    with pytest.raises(InputError, match="timeout"):
        run_transient_isolated(_rc(), step=1e-7, stop=5e-6, timeout=float("nan"))
    with pytest.raises(InputError, match="step"):
        run_transient_isolated(_rc(), step=-1.0, stop=5e-6, timeout=10)
    for bad in (0.0, -1.0, float("inf"), "soon"):
        with pytest.raises(InputError, match="timeout"):
            run_op_isolated(DIVIDER.format(v=1.0), timeout=bad)
    _rc_matches_the_analytic_step_response()
