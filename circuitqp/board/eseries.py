"""IEC 60063 preferred-number series (E3 ... E192) and snapping of component values to them.

The tables are the published IEC 60063 values, not the formula ``round(10**(i/N))``: E24 (and its subsets E12, E6,
E3) differs from the formula at 2.7, 3.0, 3.3, 3.6, 3.9, 4.3, 4.7 and 8.2, and E192 at 9.20 (the formula gives 9.19).
E96 and E48 are every second / fourth member of E192 and agree with the formula.
"""
from __future__ import annotations

import bisect
import functools
import math

from circuitqp.errors import InputError, RangeError

_E24 = (10, 11, 12, 13, 15, 16, 18, 20, 22, 24, 27, 30, 33, 36, 39, 43, 47, 51, 56, 62, 68, 75, 82, 91)
_E192 = (
    100, 101, 102, 104, 105, 106, 107, 109, 110, 111, 113, 114, 115, 117, 118, 120, 121, 123, 124, 126, 127, 129,
    130, 132, 133, 135, 137, 138, 140, 142, 143, 145, 147, 149, 150, 152, 154, 156, 158, 160, 162, 164, 165, 167,
    169, 172, 174, 176, 178, 180, 182, 184, 187, 189, 191, 193, 196, 198, 200, 203, 205, 208, 210, 213, 215, 218,
    221, 223, 226, 229, 232, 234, 237, 240, 243, 246, 249, 252, 255, 258, 261, 264, 267, 271, 274, 277, 280, 284,
    287, 291, 294, 298, 301, 305, 309, 312, 316, 320, 324, 328, 332, 336, 340, 344, 348, 352, 357, 361, 365, 370,
    374, 379, 383, 388, 392, 397, 402, 407, 412, 417, 422, 427, 432, 437, 442, 448, 453, 459, 464, 470, 475, 481,
    487, 493, 499, 505, 511, 517, 523, 530, 536, 542, 549, 556, 562, 569, 576, 583, 590, 597, 604, 612, 619, 626,
    634, 642, 649, 657, 665, 673, 681, 690, 698, 706, 715, 723, 732, 741, 750, 759, 768, 777, 787, 796, 806, 816,
    825, 835, 845, 856, 866, 876, 887, 898, 909, 920, 931, 942, 953, 965, 976, 988)

#: Mantissas in [1, 10) per series (floats, exact decimal values).
SERIES = {
    "E3": tuple(v / 10 for v in _E24[::8]),
    "E6": tuple(v / 10 for v in _E24[::4]),
    "E12": tuple(v / 10 for v in _E24[::2]),
    "E24": tuple(v / 10 for v in _E24),
    "E48": tuple(v / 100 for v in _E192[::4]),
    "E96": tuple(v / 100 for v in _E192[::2]),
    "E192": tuple(v / 100 for v in _E192),
}

#: Resistor tolerance (relative) the BOM lists for parts bought in each series (E24 values are stocked as 1 %
#: thick film, E96 as 1 %, E192 as 0.1 % thin film; the IEC "nominal" tolerances 5 %/1 %/0.5 % are looser).
PART_TOLERANCE = {"E3": 0.2, "E6": 0.2, "E12": 0.1, "E24": 0.01, "E48": 0.02, "E96": 0.01, "E192": 0.001}

#: Default purchasable resistor range (ohms), standard 0603 chip resistors.
R_MIN = 1.0
R_MAX = 10e6


class UnknownSeriesError(InputError):
    """The requested E-series is not one of E3, E6, E12, E24, E48, E96, E192."""


class SnapError(RangeError):
    """A value cannot be approximated by the chosen series (or digipot) within the allowed relative error."""


def series_values(series: str) -> tuple:
    """Mantissas (floats in [1, 10)) of ``series`` (case-insensitive, e.g. ``"E96"``)."""
    key = str(series).strip().upper()
    if key not in SERIES:
        raise UnknownSeriesError(f"unknown E-series {series!r}; choose one of {', '.join(SERIES)}")
    return SERIES[key]


def normalize(series: str) -> str:
    """Canonical series name (``"e96"`` -> ``"E96"``); raises :class:`UnknownSeriesError`."""
    series_values(series)
    return str(series).strip().upper()


def decade_values(series: str, vmin: float = R_MIN, vmax: float = R_MAX) -> list:
    """All series values in [vmin, vmax] (ascending), e.g. ohms from 1 to 10 M (a fresh list; the table is
    computed once per (series, vmin, vmax))."""
    return list(_decade_values(normalize(series), float(vmin), float(vmax)))


@functools.lru_cache(maxsize=64)
def _decade_values(series: str, vmin: float, vmax: float) -> tuple:
    mant = series_values(series)
    out = []
    lo = math.floor(math.log10(vmin)) - 1
    hi = math.ceil(math.log10(vmax)) + 1
    for e in range(lo, hi + 1):
        for m in mant:
            v = float(f"{m}e{e}")  # exact decimal -> nearest double, no drift from m * 10**e
            if vmin * (1 - 1e-12) <= v <= vmax * (1 + 1e-12):
                out.append(v)
    return tuple(out)


def worst_case_error(series: str) -> float:
    """Largest relative error of snapping to the nearest member (log-midpoint of the widest gap), e.g. ~0.061 for
    E24 (between 2.4 and 2.7)."""
    mant = list(series_values(series)) + [10.0]
    worst = 0.0
    for a, b in zip(mant[:-1], mant[1:]):
        mid = math.sqrt(a * b)
        worst = max(worst, (mid - a) / mid, (b - mid) / mid)
    return worst


def snap(value: float, series: str, max_rel_error: float | None = None, vmin: float = R_MIN, vmax: float = R_MAX,
         what: str = "value") -> float:
    """Nearest (in ratio) member of ``series`` within [vmin, vmax] to ``value`` (> 0, e.g. ohms).

    ``max_rel_error`` is the allowed ``|snapped - value| / value``; default: the series' worst case, so only values
    outside [vmin, vmax] can fail. Raises :class:`SnapError` naming ``what`` when the nearest member is farther."""
    vals = decade_values(series, vmin, vmax)
    if not (value > 0 and math.isfinite(value)):
        raise SnapError(f"{what}: {value!r} must be a positive finite number to snap to {normalize(series)}")
    i = bisect.bisect_left(vals, value)
    cands = [vals[j] for j in (i - 1, i) if 0 <= j < len(vals)]
    best = min(cands, key=lambda v: abs(math.log(v / value)))
    err = abs(best - value) / value
    tol = worst_case_error(series) * (1 + 1e-9) if max_rel_error is None else max_rel_error
    if err > tol:
        raise SnapError(f"{what}: {value:.6g} has no {normalize(series)} value within {tol:.3g} relative error "
                        f"in [{vmin:g}, {vmax:g}] (nearest {best:.6g}, error {err:.3g})")
    return best


def format_si(value: float, unit: str = "", digits: int = 3) -> str:
    """Engineering notation with an SI prefix: 10200 -> ``"10.2k"``, 1e-7 -> ``"100n"``, 4.7 -> ``"4.7"``."""
    if value == 0 or not math.isfinite(value):
        return f"{value:g}{unit}"
    prefixes = {-15: "f", -12: "p", -9: "n", -6: "u", -3: "m", 0: "", 3: "k", 6: "M", 9: "G"}
    mag = abs(value)
    e3 = int(math.floor(math.log10(mag) / 3)) * 3
    e3 = max(-15, min(9, e3))
    m = float(f"{value / 10 ** e3:.{digits}g}")
    if abs(m) >= 1000 and e3 < 9:  # rounding crossed into the next prefix
        e3 += 3
        m = float(f"{value / 10 ** e3:.{digits}g}")
    return f"{m:g}{prefixes[e3]}{unit}"
