"""SPICE text writer for the netlist IR (ngspice-39 compatible, standard elements only).

* Negative resistors are self-controlled VCCS cards ``Gname a b a b -g`` (ngspice accepts them without a warning;
  a plain ``R`` with a negative value also simulates but is not portable to every SPICE).
* ``nl.meta["nodeset"]`` (node -> V) is written as ``.nodeset`` cards: the initial Newton guess (synthesize puts
  it on the diode nodes only; see synth._nodeset for why never on an equality row's centre), omitted in transient
  decks whose sources follow waveforms. ``nl.meta["diode_trim"]`` ({V card: dV}) is added to those sources' DC
  values: each conducting row's diode drop at the design current (docs/netlists.md, "Accuracy").
* Initial conditions: ``Component.meta["ic"]`` on C (V) and L (A) is written as ``IC=`` (SPICE uses it with
  ``.tran ... uic``), ``nl.meta["ic"]`` (node -> V) as ``.ic V(node)=v`` cards, eight per card.
* Near-ideal diodes are ``D`` elements on a ``.model NAME D(IS=.. N=..)`` with a small emission coefficient N,
  so the forward drop ~ N*Vt*ln(I/IS) is tens of microvolts to a fraction of a millivolt (see docs/netlists.md).
"""
from __future__ import annotations

import dataclasses
import re

from circuitqp.names import safe_name, safe_text
from circuitqp.netlist.ir import Component, Netlist

_IDENT = re.compile(r"^[A-Za-z0-9_]+$")


def _ident(s) -> str:
    """``s`` when it is already a plain identifier, else :func:`circuitqp.names.safe_name` of it (model names)."""
    s = str(s)
    return s if _IDENT.match(s) else safe_name(s)


def fmt(x: float) -> str:
    """Number with full double precision, SPICE-readable."""
    return repr(float(x)).replace("inf", "1e300")


def _option_value(v) -> str:
    """An ``.options`` value: integers (iteration limits such as itl1) as integers, other numbers as :func:`fmt`."""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) < 1e15):
        return str(int(v))
    return fmt(v) if isinstance(v, float) else str(v)


def _wave(w: tuple) -> str:
    kind = w[0].upper()
    if kind == "PWL":
        pts = " ".join(f"{fmt(t)} {fmt(v)}" for t, v in w[1])
        return f"PWL({pts})"
    if kind in ("PULSE", "SIN", "EXP", "SFFM", "AM"):
        return f"{kind}(" + " ".join(fmt(v) for v in w[1:]) + ")"
    raise ValueError(f"unknown waveform {w[0]!r}")


def _value_card(c: Component, nodes: str) -> str:
    if c.spec.ic and (c.meta or {}).get("ic") is not None:   # initial V (C) / A (L), used with uic
        return f"{c.name} {nodes} {fmt(c.value)} IC={fmt(c.meta['ic'])}"
    return f"{c.name} {nodes} {fmt(c.value)}"


def _source_card(c: Component, nodes: str) -> str:
    card = f"{c.name} {nodes} DC {fmt(c.value or 0.0)}"
    return card if c.wave is None else card + " " + _wave(c.wave)


def _model_card(c: Component, nodes: str) -> str:
    return f"{c.name} {nodes} {c.model if c.spec.model == 'raw' else _ident(c.model)}"


def _coupling_card(c: Component, nodes: str) -> str:
    """``Kname L1 L2 k`` (mutual inductance; ``nodes`` is empty, the inductors are ``meta["refs"]``)."""
    return f"{c.name} {' '.join(c.meta['refs'])} {fmt(c.value)}"


def _ccsource_card(c: Component, nodes: str) -> str:
    """``Fname n+ n- Vctrl gain`` / ``Hname n+ n- Vctrl ohm`` (the controller is ``meta["refs"][0]``)."""
    return f"{c.name} {nodes} {c.meta['refs'][0]} {fmt(c.value)}"


# the writer fragment named by each kind's KindSpec.card (circuitqp.netlist.ir.KIND)
CARDS = {"value": _value_card, "source": _source_card, "model": _model_card, "coupling": _coupling_card,
         "ccsource": _ccsource_card}


def component_card(c: Component) -> str:
    """One SPICE line for component ``c`` (the fragment its kind's row of :data:`circuitqp.netlist.ir.KIND`
    names)."""
    return CARDS[c.spec.card](c, " ".join(c.nodes))


def write_spice(nl: Netlist, tran: dict | None = None, op: bool = True) -> str:
    """SPICE deck for ``nl``. ``tran`` (``{"step", "stop", "start"?, "uic"?}``) adds a ``.tran`` card in addition
    to any in ``nl.analyses``; ``op`` adds ``.op`` when the netlist lists no analysis."""
    # user text (title, comments) is reduced to one safe line: it can never open a card or a .control block
    lines = [f"* {safe_text(nl.title, 200, fallback='circuitqp')}", "* written by circuitqp"]
    for key, val in nl.meta.get("comments", {}).items():
        lines.append(f"* {safe_name(key)}: {safe_text(val, 200, fallback='-')}")
    options = dict(nl.options)
    transient = tran is not None or not op or any(a["type"] == "tran" for a in nl.analyses)
    if transient:   # transient accuracy needs tighter tolerances than the .op (see synth.ArrayConfig)
        options.update(nl.meta.get("tran_options", {}))
    if options:
        lines.append(".options " + " ".join(f"{k}={_option_value(v)}" for k, v in options.items()))
    for name, (mtype, params) in nl.models.items():
        ps = " ".join(f"{_ident(k)}={fmt(v)}" for k, v in params.items())
        lines.append(f".model {_ident(name)} {_ident(mtype)}({ps})")
    for sub in nl.meta.get("subckts", []):
        lines.extend(sub.splitlines())
    trim = nl.meta.get("diode_trim") or {}
    for c in nl.components:
        if c.name in trim and c.spec.card == "source" and c.wave is None:   # lowered by its diode's drop (synth._nodeset)
            c = dataclasses.replace(c, value=float(c.value or 0.0) + float(trim[c.name]))
        lines.append(component_card(c))
    if trim:
        lines.append(f"* diode_trim: {len(trim)} row sources include their diode's forward drop at the design "
                     f"current (largest {max(abs(float(v)) for v in trim.values()):.3g} V)")
    nodeset = nl.meta.get("nodeset")
    # the nodeset is the operating point of the DC source values: a transient whose sources follow waveforms
    # (e.g. from rest) starts elsewhere, and a partial nodeset far from its t=0 point stalls ngspice's time step
    waves = transient and any(c.wave is not None for c in nl.components if c.spec.card == "source")
    if nodeset and not waves:
        items = [f"V({n})={fmt(v)}" for n, v in nodeset.items() if n != "0"]
        for k in range(0, len(items), 8):
            lines.append(".nodeset " + " ".join(items[k:k + 8]))
    ic = nl.meta.get("ic")
    if ic:   # node voltages held during the bias solution (or the start state with uic), released at t = 0
        items = [f"V({n})={fmt(v)}" for n, v in ic.items() if str(n) != "0"]
        for k in range(0, len(items), 8):
            lines.append(".ic " + " ".join(items[k:k + 8]))
    analyses = list(nl.analyses)
    if tran is not None:
        analyses.append({"type": "tran", **tran})
    if not analyses and op:
        analyses = [{"type": "op"}]
    for a in analyses:
        if a["type"] == "op":
            lines.append(".op")
        elif a["type"] == "tran":
            card = f".tran {fmt(a['step'])} {fmt(a['stop'])}"
            if a.get("start") or a.get("uic") or a.get("tmax"):
                card += f" {fmt(a.get('start', 0.0))}"   # tstart must be present before tmax
            if a.get("tmax"):
                card += f" {fmt(a['tmax'])}"
            if a.get("uic"):
                card += " uic"
            lines.append(card)
    lines.append(".end")
    _check_lines(lines)
    return "\n".join(lines) + "\n"


_LINE_BREAKS = re.compile(r"[\x00-\x08\x0a-\x1f\x7f\x85\u2028\u2029]")


def _check_lines(lines: list) -> None:
    """Defence in depth: no card may hold a line break or control character (it would start a new card)."""
    from circuitqp.errors import NetlistError
    for k, ln in enumerate(lines):
        m = _LINE_BREAKS.search(ln)
        if m:
            raise NetlistError(f"SPICE writer: card {k + 1} ({safe_text(ln[:40])!r}) holds the control character "
                               f"{m.group()!r}; names and values must be plain text")
