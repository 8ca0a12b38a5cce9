"""Crazyflie rigid-body plant, attitude controller and motor mixer (the 1 kHz inner loop), as JIT kernels.

State x (17,): position r (3) [m, world, z up], velocity v (3) [m/s], attitude quaternion q = (w, x, y, z) (4)
(body -> world), body rates omega (3) [rad/s], motor thrusts f (4) [N] (the first-order lag state; with
tau_motor = 0 the thrusts follow the command instantly).

    r' = v,   v' = R(q) [0, 0, sum f] / m + g,   q' = 1/2 q (x) (0, omega),
    omega' = J^-1 (tau - omega x J omega),   f' = (f_cmd - f) / tau_motor

X configuration, rotor i at (x_i, y_i) = arm/sqrt(2) * (sx_i, sy_i) with spin s_i:
    tau_x = sum f_i y_i,  tau_y = -sum f_i x_i,  tau_z = k_m/k_f * sum s_i f_i.

Integration: classical RK4 with the motor command held over each attitude tick (zero-order hold), quaternion
renormalized after each step.

Attitude control (quaternion-based, tilt-prioritized, after Brescianini & D'Andrea's nonlinear quadrocopter
attitude control): the desired body z axis is f_d / ||f_d||, the desired yaw is 0; the error quaternion
q_e = q^-1 (x) q_d (shortest way, q_e.w >= 0) gives tau = J (2 k_q,i q_e,vec,i - k_w,i omega_i) + omega x J omega,
with separate roll/pitch and yaw gains. Thrust magnitude = ||f_d|| (Section IV).
"""
from __future__ import annotations

import math

import numpy as np

from circuitqp.jit import njit
from circuitqp.control.crazyflie import CrazyflieParams

NX = 17
# rotor layout: (sx, sy, spin)
_LAYOUT = np.array([[1.0, -1.0, -1.0],
                    [-1.0, -1.0, 1.0],
                    [-1.0, 1.0, -1.0],
                    [1.0, 1.0, 1.0]])


def param_vector(p: CrazyflieParams, omega_tilt: float = 25.0, zeta_tilt: float = 0.9, omega_yaw: float = 6.0,
                 zeta_yaw: float = 1.0) -> np.ndarray:
    """Pack plant and attitude-controller numbers for the kernels (see :func:`unpack` for the layout).
    omega_* [rad/s], zeta_* [-]: natural frequency / damping of the small-angle attitude error dynamics."""
    p.validate()
    Jx, Jy, Jz = p.inertia
    d = p.arm / math.sqrt(2.0)
    M = np.zeros((4, 4))                 # [T, tx, ty, tz] = M f
    for i in range(4):
        sx, sy, s = _LAYOUT[i]
        M[0, i] = 1.0
        M[1, i] = d * sy
        M[2, i] = -d * sx
        M[3, i] = p.yaw_ratio * s
    Minv = np.linalg.inv(M)
    kq = np.array([omega_tilt ** 2, omega_tilt ** 2, omega_yaw ** 2])
    kw = np.array([2 * zeta_tilt * omega_tilt, 2 * zeta_tilt * omega_tilt, 2 * zeta_yaw * omega_yaw])
    return np.concatenate([[p.mass, Jx, Jy, Jz, p.tau_motor, p.f_min, p.f_max, p.g], M.ravel(), Minv.ravel(),
                           kq, kw])


@njit
def _deriv(x, fc, P, out):
    m = P[0]
    Jx = P[1]
    Jy = P[2]
    Jz = P[3]
    tau_m = P[4]
    g = P[7]
    qw = x[6]
    qx = x[7]
    qy = x[8]
    qz = x[9]
    wx = x[10]
    wy = x[11]
    wz = x[12]
    if tau_m > 0.0:
        f0 = x[13]
        f1 = x[14]
        f2 = x[15]
        f3 = x[16]
    else:
        f0 = fc[0]
        f1 = fc[1]
        f2 = fc[2]
        f3 = fc[3]
    T = f0 + f1 + f2 + f3
    tx = P[12] * f0 + P[13] * f1 + P[14] * f2 + P[15] * f3
    ty = P[16] * f0 + P[17] * f1 + P[18] * f2 + P[19] * f3
    tz = P[20] * f0 + P[21] * f1 + P[22] * f2 + P[23] * f3
    # body z axis in world: third column of R(q)
    bx = 2.0 * (qx * qz + qw * qy)
    by = 2.0 * (qy * qz - qw * qx)
    bz = 1.0 - 2.0 * (qx * qx + qy * qy)
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = T * bx / m
    out[4] = T * by / m
    out[5] = T * bz / m - g
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy + qz * wx - qx * wz)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    out[10] = (tx - (Jz - Jy) * wy * wz) / Jx
    out[11] = (ty - (Jx - Jz) * wz * wx) / Jy
    out[12] = (tz - (Jy - Jx) * wx * wy) / Jz
    if tau_m > 0.0:
        for i in range(4):
            out[13 + i] = (fc[i] - x[13 + i]) / tau_m
    else:
        for i in range(4):
            out[13 + i] = 0.0


@njit
def rk4_step(x, fc, P, dt, work):
    """One RK4 step of length dt [s] in place on x (17,) with motor command fc (4,) [N]; work (5, 17) scratch."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xt = work[4]
    _deriv(x, fc, P, k1)
    for i in range(NX):
        xt[i] = x[i] + 0.5 * dt * k1[i]
    _deriv(xt, fc, P, k2)
    for i in range(NX):
        xt[i] = x[i] + 0.5 * dt * k2[i]
    _deriv(xt, fc, P, k3)
    for i in range(NX):
        xt[i] = x[i] + dt * k3[i]
    _deriv(xt, fc, P, k4)
    for i in range(NX):
        x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    n = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    for i in range(6, 10):
        x[i] /= n
    if P[4] <= 0.0:
        for i in range(4):
            x[13 + i] = fc[i]


@njit
def attitude_mixer(x, fd, P, fc):
    """Thrust ||f_d|| and quaternion attitude torques aligning body z with f_d (3,) [N], mixed to motor commands
    fc (4,) [N] clipped to [f_min, f_max]. Returns the number of clipped motors."""
    Jx = P[1]
    Jy = P[2]
    Jz = P[3]
    T = math.sqrt(fd[0] * fd[0] + fd[1] * fd[1] + fd[2] * fd[2])
    if T > 1e-9:
        zx = fd[0] / T
        zy = fd[1] / T
        zz = fd[2] / T
    else:
        zx = 0.0
        zy = 0.0
        zz = 1.0
    # desired quaternion, yaw 0: rotation of e3 onto z_d about axis e3 x z_d = (-zy, zx, 0)
    if zz > -0.999999:
        c = math.sqrt(0.5 * (1.0 + zz))
        s = 0.5 / c
        dw = c
        dx = -zy * s
        dy = zx * s
        dz = 0.0
    else:
        dw = 0.0
        dx = 1.0
        dy = 0.0
        dz = 0.0
    qw = x[6]
    qx = x[7]
    qy = x[8]
    qz = x[9]
    # q_e = conj(q) (x) q_d
    ew = qw * dw + qx * dx + qy * dy + qz * dz
    ex = qw * dx - qx * dw - qy * dz + qz * dy
    ey = qw * dy + qx * dz - qy * dw - qz * dx
    ez = qw * dz - qx * dy + qy * dx - qz * dw
    if ew < 0.0:
        ex = -ex
        ey = -ey
        ez = -ez
    wx = x[10]
    wy = x[11]
    wz = x[12]
    ax = 2.0 * P[40] * ex - P[43] * wx
    ay = 2.0 * P[41] * ey - P[44] * wy
    az = 2.0 * P[42] * ez - P[45] * wz
    tx = Jx * ax + (Jz - Jy) * wy * wz
    ty = Jy * ay + (Jx - Jz) * wz * wx
    tz = Jz * az + (Jy - Jx) * wx * wy
    nclip = 0
    for i in range(4):
        v = P[24 + 4 * i] * T + P[25 + 4 * i] * tx + P[26 + 4 * i] * ty + P[27 + 4 * i] * tz
        if v < P[5]:
            v = P[5]
            nclip += 1
        elif v > P[6]:
            v = P[6]
            nclip += 1
        fc[i] = v
    return nclip


@njit
def obstacle_state(t, OB, out):
    """Obstacle centres/velocities/accelerations at time t for the sinusoidal motion model.
    OB (K, 13) or (K, 14): c0 (3), amplitude a (3), omega [rad/s], phase [rad], axes (3), D, t_on [s]
    [, n_cycles]; c(t) = c0 + a sin(omega (t - t_on) + phase) for t_on <= t <= t_on + n_cycles 2 pi / omega
    (n_cycles = 0 or a 13-column row: forever); frozen (zero velocity and acceleration) outside that interval.
    out (K, 9): centre, velocity, acceleration."""
    for k in range(OB.shape[0]):
        tt = t - OB[k, 12]
        w = OB[k, 6]
        moving = 1.0
        if tt < 0.0:
            tt = 0.0
            moving = 0.0
        if OB.shape[1] > 13 and OB[k, 13] > 0.0 and w > 0.0:
            t_end = OB[k, 13] * 2.0 * math.pi / w
            if tt > t_end:
                tt = t_end
                moving = 0.0
        s = math.sin(w * tt + OB[k, 7])
        c = math.cos(w * tt + OB[k, 7])
        for j in range(3):
            a = OB[k, 3 + j]
            out[k, j] = OB[k, j] + a * s
            out[k, 3 + j] = moving * a * w * c
            out[k, 6 + j] = -moving * a * w * w * s


@njit
def barrier_values(r, OB, ost, out):
    """B_k(r) (K,) of eq. (18) for obstacle states ost (K, 9) from :func:`obstacle_state`."""
    for k in range(OB.shape[0]):
        s = 0.0
        for j in range(3):
            e = (r[j] - ost[k, j]) / OB[k, 8 + j]
            s += e * e
        out[k] = s - OB[k, 11] * OB[k, 11]


@njit
def run_ticks(x, mu_now, mu_next, switch_tick, n_ticks, t0, dt, P, OB, work, fd, fc, ost, bvals,
              log_x, log_t, log_b, log_row):
    """Advance the plant n_ticks attitude ticks of dt [s] from time t0. The virtual acceleration mu_now (3,) is
    applied until tick ``switch_tick`` (the delayed arrival of the new command), mu_next from then on.
    Logs state, time and the obstacle barriers after every tick from row log_row. Returns the clipped-motor
    count."""
    m = P[0]
    g = P[7]
    nclip = 0
    for i in range(n_ticks):
        if i >= switch_tick:
            mu = mu_next
        else:
            mu = mu_now
        fd[0] = m * mu[0]
        fd[1] = m * mu[1]
        fd[2] = m * (mu[2] + g)
        nclip += attitude_mixer(x, fd, P, fc)
        rk4_step(x, fc, P, dt, work)
        t = t0 + (i + 1) * dt
        obstacle_state(t, OB, ost)
        barrier_values(x, OB, ost, bvals)
        row = log_row + i
        for j in range(NX):
            log_x[row, j] = x[j]
        log_t[row] = t
        for k in range(OB.shape[0]):
            log_b[row, k] = bvals[k]
    return nclip
