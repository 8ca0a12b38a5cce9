"""scipy's MAT reader in a child process: a corrupt ``.mat`` file cannot crash the caller.

``scipy.io.loadmat`` (scipy 1.17) dereferences a null pointer on some corrupt MAT-5 files (found by
``tools/fuzz.py``: the process dies with SIGSEGV inside ``_mio5_utils``). Here the reader lives in one persistent
worker process (started on first use, ~0.5 s, reused); a crash, a hang past ``timeout`` or an allocation past the
worker's memory limit ends only the worker, the caller gets ProblemFileError, and the next call starts a fresh one.

    from circuitqp.io.mat_worker import loadmat_isolated
    fields = loadmat_isolated("QAFIRO.mat")     # {name: ndarray | scipy.sparse.csc_matrix | NonNumeric}
"""
from __future__ import annotations

import os
import sys
from multiprocessing.connection import Connection

from circuitqp.errors import ProblemFileError
from circuitqp.worker import KillableWorker, serve

_START_S = 120.0
MEMORY_LIMIT = 8 << 30          # address-space limit of the worker (bytes)


class NonNumeric:
    """A MAT field that is text, a cell array or a struct (``kind``: the numpy dtype kind)."""

    def __init__(self, kind: str):
        self.kind = kind


class MatStruct(dict):
    """A MAT struct variable (1 x 1): {field: ndarray | csc_matrix | NonNumeric}; nested structs are NonNumeric."""


def _pack(v, depth: int = 0):
    import numpy as np
    import scipy.sparse as sp
    if sp.issparse(v):
        m = sp.csc_matrix(v)
        return ("sparse", m.data, m.indices, m.indptr, m.shape)
    a = np.asarray(v)
    if a.dtype.kind in "biufc":
        return ("dense", a)
    if a.dtype.names and a.size == 1 and depth == 0:
        rec = a.reshape(-1)[0]
        return ("struct", {str(k): _pack(rec[k], depth + 1) for k in a.dtype.names})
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
    if t[0] == "struct":
        return MatStruct({str(k): _unpack(v) for k, v in t[1].items()})
    return NonNumeric(t[1])


def _limit_memory() -> None:   # pragma: no cover - runs in the child process
    try:
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    except (ImportError, ValueError, OSError):
        pass
    import scipy.io  # noqa: F401  (loaded before the first request)


def _read(path) -> tuple:   # pragma: no cover - runs in the child process
    import scipy.io as sio
    try:
        d = sio.loadmat(path)
        return ("ok", {k: _pack(v) for k, v in d.items() if not k.startswith("__")})
    except NotImplementedError:
        return ("err", "MATLAB v7.3 (HDF5) files are not supported; save with -v7")
    except MemoryError:
        return ("err", "not a readable MAT file (it asks for more memory than the reader allows)")
    except Exception as exc:   # noqa: BLE001 - any reader failure on a user file is a bad file
        return ("err", f"not a readable MAT file ({type(exc).__name__}: {str(exc)[:200]})")


class _Worker(KillableWorker):
    """The MAT reader's child process (:class:`circuitqp.worker.KillableWorker`)."""

    def __init__(self):
        super().__init__("circuitqp.io.mat_worker", ProblemFileError, _START_S, what="MAT reader process")

    def _ready(self, first: tuple) -> None:
        status, payload = first
        if status == "err":
            self._kill()
            raise ProblemFileError(f"the MAT reader process could not start ({type(payload).__name__}: {payload})")

    def load(self, path: str, timeout: float) -> dict:
        with self._lock:
            status, payload = self.request(
                os.fspath(path), timeout,
                f"{path}: not a readable MAT file (the reader did not finish within {timeout:g} s)",
                f"{path}: not a readable MAT file (the reader crashed on it)")
        if status == "err":
            raise ProblemFileError(f"{path}: {payload}")
        if status != "ok" or not isinstance(payload, dict):
            with self._lock:
                self._kill()
            raise ProblemFileError(f"{path}: not a readable MAT file (the reader answered out of turn)")
        try:
            return {k: _unpack(v) for k, v in payload.items()}
        except (ValueError, TypeError, IndexError) as exc:
            raise ProblemFileError(f"{path}: not a readable MAT file (inconsistent sparse matrix: {exc})") from None


_WORKER = _Worker()


def loadmat_isolated(path, timeout: float = 60.0) -> dict:
    """``scipy.io.loadmat(path)`` run in the worker process (``__header__``-style keys dropped). Values are
    ndarrays (numeric), ``scipy.sparse.csc_matrix`` or :class:`NonNumeric`. ProblemFileError for any file the
    reader refuses, crashes on, or takes longer than ``timeout`` seconds over."""
    return _WORKER.load(os.fspath(path), float(timeout))


if __name__ == "__main__":   # pragma: no cover - the worker process
    serve(Connection(int(sys.argv[1])), _read, setup=_limit_memory)
