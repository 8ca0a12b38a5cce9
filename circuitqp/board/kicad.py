"""KiCad PCB netlist (``.net``, KiCad 6-8 s-expression *export* format) for a QP circuit.

:func:`build_board` turns the netlist IR into a board: real parts with values (:func:`bom.choose_parts`), footprints,
pins on nets, stable reference designators; :func:`write_kicad` writes the netlist directly, in O(n log n) (the
same bytes as SKiDL's KiCad-8 generator, which it replaces; symbols and pin types still come from SKiDL's bundled
KiCad libraries); :func:`export` writes the ``.net`` file, the BOM CSV and returns the BOM summary.

Board topology (single +5 V supply; the IR's ground ``0`` is the buffered mid-rail ``VMID`` = 2.5 V)

* IR resistor -> chip resistor; ``meta["digipot"]`` resistor -> one MCP4251 rheostat channel (W and A to the first
  node, B to the second), two channels per IC on a shared SPI bus, one chip-select per IC.
* IR negative resistor ``G a b a b -g`` -> negative-impedance converter: OPA376 with R1 (output to the divider
  input) and R2 = 10 k (divider input to the reference terminal), 0.1 %, and the set resistor R_set from output to
  the port: the port sees ``-R_set * R2 / R1`` to the reference terminal. The port is the inverting input
  (``nic_port="ocs"``, open-circuit stable, as ``circuitqp.realize`` simulates it) or the non-inverting one
  (``"scs"``). R1/R2 = 0.1 by default (the output swings
  ``V_port + 0.1 (V_port - V_ref)`` instead of ``2 V_port - V_ref``), 1 for digipot set resistors. R_set is two
  series resistors (``RSET`` + ``RSET2``) or a digipot channel, see :func:`bom.choose_parts`. The reference terminal is
  the stiff one (a DAC output, VMID or a superdiode output), because R2 returns ``(Va - Vb)/R2`` into it.
* A diode in series with a NIC ending on a DAC node (synth's inequality row ``c -D- m -G- s``) is built as
  ``c -G- m -D- s`` (same series current, exactly equivalent for the ideal elements; ``Board.commuted``), so that:
* IR diode -> superdiode (OPA376 + 1N4148W inside its feedback loop) when one terminal is stiff (a DAC node or VMID): the
  op-amp follows the stiff terminal and only sources (anode stiff) or sinks (cathode stiff) current, an ideal diode
  without the ~0.6 V drop; otherwise a plain 1N4148W (with a warning).
* IR source ``V`` (grounded) -> one DAC7578 channel (8 per IC, I2C, ADDR0 strapped GND / VDD / open, three ICs per
  bus), DAC reference = +5 V so VMID (= +5 V / 2 through a 0.1 % divider and an OPA376 follower) is ratiometric.
* Readout nodes -> ADC connector pins (plus VMID and GND) for the MCU's ADC; power connector; MCU bus connector
  (I2C with 4.7 k pull-ups, LDAC/CLR with 10 k pull-ups, SPI + chip selects); 100 nF per IC, 10 uF bulk.

Stability: references are assigned per prefix in order of (category, natural order of a key derived from the IR
component name, e.g. ``Gneg_0/RSET``), and each footprint's tstamp is the uuid5 of that key (SKiDL's namespace,
so boards made from earlier files stay linked), so regenerating an unchanged design is byte-identical and
re-importing after a change updates the existing board. The header's ``date`` is empty, its ``source`` the title.
"""
from __future__ import annotations

import json
import re
import uuid
from dataclasses import dataclass, field

from circuitqp.errors import CertificateError, InputError, NetlistError
from circuitqp.names import safe_text
from circuitqp.board import bom, eseries
from circuitqp.board.bom import natural_key
from circuitqp.board.eseries import format_si
from circuitqp.board.footprints import (DAC_CHANNELS, DIGIPOT_RAB, MAX_CONNECTOR_PINS, PARTS, FootprintError, PartSpec,
                                          connector_spec, footprint_for, merged_footprints, skidl_module,
                                          symbol_pins, _symbol_template)
from circuitqp.netlist.ir import GROUND, Netlist, atomic_write_many

GND, P5V, VMID, VMID_DIV = "GND", "+5V", "VMID", "VMID_DIV"
CAT_ARRAY, CAT_NIC, CAT_DIODE, CAT_DIGIPOT, CAT_DAC, CAT_BOARD = range(6)
PREFIX = {"resistor": "R", "capacitor": "C", "capacitor_bulk": "C", "inductor": "L", "opamp": "U", "diode": "D",
          "digipot": "U", "dac": "U", "connector": "J"}


class SnappedCircuitError(CertificateError):
    """The circuit with the board's real (snapped) part values has no DC operating point: the board would not
    solve the QP (CLI exit code 4). ``.summary`` is the BOM summary computed so far."""

    def __init__(self, message, summary=None):
        super().__init__(message)
        self.summary = summary


class BoardWindowError(SnappedCircuitError):
    """The snapped board's DC operating point puts a node or a NIC op-amp output outside the analog window
    VMID +- VREF/2 (the supply rails): the real board would saturate (CLI exit code 4)."""


@dataclass
class BoardPart:
    """One footprint: ``pins`` maps pin number -> net name; ``key`` is the stable identity (tstamp seed)."""

    key: str
    spec: PartSpec
    category: int
    value: str
    footprint: str
    pins: dict
    tolerance: str = ""
    mpn: str = ""
    fields: dict = field(default_factory=dict)
    ref: str = ""

    @property
    def kind(self) -> str:
        return self.spec.kind


@dataclass
class Board:
    """A board: parts in reference order plus maps from the IR to it. ``placement[name]`` is the node tuple the
    component occupies on the board (its IR nodes, except for commuted diode/NIC pairs: ``commuted[diode] = nic``,
    the series pair c-D-m-G-s built as c-G-m-D-s); ``ir_map[name][i]`` lists the ``(ref, pin)`` pairs on node
    ``placement[name][i]``. ``dac_channels[V] = (ref, letter)``, ``digipot_channels[channel] = (ref, "P0"|"P1",
    R_AB, code)`` (channel = IR resistor name or ``"<G>/RSET"``), ``adc_channels[node] = (ref, pin)``,
    ``nic_ports[G] = (port node, reference node)``."""

    title: str
    series: str
    vref: float
    parts: list
    realizations: dict
    ir_map: dict
    dac_channels: dict
    digipot_channels: dict
    adc_channels: dict
    nic_ports: dict
    warnings: list
    placement: dict = field(default_factory=dict)
    commuted: dict = field(default_factory=dict)

    def nets(self) -> dict:
        """``net -> sorted [(ref, pin), ...]``."""
        out = {}
        for p in self.parts:
            for pin, net in p.pins.items():
                out.setdefault(net, []).append((p.ref, pin))
        return {k: sorted(v, key=lambda rp: (natural_key(rp[0]), natural_key(rp[1]))) for k, v in
                sorted(out.items())}

    def part(self, ref: str) -> BoardPart:
        for p in self.parts:
            if p.ref == ref:
                return p
        raise KeyError(ref)


def kicad_net(ir_net: str) -> str:
    """Board net name of IR net ``ir_net`` (the IR ground ``0`` is ``VMID``; other IR nets keep their names)."""
    return VMID if ir_net == GROUND else ir_net


def _pct(t) -> str:
    return "" if t is None else f"{t * 100:g}%"


class _Builder:
    def __init__(self, nl: Netlist, fps: dict, real: dict):
        self.nl, self.fps, self.real = nl, fps, real
        self.parts = {}
        self.ir_map, self.dac, self.dpot, self.adc, self.nic_ports = {}, {}, {}, {}, {}
        self.warnings = []

    def add(self, key, cls, category, value, pins, tolerance="", fields=None, comp=None, spec=None, mpn=None):
        spec = spec or PARTS[cls]
        n = len(spec.pins) if cls == "connector" else None
        fp = footprint_for(cls, self.fps, comp, n=n)
        symbol_pins(spec)
        bad = set(pins) - set(spec.pins)
        if bad:
            raise NetlistError(f"internal: part {key} has no pin function(s) {sorted(bad)}")
        if key in self.parts:
            raise NetlistError(f"internal: duplicate board part key {key!r}")
        part = BoardPart(key, spec, category, value, fp, {spec.pins[f][0]: net for f, net in pins.items()},
                         tolerance, spec.mpn if mpn is None else mpn, dict(fields or {}))
        self.parts[key] = part
        return part

    def decouple(self, key, category):
        self.add(key, "capacitor", category, "100n", {"1": P5V, "2": GND}, "10%")

    def ir(self, name, idx, key, fn, cls):
        self.ir_map.setdefault(name, {}).setdefault(idx, []).append((key, PARTS[cls].pins[fn][0]))


def _stiff_nodes(nl: Netlist) -> set:
    out = {GROUND}
    for c in nl.by_kind("V"):
        out.update(n for n in c.nodes if n != GROUND)
    return out


def build_board(nl: Netlist, series: str = "E96", footprints: dict | None = None, vref: float = bom.DEFAULT_VREF,
                nic_port: str = "ocs", **realize_kw) -> Board:
    """Board for netlist ``nl``: parts with values snapped to ``series``, footprints (defaults of
    :data:`footprints.DEFAULT_FOOTPRINTS` updated by ``footprints``), nets and references. ``realize_kw`` go to
    :func:`bom.choose_parts`. ``nic_port``: ``"ocs"`` (port on the op-amp's inverting input, the open-circuit-stable
    NIC that ``circuitqp.realize`` simulates by default) or ``"scs"`` (non-inverting input, short-circuit stable).
    Raises NetlistError (malformed IR), UnknownSeriesError, SnapError, FootprintError/MissingFootprintError."""
    if nic_port not in ("ocs", "scs"):
        raise InputError(f"nic_port={nic_port!r}: use 'ocs' (inverting input) or 'scs' (non-inverting input)")
    nl.check()
    fps = merged_footprints(footprints)
    names, roles = {c.name for c in nl.components}, {c.role for c in nl.components if c.role}
    for k in footprints or {}:
        kind, _, what = str(k).partition(":")
        if (kind == "name" and what not in names) or (kind == "role" and what not in roles):
            raise FootprintError(f"footprints[{k!r}]: the netlist has no component "
                                 f"{'named' if kind == 'name' else 'with role'} {what!r}")
    if nl.readout is not None:
        have = set(nl.nets())
        missing = [n for n in nl.readout.nodes if n != GROUND and n not in have]
        if missing:
            raise NetlistError(f"readout node(s) {', '.join(repr(n) for n in missing[:5])} are not nets of the "
                               f"netlist {safe_text(nl.title, 60)!r} (a readout map of another circuit, or node "
                               "names the deck reader renamed)")
    real = bom.choose_parts(nl, series, vref=vref, **realize_kw)
    b_series = eseries.normalize(series)
    b = _Builder(nl, fps, real)
    stiff = _stiff_nodes(nl)
    net = kicad_net

    # -- a diode in series with a negative resistor that ends on a stiff node (synth's inequality row
    #    c -D- m -G- s) is commuted to c -G- m -D- s: same series current, and the diode becomes a superdiode
    #    referenced to the stiff node s while the NIC takes the superdiode output as its reference.
    touch = {}
    for c in nl.components:
        for n in set(c.nodes):
            touch.setdefault(n, []).append(c)
    place = {c.name: c.nodes for c in nl.components}
    commuted = {}
    for d in nl.by_kind("D"):
        if d.nodes[0] in stiff or d.nodes[1] in stiff or d.nodes[0] == d.nodes[1]:
            continue
        for m in d.nodes:
            others = [c for c in touch[m] if c is not d]
            if len(others) != 1 or real[others[0].name].part != "nic" or m == GROUND:
                continue
            g = others[0]
            s_node = g.nodes[1] if g.nodes[0] == m else g.nodes[0]
            far = d.nodes[1] if d.nodes[0] == m else d.nodes[0]
            if s_node in stiff and far not in stiff and far != s_node:
                place[d.name] = tuple(m if x == far else s_node for x in d.nodes)
                place[g.name] = (far, m, far, m)
                commuted[d.name] = g.name
                break

    # -- superdiode plan; their driven terminals are stiff too (needed before the NIC port choice)
    diode_plan = {}
    for c in nl.by_kind("D"):
        p, n = place[c.name]
        if p in stiff:
            diode_plan[c.name] = "anode"
        elif n in stiff:
            diode_plan[c.name] = "cathode"
        else:
            diode_plan[c.name] = "discrete"
    driven = set()
    for c in nl.by_kind("D"):
        p, n = place[c.name]
        if diode_plan[c.name] == "anode":
            driven.add(n)
        elif diode_plan[c.name] == "cathode":
            driven.add(p)
    stiff_all = stiff | driven

    dp_chans = []
    for c in nl.components:
        r = real[c.name]
        if r.part == "digipot":
            dp_chans.append({"name": c.name, "ir": c.name, "n0": net(c.nodes[0]), "n1": net(c.nodes[1]),
                             "idx": (0, 1), "rab": r.extra["rab"], "code": r.extra["code"], "value": r.value,
                             "comp": c})
            continue
        fields = {"IR": c.name, "Role": c.role or "-"}
        if r.value is not None:
            fields["IR_values"] = repr(r.value)
        if r.part == "resistor" or r.part in ("capacitor", "inductor"):
            cls = r.part
            key = c.name
            b.add(key, cls, CAT_ARRAY, r.display, {"1": net(c.nodes[0]), "2": net(c.nodes[1])},
                  _pct(r.tolerance), fields, comp=c)
            b.ir(c.name, 0, key, "1", cls)
            b.ir(c.name, 1, key, "2", cls)
        elif r.part == "nic":
            a, bb = place[c.name][0], place[c.name][1]
            port_i, ref_i = (1, 0) if (a in stiff_all and bb not in stiff_all) else (0, 1)
            port, refn = (a, bb)[port_i], (a, bb)[ref_i]
            b.nic_ports[c.name] = (port, refn)
            out_n, inv_n = f"{c.name.upper()}_OUT", f"{c.name.upper()}_DIV"
            port_in, div_in = ("in-", "in+") if nic_port == "ocs" else ("in+", "in-")
            u = f"{c.name}/U"
            b.add(u, "opamp", CAT_NIC, "OPA376", {port_in: net(port), div_in: inv_n, "out": out_n, "v+": P5V,
                                                  "v-": GND},
                  fields={**fields, "Function": f"NIC: -{format_si(r.extra['rset'] / r.extra['ratio'])} ohm "
                                               f"between {port} and {refn}"}, comp=c)
            if r.extra.get("digipot"):
                dp_chans.append({"name": f"{c.name}/RSET", "ir": c.name, "n0": out_n, "n1": net(port),
                                 "idx": (None, port_i), "rab": r.extra["rab"], "code": r.extra["code"],
                                 "value": r.extra["rset"], "comp": c})
            elif len(r.extra["parts"]) == 1:
                b.add(f"{c.name}/RSET", "resistor", CAT_NIC, format_si(r.extra["parts"][0]),
                      {"1": out_n, "2": net(port)}, _pct(r.tolerance),
                      {"Function": f"NIC set resistor of {c.name}"}, comp=c)
                b.ir(c.name, port_i, f"{c.name}/RSET", "2", "resistor")
            else:
                mid = f"{c.name.upper()}_SET"
                ra, rb = r.extra["parts"]
                b.add(f"{c.name}/RSET", "resistor", CAT_NIC, format_si(ra), {"1": out_n, "2": mid},
                      _pct(r.tolerance), {"Function": f"NIC set resistor of {c.name} (coarse)"}, comp=c)
                b.add(f"{c.name}/RSET2", "resistor", CAT_NIC, format_si(rb), {"1": mid, "2": net(port)},
                      _pct(r.tolerance), {"Function": f"NIC set resistor of {c.name} (fine, in series)"},
                      comp=c)
                b.ir(c.name, port_i, f"{c.name}/RSET2", "2", "resistor")
            k = r.extra["ratio"]
            b.add(f"{c.name}/RF1", "resistor", CAT_NIC, format_si(k * bom.FEEDBACK_R2), {"1": out_n, "2": inv_n},
                  _pct(bom.FEEDBACK_TOLERANCE), {"Function": f"NIC feedback R1 of {c.name} (R1/R2 = {k:g})"},
                  comp=c)
            b.add(f"{c.name}/RF2", "resistor", CAT_NIC, format_si(bom.FEEDBACK_R2), {"1": inv_n, "2": net(refn)},
                  _pct(bom.FEEDBACK_TOLERANCE), {"Function": f"NIC feedback R2 of {c.name} (R1/R2 = {k:g})"},
                  comp=c)
            b.decouple(f"{c.name}/C", CAT_NIC)
            b.ir(c.name, port_i, u, port_in, "opamp")
            b.ir(c.name, ref_i, f"{c.name}/RF2", "2", "resistor")
        elif r.part == "diode":
            p, n = place[c.name]
            plan = diode_plan[c.name]
            d = f"{c.name}/D"
            if plan == "discrete":
                b.add(d, "diode", CAT_DIODE, "1N4148W", {"A": net(p), "K": net(n)}, fields=fields, comp=c)
                b.ir(c.name, 0, d, "A", "diode")
                b.ir(c.name, 1, d, "K", "diode")
                b.warnings.append(f"diode {c.name}: neither terminal is stiff, realized as a discrete 1N4148W "
                                  "(forward drop ~0.6 V is not compensated)")
                continue
            out_n = f"{c.name.upper()}_OUT"
            u = f"{c.name}/U"
            src, row = (p, n) if plan == "anode" else (n, p)
            src_i, row_i = (0, 1) if plan == "anode" else (1, 0)
            b.add(u, "opamp", CAT_DIODE, "OPA376", {"in+": net(src), "in-": net(row), "out": out_n, "v+": P5V,
                                                    "v-": GND},
                  fields={**fields, "Function": f"superdiode {p} -> {n} ({'sources' if plan == 'anode' else 'sinks'}"
                                               f" current at {row})"}, comp=c)
            dpins = {"A": out_n, "K": net(n)} if plan == "anode" else {"A": net(p), "K": out_n}
            b.add(d, "diode", CAT_DIODE, "1N4148W", dpins, fields={"Function": f"superdiode diode of {c.name}"},
                  comp=c)
            b.decouple(f"{c.name}/C", CAT_DIODE)
            b.ir(c.name, src_i, u, "in+", "opamp")
            b.ir(c.name, row_i, u, "in-", "opamp")
            b.ir(c.name, row_i, d, "K" if plan == "anode" else "A", "diode")

    # -- digipots (star resistors of state-dependent rows and their NIC set resistors): grouped by R_AB, two
    #    channels per MCP4251, one chip select each
    groups = {}
    for ch in dp_chans:
        groups.setdefault(ch["rab"], []).append(ch)
    k = 0
    for rab in sorted(groups):
        chans = groups[rab]
        for i in range(0, len(chans), 2):
            pair = chans[i:i + 2]
            key = f"DPOT/{pair[0]['name']}"
            pins = {"cs": f"DPOT_CS{k}", "sck": "SPI_SCK", "sdi": "SPI_MOSI", "vdd": P5V, "vss": GND, "wp": P5V,
                    "shdn": P5V}
            codes = []
            for j, chan in enumerate(pair):
                pins[f"p{j}w"] = pins[f"p{j}a"] = chan["n0"]
                pins[f"p{j}b"] = chan["n1"]
                i0, i1 = chan["idx"]
                if i0 is not None:
                    b.ir(chan["ir"], i0, key, f"p{j}w", "digipot")
                    b.ir(chan["ir"], i0, key, f"p{j}a", "digipot")
                b.ir(chan["ir"], i1, key, f"p{j}b", "digipot")
                b.dpot[chan["name"]] = (key, f"P{j}", rab, chan["code"])
                codes.append(f"P{j}={chan['code']}")
            for j in range(len(pair), 2):   # an unused rheostat channel: its terminals tied to VMID, not floating
                pins[f"p{j}w"] = pins[f"p{j}a"] = pins[f"p{j}b"] = VMID
            code = DIGIPOT_RAB[rab]
            irs = [chan["ir"] for chan in pair if chan["name"] == chan["ir"]]
            fields = {"Channels": ",".join(f"P{j}={chan['name']}" for j, chan in enumerate(pair)),
                      "Codes": ",".join(codes), "Function": f"rheostats, R_AB {format_si(rab)}, CS net DPOT_CS{k}"}
            if irs:
                fields = {"IR": ",".join(irs),
                          "IR_values": ",".join(repr(chan["value"]) for chan in pair if chan["name"] == chan["ir"]),
                          **fields}
            b.add(key, "digipot", CAT_DIGIPOT, f"MCP4251-{code}", pins, _pct(bom.DIGIPOT_TOLERANCE), fields,
                  comp=pair[0]["comp"], mpn=PARTS["digipot"].mpn.format(rab=code))
            b.decouple(f"{key}/C", CAT_DIGIPOT)
            k += 1
    n_dpot_ics = k

    # -- DACs: sources in natural name order, 8 channels per DAC7578, 3 DACs per I2C bus
    srcs = sorted((c for c in nl.components if real[c.name].part == "dac"), key=lambda c: natural_key(c.name))
    n_dacs = (len(srcs) + len(DAC_CHANNELS) - 1) // len(DAC_CHANNELS)
    for k in range(n_dacs):
        chunk = srcs[k * 8:(k + 1) * 8]
        key = f"DAC/{chunk[0].name}"
        bus = k // 3
        pins = {"avdd": P5V, "vref": P5V, "gnd": GND, "sda": f"SDA{bus}", "scl": f"SCL{bus}", "ldac": "DAC_LDAC",
                "clr": "DAC_CLR"}
        strap = ("GND", "VDD", "open")[k % 3]
        if strap == "GND":
            pins["addr0"] = GND
        elif strap == "VDD":
            pins["addr0"] = P5V
        chans = []
        for ch, c in zip(DAC_CHANNELS, chunk):
            drive_i = 0 if c.nodes[1] == GROUND else 1
            pins[ch] = net(c.nodes[drive_i])
            b.ir(c.name, drive_i, key, ch, "dac")
            b.dac[c.name] = (key, ch)
            chans.append(f"{ch}={c.name}:{real[c.name].extra['code']}")
        b.add(key, "dac", CAT_DAC, "DAC7578", pins,
              fields={"IR": ",".join(c.name for c in chunk),
                      "IR_values": ",".join(repr(real[c.name].value) for c in chunk),
                      "Channels": ",".join(chans), "Function": f"I2C bus {bus}, ADDR0 {strap}"}, comp=chunk[0])
        b.decouple(f"{key}/C", CAT_DAC)

    # -- board infrastructure
    B = "~BOARD"  # sorts after IR-derived keys within the board category
    b.add(f"{B}/VMID/RTOP", "resistor", CAT_BOARD, "10k", {"1": P5V, "2": VMID_DIV}, "0.1%",
          {"Function": "VMID divider"})
    b.add(f"{B}/VMID/RBOT", "resistor", CAT_BOARD, "10k", {"1": VMID_DIV, "2": GND}, "0.1%",
          {"Function": "VMID divider"})
    b.add(f"{B}/VMID/CF", "capacitor", CAT_BOARD, "100n", {"1": VMID_DIV, "2": GND}, "10%",
          {"Function": "VMID divider filter"})
    b.add(f"{B}/VMID/U", "opamp", CAT_BOARD, "OPA376", {"in+": VMID_DIV, "in-": VMID, "out": VMID, "v+": P5V,
                                                       "v-": GND}, fields={"Function": "VMID buffer (circuit ground)"})
    b.decouple(f"{B}/VMID/C", CAT_BOARD)
    b.add(f"{B}/PWR/CBULK", "capacitor_bulk", CAT_BOARD, "10u", {"1": P5V, "2": GND}, "10%")
    pwr = connector_spec(2)
    b.add(f"{B}/PWR/J", "connector", CAT_BOARD, "PWR +5V", {"1": P5V, "2": GND}, spec=pwr,
          fields={"Function": "power in: 1 = +5V, 2 = GND"})

    signals = []
    n_bus = (n_dacs + 2) // 3
    # pull-ups: values of the board's own series (4.7k in E24/E192, 4.75k in E96), 1 % parts
    pull_i2c = format_si(eseries.snap(4.7e3, b_series, 1.0))
    pull_ctl = format_si(eseries.snap(10e3, b_series, 1.0))
    for bus in range(n_bus):
        for sig in (f"SCL{bus}", f"SDA{bus}"):
            signals.append(sig)
            b.add(f"{B}/PU/{sig}", "resistor", CAT_BOARD, pull_i2c, {"1": sig, "2": P5V}, "1%",
                  {"Function": f"I2C pull-up {sig}"})
    if n_dacs:
        for sig in ("DAC_LDAC", "DAC_CLR"):
            signals.append(sig)
            b.add(f"{B}/PU/{sig}", "resistor", CAT_BOARD, pull_ctl, {"1": sig, "2": P5V}, "1%",
                  {"Function": f"pull-up {sig} (active low)"})
    if n_dpot_ics:
        signals += ["SPI_SCK", "SPI_MOSI"] + [f"DPOT_CS{k}" for k in range(n_dpot_ics)]
    _connectors(b, f"{B}/BUS", signals, [GND], "MCU bus")

    if nl.readout is None:
        b.warnings.append("netlist has no readout: no ADC connector")
    else:
        nodes = []
        for n in nl.readout.nodes:
            if n != GROUND and n not in nodes:
                nodes.append(n)
        placed = _connectors(b, f"{B}/ADC", [net(n) for n in nodes], [VMID, GND], "ADC")
        for n in nodes:
            b.adc[n] = placed[net(n)]

    # -- references: per prefix, ordered by (category, natural key)
    parts = list(b.parts.values())
    counters = {}
    for p in sorted(parts, key=lambda p: (PREFIX[p.spec.cls], p.category, natural_key(p.key))):
        pre = PREFIX[p.spec.cls]
        counters[pre] = counters.get(pre, 0) + 1
        p.ref = f"{pre}{counters[pre]}"
    parts.sort(key=lambda p: (PREFIX[p.spec.cls], int(p.ref[len(PREFIX[p.spec.cls]):])))
    ref = {p.key: p.ref for p in parts}

    def fix(m):
        return {name: {i: [(ref[k], pin) for k, pin in lst] for i, lst in d.items()} for name, d in m.items()}

    board = Board(safe_text(nl.title, 200, fallback="circuitqp"), eseries.normalize(series), vref,
                  parts, real, fix(b.ir_map), {k: (ref[v[0]], v[1]) for k, v in b.dac.items()},
                  {k: (ref[v[0]], *v[1:]) for k, v in b.dpot.items()},
                  {k: (ref[v[0]], v[1]) for k, v in b.adc.items()}, b.nic_ports, b.warnings, place, commuted)
    single = [n for n, pins in board.nets().items() if len(pins) < 2]
    if single:
        raise NetlistError(f"board net(s) with a single pin: {', '.join(single[:10])}")
    return board


def _connectors(b: _Builder, key: str, signals: list, common: list, what: str) -> dict:
    """Place ``signals`` on 1 x n headers (each also carrying the ``common`` nets); ``net -> (key, pin)``."""
    per = MAX_CONNECTOR_PINS - len(common)
    placed = {}
    chunks = [signals[i:i + per] for i in range(0, len(signals), per)] or []
    for j, chunk in enumerate(chunks):
        nets = chunk + common
        spec = connector_spec(len(nets))
        k = f"{key}/J{j}"
        b.add(k, "connector", CAT_BOARD, f"{what} {j}" if len(chunks) > 1 else what,
              {str(i + 1): n for i, n in enumerate(nets)}, spec=spec,
              fields={"Function": f"{what}: " + ", ".join(f"{i + 1}={n}" for i, n in enumerate(nets))})
        for i, n in enumerate(chunk):
            placed[n] = (k, str(i + 1))
    return placed


@dataclass(frozen=True)
class _LibName:
    filename: str


_DATE_RE = re.compile(r'\(date "(?:[^"\\]|\\.)*"\)')
_SOURCE_RE = re.compile(r'\(source "(?:[^"\\]|\\.)*"\)')
#: SKiDL's uuid5 namespace for footprint tstamps (uuid5(NS, "." + key)); kept so that boards imported from files
#: written by earlier versions stay linked by UUID.
_TSTAMP_NS = uuid.UUID("7026fcc6-e1a0-409e-aaf4-6a17ea82654f")
_ESCAPES = str.maketrans({"\\": "\\\\", '"': '\\"', "\n": "\\n", "\r": "\\r"})
_SYMBOLS = {}


def kicad_quote(s) -> str:
    """``s`` as a KiCad s-expression string: double quotes, with ``\\``, ``"``, LF and CR escaped as KiCad's own
    writer escapes them (its reader undoes exactly these)."""
    return '"' + str(s).translate(_ESCAPES) + '"'


def _symbol_info(lib: str, symbol: str) -> tuple:
    """``(symbol name, datasheet, {pin number: KiCad pin type})`` of a bundled KiCad symbol (cached)."""
    key = (lib, symbol)
    if key not in _SYMBOLS:
        tmpl = _symbol_template(lib, symbol)
        types = {}
        for pin in tmpl.pins:
            num, _, ptype = pin.get_pin_info()
            types[str(num)] = ptype
        _SYMBOLS[key] = (tmpl.name, str(getattr(tmpl, "datasheet", "") or ""), types)
    return _SYMBOLS[key]


def _sexp(node, depth: int, out: list) -> None:
    """Append ``node`` = ``(head, item, ...)`` (items: str -> quoted, int -> bare, tuple -> sub-expression on
    its own line, indented 2 spaces per level) to ``out``. Linear in the size of the tree."""
    out.append("(" + node[0])
    pad = None
    for it in node[1:]:
        if isinstance(it, tuple):
            if pad is None:
                pad = "\n" + "  " * (depth + 1)
            out.append(pad)
            _sexp(it, depth + 1, out)
        elif isinstance(it, int):
            out.append(f" {it}")
        else:
            out.append(" " + kicad_quote(it))
    out.append(")")


def write_kicad(board: Board) -> str:
    """KiCad ``.net`` text (s-expression *export* netlist, read by KiCad 6-8's Import Netlist) for ``board``,
    written directly (linear in the board size apart from the sorts): components sorted by reference, nets by
    name (codes from 1), nodes by ``ref/pin``, pin types from KiCad's symbols; header date empty and source
    ``circuitqp: <title>``, so regeneration is byte-identical. Same bytes as the SKiDL KiCad-8 writer it
    replaces (``tests/board/test_kicad_writer.py``)."""
    source = f"circuitqp: {safe_text(board.title, 200, fallback='circuitqp')}"
    tool = f"SKiDL ({getattr(skidl_module(), '__version__', '')})"   # the tool field as before (informational)
    comments = tuple(("comment", ("number", str(i)), ("value", "")) for i in range(1, 10))
    sheet = ("sheet", ("number", 1), ("name", "/"), ("tstamps", "/"),
             ("title_block", ("title",), ("company",), ("rev",), ("date",), ("source", source), *comments))
    comps, nets = [], {}
    refs = set()
    for p in sorted(board.parts, key=lambda p: str(p.ref)):
        if p.ref in refs:
            raise NetlistError(f"internal: duplicate reference {p.ref}")
        refs.add(p.ref)
        name, datasheet, ptypes = _symbol_info(p.spec.lib, p.spec.symbol)
        desc, fp = p.spec.description, p.footprint
        fields = [(k, str(v)) for k, v in {"Tolerance": p.tolerance, "MPN": p.mpn, "Kind": p.kind,
                                          **p.fields}.items() if v]
        fields += [("Description", desc), ("Footprint", fp), ("Datasheet", datasheet), ("SKiDL Tag", p.key)]
        comps.append(("comp", ("ref", p.ref), ("value", str(p.value)), ("description", desc), ("footprint", fp),
                      ("fields", *(("field", ("name", k), v) if v else ("field", ("name", k)) for k, v in fields)),
                      ("libsource", ("lib", p.spec.lib), ("part", name)),
                      ("sheetpath", ("names", "/"), ("tstamps", "/")),
                      ("tstamps", str(uuid.uuid5(_TSTAMP_NS, "." + p.key)))))
        for num, n in p.pins.items():
            if num not in ptypes:
                raise NetlistError(f"internal: {p.spec.lib}:{p.spec.symbol} has no pin {num} ({p.ref})")
            nets.setdefault(n, []).append((f"{p.ref}/{num}/", p.ref, num, ptypes[num]))
    net_nodes = []
    for code, n in enumerate(sorted(nets), 1):
        nodes = sorted(nets[n])
        net_nodes.append(("net", ("code", code), ("name", n), ("class", "Default"),
                          *(("node", ("ref", r), ("pin", num), ("pintype", t)) for _, r, num, t in nodes)))
    tree = ("export", ("version", "D"),
            ("design", ("source", source), ("date", ""), ("tool", tool), sheet),
            ("components", *comps), ("nets", *net_nodes))
    out = []
    _sexp(tree, 0, out)
    out[0] = "(export "       # KiCad's PCB editor expects a space after the opening keyword (as SKiDL writes it)
    return "".join(out)


def _write_kicad_skidl(board: Board) -> str:
    """The former SKiDL KiCad-8 writer (quadratic in the board size), kept as the reference of the law test
    ``tests/board/test_kicad_writer.py``; not used by circuitqp."""
    sk = skidl_module()
    from skidl import KICAD8, Circuit, Net
    circ = Circuit()
    circ.no_files = True
    nets = {}
    for p in board.parts:
        tmpl = _symbol_template(p.spec.lib, p.spec.symbol)
        part = tmpl(circuit=circ, ref=p.ref, tag=p.key, value=p.value, footprint=p.footprint)
        if part.ref != p.ref:
            raise NetlistError(f"internal: SKiDL renamed {p.ref} to {part.ref}")
        part.lib = _LibName(p.spec.lib)   # (libsource (lib "Device") (part "R")) as KiCad writes it
        part.description = p.spec.description
        fields = {"Tolerance": p.tolerance, "MPN": p.mpn, "Kind": p.kind, **p.fields}
        for k, v in fields.items():
            if v:
                part.fields[k] = str(v)
        pins = {str(pin.num): pin for pin in part.pins}
        for num, n in p.pins.items():
            if n not in nets:
                nets[n] = Net(n, circuit=circ)
            nets[n] += pins[num]
    text = str(circ.generate_netlist(tool=KICAD8, do_backup=False, track_src=False, track_abs_path=False))
    del sk
    source = json.dumps(f"circuitqp: {safe_text(board.title, 200, fallback='circuitqp')}", ensure_ascii=True)
    text = _DATE_RE.sub('(date "")', text, count=1)
    text = _SOURCE_RE.sub(lambda m: f"(source {source})", text)
    return text


def export(nl: Netlist, net_path: str, series: str = "E96", bom_path: str | None = None,
           summary_path: str | None = None, footprints: dict | None = None, solve: bool = True,
           design=None, **kw) -> dict:
    """Write the KiCad netlist ``net_path`` (and the BOM CSV ``bom_path``, the summary JSON ``summary_path``)
    atomically; return the BOM summary (:func:`bom.summary`; ``solve`` adds the snapped-circuit QP error,
    certified against ``design.qp`` when ``design`` is given).

    Nothing is written when the answer cannot be trusted (``solve``): the ideal circuit's answer failing its KKT
    certificate (``CertificateError``, exit code 4: the array itself does not solve the QP), or the snapped
    circuit having no DC operating point (``SnappedCircuitError``, exit code 4: the board would not work; use a
    finer series), or its operating point leaving the analog window at a variable node or a conducting row
    (``BoardWindowError``, exit code 4: the op-amps would saturate; see :func:`bom.summary`, ``window``)."""
    board = build_board(nl, series=series, footprints=footprints, **kw)
    summ = bom.summary(nl, board, solve=solve, design=design)
    cert = summ.pop("_certificate", None)
    if cert is not None:
        cert.raise_if_failed()
    if solve and summ.get("qp_error", {}).get("status") == "failed":
        raise SnappedCircuitError(f"the board's snapped {board.series} values leave the circuit without a DC "
                                  f"operating point ({summ['qp_error']['error']}); use a finer --series (or "
                                  "--nic pair, when --nic single)", summ)
    win = summ.get("window") if solve else None
    if win is not None and not win["ok"]:
        what = []
        if win["nodes_outside"]:
            n, v = win["worst_node"]
            what.append(f"{win['nodes_outside']} node(s) (worst {n} = {v:.4g} V)")
        if win["nic_outputs_outside"]:
            g = max(win["nic_outputs_outside"], key=lambda k: abs(win["nic_outputs_outside"][k]))
            what.append(f"{len(win['nic_outputs_outside'])} NIC op-amp output(s) (worst {g} = "
                        f"{win['nic_outputs_outside'][g]:.4g} V)")
        raise BoardWindowError(f"the snapped board's operating point leaves the +-{win['volts']:g} V analog window "
                               f"around VMID at {' and '.join(what)}: the op-amps would saturate, so the board does "
                               f"not give the computed QP error (max_rel {summ['qp_error'].get('max_rel', 0):.3g}); "
                               "rescale the design (--rail, --r-min/--r-max), use a finer --series, or pass "
                               "--no-solve to write the files unchecked", summ)
    files = {net_path: write_kicad(board)}
    if bom_path:
        files[bom_path] = bom.bom_csv(board)
    if summary_path:
        files[summary_path] = json.dumps(summ, indent=1, sort_keys=True) + "\n"
    atomic_write_many(files)
    return summ
