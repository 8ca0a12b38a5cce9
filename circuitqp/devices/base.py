"""Device protocol: every circuit element stamps itself into modified nodal analysis (the SPICE pattern).

The engine (``circuitqp.sim.mna``) knows nothing about device types. It calls, in order:

1. ``setup(ctx)`` once: the device looks up its node indices (``ctx.node(net)``, ground = -1) and allocates extra
   unknowns (``ctx.branch(label)`` for branch currents, ``ctx.internal(label)`` for internal nodes).
2. ``stamp(st)`` for the linear part: conductance entries ``st.g(i, j, v)``, capacitance/dynamic entries
   ``st.c(i, j, v)`` of the descriptor system ``C x' + G x = u(t)``. The *pattern* (which (i, j) are emitted and in
   which order) must not depend on values or on the piecewise-linear state, so the sparse pattern is assembled once
   and values are restamped (many variants of one topology).
3. ``sources(ctx)``: independent excitations as ``(row, coefficient, waveform)``; u(t) = sum coefficient*w(t).
4. Nonlinear devices (``nonlinear = True``): ``load(x, st)`` stamps the Jacobian entries (``st.j(i, j, v)``, fixed
   pattern) and returns ``[(row, current)]`` residual contributions at the iterate x (Newton, stiff integrator).
   Devices with a branch-current unknown declare ``branch_kind`` and return its index from ``find_branch()``;
   ``ic_kind`` says how an ``IC=`` value enters a UIC start (the engine never asks which class a device is).
   Devices storing nonlinear charge (``charged = True``, e.g. a junction diode's depletion and diffusion charge)
   also implement ``charge(x, st)``: the charge residual ``[(row, q)]`` (C) and dq/dx entries (fixed pattern);
   the stiff integrator discretizes dq/dt with its own BDF2/BE coefficients (charge-conserving companion model);
   at DC the charge is open.
5. Piecewise-linear devices (``piecewise = True``): a discrete ``state`` selects the stamp values; ``event(state)``
   returns the linear switching function g(x) = sum coef*x[idx] (valid while g >= 0) as ``(idx, coef)``, and
   ``switch()`` moves to the neighbouring state when g crosses zero.

Unknown vector: node voltages (V) first, then branch currents (A) and internal nodes in allocation order.
"""
from __future__ import annotations

from circuitqp.errors import NetlistError

GROUND_INDEX = -1


class SetupContext:
    """Allocates unknowns. ``names[k]`` is a readable label for unknown k (net name or ``I(<device>)``)."""

    def __init__(self, nets: list):
        self.names = list(nets)
        self.index = {n: i for i, n in enumerate(nets)}
        self.kinds = ["node"] * len(nets)   # "node" | "branch" | "internal"
        self.owner = [None] * len(nets)
        self.devices = {}                   # upper-case device name -> device (set up so far)

    def register(self, device) -> None:
        """Record a device by name (``Device.setup`` does it), so a device referring to another one by name (a
        mutual inductance K to its inductors) can find it when it stamps."""
        if isinstance(device.name, str):    # batch devices (array names) are not looked up by name
            self.devices[device.name.upper()] = device

    def device(self, name: str, who: str = ""):
        """The device named ``name`` (case-insensitive); NetlistError naming ``who`` when there is none."""
        try:
            return self.devices[str(name).upper()]
        except KeyError:
            raise NetlistError(f"{who + ': ' if who else ''}no element named {name!r}") from None

    def branch_of(self, name: str, who: str = "") -> int:
        """Index of the branch-current unknown of the element ``name`` (a current-controlled source's controller:
        V, L, E, H); NetlistError naming ``who`` when the element is missing or carries no branch current."""
        d = self.device(name, who)
        j = d.find_branch() if d.branch_kind not in (None, "switch") else None
        if j is None:
            raise NetlistError(f"{who + ': ' if who else ''}{name} carries no branch current (a current-controlled "
                               "source needs a voltage source, inductor or E/H source as its controller)")
        return j

    def node(self, net: str) -> int:
        """Index of an external net (ground "0" -> -1)."""
        if net == "0":
            return GROUND_INDEX
        try:
            return self.index[net]
        except KeyError:
            raise NetlistError(f"unknown net {net!r}") from None

    def branch(self, owner: str, label: str = "") -> int:
        """New branch-current unknown owned by device ``owner``."""
        return self._new(f"I({owner}{':' + label if label else ''})", "branch", owner)

    def internal(self, owner: str, label: str) -> int:
        """New internal node of device ``owner`` (named ``<owner>#<label>``)."""
        return self._new(f"{owner.lower()}#{label}", "internal", owner)

    def _new(self, name, kind, owner):
        k = len(self.names)
        self.names.append(name)
        self.index[name] = k
        self.kinds.append(kind)
        self.owner.append(owner)
        return k

    @property
    def size(self) -> int:
        return len(self.names)


class Stamper:
    """Collects matrix entries as triplets; ground rows/columns (-1) are dropped (statically, so the pattern is
    the same on every pass)."""

    def __init__(self):
        self.G = ([], [], [])
        self.C = ([], [], [])

    def g(self, i: int, j: int, v: float) -> None:
        if i >= 0 and j >= 0:
            self.G[0].append(i), self.G[1].append(j), self.G[2].append(v)

    def c(self, i: int, j: int, v: float) -> None:
        if i >= 0 and j >= 0:
            self.C[0].append(i), self.C[1].append(j), self.C[2].append(v)

    # helpers -------------------------------------------------------------------------------------------------
    def conductance(self, a: int, b: int, g: float, cap: bool = False) -> None:
        """Two-terminal admittance between a and b (conductance, or capacitance when ``cap``)."""
        put = self.c if cap else self.g
        put(a, a, g), put(b, b, g), put(a, b, -g), put(b, a, -g)

    def vccs(self, p: int, m: int, cp: int, cm: int, g: float) -> None:
        """Current g*(v_cp - v_cm) flowing from p through the element to m."""
        self.g(p, cp, g), self.g(p, cm, -g), self.g(m, cp, -g), self.g(m, cm, g)


class JacobianStamper:
    """Jacobian entries of nonlinear devices (fixed pattern, values per Newton iterate)."""

    def __init__(self):
        self.rows, self.cols, self.vals = [], [], []

    def j(self, i: int, k: int, v: float) -> None:
        if i >= 0 and k >= 0:
            self.rows.append(i), self.cols.append(k), self.vals.append(v)


class Device:
    """Base class. Subclasses set ``name`` and ``nets`` and override what they need."""

    nonlinear = False
    piecewise = False
    #: stores nonlinear charge (implements ``charge``; always also ``nonlinear``)
    charged = False
    #: stamps nothing into the DC system (only capacitive entries; a mutual inductance), so the DC port form
    #: (circuitqp.sim.mna.PortSystem) leaves it out
    dc_inert = False
    state = 0
    #: What the device's branch-current unknown is (declared by the device, so engines never test a device's type;
    #: SPICE's DEVfindBranch): None (no branch), "source" (independent voltage source: its current is reported as
    #: ``i(<name>)``), "inductor", "controlled" (VCVS output) or "switch" (piecewise-linear diode current).
    branch_kind: str | None = None
    #: How an ``IC=`` value of the element enters a SPICE UIC start: None, "voltage" (the voltage across the two
    #: terminals, V: a capacitor) or "current" (the branch current, A: an inductor).
    ic_kind: str | None = None

    def __init__(self, name: str, nets: tuple, value: float | None = None):
        self.name = name
        self.nets = tuple(nets)
        self.value = value

    def setup(self, ctx: SetupContext) -> None:
        self.idx = [ctx.node(n) for n in self.nets]
        register = getattr(ctx, "register", None)
        if register is not None:
            register(self)

    def stamp(self, st: Stamper) -> None:
        pass

    def sources(self) -> list:
        return []

    # nonlinear protocol
    def load(self, x, st: JacobianStamper) -> list:
        return []

    def charge(self, x, st: JacobianStamper) -> list:
        """Charged devices: charge residual ``[(row, q)]`` (C) at x and dq/dx entries into ``st`` (fixed pattern)."""
        return []

    def limit(self, x_new, x_old) -> None:
        """Optional Newton step limiting (in place on x_new)."""

    # piecewise-linear protocol
    def event(self) -> tuple:
        return (), ()

    def switch(self) -> None:
        raise NotImplementedError

    def find_branch(self) -> int | None:
        """Index of this device's branch-current unknown (after ``setup``), or None when it has none."""
        return getattr(self, "br", None) if self.branch_kind is not None else None

    def set_value(self, value: float) -> None:
        """Change the element value (restamp afterwards)."""
        self.value = float(value)

    def __repr__(self):
        return f"{type(self).__name__}({self.name}, {self.nets}, {self.value})"
