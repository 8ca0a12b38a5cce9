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
