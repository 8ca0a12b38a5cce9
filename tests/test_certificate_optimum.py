"""Certificates of QPs whose optimum is not unique (LPs, singular H): an answer that passes every KKT condition and
differs from the reference only along a zero-curvature, zero-objective direction is another optimum, so its
rel_error is reported but not failed (``meta["alternative_optimum"]``); an answer of a QP with a unique optimum,
or a badly scaled variable whose curvature is only small next to the others', keeps its rel_error failure."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.certificate import certify
from circuitqp.qp import QP
from circuitqp.reference import solve_reference


def test_lp_face_is_an_alternative_optimum():
    qp = QP(np.zeros((2, 2)), [-1.0, -1.0], [[1.0, 1.0]], [1.0], lb=[0.0, 0.0], ub=[1.0, 1.0])
    ref = solve_reference(qp, "qpoases")
    x = np.array([0.5, 0.5])
    cert = certify(qp, x, y_ineq=[1.0], y_eq=None, y_lb=np.zeros(2), y_ub=np.zeros(2), reference_x=ref.x)
    assert cert.ok, cert.message()
    assert cert.rel_error > 1e-3                      # reported: the points differ
    assert cert.meta["alternative_optimum"]["hessian_residual"] == 0.0


def test_psd_null_direction_is_an_alternative_optimum():
    qp = QP([[1.0, 1.0], [1.0, 1.0]], [-1.0, -1.0], lb=[-1.0, -1.0], ub=[1.0, 1.0])
    cert = certify(qp, [0.3, 0.7], reference_x=[0.6, 0.4])
    assert cert.ok and "alternative_optimum" in cert.meta


def test_unique_optimum_keeps_its_rel_error_failure():
    qp = QP([[2.0, 0.0], [0.0, 2.0]], [-2.0, -2.0])
    cert = certify(qp, [1.0, 1.0 + 1e-4], reference_x=[1.0, 1.0])
    assert not cert.ok and not cert.meta


def test_badly_scaled_variable_is_not_waived():
    """curvature 2e-9 on x1 next to 2e9 on x0: x1 is determined (x1 = 0.5), only its terms are small."""
    qp = QP([[2e9, 0.0], [0.0, 2e-9]], [-1e9, -1e-9])
    cert = certify(qp, [0.5, 0.0], reference_x=[0.5, 0.5])
    assert not cert.ok
    assert [f["condition"] for f in cert.failures] == ["rel_error"] and not cert.meta


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.integers(2, 6))
def test_law_every_point_of_an_lp_face_is_certified(seed, n):
    """An LP over a box whose cost has zero entries: every x that agrees with the reference on the costed
    coordinates is optimal; its certificate passes, and when it is far from the reference it says why."""
    rng = np.random.default_rng(seed)
    c = rng.normal(size=n)
    c[rng.random(n) < 0.5] = 0.0
    qp = QP(np.zeros((n, n)), c, lb=np.zeros(n), ub=np.ones(n))
    ref = solve_reference(qp, "qpoases")
    x = ref.x.copy()
    free = c == 0.0
    x[free] = rng.random(int(free.sum()))
    cert = certify(qp, x, reference_x=ref.x)
    assert cert.ok, cert.message()
    assert abs(qp.objective(x) - ref.objective) <= 1e-12
    assert (cert.rel_error > cert.tol["rel_error"]) == ("alternative_optimum" in cert.meta)
