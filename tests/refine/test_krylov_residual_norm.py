"""The Krylov combination on the scaled exact residual (circuitqp.refine, ``krylov_norm="residual"``, session 6):
the FGMRES law in any fixed diagonal scaling, and the option's validation and effect on a 1 % board."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.refine import RefineError, _krylov, refine
from circuitqp.testing import random_qp

TRIMMED_1PCT = [{"name": "resistor_tol", "tol_pct": 1.0},
                {"name": "nic_mismatch", "tol_pct": 0.0, "matched": True, "margin": 0.0}]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 7), r=st.integers(1, 4))
def test_scaled_exact_residual_never_grows_and_is_exact(seed, n, r):
    """FGMRES law of refine._krylov with the residual measured in a fixed diagonal scaling D (as the rounds do:
    stationarity as the displacement it causes, rows scaled by 1/sqrt(A_i H^-1 A_i')): candidates of a linear
    inner solver M = (I - E) K^-1 with rank-r error E; |D (b - K u)| never grows and u is exact after r + 1
    inner answers."""
    r = min(r, n)
    rng = np.random.default_rng(seed)
    K = rng.normal(size=(n, n)) + n * np.eye(n)
    E = 0.05 * rng.normal(size=(n, r)) @ rng.normal(size=(r, n)) / n
    M = (np.eye(n) - E) @ np.linalg.inv(K)
    D = np.exp(rng.uniform(-3, 3, n))
    b = rng.normal(size=n)
    xs = np.linalg.solve(K, b)
    pts, res, zs = [], [], []
    u = np.zeros(n)
    norms = [np.linalg.norm(D * b)]
    for _ in range(r + 1):
        z = M @ (b - K @ u)
        pts.append(u + z)
        res.append(D * (b - K @ (u + z)))
        zs.append(z)
        u, _ = _krylov(pts, res, zs)
        norms.append(np.linalg.norm(D * (b - K @ u)))
    assert all(b2 <= b1 * (1 + 1e-9) + 1e-13 for b1, b2 in zip(norms[1:], norms[2:]))
    assert np.linalg.norm(u - xs) <= 1e-8 * np.linalg.norm(xs)


def test_bad_krylov_norm_raises():
    qp = random_qp(np.random.default_rng(1), n=3, p=2, q=0)
    with pytest.raises(RefineError):
        refine(qp, reference=None, krylov_norm="l1")


def test_exact_circuit_converges_in_one_round_with_either_norm():
    qp = random_qp(np.random.default_rng(8))
    for norm in ("residual", "error"):
        r = refine(qp, rounds=1, stop_kkt=0.0, krylov_norm=norm)
        assert r.rounds[1].rel_error <= 1e-9 and r.rounds[1].kkt <= 1e-9


# near misses of the session-5 benchmark (tools/bench_refine.py random, ideal engine): 1.7e-6, 1.2e-6, 1.0e-6
# after 3 rounds with the estimated-error norm
@pytest.mark.parametrize("seed", [72, 84, 110])
def test_residual_norm_reaches_1e6_where_the_error_norm_did_not(seed):
    qp = random_qp(np.random.default_rng(seed))
    kw = dict(rounds=3, board=TRIMMED_1PCT, board_seed=seed, stop_kkt=0.0)
    new = refine(qp, krylov_norm="residual", **kw)
    old = refine(qp, **kw)                         # default: krylov_norm="error"
    assert [rr.mode for rr in new.rounds[1:]] == ["superposition"] * 3
    assert old.rounds[3].rel_error > 1e-6
    assert new.rounds[3].rel_error <= 1e-6
