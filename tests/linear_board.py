"""The linear-board model of the refinement law tests (imported by name; tests/ is on the path via its conftest)."""
import numpy as np


def rank_r_board(seed: int, n: int, r: int) -> tuple:
    """(K (n, n), M (n, n), b (n,), x* (n,)): a KKT-like matrix K, a board M = (I - E) K^-1 whose error E has rank
    r (<= n), a right-hand side b and the exact solution x* = K^-1 b (seeded)."""
    r = min(r, n)
    rng = np.random.default_rng(seed)
    K = rng.normal(size=(n, n)) + n * np.eye(n)
    E = 0.05 * rng.normal(size=(n, r)) @ rng.normal(size=(r, n)) / n
    M = (np.eye(n) - E) @ np.linalg.inv(K)
    b = rng.normal(size=n)
    return K, M, b, np.linalg.solve(K, b)
