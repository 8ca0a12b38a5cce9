"""Exact small dense QP solver for the per-step safety filter (diagonal Hessian), as a JIT kernel.

    minimize 1/2 z' diag(h) z + f' z   subject to   A z <= b,   lb <= z <= ub

With y = diag(h)^(1/2) z the problem is the least-distance problem min 1/2 ||y - y0||^2 s.t. G y <= c, which
Lawson & Hanson (Solving Least Squares Problems, 1974, ch. 23) reduce to one non-negative least-squares problem:
E = [G'; c'] ((n+1) x m), F = e_(n+1); with u = NNLS(E, F) and residual rho = E u - F the solution is
y = y0 - rho[:n] / rho[n], and ||rho|| = 0 certifies infeasibility. NNLS is Lawson-Hanson's active-set method
(finite; least-squares subproblems solved by Householder QR via numpy.linalg.lstsq). Meant for n <= ~20 variables
and a few dozen rows (here 4 variables, K + 1 rows + 7 bounds); it is cross-checked against casadi/daqp in tests.
"""
from __future__ import annotations

import numpy as np

from circuitqp.jit import njit

STATUS_OK = 0
STATUS_INFEASIBLE = 1
STATUS_MAXITER = 2


@njit
def _nnls(E, F, maxiter):
    m = E.shape[1]
    x = np.zeros(m)
    passive = np.zeros(m, dtype=np.bool_)
    scale = 0.0
    for i in range(E.shape[0]):
        for j in range(m):
            if abs(E[i, j]) > scale:
                scale = abs(E[i, j])
    tol = 1e-12 * max(scale, 1.0) * m
    it = 0
    status = 0
    while True:
        r = F - E @ x
        w = E.T @ r
        jmax = -1
        wmax = tol
        for j in range(m):
            if (not passive[j]) and w[j] > wmax:
                wmax = w[j]
                jmax = j
        if jmax < 0:
            break
        passive[jmax] = True
        while True:
            it += 1
            if it > maxiter:
                status = 2
                return x, status
            idx = np.flatnonzero(passive)
            Ep = np.ascontiguousarray(E[:, idx])
            sp = np.linalg.lstsq(Ep, F)[0]
            if np.all(sp > 0.0):
                x[:] = 0.0
                for k in range(idx.size):
                    x[idx[k]] = sp[k]
                break
            alpha = 1e300
            for k in range(idx.size):
                if sp[k] <= 0.0:
                    j = idx[k]
                    a = x[j] / (x[j] - sp[k])
                    if a < alpha:
                        alpha = a
            for k in range(idx.size):
                j = idx[k]
                x[j] = x[j] + alpha * (sp[k] - x[j])
                if x[j] <= tol * 1e-3 or (sp[k] <= 0.0 and abs(x[j]) <= 1e-15):
                    x[j] = 0.0
                    passive[j] = False
    return x, status


@njit
def solve_diag_qp(h, f, A, b, lb, ub):
    """Solve the QP above; h (n,) > 0, f (n,), A (p, n), b (p,) (+inf = no row), lb/ub (n,) (+-inf allowed).
    Returns (z (n,), status, lam (p + 2n,)) with status 0 = optimal, 1 = infeasible, 2 = iteration limit;
    lam are the row multipliers in the order [A rows, upper bounds, lower bounds]."""
    n = h.size
    p = A.shape[0]
    sq = np.sqrt(h)
    y0 = -f / sq
    mrows = 0
    for i in range(p):
        if np.isfinite(b[i]):
            mrows += 1
    for j in range(n):
        if np.isfinite(ub[j]):
            mrows += 1
        if np.isfinite(lb[j]):
            mrows += 1
    G = np.zeros((mrows, n))
    c = np.zeros(mrows)
    src = np.zeros(mrows, dtype=np.int64)
    k = 0
    for i in range(p):
        if np.isfinite(b[i]):
            for j in range(n):
                G[k, j] = A[i, j] / sq[j]
            c[k] = b[i]
            src[k] = i
            k += 1
    for j in range(n):
        if np.isfinite(ub[j]):
            G[k, j] = 1.0 / sq[j]
            c[k] = ub[j]
            src[k] = p + j
            k += 1
        if np.isfinite(lb[j]):
            G[k, j] = -1.0 / sq[j]
            c[k] = -lb[j]
            src[k] = p + n + j
            k += 1
    lam = np.zeros(p + 2 * n)
    # normalize the rows (conditioning); an all-zero row is either vacuous or infeasible
    nrm = np.zeros(mrows)
    gmax = 0.0
    for i in range(mrows):
        s2 = 0.0
        for j in range(n):
            s2 += G[i, j] * G[i, j]
        nrm[i] = np.sqrt(s2)
        if nrm[i] > gmax:
            gmax = nrm[i]
    for i in range(mrows):
        if nrm[i] <= 1e-13 * gmax:
            nrm[i] = 0.0
            for j in range(n):
                G[i, j] = 0.0
        if nrm[i] > 0.0:
            for j in range(n):
                G[i, j] /= nrm[i]
            c[i] /= nrm[i]
        else:
            if c[i] < 0.0:
                return y0 / sq, 1, lam
            c[i] = 1.0  # vacuous row, kept inactive
    if mrows == 0:
        return y0 / sq, 0, lam
    # shift: w = y - y0, G w <= c - G y0 ; LH form (-G) w >= -(c - G y0)
    cs = c - G @ y0
    # scale so that the LDP solution is O(1) (its accuracy degrades as 1/(1 + ||w||^2))
    sigma = 1.0
    for i in range(mrows):
        if abs(cs[i]) > sigma and cs[i] < 0.0:
            sigma = abs(cs[i])
    cs = cs / sigma
    E = np.zeros((n + 1, mrows))
    for i in range(mrows):
        for j in range(n):
            E[j, i] = -G[i, j]
        E[n, i] = -cs[i]
    F = np.zeros(n + 1)
    F[n] = 1.0
    u, st = _nnls(E, F, 20 * (mrows + n + 1))
    rho = E @ u - F
    nr = np.sqrt(np.sum(rho * rho))
    if st != 0:
        return y0 / sq, 2, lam
    if nr <= 1e-10 or abs(rho[n]) <= 1e-12:
        return y0 / sq, 1, lam
    w = -rho[:n] / rho[n] * sigma
    y = y0 + w
    # a posteriori feasibility check (rows are unit-norm): LDP theory gives G y <= c exactly when feasible
    ymax = 1.0
    for j in range(n):
        if abs(y[j]) > ymax:
            ymax = abs(y[j])
    for i in range(mrows):
        gi = 0.0
        for j in range(n):
            gi += G[i, j] * y[j]
        if gi - c[i] > 1e-9 * max(ymax, abs(c[i])):
            return y0 / sq, 1, lam
    z = y / sq
    # multipliers of the LDP: lambda = u / (-rho[n]) (KKT of min 1/2||w||^2 s.t. -G w >= -cs), unscaled by the
    # row norms
    scale_l = -sigma / rho[n]
    for i in range(mrows):
        if nrm[i] > 0.0:
            lam[src[i]] = u[i] * scale_l / nrm[i]
    return z, 0, lam
