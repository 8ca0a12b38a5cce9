"""SPICE text reader into the netlist IR: what ``circuitqp.netlist.spice.write_spice`` emits plus standard decks.

Elements: R, C, L, K (``K1 L1 L2 k``, mutual inductance, |k| <= 1; the inductors must be in the deck), F and H
(``F1 n+ n- Vsense gain``, ``H1 n+ n- Vsense ohm``: current-controlled sources; the controller is a V, L, E or H
element of the deck, named as on its card, the subcircuit prefix applied), V, I (DC
value and PULSE/PWL/SIN/EXP/SFFM/AM waveforms), D (with ``.model NAME D(...)``; every parameter, e.g.
``IS N RS CJO VJ M FC TT BV IBV``, is kept in the model dict and validated by the native diode model), E and G
(linear controlled sources), X (instances of ``.subckt`` definitions with ``params:`` defaults and instance overrides, flattened
with ``<instance>_`` prefixes on internal nets and element names; ``.global`` nets are not prefixed; definitions
nested inside a definition are local to it; ``.ends NAME`` must close NAME).

* ``R a b -1k``: a negative resistor is read as the negative conductance it is, the IR's ``G a b a b -1e-3``
  named ``G<Rname>`` (``meta["spice_name"]`` keeps the card's name). ``R=0`` is refused.
* ``IC=v`` on C (V) and L (A) goes to ``Component.meta["ic"]``; ``M=`` (parallel multiplier) and ``SCALE=``
  are applied to the value; ``TC1/TC2`` are accepted at the nominal temperature (``TEMP``/``DTEMP`` refused).
* PWL sources take ``r=`` (repeat from that corner) and ``td=`` (delay) after the list; the corners are expanded up
  to the deck's ``.tran`` stop (:func:`expand_repeats` for a longer run).
* Control cards: ``.tran step stop [tstart [tmax]] [uic]`` -> ``{"type": "tran", "step", "stop", "start",
  "uic"[, "tmax"]}``; ``.op``; ``.options`` -> ``Netlist.options``; ``.ic V(n)=v`` -> ``Netlist.meta["ic"]``;
  ``.nodeset`` -> ``meta["nodeset"]``; ``.param`` (expressions), ``.func``, ``{expr}`` and ``'expr'`` values
  (evaluated safely by :mod:`circuitqp.netlist.spice_expr`, never ``eval``); ``.include``/``.inc`` and
  ``.lib FILE SECTION`` relative to the including file (PSpice's ``.lib FILE``: the whole file; a quoted name may
  hold spaces; nested at most 10 deep; only regular files, opened without blocking; UTF-8 or UTF-16 with a BOM);
  ``.temp 27`` (nominal only); ``.end``. ``tran``/``op`` lines inside ``.control`` ... ``.endc`` become analyses
  (the other control commands are ignored — nothing is ever executed). ``.print .plot .probe .save .meas
  .width .title .backanno .four`` are ignored.
* The first line is the title (SPICE convention; kept as :func:`circuitqp.names.safe_text`). Comments: lines
  starting with ``*``, and text after ``;`` or `` $ ``. Continuation lines start with ``+``. Numbers take SPICE
  suffixes (T G MEG K M U N P F MIL, case-insensitive, trailing unit letters ignored: ``10uF``, ``4.7kohm``).

Net and element names that are not ``[A-Za-z0-9_]`` are mapped to safe names (``meta["net_names"]`` keeps the
original spelling). Everything else is refused: every error is a NetlistError naming the file and line.
"""
from __future__ import annotations

import json
import math
import os
import re

from circuitqp.errors import NetlistError
from circuitqp.names import safe_name, safe_text
from circuitqp.netlist.ir import GROUND, KIND, Component, Netlist, Readout, readout_path
from circuitqp.netlist.spice_expr import Evaluator
from circuitqp.units import _NUM, parse_number  # noqa: F401  (parse_number: the one SPICE number rule)

_SAFE = re.compile(r"^[A-Za-z0-9_]+$")
_DOLLAR = re.compile(r"[ \t]\$")
_IGNORED = {".print", ".plot", ".probe", ".save", ".meas", ".measure", ".width", ".title", ".backanno", ".four",
            ".fourier"}
_EXPR = re.compile(r"\{([^{}]*)\}|'([^']*)'")
MAX_INCLUDE_DEPTH = 10
MAX_INCLUDE_BYTES = 50_000_000
MAX_LINES = 5_000_000
NOMINAL_TEMP = 27.0


# ============================================================================================ lines and files
class _Line:
    __slots__ = ("src", "ln", "text")

    def __init__(self, src, ln, text):
        self.src, self.ln, self.text = src, ln, text

    @property
    def where(self) -> str:
        return f"{self.src}:{self.ln}"


def _logical_lines(text: str, src: str, title: bool) -> list:
    """Logical lines (comments stripped, continuations joined); with ``title`` the first line is the title."""
    out, pieces = [], []
    for k, raw in enumerate(text.splitlines(), start=1):
        if title and k == 1:
            out.append(_Line(src, k, "__TITLE__ " + raw))
            pieces = [out[-1].text]
            continue
        s = raw.strip()
        if not s or s.startswith("*"):
            continue
        if not s.isascii():
            s = _OHM.sub("", _MICRO.sub("u", s))
        pos = s.find(";")
        if pos >= 0:
            s = s[:pos].rstrip()
        m = _DOLLAR.search(s)          # '$' after white space starts a comment (ngspice, HSPICE)
        if m:
            s = s[:m.start()].rstrip()
        if not s:
            continue
        if s.startswith("+"):
            if not out or out[-1].text.startswith("__TITLE__"):
                raise NetlistError(f"{src}:{k}: continuation '+' without a preceding card")
            pieces.append(s[1:].strip())     # joined once the card ends: linear in the card's length
            continue
        if len(pieces) > 1:
            out[-1].text = " ".join(pieces)
        out.append(_Line(src, k, s))
        pieces = [s]
        if len(out) > MAX_LINES:
            raise NetlistError(f"{src}:{k}: more than {MAX_LINES} lines")
    if len(pieces) > 1:
        out[-1].text = " ".join(pieces)
    return out


def _read_file(path: str, where: str) -> str:
    """Text of a regular file. Opened without blocking (a FIFO or a device never blocks the reader) and checked on
    the open descriptor (no swap between the check and the read); at most MAX_INCLUDE_BYTES are read."""
    import stat
    if not os.path.isfile(path):
        raise NetlistError(f"{where}: {path!r} is not a readable regular file")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise NetlistError(f"{where}: cannot read {path!r} ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NetlistError(f"{where}: {path!r} is not a readable regular file")
        if st.st_size > MAX_INCLUDE_BYTES:
            raise NetlistError(f"{where}: {path!r} is larger than {MAX_INCLUDE_BYTES} bytes")
        chunks, total = [], 0
        while True:
            b = os.read(fd, 1 << 20)
            if not b:
                break
            total += len(b)
            if total > MAX_INCLUDE_BYTES:
                raise NetlistError(f"{where}: {path!r} is larger than {MAX_INCLUDE_BYTES} bytes")
            chunks.append(b)
    except OSError as exc:
        raise NetlistError(f"{where}: cannot read {path!r} ({exc.strerror})") from None
    finally:
        os.close(fd)
    return _decode(b"".join(chunks))


def _decode(data: bytes) -> str:
    """Deck bytes as text: UTF-16 with a byte-order mark (LTspice on Windows writes it), else UTF-8 (a BOM dropped;
    undecodable bytes replaced)."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return data.decode("utf-16", errors="replace")
    if data[:3] == b"\xef\xbb\xbf":
        data = data[3:]
    return data.decode("utf-8", errors="replace")


# LTspice's micro sign and ohm sign after a number: "1µ" is 1e-6 there (ngspice and circuitqp's number rule refuse the
# sign), "10kΩ" is 10k
_MICRO = re.compile(r"(?<=[0-9.])[\u00b5\u03bc]")
_OHM = re.compile(r"(?<=[0-9A-Za-z.])[\u03a9\u2126]")


def _include_args(line: _Line) -> list:
    """``.include FILE`` / ``.lib FILE SECTION`` arguments; a quoted file name may hold spaces."""
    rest = line.text.split(None, 1)[1] if len(line.text.split(None, 1)) > 1 else ""
    m = re.match(r"""^(["'])(.*?)\1\s*(.*)$""", rest)
    if m:
        return [line.text.split()[0], m.group(2)] + m.group(3).split()
    return line.text.split()


def _include_target(line: _Line, toks: list, base: str) -> str:
    if len(toks) < 2:
        raise NetlistError(f"{line.where}: {toks[0]} needs a file name")
    name = toks[1].strip("\"'")
    if not name or "\x00" in name:
        raise NetlistError(f"{line.where}: {toks[0]} has an empty file name")
    return os.path.normpath(os.path.join(base, os.path.expanduser(name)))


def _lib_section(lines: list, section: str, line: _Line, path: str) -> list:
    """Lines of ``.lib SECTION`` ... ``.endl`` in a library file."""
    out, inside, found = [], False, False
    for ln in lines:
        low = ln.text.lower().split()
        if not low:
            continue
        if low[0] == ".lib" and len(low) == 2 and not inside:
            inside = low[1] == section
            found = found or inside
            continue
        if low[0] == ".endl":
            if inside:
                inside = False
            continue
        if inside:
            out.append(ln)
    if not found:
        raise NetlistError(f"{line.where}: library {path!r} has no section {section!r}")
    return out


def _expand(lines: list, base: str, depth: int, chain: tuple) -> list:
    """Splice ``.include``/``.lib FILE SECTION`` files in; skip ``.lib NAME`` ... ``.endl`` definitions."""
    out = []
    skipping = None
    for line in lines:
        toks = line.text.split()
        low = toks[0].lower() if toks else ""
        if skipping is not None:
            if low == ".endl":
                skipping = None
            continue
        if low in (".include", ".inc", ".lib"):
            toks = _include_args(line)
        if low in (".include", ".inc", ".lib") and not (low == ".lib" and len(toks) == 2 and
                                                           not os.path.splitext(toks[1])[1] and
                                                           not os.path.exists(os.path.join(base, toks[1]))):
            if depth >= MAX_INCLUDE_DEPTH:
                raise NetlistError(f"{line.where}: {low} nested more than {MAX_INCLUDE_DEPTH} deep")
            path = _include_target(line, toks, base)
            key = (os.path.realpath(path), toks[2].lower() if low == ".lib" and len(toks) > 2 else None)
            if key in chain:
                raise NetlistError(f"{line.where}: {low} {toks[1]} includes itself")
            inner = _logical_lines(_read_file(path, line.where), path, title=False)
            if low == ".lib" and len(toks) > 2:        # .lib FILE SECTION; PSpice's .lib FILE is the whole file
                inner = _lib_section(inner, toks[2].lower(), line, path)
            out.extend(_expand(inner, os.path.dirname(path), depth + 1, chain + (key,)))
            continue
        if low == ".lib":      # .lib NAME: a section definition in this file; only used when referenced
            skipping = line
            continue
        if low == ".endl":
            continue
        out.append(line)
    if skipping is not None:
        raise NetlistError(f"{skipping.where}: .lib section without .endl")
    return out


# ============================================================================================ tokens and names
def _tokens(s: str) -> list:
    # separate parentheses and '=' so "PULSE(0 1)" / "D(IS=1e-12)" / "IS = 1" split uniformly
    s = s.replace("(", " ( ").replace(")", " ) ").replace("=", " = ").replace(",", " ")
    return s.split()


class _Names:
    def __init__(self):
        self.map, self.orig, self.used, self.next = {}, {}, set(), {}

    def net(self, raw: str) -> str:
        key = raw.lower()
        if key in ("0", "gnd", "gnd!"):
            return GROUND
        if key in self.map:
            return self.map[key]
        safe = key if _SAFE.match(key) else re.sub(r"[^a-z0-9_]", "_", key) or "n"
        base = safe
        k = self.next.get(base, 1)       # the next free suffix of this base: linear in the colliding names
        while safe in self.used and self.map.get(key) != safe:
            safe = f"{base}_{k}"
            k += 1
        self.next[base] = k
        self.map[key] = safe
        self.used.add(safe)
        if safe != key:
            self.orig[safe] = raw
        return safe


class _Ctx:
    """Reader state shared by all cards."""

    def __init__(self, nl, names, subckts, evaluator, globals_):
        self.nl, self.names, self.subckts, self.ev, self.globals = nl, names, subckts, evaluator, globals_
        self.couplings = []     # (K component, file:line), checked after the last card
        self.controlled = []    # (F/H component, file:line), checked after the last card
        self.scope = (subckts,)  # where an X card's subcircuit name is looked up (innermost definitions first)


def _substitute(s: str, ev: Evaluator, where: str) -> str:
    """Replace every ``{expr}`` and ``'expr'`` in a card by its value."""
    if "{" not in s and "'" not in s:
        return s
    if s.count("{") != s.count("}"):
        raise NetlistError(f"{where}: unbalanced braces in {s[:60]!r}")

    def rep(m):
        expr = m.group(1) if m.group(1) is not None else m.group(2)
        return repr(ev.evaluate(expr, where))
    out = _EXPR.sub(rep, s)
    if "{" in out or "}" in out or "'" in out:
        raise NetlistError(f"{where}: malformed expression (nested braces or an unclosed quote) in {s[:60]!r}")
    return out


def _value(tok: str, ev: Evaluator, where: str) -> float:
    """A number, or the value of a parameter name."""
    try:
        return parse_number(tok, where)
    except NetlistError:
        key = tok.lower()
        if key in ev.params:
            return ev.params[key]
        raise


def _assignments(text: str, where: str) -> list:
    """``name = expr`` pairs of a .param-style list (expressions may hold spaces and parentheses)."""
    s = text.strip()
    heads = list(re.finditer(r"([A-Za-z_][A-Za-z0-9_]*)\s*=(?!=)", s))
    # an '=' inside parentheses/braces belongs to an expression (e.g. a comparison written '==')
    out = []
    if not heads:
        if s:
            raise NetlistError(f"{where}: expected NAME=value, got {s[:40]!r}")
        return out
    if s[:heads[0].start()].strip():
        raise NetlistError(f"{where}: expected NAME=value, got {s[:heads[0].start()].strip()[:40]!r}")
    for k, h in enumerate(heads):
        end = heads[k + 1].start() if k + 1 < len(heads) else len(s)
        expr = s[h.end():end].strip()
        if not expr:
            raise NetlistError(f"{where}: parameter {h.group(1)} has no value")
        if expr.startswith("{") and expr.endswith("}"):
            expr = expr[1:-1]
        elif len(expr) >= 2 and expr.startswith("'") and expr.endswith("'"):
            expr = expr[1:-1]
        out.append((h.group(1).lower(), expr))
    return out


def _params(toks: list, where: str, ev: Evaluator) -> dict:
    """key=value pairs from tokens (parentheses ignored)."""
    toks = [t for t in toks if t not in ("(", ")")]
    out, i = {}, 0
    while i < len(toks):
        if i + 1 < len(toks) and toks[i + 1] == "=":
            if i + 2 >= len(toks):
                raise NetlistError(f"{where}: parameter {toks[i]} has no value")
            out[safe_name(toks[i]).upper()] = _value(toks[i + 2], ev, where)
            i += 3
        else:
            raise NetlistError(f"{where}: expected NAME=value, got {toks[i]!r}")
    return out


# ============================================================================================ sources
_WAVES = ("PULSE", "PWL", "SIN", "EXP", "SFFM", "AM")


def _source(toks: list, where: str, ev: Evaluator):
    """DC value and wave tuple of a V/I card's value tokens."""
    from circuitqp.netlist.waveforms import from_wave
    dc, wave = None, None
    repeat = {}
    i = 0
    while i < len(toks):
        t = toks[i].upper()
        if t == "DC":
            if i + 1 >= len(toks):
                raise NetlistError(f"{where}: DC needs a value")
            dc = _value(toks[i + 1], ev, where)
            i += 2
        elif t == "AC":
            i += 2 if i + 1 < len(toks) and _NUM.match(toks[i + 1]) else 1
            while i < len(toks) and _NUM.match(toks[i]):
                i += 1
        elif t in _WAVES:
            if wave is not None:
                raise NetlistError(f"{where}: more than one waveform on one source")
            j = i + 1
            args = []
            if j < len(toks) and toks[j] == "(":
                j += 1
                while j < len(toks) and toks[j] != ")":
                    args.append(toks[j])
                    j += 1
                if j >= len(toks):
                    raise NetlistError(f"{where}: {t}( has no closing parenthesis")
                j += 1
            else:
                while j < len(toks) and _NUM.match(toks[j]):
                    args.append(toks[j])
                    j += 1
            vals = [_value(a, ev, where) for a in args]
            if t == "PWL":
                if len(vals) < 2 or len(vals) % 2:
                    raise NetlistError(f"{where}: PWL needs time/value pairs, got {len(vals)} numbers")
                pts = list(zip(vals[0::2], vals[1::2]))
                if any(b[0] < a[0] for a, b in zip(pts, pts[1:])):
                    raise NetlistError(f"{where}: PWL times must not decrease")
                wave = ("PWL", pts)
            else:
                if len(vals) < 2:
                    raise NetlistError(f"{where}: {t} needs at least two values")
                wave = (t, *vals)
            try:
                from_wave(wave, dc, 1e-9, 1.0)   # argument counts and values, reported with the line
            except NetlistError as exc:
                raise NetlistError(f"{where}: {exc}") from None
            i = j
        elif (toks[i].lower() in ("r", "td") and i + 2 < len(toks) + 1 and i + 1 < len(toks)
              and toks[i + 1] == "=" and wave is not None and wave[0] == "PWL"):
            if i + 2 >= len(toks):
                raise NetlistError(f"{where}: PWL {toks[i]}= has no value")
            key = toks[i].lower()
            if key in repeat:
                raise NetlistError(f"{where}: PWL {key}= given twice")
            repeat[key] = _value(toks[i + 2], ev, where)
            i += 3
        else:
            if _NUM.match(toks[i]) is None and toks[i].lower() not in ev.params:
                raise NetlistError(f"{where}: unexpected token {toks[i]!r}")
            dc = _value(toks[i], ev, where)
            i += 1
    if dc is None:
        if wave is None:
            dc = 0.0
        elif wave[0] == "PWL":
            dc = wave[1][0][1]
        elif wave[0] == "AM":
            dc = 0.0
        else:          # PULSE v1, SIN vo, EXP v1, SFFM vo: the value at t = 0
            dc = wave[1] + 0.0
    if repeat:
        pts = wave[1]
        td = repeat.get("td", 0.0)
        if not math.isfinite(td) or td < 0:
            raise NetlistError(f"{where}: PWL td={td:g} must be a finite delay >= 0 s")
        if "r" in repeat:
            r = repeat["r"]
            if not any(t == r for t, _ in pts) or r >= pts[-1][0]:
                raise NetlistError(f"{where}: PWL r={r:g} must be one of the time points before the last "
                                   f"({pts[-1][0]:g} s)")
        wave = ("PWL", pts, repeat)
    return dc, wave


MAX_PWL_POINTS = 2_000_000


def pwl_points(points: list, r: float | None, td: float, until: float, where: str = "PWL") -> list:
    """The corners of ``PWL(points) [r=r] [td=td]`` over [0, ``until``] s (SPICE: the whole list delayed by td;
    with r, the part from time r to the last point repeats, period t_last - r; a jump where the repeated part's
    first value differs from the last). NetlistError when that needs more than MAX_PWL_POINTS corners."""
    pts = [(t + td, v) for t, v in points]
    if r is None:
        return pts
    k0 = next(k for k, (t, _) in enumerate(points) if t == r)
    seg = points[k0:]
    period = points[-1][0] - r
    reps = math.ceil(max(until - td - points[-1][0], 0.0) / period) + 1
    if reps * len(seg) > MAX_PWL_POINTS:
        raise NetlistError(f"{where}: PWL r={r:g} repeats {reps} times up to {until:g} s, more than "
                           f"{MAX_PWL_POINTS} corners")
    for n in range(1, reps + 1):
        start = r + n * period + td
        for j, (t, v) in enumerate(seg):
            if j == 0 and v == pts[-1][1]:
                continue          # the repeated part starts where the previous one ended
            # the times never decrease, also where two roundings of the same instant meet
            pts.append((max(start + (t - r), pts[-1][0]), v))
    return pts


def expand_repeats(nl: Netlist, until: float) -> None:
    """(Re)build every repeating/delayed PWL source of ``nl`` (``Component.meta["pwl"]``, set by the reader) over
    [0, ``until``] s; ``Netlist.meta["wave_until"]`` records the horizon (a later, longer run must call this
    again: circuitqp transient does for ``--stop``)."""
    for c in nl.components:
        rep = (c.meta or {}).get("pwl")
        if rep is not None:
            c.wave = ("PWL", pwl_points(rep["points"], rep.get("r"), rep.get("td", 0.0), until,
                                        rep.get("where", c.name)))
    nl.meta["wave_until"] = float(until)


# ============================================================================================ reader
def read_spice(text_or_path: str, readout: bool = True, base_dir: str | None = None) -> Netlist:
    """Parse SPICE text (or a file path) into a Netlist (see the module docstring). When reading a file ``X.cir``
    and ``X.readout.json`` exists beside it, the readout map is attached (``readout=False`` skips it).
    ``.include`` paths are relative to the deck's folder (text input: ``base_dir``, default the working folder).
    Raises NetlistError naming the file and line."""
    path = None
    text_or_path = str(text_or_path)
    if "\n" not in text_or_path and len(text_or_path) < 4096 and os.path.exists(text_or_path):
        path = text_or_path
        text = _read_file(path, path)
    else:
        text = text_or_path
    src = path or "<netlist>"
    base = os.path.dirname(os.path.abspath(path)) if path else os.path.abspath(base_dir or os.getcwd())
    key = (os.path.realpath(path), None) if path else ("<netlist>", None)
    lines = _expand(_logical_lines(text, src, title=True), base, 0, (key,))
    names = _Names()
    nl = Netlist(title="spice")
    ctx = _Ctx(nl, names, {}, Evaluator(), set())
    body = []
    pending_params = []
    k = 0
    # pass 1: title, subcircuit definitions, control blocks, .param/.func/.global (global scope)
    while k < len(lines):
        line = lines[k]
        s = line.text
        low = s.lower()
        first = low.split()[0] if low.split() else ""
        if low.startswith("__title__"):
            nl.title = safe_text(s[len("__TITLE__ "):], 200, fallback="spice")
        elif first == ".control":
            k += 1
            while k < len(lines) and lines[k].text.lower().split()[0] != ".endc":
                _control_line(nl, lines[k])
                k += 1
            if k >= len(lines):
                raise NetlistError(f"{line.where}: .control without .endc")
        elif first == ".endc":
            raise NetlistError(f"{line.where}: .endc without .control")
        elif first == ".subckt":
            k = _collect_subckt(lines, k, ctx.subckts, (ctx.subckts,))
        elif first == ".ends":
            raise NetlistError(f"{line.where}: .ends without .subckt")
        elif first in (".param", ".params"):
            pending_params.append((line, _assignments(s.split(None, 1)[1] if len(s.split()) > 1 else "",
                                                      line.where)))
        elif first == ".func":
            _define_func(ctx.ev, s, line.where)
        elif first == ".global":
            ctx.globals.update(t.lower() for t in s.split()[1:])
        elif first == ".end":
            break
        else:
            body.append(line)
        k += 1
    for line, pairs in pending_params:
        for name, expr in pairs:
            if name in ("time", "temper", "hertz"):
                raise NetlistError(f"{line.where}: {name} is a reserved name, not a parameter")
            ctx.ev.params[name] = ctx.ev.evaluate(expr, line.where)
    # pass 2: cards
    for line in body:
        _card(ctx, line, prefix="", netmap=None, depth=0, ev=ctx.ev)
    _check_couplings(ctx)
    if any("pwl" in (c.meta or {}) for c in nl.components):
        stops = [a["stop"] for a in nl.analyses if a.get("type") == "tran"]
        if stops:
            expand_repeats(nl, max(stops))
    if names.orig:
        nl.meta["net_names"] = dict(names.orig)
    if ctx.ev.params:
        nl.meta["params"] = dict(ctx.ev.params)
    infer_roles(nl)
    if path and readout and os.path.exists(readout_path(path)):
        nl.readout, raw = _read_readout(readout_path(path), names)
        _untrim(nl, raw.get("diode_trim"), readout_path(path), names)
    return nl


def _untrim(nl: Netlist, trim, where: str, names: "_Names") -> None:
    """Undo the row-source diode-drop trim a deck written by circuitqp carries (``"diode_trim"`` of its readout
    map, {V card: dV}): the IR holds the ideal source values plus ``meta["diode_trim"]``, exactly as synthesized,
    so the native engine (ideal switches for near-ideal diodes) answers the QP and the SPICE writer adds the trim
    back for ngspice. NetlistError when the map names a source that is not a DC V card of the deck."""
    if trim is None:
        return
    if not isinstance(trim, dict):
        raise NetlistError(f"{where}: diode_trim must be an object {{source: volts}}")
    out = {}
    for raw_name, dv in trim.items():
        name = str(raw_name)
        hits = [c for c in nl.components if c.name.lower() == name.lower()
                or str((c.meta or {}).get("spice_name", "")).lower() == name.lower()]
        if len(hits) != 1 or hits[0].kind != "V" or hits[0].wave is not None:
            raise NetlistError(f"{where}: diode_trim names {safe_text(name)!r}, which is not one DC voltage source "
                               f"of the deck")
        try:
            v = float(dv)
        except (TypeError, ValueError):
            raise NetlistError(f"{where}: diode_trim of {safe_text(name)!r} is not a number") from None
        if not math.isfinite(v) or abs(v) > 1.0:
            raise NetlistError(f"{where}: diode_trim of {safe_text(name)!r} = {v!r} V is not a diode drop")
        c = hits[0]
        c.value = float(c.value or 0.0) - v
        out[c.name] = v
    nl.meta["diode_trim"] = out


def _read_readout(p: str, names: "_Names | None" = None) -> tuple:
    """(Readout, raw JSON dict) of the readout map ``p``; node names go through the deck's net-name map (a net the
    reader renamed, e.g. ``@sum`` -> ``_sum``, is read under its new name)."""
    try:
        with open(p, encoding="utf-8") as fh:
            d = json.load(fh)
        if not isinstance(d, dict):
            raise ValueError("top level must be an object with nodes, matrix, offset")
        if names is not None and isinstance(d.get("nodes"), list):
            d = dict(d, nodes=[names.map.get(str(n).lower(), n) if isinstance(n, str) else n for n in d["nodes"]])
        return Readout.from_json(d), d
    except NetlistError as exc:
        raise NetlistError(f"{p}: {exc}") from None
    except (ValueError, KeyError, TypeError, RecursionError, OSError) as exc:
        raise NetlistError(f"{p}: not a readout map ({type(exc).__name__}: {str(exc)[:200]})") from None


MAX_SUBCKT_NESTING = 20


def _collect_subckt(lines: list, k: int, into: dict, scope: tuple, level: int = 0) -> int:
    """Read the ``.subckt`` definition starting at ``lines[k]`` into ``into`` (name -> (pins, body lines, the
    .subckt line, parameter defaults, lookup scope)); definitions nested inside it are local to it (SPICE3 scoping:
    visible to its body and to definitions nested deeper). Returns the index of its ``.ends`` line."""
    line = lines[k]
    toks = line.text.split()
    if len(toks) < 2:
        raise NetlistError(f"{line.where}: .subckt needs a name")
    if level > MAX_SUBCKT_NESTING:
        raise NetlistError(f"{line.where}: .subckt definitions nested more than {MAX_SUBCKT_NESTING} deep")
    sname = toks[1].lower()
    head, _, ptext = _split_params(line.text)
    pins = [t.lower() for t in head.split()[1:]]
    local = {}
    inner_scope = (local,) + scope
    inner = []
    k += 1
    while k < len(lines):
        low = lines[k].text.lower().split()
        first = low[0] if low else ""
        if first == ".ends":
            if len(low) > 1 and low[1] != sname:
                raise NetlistError(f"{lines[k].where}: .ends {low[1]} closes .subckt {sname} "
                                   f"(opened at {line.where})")
            break
        if first == ".subckt":
            k = _collect_subckt(lines, k, local, inner_scope, level + 1)
        elif first in (".end", ".control", ".endc"):
            raise NetlistError(f"{lines[k].where}: {first} inside .subckt {sname} (opened at {line.where}; "
                               "missing .ends?)")
        else:
            inner.append(lines[k])
        k += 1
    if k >= len(lines):
        raise NetlistError(f"{line.where}: .subckt {sname} without .ends")
    if sname in into:
        raise NetlistError(f"{line.where}: .subckt {sname} defined twice (first at {into[sname][2].where})")
    into[sname] = (pins, inner, line, _assignments(ptext, line.where), inner_scope)
    return k


def _split_params(s: str) -> tuple:
    """``.subckt NAME pins... [params:] a=1 b=2`` -> ("NAME pins...", "", "a=1 b=2")."""
    rest = s.split(None, 1)[1] if len(s.split()) > 1 else ""
    rest = re.sub(r"(?i)\bparams:\s*", " ", rest)
    m = re.search(r"[A-Za-z_][A-Za-z0-9_]*\s*=", rest)
    if not m:
        return rest, "", ""
    return rest[:m.start()], "", rest[m.start():]


def _define_func(ev: Evaluator, s: str, where: str) -> None:
    m = re.match(r"^\.func\s+([A-Za-z_][A-Za-z0-9_]*)\s*\(([^()]*)\)\s*=?\s*(.+)$", s.strip(), re.I)
    if not m:
        raise NetlistError(f"{where}: expected .func NAME(ARGS) {{EXPR}}")
    body = m.group(3).strip()
    if body.startswith("{") and body.endswith("}") or body.startswith("'") and body.endswith("'"):
        body = body[1:-1]
    args = [a.strip() for a in m.group(2).split(",") if a.strip()]
    ev.define_func(m.group(1), args, body, where)


def _tran(toks: list, where: str, ev: Evaluator) -> dict:
    """``tran step stop [tstart [tmax]] [uic]`` (toks without the card name)."""
    vals, uic = [], False
    for t in toks:
        if t.lower() == "uic":
            uic = True
        else:
            vals.append(_value(t, ev, where))
    if len(vals) < 2:
        raise NetlistError(f"{where}: .tran needs step and stop times")
    if len(vals) > 4:
        raise NetlistError(f"{where}: .tran takes step stop [tstart [tmax]] [uic], got {len(vals)} numbers")
    step, stop = vals[0], vals[1]
    start = vals[2] if len(vals) > 2 else 0.0
    tmax = vals[3] if len(vals) > 3 else None
    if not all(math.isfinite(v) for v in vals):
        raise NetlistError(f"{where}: .tran times must be finite, got {' '.join(f'{v:g}' for v in vals)}")
    if step <= 0:
        hint = (" (LTspice's '.tran 0 STOP ...' leaves the step to the simulator; ngspice and circuitqp need the "
                "output step: .tran STEP STOP [TSTART [TMAX]])") if step == 0 else ""
        raise NetlistError(f"{where}: .tran step must be > 0, got {step:g}{hint}")
    if start < 0:
        raise NetlistError(f"{where}: .tran tstart must be >= 0, got {start:g}")
    if stop <= start:
        raise NetlistError(f"{where}: .tran stop {stop:g} must be after the start {start:g}")
    if tmax is not None and tmax <= 0:
        raise NetlistError(f"{where}: .tran tmax must be > 0, got {tmax:g}")
    a = {"type": "tran", "step": step, "stop": stop, "start": start, "uic": uic}
    if tmax:
        a["tmax"] = tmax
    return a


def _control_line(nl: Netlist, line: _Line) -> None:
    """A line inside ``.control`` ... ``.endc``: ``tran``/``op`` become analyses; nothing is ever executed."""
    toks = line.text.split()
    cmd = toks[0].lower()
    if cmd == "tran":
        nl.analyses.append(_tran(toks[1:], line.where, Evaluator()))
    elif cmd == "op":
        nl.analyses.append({"type": "op"})


def _vassign(toks: list, where: str, card: str, net) -> dict:
    """``V(node)=value ...`` pairs."""
    out, i = {}, 0
    while i < len(toks):
        if (toks[i].upper() == "V" and i + 5 < len(toks) and toks[i + 1] == "(" and toks[i + 3] == ")"
                and toks[i + 4] == "="):
            out[net(toks[i + 2])] = parse_number(toks[i + 5], where)
            i += 6
        else:
            raise NetlistError(f"{where}: {card} expects V(node)=value, got {toks[i]!r}")
    return out


def _card(ctx: _Ctx, line: _Line, prefix: str, netmap, depth: int, ev: Evaluator):
    nl, names = ctx.nl, ctx.names
    where = line.where
    s = _substitute(line.text, ev, where)
    toks = _tokens(s)
    if not toks:
        return
    head = toks[0]
    low = head.lower()

    def net(raw):
        key = raw.lower()
        if key in ("0", "gnd", "gnd!"):
            return GROUND
        if netmap is not None:
            if key in netmap:
                return netmap[key]
            if key in ctx.globals:
                return names.net(key)
            return names.net(prefix + key)
        return names.net(key)

    def cname(kind, raw):
        nm = raw if _SAFE.match(raw) else kind + re.sub(r"[^A-Za-z0-9_]", "_", raw[1:])
        if nm[0].upper() != kind:
            nm = kind + nm
        if prefix:
            nm = f"{kind}{prefix}{nm[1:]}"
        if nm.upper() in nl._names:
            raise NetlistError(f"{where}: duplicate element name {raw!r}")
        return nm

    if low.startswith("."):
        if depth and low not in (".model", ".param", ".params"):
            return      # other control cards inside a subcircuit definition are ignored
        if low == ".op":
            nl.analyses.append({"type": "op"})
        elif low == ".tran":
            nl.analyses.append(_tran(toks[1:], where, ev))
        elif low in (".options", ".option", ".opt"):
            rest = toks[1:]
            i = 0
            while i < len(rest):
                if i + 2 < len(rest) + 1 and i + 1 < len(rest) and rest[i + 1] == "=":
                    if i + 2 >= len(rest):
                        raise NetlistError(f"{where}: option {rest[i]} has no value")
                    key = safe_name(rest[i]).lower()
                    try:
                        nl.options[key] = parse_number(rest[i + 2], where)
                    except NetlistError:
                        nl.options[key] = safe_name(rest[i + 2]).lower()
                    i += 3
                else:
                    nl.options[safe_name(rest[i]).lower()] = 1
                    i += 1
        elif low == ".model":
            if len(toks) < 3:
                raise NetlistError(f"{where}: .model needs a name and a type")
            mname, mtype = safe_name(toks[1]).lower(), toks[2].upper()
            if mtype != "D":
                raise NetlistError(f"{where}: model type {toks[2]} is not supported (only D)")
            if mname in nl.models and not depth:
                raise NetlistError(f"{where}: .model {mname} defined twice")
            nl.models[mname] = ("D", _params(toks[3:], where, ev))
            nl.meta.setdefault("model_where", {})[mname] = where
        elif low in (".param", ".params"):     # inside a subcircuit: local parameters (the scope is ``ev``)
            for name, expr in _assignments(line.text.split(None, 1)[1] if len(line.text.split()) > 1 else "",
                                           where):
                ev.params[name] = ev.evaluate(expr, where)
        elif low in _IGNORED:
            return
        elif low == ".temp":
            vals = [_value(t, ev, where) for t in toks[1:]]
            if len(vals) != 1 or vals[0] != NOMINAL_TEMP:
                raise NetlistError(f"{where}: .temp {' '.join(toks[1:])}: only the nominal {NOMINAL_TEMP:g} C is "
                                   "supported (device temperature dependence is not modelled)")
        elif low == ".nodeset":
            nl.meta.setdefault("nodeset", {}).update(_vassign(toks[1:], where, ".nodeset", net))
        elif low == ".ic":
            nl.meta.setdefault("ic", {}).update(_vassign(toks[1:], where, ".ic", net))
        elif low in (".include", ".inc", ".lib"):
            raise NetlistError(f"{where}: {low} inside a subcircuit is not supported")
        else:
            raise NetlistError(f"{where}: unknown control card {head}")
        return
    kind = head[0].upper()
    spec = KIND.get(kind)
    if spec is None:
        raise NetlistError(f"{where}: element {head!r} (kind {kind}) is not supported "
                           f"({', '.join(KIND)})")
    # the card syntax of each kind comes from the per-kind table (circuitqp.netlist.ir.KIND)
    _ELEMENTS[spec.syntax](ctx, line, s, toks, prefix, net, cname, depth, ev, kind, head, where)


def _source_card(ctx, line, s, toks, prefix, net, cname, depth, ev, kind, head, where):
    if len(toks) < 3:
        raise NetlistError(f"{where}: source {head} needs two nodes")
    dc, wave = _source(toks[3:], where, ev)
    meta = {}
    if wave is not None and wave[0] == "PWL" and len(wave) == 3:   # PWL with r=/td=: expanded once the stop is known
        meta["pwl"] = {"points": list(wave[1]), "r": wave[2].get("r"), "td": wave[2].get("td", 0.0),
                       "where": where}
        wave = ("PWL", [(t + meta["pwl"]["td"], v) for t, v in wave[1]])
    ctx.nl.add(Component(kind, cname(kind, head), (net(toks[1]), net(toks[2])), dc, wave=wave, meta=meta))


def _diode_card(ctx, line, s, toks, prefix, net, cname, depth, ev, kind, head, where):
    if len(toks) < 4:
        raise NetlistError(f"{where}: diode {head} needs anode, cathode and a model name")
    extra = [t for t in toks[4:] if t.lower() != "off"]
    if extra:
        raise NetlistError(f"{where}: diode {head}: unexpected {' '.join(extra)!r} (area and instance "
                           "parameters are not supported)")
    # "where" (file:line) lets the device model name this card when it refuses the diode's .model
    ctx.nl.add(Component("D", cname("D", head), (net(toks[1]), net(toks[2])), model=safe_name(toks[3]).lower(),
                         meta={"where": where}))


def _controlled_card(ctx, line, s, toks, prefix, net, cname, depth, ev, kind, head, where):
    if len(toks) < 6:
        raise NetlistError(f"{where}: {kind} element {head} needs four nodes and a gain")
    if toks[3].upper() in ("POLY", "VALUE", "TABLE") or toks[5].upper() in ("POLY",):
        raise NetlistError(f"{where}: nonlinear controlled source {head} is not supported")
    if len(toks) > 6:
        raise NetlistError(f"{where}: {head}: unexpected {' '.join(toks[6:])!r} after the gain")
    val = _value(toks[5], ev, where)
    ctx.nl.add(Component(kind, cname(kind, head), tuple(net(t) for t in toks[1:5]), val))


def _passive_card(ctx, line, s, toks, prefix, net, cname, depth, ev, kind, head, where):
    _passive(ctx, toks, where, kind, head, net, cname, ev)


def _instance_card(ctx, line, s, toks, prefix, net, cname, depth, ev, kind, head, where):
    _instance(ctx, line, s, toks, prefix, net, depth, ev)


def _coupling_card(ctx, line, s, toks, prefix, net, cname, depth, ev, kind, head, where):
    """``Kname Lname1 Lname2 k``: mutual inductance; the inductors are named as their cards are (the subcircuit
    prefix applies) and checked once every card is read (:func:`_check_couplings`)."""
    if len(toks) != 4:
        raise NetlistError(f"{where}: mutual inductance {head} needs two inductor names and a coupling "
                           f"coefficient (K1 L1 L2 0.9), got {len(toks) - 1} fields")
    refs = []
    for raw in toks[1:3]:
        if raw[0].upper() != "L":
            raise NetlistError(f"{where}: {head} couples inductors (L elements); {raw!r} is not one")
        nm = raw if _SAFE.match(raw) else "L" + re.sub(r"[^A-Za-z0-9_]", "_", raw[1:])
        refs.append(f"L{prefix}{nm[1:]}" if prefix else nm)
    if refs[0].upper() == refs[1].upper():
        raise NetlistError(f"{where}: {head} couples {toks[1]} with itself")
    k = _value(toks[3], ev, where)
    if not -1.0 <= k <= 1.0:
        raise NetlistError(f"{where}: {head}: coupling coefficient {k:g} must satisfy |k| <= 1")
    comp = ctx.nl.add(Component("K", cname("K", head), (), k, meta={"refs": tuple(refs)}))
    ctx.couplings.append((comp, where))


def _ref_name(raw: str, prefix: str) -> str:
    """The IR name of an element named on another card (K's inductors, F/H's controller): mapped like its own card's
    name (:func:`_card` ``cname``), the subcircuit prefix included."""
    nm = raw if _SAFE.match(raw) else raw[0] + re.sub(r"[^A-Za-z0-9_]", "_", raw[1:])
    return f"{nm[0].upper()}{prefix}{nm[1:]}" if prefix else nm


_CONTROLLERS = ("V", "L", "E", "H")     # elements with a branch-current unknown (ngspice's CKTfndBranch)


def _ccsource_card(ctx, line, s, toks, prefix, net, cname, depth, ev, kind, head, where):
    """``Fname n+ n- Vctrl gain`` (CCCS) / ``Hname n+ n- Vctrl transresistance`` (CCVS); the controller is named as
    its own card is and checked after the last card (:func:`_check_couplings`)."""
    what = "current gain" if kind == "F" else "transresistance (ohm)"
    if len(toks) > 3 and toks[3].upper() in ("POLY", "VALUE", "TABLE"):
        raise NetlistError(f"{where}: nonlinear controlled source {head} ({toks[3]}) is not supported")
    if len(toks) != 5:
        raise NetlistError(f"{where}: {kind} element {head} needs two nodes, a controlling element and a {what} "
                           f"({kind}1 out 0 Vsense 2), got {len(toks) - 1} fields")
    ctrl = toks[3]
    if ctrl[0].upper() not in _CONTROLLERS:
        raise NetlistError(f"{where}: {head}: controlling element {ctrl!r} must be a voltage source (or L, E, H: an "
                           "element whose branch current is an unknown)")
    val = _value(toks[4], ev, where)
    comp = ctx.nl.add(Component(kind, cname(kind, head), (net(toks[1]), net(toks[2])), val,
                                meta={"refs": (_ref_name(ctrl, prefix),)}))
    ctx.controlled.append((comp, where))


def _check_couplings(ctx) -> None:
    """Every K names two inductors of the deck, and no pair is coupled twice; every F/H names a V/L/E/H element of
    the deck (NetlistError with file:line)."""
    for comp, where in ctx.controlled:
        r = comp.meta["refs"][0]
        if r not in ctx.nl:
            raise NetlistError(f"{where}: {comp.name}: no controlling element named {r}")
        if ctx.nl[r].kind not in _CONTROLLERS:
            raise NetlistError(f"{where}: {comp.name}: {r} carries no branch current (use a V, L, E or H element)")
    seen = {}
    for comp, where in ctx.couplings:
        for r in comp.meta["refs"]:
            if r not in ctx.nl:
                raise NetlistError(f"{where}: {comp.name}: no inductor named {r}")
            if ctx.nl[r].kind != "L":
                raise NetlistError(f"{where}: {comp.name}: {r} is not an inductor")
        pair = frozenset(r.upper() for r in comp.meta["refs"])
        if pair in seen:
            raise NetlistError(f"{where}: {comp.name} couples {' and '.join(comp.meta['refs'])} again "
                               f"(already coupled at {seen[pair]})")
        seen[pair] = where


# card parsers by KindSpec.syntax
_ELEMENTS = {"passive": _passive_card, "source": _source_card, "diode": _diode_card,
             "controlled": _controlled_card, "instance": _instance_card, "coupling": _coupling_card,
             "ccsource": _ccsource_card}


_PASSIVE_KEYS = {"ic", "m", "scale", "tc", "tc1", "tc2", "temp", "dtemp", "r", "c", "l"}


def _passive(ctx, toks, where, kind, head, net, cname, ev):
    nl = ctx.nl
    if len(toks) < 4:
        raise NetlistError(f"{where}: {kind} element {head} needs two nodes and a value")
    rest = toks[3:]
    if len(rest) >= 3 and rest[1] == "=" and rest[0].lower() == kind.lower():    # R1 a b r=1k
        rest = [rest[2]] + rest[3:]
    val = _value(rest[0], ev, where)
    kw, i = {}, 1
    while i < len(rest):
        key = rest[i].lower()
        if i + 2 < len(rest) + 1 and i + 1 < len(rest) and rest[i + 1] == "=" and key in _PASSIVE_KEYS:
            if i + 2 >= len(rest):
                raise NetlistError(f"{where}: {head}: {rest[i]} has no value")
            vals = [_value(rest[i + 2], ev, where)]
            i += 3
            if key == "tc":      # tc=tc1[,tc2]
                while i < len(rest) and _NUM.match(rest[i]):
                    vals.append(_value(rest[i], ev, where))
                    i += 1
            if key in kw:
                raise NetlistError(f"{where}: {head}: {key} given twice")
            kw[key] = vals
        else:
            raise NetlistError(f"{where}: unexpected token {rest[i]!r} on {head}")
    if ("temp" in kw or "dtemp" in kw) and any(k in kw for k in ("tc", "tc1", "tc2")) and \
            (kw.get("dtemp", [0.0])[0] != 0.0 or kw.get("temp", [NOMINAL_TEMP])[0] != NOMINAL_TEMP):
        raise NetlistError(f"{where}: {head}: temperature coefficients away from the nominal "
                           f"{NOMINAL_TEMP:g} C are not modelled")
    m = kw.get("m", [1.0])[0]
    if m <= 0:
        raise NetlistError(f"{where}: {head}: multiplier m = {m:g} must be > 0")
    scale = kw.get("scale", [1.0])[0]
    if scale <= 0:
        raise NetlistError(f"{where}: {head}: scale = {scale:g} must be > 0")
    val = val * scale
    val = val / m if kind in ("R", "L") else val * m
    meta = {}
    if "ic" in kw:
        if kind == "R":
            raise NetlistError(f"{where}: {head}: IC= applies to C and L only")
        meta["ic"] = kw["ic"][0]
    if kind == "R" and val < 0:
        # a negative resistor is the negative conductance G a b a b -1/|R| (the IR's form, see netlist.ir)
        a, b = net(toks[1]), net(toks[2])
        name = cname("G", "G" + head)
        nl.add(Component("G", name, (a, b, a, b), 1.0 / val, meta={"spice_name": head, "spice_card": "R"}))
        return
    if val == 0:
        raise NetlistError(f"{where}: {head} value is 0" + (" (a zero resistor: use a 0 V source)"
                                                            if kind == "R" else ""))
    if val < 0:
        raise NetlistError(f"{where}: {head} value must be > 0, got {val:g} (negative {kind} is not supported)")
    nl.add(Component(kind, cname(kind, head), (net(toks[1]), net(toks[2])), val, meta=meta))


def _instance(ctx, line, s, toks, prefix, net, depth, ev):
    where = line.where
    head = toks[0]
    if depth > 20:
        raise NetlistError(f"{where}: subcircuits nested more than 20 deep")
    # split "X1 a b sub [params:] r=2k" into connections + name and the overrides
    rest = s.split(None, 1)[1] if len(s.split()) > 1 else ""
    rest = re.sub(r"(?i)\bparams:\s*", " ", rest)
    m = re.search(r"[A-Za-z_][A-Za-z0-9_]*\s*=", rest)
    over = _assignments(rest[m.start():], where) if m else []
    plain = [t for t in _tokens(rest[:m.start()] if m else rest) if t not in ("(", ")")]
    if not plain:
        raise NetlistError(f"{where}: instance {head} needs nodes and a subcircuit name")
    sname = plain[-1].lower()
    found = next((sc[sname] for sc in ctx.scope if sname in sc), None)
    if found is None:
        raise NetlistError(f"{where}: subcircuit {plain[-1]!r} is not defined")
    pins, inner, defline, defaults, scope = found
    conn = plain[:-1]
    if len(conn) != len(pins):
        raise NetlistError(f"{where}: {head} connects {len(conn)} nodes, {sname} has {len(pins)} pins")
    known = {n for n, _ in defaults}
    given = {}
    for name, expr in over:
        if name not in known:
            raise NetlistError(f"{where}: {head}: subcircuit {sname} has no parameter {name!r}")
        given[name] = ev.evaluate(expr, where)     # overrides are evaluated in the caller's scope
    local = {}
    for name, expr in defaults:                    # defaults may use earlier parameters (overridden or not)
        local[name] = given[name] if name in given else ev.child(local).evaluate(expr, defline.where)
    inner_ev = ev.child(local)
    inst = re.sub(r"[^a-z0-9_]", "_", head.lower())
    mp = {p: net(c) for p, c in zip(pins, conn)}
    outer, ctx.scope = ctx.scope, scope        # names in the body resolve in the definition's scope
    try:
        for ln2 in inner:
            _card(ctx, ln2, prefix=f"{prefix}{inst}_", netmap=mp, depth=depth + 1, ev=inner_ev)
    finally:
        ctx.scope = outer


_ROLE_PATTERNS = [("R", re.compile(r"^RS(\d+)_"), "star"), ("D", re.compile(r"^DR(\d+)$"), "diode"),
                  ("V", re.compile(r"^VIN(\d+)$"), "rowsrc"), ("R", re.compile(r"^RB(\d+)$"), "branch")]


def infer_roles(nl: Netlist) -> None:
    """Restore the QP-array roles that SPICE text does not carry, from circuitqp's element names (RS<i>_<node>
    star, DR<i> row diode, VIN<i> row source, RB<k> shaping branch) and from the negative-resistor form
    ``G a b a b -g`` (role "negres")."""
    for c in nl.components:
        if c.role:
            continue
        if c.kind == "G" and c.value is not None and c.value < 0 and c.nodes[:2] == c.nodes[2:]:
            c.role = "negres"
            m = re.match(r"^GN(\d+)$", c.name)
            if m:
                c.meta.setdefault("row", int(m.group(1)))
            continue
        for kind, pat, role in _ROLE_PATTERNS:
            m = pat.match(c.name)
            if c.kind == kind and m:
                c.role = role
                c.meta.setdefault("branch" if role == "branch" else "row", int(m.group(1)))
                break
