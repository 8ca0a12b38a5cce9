"""Realizations of a QP array netlist and the parasitics model builder.

``realize(netlist, "ideal")`` keeps the foundation's elements (negative resistors as self-controlled G, near-ideal
diodes). ``realize(netlist, "opamp", part="OPA2365")`` replaces every negative resistor (role ``negres``) by an
op-amp negative-impedance converter and, with ``diodes="superdiode"``, every row diode (role ``diode``) by an
op-amp ideal-diode controller (``circuitqp.devices.opamp``). The op-amp parameters come from
``circuitqp.devices.opamp.PARTS``: the default OPA2365 (TI SBOS365, typical values at VS = 5 V: A_OL = 120 dB,
GBW = 50 MHz, SR = 25 V/us, output swing 10 mV from the rails, R_O ~ 30 ohm from the Z_O plot), supplied from the
array's rails (+-2.5 V by default).

Parasitics (``Parasitics``): capacitance to ground per net class (``variable`` z*/zn*, ``row`` c*/m*, ``source``
s*, ``nic`` NIC/superdiode outputs and dividers), coupling capacitors between listed net pairs or along an
adjacency list (a tether bundle order, PCB neighbours), and PWM aggressors: a square wave of given amplitude,
frequency and duty cycle coupled through a capacitor into victim nets. ``input_step`` switches sources from a
previous to a new value at t = 0 (a DAC update), with a short linear ramp.
"""
from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field

import numpy as np

from circuitqp.devices.opamp import MacroBuilder, opamp_model
from circuitqp.errors import InputError, NetlistError
from circuitqp.netlist.ir import GROUND, Component, Netlist

_VAR = re.compile(r"^zn?\d+$")
_ROW = re.compile(r"^[cm]\d+$")
_SRC = re.compile(r"^s\d+$")


def copy_netlist(nl: Netlist) -> Netlist:
    """Deep copy of a Netlist (components, models, analyses, options, readout, meta)."""
    out = Netlist(title=nl.title, components=[copy.deepcopy(c) for c in nl.components],
                  models=copy.deepcopy(nl.models), analyses=copy.deepcopy(nl.analyses),
                  options=copy.deepcopy(nl.options), readout=copy.deepcopy(nl.readout), meta=copy.deepcopy(nl.meta))
    return out


def net_class(nl: Netlist, net: str) -> str:
    """Class of a net: "variable", "row", "source", "nic", "internal" (macro-model node, no parasitics), "rail",
    or "other"."""
    cls = nl.meta.get("net_class", {}).get(net)
    if cls:
        return cls
    if _VAR.match(net):
        return "variable"
    if _ROW.match(net):
        return "row"
    if _SRC.match(net):
        return "source"
    return "other"


def realize(netlist: Netlist, realization: str = "ideal", part="OPA2365", nic_port: str = "ocs",
            nic_ratio: float = 0.1, nic_r2: float = 10e3, nic_comp: float = 0.0, nic_margin: float = 0.0,
            diodes: str = "keep", superdiode_gm: float = 1e-4,
            rails: tuple | None = None, slew: bool = True, parasitics: "Parasitics | None" = None,
            nic_min_headroom: float = 0.05) -> Netlist:
    """A new netlist for ``realization`` "ideal" or "opamp" (see module docstring).

    part: OpAmpModel or a name in PARTS; nic_port: "ocs" (port at the inverting input, open-circuit stable) or
    "scs"; nic_ratio = R1/R2 and nic_r2 (ohm) set the NIC's feedback divider; diodes: "keep" (near-ideal diodes)
    or "superdiode"; rails (V+, V-) override the part's supply; slew=False drops the slew-rate limiter;
    nic_margin: each NIC realizes (1 - nic_margin) of its negative conductance (robustness against resistor
    tolerances at the price of a realization error); a float for every NIC or a dict with row indices and/or
    the keys "ground" (NICs referenced to ground: the array's mirror/equality rows) and "source" (NICs referenced
    to a row source: inequality rows); a row index overrides its group, unlisted NICs get 0; or "auto": the
    NICs whose DC headroom (``nic_headroom``) is below ``nic_min_headroom`` are strengthened to reach it
    (``auto_margins``), the others realized exactly."""
    if realization not in ("ideal", "opamp"):
        raise InputError(f"realization {realization!r}: use 'ideal' or 'opamp'")
    if isinstance(nic_margin, str):
        if nic_margin != "auto":
            raise InputError(f"nic_margin {nic_margin!r}: use a number, a dict or 'auto'")
        # the headroom condition g > G_ext is that of the port at the inverting input
        nic_margin = auto_margins(netlist, nic_min_headroom) if realization == "opamp" and nic_port == "ocs" \
            else 0.0
    if isinstance(nic_margin, dict):
        bad = {k: v for k, v in nic_margin.items()
               if not ((isinstance(k, (int, np.integer)) or k in ("ground", "source")) and np.isfinite(v)
                       and abs(v) < 1)}
        if bad:
            raise InputError("nic_margin: need {row index | 'ground' | 'source': margin with |margin| < 1}, got "
                             f"{bad}")
    elif not (np.isfinite(nic_margin) and abs(nic_margin) < 1):
        raise InputError(f"nic_margin = {nic_margin}: must be a finite fraction with |margin| < 1")
    if diodes not in ("keep", "superdiode"):
        raise InputError(f"diodes {diodes!r}: use 'keep' or 'superdiode'")
    out = copy_netlist(netlist)
    if realization == "opamp":
        model = opamp_model(part)
        if rails is not None:
            model = model.replace(v_pos=float(rails[0]), v_neg=float(rails[1]))
        if not slew:
            model = model.replace(sr=None)
        base = copy_netlist(netlist)
        out = Netlist(title=f"{netlist.title} [opamp {model.part}, NIC {nic_port}]", components=[],
                      models=base.models, analyses=base.analyses, options=base.options, readout=base.readout,
                      meta=base.meta)
        mb = MacroBuilder(out, model)
        for c in base.components:
            if c.role == "negres" and c.kind == "G":
                a, b, ca, cb = c.nodes
                if (ca, cb) != (a, b) or c.value >= 0:
                    raise NetlistError(f"{c.name}: a negative resistor must be 'G a b a b -g' with g > 0")
                row = c.meta.get("row", len(out.components))
                if isinstance(nic_margin, dict):
                    mg = nic_margin.get(row, nic_margin.get("ground" if b == GROUND else "source", 0.0))
                else:
                    mg = nic_margin
                mb.nic(f"n{row}", a, b, -c.value * (1.0 - mg), port=nic_port, ratio=nic_ratio,
                       r2=nic_r2, c_comp=nic_comp, row=row)
            elif c.role == "diode" and c.kind == "D" and diodes == "superdiode":
                row = c.meta.get("row", len(out.components))
                mb.superdiode(f"sd{row}", c.nodes[0], c.nodes[1], gm_pass=superdiode_gm, row=row)
            else:
                out.add(c)
        out.meta["realization"] = {"type": "opamp", "part": model.part, "source": model.source,
                                   "nic_port": nic_port, "nic_ratio": nic_ratio, "nic_r2": nic_r2,
                                   "nic_comp": nic_comp,
                                   "nic_margin": dict(nic_margin) if isinstance(nic_margin, dict) else nic_margin,
                                   "diodes": diodes, "rails": [model.v_pos, model.v_neg],
                                   "slew_rate": model.sr, "gbw": model.gbw, "a0": model.a0}
    else:
        out.meta["realization"] = {"type": "ideal"}
    if parasitics is not None:
        out = add_parasitics(out, parasitics)
    return out


def nic_headroom(netlist: Netlist) -> dict:
    """DC stability headroom of each negative resistor of an array netlist if realized by an ``ocs`` NIC.

    A NIC with its port at the inverting input is stable at DC while its conductance g exceeds the conductance
    G_ext that the rest of the circuit presents at its port (sources zeroed, the other negative resistors ideal,
    diodes in their DC operating-point states): the op-amp's DC loop gain is A0*(R2/(R1+R2) - R_ext/(R_ext+Z)),
    negative exactly when g > G_ext. Returns {row: 1 - G_ext/g}: the fraction by which that NIC may come out
    weaker (resistor tolerances) before the array turns unstable; 1.0 for an open port (inactive row)."""
    import scipy.sparse.linalg as spla
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.transient import operating_point
    nl = copy_netlist(netlist)
    ckt = Circuit(nl)
    operating_point(ckt)
    try:
        lu = spla.splu(ckt.G.tocsc())
    except RuntimeError:
        raise NetlistError("nic_headroom: the DC matrix of the netlist is singular") from None
    idx = {n: i for i, n in enumerate(ckt.names[:ckt.n_nets])}
    out = {}
    for c in nl.components:
        if c.role != "negres" or c.kind != "G":
            continue
        a, b = c.nodes[0], c.nodes[1]
        e = np.zeros(ckt.N)
        if a != GROUND:
            e[idx[a]] = 1.0
        if b != GROUND:
            e[idx[b]] -= 1.0
        g = -c.value
        z = float(e @ lu.solve(e))          # driving-point resistance with this negative resistor in place
        # without it (Sherman-Morrison: G + g e e^T): R_ext = z / (1 + g z)
        den = 1.0 + g * z
        g_ext = den / z if z != 0 else np.inf
        out[c.meta.get("row", c.name)] = float(1.0 - g_ext / g)
    return out


def auto_margins(netlist: Netlist, min_headroom: float = 0.05) -> dict:
    """{row: margin} strengthening each NIC whose ``nic_headroom`` is below ``min_headroom`` just enough to reach
    it (negative margins: the NIC realizes more than its nominal conductance); rows with enough headroom are not
    listed (realized exactly)."""
    if not 0 <= min_headroom < 1:
        raise InputError(f"min_headroom = {min_headroom}: must be in [0, 1)")
    out = {}
    for row, h in nic_headroom(netlist).items():
        if h < min_headroom:
            # g' = g (1 - margin) with 1 - G_ext/g' = min_headroom  ->  1 - margin = (1 - h) / (1 - min_headroom)
            out[row] = 1.0 - (1.0 - h) / (1.0 - min_headroom)
    return out


@dataclass
class Aggressor:
    """PWM square wave (V, Hz, duty 0..1, edge time s) coupled through ``c_couple`` (F) into each victim net."""

    victims: list
    amplitude: float
    frequency: float
    c_couple: float
    duty: float = 0.5
    edge: float = 20e-9
    offset: float = 0.0

    def __post_init__(self):
        if not (self.frequency > 0 and 0 < self.duty < 1 and self.c_couple > 0 and self.edge > 0):
            raise InputError(f"aggressor: need frequency > 0, 0 < duty < 1, c_couple > 0, edge > 0 (got "
                             f"{self.frequency}, {self.duty}, {self.c_couple}, {self.edge})")
        if 2 * self.edge >= 1.0 / self.frequency:
            raise InputError(f"aggressor: edge {self.edge:g} s too long for {self.frequency:g} Hz")


@dataclass
class Parasitics:
    """Capacitances in F: per net class to ground, coupling pairs [(net_a, net_b, C)], adjacency lists
    [([net, net, ...], C)] coupling consecutive nets, and PWM aggressors."""

    c_variable: float = 0.0
    c_row: float = 0.0
    c_source: float = 0.0
    c_nic: float = 0.0
    coupling: list = field(default_factory=list)
    adjacency: list = field(default_factory=list)
    aggressors: list = field(default_factory=list)

    def __post_init__(self):
        for k in ("c_variable", "c_row", "c_source", "c_nic"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"parasitics.{k} = {v}: must be a finite capacitance >= 0 F")

    def to_json(self) -> dict:
        return {"c_variable": self.c_variable, "c_row": self.c_row, "c_source": self.c_source,
                "c_nic": self.c_nic, "coupling": [list(p) for p in self.coupling],
                "adjacency": [[list(a), c] for a, c in self.adjacency],
                "aggressors": [a.__dict__ for a in self.aggressors]}


def add_parasitics(netlist: Netlist, par: Parasitics) -> Netlist:
    """New netlist with the parasitic capacitors and aggressors of ``par`` (role "parasitic"/"aggressor")."""
    nl = copy_netlist(netlist)
    nets = set(nl.nodes())
    per = {"variable": par.c_variable, "row": par.c_row, "source": par.c_source, "nic": par.c_nic}
    k = 0
    for net in nl.nodes():
        c = per.get(net_class(nl, net), 0.0)
        if c > 0:
            nl.add(Component("C", f"CP{k}", (net, GROUND), c, role="parasitic", meta={"net": net}))
            k += 1
    pairs = [tuple(p) for p in par.coupling]
    for order, c in par.adjacency:
        pairs += [(a, b, c) for a, b in zip(order, order[1:])]
    for a, b, c in pairs:
        a, b = str(a).lower(), str(b).lower()
        for n in (a, b):
            if n != GROUND and n not in nets:
                raise NetlistError(f"coupling capacitor: net {n!r} is not in the netlist")
        if not c > 0:
            raise InputError(f"coupling capacitor {a}-{b}: C must be > 0, got {c}")
        nl.add(Component("C", f"CC{k}", (a, b), c, role="parasitic", meta={"pair": [a, b]}))
        k += 1
    for j, ag in enumerate(par.aggressors):
        net = f"agg{j}"
        per_ = 1.0 / ag.frequency
        pw = ag.duty * per_ - ag.edge
        nl.add(Component("V", f"VAGG{j}", (net, GROUND), ag.offset,
                         wave=("PULSE", ag.offset, ag.offset + ag.amplitude, 0.0, ag.edge, ag.edge, pw, per_),
                         role="aggressor", meta={"frequency": ag.frequency}))
        nl.meta.setdefault("net_class", {})[net] = "aggressor"
        for v in ag.victims:
            v = str(v).lower()
            if v not in nets:
                raise NetlistError(f"aggressor {j}: victim net {v!r} is not in the netlist")
            nl.add(Component("C", f"CA{j}_{k}", (net, v), ag.c_couple, role="aggressor", meta={"victim": v}))
            k += 1
    nl.meta["parasitics"] = par.to_json()
    return nl


def input_step(netlist: Netlist, new_values: dict, t_step: float = 0.0, t_rise: float = 1e-9) -> Netlist:
    """New netlist whose DC sources ``new_values`` {name: V} switch from their present value to the new one at
    ``t_step`` (s) with a linear ramp of ``t_rise`` (s) — a DAC update. The DC operating point (t = 0) uses the
    previous values."""
    if not (t_rise > 0 and t_step >= 0):
        raise InputError(f"input_step: need t_rise > 0 and t_step >= 0 (got {t_rise}, {t_step})")
    nl = copy_netlist(netlist)
    for name, v in new_values.items():
        if name not in nl:
            raise NetlistError(f"input_step: no source named {name!r}")
        c = nl[name]
        if c.kind not in ("V", "I"):
            raise NetlistError(f"input_step: {name} is a {c.kind}, not a source")
        if c.wave is not None:
            raise NetlistError(f"input_step: {name} already has a {c.wave[0]} waveform")
        v0 = c.value or 0.0
        pts = [(0.0, v0), (t_step + t_rise, float(v))] if t_step == 0 else \
            [(0.0, v0), (t_step, v0), (t_step + t_rise, float(v))]
        c.wave = ("PWL", pts)
    return nl


def qp_step(old: Netlist, new: Netlist, t_step: float = 0.0, t_rise: float = 1e-9) -> Netlist:
    """Input step between two syntheses of the same structure: every row source of ``old`` moves to its value in
    ``new`` (all other elements must agree)."""
    if len(old.components) != len(new.components):
        raise NetlistError("qp_step: the two netlists have different structures")
    vals = {}
    for a, b in zip(old.components, new.components):
        if (a.name, a.kind, a.nodes) != (b.name, b.kind, b.nodes):
            raise NetlistError(f"qp_step: element {a.name} differs between the netlists")
        if a.kind == "V" and a.role == "rowsrc":
            vals[a.name] = b.value
        elif a.value != b.value and not np.isclose(a.value, b.value, rtol=1e-12, atol=0):
            raise NetlistError(f"qp_step: {a.name} value differs ({a.value} vs {b.value}); only row sources may")
    return input_step(old, vals, t_step, t_rise)


#: Reference op-amp realization defaults used by the CLI for QP inputs (see docs/transient.md): OPA2365 NICs with
#: the port at the inverting input, R1/R2 = 0.1 (R2 = 10 kohm), a 1 nF compensation capacitor across R2, every NIC
#: with less than 5 % DC headroom strengthened to 5 % (``nic_margin="auto"``: for the MAV array only the row-15
#: NIC, by 4.6 %, which keeps 1 %-resistor variants stable), and the parasitic capacitances assumed for a compact
#: two-layer board (F). Pass ``nic_margin=REFERENCE["nic_margin"]`` (and ``nic_min_headroom``) to ``realize``.
REFERENCE = {"part": "OPA2365", "nic_port": "ocs", "nic_ratio": 0.1, "nic_r2": 10e3, "nic_comp": 1e-9,
             "nic_margin": "auto", "nic_min_headroom": 0.05,
             "c_variable": 5e-12, "c_row": 5e-12, "c_nic": 2e-12, "stop": 2e-3}
