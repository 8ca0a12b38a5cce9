"""Diodes: the ideal (piecewise-linear) diode and the Shockley diode of a ``.model D`` (IS, N, RS).

Ideal diode, anode a, cathode k, branch current i (a -> k) as an unknown; two states:

* ON  (state 1): v_a - v_k = 0, valid while i >= 0;
* OFF (state 0): i = 0,          valid while v_k - v_a >= 0.

The stamp pattern is the same in both states (values change), so the engine restamps without rebuilding.

Shockley diode: i = IS*(exp(v/(N*Vt)) - 1) + GMIN*v with SPICE's junction-voltage limiting (pnjlim) for Newton;
RS > 0 adds an internal node. The exponential is continued linearly above 80 thermal voltages so a Newton iterate
far outside the physical range cannot overflow.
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
SUPPORTED = {"IS", "N", "RS", "CJO", "CJ0", "TT", "BV", "IBV", "VJ", "M", "EG", "XTI", "KF", "AF", "FC", "LEVEL"}


def diode_params(params: dict, name: str = "") -> dict:
    """Validated (IS, N, RS) from a .model D parameter dict (keys case-insensitive)."""
    p = {k.upper(): float(v) for k, v in params.items()}
    unknown = set(p) - SUPPORTED
    if unknown:
        raise NetlistError(f"diode model {name}: unknown parameter(s) {sorted(unknown)}")
    for k in ("CJO", "CJ0", "TT"):
        if p.get(k, 0.0) != 0.0:
            raise NetlistError(f"diode model {name}: {k} (charge storage) is not modelled by the native engine; "
                               "add an explicit capacitor instead (or simulate with --engine ngspice)")
    bv = p.get("BV", math.inf)
    if math.isfinite(bv) and bv != 0.0:
        raise NetlistError(f"diode model {name}: BV = {bv:g} V (reverse breakdown) is not modelled by the native "
                           "engine (simulate with --engine ngspice)")
    out = {"IS": p.get("IS", 1e-14), "N": p.get("N", 1.0), "RS": p.get("RS", 0.0)}
    if out["IS"] <= 0 or out["N"] <= 0 or out["RS"] < 0:
        raise NetlistError(f"diode model {name}: need IS > 0, N > 0, RS >= 0, got {out}")
    return out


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


class ShockleyDiode(Device):
    """Junction diode i = IS*(exp(v/(N*Vt)) - 1) + gmin*v, series RS (ohm)."""

    nonlinear = True

    def __init__(self, name, nets, IS=1e-14, N=1.0, RS=0.0, gmin=1e-12):
        super().__init__(name, nets)
        self.IS, self.N, self.RS, self.gmin = float(IS), float(N), float(RS), float(gmin)
        self.nvt = self.N * VT
        self.vcrit = self.nvt * math.log(self.nvt / (math.sqrt(2.0) * self.IS))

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
        """Junction current (A) and conductance (S) at junction voltage v (V)."""
        u = v / self.nvt
        if u > _EXP_MAX:
            e = math.exp(_EXP_MAX)
            i = self.IS * (e * (1.0 + u - _EXP_MAX) - 1.0)
            g = self.IS * e / self.nvt
        else:
            e = math.exp(u)
            i = self.IS * (e - 1.0)
            g = self.IS * e / self.nvt
        return i + self.gmin * v, g + self.gmin

    def load(self, x, st):
        i, g = self.iv(self.vj(x))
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
        vlim = pnjlim(vnew, vold, self.nvt, self.vcrit)
        if vlim != vnew:
            d = vlim - vnew
            # move the junction voltage only; put the correction on the anode side when it is not ground
            if self.ja >= 0:
                x_new[self.ja] += d
            elif self.jk >= 0:
                x_new[self.jk] -= d


def pnjlim(vnew: float, vold: float, vt: float, vcrit: float) -> float:
    """SPICE3 junction-voltage limiting."""
    if vnew > vcrit and abs(vnew - vold) > 2.0 * vt:
        if vold > 0:
            arg = 1.0 + (vnew - vold) / vt
            return vold + vt * math.log(arg) if arg > 0 else vcrit
        return vt * math.log(vnew / vt)
    return vnew
