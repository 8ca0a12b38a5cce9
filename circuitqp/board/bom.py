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
    k_fixed = float(nic_ratio)
    if not (0 < k_fixed <= 1) or not any(abs(v - k_fixed * FEEDBACK_R2) < 1e-9 * FEEDBACK_R2
                                         for v in eseries.decade_values("E24", 1.0, FEEDBACK_R2)):
        raise InputError(f"nic_ratio={nic_ratio!r}: R1 = ratio * {format_si(FEEDBACK_R2)} must be an E24 value "
                         "and ratio in (0, 1]")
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
            "voltages_snapped": {k: float(v) for k, v in r1.voltages.items()}, "diode_on_snapped": dict(r1.diode_on)}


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


def bom_csv(board) -> str:
    """The BOM as CSV text (header :data:`BOM_COLUMNS`, ``\\n`` line ends)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=BOM_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in bom_rows(board):
        w.writerow(row)
    return buf.getvalue()


def summary(nl: Netlist, board, solve: bool = True) -> dict:
    """BOM summary: part counts by kind, worst snapping errors, digipot codes, DAC/ADC channel maps and (``solve``)
    the QP error of the snapped circuit from :func:`qp_error`, with warnings for node voltages outside the
    analog window VMID +- VREF/2."""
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
        volts = err.pop("voltages_snapped")
        on = err.pop("diode_on_snapped")
        out["qp_error"] = err
        window = board.vref / 2
        high = {n: v for n, v in volts.items() if n != GROUND and abs(v) > window}
        if high:
            worst_n = max(high, key=lambda n: abs(high[n]))
            out["warnings"].append(f"{len(high)} node voltage(s) exceed the analog window +-{window:g} V around "
                                   f"VMID (worst {worst_n} = {high[worst_n]:.4g} V)")
        nic_diode = {g: d for d, g in board.commuted.items()}
        for g, (port, ref) in sorted(board.nic_ports.items()):
            vref_node = volts.get(ref, 0.0)
            if g in nic_diode:   # board node between NIC and superdiode: V(stiff end) when on, V(port) when off
                d = nic_diode[g]
                stiff_end = [n for n in board.placement[d] if n != ref][0]
                vref_node = volts.get(stiff_end, 0.0) if on.get(d) else volts.get(port, 0.0)
            k = real[g].extra.get("ratio", 1.0)
            vo = volts.get(port, 0.0) + k * (volts.get(port, 0.0) - vref_node)
            if abs(vo) > window:
                out["warnings"].append(f"NIC {g}: op-amp output {vo:.4g} V exceeds the +-{window:g} V window")
    return out

