"""Degenerate LCPs of convex arrays: plain Lemke ends on a ray although a solution exists; the degenerate route
(circuitqp.sim.dc.degenerate_lcp_state: Lemke on M + eps I, then a basic solution of the support) finds one.

The instances are built like the port matrix of an array at a degenerate vertex: M = (P G)(P G)' with P = [I; sparse
combinations], i.e. some ports are sparse linear combinations of others (dependent active rows), and q is made from
a known complementary pair (z*, w*), so a solution exists by construction."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.errors import InfeasibleError
from circuitqp.sim.dc import degenerate_lcp_state, lemke


def _degenerate_lcp(seed: int, n: int = 60, r: int = 40, k: int = 50, spread: float = 3.0):
    """(M (n, n) PSD of rank <= r, q (n,)) with a solution z* of support k > r (so the currents are not unique)."""
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((r, r)) * np.exp(rng.uniform(-spread, spread, r))
    P = np.vstack([np.eye(r), rng.standard_normal((n - r, r)) * (rng.uniform(size=(n - r, r)) < 3.0 / r)])
    F = P @ G
    M = F @ F.T
    z = np.zeros(n)
    sup = rng.choice(n, k, replace=False)
    z[sup] = rng.uniform(0.1, 10, k)
    w = np.zeros(n)
    off = np.setdiff1d(np.arange(n), sup)
    w[off] = rng.uniform(0, 1, off.size) * (rng.uniform(size=off.size) > 0.5)
    return M, w - M @ z


def _state_solution(M, q, on):
    """Exact solve of the state: z_on = -M_on,on^-1 q_on, z = 0 elsewhere; (z, w = M z + q)."""
    K = np.flatnonzero(on)
    z = np.zeros(q.size)
    if K.size:
        z[K] = np.linalg.solve(M[np.ix_(K, K)], -q[K])
    return z, M @ z + q


@pytest.mark.parametrize("seed", [2, 3])
def test_plain_lemke_rays_on_a_feasible_degenerate_lcp_and_the_degenerate_route_solves_it(seed):
    M, q = _degenerate_lcp(seed)
    with pytest.raises(InfeasibleError):          # the failure the MM arrays showed (QPCBOEI2, QBANDM, ...)
        lemke(M, q)
    on = degenerate_lcp_state(M, q)
    z, w = _state_solution(M, q, on)
    scale = float(np.abs(q).max())
    assert np.linalg.matrix_rank(M[np.ix_(on, on)]) == on.sum()       # independent ports: a solvable state
    assert z.min() >= -1e-9 * max(1.0, float(z.max()))
    assert w.min() >= -1e-9 * scale
    assert np.abs(z * w).max() <= 1e-9 * scale * max(1.0, float(z.max()))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(8, 40))
def test_degenerate_route_gives_an_independent_complementary_state(seed, n):
    """Law: for a feasible PSD LCP with dependent ports, the proposed state has independent ports and its exact
    solve is complementary (z >= 0 on it, w >= 0 off it) to rounding."""
    r = max(2, (2 * n) // 3)
    M, q = _degenerate_lcp(seed, n=n, r=r, k=min(n - 1, r + 3), spread=1.0)
    on = degenerate_lcp_state(M, q)
    assert on is not None
    z, w = _state_solution(M, q, on)
    scale = float(np.abs(q).max())
    assert on.sum() <= np.linalg.matrix_rank(M)
    assert z.min() >= -1e-7 * max(1.0, float(z.max()))
    assert w.min() >= -1e-7 * scale


def test_degenerate_route_refuses_a_nonsymmetric_matrix():
    M = np.array([[1.0, 2.0], [0.0, 1.0]])
    assert degenerate_lcp_state(M, np.array([-1.0, -1.0])) is None
