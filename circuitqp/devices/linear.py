"""Linear devices: R, C, L, K (mutual inductance), independent V and I sources, VCCS (G), VCVS (E).

Sign conventions follow SPICE: a V source's branch current flows from n+ through the source to n-; an I source's
current flows from n+ through the source to n- (it leaves n+ and enters n-); G's current value*(V(c+) - V(c-))
flows from n+ through the element to n-. A negative resistor is the self-controlled ``G a b a b -g``.
A mutual inductance ``K L1 L2 k`` couples the branch rows of two inductors with M = k sqrt(L1 L2) (SPICE's dot
convention: both inductors' first node): v1 = L1 i1' + M i2', v2 = M i1' + L2 i2'.
"""
from __future__ import annotations

import math

from circuitqp.devices.base import Device, SetupContext, Stamper
from circuitqp.errors import NetlistError
from circuitqp.netlist.waveforms import Waveform


class Resistor(Device):
    """Resistor of ``value`` ohm."""

    def stamp(self, st: Stamper):
        a, b = self.idx
        st.conductance(a, b, 1.0 / self.value)


class Capacitor(Device):
    """Capacitor of ``value`` farad."""

    ic_kind = "voltage"

    def stamp(self, st: Stamper):
        a, b = self.idx
        st.conductance(a, b, self.value, cap=True)


class Inductor(Device):
    """Inductor of ``value`` henry; branch current unknown, row v_a - v_b - L i' = 0."""

    branch_kind = "inductor"
    ic_kind = "current"

    def setup(self, ctx: SetupContext):
        super().setup(ctx)
        self.br = ctx.branch(self.name)

    def stamp(self, st: Stamper):
        a, b = self.idx
        j = self.br
        st.g(a, j, 1.0), st.g(b, j, -1.0), st.g(j, a, 1.0), st.g(j, b, -1.0)
        st.c(j, j, -self.value)


class VoltageSource(Device):
    """Independent voltage source: V(n+) - V(n-) = w(t)."""

    branch_kind = "source"

    def __init__(self, name, nets, wave: Waveform):
        super().__init__(name, nets, wave.dc)
        self.wave = wave

    def setup(self, ctx):
        super().setup(ctx)
        self.br = ctx.branch(self.name)

    def stamp(self, st):
        a, b = self.idx
        j = self.br
        st.g(a, j, 1.0), st.g(b, j, -1.0), st.g(j, a, 1.0), st.g(j, b, -1.0)

    def sources(self):
        return [((self.br,), (1.0,), self.wave)]

    def set_value(self, value):
        self.wave = Waveform(value)
        self.value = float(value)


class CurrentSource(Device):
    """Independent current source, current w(t) from n+ through the source to n-."""

    def __init__(self, name, nets, wave: Waveform):
        super().__init__(name, nets, wave.dc)
        self.wave = wave

    def sources(self):
        a, b = self.idx
        rows, coefs = [], []
        if a >= 0:
            rows.append(a), coefs.append(-1.0)
        if b >= 0:
            rows.append(b), coefs.append(1.0)
        return [(tuple(rows), tuple(coefs), self.wave)]

    def set_value(self, value):
        self.wave = Waveform(value)
        self.value = float(value)


class VCCS(Device):
    """G element: current value*(V(c+) - V(c-)) from n+ through the element to n- (S)."""

    def stamp(self, st):
        p, m, cp, cm = self.idx
        st.vccs(p, m, cp, cm, self.value)


class VCVS(Device):
    """E element: V(n+) - V(n-) = value*(V(c+) - V(c-)); branch current unknown."""

    branch_kind = "controlled"

    def setup(self, ctx):
        super().setup(ctx)
        self.br = ctx.branch(self.name)

    def stamp(self, st):
        p, m, cp, cm = self.idx
        j, a = self.br, self.value
        st.g(p, j, 1.0), st.g(m, j, -1.0), st.g(j, p, 1.0), st.g(j, m, -1.0)
        st.g(j, cp, -a), st.g(j, cm, a)


class MutualInductance(Device):
    """K element: coupling ``value`` = k (|k| <= 1) between the inductors named ``inductors`` (two names); stamps
    -M = -k sqrt(L1 L2) (H) into the C entries between the two inductors' branch rows. Nothing at DC."""

    dc_inert = True

    def __init__(self, name, inductors, value: float):
        super().__init__(name, (), value)
        self.inductors = tuple(inductors)

    def setup(self, ctx: SetupContext):
        super().setup(ctx)
        self._ctx = ctx        # the inductors may be set up after this card: they are looked up when stamping

    def _pair(self):
        out = []
        for nm in self.inductors:
            d = self._ctx.device(nm, self.name)
            if not isinstance(d, Inductor):
                raise NetlistError(f"{self.name}: {nm} is not an inductor (K couples two L elements)")
            out.append(d)
        return out

    def stamp(self, st: Stamper):
        l1, l2 = self._pair()
        m = float(self.value) * math.sqrt(l1.value * l2.value)
        st.c(l1.br, l2.br, -m), st.c(l2.br, l1.br, -m)
