"""The board's own SPICE deck: the op-amp realization of a synthesized array as one runnable ``.cir``.

``circuitqp synth P --realization opamp [--part NAME] [--board-seed S] -o board.cir`` writes it. The circuit is
the one ``circuitqp transient`` simulates (:func:`circuitqp.realize.realize` with the ``REFERENCE`` NIC design and
parasitic capacitances): op-amp negative-impedance converters for the negative resistors, optionally superdiodes
for the row diodes, parasitic capacitors. In the deck

* every op-amp is an ``X`` instance of one ``.subckt`` per distinct macro-model, pins ``inp inn vcc vee out``
  (the pin order of TI's PSpice models: IN+ IN- V+ V- OUT), supplied from the global rails ``VCC``/``VEE``
  (nets ``vcc``/``vee``, the part's supply). The subcircuit is the macro-model of :mod:`circuitqp.devices.opamp`
  (R, C, G, E and D cards only: stock ngspice and the native reader run it), element for element the one the
  simulations build; its output and slew clamps take their levels from the shared rail nets of the realization
  (``.global``, driven by the rail sources), so the built-in model leaves the supply pins unconnected inside.
  ``opamp_include=FILE`` writes ``.include FILE`` instead (and drops the clamp rails) and calls the user's vendor
  model ``opamp_subckt`` (default: the part name) with the same five pins;
* elements with a one-to-one part on the KiCad board of :func:`circuitqp.board.kicad.build_board` (array
  resistors, NIC feedback resistors, op-amps) carry that part's reference designator as their name (op-amps
  ``X<ref>``); every card with a board correspondence that cannot be renamed (a NIC set resistor built from two
  series resistors, a DAC channel, a diode built as a superdiode) is preceded by a ``* KiCad:`` comment naming
  the parts. The KiCad board uses its own op-amp (OPA376) and E-series values; the deck keeps the simulated
  part and the exact values, so it is the board of the simulations, referenced like the KiCad one;
* kept row diodes carry the flying board's near-ideal model (N = :data:`ROW_DIODE_N`, see
  :func:`sharpen_row_diodes`): the native engine simulates them as ideal switches, ngspice as junctions whose drop
  is then < 0.1 uV, so both engines simulate the same circuit (the synthesis' N = 1e-4 left 1.8 mV between them);
* all comment text passes :func:`circuitqp.names.safe_text`, the subcircuit name :func:`circuitqp.names.safe_name`;
* ``board_seed`` draws the part tolerances once (:mod:`circuitqp.board.variations`: ``resistor_tol`` on every
  array resistor, ``nic_mismatch`` on the NICs, matched to their rows), before the op-amp realization; the NIC
  margins (``REFERENCE["nic_margin"] = "auto"``) are those of the nominal array, as a board designer fixes them.

    from circuitqp.board.deck import board_netlist, board_deck
    nl = board_netlist(design.netlist, part="OPA2365", board_seed=3)
    text = board_deck(nl, design.netlist, tran={"step": 1e-6, "stop": 1e-3})

:func:`model_board_deck` writes the flying board of :mod:`circuitqp.board.model` (a seeded ``Board``) at one
firmware program: every digipot at its code (R = R_W + R_AB code / 256, this board's drawn R_W and R_AB), every
DAC channel at its code, each with a ``* setting:`` comment.
"""
from __future__ import annotations

import copy
import re

import numpy as np

from circuitqp.errors import InputError, NetlistError
from circuitqp.names import safe_name, safe_text
from circuitqp.netlist.ir import GROUND, Component, Netlist

PINS = ("inp", "inn", "vcc", "vee", "out")
OPAMP_ROLES = ("opamp", "nic_opamp", "sd_opamp")
SUPPLY = ("vcc", "vee")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_PATH = re.compile(r"^[A-Za-z0-9_./+-]+$")
#: Emission coefficient of the board's kept row diodes (:func:`sharpen_row_diodes`), the one of the flying board's
#: row diodes (``circuitqp.board.model.DIODE_MODEL``): forward drop N*Vt*ln(1 + I/IS) = 58 nV at 4.7 mA
#: (IS = 1e-12 A) in ngspice, an ideal switch natively.
ROW_DIODE_N = 1e-7
#: ngspice ``.options gmin`` of the board deck (S): see :func:`board_deck`
GMIN = 1e-15


def _note(s, limit: int = 300) -> str:
    """One comment line: :func:`circuitqp.names.safe_text` of ``s`` (``[A-Za-z0-9_.+-]`` and space; names read
    from a user's deck or problem file never open a card)."""
    return safe_text(s, limit, fallback="-")


class BoardDeckError(InputError):
    """A board-deck option is unusable (an include path or subcircuit name outside the safe character set)."""


def check_include_path(path: str, what: str = "--opamp-include") -> str:
    """``path`` when it is safe to put on a ``.include`` card: one token of ``[A-Za-z0-9_./+-]`` (no quotes, no
    spaces, no line breaks or control characters), not starting with ``-``, at most 400 characters."""
    p = str(path)
    if not p or len(p) > 400 or not _PATH.match(p) or p.startswith("-"):
        raise BoardDeckError(f"{what} {p[:60]!r}: use a file path of letters, digits and _ . / + - only (no "
                             "quotes, spaces or line breaks), at most 400 characters")
    return p


def check_subckt_name(name: str, what: str = "--opamp-subckt") -> str:
    """``name`` when it is a plain SPICE identifier (letter first, then letters, digits, ``_``; <= 60 chars)."""
    s = str(name)
    if not _NAME.match(s) or len(s) > 60:
        raise BoardDeckError(f"{what} {s[:60]!r}: a subcircuit name is a letter followed by letters, digits or _")
    return s


def board_variations(tolerance_pct: float = 1.0, nic_tol_pct: float = 0.1) -> list:
    """Variation specs drawn once per board (percent): resistor tolerance on the array, NIC mismatch."""
    return [{"name": "resistor_tol", "tol_pct": float(tolerance_pct)},
            {"name": "nic_mismatch", "tol_pct": float(nic_tol_pct), "matched": True}]


def board_netlist(ideal: Netlist, part="OPA2365", diodes: str = "keep", board_seed: int | None = None,
                  tolerance_pct: float = 1.0, nic_tol_pct: float = 0.1, from_rest: bool = False) -> Netlist:
    """The realized board of the ideal array ``ideal`` (``Design.netlist``): op-amp NICs (``part``), diodes kept
    or ``"superdiode"``, the REFERENCE NIC design and parasitic capacitances (F) — the circuit ``circuitqp
    transient`` simulates. ``board_seed``: part tolerances (percent) drawn once with that seed before the
    realization. ``from_rest``: the row sources switch on at t = 0 (a DAC update from rest, 1 ns ramp)."""
    from circuitqp.board.variations import apply_variations, validate_all
    from circuitqp.realize import REFERENCE, Parasitics, input_step, realize
    ref = REFERENCE
    par = Parasitics(c_variable=ref["c_variable"], c_row=ref["c_row"], c_nic=ref["c_nic"])
    kw = dict(part=part, nic_port=ref["nic_port"], nic_ratio=ref["nic_ratio"], nic_r2=ref["nic_r2"],
              nic_comp=ref["nic_comp"], nic_min_headroom=ref.get("nic_min_headroom", 0.05), diodes=diodes,
              parasitics=par)
    out = realize(ideal, "opamp", nic_margin=ref["nic_margin"], **kw)      # as `circuitqp transient` builds it
    if board_seed is not None:
        # the NIC margins are a design decision (made on the nominal array); the parts are drawn once
        margin = out.meta["realization"].get("nic_margin", 0.0)
        vs = validate_all(ideal, board_variations(tolerance_pct, nic_tol_pct))
        nl = apply_variations(ideal, vs, np.random.default_rng(int(board_seed)))
        if "nodeset" in ideal.meta:   # the nominal bias guess (copy_for_variation drops it)
            nl.meta = {**nl.meta, "nodeset": dict(ideal.meta["nodeset"])}
        out = realize(nl, "opamp", nic_margin=margin, **kw)
    add_supply(out)
    sharpen_row_diodes(out)
    com = dict(out.meta.get("comments", {}))
    com["board"] = (f"opamp {out.meta['realization']['part']}, diodes {diodes}, REFERENCE NIC design and "
                    "parasitics")
    com["board_seed"] = ("nominal parts" if board_seed is None else
                         f"{int(board_seed)} (resistor_tol {tolerance_pct:g} %, nic_mismatch {nic_tol_pct:g} %)")
    out.meta["comments"] = com
    if from_rest:
        srcs = {c.name: c.value for c in out.by_role("rowsrc")}
        for name in srcs:
            out[name].value = 0.0
        out = input_step(out, srcs, t_rise=1e-9)
    return out


def sharpen_row_diodes(nl: Netlist, n: float | None = None) -> Netlist:
    """Give the kept row diodes (role ``"diode"``) of the realized board ``nl`` a near-ideal model whose forward
    drop in ngspice is below 0.1 uV: emission coefficient ``n`` (default :data:`ROW_DIODE_N`) instead of the
    synthesis' N (1e-4: N*Vt*ln(1 + I/IS) ~ 48-58 uV at 0.1-5 mA), in place; returns ``nl``.

    Why: the native engine simulates every near-ideal diode (N <= ``devices.NEAR_IDEAL_N``, RS = 0) as an ideal
    switch, ngspice as a Shockley junction; a row diode's drop is an offset of its row's source, and an active row
    set that is nearly dependent amplifies it into the multiplier nodes (the 3-variable board of
    tests/cli/test_cli_synth_board.py: 57.6 uV on row 0 -> 1.82 mV at the mirror NIC output n3_o, settled). The
    board's row diode is a superdiode (KiCad ``U`` + ``D``), an ideal-diode controller, so the sharper model
    describes it better, and both engines then simulate the same (ideal) element. The row-source trim and the
    cathode ``.nodeset`` values of ``synth._nodeset`` scale with N (drop = N*Vt*ln(1 + I/IS)), so both are
    rescaled exactly. Diodes with a Shockley model (N above the native threshold, or RS > 0) are left alone:
    both engines already simulate them as written. A board without kept row diodes (``diodes="superdiode"``)
    loses the trim: it compensated a junction that is no longer there (57.6 uV on row 0 of that board)."""
    from circuitqp.devices import NEAR_IDEAL_N
    from circuitqp.devices.diode import diode_params
    n = ROW_DIODE_N if n is None else float(n)
    if nl.meta.get("diode_trim") and not any(c.kind == "D" and c.role == "diode" for c in nl.components):
        nl.meta["diode_trim"] = {}     # the row diodes were replaced (superdiodes): no junction drop to trim
    ratio = {}
    for c in nl.components:
        if c.kind != "D" or c.role != "diode" or c.model not in nl.models or c.model in ratio:
            continue
        mtype, params = nl.models[c.model]
        p = diode_params(params)
        if p["N"] <= NEAR_IDEAL_N and p["RS"] == 0.0 and p["N"] > n:
            ratio[c.model] = n / p["N"]
            nl.models = dict(nl.models)        # (never the ideal design's dict)
            nl.models[c.model] = (mtype, {**{k: v for k, v in params.items() if str(k).upper() != "N"}, "N": n})
    if not ratio:
        return nl
    nl.meta["comments"] = {**nl.meta.get("comments", {}), "row_diodes": (
        f"{' '.join(sorted(ratio))} with N {n:g} as on the flying board - ideal switches natively")}
    row_diodes = [c for c in nl.components if c.kind == "D" and c.role == "diode" and c.model in ratio]
    ns = dict(nl.meta.get("nodeset") or {})
    for d in row_diodes:          # cathode at anode - drop (conducting at the design point): the drop scales
        a, k = d.nodes[0], d.nodes[1]
        if a in ns and k in ns and ns[a] - ns[k] > 0:
            ns[k] = ns[a] - (ns[a] - ns[k]) * ratio[d.model]
    if ns:
        nl.meta["nodeset"] = ns
    trim = nl.meta.get("diode_trim")
    if trim:
        r = set(ratio.values())
        if len(r) == 1:           # (one row-diode model: the synthesis' DQP)
            f = r.pop()
            nl.meta["diode_trim"] = {k: v * f for k, v in trim.items()}
        else:                     # several models: the trim cannot be told apart per row source; drop it
            nl.meta["diode_trim"] = {}
    return nl


def add_supply(nl: Netlist) -> Netlist:
    """Add the op-amp supply sources ``VCC``/``VEE`` (nets ``vcc``/``vee``, the realization's rails in V) at the
    end of the realized netlist ``nl`` (in place; nothing when present). The built-in macro-model takes its
    clamp levels from the rail nets, so they only feed a vendor model's supply pins."""
    if "VCC" in nl and "VEE" in nl:
        return nl
    for n in SUPPLY:
        if n in nl.nodes():
            raise NetlistError(f"board deck: the array already has a net named {n!r} (reserved for the supply)")
    v_pos, v_neg = (float(v) for v in nl.meta["realization"]["rails"])
    nl.add(Component("V", "VCC", ("vcc", GROUND), v_pos, role="supply"))
    nl.add(Component("V", "VEE", ("vee", GROUND), v_neg, role="supply"))
    return nl


# ------------------------------------------------------------------------------------------------ op-amp packing
def _instances(nl: Netlist) -> dict:
    """{prefix: [components]} of the op-amp macro-models (``meta["opamp"]``), in netlist order."""
    out = {}
    for c in nl.components:
        p = (c.meta or {}).get("opamp") if c.role in OPAMP_ROLES else None
        if p:
            out.setdefault(p, []).append(c)
    return out


def _subckt_body(p: str, comps: list, rails: dict) -> tuple:
    """(pins {pin: outer net}, body card lines with local names) of the op-amp instance ``p``."""
    from circuitqp.netlist.spice import component_card
    P = p.upper()
    by = {c.name.upper(): c for c in comps}
    inst = by.get(f"G{P}_A") or by.get(f"G{P}_B")
    if inst is None:
        raise NetlistError(f"op-amp {p}: no input stage G{P}_A/G{P}_B in the realized netlist")
    if f"R{P}_O" in by:
        out_net = by[f"R{P}_O"].nodes[1]
    elif f"E{P}_O" in by:
        out_net = by[f"E{P}_O"].nodes[0]
    else:
        raise NetlistError(f"op-amp {p}: no output stage E{P}_O/R{P}_O in the realized netlist")
    pins = {"inp": inst.nodes[2], "inn": inst.nodes[3], "out": out_net}
    local = {pins["inp"]: "inp", pins["inn"]: "inn", out_net: "out", GROUND: GROUND,
             f"{p}_y": "y", f"{p}_w": "w", f"{p}_e": "e"}
    lines = []
    for net in rails:   # clamp levels: the shared rail nets, .global (the same circuit as the flat realization)
        local[net] = net
    for c in comps:
        nodes = []
        for n in c.nodes:
            if n not in local:
                raise NetlistError(f"op-amp {p}: element {c.name} reaches net {n!r} outside its macro-model")
            nodes.append(local[n])
        short = c.name[0] + c.name[len(P) + 2:] if c.name.upper().startswith(c.name[0].upper() + P + "_") \
            else c.name
        lc = Component(c.kind, short, tuple(nodes), c.value, model=c.model)
        lines.append(component_card(lc))
    return pins, lines


def board_deck(nl: Netlist, ideal: Netlist | None = None, tran: dict | None = None,
               opamp_include: str | None = None, opamp_subckt: str | None = None,
               settings: dict | None = None) -> str:
    """SPICE text of the realized board ``nl`` (from :func:`board_netlist`): op-amps as ``X`` instances of a
    ``.subckt`` (or of the vendor model ``opamp_subckt`` from ``.include opamp_include``), reference designators
    of the KiCad board of ``ideal`` (the nominal ideal array) where a part corresponds. ``tran``: ``{"step",
    "stop"}`` in s adds a ``.tran`` card (else ``.op``). ``settings``: {card name: comment} written as a
    ``* setting:`` line before that card (the digipot codes and DAC codes of :func:`model_board_deck`)."""
    from circuitqp.netlist.spice import write_spice
    from circuitqp.realize import copy_netlist
    real = nl.meta.get("realization", {})
    if real.get("type") != "opamp":
        raise NetlistError("board deck: the netlist is not an op-amp realization (use board_netlist)")
    if opamp_include is not None:
        check_include_path(opamp_include)
    part = str(real["part"])
    vendor = None if opamp_include is None else check_subckt_name(opamp_subckt or part)
    nl = add_supply(copy_netlist(nl))
    rails = {c.nodes[0]: (c.name, c.value) for c in nl.components if c.role == "opamp_rail"}
    insts = _instances(nl)
    in_inst = {id(c) for cs in insts.values() for c in cs}
    renames, notes = kicad_correspondence(nl, ideal)
    # one subckt per distinct macro-model body (board-to-board op-amp spreads would give several)
    bodies, subs, xs = {}, [], []
    for p, comps in insts.items():
        pins, body = _subckt_body(p, comps, rails)
        key = "\n".join(body)
        if key not in bodies:
            name = f"CQP_{safe_name(part.upper())}" + (f"_{len(bodies)}" if bodies else "")
            bodies[key] = name
            head = (f"* op-amp macro-model {part} (circuitqp.devices.opamp): A0 {real.get('a0', 0):.4g}, "
                    f"GBW {real.get('gbw', 0):.4g} Hz, SR {real.get('slew_rate') or 0:.4g} V/s; pins "
                    + " ".join(PINS))
            subs.append("\n".join(["* " + _note(head[2:]), f".subckt {name} {' '.join(PINS)}", *body,
                                   f".ends {name}"]))
        model = vendor or bodies[key]
        xs.append((p, Component("X", renames.get(p, f"X{p.upper()}"),
                                (pins["inp"], pins["inn"], "vcc", "vee", pins["out"]), model=model,
                                role=comps[0].role, meta={"opamp": p})))
    out = copy_netlist(nl)
    first = {id(cs[0]): x for (p, x) in xs for cs in (insts[p],)}
    merged = [first[id(c)] if id(c) in first else c for c in nl.components
              if id(c) in first or (id(c) not in in_inst and (c.role != "opamp_rail" or vendor is None))]
    out.components = []
    named = {}
    for c in merged:
        c2 = copy.copy(c)
        if c.kind != "X":
            c2.name = renames.get(c.name, c.name)
        if c2.name.upper() in named:
            raise NetlistError(f"board deck: two cards named {c2.name} ({named[c2.name.upper()]} and {c.name})")
        named[c2.name.upper()] = c.name
        out.components.append(c2)
    trim = out.meta.get("diode_trim")
    if trim:
        out.meta["diode_trim"] = {renames.get(k, k): v for k, v in trim.items()}
    if opamp_include is None:
        glob = sorted(rails)
        out.meta["subckts"] = ([f"* clamp levels of the macro-models (driven by the rail sources below)",
                                ".global " + " ".join(glob)] if glob else []) + subs
    else:
        out.meta["subckts"] = [f"* vendor op-amp model {vendor}, pins {' '.join(PINS)} (built-in model not written)",
                               f".include {opamp_include}"]
    # ngspice's default GMIN (1e-12 S across every junction, also what its gmin stepping ends on) leaks
    # ~1e-12 A per reverse-biased macro-model clamp diode into high-impedance gain nodes: on a 30-variable MPC
    # board that moved the operating point by 14 mV and failed the answer's certificate, while the native engine
    # (no GMIN) certified. 1e-15 S makes ngspice simulate the circuit the native engine does (measured: 14 mV ->
    # < 1 mV there; tests/board/test_board_strangers.py).
    out.options.setdefault("gmin", GMIN)
    text = write_spice(out, tran=tran)
    lines = {}
    for k, v in notes.items():
        lines.setdefault(renames.get(k, k) if k not in insts else renames.get(k, f"X{k.upper()}"), []).append(
            "KiCad: " + _note(v))
    for k, v in (settings or {}).items():
        lines.setdefault(renames.get(k, k), []).append("setting: " + _note(v))
    return _annotate(text, lines)


def _annotate(text: str, notes: dict) -> str:
    """Insert the comment lines ``notes[name]`` (a list of safe one-line texts) before the card ``name``."""
    up = {k.upper(): v for k, v in notes.items()}
    out = []
    for ln in text.splitlines():
        head = ln.split(" ", 1)[0].upper()
        if head in up and not ln.startswith(("*", ".")):
            out.extend("* " + t for t in up[head])
        out.append(ln)
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------------------------------------ flying board
def model_board_settings(board, prog) -> dict:
    """{card name: one-line text} of every rheostat and DAC channel of ``board`` (a
    :class:`circuitqp.board.model.Board`) programmed with ``prog`` (its :class:`~circuitqp.board.model.Program`):
    rheostat ``code C of STEPS R_W r ohm R_AB r ohm R r ohm`` (R = R_W + R_AB C / STEPS, this board's drawn wiper
    and end-to-end resistances), ``TCON open`` for code -1; DAC ``code N of 2^bits V volts``."""
    from circuitqp.board.model import OPEN, dac_names
    cfg = board.cfg
    out = {}
    for name, code in zip(board.pot_names, np.asarray(prog.codes).tolist()):
        part = cfg.nic_pot if name.startswith("RN") else cfg.pot
        r_w, r_ab = board.parts.r_wiper[name], board.parts.r_ab[name]
        if code < 0:
            out[name] = f"{part.part} rheostat {name} TCON open {OPEN!r} ohm"
        else:
            out[name] = (f"{part.part} rheostat {name} code {int(code)} of {part.steps} R_W {float(r_w)!r} ohm "
                         f"R_AB {float(r_ab)!r} ohm R {r_w + r_ab * code / part.steps!r} ohm board seed {board.seed}")
    for name, code in zip(dac_names(cfg), np.asarray(prog.dac).tolist()):
        out[name] = (f"{cfg.dac.part} channel {name} code {int(code)} of {2 ** cfg.dac.bits} "
                     f"{board.fw.dac_volts(float(code))!r} V")
    return out


def model_board_deck(board, prog, tran: dict | None = None, opamp_include: str | None = None,
                     opamp_subckt: str | None = None) -> str:
    """SPICE deck of the flying board ``board`` (:class:`circuitqp.board.model.Board`, its seeded part draw)
    programmed with ``prog`` (``board.program(h, A, b)``): the circuit :meth:`Board.netlist_for` restamps, every
    rheostat at its code (R = R_W + R_AB code / 256 with this board's drawn R_W and R_AB, 1e15 ohm when TCON
    opens it) and every DAC channel at its code, each card preceded by a ``* setting:`` line giving the code,
    the wiper and end-to-end resistances and the value. Runnable by ``ngspice -b`` like :func:`board_deck`."""
    nl = board.netlist_for(prog)
    return board_deck(nl, None, tran=tran, opamp_include=opamp_include, opamp_subckt=opamp_subckt,
                      settings=model_board_settings(board, prog))


# ------------------------------------------------------------------------------------------------ KiCad refs
def kicad_correspondence(nl: Netlist, ideal: Netlist | None) -> tuple:
    """({card name or op-amp prefix: new name}, {card name or op-amp prefix: note}) from the KiCad board of
    ``ideal``: one-to-one parts rename the card to their reference designator (``X<ref>`` for op-amps), the
    others get a note naming the board parts. Empty maps when ``ideal`` is None."""
    if ideal is None:
        return {}, {}
    from circuitqp.board.kicad import build_board
    board = build_board(ideal, nic_port=nl.meta.get("realization", {}).get("nic_port", "ocs"))
    ref = {p.key: p.ref for p in board.parts}
    negres = {c.meta.get("row"): c.name for c in ideal.components if c.role == "negres"}
    diode = {c.meta.get("row"): c.name for c in ideal.components if c.role == "diode"}
    renames, notes = {}, {}

    def one(name, key, kind):
        r = ref.get(key)
        if r is None:
            return
        if r[0].upper() == kind and kind != "X":
            renames[name] = r
            notes[name] = f"{r} (IR {name})"
        elif kind == "X":
            renames[name] = "X" + r
            notes[name] = f"{r} (op-amp {name})"

    for c in nl.components:
        meta = c.meta or {}
        if c.role in OPAMP_ROLES:
            continue
        if c.name in ref and c.kind in ("R", "C") and c.role not in ("parasitic", "aggressor"):
            one(c.name, c.name, c.kind)
        elif c.name in board.digipot_channels:
            r, ch, rab, code = board.digipot_channels[c.name]
            notes[c.name] = f"digipot {r} channel {ch} (R_AB {rab:g} ohm, code {code})"
        elif c.kind == "V" and c.name in board.dac_channels:
            r, ch = board.dac_channels[c.name]
            notes[c.name] = f"DAC {r} channel {ch}"
        elif c.role == "nic":
            g = negres.get(meta.get("row"))
            if g is None:
                continue
            suf = c.name.rsplit("_", 1)[-1].upper()
            if suf == "1":
                one(c.name, f"{g}/RF1", "R")
            elif suf == "2":
                one(c.name, f"{g}/RF2", "R")
            elif suf == "Z":
                if f"{g}/RSET" in board.digipot_channels:
                    r, ch, rab, code = board.digipot_channels[f"{g}/RSET"]
                    notes[c.name] = f"NIC set resistor of {g}: digipot {r} channel {ch} (code {code})"
                else:
                    parts = [ref[k] for k in (f"{g}/RSET", f"{g}/RSET2") if k in ref]
                    notes[c.name] = (f"NIC set resistor of {g}: {' + '.join(parts)}"
                                     + (" in series" if len(parts) > 1 else ""))
            elif suf == "C":
                notes[c.name] = f"NIC compensation capacitor of {g} (not on the KiCad board)"
        elif c.role == "superdiode":
            d = diode.get(meta.get("row"))
            if d is None:
                continue
            if c.kind == "D":
                one(c.name, f"{d}/D", "D")
            else:
                notes[c.name] = f"pass element of superdiode {d} ({ref.get(d + '/U', '?')})"
        elif c.role == "diode" and c.kind == "D":
            parts = [ref[k] for k in (f"{c.name}/U", f"{c.name}/D") if k in ref]
            if parts:
                notes[c.name] = f"diode {c.name}: {' + '.join(parts)} on the board" + (
                    " (superdiode)" if len(parts) > 1 else "")
    for p, comps in _instances(nl).items():
        meta = comps[0].meta or {}
        row = meta.get("row")
        if "nic" in meta and row in negres:
            one(p, f"{negres[row]}/U", "X")
        elif "superdiode" in meta and row in diode:
            one(p, f"{diode[row]}/U", "X")
    # a rename that would collide with a name kept elsewhere stays a note
    kept = {c.name.upper() for c in nl.components if c.name not in renames}
    seen = set()
    for k in list(renames):
        v = renames[k].upper()
        if v in kept or v in seen:
            del renames[k]
        else:
            seen.add(v)
    return renames, notes
