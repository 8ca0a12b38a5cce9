"""Native transient analysis: exact piecewise-linear integration with event location, a stiff BDF2 integrator for
smooth nonlinear devices, and the DC operating point.

Exact engine (``method="exact"``; linear elements + ideal diodes, hence op-amp macro-models with clamps)
    For fixed diode states the circuit is a linear descriptor system; ``Circuit.reduce`` turns it into
    y' = A y + B w(t) + Bd w'(t) on its dynamic subspace. With A = V diag(lambda) V^-1 and source waveforms that
    are, between breakpoints, sums of c*tau^p*exp(mu*tau) (DC, PWL, PULSE, SIN), the modal solution is closed form:
    xi(tau) = exp(lambda*tau) xi0 + sum_terms a*Phi_p(lambda, mu, tau). Every diode has a linear switching function
    (current when on, reverse voltage when off); it is sampled on the output grid (refined for underdamped modes),
    a sign change is located by Brent's method on the exact solution, the diode flips, the new state set is made
    consistent (value and slope of every switching function), and integration restarts from the continuous
    capacitor state. Nearly defective A (condition of V > 1e8) falls back to matrix exponentials of the
    input-augmented system.
BDF engine (``method="bdf"``; any devices)
    Variable-step BDF2 (backward Euler after breakpoints and events) on the full sparse MNA with Newton and the
    devices' analytic Jacobians, step control on the local truncation error, steps capped at the output step;
    piecewise-linear devices switch when their switching function changes sign (the step is cut back to the
    crossing).
Index 2
    A circuit whose exact reduction raises ``HigherIndexError`` (node voltages that are algebraic multipliers of
    capacitive nets, e.g. the ideal array with capacitance on the variable nets only) is integrated by the BDF
    engine when ``method="auto"`` (``counters["fallback"]`` says so); ``method="exact"`` re-raises.
Operating point
    Ideal diodes: linear complementarity on the diode ports (Lemke); smooth devices: Newton with junction
    limiting, then gmin stepping, then source stepping.
"""
from __future__ import annotations

import math
import time as _time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import brentq

from circuitqp.errors import InputError, SimulationError, SingularCircuitError
from circuitqp.jit import HAVE_NUMBA, njit
from circuitqp.sim.integrator import StiffEngine
from circuitqp.sim.engines import ENGINES, EngineSpec, engine, register  # noqa: F401 (ENGINES re-export)
from circuitqp.sim.events import _event_rows, _event_tols, _factor, _scales  # noqa: F401 (re-export)
from circuitqp.sim.mna import Circuit, HigherIndexError
from circuitqp.sim.op import (BLOCK_PIVOT_MIN, _newton, _op_block, _op_greedy, _op_lcp,  # noqa: F401
                              _op_mixed, _op_newton, _op_newton_states, _violations, operating_point)
from circuitqp.sim.result import TransientResult

V_LIMIT = 1e4   # |V| beyond which a run is declared divergent (V)


class blas_threads:
    """Context manager limiting the OpenBLAS libraries loaded by numpy/scipy to ``n`` threads (restored on
    exit). The engines make many small dense products; with several BLAS threads on a loaded machine each one
    can wait milliseconds for a descheduled worker."""

    _names = ("openblas_{}_num_threads", "scipy_openblas_{}_num_threads64_", "scipy_openblas_{}_num_threads",
              "openblas_{}_num_threads64_")

    def __init__(self, n: int = 1):
        self.n = n
        self.saved = []

    _cache = None          # (len(sys.modules) at the last scan, [(get, set)])

    @classmethod
    def _libs(cls):
        """(get, set) thread-count functions of every OpenBLAS library loaded in this process. The scan of
        /proc/self/maps (~1-2 ms) is cached and redone only when modules were imported since (an extension
        module is how another OpenBLAS would get loaded)."""
        import ctypes
        import sys
        hit = cls._cache
        if hit is not None and hit[0] == len(sys.modules):
            return hit[1]
        n_mod = len(sys.modules)
        out = []
        try:
            paths = {ln.split()[-1] for ln in open("/proc/self/maps") if "openblas" in ln.lower()}
        except OSError:  # pragma: no cover - non-Linux
            return out
        for pth in sorted(paths):
            try:
                lib = ctypes.CDLL(pth)
            except OSError:  # pragma: no cover
                continue
            for nm in cls._names:
                try:
                    out.append((getattr(lib, nm.format("get")), getattr(lib, nm.format("set"))))
                    break
                except AttributeError:
                    continue
        cls._cache = (n_mod, out)
        return out

    def __enter__(self):
        for get, set_ in self._libs():
            self.saved.append((set_, get()))
            set_(self.n)
        return self

    def __exit__(self, *exc):
        for set_, n in self.saved:
            set_(n)
        self.saved = []
        return False


# ============================================================================================================
# input checking
def check_tran(step, stop, start: float = 0.0) -> tuple:
    """Validate .tran parameters (s); raise InputError naming the bad one."""
    try:
        step, stop, start = float(step), float(stop), float(start or 0.0)
    except (TypeError, ValueError):
        raise InputError(f".tran: step, stop and start must be numbers, got {step!r}, {stop!r}, {start!r}") from None
    if not all(map(math.isfinite, (step, stop, start))):
        raise InputError(f".tran: step {step}, stop {stop} and start {start} must be finite")
    if step <= 0:
        raise InputError(f".tran: step must be > 0 s, got {step:g}")
    if start < 0:
        raise InputError(f".tran: start time must be >= 0 s, got {start:g}")
    if stop <= start:
        raise InputError(f".tran: stop time {stop:g} s must be after the start time {start:g} s")
    if step > stop - start:
        raise InputError(f".tran: step {step:g} s is longer than the simulated interval {stop - start:g} s")
    if (stop - start) / step > 5e6:
        raise InputError(f".tran: {(stop - start) / step:.3g} output points (step {step:g} s, stop {stop:g} s) "
                         "is more than 5e6; use a larger step")
    return step, stop, start


def output_grid(step, stop, start=0.0) -> np.ndarray:
    n = int(round((stop - start) / step))
    t = start + step * np.arange(n + 1)
    t[-1] = min(t[-1], stop)
    if t[-1] < stop * (1 - 1e-12):
        t = np.append(t, stop)
    return t


# ============================================================================================================
# operating point (circuitqp.sim.op) and the PL switching functions (circuitqp.sim.events), re-exported
# here for callers that import them from this module


# ============================================================================================================
# modal propagation (exact engine)
def _flush(M, rel: float = 1e-30):
    """Zero entries below rel*max|M| (subnormal numbers make BLAS calls orders of magnitude slower)."""
    if M.size == 0:
        return M
    a = np.abs(M)
    thr = max(rel * a.max(), 1e-290)
    tiny = a < thr
    if not np.any(tiny & (a != 0)):
        return M                  # nothing to flush (zeros stay zeros): no copy
    out = np.where(tiny, 0.0, M)
    return out.astype(M.dtype, copy=False)


def _exp(z):
    """exp(z) with underflow flushed to exact zero (no subnormals)."""
    z = np.asarray(z)
    if np.iscomplexobj(z):
        small = z.real < -600.0
        return np.where(small, 0.0, np.exp(np.where(small, 0.0, z)))
    return np.where(z < -600.0, 0.0, np.exp(np.maximum(z, -600.0)))


def _phi(lam: np.ndarray, mu: complex, p: int, tau: np.ndarray, el: np.ndarray | None = None) -> np.ndarray:
    """Phi_p(lambda, mu, tau) = int_0^tau exp(lambda (tau - s)) s^p exp(mu s) ds, shape (r, T).

    ``el``: exp(lambda tau) (r, T) when the caller has it already."""
    if np.ndim(tau) == 1 and np.shape(tau)[0] == 1:
        return _phi1(lam, mu, p, float(tau[0]), None if el is None else el[:, 0])[:, None]
    lam = lam[:, None]
    tau = np.asarray(tau, float)[None, :]
    d = mu - lam
    z = d * tau
    small = np.abs(z) < 0.5
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        if el is None:
            el = _exp(lam * tau)
        em = _exp(mu * tau) if mu != 0 else np.ones(tau.shape)
        if p == 0:
            big = (em - el) / d
        else:
            big = (em * (z - 1.0) + el) / (d * d)
        if small.any():
            zs = z[small]
            ser = np.zeros(zs.shape, dtype=complex)
            term = np.ones(zs.shape, dtype=complex)
            for k in range(14):
                ser = ser + term * (1.0 / math.factorial(k + 1) if p == 0 else 1.0 / (math.factorial(k) * (k + 2)))
                term = term * zs
            tb_ = np.broadcast_to(tau, z.shape)[small]
            big = np.array(big, dtype=complex)
            big[small] = el[small] * (tb_ ** (p + 1)) * ser
        return big


_SER = {q: np.array([1.0 / math.factorial(k + 1) if q == 0 else 1.0 / (math.factorial(k) * (k + 2))
                     for k in range(14)]) for q in (0, 1)}


def _phi1(lam: np.ndarray, mu: complex, p: int, tau: float, el: np.ndarray | None = None) -> np.ndarray:
    """``_phi`` at one offset tau (s), shape (r,): the event-location case, with fewer array operations (the
    series branch is evaluated only on the entries that need it, by Horner's rule)."""
    d = mu - lam
    z = d * tau
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        if el is None:
            el = _exp(lam * tau)
        em = complex(_exp(mu * tau)) if mu != 0 else 1.0
        small = np.abs(z) < 0.5
        if p == 0:
            out = (em - el) / d
        else:
            out = (em * (z - 1.0) + el) / (d * d)
        if small.any():
            out = np.array(out, dtype=complex)
            zs = z[small]
            c = _SER[p]
            ser = np.full(zs.shape, c[-1], dtype=complex)
            for k in range(c.size - 2, -1, -1):
                ser = ser * zs + c[k]
            out[small] = el[small] * (tau ** (p + 1)) * ser
        return out


@njit
def _row_value(lam, c0, P, MU, CA, tau, ser0, ser1):
    """Re(sum_i c0_i e^(lam_i tau) + sum_j sum_i CA_ji Phi_Pj(lam_i, MU_j, tau)): one switching function of a
    segment at one offset tau (s), the compiled form of ``ExactEngine._row_fn``'s modal sum (the same formula,
    series branch and underflow flush as ``_phi1``/``_exp``; ``ser0``/``ser1`` the series coefficients)."""
    acc = 0.0
    for i in range(lam.shape[0]):
        lm = lam[i]
        z = lm * tau
        el = 0j if z.real < -600.0 else np.exp(z)
        s = c0[i] * el
        for j in range(P.shape[0]):
            mu = MU[j]
            d = mu - lm
            zz = d * tau
            if abs(zz) < 0.5:
                c = ser0 if P[j] == 0 else ser1
                ser = c[c.shape[0] - 1] + 0j
                for q in range(c.shape[0] - 2, -1, -1):
                    ser = ser * zz + c[q]
                ph = el * (tau ** (P[j] + 1)) * ser
            else:
                if mu == 0:
                    em = 1.0 + 0j
                else:
                    zm = mu * tau
                    em = 0j if zm.real < -600.0 else np.exp(zm)
                if P[j] == 0:
                    ph = (em - el) / d
                else:
                    ph = (em * (zz - 1.0) + el) / (d * d)
            s += CA[j, i] * ph
        acc += s.real
    return acc


def _exp_real(z):
    """exp(z) of a real array with underflow flushed to exact zero (no subnormals)."""
    return np.where(z < -600.0, 0.0, np.exp(np.maximum(z, -600.0)))


def _phi_real(lam: np.ndarray, mu: float, p: int, tau: np.ndarray, el: np.ndarray) -> np.ndarray:
    """``_phi`` for real eigenvalues ``lam`` (r,) and a real exponent ``mu``, in real arithmetic, shape (r, T);
    ``el`` = exp(lam tau) (r, T). The same formula and series branch as ``_phi`` (whose result for these inputs
    has an exactly zero imaginary part)."""
    lam = lam[:, None]
    tau = np.asarray(tau, float)[None, :]
    d = mu - lam
    z = d * tau
    small = np.abs(z) < 0.5
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        em = _exp_real(mu * tau) if mu != 0 else np.ones(tau.shape)
        if p == 0:
            big = (em - el) / d
        else:
            big = (em * (z - 1.0) + el) / (d * d)
        if small.any():
            zs = z[small]
            c = _SER[p]
            ser = np.full(zs.shape, c[-1])
            for k in range(c.size - 2, -1, -1):
                ser = ser * zs + c[k]
            tb_ = np.broadcast_to(tau, z.shape)[small]
            big[small] = el[small] * (tb_ ** (p + 1)) * ser
        return big


class _Split:
    """Modal states (r, T) held as the real modes' states XR (nR, T) float and the complex modes' XC (nC, T)
    complex (``_Model.state_split``). A real mode (real eigenvalue with an exactly real eigenvector) enters every
    output through exactly real columns of EyV, OyV and V, so only the real part of its state matters and it is
    propagated in real arithmetic (79 of the MAV array's 83 modes)."""

    __slots__ = ("R", "Cx", "XR", "XC", "r")

    def __init__(self, R, Cx, XR, XC, r):
        self.R, self.Cx, self.XR, self.XC, self.r = R, Cx, XR, XC, r

    @property
    def shape(self):
        return (self.r, self.XR.shape[1])

    def __getitem__(self, key):
        _, cols = key
        return _Split(self.R, self.Cx, self.XR[:, cols], self.XC[:, cols], self.r)

    def full(self) -> np.ndarray:
        """The complex (r, T) array (real modes with a zero imaginary part)."""
        out = np.zeros(self.shape, complex)
        out[self.R] = self.XR
        out[self.Cx] = self.XC
        return out


class _Model:
    """A reduced system for one state set; its modal form (or the matrix-exponential fallback) is built on
    first use for integration (``prepare``), not for consistency checks."""

    def __init__(self, red, ev_rows: sp.csr_matrix):
        self.red = red
        self.r = red.r
        self.E = ev_rows
        self.Ey = _flush(np.asarray(ev_rows @ red.Oy))
        self.Ew = _flush(np.asarray(ev_rows @ red.Ow))
        self.Ed = _flush(np.asarray(ev_rows @ red.Od))
        self.Edd = _flush(np.asarray(ev_rows @ red.Odd))
        self.ready = False

    def absolute(self):
        """Elementwise |A|, |B|, |Bd|, |Ey|, |Ew|, |Ed|, |Edd| (rounding scales of the consistency check),
        computed once per state set."""
        ab = self.__dict__.get("_abs")
        if ab is None:
            red = self.red
            ab = self._abs = tuple(np.abs(M) for M in (red.A, red.B, red.Bd, self.Ey, self.Ew, self.Ed, self.Edd))
        return ab

    def prepare(self):
        if self.ready:
            return
        red, r = self.red, self.r
        self.modal = True
        m = red.B.shape[1]
        if r:
            lam, V = np.linalg.eig(red.A)
            red.info["eig"] = (lam, V)     # reused by the stability verdict on the same reduction
            try:
                Vinv = np.linalg.inv(V)
                cond = np.linalg.norm(V, 1) * np.linalg.norm(Vinv, 1)
            except np.linalg.LinAlgError:
                cond = np.inf
            self.lam = lam
            if not np.isfinite(cond) or cond > 1e8:
                self.modal = False
            else:
                self.V, self.Vinv = _flush(V), _flush(Vinv)
                self.Bm = _flush(self.Vinv @ red.B)
                self.Bdm = _flush(self.Vinv @ red.Bd)
                self.EyV = _flush(self.Ey @ self.V)
                self._OyV = None          # Oy @ V (N, r), built on first use (``OyV``)
        else:
            self.lam = np.zeros(0, complex)
            self.V = self.Vinv = np.zeros((0, 0))
            self.Bm = self.Bdm = np.zeros((0, m))
            self.EyV = np.zeros((self.Ey.shape[0], 0))
            self._OyV = np.zeros((red.Oy.shape[0], 0))
        if not self.modal:
            self.EyV, self._OyV = self.Ey, red.Oy
        self.ready = True

    @property
    def OyV(self):
        """Output map of the modal coordinates, Oy @ V (N, r) (Oy itself in the fallback); built on first use:
        a state set that lives for a few event-location steps never needs it (see ``x_at``)."""
        if self._OyV is None:
            self._OyV = _flush(self.red.Oy @ self.V)
        return self._OyV

    def forcing(self, seg_terms):
        """seg_terms: list over sources of (terms0, terms1) -> dict (p, mu) -> (r,) coefficient."""
        out = {}
        Bm = self.Bm if self.modal else self.red.B
        Bdm = self.Bdm if self.modal else self.red.Bd
        for s, (t0, t1) in enumerate(seg_terms):
            for c, p, mu in t0:
                key = (p, complex(mu))
                out[key] = out.get(key, 0) + c * Bm[:, s]
            for c, p, mu in t1:
                key = (p, complex(mu))
                out[key] = out.get(key, 0) + c * Bdm[:, s]
        return out

    def state(self, xi0, forcing, tau):
        """Modal state (r, T) at offsets tau (T,) from the segment start (y itself in the fallback)."""
        tau = np.atleast_1d(np.asarray(tau, float))
        if self.r == 0:
            return np.zeros((0, tau.size), complex)
        if not self.modal:
            return self._state_expm(xi0, forcing, tau)
        with np.errstate(over="ignore", invalid="ignore", under="ignore"):
            el = _exp(self.lam[:, None] * tau[None, :])
            X = el * xi0[:, None]
        with np.errstate(over="ignore", invalid="ignore"):
            for (p, mu), a in forcing.items():
                if np.any(a != 0):
                    X = X + np.asarray(a)[:, None] * _phi(self.lam, mu, p, tau, el)
        return X

    def modes(self):
        """(R, Cx, lam_R real, lam_C): indices of the real modes (real eigenvalue, exactly real eigenvector
        column) and of the others; recomputed when ``lam`` or ``V`` is replaced (the board's eigen-updates)."""
        c = self.__dict__.get("_modes")
        if c is None or c[0] is not self.lam or c[1] is not self.V:
            lam, V = self.lam, self.V
            real = (np.imag(lam) == 0) & ~np.any(np.imag(V) != 0, axis=0)
            R, Cx = np.flatnonzero(real), np.flatnonzero(~real)
            c = self._modes = (lam, V, R, Cx, np.ascontiguousarray(np.real(lam[R])), lam[Cx])
        return c[2:]

    def state_split(self, xi0, forcing, tau):
        """``state`` as a ``_Split`` (real modes in real arithmetic); the plain ``state`` array in the
        matrix-exponential fallback or without modes. Law: ``state_split(...).full()`` has the real part of
        ``state(...)`` on the real modes and equals it on the others (tests/sim/test_engine_fast_paths_s6.py)."""
        if self.r == 0 or not self.modal:
            return self.state(xi0, forcing, tau)
        tau = np.atleast_1d(np.asarray(tau, float))
        if tau.size == 1:
            # one offset (event location, segment ends): the complex one-offset path, split afterwards
            R, Cx, _, _ = self.modes()
            X = self.state(xi0, forcing, tau)
            return _Split(R, Cx, np.ascontiguousarray(X[R].real), X[Cx], self.r)
        R, Cx, lamR, lamC = self.modes()
        with np.errstate(over="ignore", invalid="ignore", under="ignore"):
            elR = _exp_real(lamR[:, None] * tau[None, :])
            XR = elR * np.real(xi0[R])[:, None]
            if Cx.size:
                elC = _exp(lamC[:, None] * tau[None, :])
                XC = elC * xi0[Cx][:, None]
            else:
                XC = np.zeros((0, tau.size), complex)
        with np.errstate(over="ignore", invalid="ignore"):
            for (p, mu), a in forcing.items():
                a = np.asarray(a)
                if not np.any(a != 0):
                    continue
                aR = a[R]
                if R.size and np.any(aR != 0):
                    if complex(mu).imag == 0:
                        # phi is real for a real mode and a real mu: Re(a phi) = Re(a) phi
                        XR = XR + np.real(aR)[:, None] * _phi_real(lamR, float(complex(mu).real), p, tau, elR)
                    else:
                        XR = XR + (aR[:, None] * _phi(lamR.astype(complex), mu, p, tau, elR)).real
                if Cx.size:
                    XC = XC + a[Cx][:, None] * _phi(lamC, mu, p, tau, elC)
        return _Split(R, Cx, XR, XC, self.r)

    def _split_cols(self, M, rows, slot):
        """(M[rows][:, R] real, M[rows][:, Cx] real part, imaginary part) of a modal map M (EyV or OyV), cached
        per (rows array, M, mode split) by identity in ``slot``."""
        R, Cx, _, _ = self.modes()
        c = self.__dict__.get(slot)
        if c is None or c[0] is not rows or c[1] is not M or c[2] is not R:
            Mr = M if rows is None else M[rows]
            c = (rows, M, R, np.ascontiguousarray(np.real(Mr[:, R])), np.ascontiguousarray(np.real(Mr[:, Cx])),
                 np.ascontiguousarray(np.imag(Mr[:, Cx])))
            self.__dict__[slot] = c
        return c[3:]

    def _split_product(self, M, rows, X: _Split, slot):
        """Re(M[rows] @ X) for a modal map M whose real-mode columns are exactly real."""
        MR, MCr, MCi = self._split_cols(M, rows, slot)
        out = MR @ X.XR
        if X.Cx.size:
            out += MCr @ X.XC.real
            out -= MCi @ X.XC.imag
        return out

    def _state_expm(self, y0, forcing, tau):
        """Matrix-exponential propagation of the input-augmented system (defective A)."""
        r = self.r
        mus = sorted({mu for (p, mu) in forcing}, key=lambda z: (z.real, z.imag))
        nb = 2 * len(mus)
        M = np.zeros((r + nb, r + nb), complex)
        M[:r, :r] = self.red.A
        z0 = np.zeros(r + nb, complex)
        z0[:r] = y0
        for b, mu in enumerate(mus):
            i1, i0 = r + 2 * b, r + 2 * b + 1      # p1 = tau e^{mu tau}, p0 = e^{mu tau}
            M[i1, i1] = mu
            M[i1, i0] = 1.0
            M[i0, i0] = mu
            z0[i0] = 1.0
            for (p, m2), a in forcing.items():
                if m2 == mu:
                    M[:r, i1 if p == 1 else i0] += a
        out = np.empty((r, tau.size), complex)
        for k, tk in enumerate(tau):
            out[:, k] = (sla.expm(M * tk) @ z0)[:r]
        return out

    def xi_of(self, y):
        return self.Vinv @ y if self.modal else y.astype(complex)

    def x_at(self, Xi, W, Wd, Wdd, rows=None):
        """Unknowns (rows) from modal states Xi (r, T) and source values (m, T). Fewer than r columns without a
        built ``OyV``: Oy @ (V @ Xi) (the same product, associated the cheap way); otherwise Re(OyV Xi) as one
        real product plus one over the complex modes only (``_re_product``)."""
        red = self.red
        if rows is None:
            out = red.Ow @ W + red.Od @ Wd + red.Odd @ Wdd
            if not self.r:
                return out
            if self._OyV is None and Xi.shape[1] < self.r:
                return out + red.Oy @ self._v_times(Xi)
            return out + self._re_product(None, Xi)
        out = red.Ow[rows] @ W + red.Od[rows] @ Wd + red.Odd[rows] @ Wdd
        if not self.r:
            return out
        if self._OyV is None and Xi.shape[1] < self.r:
            return out + red.Oy[rows] @ self._v_times(Xi)
        return out + self._re_product(rows, Xi)

    def _v_times(self, Xi):
        """Re(V @ Xi) (r, T), for a plain array or a ``_Split``."""
        if isinstance(Xi, _Split):
            return self._split_product(self.V, None, Xi, "_split_V")
        return (self.V @ Xi).real

    def _re_product(self, rows, Xi):
        """Re(OyV[rows] @ Xi) = Re(OyV) @ Re(Xi) - Im(OyV)[:, c] @ Im(Xi)[c] over the modes c whose output column
        is complex (most modes of the arrays are real: their Im parts are exact zeros), one real product instead
        of a complex one. The split of OyV is kept for the last ``rows`` array and OyV seen (by identity)."""
        if isinstance(Xi, _Split):
            if rows is not None and self._OyV is None and self.modal:
                # only the requested rows of the modal output map: Oy[rows] @ V (k, r), not the (N, r) map
                c = self.__dict__.get("_OyV_rows")
                if c is None or c[0] is not rows or c[1] is not self.V:
                    c = self._OyV_rows = (rows, self.V, _flush(self.red.Oy[rows] @ self.V))
                return self._split_product(c[2], None, Xi, "_split_OyV_rows")
            return self._split_product(self.OyV, rows, Xi, "_split_OyV")
        full = self.OyV
        c = self.__dict__.get("_split_cache")
        if c is None or c[0] is not rows or c[1] is not full:
            M = full if rows is None else full[rows]
            cx = np.flatnonzero(np.any(M.imag != 0, axis=0))
            c = self._split_cache = (rows, full, np.ascontiguousarray(M.real), np.ascontiguousarray(M.imag[:, cx]),
                                     cx)
        _, _, Mr, Mi, cx = c
        out = Mr @ Xi.real
        if cx.size:
            out -= Mi @ Xi.imag[cx]
        return out

    def g_at(self, Xi, W, Wd, Wdd):
        """Switching functions (n_pl, T) from modal states Xi (array or ``_Split``) and source values."""
        out = self.Ew @ W + self.Ed @ Wd + self.Edd @ Wdd
        if not self.r:
            return out
        if isinstance(Xi, _Split):
            return out + self._split_product(self.EyV, None, Xi, "_split_EyV")
        return out + (self.EyV @ Xi).real


class _Sources:
    """Source waveforms of one segment, [(terms0, terms1, terms2) per source] as returned by ``Wave.terms``,
    evaluated as (m, T) arrays of w, w', w'' at offsets tau (s) from the segment start: every term
    c * tau^p * exp(mu tau) is a column of a shared basis, so one small matrix product replaces a Python loop
    over sources."""

    def __init__(self, seg):
        self.seg = seg
        keys = {}
        for s_ in seg:
            for order in range(3):
                for c, p, mu in s_[order]:
                    keys.setdefault((int(p), complex(mu)), len(keys))
        self.keys = list(keys)
        self.coef = [np.zeros((len(seg), len(keys)), complex) for _ in range(3)]
        for j, s_ in enumerate(seg):
            for order in range(3):
                for c, p, mu in s_[order]:
                    self.coef[order][j, keys[(int(p), complex(mu))]] += c

    def __call__(self, tau):
        tau = np.atleast_1d(np.asarray(tau, float))
        m = len(self.seg)
        if not self.keys:
            z = np.zeros((m, tau.size))
            return z, z, z
        basis = np.empty((len(self.keys), tau.size), complex)
        for k, (p, mu) in enumerate(self.keys):
            b = tau ** p if p else np.ones(tau.size)
            basis[k] = b * np.exp(mu * tau) if mu != 0 else b
        return tuple((c @ basis).real for c in self.coef)


def _eval_terms(terms, tau):
    tau = np.asarray(tau, float)
    out = np.zeros(tau.shape, complex)
    for c, p, mu in terms:
        out = out + c * (tau ** p if p else 1.0) * (np.exp(mu * tau) if mu != 0 else 1.0)
    return out.real


def _row_modal_numpy(lam, c0, terms, tau):
    """The modal sum of ``_row_value`` with numpy (c0 @ e^(lam tau) + sum ca @ Phi), real part."""
    with np.errstate(over="ignore", invalid="ignore", under="ignore"):
        el = _exp(lam * tau)
        acc = c0 @ el
        for p, mu, ca in terms:
            acc = acc + ca @ _phi1(lam, mu, p, tau, el)
    return float(np.real(acc))


class ExactEngine:
    """Event-driven exact integration of a piecewise-linear circuit (see module docstring)."""

    def __init__(self, ckt: Circuit, max_events: int = 200000):
        self.ckt = ckt
        self.cache = {}
        self.max_events = max_events
        self.counters = {"segments": 0, "events": 0, "reductions": 0, "samples": 0}

    def model(self, states) -> _Model:
        key = tuple(states)
        m = self.cache.get(key)
        if m is None:
            self.ckt.set_states(key)
            red = self.ckt.reduce()
            m = _Model(red, _event_rows(self.ckt))
            self.cache[key] = m
            self.counters["reductions"] += 1
        else:
            self.ckt.set_states(key)
        return m

    # ---------------------------------------------------------------------------------------------------
    def _wvals(self, t):
        c = self.ckt
        return c.w(t, 0), c.w(t, 1), c.w(t, 2), c.w(t, 3)

    GREEDY_MAX = 16        # consistent(): state sets the greedy first try may evaluate
    PIVOT_EXTRA = 32       # consistent(): least-index pivots allowed beyond 2 x (number of PL devices) ...
    PIVOT_MAX = 200        # ... and never more than this many (each pivot is a reduction)
    EXHAUSTIVE_MAX = 8     # consistent(): up to this many PL devices, every state set is tried before the fallback

    def _violation(self, m, x, wv, rate_tol, tol):
        """Full state x_f (N,) of the model's state set at the continuous state x, and the lexicographic
        complementarity violation (n_pl,) of each switching function in units of its tolerance: -g/tol for the
        value, -g'/rtol for the slope of a function within tolerance of zero (> 1 = violated)."""
        w, wd, wdd, wddd = wv
        red = m.red
        y = red.y_from_x(x)
        xf = red.x_of(y, w, wd, wdd)
        yd = red.A @ y + red.B @ w + red.Bd @ wd
        g = m.Ey @ y + m.Ew @ w + m.Ed @ wd + m.Edd @ wdd
        gd = m.Ey @ yd + m.Ew @ wd + m.Ed @ wdd + m.Edd @ wddd
        # slope tolerance: rounding level of the terms that make up gd, or a crossing of -tol only after
        # 0.1 % of the run
        aA, aB, aBd, aEy, aEw, aEd, aEdd = m.absolute()
        yd_scale = aA @ np.abs(y) + aB @ np.abs(w) + aBd @ np.abs(wd)
        gd_scale = aEy @ yd_scale + aEw @ np.abs(wd) + aEd @ np.abs(wdd) + aEdd @ np.abs(wddd)
        rtol = np.maximum(rate_tol, 1e-7 * gd_scale)
        return xf, np.maximum(-g / tol, np.where(g <= tol, -gd / rtol, 0.0))

    def consistent(self, t, x, tstop, tol):
        """Make the state set consistent at time t given the continuous state x; returns (model, x_full).

        The consistent state set is the solution of a linear complementarity problem over the piecewise-linear
        devices (per device: current >= 0 when on, reverse voltage >= 0 when off; a function at zero must not
        decrease: the lexicographic value-then-slope LCP). Each state set evaluated is one complementary basis
        of that LCP (its basic solution is the switching functions of the set's reduced model, one cached
        reduction), so the search never forms the LCP matrix. (1) A cheap greedy first try (flip every
        violator, then the most violated device), at most ``GREEDY_MAX`` sets; (2) Murty's least-index
        principal pivoting (flip the violated device of least index), which visits no basis twice and ends at
        the solution whenever the LCP's matrix is a P-matrix, at most min(2 p + ``PIVOT_EXTRA``, ``PIVOT_MAX``)
        pivots; (2b) with at most ``EXHAUSTIVE_MAX`` devices, every state set (2^p: a solution whenever one
        exists); (3) where none finds a solution (no solution exists, e.g. a negative-resistance row with both states
        inconsistent at the slope level, or a non-P / singular case): the set of least complementarity
        violation sum max(0, viol - 1) among those evaluated, the stiff integrator's rule
        (``counters["lcp_fallback"]``; a set that stays inconsistent then ends in the Zeno guard of ``run``,
        and ``transient(method="auto")`` integrates with the stiff integrator). Never raises cycling; raises
        SingularCircuitError only when every evaluated set is singular. docs/transient.md, "Consistent state"."""
        ckt = self.ckt
        orig = ckt.states()
        wv = self._wvals(t)
        rate_tol = tol / (1e-3 * max(tstop, 1e-300))
        evals = {}
        first_err = []

        def ev(key):
            if key not in evals:
                try:
                    m = self.model(key)
                except SingularCircuitError as exc:
                    first_err.append(exc)
                    evals[key] = None
                else:
                    evals[key] = (m,) + self._violation(m, x, wv, rate_tol, tol)
            return evals[key]

        def flipped(key, ks):
            s = list(key)
            for k in ks:
                s[k] = 1 - s[k]
            return tuple(s)

        def first_regular(cur, order, excluded):
            """The first single flip of ``cur`` along ``order`` that is not excluded and not singular."""
            for k in order:
                cand = flipped(cur, [int(k)])
                if cand not in excluded and ev(cand) is not None:
                    return cand
            return None

        start = orig
        if ev(orig) is None:
            # a singular set (a diode loop, a diode across a source): start from all off, else from a regular
            # single flip, preferring to switch a conducting device off
            on_first = sorted(range(len(orig)), key=lambda k: -orig[k])
            zero = tuple(0 for _ in orig)
            start = zero if ev(zero) is not None else first_regular(orig, on_first, ())
        found = None
        # (1) greedy first try
        cur, seen, flip_all = start, {start}, True
        for _ in range(self.GREEDY_MAX if start is not None else 0):
            e = ev(cur)
            bad = np.flatnonzero(e[2] > 1.0)
            if not bad.size:
                found = cur
                break
            nxt = None
            if flip_all:                  # simultaneous events (identical sub-circuits): flip every violator first
                flip_all = False
                cand = flipped(cur, bad)
                if cand not in seen and ev(cand) is not None:
                    nxt = cand
            if nxt is None:
                nxt = first_regular(cur, bad[np.argsort(-e[2][bad], kind="stable")], seen)
            if nxt is None:
                break
            seen.add(nxt)
            cur = nxt
        if found is None and start is not None:
            # (2) Murty's least-index principal pivoting (a singular flip: the next violated index)
            self.counters["lcp_pivoting"] = self.counters.get("lcp_pivoting", 0) + 1
            cur, visited = start, set()
            for _ in range(min(2 * len(ckt.pl) + self.PIVOT_EXTRA, self.PIVOT_MAX)):
                bad = np.flatnonzero(ev(cur)[2] > 1.0)
                if not bad.size:
                    found = cur
                    break
                visited.add(cur)
                cur = first_regular(cur, bad, visited)
                if cur is None:
                    break                 # every flip repeats a basis or is singular: not a P-matrix LCP
        if found is None and len(ckt.pl) <= self.EXHAUSTIVE_MAX:
            # (2b) few devices: every complementary basis (a solution is found whenever one exists)
            import itertools
            for key in itertools.product((0, 1), repeat=len(ckt.pl)):
                e = ev(key)
                if e is not None and not np.any(e[2] > 1.0):
                    found = key
                    break
        if found is None:
            # (3) no solution found: the set of least violation among those evaluated
            ok = [(float(np.maximum(e[2] - 1.0, 0.0).sum()), i, k) for i, (k, e) in enumerate(evals.items())
                  if e is not None]
            if not ok:
                raise first_err[0]
            found = min(ok)[2]
            self.counters["lcp_fallback"] = self.counters.get("lcp_fallback", 0) + 1
        m, xf, _ = evals[found]
        self.model(found)                 # the circuit's stamped states follow the chosen set
        return m, xf

    # ---------------------------------------------------------------------------------------------------
    def run(self, t_out: np.ndarray, x0: np.ndarray, rows_out: np.ndarray, v_limit: float = V_LIMIT):
        """Integrate from the state x0 at t = 0 to t_out[-1]; returns (Y (len(rows_out), T), x_end, info)."""
        ckt = self.ckt
        tstop = float(t_out[-1])
        T = t_out.size
        Y = np.full((rows_out.size, T), np.nan)
        k_out = 0
        while k_out < T and t_out[k_out] <= 0.0:
            Y[:, k_out] = x0[rows_out]
            k_out += 1
        bps = sorted({b for w in ckt.waves for b in w.breakpoints(0.0, tstop)})
        vs, is_ = _scales(ckt, x0)
        tol = _event_tols(ckt, vs, is_) if ckt.pl else np.zeros(0)
        t = 0.0
        m, x = self.consistent(0.0, x0, tstop, tol) if ckt.pl else (self.model(()), x0)
        info = {"diverged": False, "t_end": tstop, "message": ""}
        hout = tstop / max(T - 1, 1)
        same_t_events = 0
        unswitched = 0                        # consecutive located events after which no device switched
        self._located = None
        last_event_t = -1.0
        bi = 0
        nodes_out = rows_out[ckt.is_node[rows_out]]
        while t < tstop * (1 - 1e-14):
            while bi < len(bps) and bps[bi] <= t * (1 + 1e-14) + 1e-300:
                bi += 1
            tb = min(bps[bi] if bi < len(bps) else tstop, tstop)
            m.prepare()
            y0 = m.red.y_from_x(x)
            xi0 = m.xi_of(y0)
            seg = [(w.terms(t, tb, 0), w.terms(t, tb, 1), w.terms(t, tb, 2)) for w in ckt.waves]
            forcing = m.forcing([(s_[0], s_[1]) for s_ in seg])
            seg = _Sources(seg)
            self.counters["segments"] += 1
            lo = np.searchsorted(t_out, t, side="right")
            hi = np.searchsorted(t_out, tb, side="right")
            samp = t_out[lo:hi]
            is_out = np.ones(samp.size, bool)
            extra = self._extra_samples(m, t, tb, hout) if ckt.pl else np.zeros(0)
            if extra.size or samp.size == 0 or samp[-1] < tb:
                allv = np.concatenate([samp, extra, [tb]])
                flag = np.concatenate([is_out, np.zeros(extra.size + 1, bool)])
                order = np.argsort(allv, kind="stable")
                allv, flag = allv[order], flag[order]
                keepu = np.ones(allv.size, bool)
                keepu[1:] = allv[1:] > allv[:-1]
                # an output point coinciding with an extra sample keeps its output flag
                flag = np.logical_or.reduceat(flag, np.flatnonzero(keepu)) if allv.size else flag
                samp, is_out = allv[keepu], flag
            event = None
            start = 0
            csize = 64
            while start < samp.size:
                chunk = samp[start:start + csize]
                cout = is_out[start:start + csize]
                csize = min(4 * csize, 8192)
                tau = chunk - t
                Xi = m.state_split(xi0, forcing, tau)
                Wv, Wdv, Wddv = seg(tau)
                self.counters["samples"] += tau.size
                kbad = None
                if ckt.pl:
                    Gv = m.g_at(Xi, Wv, Wdv, Wddv)
                    cols = np.flatnonzero((Gv < -tol[:, None]).any(axis=0))
                    if cols.size:
                        kbad = int(cols[0])
                upto = tau.size if kbad is None else kbad
                oi = np.flatnonzero(cout[:upto])
                if oi.size:
                    Xo = m.x_at(Xi[:, oi], Wv[:, oi], Wdv[:, oi], Wddv[:, oi], rows_out)
                    bad = ~(np.all(np.isfinite(Xo), axis=0) & np.all(np.abs(Xo) < v_limit, axis=0))
                    if bad.any():
                        j = int(np.flatnonzero(bad)[0])
                        Y[:, k_out:k_out + j] = Xo[:, :j]
                        info.update(diverged=True, t_end=float(chunk[oi[j]]),
                                    message=f"diverged at t = {chunk[oi[j]]:.4g} s (|V| > {v_limit:g} V): "
                                            "unstable")
                        return Y, x, info
                    Y[:, k_out:k_out + oi.size] = Xo
                    k_out += oi.size
                if kbad is not None:
                    ta_ = chunk[kbad - 1] if kbad > 0 else (samp[start - 1] if start > 0 else t)
                    event = (ta_, chunk[kbad])
                    break
                start += chunk.size
            if event is None:
                x = self._x_at_time(m, xi0, forcing, seg, t, tb)
                if not np.all(np.isfinite(x[nodes_out])) or np.abs(x[nodes_out]).max(initial=0) >= v_limit:
                    info.update(diverged=True, t_end=tb, message=f"diverged at t = {tb:.4g} s: unstable")
                    return Y, x, info
                t = tb
                if ckt.pl and tb < tstop:
                    m, x = self.consistent(t, x, tstop, tol)
                continue
            ta_, tbad = event
            te = self._locate(m, xi0, forcing, seg, t, ta_, tbad, tol)
            x = self._x_at_time(m, xi0, forcing, seg, t, te)
            while k_out < T and ta_ < t_out[k_out] <= te:
                Y[:, k_out] = x[rows_out]
                k_out += 1
            self.counters["events"] += 1
            if self.counters["events"] > self.max_events:
                raise SimulationError(f"more than {self.max_events} switching events by t = {te:.6g} s "
                                      "(chattering)")
            if te <= last_event_t * (1 + 1e-12) + 1e-300:
                same_t_events += 1
                if same_t_events > 50:
                    raise SimulationError(f"switching does not advance at t = {te:.6g} s (Zeno/chattering)")
            else:
                same_t_events = 0
            last_event_t = te
            t = te
            before = ckt.states()
            m, x = self.consistent(t, x, tstop, tol)
            if ckt.states() != before:
                unswitched = 0
                continue
            unswitched += 1
            if unswitched >= 3 and self._located is not None:
                # a slow crossing: the located switching function is within tolerance at te (so the state set
                # is consistent) but dips below -tol just after it, and the run would creep forward by rounding
                # steps; take the switch the crossing calls for, unless the flipped set is inconsistent
                ckt.pl[self._located].switch()
                ckt.sync()
                try:
                    m, x = self.consistent(t, x, tstop, tol)
                except SimulationError:
                    ckt.set_states(before)
                    m, x = self.consistent(t, x, tstop, tol)
                self.counters["forced_switches"] = self.counters.get("forced_switches", 0) + 1
                unswitched = 0
        while k_out < T:
            Y[:, k_out] = x[rows_out]
            k_out += 1
        return Y, x, info

    def _extra_samples(self, m, t, tb, hout):
        """Extra sample times resolving underdamped modes while they are still significant."""
        if not m.r or not m.modal:
            return np.zeros(0)
        lam = m.lam
        # geometric samples after the segment start: modes excited by the switch or breakpoint decay within a
        # few time constants, and a sum of them can dip below zero between output samples
        lmax = float(np.abs(lam).max())
        geo = []
        if lmax * hout > 1.0:
            tau0 = 0.05 / lmax
            n_geo = int(math.ceil(math.log(hout / tau0) / math.log(1.5))) + 1
            geo = t + tau0 * 1.5 ** np.arange(min(n_geo, 80))
            geo = geo[geo < tb]
        wq = np.abs(lam.imag)
        sig = -lam.real
        osc = wq > 0.2 * np.abs(lam.real)
        out = []
        for w_, s_ in zip(wq[osc], sig[osc]):
            h = math.pi / (2.0 * w_)
            if h >= hout:
                continue
            span = (tb - t) if s_ <= 0 else min(tb - t, 30.0 / s_)
            n = min(int(math.ceil(span / h)), 100000)
            if n > 1:
                out.append(np.linspace(t, t + span, n + 1)[1:])
        if len(geo):
            out.append(np.asarray(geo))
        if not out:
            return np.zeros(0)
        return np.unique(np.concatenate(out))

    def _x_at_time(self, m, xi0, forcing, seg, t0, tt):
        tau = np.array([tt - t0])
        Xi = m.state_split(xi0, forcing, tau)
        W, Wd, Wdd = seg(tau)
        return m.x_at(Xi, W, Wd, Wdd)[:, 0]

    @staticmethod
    def _row_fn(m, xi0, forcing, seg, e, t0):
        """Switching function ``e`` of the segment as a function of absolute time (s) -> float: the same closed
        form as ``_Model.g_at`` restricted to one row (modal coefficients EyV[e] * xi0 and EyV[e] * a, the
        source terms folded into one coefficient per basis term), for Brent's method. Falls back to the full
        evaluation for the matrix-exponential form."""
        if not m.modal or not m.r:
            def full(tt):
                tau = np.array([tt - t0])
                W, Wd, Wdd = seg(tau)
                return float(m.g_at(m.state(xi0, forcing, tau), W, Wd, Wdd)[e, 0])
            return full
        ey = m.EyV[e]
        c0 = ey * xi0
        terms = [(p, mu, ey * np.asarray(a)) for (p, mu), a in forcing.items() if np.any(a != 0)]
        lam = m.lam
        keys = seg.keys
        sw = (m.Ew[e] @ seg.coef[0] + m.Ed[e] @ seg.coef[1] + m.Edd[e] @ seg.coef[2]) if keys else None
        if HAVE_NUMBA:
            # compiled modal sum (``_row_value``); the numpy form below is the same formula
            lam_c = np.ascontiguousarray(lam, dtype=complex)
            c0_c = np.ascontiguousarray(c0, dtype=complex)
            P = np.array([p for p, _, _ in terms], np.int64)
            MU = np.array([complex(mu) for _, mu, _ in terms], complex)
            CA = (np.ascontiguousarray(np.array([ca for _, _, ca in terms], dtype=complex)) if terms
                  else np.zeros((0, lam_c.size), complex))
            ser0, ser1 = _SER[0], _SER[1]

            def modal(tau):
                return _row_value(lam_c, c0_c, P, MU, CA, float(tau), ser0, ser1)
        else:
            def modal(tau):
                return _row_modal_numpy(lam, c0, terms, tau)

        def g(tt):
            tau = tt - t0
            val = modal(tau)
            if sw is not None:
                basis = np.array([(tau ** p if p else 1.0) * (np.exp(mu * tau) if mu != 0 else 1.0)
                                  for p, mu in keys])
                val += (sw @ basis).real
            return float(val)
        return g

    def _locate(self, m, xi0, forcing, seg, t0, ta, tb, tol):
        """Earliest crossing time in (ta, tb] of a switching function that is violated at tb."""
        def g_at(tt):
            tau = np.array([tt - t0])
            Xi = m.state_split(xi0, forcing, tau)
            W, Wd, Wdd = seg(tau)
            return m.g_at(Xi, W, Wd, Wdd)[:, 0]
        ga, gb = g_at(ta), g_at(tb)
        best, gbest = tb, gb
        # most violated first; a later candidate needs a root only if it is already violated at the best time
        cands = np.flatnonzero(gb < -tol)
        cands = cands[np.argsort(gb[cands] / tol[cands])]
        self._located = int(cands[0]) if cands.size else None     # the device whose crossing sets the event
        for e in cands:
            if best < tb and gbest[e] >= -tol[e]:
                continue
            level = 0.0 if ga[e] > 0 else 0.5 * (ga[e] - tol[e])
            if ga[e] - level <= 0:
                self._located = int(e)
                return ta
            ge = self._row_fn(m, xi0, forcing, seg, int(e), t0)
            try:
                te = brentq(lambda s_: ge(s_) - level, ta, best, xtol=1e-15 * max(abs(tb), 1e-300),
                            rtol=4 * np.finfo(float).eps, maxiter=200)
            except ValueError:
                continue
            if te < best:
                best, gbest = te, g_at(te)
                self._located = int(e)
        return best


# ============================================================================================================
# BDF2 engine
class BDFEngine:
    """Variable-step BDF2 with Newton on the sparse MNA (any devices)."""

    def __init__(self, ckt: Circuit, reltol=1e-6, vntol=1e-7, abstol=1e-12, maxit=40):
        self._dense = []
        self.ckt = ckt
        self.reltol, self.vntol, self.abstol, self.maxit = reltol, vntol, abstol, maxit
        self.counters = {"steps": 0, "rejected": 0, "newton": 0, "factorizations": 0, "events": 0}

    def _solve_step(self, x_pred, hist, t, h, coef):
        """Newton for C*(a0*x - hsum)/h + G x + f(x) = u(t)."""
        if self.ckt.N <= 400:
            return self._solve_step_dense(x_pred, hist, t, h, coef)
        ckt = self.ckt
        a0 = coef[0]
        u = ckt.u(t)
        x = x_pred.copy()
        Ch = ckt.C * (a0 / h)
        base = ckt.G + Ch
        hterm = ckt.C @ hist / h
        lin = not ckt.nl
        lu = None
        for it in range(self.maxit):
            f, J = ckt.nonlinear(x) if ckt.nl else (0.0, None)
            F = base @ x + f - hterm - u
            if lu is None or not lin:
                M = base + J if J is not None else base
                try:
                    lu = spla.splu(sp.csc_matrix(M))
                except RuntimeError:
                    raise SingularCircuitError("singular transient matrix; involved: "
                                               + ", ".join(ckt.null_names(M))) from None
                self.counters["factorizations"] += 1
            x, done = self._newton_update(x, -lu.solve(F))
            if lin or done:
                return x, True
        return x, False

    def _solve_step_dense(self, x_pred, hist, t, h, coef):
        """Dense version of ``_solve_step`` for small circuits (no sparse-call overhead)."""
        ckt = self.ckt
        Gd, Cd = ckt.dense()
        a0 = coef[0]
        u = ckt.u(t)
        base = Gd + Cd * (a0 / h)
        hterm = Cd @ hist / h
        x = x_pred.copy()
        lin = not ckt.nl
        key = (ckt.version, a0 / h)
        for it in range(self.maxit):
            if lin:
                if getattr(self, "_lu_key", None) != key:
                    self._lu = sla.lu_factor(base, check_finite=False)
                    self._lu_key = key
                    self.counters["factorizations"] += 1
                    piv = np.abs(np.diag(self._lu[0]))
                    if not np.all(np.isfinite(piv)) or piv.min() <= 1e-22 * piv.max():
                        raise SingularCircuitError("singular transient matrix; involved: "
                                                   + ", ".join(ckt.null_names(base)))
                x = sla.lu_solve(self._lu, hterm + u, check_finite=False)
                self.counters["newton"] += 1
                return x, True
            f, J = ckt.nonlinear_dense(x)
            F = base @ x + f - hterm - u
            M = base + J
            try:
                dx = -np.linalg.solve(M, F)
            except np.linalg.LinAlgError:
                raise SingularCircuitError("singular transient matrix; involved: "
                                           + ", ".join(ckt.null_names(M))) from None
            self.counters["factorizations"] += 1
            x, done = self._newton_update(x, dx)
            if done:
                return x, True
        return x, False

    def _newton_update(self, x, dx):
        """One limited Newton update x + dx (device limiting applied); returns (new x, converged?)."""
        ckt = self.ckt
        xn = x + dx
        for d in ckt.nl:
            d.limit(xn, x)
        step = xn - x
        self.counters["newton"] += 1
        vs, is_ = _scales(ckt, xn)
        done = (np.all(np.abs(step[ckt.is_node]) <= self.reltol * vs * 1e-3 + self.vntol * 1e-3) and
                np.all(np.abs(step[~ckt.is_node]) <= self.reltol * is_ * 1e-3 + self.abstol))
        return xn, bool(done)

    def run(self, t_out, x0, rows_out, v_limit=V_LIMIT, hmax=None):
        ckt = self.ckt
        tstop = float(t_out[-1])
        T = t_out.size
        hout = tstop / max(T - 1, 1)
        hmax = min(hout, hmax or hout)
        hmin = 1e-14 * tstop
        bps = sorted({b for w in ckt.waves for b in w.breakpoints(0.0, tstop)} | {tstop})
        ts = [0.0]
        xs = [x0.copy()]
        t, x = 0.0, x0.copy()
        h = min(hmax, 1e-3 * hout)
        order1 = True
        ev = _event_rows(ckt) if ckt.pl else None
        vs, is_ = _scales(ckt, x0)
        tol = _event_tols(ckt, vs, is_) if ckt.pl else None
        info = {"diverged": False, "t_end": tstop, "message": ""}
        Cc = ckt.C.tocsc()
        dyn = np.diff(Cc.indptr) > 0          # unknowns with a capacitance/inductance: LTE is measured there
        since = 0                             # accepted steps since the last breakpoint/event
        bi = 0
        while t < tstop * (1 - 1e-14):
            while bi < len(bps) and bps[bi] <= t * (1 + 1e-13):
                bi += 1
            tnext = bps[bi] if bi < len(bps) else tstop
            hit = False
            if t + h >= tnext * (1 - 1e-12):
                h = tnext - t
                hit = True
            order1 = order1 or since < 1
            if order1 or len(xs) < 2:
                coef = (1.0,)
                hist = xs[-1]
                xp = xs[-1]
            else:
                hp = ts[-1] - ts[-2]
                om = h / hp
                a0 = (1 + 2 * om) / (1 + om)
                coef = (a0,)
                hist = (1 + om) * xs[-1] - om * om / (1 + om) * xs[-2]
                xp = xs[-1] + om * (xs[-1] - xs[-2])
            xn, ok = self._solve_step(xp, hist, t + h, h, coef)
            if not ok:
                self.counters["rejected"] += 1
                h /= 8.0
                if h < hmin:
                    f, _ = ckt.nonlinear(xn)
                    worst = np.argsort(-np.abs(xn - xs[-1]))[:5]
                    raise SimulationError(f"transient: Newton does not converge at t = {t:.6g} s (step "
                                          f"{h:.3g} s); nets: {', '.join(ckt.names[i] for i in worst)}")
                order1 = True
                continue
            # LTE control (BDF2 only): compare with a quadratic predictor
            if not order1 and since >= 2 and dyn.any():
                t0_, t1_, t2_ = ts[-3], ts[-2], ts[-1]
                tn = t + h
                l0 = (tn - t1_) * (tn - t2_) / ((t0_ - t1_) * (t0_ - t2_))
                l1 = (tn - t0_) * (tn - t2_) / ((t1_ - t0_) * (t1_ - t2_))
                l2 = (tn - t0_) * (tn - t1_) / ((t2_ - t0_) * (t2_ - t1_))
                xq = l0 * xs[-3] + l1 * xs[-2] + l2 * xs[-1]
                lte = (2.0 / 11.0) * np.abs(xn - xq)[dyn]
                sc = np.where(ckt.is_node, self.reltol * np.maximum(np.abs(xn), vs * 1e-3) + self.vntol,
                              self.reltol * np.maximum(np.abs(xn), is_ * 1e-3) + self.abstol * 1e3)[dyn]
                err = float(np.max(lte / sc))
                if err > 1.0 and h > 16 * hmin:
                    self.counters["rejected"] += 1
                    h = max(h * max(0.2, 0.9 * err ** (-1.0 / 3.0)), 8 * hmin)
                    continue
            else:
                err = 0.5
            # piecewise-linear switching
            if ckt.pl:
                g = ev @ xn
                bad = np.flatnonzero(g < -tol)
                if bad.size:
                    g0 = ev @ xs[-1]
                    frac = np.min(np.clip(g0[bad] / np.maximum(g0[bad] - g[bad], 1e-300), 0.0, 1.0))
                    if h * frac > 1e-9 * hout and frac < 0.999:
                        h = max(h * frac * 0.999, hmin * 4)
                        self.counters["rejected"] += 1
                        continue
                    # accept and switch (closest to zero first)
                    for k in bad:
                        ckt.pl[k].switch()
                    ckt.sync()
                    ev = _event_rows(ckt)
                    self.counters["events"] += 1
                    order1 = True
                    hit = True
            t = t + h
            ts.append(t)
            xs.append(xn)
            since = 0 if hit else since + 1
            self.counters["steps"] += 1
            if not np.all(np.isfinite(xn)) or np.abs(xn[rows_out]).max(initial=0) > v_limit:
                info.update(diverged=True, t_end=t, message=f"diverged at t = {t:.4g} s (|V| > {v_limit:g} V)")
                break
            if len(xs) > 4:
                del ts[:-4]
                del xs[:-4]
                self._dense.append((ts[-1], xs[-1][rows_out]))
            else:
                self._dense.append((ts[-1], xs[-1][rows_out]))
            if hit:
                order1 = True
                h = min(hmax, max(h, 1e-3 * hout))
            else:
                order1 = False
                h = min(hmax, h * min(2.0, max(0.5, 0.9 * err ** (-1.0 / 3.0)))) if err > 0 else min(hmax, 2 * h)
        tt = np.array([0.0] + [p[0] for p in self._dense])
        XX = np.vstack([x0[rows_out]] + [p[1] for p in self._dense]).T
        return tt, XX, xs[-1], info

    def integrate(self, t_out, x0, rows_out, v_limit=V_LIMIT):
        self._dense = []
        tt, XX, xend, info = self.run(t_out, x0, rows_out, v_limit)
        Y = np.vstack([np.interp(t_out, tt, row) for row in XX]) if XX.size else np.zeros((0, t_out.size))
        if info["diverged"]:
            Y[:, t_out > info["t_end"]] = np.nan
        return Y, xend, info


# ============================================================================================================
# the engines by name (circuitqp.sim.engines): integrate(t_out, x0, rows_out, v_limit, q0) -> (Y, x_end, info)
class _Protocol:
    """An engine whose entry point is ``run(t_out, x0, rows_out, v_limit)`` or ``integrate(...)`` without
    ``q0`` under the engines protocol. ``q0`` (UIC charges) is not used: such an engine starts from the node
    voltages of x0 (``charges=False`` in its EngineSpec, so ``method="auto"`` gives IC= charges to the stiff
    integrator)."""

    def __init__(self, eng, entry: str):
        self.eng, self._entry = eng, getattr(eng, entry)

    @property
    def counters(self) -> dict:
        return self.eng.counters

    def integrate(self, t_out, x0, rows_out, v_limit: float = V_LIMIT, q0=None):
        return self._entry(t_out, x0, rows_out, v_limit)


register(EngineSpec("exact", lambda ckt: _Protocol(ExactEngine(ckt), "run"), smooth=False, charges=False,
                    fallback="bdf", title="exact engine"))
register(EngineSpec("bdf", StiffEngine, smooth=True, charges=True, title="BDF2"))
register(EngineSpec("bdf-legacy", lambda ckt: _Protocol(BDFEngine(ckt), "integrate"), smooth=True, charges=False,
                    label="bdf", title="legacy BDF2"))


# ============================================================================================================
# initial conditions (IC= on C and L, .ic, uic)
def initial_conditions(netlist, uic: bool) -> tuple:
    """({device name: IC} for C (V) and L (A) cards with ``meta["ic"]`` — used only with ``uic``, as in SPICE —,
    {net: V} from ``.ic``)."""
    from circuitqp.netlist.ir import kind_spec
    dev = {}
    if uic:
        for c in netlist.components:
            ic = (c.meta or {}).get("ic")
            if ic is not None and kind_spec(c.kind).ic:      # the kind table: C and L take IC=
                dev[c.name.upper()] = float(ic)
    nodes = {str(k).lower(): float(v) for k, v in (netlist.meta.get("ic") or {}).items() if str(k) != "0"}
    return dev, nodes


def uic_state(ckt: Circuit, netlist) -> tuple:
    """SPICE UIC start: (x0 (N,), q0 (N,) = the charge/flux vector C x(0-)). Nodes start at 0 V or their ``.ic``
    value; a capacitor with IC= holds that voltage (its charge enters q0 whatever its node voltages), an inductor
    with IC= that current. x0 also shows the IC on grounded capacitors for the t = 0 sample."""
    dev, nodes = initial_conditions(netlist, True)
    x0 = np.zeros(ckt.N)
    for n, v in nodes.items():
        if n not in ckt.index:
            raise InputError(f".ic: node {n!r} is not in the circuit")
        x0[ckt.index[n]] = v
    q0 = ckt.C @ x0
    cur = []
    for name, ic in dev.items():
        d = ckt.device(name)
        if d.ic_kind == "voltage":
            a, b = d.idx
            va = x0[a] if a >= 0 else 0.0
            vb = x0[b] if b >= 0 else 0.0
            dq = d.value * (ic - (va - vb))
            if a >= 0:
                q0[a] += dq
            if b >= 0:
                q0[b] -= dq
            if b < 0 and a >= 0 and netlist.components and a < ckt.n_nets and ckt.names[a] not in nodes:
                x0[a] = ic
            elif a < 0 and b >= 0 and ckt.names[b] not in nodes:
                x0[b] = -ic
        elif d.ic_kind == "current" and d.find_branch() is not None:
            j = d.find_branch()
            x0[j] = ic
            cur.append(j)
    if cur:      # flux rows from every inductor current at once: a K coupling puts M i2 into L1's flux row
        cur = np.asarray(cur)
        q0[cur] = (ckt.C @ x0)[cur]
    return x0, q0


def consistent_uic_start(ckt: Circuit, q0: np.ndarray, t: float = 0.0) -> np.ndarray | None:
    """The t = 0 solution SPICE reports under UIC for a linear circuit (no PL or smooth nonlinear devices): every
    MNA row with capacitance (or inductance) holds its charge (flux) C_i x = q0_i, every other row its algebraic
    equation G_i x = u_i(t) (so a node between a resistor and an inductor carrying its IC= current takes the
    voltage that current implies). x (N,), or None when that system is singular or its solution not finite (an
    initial condition the circuit cannot hold at t = 0, e.g. a capacitor across a voltage source: the caller keeps
    the raw UIC state)."""
    import warnings
    if ckt.pl or ckt.nl or not ckt.N:
        return None
    C, G = sp.csr_matrix(ckt.C), sp.csr_matrix(ckt.G)
    dyn = np.asarray(abs(C).sum(axis=1)).ravel() > 0
    M = (sp.diags(dyn.astype(float)) @ C + sp.diags((~dyn).astype(float)) @ G).tocsc()
    rhs = np.where(dyn, q0, ckt.u(t))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            x = spla.spsolve(M, rhs)
        except Exception:  # noqa: BLE001 - singular (MatrixRankWarning) or not factorizable: no consistent start
            return None
    x = np.atleast_1d(np.asarray(x, float))
    if not np.all(np.isfinite(x)) or np.abs(M @ x - rhs).max(initial=0.0) > 1e-9 * max(1.0, np.abs(rhs).max()):
        return None
    return x


def operating_point_ic(ckt: Circuit, netlist, t: float = 0.0) -> np.ndarray:
    """DC operating point with the ``.ic`` nodes held at their values (SPICE: forced during the bias solution,
    released for the transient). Sets the PL device states of ``ckt``."""
    from circuitqp.netlist.ir import Component
    _, nodes = initial_conditions(netlist, False)
    mod = netlist.copy()
    have = set(netlist.nodes())
    for k, (n, v) in enumerate(nodes.items()):
        if n not in have:
            raise InputError(f".ic: node {n!r} is not in the circuit")
        mod.add(Component("V", f"V_ic_{k}", (n, "0"), v))
    mc = Circuit(mod, tstep=1e-9)
    x = operating_point(mc, t)
    if ckt.pl:
        ckt.set_states(mc.states())
    return x[:ckt.N]


# ============================================================================================================
# front end
EXACT_MAX_UNKNOWNS = 800   # method="auto": exact PL engine up to this many MNA unknowns (measured, docs/transient.md)


def choose_method(ckt: Circuit) -> str:
    """``method="auto"``: the exact piecewise-linear engine for small PL circuits (its per-event cost grows with
    the dense reduction, O(N^3)), the stiff BDF2 integrator for smooth nonlinear devices and large circuits."""
    if ckt.nl or ckt.N > EXACT_MAX_UNKNOWNS:
        return "bdf"
    return "exact"


def transient(netlist, step: float | None = None, stop: float | None = None, start: float = 0.0,
              method: str = "auto", diode: str = "auto", uic: bool = False, v_limit: float = V_LIMIT,
              branches: bool = False, stability: bool = True, circuit: Circuit | None = None,
              readout_eps=None, readout_range=None, nodes=None) -> TransientResult:
    """Native transient of ``netlist`` from its DC operating point (or zero state with ``uic``).

    step/stop/start (s) default to the netlist's ``.tran``; method "exact" (piecewise-linear), "bdf", or "auto"
    (exact unless a smooth nonlinear device is present); diode: see circuitqp.devices.build. Output: every
    non-ground net on the grid start, start+step, ..., stop. ``stability`` adds the eigenvalue verdict at the
    final state (modes of an unstable linearization). Settling time is computed on the readout variables when
    the netlist has a readout, else on every net (see circuitqp.sim.metrics). ``nodes``: the nets to record
    (default every net; large arrays: the readout nets, ``netlist.readout.nodes``, keep the waveform storage
    O(len(nodes) x points) instead of O(nets x points)); the settling time then uses the readout when all its
    nets are recorded, else the recorded nets."""
    with blas_threads(1):
        return _transient(netlist, step, stop, start, method, diode, uic, v_limit, branches, stability, circuit,
                          readout_eps, readout_range, nodes)


def _net_rows(ckt, nodes) -> np.ndarray:
    """MNA rows of the nets ``nodes`` (names), in order, without duplicates; InputError naming an unknown net."""
    out = []
    for n in dict.fromkeys(nodes):
        i = ckt.index.get(n)
        if i is None or i >= ckt.n_nets:
            raise InputError(f"transient nodes: no net named {n!r} in the netlist")
        out.append(i)
    return np.array(out, int)


def _transient(netlist, step, stop, start, method, diode, uic, v_limit, branches, stability, circuit,
               readout_eps, readout_range, nodes=None):
    t_wall = _time.perf_counter()
    if step is None or stop is None:
        tr = [a for a in getattr(netlist, "analyses", []) if a.get("type") == "tran"]
        if not tr:
            raise InputError("no .tran analysis in the netlist and no step/stop given")
        step = tr[-1]["step"] if step is None else step
        stop = tr[-1]["stop"] if stop is None else stop
        start = tr[-1].get("start", 0.0) if not start else start
        uic = uic or bool(tr[-1].get("uic"))
    step, stop, start = check_tran(step, stop, start)
    if method != "auto":
        engine(method)                      # InputError naming the registered engines (circuitqp.sim.engines)
    ckt = circuit or Circuit(netlist, diode=diode, tstep=step, tstop=stop)
    auto = method == "auto"
    if auto:
        method = choose_method(ckt)
    if ckt.nl and not engine(method).smooth:
        raise InputError(f"method {method!r} needs ideal (piecewise-linear) devices only; this netlist has smooth "
                         f"nonlinear devices ({', '.join(d.name for d in ckt.nl[:4])}); use method='bdf'")
    if getattr(ckt, "qd", None) and not engine(method).charges:
        raise InputError(f"method {method!r} does not model junction charge (CJO/TT) of "
                         f"{', '.join(d.name for d in ckt.qd[:4])}; use method='bdf' or 'auto'")
    t_full = output_grid(step, stop, 0.0)
    if start > 0:
        # integrate from 0, output on start, start + step, ..., stop only (SPICE's TSTART)
        t_out_grid = output_grid(step, stop, start)
        t_full = np.concatenate([t_full[t_full < start * (1 - 1e-12)], t_out_grid])
    q0 = None
    t_op, c_op = _time.perf_counter(), _time.process_time()
    ic_dev, ic_nodes = initial_conditions(netlist, uic)
    has_ic = bool(ic_dev or ic_nodes)
    xc = None                              # the consistent UIC start, once computed (engine choice, t = 0 sample)
    if uic:
        x0, q0 = uic_state(ckt, netlist)
        if ckt.pl:
            ckt.set_states([0] * len(ckt.pl))
        if has_ic and auto and not engine(method).charges:
            # the exact engine starts from node voltages: a linear circuit's consistent start holds the IC= charges
            # exactly (consistent_uic_start); otherwise (PL devices, an IC the circuit cannot hold) the integrator
            xc = consistent_uic_start(ckt, q0) if not ckt.pl else None
            if xc is not None:
                x0 = xc
            else:
                method = engine(method).fallback
    elif netlist.meta.get("ic"):
        x0 = operating_point_ic(ckt, netlist, 0.0)
    else:
        x0 = operating_point(ckt, 0.0)
    t_op, c_op = _time.perf_counter() - t_op, _time.process_time() - c_op
    t_int, c_int = _time.perf_counter(), _time.process_time()
    rows = np.arange(ckt.n_nets) if nodes is None else _net_rows(ckt, nodes)
    vrows = [d.find_branch() for d in ckt.devices if d.branch_kind == "source"] if branches else []
    rows_out = np.concatenate([rows, np.array(vrows, int)]).astype(int)
    fallback = ""
    spec = engine(method)
    s0 = ckt.states()
    while True:
        eng = spec.make(ckt)
        try:
            Y, xend, info = eng.integrate(t_full, x0, rows_out, v_limit, q0=q0)
            break
        except HigherIndexError as exc:
            if not auto or spec.fallback is None:
                raise
            # index 2 (e.g. the ideal array with capacitance on the variable nets only): BDF integrates the
            # full MNA, whose matrix C/h + G stays regular
            fallback = (f"index 2 (multipliers {', '.join(exc.nets[:4])}): integrated with "
                        f"{engine(spec.fallback).title}")
        except SimulationError as exc:
            if not auto or spec.fallback is None or isinstance(exc, SingularCircuitError):
                raise
            # the exact engine could not resolve a switching sequence (cycling / Zeno): the stiff integrator's
            # switching rule always terminates
            fallback = f"{spec.title}: {str(exc)[:160]}; integrated with {engine(spec.fallback).title}"
        spec = engine(spec.fallback)
        ckt.set_states(s0)                      # the initial diode states
    method = spec.result_label
    if uic and t_full.size and t_full[0] == 0.0:
        # the t = 0 sample as SPICE reports it: the algebraic unknowns consistent with the held charges and fluxes
        # (the integration itself starts from q0 either way)
        if xc is None:
            xc = consistent_uic_start(ckt, q0)
        if xc is not None:
            # where the raw UIC state already is the consistent value (to rounding), keep it exactly (IC=1 shows 1)
            same = np.abs(xc - x0) <= 1e-12 * max(1.0, float(np.abs(xc).max(initial=0.0)))
            Y[:, 0] = np.where(same, x0, xc)[rows_out]
    t_int, c_int = _time.perf_counter() - t_int, _time.process_time() - c_int
    keep = t_full >= start * (1 - 1e-12) if start > 0 else np.ones(t_full.size, bool)
    t_res = t_full[keep]
    Y = Y[:, keep]
    names = ckt.node_names()
    nodes = {names[i]: Y[k] for k, i in enumerate(rows)}
    br = {f"i({d.name.lower()})": Y[rows.size + k]
          for k, d in enumerate([d for d in ckt.devices if d.branch_kind == "source"])} if branches else {}
    counters = dict(eng.counters)
    if fallback:
        counters["fallback"] = fallback
    res = TransientResult(engine=f"native-{method}", time=t_res, nodes=nodes, branches=br,
                          message=info["message"], counters=counters,
                          final_states={d.name: int(d.state) for d in ckt.pl}, completed=not info["diverged"])
    stable = not info["diverged"]
    if stability and (not ckt.nl or np.all(np.isfinite(xend))):
        from circuitqp.sim.stability import analyze
        # piecewise-linear: the final diode-state set; smooth devices: linearized at the final state
        t_v, c_v = _time.perf_counter(), _time.process_time()
        verdict = analyze(ckt, states=ckt.states(), x_op=xend if ckt.nl else None)
        res.counters["verdict_s"] = _time.perf_counter() - t_v
        res.counters["verdict_cpu_s"] = _time.process_time() - c_v
        res.modes = verdict.unstable_modes()
        if not verdict.stable:
            stable = False
            if not res.message:
                res.message = verdict.summary()
    res.stable = stable
    res.counters["op_s"], res.counters["integrate_s"] = t_op, t_int
    res.counters["op_cpu_s"], res.counters["integrate_cpu_s"] = c_op, c_int     # CPU time (shared machines)
    if stable and not info["diverged"]:
        from circuitqp.sim.metrics import settling_time
        ro = getattr(netlist, "readout", None)
        if ro is not None and all(n in res.nodes for n in ro.nodes):
            yv = res.readout(ro)
            res.settling_time = settling_time(t_res, yv, eps=readout_eps, full_range=readout_range)
        else:
            res.settling_time = settling_time(t_res, Y[:rows.size], eps=readout_eps, full_range=readout_range)
        if res.settling_time is None and not res.message:
            res.message = "not settled within the simulated time"
    if not res.message:
        res.message = "ok"
    res.counters["wall_s"] = _time.perf_counter() - t_wall
    return res


# ============================================================================================================
# Monte Carlo over element values (one topology)
def monte_carlo(netlist, variants, step: float, stop: float, diode: str = "auto", chunk: int = 32,
                readout=None, eps=None, full_range=None) -> dict:
    """Settling time and final readout for variants {element name: value} of one netlist (same topology).

    One Circuit is built; each variant restamps values (same sparse pattern), gets its DC operating point and
    its reduced system for the operating-point diode states. When the source waveforms are constant after their
    last breakpoint and a modal bound proves that no switching function can change sign (every mode's
    contribution bounded by |c_i| exp(Re(lambda_i) t)), the variant's readout waveform is evaluated in closed form,
    batched with others; otherwise the full event-driven engine runs for it. Returns {"settling_time": [s or None],
    "x_final": (n_variants, k), "stable": [bool], "batched": count, "counters": {...}}."""
    with blas_threads(1):
        return _monte_carlo(netlist, variants, step, stop, diode, chunk, readout, eps, full_range)


def _monte_carlo(netlist, variants, step, stop, diode, chunk, readout, eps, full_range):
    from circuitqp.sim.metrics import settling_time
    step, stop, _ = check_tran(step, stop, 0.0)
    ro = readout or netlist.readout
    ckt = Circuit(netlist, diode=diode, tstep=step, tstop=stop)
    if ckt.nl:
        raise InputError("monte_carlo needs a piecewise-linear circuit (ideal diodes); use transient() per variant")
    names = ckt.names
    if ro is not None:
        rows = np.array([names.index(n) for n in ro.nodes], int)
        M, off = ro.matrix, ro.offset
    else:
        rows = np.arange(ckt.n_nets)
        M, off = np.eye(rows.size), np.zeros(rows.size)
    t_out = output_grid(step, stop, 0.0)
    bps = sorted({b for w in ckt.waves for b in w.breakpoints(0.0, stop)})
    t1 = bps[-1] if bps else 0.0
    const_after = all(all(p == 0 and mu == 0 for _, p, mu in w.terms(t1, stop, 0)) for w in ckt.waves)
    w_end = ckt.w(stop)
    counters = {"variants": 0, "batched": 0, "full": 0, "unstable": 0}
    nv = len(variants)
    ts_out, xf_out, st_out = [None] * nv, np.full((nv, M.shape[0]), np.nan), [False] * nv
    pend = []
    errors = {}
    unstable_modes = {}

    def flush():
        groups = {}
        for p in pend:
            groups.setdefault(p[1].size, []).append(p)
        pend.clear()
        for grp in groups.values():
            flush_group(grp)

    def flush_group(pend):
        # closed-form readout on the grid after t1 for the pending batch (same dynamic order)
        idx = [p[0] for p in pend]
        lam = np.array([p[1] for p in pend])            # (B, r)
        cvec = np.array([p[2] for p in pend])           # (B, r) modal amplitude at t1 (minus final)
        Oout = np.array([p[3] for p in pend])           # (B, k, r)
        xinf = np.array([p[4] for p in pend])           # (B, k)
        X0 = np.array([p[5] for p in pend])             # (B, k, T1) exact samples up to t1
        tt = t_out[t_out > t1] - t1
        E = _exp(lam[:, :, None] * tt[None, None, :]) * cvec[:, :, None]   # (B, r, T)
        Y = xinf[:, :, None] + np.einsum("bkr,brt->bkt", Oout, E).real
        for j, b in enumerate(idx):
            yv = np.concatenate([X0[j], Y[j]], axis=1)
            ts_out[b] = settling_time(t_out, yv, eps=eps, full_range=full_range)
            xf_out[b] = yv[:, -1]
            st_out[b] = True

    nominal = None
    for b, vals in enumerate(variants):
        counters["variants"] += 1
        if vals:
            ckt.set_values(vals)
        try:
            x0 = operating_point(ckt, 0.0, hint=nominal)
        except (SimulationError, InputError) as exc:
            counters["failed"] = counters.get("failed", 0) + 1
            errors[b] = f"operating point: {exc}"
            continue
        if nominal is None:
            nominal = ckt.states()
        states = ckt.states()
        eng = ExactEngine(ckt)
        ok = False
        m = None
        if const_after and bps:
            try:
                m = eng.model(states)
                m.prepare()
                ok = m.modal and m.r > 0
            except SimulationError:
                ok = False
        if not ok:
            counters["why_no_model"] = counters.get("why_no_model", 0) + 1
        if ok and np.any(m.lam.real > max(1e-10 * np.abs(m.lam).max(), 1.0)):
            # unstable at its operating point (the stability verdict's threshold): no settling time, and no
            # final value is claimed for a circuit that does not settle
            counters["unstable"] += 1
            counters["unstable_at_op"] = counters.get("unstable_at_op", 0) + 1
            st_out[b] = False
            unstable_modes[b] = float(m.lam.real.max())
            continue
        if ok:
            vs, is_ = _scales(ckt, x0)
            tol = _event_tols(ckt, vs, is_)
            try:
                mc, xs = eng.consistent(0.0, x0, stop, tol)
            except SimulationError:
                mc = None
            ok = mc is m and ckt.states() == states
            if not ok:
                counters["why_t0_switch"] = counters.get("why_t0_switch", 0) + 1
        if ok:
            # exact modal solution on [0, t1] (ramp), samples on the grid and on a fine grid for the event check
            red = m.red
            xi0 = m.xi_of(red.y_from_x(x0))
            seg_t = [0.0] + bps
            xi, tcur = xi0, 0.0
            fine_ok = True
            X0 = np.zeros((M.shape[0], int(np.sum(t_out <= t1))))
            k0 = 0
            for ta, tb in zip(seg_t[:-1], seg_t[1:]):
                seg = [(w.terms(ta, tb, 0), w.terms(ta, tb, 1), w.terms(ta, tb, 2)) for w in ckt.waves]
                forcing = m.forcing([(s_[0], s_[1]) for s_ in seg])
                fine = np.linspace(ta, tb, 33)[1:]
                outs = t_out[(t_out > ta) & (t_out <= tb)]
                allt = np.concatenate([fine, outs])
                tau = allt - ta
                Xi = m.state(xi, forcing, tau)
                W, Wd, Wdd = _Sources(seg)(tau)
                if ckt.pl and np.any(m.g_at(Xi, W, Wd, Wdd) < -tol[:, None]):
                    fine_ok = False
                    break
                if outs.size:
                    xo = m.x_at(Xi[:, fine.size:], W[:, fine.size:], Wd[:, fine.size:], Wdd[:, fine.size:], rows)
                    X0[:, k0:k0 + outs.size] = M @ xo + off[:, None]
                    k0 += outs.size
                xi = Xi[:, fine.size - 1]
                tcur = tb
            if k0 < X0.shape[1]:       # the t = 0 sample
                X0 = np.concatenate([(M @ x0[rows] + off)[:, None], X0[:, :k0]], axis=1)
            ok = fine_ok
            if not ok:
                counters["why_ramp_event"] = counters.get("why_ramp_event", 0) + 1
        if ok:
            # after t1: xi(t) = xi_inf + (xi(t1) - xi_inf) e^{lambda (t - t1)}, xi_inf = -Bm w / lambda
            with np.errstate(divide="ignore", invalid="ignore"):
                xi_inf = np.where(m.lam != 0, -(m.Bm @ w_end) / m.lam, 0.0)
            cvec = xi - xi_inf
            zero = np.zeros((ckt.m, 1))
            g_inf = m.g_at(xi_inf[:, None], w_end[:, None], zero, zero)[:, 0] if ckt.pl else np.zeros(0)
            bound = np.abs(m.EyV) @ np.abs(cvec) if ckt.pl else np.zeros(0)
            unsure = np.flatnonzero(g_inf - bound < -tol) if ckt.pl else np.zeros(0, int)
            if unsure.size:
                # the modal bound is loose for non-normal systems: check these switching functions exactly on
                # the output grid and on geometric samples after t1 (where fast modes can make them dip)
                lmax = float(np.abs(m.lam).max())
                tau_g = (0.05 / lmax) * 1.5 ** np.arange(80)
                tt = np.union1d(t_out[t_out > t1] - t1, tau_g[tau_g < stop - t1])
                Eu = m.EyV[unsure] * cvec[None, :]
                gv = g_inf[unsure, None] + (Eu @ _exp(m.lam[:, None] * tt[None, :])).real
                ok = bool(np.all(gv >= -tol[unsure, None]))
                counters["exact_checks"] = counters.get("exact_checks", 0) + 1
                if not ok:
                    counters["why_late_event"] = counters.get("why_late_event", 0) + 1
        if ok:
            Oout = M @ m.OyV[rows]
            xinf = M @ m.x_at(xi_inf[:, None], w_end[:, None], zero, zero, rows)[:, 0] + off
            pend.append((b, m.lam, cvec, Oout, xinf, X0))
            counters["batched"] += 1
            if len(pend) >= chunk:
                flush()
            continue
        # full event-driven run for this variant
        counters["full"] += 1
        ckt.set_states(states)
        try:
            spec = engine(choose_method(ckt))      # the one method="auto" rule (PL circuit: size decides)
            stiff = engine(spec.fallback or spec.name)
            if spec is stiff:
                raise SimulationError("large circuit: stiff integrator")
            Y, xe, info = spec.make(ckt).integrate(t_out, x0, rows)
        except SimulationError as exc:
            if isinstance(exc, SingularCircuitError) and not isinstance(exc, HigherIndexError):
                counters["failed"] = counters.get("failed", 0) + 1
                errors[b] = str(exc)
                continue
            # cycling / Zeno / index 2 in the exact engine: the stiff integrator (terminating switching rule)
            ckt.set_states(states)
            try:
                Y, xe, info = stiff.make(ckt).integrate(t_out, x0, rows)
            except SimulationError as exc2:
                counters["failed"] = counters.get("failed", 0) + 1
                errors[b] = str(exc2)
                continue
            counters["stiff_fallback"] = counters.get("stiff_fallback", 0) + 1
        yv = M @ Y + off[:, None]
        if info["diverged"]:
            counters["unstable"] += 1
            st_out[b] = False
            continue
        from circuitqp.sim.stability import analyze
        stable = analyze(ckt).stable
        st_out[b] = stable
        if stable:
            ts_out[b] = settling_time(t_out, yv, eps=eps, full_range=full_range)
        else:
            counters["unstable"] += 1
        xf_out[b] = yv[:, -1]
    flush()
    return {"settling_time": ts_out, "x_final": xf_out, "stable": st_out, "batched": counters["batched"],
            "counters": counters, "time": t_out, "errors": errors, "unstable_growth_1_per_s": unstable_modes}
