"""Seeded random problem generators shared by tests, tools and benchmarks."""
from __future__ import annotations

import numpy as np

from circuitqp.qp import QP


def random_qp(rng: np.random.Generator, n=None, p=None, q=None, name="rand") -> QP:
    """Strictly convex, feasible QP: 2–20 variables, 0–30 inequalities, 0–min(5, n-1) equalities (so the
    equalities are independent), non-diagonal H, linear term, finite bounds around a feasible point."""
    n = int(rng.integers(2, 21)) if n is None else n
    p = int(rng.integers(0, 31)) if p is None else p
    q = int(rng.integers(0, min(5, n - 1) + 1)) if q is None else q
    M = rng.normal(size=(n, n))
    H = M @ M.T / n + 0.5 * np.eye(n)
    x0 = rng.normal(size=n)
    A = rng.normal(size=(p, n))
    b = A @ x0 + rng.uniform(0.0, 1.0, p)
    E = rng.normal(size=(q, n))
    return QP(H, rng.normal(size=n) * 2, A, b, E, E @ x0, lb=x0 - 2, ub=x0 + 2, name=name)


def mpc_qp(n_states: int = 4, n_inputs: int = 2, horizon: int = 10, seed: int = 0, dt: float = 0.2,
           name: str | None = None) -> QP:
    """Seeded linear-MPC QP in the condensed-free (sparse) form, n = horizon*(n_states + n_inputs) variables.

    Variables y = [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N] (inputs and states interleaved per stage, so H and the
    dynamics rows are banded). Plant: ``n_states // 2`` double integrators (position, velocity; dt in s) plus a
    first-order state when ``n_states`` is odd, each driven by a seeded random mix of the inputs. Objective:
    sum_k (x_k - r)' Q (x_k - r) / 2 + u_k' R u_k / 2 with diagonal Q, R (terminal weight 2 Q; all weights within
    a factor 4 so the array fits the default resistor range), so H is diagonal and f = -Q r. Equalities
    x_{k+1} = A x_k + B u_k (x_0 seeded, moved to b_eq); bounds |u| <= u_max, |x| <= x_max with x_0 strictly
    inside (seeded; state bounds, and for some seeds input bounds, are active at the optimum). dt in s."""
    rng = np.random.default_rng(seed)
    import scipy.sparse as sp
    nx, nu, N = int(n_states), int(n_inputs), int(horizon)
    if nx < 1 or nu < 1 or N < 1:
        raise ValueError(f"mpc_qp: need n_states, n_inputs, horizon >= 1, got {nx}, {nu}, {N}")
    A = np.zeros((nx, nx))
    Bm = np.zeros((nx, nu))
    mix = rng.uniform(0.5, 1.0, size=(nx, nu)) * (rng.random((nx, nu)) < 0.3)
    for k in range(nx // 2):
        p, v = 2 * k, 2 * k + 1
        A[p, p] = A[v, v] = 1.0
        A[p, v] = dt
        j = k % nu
        mix[v, j] = max(mix[v, j], 1.0)
        Bm[p] = 0.5 * dt * dt * mix[v]
        Bm[v] = dt * mix[v]
    if nx % 2:
        A[-1, -1] = 0.9
        mix[-1, (nx // 2) % nu] = max(mix[-1, (nx // 2) % nu], 1.0)
        Bm[-1] = dt * mix[-1]
    q = rng.uniform(0.5, 1.0, nx)
    r = rng.uniform(0.5, 1.0, nu)
    ref = rng.normal(size=nx)
    x0 = rng.uniform(-0.5, 0.5, nx)
    x_max = np.maximum(np.abs(x0), np.abs(ref)) * rng.uniform(0.6, 1.1, nx) + 0.2
    x_max = np.maximum(x_max, np.abs(x0) + 0.1)
    u_max = rng.uniform(0.5, 1.5, nu)
    m = nx + nu
    n = N * m
    hdiag = np.concatenate([np.concatenate([r, q if k < N - 1 else 2 * q]) for k in range(N)])
    f = np.concatenate([np.concatenate([np.zeros(nu), -(q if k < N - 1 else 2 * q) * ref]) for k in range(N)])
    rows, cols, vals = [], [], []
    b_eq = np.zeros(N * nx)
    Ar, Ac = np.nonzero(A)
    Br, Bc = np.nonzero(Bm)
    for k in range(N):
        base = k * nx
        uo, xo = k * m, k * m + nu          # u_k, x_{k+1}
        # x_{k+1} - A x_k - B u_k = 0  (x_0 known: A x_0 goes to the right-hand side)
        rows += list(base + np.arange(nx))
        cols += list(xo + np.arange(nx))
        vals += [1.0] * nx
        rows += list(base + Br)
        cols += list(uo + Bc)
        vals += list(-Bm[Br, Bc])
        if k == 0:
            b_eq[:nx] = A @ x0
        else:
            xp = (k - 1) * m + nu
            rows += list(base + Ar)
            cols += list(xp + Ac)
            vals += list(-A[Ar, Ac])
    A_eq = sp.csr_matrix((vals, (rows, cols)), shape=(N * nx, n))
    ub = np.concatenate([np.concatenate([u_max, x_max]) for _ in range(N)])
    return QP(sp.diags(hdiag, format="csr"), f, None, None, A_eq, b_eq, lb=-ub, ub=ub,
              name=name or f"mpc_{nx}x{nu}x{N}_s{seed}", meta={"x0": x0, "horizon": N, "n_states": nx,
                                                                "n_inputs": nu})
