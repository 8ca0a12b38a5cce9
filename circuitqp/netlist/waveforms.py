"""Independent-source waveforms (SPICE semantics): DC, PULSE, PWL, SIN, EXP, SFFM, AM.

Each waveform gives its value and derivatives at t, its breakpoints (corners) in a window, and on an interval
between breakpoints an exact representation as a sum of terms ``c * (t - ta)**p * exp(mu * (t - ta))`` with p in
{0, 1} and complex mu (``terms``). The exact piecewise-linear integrator convolves these terms with the circuit's
modes in closed form.
"""
from __future__ import annotations

import math

import numpy as np

from circuitqp.errors import NetlistError


class Waveform:
    """Constant (DC) waveform; base class."""

    def __init__(self, dc: float = 0.0):
        self.dc = float(dc)

    def value(self, t: float) -> float:
        return self.dc

    def values(self, t: np.ndarray) -> np.ndarray:
        return np.array([self.value(float(s)) for s in np.atleast_1d(t)])

    def breakpoints(self, t0: float, t1: float) -> list:
        return []

    def terms(self, ta: float, tb: float, order: int = 0) -> list:
        """Exact terms of the ``order``-th derivative on [ta, tb] (no breakpoint inside)."""
        return [(self.dc, 0, 0.0)] if order == 0 else []

    def smooth(self) -> bool:
        """True when there are no corners (DC and SIN)."""
        return True

    def deriv(self, t: float, order: int = 1) -> float:
        """Right derivative of the given order at t."""
        return float(np.real(sum(c for c, p, mu in self.terms(t, t, order) if p == 0)))


def _diff_terms(terms: list) -> list:
    out = []
    for c, p, mu in terms:
        if mu != 0:
            out.append((c * mu, p, mu))
        if p == 1:
            out.append((c, 0, mu))
    return out


class PWL(Waveform):
    """Piecewise-linear waveform through points (t_k, v_k); constant before the first and after the last."""

    def __init__(self, points, dc: float | None = None):
        pts = [(float(t), float(v)) for t, v in points]
        if not pts:
            raise NetlistError("PWL needs at least one (time, value) point")
        ts = [p[0] for p in pts]
        if any(b < a for a, b in zip(ts, ts[1:])):
            raise NetlistError(f"PWL times must be non-decreasing, got {ts}")
        self.t = np.array(ts)
        self.v = np.array([p[1] for p in pts])
        super().__init__(self.v[0] if dc is None else dc)

    def value(self, t):
        return float(np.interp(t, self.t, self.v))

    def values(self, t):
        return np.interp(t, self.t, self.v)

    def slope(self, t):
        k = np.searchsorted(self.t, t, side="right")
        if k == 0 or k >= self.t.size:
            return 0.0
        dt = self.t[k] - self.t[k - 1]
        return 0.0 if dt <= 0 else (self.v[k] - self.v[k - 1]) / dt

    def breakpoints(self, t0, t1):
        return [float(s) for s in self.t if t0 < s < t1]

    def terms(self, ta, tb, order=0):
        tm = 0.5 * (ta + tb)
        s = self.slope(tm)
        if order == 0:
            return [(self.value(ta), 0, 0.0), (s, 1, 0.0)] if s else [(self.value(ta), 0, 0.0)]
        if order == 1:
            return [(s, 0, 0.0)] if s else []
        return []

    def smooth(self):
        return self.t.size <= 1


class Pulse(Waveform):
    """PULSE(v1 v2 td tr tf pw per): SPICE defaults tr = tf = tstep (given here as ``default_edge``)."""

    def __init__(self, v1, v2, td=0.0, tr=0.0, tf=0.0, pw=None, per=None, default_edge: float = 1e-9,
                 tstop: float = np.inf):
        self.v1, self.v2, self.td = float(v1), float(v2), float(td)
        self.tr = float(tr) if tr and tr > 0 else default_edge
        self.tf = float(tf) if tf and tf > 0 else default_edge
        self.pw = float(pw) if pw is not None and pw > 0 else (tstop if np.isfinite(tstop) else 1e30)
        self.per = float(per) if per is not None and per > 0 else np.inf
        if np.isfinite(self.per) and self.tr + self.pw + self.tf > self.per * (1 + 1e-12):
            raise NetlistError(f"PULSE: tr + pw + tf = {self.tr + self.pw + self.tf:g} s exceeds the period "
                               f"{self.per:g} s")
        super().__init__(self.v1)
        self._corners = np.array([0.0, self.tr, self.tr + self.pw, self.tr + self.pw + self.tf])
        self._vals = np.array([self.v1, self.v2, self.v2, self.v1])

    def _local(self, t):
        t = np.asarray(t, float)
        tl = t - self.td
        if np.isfinite(self.per):
            tl = np.where(tl >= 0, np.mod(tl, self.per), tl)
        return tl

    def value(self, t):
        return float(self.values(np.array([t]))[0])

    def values(self, t):
        tl = self._local(t)
        out = np.interp(tl, self._corners, self._vals)
        return np.where(tl < 0, self.v1, out)

    def breakpoints(self, t0, t1):
        out = []
        if t1 <= self.td:
            return out
        k0 = 0 if not np.isfinite(self.per) else max(0, int(math.floor((t0 - self.td) / self.per)) - 1)
        k = k0
        while True:
            base = self.td + (k * self.per if np.isfinite(self.per) else 0.0)
            if base > t1:
                break
            for c in self._corners:
                s = base + c
                if t0 < s < t1:
                    out.append(float(s))
            if not np.isfinite(self.per):
                break
            k += 1
        return sorted(set(out))

    def _slope(self, tm):
        tl = float(self._local(tm))
        if tl < 0:
            return 0.0
        if tl < self.tr:
            return (self.v2 - self.v1) / self.tr
        if self.tr + self.pw <= tl < self.tr + self.pw + self.tf:
            return (self.v1 - self.v2) / self.tf
        return 0.0

    def terms(self, ta, tb, order=0):
        s = self._slope(0.5 * (ta + tb))
        if order == 0:
            return [(self.value(ta), 0, 0.0)] + ([(s, 1, 0.0)] if s else [])
        if order == 1:
            return [(s, 0, 0.0)] if s else []
        return []

    def smooth(self):
        return False


class Sine(Waveform):
    """SIN(vo va freq td theta phase): vo + va*exp(-theta*(t-td))*sin(2*pi*freq*(t-td) + phase*pi/180), t >= td."""

    def __init__(self, vo, va, freq=0.0, td=0.0, theta=0.0, phase=0.0):
        self.vo, self.va, self.f = float(vo), float(va), float(freq)
        self.td, self.theta, self.phase = float(td), float(theta), float(phase) * math.pi / 180.0
        super().__init__(self.vo + self.va * math.sin(self.phase))

    def value(self, t):
        if t < self.td:
            return self.vo + self.va * math.sin(self.phase)
        s = t - self.td
        return self.vo + self.va * math.exp(-self.theta * s) * math.sin(2 * math.pi * self.f * s + self.phase)

    def values(self, t):
        t = np.asarray(t, float)
        s = np.maximum(t - self.td, 0.0)
        return self.vo + self.va * np.exp(-self.theta * s) * np.sin(2 * np.pi * self.f * s + self.phase)

    def breakpoints(self, t0, t1):
        return [self.td] if t0 < self.td < t1 else []

    def terms(self, ta, tb, order=0):
        if tb <= self.td + 1e-300 and ta < self.td:
            base = [(self.vo + self.va * math.sin(self.phase), 0, 0.0)]
        else:
            # va e^{-theta s} sin(w s + ph) = Im(va e^{i ph} e^{(-theta + i w) s}),  s = t - td = (t - ta) + (ta - td)
            mu = complex(-self.theta, 2 * math.pi * self.f)
            c = self.va * np.exp(1j * self.phase + mu * (ta - self.td))
            # Im(z) = (z - conj z) / 2i
            base = [(self.vo, 0, 0.0), (c / 2j, 0, mu), (-np.conj(c) / 2j, 0, np.conj(mu))]
        for _ in range(order):
            base = _diff_terms(base)
        return base


def _sin_terms(amp: float, w: float, phase: float) -> list:
    """``amp * sin(w * (t - ta) + phase)`` as exponential terms (c, 0, mu)."""
    if amp == 0.0:
        return []
    if w == 0.0:
        return [(amp * math.sin(phase), 0, 0.0)]
    x = amp * np.exp(1j * phase)          # Im(x e^{i w tau}) = (x e^{i w tau} - conj(x) e^{-i w tau}) / 2i
    return [(x / 2j, 0, 1j * w), (-np.conj(x) / 2j, 0, -1j * w)]


class Exp(Waveform):
    """EXP(v1 v2 td1 tau1 td2 tau2): v1 before td1; rises towards v2 with time constant tau1 from td1; from td2
    falls back towards v1 with tau2 (SPICE defaults td1 = 0, tau1 = tstep, td2 = td1 + tstep, tau2 = tstep)."""

    def __init__(self, v1, v2, td1=0.0, tau1=None, td2=None, tau2=None, tstep: float = 1e-9):
        self.v1, self.v2 = float(v1), float(v2)
        self.td1 = float(td1 or 0.0)
        self.tau1 = float(tau1) if tau1 else float(tstep)
        self.td2 = float(td2) if td2 else self.td1 + float(tstep)
        self.tau2 = float(tau2) if tau2 else float(tstep)
        for nm in ("td1", "tau1", "td2", "tau2"):
            v = getattr(self, nm)
            if not math.isfinite(v) or v < 0 or (nm.startswith("tau") and v <= 0):
                raise NetlistError(f"EXP: {nm} = {v!r} s must be finite and {'> 0' if nm.startswith('tau') else '>= 0'}")
        if self.td2 < self.td1:
            raise NetlistError(f"EXP: td2 = {self.td2:g} s must not be before td1 = {self.td1:g} s")
        super().__init__(self.v1)

    def value(self, t):
        return float(self.values(np.array([float(t)]))[0])

    def values(self, t):
        t = np.asarray(t, float)
        d = self.v2 - self.v1
        out = np.full(t.shape, self.v1)
        on = t >= self.td1
        out = np.where(on, self.v1 + d * -np.expm1(-np.maximum(t - self.td1, 0.0) / self.tau1), out)
        off = t >= self.td2
        return np.where(off, out - d * -np.expm1(-np.maximum(t - self.td2, 0.0) / self.tau2), out)

    def breakpoints(self, t0, t1):
        return sorted({b for b in (self.td1, self.td2) if t0 < b < t1})

    def terms(self, ta, tb, order=0):
        tm = 0.5 * (ta + tb) if tb > ta else ta
        d = self.v2 - self.v1
        base = [(self.v1, 0, 0.0)]
        if tm >= self.td1:   # v1 + d - d e^{-(t - td1)/tau1}
            base += [(d, 0, 0.0), (-d * math.exp(-(ta - self.td1) / self.tau1), 0, -1.0 / self.tau1)]
        if tm >= self.td2:   # - d + d e^{-(t - td2)/tau2}
            base += [(-d, 0, 0.0), (d * math.exp(-(ta - self.td2) / self.tau2), 0, -1.0 / self.tau2)]
        for _ in range(order):
            base = _diff_terms(base)
        return base

    def smooth(self):
        return False


class Sffm(Waveform):
    """SFFM(vo va fc mdi fs): vo + va*sin(2*pi*fc*t + mdi*sin(2*pi*fs*t)) (SPICE defaults fc = fs = 1/tstop).

    ``terms`` uses the Jacobi-Anger expansion sum_k J_k(mdi) sin(2*pi*(fc + k*fs)*t), truncated at
    |k| <= |mdi| + 30 (the omitted Bessel weights are below 1e-16 of va)."""

    MAX_INDEX = 1000.0

    def __init__(self, vo, va, fc=None, mdi=0.0, fs=None, tstop: float = np.inf):
        default = 1.0 / tstop if np.isfinite(tstop) and tstop > 0 else None
        self.vo, self.va, self.mdi = float(vo), float(va), float(mdi or 0.0)
        fc = default if fc is None else fc
        fs = default if fs is None else fs
        if fc is None or fs is None:
            raise NetlistError("SFFM: give the carrier and signal frequencies (their default 1/tstop needs a .tran)")
        self.fc, self.fs = float(fc), float(fs)
        for nm in ("vo", "va", "fc", "mdi", "fs"):
            if not math.isfinite(getattr(self, nm)):
                raise NetlistError(f"SFFM: {nm} = {getattr(self, nm)!r} must be finite")
        if abs(self.mdi) > self.MAX_INDEX:
            raise NetlistError(f"SFFM: modulation index {self.mdi:g} is larger than {self.MAX_INDEX:g}")
        super().__init__(self.vo)

    def value(self, t):
        return float(self.values(np.array([float(t)]))[0])

    def values(self, t):
        t = np.asarray(t, float)
        return self.vo + self.va * np.sin(2 * np.pi * self.fc * t + self.mdi * np.sin(2 * np.pi * self.fs * t))

    def terms(self, ta, tb, order=0):
        from scipy.special import jv
        base = [(self.vo, 0, 0.0)]
        kmax = int(abs(self.mdi)) + 30 if self.mdi else 0
        ks = np.arange(-kmax, kmax + 1)
        weights = jv(ks, self.mdi) if self.mdi else np.ones(1)
        for k, wk in zip(ks, weights):
            if wk == 0.0:
                continue
            w = 2 * math.pi * (self.fc + k * self.fs)
            base += _sin_terms(self.va * float(wk), w, w * ta)
        for _ in range(order):
            base = _diff_terms(base)
        return base


class Am(Waveform):
    """AM(va vo mf fc td): va*(vo + sin(2*pi*mf*(t-td)))*sin(2*pi*fc*(t-td)) for t >= td, 0 before (ngspice)."""

    def __init__(self, va, vo, mf, fc, td=0.0):
        self.va, self.vo, self.mf, self.fc, self.td = (float(v) for v in (va, vo, mf, fc, td or 0.0))
        for nm in ("va", "vo", "mf", "fc", "td"):
            if not math.isfinite(getattr(self, nm)):
                raise NetlistError(f"AM: {nm} = {getattr(self, nm)!r} must be finite")
        super().__init__(0.0)

    def value(self, t):
        return float(self.values(np.array([float(t)]))[0])

    def values(self, t):
        t = np.asarray(t, float)
        s = t - self.td
        v = self.va * (self.vo + np.sin(2 * np.pi * self.mf * s)) * np.sin(2 * np.pi * self.fc * s)
        return np.where(s >= 0, v, 0.0)

    def breakpoints(self, t0, t1):
        return [self.td] if t0 < self.td < t1 else []

    def terms(self, ta, tb, order=0):
        tm = 0.5 * (ta + tb) if tb > ta else ta
        if tm < self.td:
            base = []
        else:
            wc, wm = 2 * math.pi * self.fc, 2 * math.pi * self.mf
            s0 = ta - self.td
            # va*vo*sin(wc s) + va*sin(wm s)*sin(wc s) = va*vo*sin(wc s) + va/2*(cos((wc-wm) s) - cos((wc+wm) s))
            base = (_sin_terms(self.va * self.vo, wc, wc * s0)
                    + _sin_terms(self.va / 2, wc - wm, (wc - wm) * s0 + math.pi / 2)
                    + _sin_terms(-self.va / 2, wc + wm, (wc + wm) * s0 + math.pi / 2))
        for _ in range(order):
            base = _diff_terms(base)
        return base

    def smooth(self):
        return self.td <= 0.0


def from_wave(wave: tuple | None, dc: float | None, tstep: float = 1e-9, tstop: float = np.inf) -> Waveform:
    """Waveform object from the IR's ``wave`` tuple (``("PULSE", v1, v2, ...)``, ``("PWL", [(t, v), ...])``,
    ``("SIN", vo, va, f, ...)``, ``("EXP", v1, v2, td1, tau1, td2, tau2)``, ``("SFFM", vo, va, fc, mdi, fs)``,
    ``("AM", va, vo, mf, fc, td)``; trailing values optional as in SPICE) or a DC value. ``tstep``/``tstop`` (s)
    supply the SPICE defaults that depend on the analysis."""
    if wave is None:
        return Waveform(dc or 0.0)
    kind = str(wave[0]).upper()
    args = list(wave[1:])
    if kind == "PWL":
        return PWL(args[0])
    if kind == "PULSE":
        names = ["v1", "v2", "td", "tr", "tf", "pw", "per"]
        if len(args) < 2:
            raise NetlistError("PULSE needs at least v1 and v2")
        kw = dict(zip(names, args))
        return Pulse(default_edge=tstep, tstop=tstop, **kw)
    if kind == "SIN":
        names = ["vo", "va", "freq", "td", "theta", "phase"]
        if len(args) < 2:
            raise NetlistError("SIN needs at least vo and va")
        return Sine(**dict(zip(names, args)))
    if kind == "EXP":
        names = ["v1", "v2", "td1", "tau1", "td2", "tau2"]
        if not 2 <= len(args) <= 6:
            raise NetlistError(f"EXP needs 2 to 6 values (v1 v2 td1 tau1 td2 tau2), got {len(args)}")
        return Exp(tstep=tstep, **dict(zip(names, args)))
    if kind == "SFFM":
        names = ["vo", "va", "fc", "mdi", "fs"]
        if not 2 <= len(args) <= 5:
            raise NetlistError(f"SFFM needs 2 to 5 values (vo va fc mdi fs), got {len(args)}")
        return Sffm(tstop=tstop, **dict(zip(names, args)))
    if kind == "AM":
        names = ["va", "vo", "mf", "fc", "td"]
        if not 4 <= len(args) <= 5:
            raise NetlistError(f"AM needs 4 or 5 values (va vo mf fc td), got {len(args)}")
        return Am(**dict(zip(names, args)))
    raise NetlistError(f"waveform {kind!r} is not supported (DC, PULSE, PWL, SIN, EXP, SFFM, AM)")
