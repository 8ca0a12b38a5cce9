"""JIT kernels of the digital per-step arithmetic: reference trajectory, LQR command and the CLF-CBF-QP numbers
(the same formulas as :mod:`circuitqp.control.qp_builder`, written for speed; tests check they agree)."""
from __future__ import annotations

import numpy as np

from circuitqp.jit import njit


@njit
def min_jerk(s):
    """Quintic blend 10 s^3 - 15 s^4 + 6 s^5 and its first two derivatives in s, for s in [0, 1]."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    s3 = s2 * s
    return (10.0 * s3 - 15.0 * s3 * s + 6.0 * s3 * s2, 30.0 * s2 - 60.0 * s3 + 30.0 * s3 * s,
            60.0 * s - 180.0 * s2 + 120.0 * s3)


@njit
def reference(t, WP, out):
    """Piecewise min-jerk reference through waypoints WP (N, 4) rows (t_i, x_i, y_i, z_i): position, velocity,
    acceleration at time t into out (9,)."""
    n = WP.shape[0]
    if t <= WP[0, 0]:
        for j in range(3):
            out[j] = WP[0, 1 + j]
            out[3 + j] = 0.0
            out[6 + j] = 0.0
        return
    for i in range(n - 1):
        t0 = WP[i, 0]
        t1 = WP[i + 1, 0]
        if t <= t1:
            T = t1 - t0
            p, dp, ddp = min_jerk((t - t0) / T)
            for j in range(3):
                d = WP[i + 1, 1 + j] - WP[i, 1 + j]
                out[j] = WP[i, 1 + j] + d * p
                out[3 + j] = d * dp / T
                out[6 + j] = d * ddp / (T * T)
            return
    for j in range(3):
        out[j] = WP[n - 1, 1 + j]
        out[3 + j] = 0.0
        out[6 + j] = 0.0


@njit
def fill_filter(x, ref, ost, OB, K, P, gamma, k0, k1, hqp, rho, mu_min, mu_max, h, A, b, lb, ub, mu_d):
    """Fill the CLF-CBF-QP numbers (h (4,), A (K+1, 4), b (K+1,), lb/ub (4,)) and mu_d (3,) at plant state x
    (first 6 entries r, v), reference ref (9,) and obstacle states ost (K, 9) (centre, velocity, accel)."""
    xe = np.empty(6)
    for j in range(3):
        xe[j] = x[j] - ref[j]
        xe[3 + j] = x[3 + j] - ref[3 + j]
    for i in range(3):
        s = ref[6 + i]
        for j in range(6):
            s -= K[i, j] * xe[j]
        mu_d[i] = s
    nk = OB.shape[0]
    for k in range(nk):
        B = 0.0
        dB = 0.0
        vv = 0.0
        eWa = 0.0
        for j in range(3):
            wj = 1.0 / (OB[k, 8 + j] * OB[k, 8 + j])
            e = x[j] - ost[k, j]
            de = x[3 + j] - ost[k, 3 + j]
            B += wj * e * e
            dB += 2.0 * wj * e * de
            vv += 2.0 * wj * de * de
            eWa += 2.0 * wj * e * (mu_d[j] - ost[k, 6 + j])
            A[k, j] = -2.0 * wj * e
        B -= OB[k, 11] * OB[k, 11]
        A[k, 3] = 0.0
        b[k] = vv + eWa + k1 * dB + k0 * B
    Px = P @ xe
    V = 0.0
    for j in range(6):
        V += xe[j] * Px[j]
    drift = 0.0
    for j in range(3):
        drift += 2.0 * Px[j] * xe[3 + j] + 2.0 * Px[3 + j] * (mu_d[j] - ref[6 + j])
        A[nk, j] = 2.0 * Px[3 + j]
    A[nk, 3] = -1.0
    b[nk] = -gamma * V - drift
    for j in range(3):
        h[j] = hqp[j]
        lb[j] = mu_min[j] - mu_d[j]
        ub[j] = mu_max[j] - mu_d[j]
    h[3] = rho
    lb[3] = 0.0
    ub[3] = np.inf
