"""Linear devices: R, C, L, K (mutual inductance), independent V and I sources, VCCS (G), VCVS (E), CCCS (F),
CCVS (H).

Sign conventions follow SPICE: a V source's branch current flows from n+ through the source to n-; an I source's
current flows from n+ through the source to n- (it leaves n+ and enters n-); G's current value*(V(c+) - V(c-))
flows from n+ through the element to n-. A negative resistor is the self-controlled ``G a b a b -g``.
A mutual inductance ``K L1 L2 k`` couples the branch rows of two inductors with M = k sqrt(L1 L2) (SPICE's dot
convention: both inductors' first node): v1 = L1 i1' + M i2', v2 = M i1' + L2 i2'.
F and H are controlled by the branch current of another element (SPICE's ``vname``: a V source, or any element
with a branch-current unknown: L, E, H), looked up by name when they stamp (the controller may come later).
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


class _CurrentControlled(Device):
    """Base of F and H: ``control`` names the element whose branch current (A) controls the source."""

    def __init__(self, name, nets, value: float, control: str):
        super().__init__(name, nets, value)
        self.control = str(control)

    def setup(self, ctx: SetupContext):
        if not isinstance(self.name, str):
            # one controller per member: not stamped as a vectorized batch (circuitqp.sim.mna tries, and falls back)
            raise TypeError("current-controlled sources are stamped one by one")
        super().setup(ctx)
        self._ctx = ctx

    def control_branch(self) -> int:
        """Index of the controlling element's branch-current unknown (after every device is set up)."""
        return self._ctx.branch_of(self.control, self.name)


class CCCS(_CurrentControlled):
    """F element: current value*I(control) (A/A) from n+ through the element to n-."""

    def stamp(self, st: Stamper):
        p, m = self.idx
        j = self.control_branch()
        st.g(p, j, self.value), st.g(m, j, -self.value)


class CCVS(_CurrentControlled):
    """H element: V(n+) - V(n-) = value*I(control) (ohm); branch current unknown. Its own branch row is written
    divided by max(1, |value|) (the same equation): macro models use transresistances of 1e9 ohm beside 1e-9 S
    conductances, and an unscaled 1e9 entry makes a relative pivot test call the matrix singular."""

    branch_kind = "controlled"

    def setup(self, ctx: SetupContext):
        super().setup(ctx)
        self.br = ctx.branch(self.name)

    def stamp(self, st: Stamper):
        p, m = self.idx
        j, jc = self.br, self.control_branch()
        sc = 1.0 / max(1.0, abs(self.value))
        st.g(p, j, 1.0), st.g(m, j, -1.0), st.g(j, p, sc), st.g(j, m, -sc)
        st.g(j, jc, -self.value * sc)
