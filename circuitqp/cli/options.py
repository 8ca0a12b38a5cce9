"""Shared option groups and validated option types (argparse ``type=`` callables).

Every type rejects NaN/Inf and out-of-range values with a message; argparse prefixes it with the option
(``argument --timeout: must be > 0 s, got '0'``) and the command exits 2 before any work. Physical quantities
accept SPICE engineering suffixes (``1u``, ``2.5meg``, ``10k``) through :func:`circuitqp.units.parse_quantity`.
"""
from __future__ import annotations

import argparse
import math
import re


# ------------------------------------------------------------------------------------------------ parsing
def parse_quantity(text: str, what: str = "value") -> float:
    """Float from ``text`` with optional SPICE suffix; ValueError-family error naming ``what`` otherwise."""
    s = str(text).strip()
    try:
        return float(s)           # plain numbers (and 'nan'/'inf', rejected by the range checks)
    except ValueError:
        pass
    from circuitqp.units import parse_quantity as _pq     # engineering suffixes (1u, 2.5meg, 10k)
    return float(_pq(s, what))


_QUANTITY = re.compile(r"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?(meg|mil|[tgkmunpf])?([a-z%]*)$", re.I)
_UNIT_WORDS = {"ohm": ("ohm", "ohms"), "v": ("v",), "s": ("s",), "f": ("f",), "hz": ("hz",), "a": ("a",),
               "h": ("h",)}


def _unit_ok(text: str, unit: str) -> bool:
    """Letters after the number and its scale suffix are a unit: the option's own (its base unit: ``pF`` -> F)
    when it declares one, else any of ohm, V, s, F, Hz, A, H (SPICE would ignore any letters: ``2min`` would read
    as 2 ms, ``1x`` as 1)."""
    m = _QUANTITY.match(str(text).strip())
    if m is None or not m.group(2):
        return True
    word = m.group(2).lower()
    base = unit.lower()
    if base[1:] in _UNIT_WORDS and base[:1] in "pnumk":
        base = base[1:]
    if base in _UNIT_WORDS:
        return word in _UNIT_WORDS[base]
    return any(word in words for words in _UNIT_WORDS.values())


def _num(text, unit: str, integer: bool = False):
    if integer:
        try:
            return int(str(text).strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"need an integer, got {text!r}") from None
    try:
        v = parse_quantity(text)
    except Exception:   # noqa: BLE001 - any parse failure is the same user mistake
        raise argparse.ArgumentTypeError(f"need a number{f' ({unit})' if unit else ''}, e.g. 1e-6 or 1u; "
                                         f"got {text!r}") from None
    if not _unit_ok(text, unit):
        raise argparse.ArgumentTypeError(f"{text!r}: unknown unit after the number (scale suffixes T G MEG K M U N P "
                                         f"F MIL{f', then {unit!r}' if unit else ''}; M is milli, as in SPICE)")
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"need a finite number, got {text!r}")
    return v


def number(lo: float | None = None, hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
           unit: str = "", integer: bool = False):
    """argparse type: finite number (int when ``integer``) in [lo, hi] (open ends when ``lo_open``/``hi_open``)."""
    def conv(text):
        v = _num(text, unit, integer)
        u = f" {unit}" if unit else ""
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo:g}{u}, got {text!r}")
        if hi is not None and (v >= hi if hi_open else v > hi):
            raise argparse.ArgumentTypeError(f"must be {'<' if hi_open else '<='} {hi:g}{u}, got {text!r}")
        return v
    conv.__name__ = "integer" if integer else "number"
    return conv


finite = number()
positive = number(0.0, lo_open=True)
nonnegative = number(0.0)
seconds = number(0.0, lo_open=True, unit="s")
count = number(1, integer=True)            # >= 1
nonneg_int = number(0, integer=True)
seed = number(0, integer=True)


class TranAction(argparse.Action):
    """``--tran STEP STOP`` (s): two finite numbers with 0 < STEP < STOP; stored as (step, stop)."""

    def __init__(self, option_strings, dest, **kw):
        kw.setdefault("nargs", 2)
        kw.setdefault("metavar", ("STEP", "STOP"))
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        try:
            step, stop = (_num(v, "s") for v in values)
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentError(self, str(exc)) from None
        if not step > 0:
            raise argparse.ArgumentError(self, f"STEP must be > 0 s, got {values[0]!r}")
        if not stop > step:
            raise argparse.ArgumentError(self, f"need 0 < STEP < STOP, got STEP {values[0]!r}, STOP {values[1]!r}")
        setattr(namespace, self.dest, (step, stop))


# ------------------------------------------------------------------------------------------------ groups
def add_synth_options(p: argparse.ArgumentParser) -> None:
    """The synthesis options shared by synth, solve and kicad."""
    g = p.add_argument_group("synthesis")
    g.add_argument("--hessian", choices=["exact", "paper"], default="exact", help="Hessian shaping method")
    g.add_argument("--kappa", type=positive, default=None, help="fixed Hessian scale (exact method)")
    g.add_argument("--d", type=positive, default=None,
                   help="paper method: shaping scale d (default: largest that fits)")
    g.add_argument("--regularize", type=nonnegative, default=0.0, help="add EPS*I to H (for singular H)")
    g.add_argument("--r-min", type=number(0.0, lo_open=True, unit="ohm"), default=None,
                   help="smallest resistor (ohm), default 100")
    g.add_argument("--r-max", type=number(0.0, lo_open=True, unit="ohm"), default=None,
                   help="largest resistor (ohm), default 10meg")
    g.add_argument("--rail", type=number(0.0, lo_open=True, unit="V"), default=None,
                   help="supply rail (V), symmetric, default 2.5")


def check_synth_options(args) -> None:
    """Cross-option checks of :func:`add_synth_options`."""
    from circuitqp.errors import InputError
    if args.r_min is not None and args.r_max is not None and not args.r_min < args.r_max:
        raise InputError(f"--r-min {args.r_min:g} must be smaller than --r-max {args.r_max:g} (ohm)")
    if args.kappa is not None and args.hessian != "exact":
        raise InputError("--kappa applies to --hessian exact")
    if args.d is not None and args.hessian != "paper":
        raise InputError("--d applies to --hessian paper")


def synth_kwargs(args) -> dict:
    """Keyword arguments of :func:`circuitqp.synth.synthesize` from the synthesis options."""
    from circuitqp.synth import ArrayConfig
    kw = {}
    if args.r_min is not None:
        kw["r_min"] = args.r_min
    if args.r_max is not None:
        kw["r_max"] = args.r_max
    if args.rail is not None:
        kw["v_rail"] = args.rail
    return dict(hessian=args.hessian, kappa=args.kappa, d=args.d, config=ArrayConfig(**kw),
                regularize=args.regularize)


def add_timeout(p, default: float, what: str = "ngspice wall-clock limit") -> None:
    p.add_argument("--timeout", type=seconds, default=default, help=f"{what} (s, > 0; default {default:g})")


def check_input_file(path: str, option: str = "input") -> None:
    """The input file exists and is a file (InputError naming it otherwise)."""
    import os

    from circuitqp.errors import ProblemFileError
    if not os.path.exists(path):
        raise ProblemFileError(f"{option} {path!r}: no such file")
    if not os.path.isfile(path):
        raise ProblemFileError(f"{option} {path!r}: not a file")


# ------------------------------------------------------------------------------------------------ board deck
def add_board_options(p: argparse.ArgumentParser) -> None:
    """``synth --realization opamp`` options: the realistic board's deck (circuitqp.board.deck)."""
    g = p.add_argument_group("board deck (--realization opamp)")
    g.add_argument("--realization", choices=["ideal", "opamp"], default="ideal",
                   help="ideal array (default) or the op-amp board: NICs, superdiodes, parasitics")
    g.add_argument("--part", default=None, help="op-amp part of the board (OPA2365 default, TLV9062, ADA4807)")
    g.add_argument("--diodes", choices=["keep", "superdiode"], default=None,
                   help="row diodes: near-ideal diodes as `transient` simulates them (keep, default) or superdiodes")
    g.add_argument("--board-seed", type=seed, default=None,
                   help="draw the part tolerances once with this seed (resistor_tol, nic_mismatch)")
    g.add_argument("--board-tol", type=number(0.0, 100.0, hi_open=True, unit="%"), default=None,
                   help="resistor tolerance for --board-seed (percent, default 1)")
    g.add_argument("--from-rest", action="store_true",
                   help="row sources switch on at t = 0 (a DAC update from rest); needs --tran")
    g.add_argument("--opamp-include", default=None, metavar="FILE",
                   help="write `.include FILE` and call the vendor op-amp model instead of the built-in subckt "
                        "(pins inp inn vcc vee out)")
    g.add_argument("--opamp-subckt", default=None, metavar="NAME",
                   help="subcircuit name in --opamp-include FILE (default: the part name)")


def check_board_options(args) -> None:
    """Cross-option checks of :func:`add_board_options` (InputError naming the option, before any work)."""
    from circuitqp.errors import InputError
    opamp = args.realization == "opamp"
    given = [opt for opt, v in (("--part", args.part), ("--diodes", args.diodes), ("--board-seed", args.board_seed),
                                ("--board-tol", args.board_tol), ("--from-rest", args.from_rest or None),
                                ("--opamp-include", args.opamp_include), ("--opamp-subckt", args.opamp_subckt))
             if v is not None]
    if not opamp and given:
        raise InputError(f"{given[0]} applies to --realization opamp")
    if not opamp:
        return
    from circuitqp.devices.opamp import PARTS
    from circuitqp.board.deck import check_include_path, check_subckt_name
    if args.part is not None and args.part.upper() not in PARTS:
        raise InputError(f"--part {args.part!r}: known op-amps {', '.join(sorted(PARTS))}")
    if args.board_tol is not None and args.board_seed is None:
        raise InputError("--board-tol applies with --board-seed")
    if args.from_rest and getattr(args, "tran", None) is None:
        raise InputError("--from-rest needs --tran STEP STOP")
    if args.opamp_subckt is not None and args.opamp_include is None:
        raise InputError("--opamp-subckt applies with --opamp-include")
    if args.opamp_include is not None:
        check_include_path(args.opamp_include, "--opamp-include")
        check_subckt_name(args.opamp_subckt or (args.part or "OPA2365").upper(), "--opamp-subckt")
