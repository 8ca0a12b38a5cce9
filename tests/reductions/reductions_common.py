"""Shared inputs for the per-step reduction tests: seeded small QPs and the array form the steps work on."""
import numpy as np

from circuitqp.qp import QP
from circuitqp.reductions import ChangeOfVariables, OneSidedRows, RowScaling, ShiftLinearTerm, SignSplit
from circuitqp.testing import random_qp


def small_qp(seed: int) -> QP:
    """A seeded random QP (2-7 variables, 0-7 inequalities, bounds, equalities) of circuitqp.testing."""
    rng = np.random.default_rng(seed)
    return random_qp(rng, n=int(rng.integers(2, 8)), p=int(rng.integers(0, 8)), name=f"s{seed}")


def reduced(qp: QP, allow_dominant: bool = True) -> QP:
    """The QP after the three QP steps (one-sided rows, change of variables, shift): SignSplit's input."""
    for step in (OneSidedRows(), ChangeOfVariables(allow_dominant=allow_dominant), ShiftLinearTerm()):
        qp, _ = step.apply(qp)
    return qp


def array_in_siemens(qp: QP, r_min: float = 100.0, r_max: float = 10e6, hessian: str = "exact"):
    """The sign-split, row-scaled array of ``qp`` (RowScaling's output; may raise RangeError); ``hessian="paper"``
    takes the Cholesky change of variables for any non-diagonal H (as synthesize does)."""
    arr, _ = SignSplit().apply(reduced(qp, allow_dominant=(hessian == "exact")))
    arr, _ = RowScaling(r_min, r_max).apply(arr)
    return arr


def rel(a, b) -> float:
    """max |a - b| / max(1, max |b|)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b), initial=0.0) / max(1.0, float(np.max(np.abs(b), initial=0.0))))
