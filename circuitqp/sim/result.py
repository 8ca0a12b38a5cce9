"""The result family of the engines: TransientResult for every transient engine (native exact, native BDF,
ngspice), DCResult for the DC operating points (exact piecewise-linear DC), with one branch-current naming.

Branch currents are named ``i(<device>)`` with the device name in lower case (``i(v1)``, ``i(e2)``, ``i(l3)``,
``i(dr0)``): SPICE's own way of writing a branch current in ``.print``/``.plot``. ngspice's vector names
(``v1#branch``) are converted where its vectors enter (:func:`circuitqp.sim.ngspice.transient_result`). Lookups also
accept ``v1#branch``, ``V1`` and ``I(V1)`` (:class:`Branches`), so callers written for either form keep working.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def branch_key(name: str) -> str:
    """Canonical branch-current name ``i(<name>)`` (lower case) of ``name`` given as ``i(v1)``, ``I(V1)``,
    ``v1#branch`` (ngspice's vector name) or the bare device name ``V1``."""
    k = str(name).strip().lower()
    if k.endswith("#branch"):
        k = k[:-len("#branch")]
    elif k.startswith("i(") and k.endswith(")"):
        k = k[2:-1]
    return f"i({k})"


class Branches(dict):
    """{``i(<name>)``: value} whose lookups (``[]``, ``get``, ``in``) also accept the aliases of :func:`branch_key`
    (``v1#branch``, ``V1``, ``I(V1)``); keys given in any of these forms are stored in the canonical one."""

    def __init__(self, items=(), **kw):
        super().__init__()
        for k, v in dict(items, **kw).items():
            self[branch_key(k)] = v

    def __missing__(self, key):
        k = branch_key(key)
        if k != key and dict.__contains__(self, k):
            return dict.__getitem__(self, k)
        raise KeyError(key)

    def __contains__(self, key):
        return dict.__contains__(self, key) or dict.__contains__(self, branch_key(key))

    def get(self, key, default=None):
        return self[key] if key in self else default

    def copy(self) -> "Branches":
        return Branches(self)


@dataclass
class DCResult:
    """DC operating point. ``voltages`` node -> V (ground included as 0); ``currents`` :class:`Branches`
    ``i(<name>)`` -> A of the V, E, L and D elements (V sources: current into the + terminal through the source; D:
    anode to cathode; lookups by the element name work too); ``diode_on`` D name -> bool; ``pivots``: Lemke pivots,
    or the active-set method's sparse linear solves (with a cold interior-point start: its LUs included); ``x``:
    the MNA solution vector (circuitqp.sim.mna.PortSystem unknowns)."""

    voltages: dict
    currents: dict
    diode_on: dict
    pivots: int = 0
    x: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        if not isinstance(self.currents, Branches):
            self.currents = Branches(self.currents)

    def readout(self, netlist) -> np.ndarray:
        """Original QP variables via the netlist's readout map."""
        if netlist.readout is None:
            from circuitqp.errors import NetlistError
            raise NetlistError("netlist has no readout map")
        return netlist.readout.apply(self.voltages)


@dataclass
class TransientResult:
    """Waveforms on a common time grid.

    time (T,) s; nodes {net: (T,) V} for every non-ground net (lower-case netlist names); branches
    :class:`Branches` {``i(<name>)``: (T,)} A (``v1#branch`` works as a lookup alias);
    stable: False when the run diverged or the linearization has an unstable mode (None = not assessed);
    settling_time: s or None (never a value the waveforms did not reach); message: what happened;
    modes: unstable modes (dicts from circuitqp.sim.stability); counters: work done (segments, events, steps,
    factorizations, newton iterations, wall time); final_states: piecewise-linear device states at the end."""

    engine: str
    time: np.ndarray
    nodes: dict
    branches: dict = field(default_factory=dict)
    stable: bool | None = None
    settling_time: float | None = None
    message: str = ""
    modes: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    final_states: dict = field(default_factory=dict)
    completed: bool = True

    def __post_init__(self):
        if not isinstance(self.branches, Branches):
            self.branches = Branches(self.branches)

    def branch(self, name: str) -> np.ndarray:
        """Waveform (A) of the branch current of device ``name`` (``i(v1)``, ``v1#branch`` or ``V1``)."""
        try:
            return self.branches[name]
        except KeyError:
            raise KeyError(f"no branch current {name!r} in the result (have: "
                           f"{', '.join(list(self.branches)[:8]) or 'none'})") from None

    def node(self, name: str) -> np.ndarray:
        """Waveform of net ``name`` (ground "0" gives zeros)."""
        key = str(name).lower()
        if key == "0":
            return np.zeros_like(self.time)
        try:
            return self.nodes[key]
        except KeyError:
            raise KeyError(f"no node {name!r} in the result") from None

    def final(self) -> dict:
        """Last value of every node (V)."""
        return {k: float(v[-1]) for k, v in self.nodes.items()}

    def readout(self, readout) -> np.ndarray:
        """QP variables over time (n, T) through a netlist Readout."""
        V = np.vstack([self.node(n) for n in readout.nodes]) if readout.nodes else np.zeros((0, self.time.size))
        return readout.apply(V)

    def on_grid(self, t: np.ndarray) -> "TransientResult":
        """Linear interpolation of every waveform onto grid t (s)."""
        t = np.asarray(t, float)
        return TransientResult(self.engine, t, {k: np.interp(t, self.time, v) for k, v in self.nodes.items()},
                               {k: np.interp(t, self.time, v) for k, v in self.branches.items()}, self.stable,
                               self.settling_time, self.message, list(self.modes), dict(self.counters),
                               dict(self.final_states), self.completed)

    def to_json(self, max_points: int | None = None) -> dict:
        """The CLI's JSON shape: engine, time, nodes, stable, settling_time, modes (+ message, counters)."""
        idx = np.arange(self.time.size)
        if max_points and self.time.size > max_points:
            idx = np.unique(np.linspace(0, self.time.size - 1, max_points).round().astype(int))
        return {"engine": self.engine, "time": self.time[idx].tolist(),
                "nodes": {k: _clean(v[idx]) for k, v in self.nodes.items()},
                "stable": None if self.stable is None else bool(self.stable),
                "settling_time": self.settling_time, "modes": self.modes, "message": self.message,
                "counters": self.counters}


def _clean(a: np.ndarray) -> list:
    """List with NaN/inf (samples after a divergence) as None, so the JSON stays valid."""
    return [float(v) if np.isfinite(v) else None for v in a]
