"""Real part values for a QP circuit, the bill of materials, and the QP error those values cause.

:func:`choose_parts` maps every IR component to the value the board really has:

* resistor ``R``           -> nearest E-series value (:mod:`circuitqp.board.eseries`);
* resistor with ``meta["digipot"]`` -> MCP4251 channel: ``R = R_AB * N / 256 + R_W`` with the smallest
  ``R_AB`` in {5k, 10k, 50k, 100k} that reaches the value (or ``meta["digipot_rab"]``) and the nearest code N;
* negative resistor ``G a b a b -g`` -> negative-impedance converter; its set resistor is matched to the row's
  realized star resistors and built from two series E-series resistors (see :func:`choose_parts`); the realized
  element is ``-1/R_set`` (R1 = R2 matched, op-amp ideal);
* source ``V`` (to ground) -> DAC7578 channel: ``V = VREF * code / 4096 - VREF / 2`` (the circuit's ground is the
  mid-rail VMID = VREF / 2), when ``quantize_sources``;
* diode ``D`` -> ideal (superdiode); ``C``/``L`` -> nearest E12 value (no DC effect).

:func:`snapped_netlist` builds the realized circuit, :func:`qp_error` re-solves both circuits with the ideal
piecewise-linear DC solver (``circuitqp.sim.dc.solve_dc``) and compares the QP variables read out through
``netlist.readout``; :func:`summary` collects it all, :func:`bom_csv` writes the CSV.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import math
import re
from dataclasses import dataclass, field

import numpy as np

from circuitqp.errors import CircuitQPError, InputError
from circuitqp.names import safe_text
from circuitqp.board import eseries
from circuitqp.board.eseries import SnapError, UnknownSeriesError, format_si  # noqa: F401  (re-exported)
from circuitqp.board.footprints import (DAC_BITS, DIGIPOT_RAB, DIGIPOT_RW, DIGIPOT_STEPS, MissingFootprintError)
from circuitqp.netlist.ir import GROUND, KIND, Netlist

BOM_COLUMNS = ("Reference", "Value", "Tolerance", "Footprint", "Kind", "Quantity", "MPN")
DEFAULT_VREF = 5.0
DIGIPOT_TOLERANCE = 0.2   # MCP4251 end-to-end resistance tolerance (firmware calibrates it)
FEEDBACK_TOLERANCE = 0.001
FEEDBACK_R2 = 10e3        # NIC feedback resistor from -IN to the reference terminal (R1 = ratio * R2)


@dataclass
class Realization:
    """How IR component ``name`` is built. ``ideal``/``value`` are in the IR's unit (R: ohm, G: siemens, V: volt,
    C: farad, L: henry; ``None`` for diodes); ``display`` is the part value printed in the BOM and KiCad file."""

    name: str
    part: str
    ideal: float | None
    value: float | None
    display: str
    tolerance: float | None
    extra: dict = field(default_factory=dict)

    @property
    def rel_error(self) -> float:
        """|value - ideal| / |ideal| (0 for exact or value-less parts)."""
        if not self.ideal or self.value is None:
            return 0.0
        return abs(self.value - self.ideal) / abs(self.ideal)


def _is_self_controlled(c) -> bool:
    return c.kind == "G" and c.nodes[0] == c.nodes[2] and c.nodes[1] == c.nodes[3]


def _digipot_setting(r: float, what: str, r_w: float, rab=None, round_up: bool = False,
                     max_rel_error: float | None = None) -> tuple:
    """(rab, code, value) of an MCP4251 rheostat for ``r`` ohm: ``R_WB = R_AB * code / 256 + R_W`` with the smallest
    R_AB that reaches ``r`` (or the given one) and the nearest code (``round_up``: the smallest code with
    R_WB >= r)."""
    options = sorted(DIGIPOT_RAB)
    if rab is not None and float(rab) not in DIGIPOT_RAB:
        raise SnapError(f"{what}: digipot_rab {rab!r} is not an MCP4251 option "
                        f"({', '.join(format_si(o) for o in options)})")
    if rab is None:
        fit = [o for o in options if o + r_w >= r]
        if not fit:
            raise SnapError(f"{what}: {r:.6g} ohm exceeds the largest digipot "
                            f"({format_si(options[-1] + r_w)} ohm including the wiper)")
        rab = fit[0]
    rab = float(rab)
    x = (r - r_w) / rab * DIGIPOT_STEPS
    code = int(math.ceil(x - 1e-9)) if round_up else int(round(x))
    code = min(max(code, 0), DIGIPOT_STEPS)
    value = rab * code / DIGIPOT_STEPS + r_w
    err = abs(value - r) / r
    step = rab / DIGIPOT_STEPS / r
    tol = (step if round_up else 0.5 * step) * (1 + 1e-9) if max_rel_error is None else max_rel_error
    if err > tol:
        raise SnapError(f"{what}: {r:.6g} ohm has no digipot setting within {tol:.3g} relative error "
                        f"(R_AB {format_si(rab)}, nearest code {code} = {value:.6g} ohm, wiper {r_w:g} ohm)")
    return rab, code, value


def _series_pair(target: float, series: str, rmin: float, rmax: float, what: str,
                 max_rel_error: float | None) -> list:
    """One or two ``series`` resistors in series summing to ``target`` ohm or just above it: the largest value
    <= target - rmin plus the smallest value >= the remainder (error <= one step of the small resistor)."""
    vals = eseries.decade_values(series, rmin, rmax)
    for v in vals:
        if abs(v - target) <= 1e-9 * target:
            return [v]
    lower = [v for v in vals if v <= target - rmin]
    if not lower:
        return [eseries.snap(target, series, max_rel_error, rmin, rmax, what=what)]
    a = lower[-1]
    rem = target - a
    upper = [v for v in vals if v >= rem * (1 - 1e-12)]
    if not upper:
        raise SnapError(f"{what}: {target:.6g} ohm cannot be built from two {series} resistors in "
                        f"[{rmin:g}, {rmax:g}] ohm")
    parts = [a, upper[0]]
    err = abs(sum(parts) - target) / target
    if max_rel_error is not None and err > max_rel_error:
        raise SnapError(f"{what}: {target:.6g} ohm has no {series} pair within {max_rel_error:.3g} relative error "
                        f"(best {parts[0]:.6g} + {parts[1]:.6g}, error {err:.3g})")
    return parts


def _centre(g, touch: dict, stiff: set):
    """The row centre a negative resistor compensates: its terminal that is not stiff (source, ground), or, when
    that terminal only joins a series diode, the diode's far terminal; ``None`` when there is none."""
    for t in g.nodes[:2]:
        if t in stiff:
            continue
        others = [x for x in touch.get(t, []) if x is not g]
        if len(others) == 1 and others[0].kind == "D":
            d = others[0]
            t = d.nodes[1] if d.nodes[0] == t else d.nodes[0]
            if t in stiff:
                continue
        if any(x.kind == "R" for x in touch.get(t, [])):
            return t
    return None


@dataclass
class _Ctx:
    """What the per-part builders of :func:`choose_parts` share."""

    snap_r: object
    tol: float
    nlev: int
    vref: float
    dac_bits: int
    quantize_sources: bool
    r_w: float
    digipot_max_rel_error: float | None
    negres: list


def _resistor(c, ctx):
    if c.meta.get("digipot"):
        rab, code, v = _digipot_setting(c.value, f"resistor {c.name}", ctx.r_w, c.meta.get("digipot_rab"),
                                        max_rel_error=ctx.digipot_max_rel_error)
        return Realization(c.name, "digipot", c.value, v, f"{format_si(rab)} code {code}", DIGIPOT_TOLERANCE,
                           {"rab": rab, "code": code, "r_w": ctx.r_w})
    v = ctx.snap_r(c.value, f"resistor {c.name}")
    return Realization(c.name, "resistor", c.value, v, format_si(v), ctx.tol)


def _conductance(c, ctx):
    """A self-controlled G: negative -> NIC (sized after every resistor, see :func:`choose_parts`), positive ->
    a resistor of 1/g; any other G has no part (None)."""
    if not _is_self_controlled(c):
        return None
    if c.value < 0:
        ctx.negres.append(c)
        return None
    if c.value > 0:
        r = ctx.snap_r(1.0 / c.value, f"conductance {c.name}")
        return Realization(c.name, "resistor", c.value, 1.0 / r, format_si(r), ctx.tol, {"ohms": r})
    return None


def _dac(c, ctx):
    if GROUND not in c.nodes[:2] or c.nodes[0] == c.nodes[1]:
        raise MissingFootprintError(f"component {c.name} (kind V, role {c.role or '-'}): a floating "
                                    f"source between {c.nodes[0]} and {c.nodes[1]} cannot be a "
                                    "ground-referenced DAC channel")
    vref, nlev = ctx.vref, ctx.nlev
    sign = 1.0 if c.nodes[1] == GROUND else -1.0
    v = sign * (c.value or 0.0)
    lo, hi = -vref / 2, vref * (nlev - 1) / nlev - vref / 2
    code = int(round((v + vref / 2) / vref * nlev))
    if not ctx.quantize_sources:
        real = v
    elif 0 <= code <= nlev - 1:
        real = code * vref / nlev - vref / 2
    else:
        raise SnapError(f"source {c.name}: {v:.6g} V is outside the DAC range [{lo:.6g}, {hi:.6g}] V "
                        f"around VMID (VREF {vref:g} V); scale the design into the rails")
    code = min(max(code, 0), nlev - 1)
    return Realization(c.name, "dac", c.value or 0.0, sign * real, f"code {code} ({format_si(v)}V)",
                       None, {"code": code, "sign": sign, "vref": vref, "bits": ctx.dac_bits})


def _diode(c, ctx):
    return Realization(c.name, "diode", None, None, "1N4148W", None)


def _reactive(c, ctx):
    unit = KIND[c.kind].unit
    v = eseries.snap(c.value, "E12", 1.0, 1e-15, 1e3, what=f"{c.kind} {c.name}")
    return Realization(c.name, KIND[c.kind].part, c.value, v, format_si(v, unit), 0.1)


# builders by part family (KindSpec.part of circuitqp.netlist.ir.KIND); None (E, I, X) has no PCB part
_PARTS = {"resistor": _resistor, "conductance": _conductance, "dac": _dac, "diode": _diode,
          "capacitor": _reactive, "inductor": _reactive}


def board_rail(nic_ratio: float = 0.1, vref: float = DEFAULT_VREF, margin: float = 0.02) -> float:
    """Array rail (V, ``synth.ArrayConfig.v_rail``) that keeps the board inside its analog window VMID +- vref/2:
    a NIC's op-amp output swings to ``V_port + ratio (V_port - V_ref)``, ``rail (1 + ratio)`` for a port at the
    rail and its reference at VMID, so the rail is ``vref/2 / (1 + ratio)`` less ``margin`` (relative; op-amp
    output swing, DAC code): 2.227 V for the default ratio 0.1 (2.5 V / 1.1 x 0.98). A port and a reference of
    opposite signs can still swing further (up to ``rail (1 + 2 ratio)``); :func:`summary` checks the real
    operating point (``window``). ``circuitqp kicad`` synthesizes with this rail unless ``--rail`` is given."""
    return float(vref) / 2 / (1 + float(nic_ratio)) * (1 - float(margin))


def check_nic_ratio(nic_ratio, series: str = "E96") -> float:
    """``nic_ratio`` as a float when R1 = ratio * 10 kohm is a value of ``series`` (the board's resistor series:
    every resistor on the board is a member of it) and ratio is in (0, 1]; else :class:`InputError`."""
    try:
        k = float(nic_ratio)
    except (TypeError, ValueError):
        k = math.nan
    series = eseries.normalize(series)
    if not (0 < k <= 1) or not any(abs(v - k * FEEDBACK_R2) < 1e-9 * FEEDBACK_R2
                                   for v in eseries.decade_values(series, 1.0, FEEDBACK_R2)):
        ok = sorted({round(v / FEEDBACK_R2, 6) for v in eseries.decade_values(series, 1e3, FEEDBACK_R2)})
        raise InputError(f"nic_ratio={nic_ratio!r}: R1 = ratio * {format_si(FEEDBACK_R2)} must be a value of {series} "
                         f"and ratio in (0, 1] (e.g. {', '.join(f'{v:g}' for v in ok[:6])}, ...)")
    return k


def choose_parts(nl: Netlist, series: str = "E96", max_rel_error: float | None = None, tolerance: float | None = None,
            rmin: float = eseries.R_MIN, rmax: float = eseries.R_MAX, r_w: float = DIGIPOT_RW,
            vref: float = DEFAULT_VREF, dac_bits: int = DAC_BITS, quantize_sources: bool = True,
            digipot_max_rel_error: float | None = None, nic: str = "pair", nic_ratio: float = 0.1) -> dict:
    """``name -> Realization`` for every component of ``nl``.

    ``series``: E3 ... E192; ``max_rel_error``: allowed relative snapping error of a resistor (default: the
    series' worst case, so only values outside [rmin, rmax] ohm fail); ``tolerance``: part tolerance listed in the
    BOM (default per series, :data:`eseries.PART_TOLERANCE`); ``vref`` (V): DAC reference, the analog window is
    VMID +- vref/2.

    Negative resistors: the NIC's set resistor is matched to the *realized* resistors at the row centre it
    compensates (:func:`_centre`), keeping the centre's designed net conductance (zero for a QP row), rounded up
    so it never turns negative (that makes the array non-convex and the DC point may not exist);
    ``nic="pair"`` (default) builds it from two series resistors (error ~1e-4), ``"single"`` from one; rows with
    digipot stars get a digipot set resistor. The NIC's input resistance is ``-R_set * R2 / R1`` with
    R2 = 10 k and R1 = ``nic_ratio`` * R2 (default 0.1: the op-amp output swings ``V_port + 0.1 (V_port -
    V_ref)`` instead of twice that with R1 = R2; ratio 1 for digipot set resistors).

    Raises :class:`UnknownSeriesError`, :class:`SnapError` (a value that cannot be approximated),
    :class:`MissingFootprintError` (a component with no PCB realization)."""
    series = eseries.normalize(series)
    tol = eseries.PART_TOLERANCE[series] if tolerance is None else float(tolerance)
    nlev = 2 ** int(dac_bits)
    out = {}

    def snap_r(r, what):
        return eseries.snap(r, series, max_rel_error, rmin, rmax, what=what)

    if nic not in ("pair", "single"):
        raise InputError(f"nic={nic!r}: use 'pair' or 'single'")
    touch = {}
    for c in nl.components:
        for n in set(c.nodes):
            touch.setdefault(n, []).append(c)
    stiff = {GROUND} | {n for c in nl.by_kind("V") for n in c.nodes}
    negres = []
    ctx = _Ctx(snap_r, tol, nlev, vref, int(dac_bits), quantize_sources, r_w, digipot_max_rel_error, negres)
    for c in nl.components:
        part = KIND[c.kind].part   # the physical part family of the per-kind table (circuitqp.netlist.ir.KIND)
        build = _PARTS.get(part)
        r = build(c, ctx) if build is not None else None
        if r is None and c not in negres:
            raise MissingFootprintError(f"component {c.name} (kind {c.kind}, role {c.role or '-'}): no PCB part "
                                        "realizes this element (R, self-controlled G, grounded V, D, C, L only)")
        if r is not None:
            out[c.name] = r
    k_fixed = check_nic_ratio(nic_ratio, series)
    for c in negres:
        what = f"negative resistor {c.name} (NIC set resistor)"
        centre = _centre(c, touch, stiff)
        rs = [x for x in touch.get(centre, []) if x.kind == "R"] if centre else []
        if rs:   # keep the centre's net conductance: g_neg + sum(g_R) as designed, with the realized g_R
            g_ideal = sum(1.0 / x.value for x in rs)
            g_real = sum(1.0 / out[x.name].value for x in rs)
            g_neg = -c.value - (g_ideal - g_real)
            if g_neg <= 0:
                raise SnapError(f"{what}: the realized resistors at {centre} leave no room for the NIC")
            target = 1.0 / g_neg
            dig = any(x.meta.get("digipot") for x in rs)
        else:
            target, dig = -1.0 / c.value, False
        if dig:   # digipot set resistor; ratio 1 keeps it above the wiper resistance
            rab, code, rset = _digipot_setting(target, what, r_w, c.meta.get("digipot_rab"), round_up=True,
                                               max_rel_error=digipot_max_rel_error)
            out[c.name] = Realization(c.name, "nic", c.value, -1.0 / rset, f"{format_si(rab)} code {code}",
                                      DIGIPOT_TOLERANCE, {"rset": rset, "target": target, "digipot": True,
                                                          "rab": rab, "code": code, "r_w": r_w, "ratio": 1.0})
            continue
        k = k_fixed
        t_set = k * target
        if nic == "pair":
            parts = _series_pair(t_set, series, rmin, rmax, what, max_rel_error)
        else:
            vals = [v for v in eseries.decade_values(series, rmin, rmax) if v >= t_set * (1 - 1e-12)]
            if not vals:
                raise SnapError(f"{what}: {t_set:.6g} ohm is above the largest {series} value {rmax:g}")
            parts = [vals[0]]
            err = (parts[0] - t_set) / t_set
            lim = eseries.worst_case_error(series) * 2 if max_rel_error is None else max_rel_error
            if err > lim:
                raise SnapError(f"{what}: {t_set:.6g} ohm has no {series} value within {lim:.3g} (next "
                                f"{parts[0]:.6g})")
        rset = sum(parts)
        out[c.name] = Realization(c.name, "nic", c.value, -k / rset, " + ".join(format_si(v) for v in parts),
                                  tol, {"rset": rset, "target": target, "parts": parts, "ratio": k})
    return out


def snapped_netlist(nl: Netlist, real: dict) -> Netlist:
    """Copy of ``nl`` with every value replaced by its realized value (title gets a ``[snapped]`` suffix)."""
    comps = []
    for c in nl.components:
        r = real.get(c.name)
        if r is not None and r.value is not None and KIND[c.kind].value != "none":
            comps.append(dataclasses.replace(c, value=r.value, meta=dict(c.meta)))
        else:
            comps.append(dataclasses.replace(c, meta=dict(c.meta)))
    return Netlist(title=nl.title + " [snapped]", components=comps, models=dict(nl.models),
                   analyses=list(nl.analyses), options=dict(nl.options), readout=nl.readout, meta=dict(nl.meta))


def _outputs(nl: Netlist, res) -> np.ndarray:
    if nl.readout is not None:
        return np.asarray(nl.readout.apply(res.voltages), dtype=float)
    return np.array([res.voltages[n] for n in nl.nodes()], dtype=float)


def qp_error(nl: Netlist, snapped: Netlist) -> dict:
    """Solve both circuits (ideal DC, ``circuitqp.sim.dc.solve_dc``) and compare the read-out QP variables x
    (node voltages when there is no readout): ``max_abs`` = max |x_snapped - x|, ``max_rel`` = max_abs / max |x|
    (norm-wise, so near-zero entries do not blow it up), plus both vectors and the node voltages (V)."""
    from circuitqp.sim.dc import solve_dc
    r0 = solve_dc(nl)
    r1 = solve_dc(snapped)
    x0, x1 = _outputs(nl, r0), _outputs(snapped, r1)
    max_abs = float(np.max(np.abs(x1 - x0))) if x0.size else 0.0
    scale = float(np.max(np.abs(x0))) if x0.size else 0.0
    return {"status": "ok", "max_abs": max_abs, "max_rel": max_abs / scale if scale > 0 else max_abs,
            "x_ideal": x0.tolist(), "x_snapped": x1.tolist(),
            "voltages_ideal": {k: float(v) for k, v in r0.voltages.items()},
            "voltages_snapped": {k: float(v) for k, v in r1.voltages.items()}, "diode_on_snapped": dict(r1.diode_on)}


#: the part groups of :func:`error_by_source` (the NIC set resistors are matched to the realized resistors, so
#: they are one group with them)
SOURCE_GROUPS = {"resistors_and_nics": ("resistor", "nic", "digipot"), "dac_quantization": ("dac",)}


def error_by_source(nl: Netlist, real: dict, x_ideal) -> dict:
    """Max |x - x_ideal| of the QP variables with only one group of :data:`SOURCE_GROUPS` at its real value (the
    rest ideal): which part of the board's error is the resistors' E-series snapping and which the DAC's 12-bit
    codes. A group whose circuit has no DC point gives the error text instead of a number."""
    from circuitqp.sim.dc import solve_dc
    x0 = np.asarray(x_ideal, float)
    out = {}
    for label, parts in SOURCE_GROUPS.items():
        sub = {k: v for k, v in real.items() if v.part in parts}
        try:
            xs = _outputs(nl, solve_dc(snapped_netlist(nl, sub)))
            out[label] = float(np.max(np.abs(xs - x0))) if x0.size else 0.0
        except CircuitQPError as exc:
            out[label] = f"no DC operating point ({type(exc).__name__})"
    return out


def certify_qp_error(design, err: dict) -> dict:
    """The QP error of the snapped board against the QP itself: the digital reference optimum of
    ``design.qp`` (:func:`circuitqp.reference.solve_reference`), the KKT certificate of the ideal circuit's
    answer (it must pass: the unsnapped array solves the QP; the caller raises when it does not) and the KKT
    figures of the snapped board's answer (expected to miss the ideal tolerances by the snapping error; reported,
    not enforced). ``err`` is :func:`qp_error`'s result (with ``voltages_ideal`` / ``voltages_snapped``).
    Returns ``{"reference": {...}, "vs_reference": {"max_abs", "max_rel"}, "ideal_certificate",
    "snapped_certificate"}`` (certificates as :meth:`Certificate.as_dict`), plus the Certificate objects under
    ``"_ideal"``/``"_snapped"`` for the caller."""
    from circuitqp.reference import solve_reference
    ref = solve_reference(design.qp)
    a0 = design.answer(err["voltages_ideal"], reference_x=ref.x)
    a1 = design.answer(err["voltages_snapped"], reference_x=ref.x)
    xr = np.asarray(ref.x, float)
    x1 = np.asarray(a1.x, float)
    d = float(np.max(np.abs(x1 - xr))) if xr.size else 0.0
    scale = float(np.max(np.abs(xr))) if xr.size else 0.0
    return {"reference": {"solver": ref.solver, "objective": float(ref.objective), "x": xr.tolist()},
            "vs_reference": {"max_abs": d, "max_rel": d / scale if scale > 0 else d,
                             "objective_snapped": float(design.qp.objective(x1))},
            "ideal_certificate": a0.certificate.as_dict(), "snapped_certificate": a1.certificate.as_dict(),
            "_ideal": a0.certificate, "_snapped": a1.certificate}


def natural_key(s: str):
    """Sort key treating digit runs as numbers (``R2`` < ``R10``)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


def bom_rows(board) -> list:
    """BOM lines (dicts keyed by :data:`BOM_COLUMNS`), identical parts grouped, ordered by first reference."""
    groups = {}
    for p in board.parts:
        key = (p.kind, p.value, p.tolerance, p.footprint, p.mpn)
        groups.setdefault(key, []).append(p.ref)
    rows = []
    for (kind, value, tol, fp, mpn), refs in groups.items():
        refs = sorted(refs, key=natural_key)
        rows.append({"Reference": " ".join(refs), "Value": value, "Tolerance": tol, "Footprint": fp,
                     "Kind": kind, "Quantity": len(refs), "MPN": mpn})
    rows.sort(key=lambda r: natural_key(r["Reference"].split()[0]))
    return rows


#: first characters a spreadsheet reads as a formula (OWASP "CSV injection"), plus tab / carriage return
FORMULA_LEAD = ("=", "+", "-", "@", "\t", "\r")


_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def csv_cell(v) -> str:
    """A BOM cell that no spreadsheet evaluates and every CSV reader reads back: control characters (line
    breaks, tabs) become spaces, and text starting with one of :data:`FORMULA_LEAD` gets a leading ``'``
    (numbers are written as numbers)."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return str(v)
    t = _CONTROL.sub(" ", str(v))
    return "'" + t if t.startswith(FORMULA_LEAD) else t


def bom_csv(board) -> str:
    """The BOM as CSV text (header :data:`BOM_COLUMNS`, ``\\n`` line ends; every text cell through
    :func:`csv_cell`, so none starts with ``= + - @``)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=BOM_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in bom_rows(board):
        w.writerow({k: csv_cell(v) for k, v in row.items()})
    return buf.getvalue()


def summary(nl: Netlist, board, solve: bool = True, design=None) -> dict:
    """BOM summary: part counts by kind, worst snapping errors, digipot codes, DAC/ADC channel maps and (``solve``)
    the QP error of the snapped circuit from :func:`qp_error`, with warnings for node voltages outside the
    analog window VMID +- VREF/2. With ``design`` (the :class:`circuitqp.synth.Design` of ``nl``) the error is
    also certified against the QP (:func:`certify_qp_error`: ``qp_error["vs_reference"]``,
    ``qp_error["ideal_certificate"]``, ``qp_error["snapped_certificate"]``); ``qp_error["certified"]`` says
    whether it was. The ideal circuit's :class:`Certificate` is kept on the returned dict's ``"_certificate"``
    key (not JSON; :func:`export` pops it)."""
    real = board.realizations
    by_kind = {}
    for p in board.parts:
        by_kind[p.kind] = by_kind.get(p.kind, 0) + 1

    def worst(part):
        errs = [r.rel_error for r in real.values() if r.part == part]
        return {"count": len(errs), "max_rel_snap_error": max(errs) if errs else 0.0}

    out = {
        "title": safe_text(nl.title, 200, fallback="circuitqp"),
        "series": board.series,
        "parts": len(board.parts),
        "bom_lines": len(bom_rows(board)),
        "by_kind": dict(sorted(by_kind.items())),
        "resistors": worst("resistor"),
        "negative_resistors": worst("nic"),
        "digipots": {**worst("digipot"), "channels": len(board.digipot_channels),
                     "ics": len({v[0] for v in board.digipot_channels.values()}),
                     "codes": {k: {"ref": v[0], "channel": v[1], "rab": v[2], "code": v[3]}
                               for k, v in board.digipot_channels.items()}},
        "dac": {"channels": len(board.dac_channels), "ics": len({v[0] for v in board.dac_channels.values()}),
                "vref": board.vref, "lsb": board.vref / 2 ** DAC_BITS,
                "map": {k: f"{v[0]}.{v[1]}" for k, v in board.dac_channels.items()}},
        "adc": {"channels": len(board.adc_channels), "map": {k: f"{v[0]}.{v[1]}"
                                                             for k, v in board.adc_channels.items()}},
        "warnings": list(board.warnings),
    }
    if solve:
        snapped = snapped_netlist(nl, real)
        try:
            err = qp_error(nl, snapped)
        except CircuitQPError as exc:   # the snapped circuit itself has no DC point (the ideal one was solved)
            from circuitqp.sim.dc import solve_dc
            solve_dc(nl)
            out["qp_error"] = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
            out["warnings"].append(f"the snapped circuit has no DC operating point ({type(exc).__name__}); "
                                   "use a finer series or trim the NICs")
            return out
        cert = certify_qp_error(design, err) if design is not None else None
        err.pop("voltages_ideal")
        volts = err.pop("voltages_snapped")
        on = err.pop("diode_on_snapped")
        out["qp_error"] = err
        err["by_source"] = error_by_source(nl, real, err["x_ideal"])
        err["certified"] = cert is not None
        if cert is not None:
            out["_certificate"] = cert.pop("_ideal")
            err["snapped_certificate_ok"] = bool(cert.pop("_snapped").ok)
            err.update(cert)
        window = board.vref / 2
        # rows whose diode is off in the snapped solution: their centre may sit beyond the window (an inactive row
        # of a matched NIC has almost no net conductance); its NIC op-amp then saturates while the diode stays
        # off, which does not move the answer: warned, not failed. Variable nodes and the nodes and NICs of
        # conducting or equality rows must stay inside.
        var_nodes = set(nl.readout.nodes) if nl.readout is not None else set()
        row_of, diode_of = {}, {}
        for c in nl.components:
            r = (c.meta or {}).get("row")
            if r is None:
                continue
            if c.kind == "D":
                diode_of[r] = c.name
            for n in c.nodes[:2]:
                if n != GROUND and n not in var_nodes:
                    row_of.setdefault(n, r)

        def inactive(r):
            return r is not None and r in diode_of and not on.get(diode_of[r], False)
        high_all = {n: v for n, v in volts.items() if n != GROUND and abs(v) > window}
        benign = {n: v for n, v in high_all.items() if inactive(row_of.get(n))}
        high = {n: v for n, v in high_all.items() if n not in benign}
        nic_out, benign_nic = {}, {}
        out["window"] = {"volts": window, "ok": True, "nodes_outside": len(high), "worst_node": None,
                         "nic_outputs_outside": nic_out, "inactive_rows_outside": []}
        if high:
            worst_n = max(high, key=lambda n: abs(high[n]))
            out["window"]["worst_node"] = [worst_n, high[worst_n]]
            out["warnings"].append(f"{len(high)} node voltage(s) exceed the analog window +-{window:g} V around "
                                   f"VMID (worst {worst_n} = {high[worst_n]:.4g} V)")
        nic_diode = {g: d for d, g in board.commuted.items()}
        nl_comp = {c.name: c for c in nl.components}
        for g, (port, ref) in sorted(board.nic_ports.items()):
            vref_node = volts.get(ref, 0.0)
            if g in nic_diode:   # board node between NIC and superdiode: V(stiff end) when on, V(port) when off
                d = nic_diode[g]
                stiff_end = [n for n in board.placement[d] if n != ref][0]
                vref_node = volts.get(stiff_end, 0.0) if on.get(d) else volts.get(port, 0.0)
            k = real[g].extra.get("ratio", 1.0)
            vo = volts.get(port, 0.0) + k * (volts.get(port, 0.0) - vref_node)
            if abs(vo) > window:
                if inactive((nl_comp[g].meta or {}).get("row")):
                    benign_nic[g] = vo
                    continue
                nic_out[g] = vo
                out["warnings"].append(f"NIC {g}: op-amp output {vo:.4g} V exceeds the +-{window:g} V window")
        rows = sorted({row_of[n] for n in benign} | {(nl_comp[g].meta or {}).get("row") for g in benign_nic})
        out["window"]["inactive_rows_outside"] = rows
        if rows:
            out["warnings"].append(f"inactive row(s) {', '.join(map(str, rows[:10]))}: a node or NIC output beyond "
                                   f"the +-{window:g} V window while the row's diode is off (its NIC op-amp "
                                   "saturates; the answer holds as long as the row stays off, its turn-on is slower)")
        out["window"]["ok"] = not high and not nic_out
    return out

