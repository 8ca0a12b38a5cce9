"""Compiled (numba, when installed) kernel of the board firmware's circuit-parameter map (see
:class:`circuitqp.board.model.Firmware`): plain loops over the rows, the same numbers with or without numba."""
from __future__ import annotations

import math

import numpy as np

from circuitqp.jit import njit


@njit
def nearest_g(g, r_ab, r_w, steps):
    """(code, conductance) of the rheostat setting R = r_w + r_ab code / steps nearest to conductance g (S),
    rounded in conductance; code -1 (open, 0 S) when g <= 0 or open is nearer."""
    if not (g > 0.0):
        return -1, 0.0
    x = (1.0 / g - r_w) / r_ab * steps
    c_lo = math.floor(x)
    if c_lo < 0.0:
        c_lo = 0.0
    if c_lo > steps:
        c_lo = float(steps)
    c_hi = c_lo + 1.0
    if c_hi > steps:
        c_hi = float(steps)
    g_lo = 1.0 / (r_w + r_ab * c_lo / steps)
    g_hi = 1.0 / (r_w + r_ab * c_hi / steps)
    if abs(g_lo - g) <= abs(g_hi - g):
        code, gq = c_lo, g_lo
    else:
        code, gq = c_hi, g_hi
    if abs(g) < abs(gq - g):
        return -1, 0.0
    return int(code), gq


@njit
def below_g(g, r_ab, r_w, steps):
    """(code, conductance) of the largest rheostat conductance not above g (S): R rounded up; -1 when even the
    full-scale resistance conducts more than g."""
    if not (g > 0.0):
        return -1, 0.0
    x = (1.0 / g - r_w) / r_ab * steps
    c = math.ceil(x - 1e-12)
    if c < 0.0:
        c = 0.0
    if c > steps:
        return -1, 0.0
    return int(c), 1.0 / (r_w + r_ab * c / steps)


@njit
def firmware_map(h, A, b, k, nd, r_ab, r_w_pot, steps_pot, r_ab_nom, r_w_nic, steps_nic, nic_ratio, g_m,
                 star_idx, nic_idx, cross_idx, ground_idx, pairs, box_j, alphas, kappa_margin,
                 dac_vmin, dac_vmax, dac_bits, v_lo, v_hi, codes, dac, clamped):
    """Fill ``codes`` (n_pots,) (-1 = open), ``dac`` (nd + 7,) and ``clamped`` (nd + 7,) bool; return
    (kappa, status): status 0 ok, 1 + d: dynamic row d has no coefficient, 1001 + d: no setting of row d keeps
    its NIC set resistor in range."""
    nv = 4
    for i in range(codes.size):
        codes[i] = -1
    gq_best = np.zeros((nd, nv))
    alpha_best = np.zeros(nd)
    G = np.zeros(nd)
    for d in range(nd):
        gmax = 0.0
        for j in range(nv):
            v = abs(A[d, j]) / k[j]
            if v > gmax:
                gmax = v
        if gmax <= 0.0:
            return 0.0, 1 + d
        best = np.inf
        cz_best = -1
        cbest = np.full(nv, -1)
        for a_i in range(alphas.size):
            alpha = 1.0 / ((r_w_pot + alphas[a_i] * r_ab_nom) * gmax)
            err = 0.0
            gs = 0.0
            Gq = 0.0
            cc = np.full(nv, -1)
            gg = np.zeros(nv)
            for j in range(nv):
                g = alpha * abs(A[d, j]) / k[j]
                side = 0 if A[d, j] >= 0 else 1
                c, gq = nearest_g(g, r_ab[star_idx[d, j, side]], r_w_pot, steps_pot)
                cc[j] = c
                gg[j] = gq
                err += abs(gq - g)
                gs += g
                Gq += gq
            err /= gs
            if Gq > 0.0:
                # never stronger than the stars: a NIC above its row's conductance sum makes the conducting row
                # a net negative conductance (latch-up, no consistent diode state)
                cz, gz = below_g(Gq / nic_ratio, r_ab[nic_idx[d]], r_w_nic, steps_nic)
                if cz >= 0:
                    err += abs(gz * nic_ratio - Gq) / Gq
                else:
                    err = np.inf
            else:
                cz = -1
                err = np.inf
            if err < best:
                best = err
                cz_best = cz
                alpha_best[d] = alpha
                for j in range(nv):
                    cbest[j] = cc[j]
                    gq_best[d, j] = gg[j]
        if not (best < np.inf):
            return 0.0, 1001 + d
        for j in range(nv):
            side = 0 if A[d, j] >= 0 else 1
            codes[star_idx[d, j, side]] = cbest[j]
            G[d] += gq_best[d, j]
        codes[nic_idx[d]] = cz_best
    # natural Hessian of the stars in u = k x: O_jl = sum_d s_dj s_dl g_dj g_dl / G_d
    O = np.zeros((nv, nv))
    for d in range(nd):
        for j in range(nv):
            sj = gq_best[d, j] if A[d, j] >= 0 else -gq_best[d, j]
            for l in range(nv):
                sl = gq_best[d, l] if A[d, l] >= 0 else -gq_best[d, l]
                O[j, l] += sj * sl / G[d]
    D = np.zeros(nv)
    for j in range(nv):
        for d in range(nd):
            D[j] += gq_best[d, j]
        D[j] -= O[j, j]
    for p in range(pairs.shape[0]):
        j = pairs[p, 0]
        l = pairs[p, 1]
        o = O[j, l]
        if o == 0.0:
            continue
        t0 = 2 if o > 0 else 0
        tot = 0.0
        for t in range(t0, t0 + 2):
            c, gq = nearest_g(abs(o) / 2.0, r_ab[cross_idx[p, t]], r_w_pot, steps_pot)
            codes[cross_idx[p, t]] = c
            tot += gq
        D[j] += tot
        D[l] += tot
    for j in range(nv):
        D[j] += 2.0 * g_m[j]
    g_floor = 2.0 / r_ab_nom
    kappa = 0.0
    for j in range(nv):
        v = (D[j] + 2.0 * g_floor) * k[j] ** 2 / h[j]
        if v > kappa:
            kappa = v
    kappa *= 1.0 + kappa_margin
    for j in range(nv):
        gb = 0.5 * (kappa * h[j] / k[j] ** 2 - D[j])
        for s in range(2):
            c, gq = nearest_g(gb, r_ab[ground_idx[j, s]], r_w_pot, steps_pot)
            codes[ground_idx[j, s]] = c
    lsb = (dac_vmax - dac_vmin) / 2.0 ** dac_bits
    hi = min(dac_vmax - lsb, v_hi)
    lo = max(dac_vmin, v_lo)
    top = 2 ** dac_bits - 1
    for i in range(nd + box_j.size):
        if i < nd:
            v = alpha_best[i] * b[i] / G[i]
        else:
            v = b[i] * k[box_j[i - nd]]
        cl = not (lo <= v <= hi)
        clamped[i] = cl
        if not (v == v):
            v = hi
        if v > hi:
            v = hi
        if v < lo:
            v = lo
        c = round((v - dac_vmin) / lsb)
        if c < 0:
            c = 0
        if c > top:
            c = top
        dac[i] = c
    return kappa, 0


@njit
def secular_rank1(lam, p, q, maxit, X, Y, mu, s):
    """Eigendecomposition of T = diag(lam) + p q^T (complex, r x r) from the roots of the secular equation:
    mu_i solves mu = lam_i + w_i / (1 + h_i(mu)), w = p * q, h_i(mu) = sum_{j != i} w_j / (lam_j - mu) (Newton
    from lam_i + w_i). Right eigenvectors X[:, i] = rho_i q_i p_j / (mu_i - lam_j) (j != i), X[i, i] = 1; left
    eigenvectors Y[i, :] = rho_i p_i q_j / (mu_i - lam_j), Y[i, i] = 1, rho_i = 1 / (1 + h_i(mu_i)); s_i = Y[i] X[:, i].
    Fills X, Y (r, r), mu, s (r,); returns (status, max eigenvalue condition number ||Y_i|| ||X_i|| / |s_i|):
    status 0 ok, 1 a root did not converge, 2 two roots coincide (to 1e-10 relative), 3 a pole was hit."""
    r = lam.size
    w = p * q
    rho = np.empty(r, np.complex128)
    for i in range(r):
        m = lam[i] + w[i]
        ok = False
        h = 0.0 + 0.0j
        for it in range(maxit):
            h = 0.0 + 0.0j
            hp = 0.0 + 0.0j
            for j in range(r):
                if j != i:
                    dd = lam[j] - m
                    if dd == 0.0:
                        return 3, np.inf
                    inv = 1.0 / dd
                    t = w[j] * inv
                    h += t
                    hp += t * inv
            den = 1.0 + h
            if den == 0.0:
                return 3, np.inf
            F = m - lam[i] - w[i] / den
            Fp = 1.0 - w[i] * hp / (den * den)
            if Fp == 0.0:
                return 3, np.inf
            step = F / Fp
            m = m - step
            if abs(step) <= 1e-13 * abs(m) or F == 0.0:
                ok = True
                break
        if not ok:
            return 1, np.inf
        h = 0.0 + 0.0j
        for j in range(r):
            if j != i:
                dd = lam[j] - m
                if dd == 0.0:
                    return 3, np.inf
                h += w[j] / dd
        mu[i] = m
        if 1.0 + h == 0.0:
            return 3, np.inf
        rho[i] = 1.0 / (1.0 + h)
    for i in range(r):
        ai = mu[i].real * mu[i].real + mu[i].imag * mu[i].imag
        for j in range(i + 1, r):
            dr = mu[i].real - mu[j].real
            di = mu[i].imag - mu[j].imag
            aj = mu[j].real * mu[j].real + mu[j].imag * mu[j].imag
            if dr * dr + di * di <= 1e-20 * max(ai, aj):
                return 2, np.inf
    kmax = 0.0
    for i in range(r):
        ri = rho[i]
        si = 1.0 + 0.0j
        nx = 1.0
        ny = 1.0
        for j in range(r):
            if j == i:
                X[j, i] = 1.0
                Y[i, j] = 1.0
                continue
            dd = mu[i] - lam[j]
            if dd == 0.0:
                return 3, np.inf
            inv = ri / dd
            xv = q[i] * p[j] * inv
            yv = p[i] * q[j] * inv
            X[j, i] = xv
            Y[i, j] = yv
            si += yv * xv
            nx += xv.real * xv.real + xv.imag * xv.imag
            ny += yv.real * yv.real + yv.imag * yv.imag
        s[i] = si
        if si == 0.0:
            return 3, np.inf
        kc = math.sqrt(nx * ny) / abs(si)
        if kc > kmax:
            kmax = kc
    return 0, kmax


@njit
def closed_form_step(Wr, Wi, yproj, xs, Bdm, dw, Bm, w, inv_lam, Er, Ei, Ew, absEyV, tol, check, absO, lsb, lam, T,
                     Vr, Vi, Oy, Ow, c, xi_inf, g_inf, x_out):
    """The board's closed-form step in one pass (see ``Board._closed_form``), with the complex matrices split into
    real and imaginary parts (W = Vinv = Wr + i Wi, EyV = Er + i Ei, V = Vr + i Vi): modal amplitudes
    c = W (yproj xs) + Bdm dw - xi_inf with xi_inf = -(Bm w) / lam, steady switching functions
    g_inf = Re(EyV xi_inf) + Ew w, the state at T x_out = Oy Re(V (xi_inf + exp(lam T) c)) + Ow w. Fills c, xi_inf,
    g_inf (when ``check``) and x_out; returns (crude switching bound violated somewhere, every ADC row's modal
    amplitude sum <= lsb)."""
    r = lam.size
    y0 = np.empty(r)
    for i in range(r):
        s = 0.0
        for j in range(xs.size):
            s += yproj[i, j] * xs[j]
        y0[i] = s
    xr = np.empty(r)
    xim = np.empty(r)
    ac = np.empty(r)
    for i in range(r):
        a = 0.0 + 0.0j
        for j in range(w.size):
            a += Bm[i, j] * w[j]
        xi = -a * inv_lam[i]
        xi_inf[i] = xi
        xr[i] = xi.real
        xim[i] = xi.imag
        sr = 0.0
        si = 0.0
        for j in range(r):
            sr += Wr[i, j] * y0[j]
            si += Wi[i, j] * y0[j]
        d = 0.0 + 0.0j
        for j in range(dw.size):
            d += Bdm[i, j] * dw[j]
        cc = complex(sr, si) + d - xi
        c[i] = cc
        ac[i] = abs(cc)
    bad = False
    if check:
        for e in range(Er.shape[0]):
            g = 0.0
            b = 0.0
            for i in range(r):
                g += Er[e, i] * xr[i] - Ei[e, i] * xim[i]
                b += absEyV[e, i] * ac[i]
            for j in range(w.size):
                g += Ew[e, j] * w[j]
            g_inf[e] = g
            if g - b < -tol[e]:
                bad = True
    settled0 = True
    for o in range(absO.shape[0]):
        s = 0.0
        for i in range(r):
            s += absO[o, i] * ac[i]
        if s > lsb:
            settled0 = False
    tr = np.empty(r)
    ti = np.empty(r)
    for i in range(r):
        v = xi_inf[i] + np.exp(lam[i] * T) * c[i]
        tr[i] = v.real
        ti[i] = v.imag
    yt = np.empty(Vr.shape[0])
    for k in range(Vr.shape[0]):
        s = 0.0
        for i in range(r):
            s += Vr[k, i] * tr[i] - Vi[k, i] * ti[i]
        yt[k] = s
    for n in range(Oy.shape[0]):
        s = 0.0
        for k in range(yt.size):
            s += Oy[n, k] * yt[k]
        for j in range(w.size):
            s += Ow[n, j] * w[j]
        x_out[n] = s
    return bad, settled0


@njit
def row_violation(A, b, x, ncols):
    """max_i (A_i x - b_i) / ||A_i[:ncols]|| (rows with a zero norm unscaled): the MCU's answer check."""
    worst = -np.inf
    for i in range(A.shape[0]):
        s = 0.0
        n2 = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * x[j]
            if j < ncols:
                n2 += A[i, j] * A[i, j]
        v = (s - b[i]) / (math.sqrt(n2) if n2 > 0.0 else 1.0)
        if v > worst:
            worst = v
    return worst
