"""One killable worker process: start, ask, kill on a timeout or a crash, restart on the next call.

A :class:`KillableWorker` hosts code that may hang or crash (ngspice's shared library, scipy's MAT reader on a
corrupt file) in one persistent child process (``python -m MODULE FD``, a plain child: not multiprocessing spawn,
which would re-import the caller's ``__main__``), talking over a socket pair with
:class:`multiprocessing.connection.Connection`. A request that takes longer than its limit, or a child that dies,
ends only the child: the caller gets the worker's named error, and the next request starts a fresh child. The
child sends ``(status, payload)`` tuples; its first message says it is ready.

Used by :mod:`circuitqp.io.mat_worker` and :mod:`circuitqp.sim.ngspice_proc` (each with its own error class and
messages). Foundation layer: imports nothing of circuitqp.
"""
from __future__ import annotations

import atexit
import os
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection

START_S = 120.0      # default start-up limit (s)


class KillableWorker:
    """A child process ``python -m module FD`` serving requests (see the module docstring).

    ``error``: exception class raised for a late, dead or unstartable child (called with one message string);
    ``start_timeout`` (s); ``stderr``: the child's stderr (``subprocess.DEVNULL`` or None = inherited);
    ``env``: extra environment variables for the child. ``_proc`` is the running ``Popen`` (None when stopped)."""

    def __init__(self, module: str, error: type, start_timeout: float = START_S, stderr=subprocess.DEVNULL,
                 env: dict | None = None, what: str = "worker process"):
        self.module, self.error, self.start_timeout = module, error, float(start_timeout)
        self.stderr, self.env, self.what = stderr, dict(env or {}), what
        self._proc = None
        self._conn = None
        self._lock = threading.Lock()
        atexit.register(self.close)

    # ------------------------------------------------------------------ process lifetime
    def _start(self) -> tuple:
        """Start the child and return its first message (status, payload); the caller checks the status."""
        mine, theirs = socket.socketpair()
        env = {**os.environ, **self.env} if self.env else None
        self._proc = subprocess.Popen([sys.executable, "-m", self.module, str(theirs.fileno())],
                                      pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=self.stderr, env=env)
        theirs.close()
        self._conn = Connection(mine.detach())
        return self._receive(self.start_timeout,
                             f"the {self.what} did not start within {self.start_timeout:g} s",
                             f"the {self.what} exited while starting")

    def _alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def _kill(self) -> None:
        """End the child now (SIGKILL) and close the connection; safe to call when there is none."""
        if self._proc is not None:
            self._proc.kill()
            self._proc.wait(5.0)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def close(self) -> None:
        """Ask the child to stop (it gets ``None``), wait up to 2 s, then kill it (also run at interpreter exit)."""
        with self._lock:
            if self._alive():
                try:
                    self._conn.send(None)
                    self._proc.wait(2.0)
                except (OSError, subprocess.TimeoutExpired):
                    pass
            self._kill()

    def _ensure(self) -> None:
        """A running child (started when there is none or the last one died). Subclasses check its first message
        by overriding :meth:`_ready`."""
        if not self._alive():
            self._kill()
            self._ready(self._start())

    def _ready(self, first: tuple) -> None:
        """Check the child's first message; default: anything but a connection failure is fine."""

    # ------------------------------------------------------------------ one request
    def _receive(self, limit: float, late: str, died: str) -> tuple:
        """The child's next (status, payload) within ``limit`` seconds; otherwise the child is killed and
        ``error(late)`` is raised (``error(died)`` when it exited or the reply cannot be read)."""
        try:
            ready = self._conn.poll(limit)
        except OSError:
            ready = False
        if not ready:
            exited = self._proc is not None and self._proc.poll() is not None
            self._kill()
            raise self.error(died if exited else late)
        try:
            return self._conn.recv()
        except (EOFError, OSError, ValueError, TypeError):   # closed, or a reply that does not unpickle
            self._kill()
            raise self.error(died) from None

    def request(self, message, limit: float, late: str, died: str) -> tuple:
        """Send ``message`` to the (started) child and return its (status, payload) within ``limit`` seconds.
        Late or dead child: killed, ``error(late | died)``. Interrupted while waiting (KeyboardInterrupt, a signal):
        the child is killed too (its late reply would be stale) and the interruption propagates. Call with the
        lock held (``with worker._lock:``)."""
        self._ensure()
        try:
            try:
                self._conn.send(message)
            except OSError:
                self._kill()
                raise self.error(died) from None
            return self._receive(limit, late, died)
        except self.error:
            raise
        except BaseException:
            self._kill()
            raise


def serve(conn: Connection, handle, setup=None) -> None:   # pragma: no cover - runs in the child process
    """The child's side: ``setup()`` (e.g. load a library; an exception it raises is sent as ``("err", exc)`` and
    the child exits), then ``("ready", None)``, then one reply ``handle(message)`` per message until ``None`` or the
    parent closes the connection. ``handle`` returns ``(status, payload)`` or ``(status, payload, stop)``; a true
    ``stop`` ends the child after the reply (its state is unusable: the parent starts a fresh one)."""
    if setup is not None:
        try:
            setup()
        except Exception as exc:   # noqa: BLE001 - forwarded to the parent, which raises it
            conn.send(("err", exc))
            return
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        reply = handle(msg)
        conn.send(tuple(reply[:2]))
        if len(reply) > 2 and reply[2]:
            return
