"""scipy's MAT reader in a child process: a corrupt ``.mat`` file cannot crash the caller.

``scipy.io.loadmat`` (scipy 1.17) dereferences a null pointer on some corrupt MAT-5 files (found by
``tools/fuzz.py``: the process dies with SIGSEGV inside ``_mio5_utils``). Here the reader lives in one persistent
worker process (started on first use, ~0.5 s, reused); a crash, a hang past ``timeout`` or an allocation past the
worker's memory limit ends only the worker, the caller gets ProblemFileError, and the next call starts a fresh one.

    from circuitqp.io.mat_worker import loadmat_isolated
    fields = loadmat_isolated("QAFIRO.mat")     # {name: ndarray | scipy.sparse.csc_matrix | NonNumeric}
"""
from __future__ import annotations

import atexit
import os
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection

from circuitqp.errors import ProblemFileError

_START_S = 120.0
MEMORY_LIMIT = 8 << 30          # address-space limit of the worker (bytes)


class NonNumeric:
    """A MAT field that is text, a cell array or a struct (``kind``: the numpy dtype kind)."""

    def __init__(self, kind: str):
        self.kind = kind


def _pack(v):
    import numpy as np
    import scipy.sparse as sp
    if sp.issparse(v):
        m = sp.csc_matrix(v)
        return ("sparse", m.data, m.indices, m.indptr, m.shape)
    a = np.asarray(v)
    if a.dtype.kind in "biufc":
        return ("dense", a)
    return ("other", a.dtype.kind)


def _unpack(t):
    import numpy as np
    import scipy.sparse as sp
    if t[0] == "sparse":
        _, data, indices, indptr, shape = t
        m = sp.csc_matrix((data, indices, indptr), shape=shape)
        # full check of indptr monotonicity and index bounds: scipy's C routines (tocsr, sum_duplicates) trust them,
        # and a corrupt file's out-of-range indices corrupted this process's heap ("double free", tools/fuzz.py)
        m.check_format(full_check=True)
        return m
    if t[0] == "dense":
        return np.asarray(t[1])
    return NonNumeric(t[1])


def _serve(conn) -> None:   # pragma: no cover - runs in the child process
    try:
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    except (ImportError, ValueError, OSError):
        pass
    import scipy.io as sio
    conn.send(("ready", None))
    while True:
        try:
            path = conn.recv()
        except EOFError:
            return
        if path is None:
            return
        try:
            d = sio.loadmat(path)
            conn.send(("ok", {k: _pack(v) for k, v in d.items() if not k.startswith("__")}))
        except NotImplementedError:
            conn.send(("err", "MATLAB v7.3 (HDF5) files are not supported; save with -v7"))
        except MemoryError:
            conn.send(("err", "not a readable MAT file (it asks for more memory than the reader allows)"))
        except Exception as exc:   # noqa: BLE001 - any reader failure on a user file is a bad file
            conn.send(("err", f"not a readable MAT file ({type(exc).__name__}: {str(exc)[:200]})"))


class _Worker:
    def __init__(self):
        self._proc = self._conn = None
        self._lock = threading.Lock()

    def _start(self):
        mine, theirs = socket.socketpair()
        self._proc = subprocess.Popen([sys.executable, "-m", "circuitqp.io.mat_worker", str(theirs.fileno())],
                                      pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        theirs.close()
        self._conn = Connection(mine.detach())
        if not self._conn.poll(_START_S):
            self._kill()
            raise ProblemFileError(f"the MAT reader process did not start within {_START_S:g} s")
        try:
            self._conn.recv()
        except (EOFError, OSError):
            self._kill()
            raise ProblemFileError("the MAT reader process exited while starting") from None

    def _kill(self):
        if self._proc is not None:
            self._proc.kill()
            self._proc.wait(5.0)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def close(self):
        with self._lock:
            if self._proc is not None and self._proc.poll() is None:
                try:
                    self._conn.send(None)
                    self._proc.wait(2.0)
                except (OSError, subprocess.TimeoutExpired):
                    pass
            self._kill()

    def load(self, path: str, timeout: float) -> dict:
        with self._lock:
            try:
                return self._load(path, timeout)
            except ProblemFileError:
                raise
            except BaseException:      # interrupted (KeyboardInterrupt, a signal): the reply would be stale
                self._kill()
                raise

    def _load(self, path: str, timeout: float) -> dict:
        if self._proc is None or self._proc.poll() is not None:
            self._kill()
            self._start()
        try:
            self._conn.send(os.fspath(path))
            ready = self._conn.poll(timeout)
        except OSError:
            ready = False
        if not ready:
            died = self._proc.poll() is not None
            self._kill()
            raise ProblemFileError(f"{path}: not a readable MAT file (the reader "
                                   f"{'crashed on it' if died else f'did not finish within {timeout:g} s'})")
        try:
            status, payload = self._conn.recv()
        except (EOFError, OSError, ValueError, TypeError):
            self._kill()
            raise ProblemFileError(f"{path}: not a readable MAT file (the reader crashed on it)") from None
        if status == "err":
            raise ProblemFileError(f"{path}: {payload}")
        if status != "ok" or not isinstance(payload, dict):
            self._kill()
            raise ProblemFileError(f"{path}: not a readable MAT file (the reader answered out of turn)")
        try:
            return {k: _unpack(v) for k, v in payload.items()}
        except (ValueError, TypeError, IndexError) as exc:
            raise ProblemFileError(f"{path}: not a readable MAT file (inconsistent sparse matrix: {exc})") from None


_WORKER = _Worker()
atexit.register(_WORKER.close)


def loadmat_isolated(path, timeout: float = 60.0) -> dict:
    """``scipy.io.loadmat(path)`` run in the worker process (``__header__``-style keys dropped). Values are
    ndarrays (numeric), ``scipy.sparse.csc_matrix`` or :class:`NonNumeric`. ProblemFileError for any file the
    reader refuses, crashes on, or takes longer than ``timeout`` seconds over."""
    return _WORKER.load(os.fspath(path), float(timeout))


if __name__ == "__main__":   # pragma: no cover - the worker process
    _serve(Connection(int(sys.argv[1])))
