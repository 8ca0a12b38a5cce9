"""Physical quantities written the SPICE way: ``1u``, ``2.5meg``, ``10k``, ``4.7kohm``, ``1e-6``.

    parse_quantity("2.5meg", "--r-max")  ->  2500000.0
    parse_quantity("1u", "--step")       ->  1e-06

Suffixes (case-insensitive): T 1e12, G 1e9, MEG 1e6, K 1e3, M 1e-3 (milli, as in SPICE), U 1e-6, N 1e-9,
P 1e-12, F 1e-15, MIL 25.4e-6; letters after the suffix are a unit and ignored (``10uF``, ``1kohm``). The same
rules as the SPICE reader, which uses :func:`parse_number` from here.
"""
from __future__ import annotations

import math
import re

from circuitqp.errors import InputError, NetlistError

_NUM = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)(meg|mil|[tgkmunpf])?([a-z]*)$", re.I)
_SUFFIX = {"t": 1e12, "g": 1e9, "meg": 1e6, "k": 1e3, "m": 1e-3, "u": 1e-6, "n": 1e-9, "p": 1e-12, "f": 1e-15,
           "mil": 25.4e-6}
_EXP = {"t": 12, "g": 9, "meg": 6, "k": 3, "m": -3, "u": -6, "n": -9, "p": -12, "f": -15}


def parse_number(tok: str, where: str = "") -> float:
    """SPICE number with optional scale suffix (``1k``, ``2.2u``, ``1meg``, ``10mil``); finite, else NetlistError."""
    m = _NUM.match(str(tok).strip())
    if not m:
        raise NetlistError(f"{where}: {tok!r} is not a number")
    mant = m.group(1)
    suf = (m.group(2) or "").lower()
    if suf and suf != "mil" and "e" not in mant.lower():
        val = float(f"{mant}e{_EXP[suf]}")     # exact decimal scaling: 10u -> 1e-05, not 9.999999999999999e-06
    else:
        val = float(mant)
        if suf:
            val *= _SUFFIX[suf]
    if not math.isfinite(val):
        raise NetlistError(f"{where}: {tok!r} is out of the floating-point range")
    return val


class QuantityError(InputError):
    """A number (with optional SPICE suffix) could not be read; the message names the option or field."""


def parse_quantity(text, what: str = "value", allow_inf: bool = False) -> float:
    """Float from ``text`` (a number with an optional SPICE engineering suffix, see the module docstring).

    Raises QuantityError (an InputError) naming ``what`` for anything else, and for NaN or an infinite value
    (``allow_inf=True`` lets ``inf``/``-inf`` through)."""
    if isinstance(text, bool):
        raise QuantityError(f"{what}: {text!r} is not a number")
    if isinstance(text, (int, float)):
        v = float(text)
    else:
        s = str(text).strip()
        if not s:
            raise QuantityError(f"{what}: empty value, need a number such as 1e-6 or 1u")
        if len(s) > 100:
            raise QuantityError(f"{what}: {s[:20]!r}... is not a number (too long)")
        try:
            v = float(s)
        except ValueError:
            try:
                v = parse_number(s, what)
            except NetlistError:
                raise QuantityError(f"{what}: {s!r} is not a number (SPICE suffixes T G MEG K M U N P F MIL are "
                                    "accepted, e.g. 1u, 2.5meg, 10k)") from None
    if math.isnan(v):
        raise QuantityError(f"{what}: NaN is not a value")
    if math.isinf(v) and not allow_inf:
        raise QuantityError(f"{what}: {text!r} is infinite; need a finite number")
    return v
