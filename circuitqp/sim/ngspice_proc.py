"""ngspice's shared library in a child process, so a timeout always ends the run.

ngspice ignores ``bg_halt`` inside some DC loops (dynamic and true gmin stepping, source stepping), and there is one
ngspice instance per process, so an in-process timeout can leave the instance running forever. Here the library
lives in one persistent worker process (spawned on first use, reused across calls, ~1 s start-up); a run that
exceeds its timeout kills the worker, raises :class:`~circuitqp.errors.NgspiceError`, and the next call starts a
fresh one. Results and exceptions are the same as :func:`circuitqp.sim.ngspice.run_deck` / ``run_op``.

    from circuitqp.sim.ngspice_proc import run_op_isolated
    v = run_op_isolated(netlist, timeout=30)      # node -> V, never hangs
"""
from __future__ import annotations

import subprocess
import sys
from multiprocessing.connection import Connection

from circuitqp.errors import CircuitQPError, NgspiceError
from circuitqp.worker import KillableWorker, serve

_GRACE_S = 2.0     # transfer allowance on top of the ngspice timeout (s)
_START_S = 120.0   # worker start-up limit (s): Python, PySpice and libngspice load


def _setup() -> None:   # pragma: no cover - runs in the child process
    from circuitqp.sim.ngspice import shared
    try:
        shared()     # a CircuitQPError here goes to the parent, which raises it
    except CircuitQPError:
        raise
    except Exception as exc:  # noqa: BLE001 - any other load failure, named
        raise NgspiceError(f"ngspice worker: cannot load ngspice ({type(exc).__name__}: {exc})") from None


def _run(msg) -> tuple:   # pragma: no cover - runs in the child process
    from circuitqp.sim.ngspice import run_deck
    text, timeout = msg
    try:
        return ("ok", run_deck(text, timeout))
    except CircuitQPError as exc:
        return ("err", exc, "unusable" in str(exc))   # a stuck in-process instance: let the parent restart us
    except Exception as exc:  # noqa: BLE001 - forwarded with its type name
        return ("err", NgspiceError(f"ngspice worker: {type(exc).__name__}: {exc}"))


class NgspiceWorker(KillableWorker):
    """One child process hosting ngspice (:class:`circuitqp.worker.KillableWorker`); ``run_deck(text, timeout)`` as
    in circuitqp.sim.ngspice."""

    def __init__(self):
        super().__init__("circuitqp.sim.ngspice_proc", NgspiceError, _START_S, stderr=None,
                         env={"PYTHONUNBUFFERED": "1"}, what="ngspice worker process")

    def _ready(self, first: tuple) -> None:
        status, payload = first
        if status == "err":     # ngspice's library did not load in the child
            self._kill()
            raise payload

    def run_deck(self, text: str, timeout: float = 30.0, inner_timeout: float | None = None) -> dict:
        """Run a SPICE deck in the worker; the worker is killed when ngspice exceeds ``timeout`` seconds.
        ``inner_timeout`` (default ``timeout``) is the in-worker halt attempt; a larger one exercises the kill."""
        with self._lock:
            status, payload = self.request(
                (text, float(timeout if inner_timeout is None else inner_timeout)), float(timeout) + _GRACE_S,
                f"ngspice did not finish within {timeout:g} s; its worker process was killed",
                "ngspice worker process died during the run (crash inside ngspice)")
            if status == "err":
                if self._proc is not None:
                    try:
                        self._proc.wait(0.2)   # the worker exits after an unrecoverable ngspice state
                        self._kill()
                    except subprocess.TimeoutExpired:
                        pass
                raise payload
            return payload


_WORKER = NgspiceWorker()


def run_deck_isolated(text: str, timeout: float = 30.0) -> dict:
    """:func:`circuitqp.sim.ngspice.run_deck` in the shared worker process (hard timeout, seconds > 0)."""
    return _WORKER.run_deck(text, _check_timeout(timeout))


def run_op_isolated(netlist, timeout: float = 30.0) -> dict:
    """DC operating point of a Netlist (or deck text) in the worker process; node -> V (ground included)."""
    from circuitqp.sim.ngspice import _deck, _split_vectors
    nodes, _ = _split_vectors(run_deck_isolated(_deck(netlist), timeout)["vectors"])
    return {"0": 0.0, **{k: float(v[0]) for k, v in nodes.items()}}


def run_transient_isolated(netlist_or_deck, step: float, stop: float, start: float = 0.0, tmax: float | None = None,
                           uic: bool = False, timeout: float = 120.0, grid: bool = True,
                           inner_timeout: float | None = None):
    """ngspice transient in the killable worker process, as a :class:`circuitqp.sim.result.TransientResult`
    (engine "ngspice"; nodes under their netlist names, lower case; branch currents as ``name#branch``).

    ``netlist_or_deck``: a Netlist (its analyses are replaced by ``.tran step stop start [tmax] [uic]``) or complete
    deck text (run as it is: it must hold its own ``.tran`` card; ``step``/``stop``/``start`` then only define the
    output grid). Times in s; ``tmax`` caps ngspice's internal step (default ``step``); ``grid`` interpolates onto
    start, start+step, ..., stop (linear) like the native engine. ``timeout`` (s) is a hard wall-clock limit: past
    it the worker process is killed and restarted on the next call, and NgspiceError is raised; a crash inside
    ngspice (SIGSEGV) also only ends the worker (NgspiceError "died"). ``inner_timeout`` (tests only) sets the
    in-worker halt attempt separately. Errors keep their type (NetlistError for a deck ngspice rejects)."""
    import time as _t

    from circuitqp.sim.ngspice import tran_deck, transient_result
    from circuitqp.sim.transient import check_tran
    step, stop, start = check_tran(step, stop, start)
    timeout = _check_timeout(timeout)
    t0 = _t.perf_counter()
    res = _WORKER.run_deck(tran_deck(netlist_or_deck, step, stop, start, tmax or step, uic), timeout,
                           inner_timeout=inner_timeout)
    return transient_result(res["vectors"], step, stop, start, grid, _t.perf_counter() - t0, isolated=True)


def _check_timeout(timeout) -> float:
    """``timeout`` as a finite number of seconds > 0 (InputError otherwise)."""
    import math

    from circuitqp.errors import InputError
    try:
        t = float(timeout)
    except (TypeError, ValueError):
        raise InputError(f"timeout {timeout!r}: must be a number of seconds") from None
    if not math.isfinite(t) or t <= 0:
        raise InputError(f"timeout {timeout!r}: must be a finite number of seconds > 0")
    return t


if __name__ == "__main__":   # pragma: no cover - the worker process
    serve(Connection(int(sys.argv[1])), _run, setup=_setup)
