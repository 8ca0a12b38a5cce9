"""Diodes: the ideal (piecewise-linear) diode and the junction diode of a ``.model D`` (SPICE's level-1 diode).

Ideal diode, anode a, cathode k, branch current i (a -> k) as an unknown; two states:

* ON  (state 1): v_a - v_k = 0, valid while i >= 0;
* OFF (state 0): i = 0,          valid while v_k - v_a >= 0.

The stamp pattern is the same in both states (values change), so the engine restamps without rebuilding.

Junction diode (:class:`ShockleyDiode`), SPICE3/ngspice's DIO model at the nominal temperature (27 C), junction
voltage v (V) across the junction (inside RS):

* DC current (A): forward (v >= -3 N Vt) IS (exp(v/(N Vt)) - 1); reverse -IS (1 + (3 N Vt/(e v))^3); with a
  finite BV, below -BV' the breakdown branch -IS exp(-(BV' + v)/(NBV Vt)), where BV' is BV moved so that the
  current at -BV' is IBV (SPICE's iteration in diotemp); plus GMIN v. The exponentials are continued linearly
  above 80 thermal voltages so a Newton iterate far outside the physical range cannot overflow.
* Charge (C): diffusion TT i(v) plus the depletion charge of CJO, VJ, M, linearised above FC VJ (SPICE's F1, F2,
  F3). The device returns q(v) and dq/dv (``charge``); the integrator stamps it as the companion model of its own
  BDF2/BE formula on q (charge-conserving: q_{n+1} enters, not C(v) dv). At DC the charge is open.
* RS > 0: an internal node (``<name>#a``) between the anode pin and the junction.
* Newton limiting as SPICE does (DEVpnjlim, and for a diode with BV the mirrored limiting in breakdown).
"""
from __future__ import annotations

import math

from circuitqp.devices.base import Device
from circuitqp.errors import NetlistError

BOLTZMANN = 1.380649e-23
CHARGE = 1.602176634e-19
TNOM = 300.15                          # 27 degC, SPICE's nominal temperature
VT = BOLTZMANN * TNOM / CHARGE         # 25.86 mV
_EXP_MAX = 80.0
SUPPORTED = {"IS", "N", "RS", "CJO", "CJ0", "CJ", "TT", "BV", "IBV", "NBV", "VJ", "PB", "M", "MJ", "EG", "XTI",
             "KF", "AF", "FC", "LEVEL", "TNOM"}
_ALIASES = {"CJ0": "CJO", "CJ": "CJO", "PB": "VJ", "MJ": "M"}
# ngspice limits (it clamps with a warning; here a model outside them is refused)
M_MAX = 0.9
FC_MAX = 0.95
VJ_MIN = 0.1


def diode_params(params: dict, name: str = "") -> dict:
    """Validated SPICE diode parameters from a .model D parameter dict (keys case-insensitive): IS (A), N, RS
    (ohm), CJO (F), VJ (V), M, FC, TT (s), BV (V, inf = no breakdown), IBV (A), NBV. NetlistError names the model
    and the parameter for values SPICE would not accept or that are not modelled (temperature other than TNOM)."""
    p = {}
    for k, v in params.items():
        key = _ALIASES.get(str(k).upper(), str(k).upper())
        try:
            val = float(v)
        except (TypeError, ValueError):
            raise NetlistError(f"diode model {name}: {k} = {v!r} is not a number") from None
        if not math.isfinite(val):
            raise NetlistError(f"diode model {name}: {k} = {val} is not finite")
        if key in p and p[key] != val:
            raise NetlistError(f"diode model {name}: {key} given twice (as {k})")
        p[key] = val
    unknown = set(p) - {_ALIASES.get(k, k) for k in SUPPORTED}
    if unknown:
        raise NetlistError(f"diode model {name}: unknown parameter(s) {sorted(unknown)}")
    if "TNOM" in p and p["TNOM"] != 27.0:
        raise NetlistError(f"diode model {name}: TNOM = {p['TNOM']:g} C: only the nominal 27 C is modelled")
    if "LEVEL" in p and p["LEVEL"] not in (1.0,):
        raise NetlistError(f"diode model {name}: LEVEL = {p['LEVEL']:g}: only the level-1 (SPICE3) diode is "
                           "modelled")
    bv = p.get("BV", math.inf)
    out = {"IS": p.get("IS", 1e-14), "N": p.get("N", 1.0), "RS": p.get("RS", 0.0), "CJO": p.get("CJO", 0.0),
           "VJ": p.get("VJ", 1.0), "M": p.get("M", 0.5), "FC": p.get("FC", 0.5), "TT": p.get("TT", 0.0),
           "BV": bv if bv != 0.0 else math.inf, "IBV": p.get("IBV", 1e-3), "NBV": p.get("NBV", p.get("N", 1.0))}
    checks = [("IS", out["IS"] > 0, "> 0"), ("N", out["N"] > 0, "> 0"), ("RS", out["RS"] >= 0, ">= 0"),
              ("CJO", out["CJO"] >= 0, ">= 0"), ("TT", out["TT"] >= 0, ">= 0"),
              ("VJ", out["VJ"] >= VJ_MIN, f">= {VJ_MIN:g} V (ngspice's limit)"),
              ("M", 0 <= out["M"] <= M_MAX, f"in [0, {M_MAX:g}] (ngspice's limit)"),
              ("FC", 0 <= out["FC"] <= FC_MAX, f"in [0, {FC_MAX:g}] (ngspice's limit)"),
              ("BV", out["BV"] > 0, "> 0 (reverse breakdown voltage, positive)"),
              ("IBV", out["IBV"] > 0, "> 0"), ("NBV", out["NBV"] > 0, "> 0")]
    for key, ok, rule in checks:
        if not ok:
            raise NetlistError(f"diode model {name}: {key} = {out[key]:g} must be {rule}")
    return out


def has_dynamics(p: dict) -> bool:
    """True when the validated parameters ``p`` (:func:`diode_params`) store charge or break down (the model is
    then never an ideal switch)."""
    return p["CJO"] > 0 or p["TT"] > 0 or math.isfinite(p["BV"])


class IdealDiode(Device):
    """Piecewise-linear ideal diode (anode, cathode)."""

    piecewise = True
    branch_kind = "switch"

    def __init__(self, name, nets, state: int = 0):
        super().__init__(name, nets)
        self.state = int(state)

    def setup(self, ctx):
        super().setup(ctx)
        self.br = ctx.branch(self.name)

    def stamp(self, st):
        a, k = self.idx
        j = self.br
        on = 1.0 if self.state else 0.0
        st.g(a, j, 1.0), st.g(k, j, -1.0)
        st.g(j, a, on), st.g(j, k, -on), st.g(j, j, 1.0 - on)

    def event(self):
        a, k = self.idx
        if self.state:
            return (self.br,), (1.0,)
        idx, coef = [], []
        if k >= 0:
            idx.append(k), coef.append(1.0)
        if a >= 0:
            idx.append(a), coef.append(-1.0)
        return tuple(idx), tuple(coef)

    def switch(self):
        self.state = 1 - self.state


def breakdown_voltage(IS: float, BV: float, IBV: float, nbvt: float, vt: float, reltol: float = 1e-3) -> float:
    """SPICE's effective breakdown voltage BV' (V, > 0): BV moved so that the breakdown current at -BV' is IBV
    (ngspice diotemp.c: the fixed-point iteration on xbv, 25 rounds, ``reltol`` on the current)."""
    cbv = IBV
    if cbv < IS * BV / vt:
        return BV
    xbv = BV - nbvt * math.log(1.0 + cbv / IS)
    for _ in range(25):
        xbv = BV - nbvt * math.log(cbv / IS + 1.0 - xbv / vt)
        xcbv = IS * (math.exp((BV - xbv) / nbvt) - 1.0 + xbv / vt)
        if abs(xcbv - cbv) <= reltol * cbv:
            break
    return xbv


class ShockleyDiode(Device):
    """SPICE junction diode (module docstring): IS (A), N, RS (ohm), CJO (F), VJ (V), M, FC, TT (s), BV (V),
    IBV (A), NBV; ``gmin`` (S) across the junction."""

    nonlinear = True

    def __init__(self, name, nets, IS=1e-14, N=1.0, RS=0.0, gmin=1e-12, CJO=0.0, VJ=1.0, M=0.5, FC=0.5, TT=0.0,
                 BV=math.inf, IBV=1e-3, NBV=None, reltol=1e-3):
        super().__init__(name, nets)
        self.IS, self.N, self.RS, self.gmin = float(IS), float(N), float(RS), float(gmin)
        self.nvt = self.N * VT
        self.vcrit = self.nvt * math.log(self.nvt / (math.sqrt(2.0) * self.IS))
        self.CJO, self.VJ, self.M, self.FC, self.TT = float(CJO), float(VJ), float(M), float(FC), float(TT)
        self.charged = self.CJO > 0 or self.TT > 0
        self.bv = math.isfinite(BV)
        self.nbvt = (self.N if NBV is None else float(NBV)) * VT
        self.BV = breakdown_voltage(self.IS, float(BV), float(IBV), self.nbvt, VT, reltol) if self.bv else math.inf
        # depletion-charge constants (SPICE's F1, F2, F3 and the linearisation point FC*VJ)
        self.fcpb = self.FC * self.VJ
        xfc = math.log(1.0 - self.FC)
        self.f1 = self.VJ * (1.0 - math.exp((1.0 - self.M) * xfc)) / (1.0 - self.M)
        self.f2 = math.exp((1.0 + self.M) * xfc)
        self.f3 = 1.0 - self.FC * (1.0 + self.M)

    def setup(self, ctx):
        super().setup(ctx)
        a, k = self.idx
        self.ja = ctx.internal(self.name, "a") if self.RS > 0 else a   # junction anode
        self.jk = k

    def stamp(self, st):
        if self.RS > 0:
            st.conductance(self.idx[0], self.ja, 1.0 / self.RS)

    def vj(self, x):
        va = x[self.ja] if self.ja >= 0 else 0.0
        vk = x[self.jk] if self.jk >= 0 else 0.0
        return va - vk

    def iv(self, v: float):
        """Junction current (A) and conductance (S) at junction voltage v (V), gmin included."""
        nvt = self.nvt
        if v >= -3.0 * nvt:
            u = v / nvt
            if u > _EXP_MAX:
                e = math.exp(_EXP_MAX)
                i = self.IS * (e * (1.0 + u - _EXP_MAX) - 1.0)
            else:
                e = math.exp(u)
                i = self.IS * (e - 1.0)
            g = self.IS * e / nvt
        elif not self.bv or v >= -self.BV:
            arg = 3.0 * nvt / (v * math.e)
            arg = arg * arg * arg
            i = -self.IS * (1.0 + arg)
            g = self.IS * 3.0 * arg / v
        else:
            u = -(self.BV + v) / self.nbvt
            if u > _EXP_MAX:
                e = math.exp(_EXP_MAX)
                i = -self.IS * e * (1.0 + u - _EXP_MAX)
            else:
                e = math.exp(u)
                i = -self.IS * e
            g = self.IS * e / self.nbvt
        return i + self.gmin * v, g + self.gmin

    def qv(self, v: float):
        """Junction charge (C) and capacitance dq/dv (F) at junction voltage v (V): TT i(v) + depletion charge."""
        q = c = 0.0
        if self.TT > 0:
            i, g = self.iv(v)
            q, c = self.TT * i, self.TT * g
        if self.CJO > 0:
            cz, vj, m = self.CJO, self.VJ, self.M
            if v < self.fcpb:
                arg = 1.0 - v / vj
                sarg = math.exp(-m * math.log(arg))
                q += vj * cz * (1.0 - arg * sarg) / (1.0 - m)
                c += cz * sarg
            else:
                czof2 = cz / self.f2
                q += cz * self.f1 + czof2 * (self.f3 * (v - self.fcpb) + (m / (2.0 * vj)) * (v * v - self.fcpb ** 2))
                c += czof2 * (self.f3 + m * v / vj)
        return q, c

    def load(self, x, st):
        i, g = self.iv(self.vj(x))
        return self._two(i, g, st)

    def charge(self, x, st):
        """Charge residual [(row, q)] and dq/dx entries (``st.j``) at x (the integrator's companion model)."""
        q, c = self.qv(self.vj(x))
        return self._two(q, c, st)

    def _two(self, i, g, st):
        a, k = self.ja, self.jk
        st.j(a, a, g), st.j(a, k, -g), st.j(k, a, -g), st.j(k, k, g)
        out = []
        if a >= 0:
            out.append((a, i))
        if k >= 0:
            out.append((k, -i))
        return out

    def limit(self, x_new, x_old):
        vnew, vold = self.vj(x_new), self.vj(x_old)
        if self.bv and vnew < min(0.0, -self.BV + 10.0 * self.nbvt):
            # in breakdown: limit the mirrored voltage -(v + BV') like a forward junction (ngspice dioload.c)
            vt = -(vnew + self.BV)
            vt = pnjlim(vt, -(vold + self.BV), self.nbvt, self.vcrit, negative=True)
            vlim = -(vt + self.BV)
        else:
            vlim = pnjlim(vnew, vold, self.nvt, self.vcrit, negative=self.bv)
        if vlim != vnew:
            d = vlim - vnew
            # move the junction voltage only; put the correction on the anode side when it is not ground
            if self.ja >= 0:
                x_new[self.ja] += d
            elif self.jk >= 0:
                x_new[self.jk] -= d


def pnjlim(vnew: float, vold: float, vt: float, vcrit: float, negative: bool = False) -> float:
    """SPICE3 junction-voltage limiting (DEVpnjlim); ``negative`` adds ngspice's limit on large negative steps
    (used for diodes with reverse breakdown, where a reverse step can land deep in the breakdown exponential)."""
    if vnew > vcrit and abs(vnew - vold) > 2.0 * vt:
        if vold > 0:
            arg = 1.0 + (vnew - vold) / vt
            return vold + vt * math.log(arg) if arg > 0 else vcrit
        return vt * math.log(vnew / vt)
    if negative and vnew < 0:
        arg = -vold - 1.0 if vold > 0 else 2.0 * vold - 1.0
        if vnew < arg:
            return arg
    return vnew
