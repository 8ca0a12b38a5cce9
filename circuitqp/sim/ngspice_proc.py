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

import atexit
import os
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection

from circuitqp.errors import CircuitQPError, NgspiceError

_GRACE_S = 2.0     # transfer allowance on top of the ngspice timeout (s)
_START_S = 120.0   # worker start-up limit (s): Python, PySpice and libngspice load


def _serve(conn) -> None:   # pragma: no cover - runs in the child process
    from circuitqp.sim.ngspice import run_deck, shared
    try:
        shared()
        conn.send(("ready", None))
    except CircuitQPError as exc:
        conn.send(("err", exc))
        return
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        text, timeout = msg
        try:
            res = run_deck(text, timeout)
            conn.send(("ok", res))
        except CircuitQPError as exc:
            conn.send(("err", exc))
            if "unusable" in str(exc):
                return   # the in-process instance is stuck: let the parent restart us
        except Exception as exc:  # noqa: BLE001 - forwarded with its type name
            conn.send(("err", NgspiceError(f"ngspice worker: {type(exc).__name__}: {exc}")))


class NgspiceWorker:
    """One child process hosting ngspice; ``run_deck(text, timeout)`` as in circuitqp.sim.ngspice."""

    def __init__(self):
        self._proc = None
        self._conn = None
        self._lock = threading.Lock()

    def _start(self) -> None:
        # a plain `python -m` child (not multiprocessing spawn, which would re-import the caller's __main__)
        mine, theirs = socket.socketpair()
        proc = subprocess.Popen([sys.executable, "-m", "circuitqp.sim.ngspice_proc", str(theirs.fileno())],
                                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        theirs.close()
        self._proc, self._conn = proc, Connection(mine.detach())
        status, payload = self._receive(_START_S, f"the ngspice worker process did not start within {_START_S:g} s",
                                        "the ngspice worker process exited while starting")
        if status == "err":
            self._kill()
            raise payload

    def _receive(self, limit: float, late: str, died: str) -> tuple:
        """The worker's next (status, payload) within ``limit`` seconds; otherwise the worker is killed and
        NgspiceError(``late``) / NgspiceError(``died``) is raised."""
        try:
            ready = self._conn.poll(limit)
        except OSError as exc:
            self._kill()
            raise NgspiceError(f"ngspice worker died: {exc}") from None
        if not ready:
            self._kill()
            raise NgspiceError(late)
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            self._kill()
            raise NgspiceError(died) from None

    def _alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.wait(5.0)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def close(self) -> None:
        """Stop the worker process (it is also stopped at interpreter exit)."""
        with self._lock:
            if self._alive():
                try:
                    self._conn.send(None)
                    self._proc.wait(2.0)
                except (OSError, subprocess.TimeoutExpired):
                    pass
            self._kill()

    def run_deck(self, text: str, timeout: float = 30.0, inner_timeout: float | None = None) -> dict:
        """Run a SPICE deck in the worker; the worker is killed when ngspice exceeds ``timeout`` seconds.
        ``inner_timeout`` (default ``timeout``) is the in-worker halt attempt; a larger one exercises the kill."""
        with self._lock:
            if not self._alive():
                self._kill()
                self._start()
            try:
                self._conn.send((text, float(timeout if inner_timeout is None else inner_timeout)))
            except OSError as exc:
                self._kill()
                raise NgspiceError(f"ngspice worker died: {exc}") from None
            status, payload = self._receive(
                float(timeout) + _GRACE_S, f"ngspice did not finish within {timeout:g} s; its worker process was killed",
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
atexit.register(_WORKER.close)


def run_deck_isolated(text: str, timeout: float = 30.0) -> dict:
    """:func:`circuitqp.sim.ngspice.run_deck` in the shared worker process (hard timeout, seconds)."""
    return _WORKER.run_deck(text, timeout)


def run_op_isolated(netlist, timeout: float = 30.0) -> dict:
    """DC operating point of a Netlist (or deck text) in the worker process; node -> V (ground included)."""
    from circuitqp.sim.ngspice import _deck, _split_vectors
    nodes, _ = _split_vectors(run_deck_isolated(_deck(netlist), timeout)["vectors"])
    return {"0": 0.0, **{k: float(v[0]) for k, v in nodes.items()}}


if __name__ == "__main__":   # pragma: no cover - the worker process
    _serve(Connection(int(sys.argv[1])))
