"""Shared assertion of the io tests (imported by name from tests/io; not a conftest)."""
import numpy as np

from circuitqp.qp import QP


def assert_same_qp(a: QP, b: QP, c0: bool = True):
    """Exact equality of every matrix, vector (infinities included) and, optionally, c0."""
    for k in ("H", "A_ineq", "A_eq"):
        A, B = getattr(a, k), getattr(b, k)
        assert A.shape == B.shape, k
        assert (A != B).nnz == 0, k
    for k in ("f", "b_ineq", "b_eq", "lb", "ub"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    if c0:
        assert a.c0 == b.c0
