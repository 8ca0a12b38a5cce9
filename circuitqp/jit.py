"""Optional numba JIT for the per-step kernels: ``njit`` compiles with numba when it is installed and is the
identity otherwise (the kernels are plain Python/numpy code and give the same numbers, only slower)."""
from __future__ import annotations

import os

try:  # pragma: no cover - exercised implicitly
    if os.environ.get("CIRCUITQP_NO_JIT"):
        raise ImportError("disabled by CIRCUITQP_NO_JIT")
    from numba import njit as _numba_njit

    HAVE_NUMBA = True

    def njit(fn):
        """numba.njit(cache=True, fastmath=False) when numba is available."""
        return _numba_njit(cache=True)(fn)
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

    def njit(fn):
        """Identity (numba is not installed)."""
        return fn
