"""Accuracy, settling and stability report (the library behind ``circuitqp report``).

    from circuitqp.analysis.report import report
    summary = report("problem.json", "out/rep", samples=200, scheduler="inline")

Options below are named as the ``circuitqp report`` flags; the keyword arguments of :class:`ReportConfig` use the
same names with ``_`` (``--settling-samples`` -> ``settling_samples``). The array: ``--design FILE``, or synthesized
from the QP — for ``--nic-design reference`` (the default) as the board is built (:func:`board_array`: every node
and row input inside the NIC op-amps' output swing at the low rail, every NIC with >= 5 % DC headroom, also for the
rows that may turn on), for ``previous`` with the default ``synth.ArrayConfig``. Runs on one dask cluster (local by
default, ``--scheduler ADDRESS`` for an existing one, ``inline`` in-process):

1. **main sweep** (N samples): resistor tolerance ``--tolerance`` %, NIC set resistors trimmed to the realized
   stars with 0.1 % mismatch and conductance margin ``--nic-margin`` (default: the ``--nic-design``'s, 0 for the
   ``REFERENCE`` board, -0.01 for ``previous``; see :data:`NIC_DESIGNS`), MAX5725 DAC and STM32F405 ADC quantization,
   row inputs spread by ``--input-spread``; every sample's exact DC operating point (ideal diodes and NICs) gives
   the DC error. The first ``--settling-samples K`` samples are also realized with op-amp NICs (``--nic-design``
   compensation and margins, ``--part`` (default: the design's),
   GBW spread ``--gbw-spread`` %, input offset ``--offset-uv`` uV, rail spread ``--rail-tol`` %, crosstalk
   ``--crosstalk-pf``) and evaluated dynamically (:mod:`circuitqp.analysis.dynamic`): eigen-stability, settling
   time after a DAC update (``--step``), error at the ADC sample instant. The error model is fitted on 70 % of
   the DC samples and validated on the other 30 %;
2. **tolerance sweep** (``--tolerances``, N/4 samples each, DC) -> law RMS^2 = a + b tol^2, cheapest tolerance;
3. **digipot sweep** (``--digipot-bits``, N/4 each, DC): the state-dependent rows (inequality rows with >= 2
   star resistors, or ``--digipot-rows``) on rheostats of the smallest standard full scale covering each row
   -> law RMS^2 = a + b 4^-bits, cheapest resolution;
4. **coupling sweep** (``--coupling-pf``, max(2, K/2) dynamic samples each): crosstalk between adjacent
   variable nets and from a PWM aggressor (``--aggressor-v``, ``--aggressor-hz``) -> law RMS^2 = a + b C^2;
5. **op-amp sweep** (``--parts``, max(2, K/2) dynamic samples each) -> cheapest part (``--part-order``) that is
   stable on every sample, meets ``--budget`` and (if given) ``--latency-budget``.

``--settling-samples 0`` switches the dynamic evaluation off: ``settling_time_s`` and ``stable_fraction`` are then
null and the summary says so (``dynamic_off``), and sweeps 4-5 are skipped.

Writes ``DIR/samples*.jsonl`` (appended sample by sample; re-running resumes them), and then in one
all-or-nothing set (:func:`circuitqp.fileio.atomic_write_many`) ``DIR/error_model.json`` (with the laws and
provenance), ``DIR/summary.json``, ``DIR/report.md``, ``DIR/report.html`` and the plots.
"""
from __future__ import annotations

import html
import json
import os
from dataclasses import asdict, dataclass

import numpy as np

from circuitqp.errors import InputError
from circuitqp.realize import PREVIOUS_REFERENCE, REFERENCE

TOLERANCES = (0.1, 0.25, 0.5, 1.0, 2.0)
DIGIPOT_BITS = (6, 7, 8, 10)
COUPLING_PF = (0.5, 2.0, 5.0, 10.0)
#: Standard digital-potentiometer full-scale resistances (ohm): MCP41xx/42xx 5k/10k/50k/100k, AD5242 1M.
DIGIPOT_FULL_SCALE = (5e3, 10e3, 50e3, 100e3, 1e6)
#: Op-amp parts ordered from cheapest to most expensive (assumption: typical single-unit distributor prices of the
#: dual parts, TLV9062 < OPA2365 < ADA4807-2; not from a data sheet — override with --part-order).
PART_ORDER = ("TLV9062", "OPA2365", "ADA4807")
#: Board designs ``--nic-design`` selects (``DynamicConfig`` fields of the op-amp realization; ``dc_margin``: the
#: main and tolerance sweeps' NIC conductance margin, the ``--nic-margin`` default; ``array``: how the report's array
#: is synthesized). "reference" (the default) is ``circuitqp.realize.REFERENCE`` (ADA4807, compensation across each
#: NIC's set resistor sized from its port capacitance, per-NIC "auto" margins bounded to a 1e-4 relative DC change)
#: on the "board" array (:func:`board_array`: every node and input inside the op-amps' output swing, every NIC with
#: >= 5 % DC headroom), so its DC sweep realizes the NICs exactly (no blanket margin). "previous" is the report
#: before 2026-12-18: OPA2365, 1 nF across every NIC's R2, every NIC 1 % stronger (``--nic-margin -0.01``), on the
#: default ``synth.ArrayConfig`` array (+-2.5 V, rows with near-zero NIC headroom; docs/report.md, "Board design").
NIC_DESIGNS = {
    "reference": {"part": REFERENCE["part"], "nic_comp": REFERENCE["nic_comp"],
                  "nic_comp_excess": REFERENCE.get("nic_comp_excess"), "nic_margin": REFERENCE["nic_margin"],
                  "nic_min_headroom": REFERENCE["nic_min_headroom"], "dc_margin": 0.0, "array": "board"},
    "previous": {"part": PREVIOUS_REFERENCE["part"], "nic_comp": PREVIOUS_REFERENCE["nic_comp"],
                 "nic_comp_excess": None, "nic_margin": 0.0, "nic_min_headroom": 0.05, "dc_margin": -0.01,
                 "array": "default"},
}


class ReportError(InputError):
    """Bad ``circuitqp report`` arguments."""


# ------------------------------------------------------------------------------------------------ the array
#: NIC DC headroom (``circuitqp.realize.nic_headroom``: the fraction by which a NIC may come out weaker before the
#: array turns unstable) the report's "board" array gives every row (:func:`board_array`): REFERENCE's
#: ``nic_min_headroom`` (5 %), so ``realize``'s "auto" margins have nothing to strengthen. 1 % resistors and 0.1 %
#: NIC mismatch move a row's headroom by about 1 %; the fixed board keeps >= 6.6 % at its weakest row
#: (docs/board.md). (10 % is out of reach on the MAV array: scaling every row up moves the split rows' headroom
#: down to 1 %.)
MIN_NIC_HEADROOM = REFERENCE["nic_min_headroom"]
#: Largest factor a row is scaled by in one headroom round, and the rounds (:func:`board_array`).
_ROW_FACTOR_MAX, _HEADROOM_ROUNDS = 4.0, 6


def array_config(parts, rail_tol_pct: float, input_spread: float):
    """The ``circuitqp.synth.ArrayConfig`` of the report's "board" array: every node and row input within the
    linear output range of the NIC op-amps, as the fixed board keeps its DAC values inside ``v_source_max``.

    The usable swing is the smallest over ``parts`` of (V+ (1 - ``rail_tol_pct`` %) - output swing -
    ``circuitqp.realize.RAIL_GUARD``) (V): the op-amp's clamp at the lowest supply the rail spread draws, minus the
    guard ``realize`` keeps; the synthesized values sit below it by ``input_spread`` (the report moves the row
    inputs by up to that fraction) and by the NIC's R1/R2 (the op-amp output is the port voltage times
    (1 + R1/R2)): ``ArrayConfig(v_rail = swing, headroom = 1 - 1 / ((1 + input_spread) (1 + nic_ratio)))``."""
    from circuitqp.devices.opamp import opamp_model
    from circuitqp.realize import RAIL_GUARD, REFERENCE
    from circuitqp.synth import ArrayConfig
    swings = []
    for p in parts:
        m = opamp_model(p)
        swings.append(min(m.v_pos, -m.v_neg) * (1.0 - rail_tol_pct / 100.0) - m.swing - RAIL_GUARD)
    v = min(swings)
    if not v > 0:
        raise ReportError(f"--rail-tol {rail_tol_pct:g}: no op-amp output swing is left for the array")
    return ArrayConfig(v_rail=v, headroom=1.0 - 1.0 / ((1.0 + input_spread) * (1.0 + REFERENCE["nic_ratio"])))


def _synthesize(qp, config, factors):
    """``circuitqp.synth.synthesize(qp, config=config)`` with the rows of ``factors`` {row_origin: factor} scaled
    after RowScaling (:class:`circuitqp.reductions.RowFactors`)."""
    from circuitqp.synth import synthesize
    return synthesize(qp, config=config, row_factors=factors or None, check=False,
                      label="board array (NIC headroom, op-amp swing)")


def conducting_headroom(nl) -> dict:
    """{row: NIC DC headroom (``circuitqp.realize.nic_headroom``) of each diode row of the array netlist ``nl`` as if
    its diode conducted}, the other diodes in their states at ``nl``'s exact DC operating point. An inactive row
    has an open port (headroom 1) where it is, but a tolerance draw or a moved input may turn it on: the DC
    problem of every draw has a solution only if each row that may conduct keeps its headroom then."""
    from circuitqp.errors import NetlistError, SingularCircuitError
    from circuitqp.netlist.ir import Component
    from circuitqp.realize import copy_netlist, nic_headroom
    from circuitqp.sim.dc import solve_dc
    on = solve_dc(nl, check=False).diode_on
    diodes = [c for c in nl.components if c.role == "diode" and c.kind == "D"]
    out = {}
    for d in diodes:
        q = copy_netlist(nl)
        for k, c in enumerate(q.components):
            if c.kind == "D" and c.role == "diode":   # linear: conducting = 1 mohm, blocking = 1 Tohm
                r = 1e-3 if (c.name == d.name or on.get(c.name)) else 1e12
                q.components[k] = Component("R", f"RLIN_{c.name}", c.nodes[:2], r, meta=dict(c.meta))
        try:
            out[int(d.meta["row"])] = float(nic_headroom(q)[d.meta["row"]])
        except (SingularCircuitError, NetlistError):
            # this row cannot conduct alongside the active ones (e.g. x_j <= ub_j while -x_j <= -lb_j conducts:
            # two matched rows fixing one variable, a singular DC matrix): it only turns on after another turns
            # off, so it has no "as if conducting" headroom at this point; its headroom where it is stays
            continue
    return out


def _headrooms(nl) -> dict:
    from circuitqp.realize import nic_headroom
    h = {int(r): float(v) for r, v in nic_headroom(nl).items()}
    for r, v in conducting_headroom(nl).items():
        h[r] = min(h[r], v)
    return h


def board_array(qp, config, min_headroom: float = MIN_NIC_HEADROOM):
    """(``circuitqp.synth.Design``, info) of ``qp`` synthesized as the board is built: within ``config``'s swing
    (:func:`array_config`) and with every NIC's DC headroom — where the row is and, for a diode row, as if it
    conducted (:func:`conducting_headroom`) — raised towards ``min_headroom``. Rows below it are scaled up (their
    conductances, before the Hessian shaping re-cancels the natural Hessian: the board's mirror-row scaling,
    ``circuitqp.board.design.Candidate.mirror_scale``) by up to 4x per round (1.25 min_headroom / h: the headroom
    grows about linearly with the factor), for at most 6 rounds; a round whose shaping leaves the resistor range is
    retried with the factors' geometric mean with the last good ones (3 times), then the last good design is kept.
    info: {"row_factors": {row: factor}, "nic_headroom": {row: h}, "min_headroom", "headroom_met" (every row
    reached it), "worst_row", "v_rail", "headroom", "volts_per_unit"}."""
    from circuitqp.errors import RangeError
    qp = qp.check_convex(0.0)
    qp.check_feasible()
    good, factors = {}, {}
    d = _synthesize(qp, config, good)
    h = _headrooms(d.netlist)
    for _ in range(_HEADROOM_ROUNDS):
        low = {r: v for r, v in h.items() if v < min_headroom}
        if not low:
            break
        factors = dict(good)
        for r, v in low.items():
            o = tuple(d.array.row_origin[r])
            factors[o] = good.get(o, 1.0) * min(_ROW_FACTOR_MAX, max(1.25 * min_headroom / max(v, 1e-6), 1.1))
        for _try in range(4):
            try:
                d_new = _synthesize(qp, config, factors)
                break
            except RangeError:
                factors = {o: float(np.sqrt(f * good.get(o, 1.0))) for o, f in factors.items()}
        else:
            break
        d, good = d_new, factors
        h = _headrooms(d.netlist)
    origin = [tuple(o) for o in d.array.row_origin]
    worst = min(h, key=h.get)
    info = {"row_factors": {int(origin.index(o)): float(f) for o, f in good.items() if o in origin},
            "nic_headroom": h, "min_headroom": float(min_headroom), "headroom_met": bool(h[worst] >= min_headroom),
            "worst_row": int(worst), "v_rail": float(config.v_rail), "headroom": float(config.headroom),
            "volts_per_unit": float(d.volts_per_unit)}
    return d, info


def _floats(s, what):
    try:
        v = [float(x) for x in str(s).split(",") if x.strip()]
    except ValueError:
        raise ReportError(f"--{what} {s!r}: give comma-separated numbers") from None
    if not v or any(not np.isfinite(x) or x < 0 for x in v):
        raise ReportError(f"--{what} {s!r}: need one or more finite numbers >= 0")
    return v


def _ints(s, what):
    try:
        v = [int(x) for x in str(s).split(",") if x.strip()]
    except ValueError:
        raise ReportError(f"--{what} {s!r}: give comma-separated integers") from None
    if not v:
        raise ReportError(f"--{what} {s!r}: need one or more integers")
    return v


@dataclass
class ReportConfig:
    """Everything ``circuitqp report`` takes (units as the flags: % , uV, pF, Hz, s). List-valued fields accept a
    sequence or a comma-separated string."""

    problem: str
    out: str
    samples: int = 1000
    design: str | None = None
    scheduler: str | None = None
    workers: int | None = None
    seed: int = 0
    tolerance: float = 1.0
    nic_margin: float | None = None
    input_spread: float = 0.1
    budget: float = 1.0
    latency_budget: float | None = None
    settling_samples: int = 8
    part: str | None = None
    parts: str = ",".join(PART_ORDER)
    part_order: str = ",".join(PART_ORDER)
    gbw_spread: float = 20.0
    offset_uv: float = 200.0
    rail_tol: float = 5.0
    crosstalk_pf: float = 0.0
    aggressor_v: float = 3.3
    aggressor_hz: float = 100e3
    sample_phase: float | None = None
    step: str = "rest"
    stop: float = 2e-3
    tolerances: str = ",".join(f"{t:g}" for t in TOLERANCES)
    digipot_bits: str = ",".join(str(b) for b in DIGIPOT_BITS)
    digipot_rows: str | None = None
    coupling_pf: str = ",".join(f"{c:g}" for c in COUPLING_PF)
    no_progress: bool = False
    error_budget: bool = True
    budget_digipot_bits: int = 8
    budget_crosstalk_pf: float = 2.0
    budget_sources: str | None = None
    nic_design: str = "reference"

    def __post_init__(self):
        if self.nic_design not in NIC_DESIGNS:
            raise ReportError(f"--nic-design {self.nic_design!r}: use {' or '.join(NIC_DESIGNS)}")
        d = NIC_DESIGNS[self.nic_design]
        if self.part is None:
            self.part = d["part"]
        if self.nic_margin is None:
            self.nic_margin = d["dc_margin"]
        for k in ("parts", "part_order", "tolerances", "digipot_bits", "digipot_rows", "coupling_pf",
                  "budget_sources"):
            v = getattr(self, k)
            if v is not None and not isinstance(v, str):
                setattr(self, k, ",".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v))
        self.step = str(self.step)

    def as_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------------------ configurations
def _base(tol, margin):
    return [{"name": "resistor_tol", "tol_pct": tol},
            {"name": "nic_mismatch", "tol_pct": 0.1, "matched": True, "margin": margin},
            {"name": "dac", "preset": "MAX5725"}, {"name": "adc", "preset": "STM32F405"}]


def _realized(a, c_pf):
    out = [{"name": "opamp_gbw", "spread_pct": a.gbw_spread},
           {"name": "opamp_offset", "vos_v": a.offset_uv * 1e-6},
           {"name": "opamp_rails", "tol_pct": a.rail_tol}]
    if c_pf > 0:
        out.append({"name": "crosstalk", "c_pair": c_pf * 1e-12, "c_aggressor": c_pf * 1e-12,
                    "amplitude": a.aggressor_v, "frequency": a.aggressor_hz, "sample_phase": a.sample_phase})
    return out


def digipot_rows(nl) -> list:
    """State-dependent rows: rows with a diode (inequality) and >= 2 star resistors (general constraint rows)."""
    stars = {}
    for c in nl.by_role("star"):
        stars.setdefault(c.meta.get("row"), []).append(c)
    drows = {c.meta.get("row") for c in nl.by_role("diode")}
    return sorted(r for r, cs in stars.items() if r in drows and len(cs) >= 2)


def digipot_specs(nl, rows, bits, r_wiper=75.0) -> list:
    """Digipot sources for ``rows``: one per full-scale group, the smallest of :data:`DIGIPOT_FULL_SCALE` covering
    each row's largest star resistor (ohm)."""
    groups = {}
    for c in nl.by_role("star"):
        r = c.meta.get("row")
        if r in rows:
            need = c.value - r_wiper
            fs = next((f for f in DIGIPOT_FULL_SCALE if f >= need), None)
            if fs is None:
                raise ReportError(f"digipot row {r}: {c.name} = {c.value:.4g} ohm exceeds the largest full scale "
                                  f"{DIGIPOT_FULL_SCALE[-1]:g} ohm")
            groups[r] = max(groups.get(r, 0.0), fs)
    by_fs = {}
    for r, fs in groups.items():
        by_fs.setdefault(fs, []).append(r)
    return [{"name": "digipot", "bits": int(bits), "r_full": fs, "r_wiper": r_wiper, "rows": sorted(rs)}
            for fs, rs in sorted(by_fs.items())]


def _dyn(a, samples, part=None):
    step = a.step if a.step == "rest" else float(a.step)
    d = NIC_DESIGNS[a.nic_design]
    return {"samples": int(samples), "part": part or a.part, "step": step, "stop": a.stop, "waves": 3,
            **{k: d[k] for k in ("nic_comp", "nic_comp_excess", "nic_margin", "nic_min_headroom")}}


def _pct(rms_per_output, rng):
    if rms_per_output is None:
        return None
    fin = np.isfinite(rng) & (rng > 0)
    return float(np.sqrt(np.mean((np.asarray(rms_per_output)[fin] / rng[fin]) ** 2)) * 100) if fin.any() else None


def _finite(v, lo=None, what="", open_lo=False, hi=None, open_hi=True):
    ok = v is not None and np.isfinite(v) and (lo is None or (v > lo if open_lo else v >= lo)) and \
        (hi is None or (v < hi if open_hi else v <= hi))
    if not ok:
        rng = "" if lo is None else f"{'>' if open_lo else '>='} {lo:g}"
        if hi is not None:
            rng += f"{' and ' if rng else ''}{'<' if open_hi else '<='} {hi:g}"
        raise ReportError(f"--{what} {v!r}: need a finite number{' ' + rng if rng else ''}")


def _check_args(a):
    """Validate a :class:`ReportConfig` (every value, before any work); ReportError names the flag."""
    if a.workers is not None and not (isinstance(a.workers, int) and a.workers >= 1):
        raise ReportError(f"--workers {a.workers!r}: need an integer >= 1")
    for what, v, lo, open_lo in (("tolerance", a.tolerance, 0.0, False), ("input-spread", a.input_spread, 0.0, False),
                                 ("gbw-spread", a.gbw_spread, 0.0, False), ("offset-uv", a.offset_uv, 0.0, False),
                                 ("rail-tol", a.rail_tol, 0.0, False), ("crosstalk-pf", a.crosstalk_pf, 0.0, False),
                                 ("aggressor-hz", a.aggressor_hz, 0.0, True), ("stop", a.stop, 0.0, True),
                                 ("nic-margin", a.nic_margin, None, False), ("aggressor-v", a.aggressor_v, None,
                                                                             False)):
        _finite(v, lo, what, open_lo)
    if a.sample_phase is not None:
        _finite(a.sample_phase, 0.0, "sample-phase", hi=1.0)
    if a.samples is None or a.samples < 4:
        raise ReportError(f"--samples {a.samples}: need at least 4")
    if a.settling_samples is None or a.settling_samples < 0:
        raise ReportError(f"--settling-samples {a.settling_samples}: need an integer >= 0")
    if a.settling_samples > a.samples:
        raise ReportError(f"--settling-samples {a.settling_samples} exceeds --samples {a.samples}")
    if not (np.isfinite(a.budget) and a.budget > 0):
        raise ReportError(f"--budget {a.budget}: need a positive RMS %% of range")
    if a.latency_budget is not None and not a.latency_budget > 0:
        raise ReportError(f"--latency-budget {a.latency_budget}: need a positive time (s)")
    if a.step != "rest":
        try:
            float(a.step)
        except ValueError:
            raise ReportError(f"--step {a.step!r}: use 'rest' or a fraction in (0, 1]") from None
    if isinstance(a.budget_digipot_bits, bool) or not isinstance(a.budget_digipot_bits, (int, np.integer)) or \
            not 1 <= a.budget_digipot_bits <= 32:
        raise ReportError(f"--budget-digipot-bits {a.budget_digipot_bits!r}: need an integer in 1..32")
    _finite(a.budget_crosstalk_pf, 0.0, "budget-crosstalk-pf")
    from circuitqp.devices.opamp import PARTS
    for what in ("parts", "part_order"):
        for p in str(getattr(a, what)).split(","):
            if p.strip().upper() not in PARTS:
                raise ReportError(f"--{what.replace('_', '-')}: unknown op-amp {p!r}; known: {', '.join(PARTS)}")
    if a.part.upper() not in PARTS:
        raise ReportError(f"--part {a.part!r}: known op-amps {', '.join(PARTS)}")


# ------------------------------------------------------------------------------------------------ error budget
#: Sources of the error budget: (name, kind, what) — kind "dc" (exact DC of the ideal array) or "dynamic" (op-amp
#: realization, error at the ADC instant). "all" rows switch every source of their kind on together.
BUDGET_DC = ("resistor tolerance", "NIC mismatch and margin", "digipot resolution", "DAC quantization",
             "ADC quantization")
BUDGET_DYNAMIC = ("op-amp offset", "op-amp GBW", "supply rails", "crosstalk")
BUDGET_NONE = "op-amp realization alone"


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name).strip("_")


def budget_sources(a: "ReportConfig", nl, rows) -> list:
    """[(name, kind, variations)] of the error budget: every source ALONE (all others off: the ideal array, or the
    op-amp realization with nothing varied), the realization alone (dynamic baseline), and "all (dc)" /
    "all (dynamic)" with every source of that kind together. Parameters are the main sweep's (``--tolerance``,
    ``--nic-margin``, ``--offset-uv``, ``--gbw-spread``, ``--rail-tol``), digipots at ``--budget-digipot-bits`` on
    the digipot rows, crosstalk at ``--budget-crosstalk-pf``; dynamic rows only with ``--settling-samples`` > 0
    (K samples each; a sample whose op-amp realization has no operating point is counted, not evaluated).
    ``--budget-sources`` (comma-separated names of :data:`BUDGET_DC` / :data:`BUDGET_DYNAMIC`) keeps a subset."""
    res, nic, dac, adc = _base(a.tolerance, a.nic_margin)
    dc = {"resistor tolerance": [res], "NIC mismatch and margin": [nic],
          "digipot resolution": digipot_specs(nl, rows, a.budget_digipot_bits) if rows else [],
          "DAC quantization": [dac], "ADC quantization": [adc]}
    pick = None if a.budget_sources is None else {x.strip() for x in str(a.budget_sources).split(",") if x.strip()}
    if pick is not None:
        unknown = sorted(pick - set(BUDGET_DC) - set(BUDGET_DYNAMIC))
        if unknown or not pick:
            raise ReportError(f"--budget-sources {a.budget_sources!r}: unknown {unknown}; known: "
                              f"{', '.join(BUDGET_DC + BUDGET_DYNAMIC)}")
        dc = {k: v for k, v in dc.items() if k in pick}
    out = [(k, "dc", v) for k, v in dc.items() if v]
    all_dc = [x for k in dc for x in dc[k]]
    if all_dc:
        out.append(("all (dc)", "dc", all_dc))
    if a.settling_samples:
        gbw, off, rails, *xt = _realized(a, a.budget_crosstalk_pf)
        dyn = {"op-amp offset": [off], "op-amp GBW": [gbw], "supply rails": [rails], "crosstalk": xt}
        if pick is not None:
            dyn = {k: v for k, v in dyn.items() if k in pick}
        if any(dyn.values()):
            out.append((BUDGET_NONE, "dynamic", []))
            out += [(k, "dynamic", v) for k, v in dyn.items() if v]
            out.append(("all (dynamic)", "dynamic", all_dc + [x for k in dyn for x in dyn[k]]))
    return out


def error_budget(results, rng, names_kinds) -> dict:
    """The budget table from the finished budget sweeps: per source RMS, bias (mean error) and noise (std) per
    output and overall in % of range, and the consistency of the "all" rows: for independent sources the noise
    mean squares add (``noise_ratio`` = noise_all^2 / sum noise_i^2, 1 ideally) and the biases add per output
    (``bias_residual_pct`` = RMS over outputs of bias_all - sum bias_i, % of range)."""
    rows = []
    for name, kind in names_kinds:
        recs = results[("budget", name)].records
        r = _rms_row(recs, rng, dynamic=kind == "dynamic")
        b = None if r["bias_per_output"] is None else np.asarray(r["bias_per_output"])
        nz = None if r["noise_per_output"] is None else np.asarray(r["noise_per_output"])
        rows.append({"source": name, "kind": kind, **r, "bias_pct_range": _pct(None if b is None else np.abs(b), rng),
                     "noise_pct_range": _pct(nz, rng)})
    out = {"rows": rows, "consistency": {}}
    for kind, all_name, base_name in (("dc", "all (dc)", None), ("dynamic", "all (dynamic)", BUDGET_NONE)):
        by = {r["source"]: r for r in rows if r["kind"] == kind}
        if all_name not in by or by[all_name]["noise_per_output"] is None:
            continue
        singles = [r for n, r in by.items() if n not in (all_name, base_name) and r["noise_per_output"] is not None]
        if kind == "dynamic":        # "all (dynamic)" has the DC sources on too: they belong in its sum
            singles += [r for r in rows if r["kind"] == "dc" and r["source"] != "all (dc)"
                        and r["noise_per_output"] is not None]
        fin = np.isfinite(rng) & (rng > 0)
        if not singles or not fin.any():
            continue
        nz = lambda r: np.asarray(r["noise_per_output"])[fin] / rng[fin]
        bs = lambda r: np.asarray(r["bias_per_output"])[fin] / rng[fin]
        base_nz = nz(by[base_name]) if base_name in by else 0.0
        base_b = bs(by[base_name]) if base_name in by else 0.0
        # a dynamic single-source row contains the realization's own error once: count it once in the sum
        own = lambda r: (base_nz, base_b) if r["kind"] == "dynamic" else (0.0, 0.0)
        sum_ms = float(np.mean(sum(nz(r) ** 2 - own(r)[0] ** 2 for r in singles) + base_nz ** 2))
        sum_b = sum(bs(r) - own(r)[1] for r in singles) + base_b
        all_ms = float(np.mean(nz(by[all_name]) ** 2))
        out["consistency"][kind] = {
            "sources": [r["source"] for r in singles], "noise_all_pct": float(np.sqrt(all_ms) * 100),
            "noise_sum_pct": float(np.sqrt(max(sum_ms, 0.0)) * 100),
            "noise_ratio": all_ms / sum_ms if sum_ms > 0 else None,
            "bias_all_pct": float(np.sqrt(np.mean(bs(by[all_name]) ** 2)) * 100),
            "bias_sum_pct": float(np.sqrt(np.mean(sum_b ** 2)) * 100),
            "bias_residual_pct": float(np.sqrt(np.mean((bs(by[all_name]) - sum_b) ** 2)) * 100),
            "rms_all_pct": by[all_name]["rms_error_pct_range"]}
    return out


# ------------------------------------------------------------------------------------------------ run
def report(problem: str, out: str, **kw) -> dict:
    """Run the report for QP file ``problem`` into folder ``out`` (keyword arguments: :class:`ReportConfig`);
    returns the summary (the content of summary.json). Every option is validated before any work; bad input
    raises the InputError family naming the flag."""
    return run_report(ReportConfig(problem=problem, out=out, **kw))


def check_config(a: "ReportConfig"):
    """Validate every value of ``a`` and every sweep configuration against the circuit, without running; returns
    (problem data, plan, parsed lists) for :func:`run_report`."""
    from circuitqp.analysis.dynamic import DynamicConfig, realize_sample
    from circuitqp.analysis.montecarlo import _ADDR, SchedulerError, prepare
    from circuitqp.board.variations import validate_all
    from circuitqp.io import load_problem
    _check_args(a)
    tols = _floats(a.tolerances, "tolerances")
    bits_l = _ints(a.digipot_bits, "digipot-bits")
    cpfs = _floats(a.coupling_pf, "coupling-pf")
    parts = [p.strip().upper() for p in a.parts.split(",") if p.strip()]
    order = [p.strip().upper() for p in a.part_order.split(",") if p.strip()]
    if a.scheduler not in (None, "inline") and not _ADDR.match(str(a.scheduler)):
        raise SchedulerError(f"scheduler address {a.scheduler!r}: use tcp://HOST:PORT (or 'inline')")
    qp = load_problem(a.problem)
    design = None
    if a.design:
        from circuitqp.errors import ProblemFileError
        from circuitqp.netlist.spice_reader import read_spice
        if not os.path.isfile(a.design):
            raise ProblemFileError(f"--design {a.design!r}: no such file")
        design = read_spice(a.design)
    array_info = {"kind": "design file" if design is not None else NIC_DESIGNS[a.nic_design]["array"]}
    if design is None and array_info["kind"] == "board":
        parts_used = [a.part] + [p.strip() for p in a.parts.split(",") if p.strip()] if a.settling_samples else \
            [a.part]
        design, info = board_array(qp, array_config(parts_used, a.rail_tol, a.input_spread))
        array_info.update(info, parts=[p.upper() for p in parts_used])
    prob = prepare(qp, design)
    prob.meta.update(array=array_info)
    K = int(a.settling_samples)
    Ks = max(2, K // 2) if K else 0
    rows = _ints(a.digipot_rows, "digipot-rows") if a.digipot_rows else digipot_rows(prob.netlist)
    base = _base(a.tolerance, a.nic_margin)
    # ---- every configuration is checked before the cluster starts
    plan = []      # (key, variations, samples, file, dynamic)
    main_vars = base + (_realized(a, a.crosstalk_pf) if K else [])
    plan.append(("main", main_vars, a.samples, "samples.jsonl", _dyn(a, K) if K else None))
    nq = max(4, a.samples // 4)
    for t in tols:
        plan.append((("tol", t), _base(t, a.nic_margin), nq, f"samples_tol{t:g}.jsonl", None))
    if rows:
        for b in bits_l:
            plan.append((("bits", b), base + digipot_specs(prob.netlist, rows, b), nq, f"samples_bits{b}.jsonl",
                         None))
    if K:
        for c in cpfs:
            plan.append((("cpf", c), base + _realized(a, c), Ks, f"samples_c{c:g}pf.jsonl", _dyn(a, Ks)))
        for p in parts:
            plan.append((("part", p), base + _realized(a, a.crosstalk_pf), Ks, f"samples_{p}.jsonl",
                         _dyn(a, Ks, p)))
    if a.error_budget:
        for name, kind, vs in budget_sources(a, prob.netlist, rows):
            dyn = kind == "dynamic"
            plan.append((("budget", name), vs, K if dyn else nq, f"samples_budget_{_slug(name)}.jsonl",
                         _dyn(a, K) if dyn else None))
    reals = {}
    for key, vs, n, f, dyn in plan:
        validate_all(prob.netlist, [v for v in vs if v["name"] not in ("opamp_gbw", "opamp_offset", "opamp_rails",
                                                                           "crosstalk")])
        if dyn is not None:
            cfg = DynamicConfig.from_json(dyn)
            if cfg.part not in reals:
                reals[cfg.part] = realize_sample(prob.netlist, cfg, [], np.random.default_rng(0))
            validate_all(reals[cfg.part], [v for v in vs if v["name"] in ("opamp_gbw", "opamp_offset",
                                                                           "opamp_rails", "crosstalk")])
    return prob, plan, (tols, bits_l, cpfs, parts, order, rows)


def run_report(a: "ReportConfig") -> dict:
    """Run the report described by ``a``; returns the summary dict (see the module docstring for the files)."""
    from circuitqp.analysis.montecarlo import connect, run_sweep
    from circuitqp.fileio import atomic_write_many, check_output_dir
    check_output_dir(a.out, "--out")
    prob, plan, (tols, bits_l, cpfs, parts, order, rows) = check_config(a)
    K = int(a.settling_samples)
    os.makedirs(a.out, exist_ok=True)
    client, cluster = connect(a.scheduler, a.workers)
    results = {}
    try:
        kw = dict(seed=a.seed, client=client, scheduler=a.scheduler, progress=not a.no_progress,
                  input_spread=a.input_spread)
        for key, vs, n, f, dyn in plan:
            results[key] = run_sweep(prob, vs, n, os.path.join(a.out, f), dynamic=dyn, **kw)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    summary, model = summarize(a, prob, results, tols, bits_l if rows else [], cpfs if K else [],
                               parts if K else [], order, rows)
    plots = _plots(results, summary, model)
    md = _markdown(summary, list(plots))
    page = _html(md, list(plots))
    files = {summary["error_model"]: json.dumps(model.to_json(), indent=1) + "\n",
             os.path.join(a.out, "summary.json"): json.dumps(summary, indent=1) + "\n",
             os.path.join(a.out, "report.md"): md, os.path.join(a.out, "report.html"): page}
    files.update({os.path.join(a.out, name): png for name, png in plots.items()})
    atomic_write_many(files)
    return summary


KEY_FIGURES = ("nic_design", "samples", "dc_valid_fraction", "rms_error", "rms_error_pct_range", "settling_time_s",
               "stable_fraction",
               "cheapest_tolerance_pct", "cheapest_digipot_bits", "cheapest_opamp", "error_model")


def _rms_row(recs, rng, dynamic=False):
    from circuitqp.analysis import errormodel as EM
    ok = [x for x in recs if x["ok"]]
    m = EM.error_stats(recs, dynamic=dynamic)
    return {"samples": len(recs), "dc_valid_fraction": len(ok) / max(len(recs), 1),
            "evaluated": 0 if m is None else m["samples"],
            "rms_error": None if m is None else float(np.sqrt(np.mean(m["rms"] ** 2))),
            "rms_error_per_output": None if m is None else m["rms"].tolist(),
            "bias_per_output": None if m is None else m["mean"].tolist(),
            "noise_per_output": None if m is None else m["std"].tolist(),
            "rms_error_pct_range": None if m is None else _pct(m["rms"], rng)}


def _law(EM, param, rows, value_key, feature, main_value, out):
    pts = [r for r in rows if r["noise_per_output"] is not None and r["evaluated"] >= 2]
    if len(pts) < 2:
        return None, None
    vals = [r[value_key] for r in pts]
    S = [r["noise_per_output"] for r in pts]
    B = [r["bias_per_output"] for r in pts]
    law = EM.fit_law(param, vals, S, feature, main_value=main_value, samples=[r["evaluated"] for r in pts], bias=B)
    val = EM.validate_law(param, vals, S, feature, bias=B) if len(pts) >= 3 else None
    out[param] = law
    return law, val


def summarize(a, prob, results, tols, bits_l, cpfs, parts, order, rows) -> tuple:
    """(summary dict = the content of summary.json, fitted ErrorModel) from the finished sweeps. The model is
    not written here (:func:`run_report` writes it with the other files)."""
    from circuitqp.analysis import errormodel as EM
    main = results["main"]
    rng = prob.out_range if prob.out_range is not None else np.full(prob.x_ref.size, np.nan)
    K = int(a.settling_samples)
    # ---- sweeps
    tol_rows = [{"tol_pct": t, **_rms_row(results[("tol", t)].records, rng)} for t in tols]
    bit_rows = [{"bits": b, **_rms_row(results[("bits", b)].records, rng)} for b in bits_l]
    c_rows, part_rows = [], []
    for c in cpfs:
        recs = results[("cpf", c)].records
        c_rows.append({"c_pf": c, **_rms_row(recs, rng, dynamic=True), "stable_fraction": EM.stable_fraction(recs),
                       "settling_time_s": EM.latency(recs)})
    for p in parts:
        recs = results[("part", p)].records
        part_rows.append({"part": p, **_rms_row(recs, rng, dynamic=True), "stable_fraction": EM.stable_fraction(recs),
                          "settling_time_s": EM.latency(recs)})
    # ---- error model: DC bias/gain/cov on 70 %, laws, latency, dynamic block
    train, test = EM.split(main.records, 0.3, a.seed)
    model = EM.fit_error_model(train, provenance=main.header)
    laws, law_val = {}, {}
    for param, rws, key, feat, mv in (("tol_pct", tol_rows, "tol_pct", "square", a.tolerance),
                                      ("digipot_bits", bit_rows, "bits", "lsb", None),
                                      ("c_couple_pf", c_rows, "c_pf", "square", a.crosstalk_pf)):
        law, val = _law(EM, param, rws, key, feat, mv, laws)
        if val is not None:
            law_val[param] = val
    model.laws = laws
    model.settling_time_s = EM.latency(main.records)
    drms = EM.dynamic_rms(main.records)
    model.dynamic = None if not K else {
        "samples": K, "part": a.part, "stable_fraction": EM.stable_fraction(main.records),
        "rms_error_per_output": None if drms is None else drms["per_output"].tolist(),
        "rms_error": None if drms is None else drms["overall"],
        "note": "error at the ADC instant of the op-amp realization (GBW, offset, rails, crosstalk included)"}
    model.provenance["sweeps"] = {("_".join(map(str, k)) if isinstance(k, tuple) else k): {
        "file": os.path.abspath(r.path), "config_hash": r.header["config_hash"]} for k, r in results.items()}
    mpath = os.path.join(a.out, "error_model.json")
    val = EM.validate(model, test)
    meas = EM.measured_rms(main.records)
    # ---- design answers
    ok = lambda r: r["rms_error_pct_range"] is not None and r["rms_error_pct_range"] <= a.budget
    meets = [r for r in tol_rows if ok(r) and r["dc_valid_fraction"] == 1.0]
    cheapest_tol = max(meets, key=lambda r: r["tol_pct"])["tol_pct"] if meets else None
    meets = [r for r in bit_rows if ok(r) and r["dc_valid_fraction"] == 1.0]
    cheapest_bits = min(meets, key=lambda r: r["bits"])["bits"] if meets else None

    def part_ok(r):
        if not (r["stable_fraction"] == 1.0 and ok(r)):
            return False
        st = r["settling_time_s"] or {}
        if a.latency_budget is not None:
            return st.get("not_settled") == 0 and st.get("max") is not None and st["max"] <= a.latency_budget
        return True
    rank = {p: i for i, p in enumerate(order)}
    meets = sorted([r for r in part_rows if part_ok(r)], key=lambda r: rank.get(r["part"], len(rank)))
    cheapest_part = meets[0]["part"] if meets else None
    settle = model.settling_time_s
    edge = []
    if cheapest_tol is not None and cheapest_tol == max(tols):
        edge.append("the cheapest tolerance is the loosest tested (a looser one may also meet the budget)")
    if cheapest_bits is not None and cheapest_bits == min(bits_l):
        edge.append("the cheapest digipot resolution is the coarsest tested")
    if cheapest_part is not None and parts and cheapest_part == order[0]:
        edge.append("the cheapest op-amp is the cheapest part known")
    tol_law = None
    if "tol_pct" in laws:
        fin = np.isfinite(rng) & (rng > 0)
        g = np.geomspace(0.01, 20.0, 400)
        pct = [float(np.sqrt(np.mean(((EM._law_eval(laws["tol_pct"], v) + EM.law_bias(laws["tol_pct"], v) ** 2)
                                      [fin]) / rng[fin] ** 2)) * 100) for v in g]
        okg = [v for v, q in zip(g, pct) if q <= a.budget]
        tol_law = {"largest_tol_pct_within_budget": float(max(okg)) if okg else None,
                   "extrapolated": bool(okg and max(okg) > max(tols)), "grid_max_pct": float(g[-1])}
    nk = [(k[1], "dynamic" if r.header["config"].get("dynamic") else "dc") for k, r in results.items()
          if isinstance(k, tuple) and k[0] == "budget"]
    budget = error_budget(results, rng, nk) if nk else None
    summary = {
        "problem": prob.name, "samples": len(main.records), "rms_error": meas["overall"],
        "rms_error_per_output": meas["per_output"].tolist(), "rms_error_pct_range": _pct(meas["per_output"], rng),
        "rms_error_kind": "DC operating point of the ideal array (all samples; ideal diodes and NICs)",
        "rms_error_dynamic": None if drms is None else drms["overall"],
        "rms_error_dynamic_pct_range": None if drms is None else _pct(drms["per_output"], rng),
        "settling_time_s": None if settle is None else {k: settle[k] for k in ("median", "p95", "max")},
        "settling": settle, "settling_samples": K,
        "stable_fraction": EM.stable_fraction(main.records) if K else None,
        "dynamic_off": K == 0,
        "dc_valid_fraction": sum(r["ok"] for r in main.records) / len(main.records),
        # each sample's KKT certificate against the nominal QP (circuitqp.certificate, Monte Carlo tolerance): the
        # RMS above is over every solved sample on purpose (a varied board answers a perturbed QP), and how many of
        # them are still within tolerance of the nominal KKT point is said here, not hidden
        "certificates": {k: v for k, v in main.summary().items() if k != "failed_indices"},
        "error_model": os.path.abspath(mpath), "validation": val, "law_validation": law_val,
        "tolerance_sweep": tol_rows, "digipot_sweep": bit_rows, "digipot_rows": rows,
        "coupling_sweep": c_rows, "opamp_sweep": part_rows,
        "budget_pct_range": a.budget, "latency_budget_s": a.latency_budget,
        "cheapest_tolerance_pct": cheapest_tol, "cheapest_digipot_bits": cheapest_bits,
        "cheapest_opamp": cheapest_part, "part_order": order, "answer_notes": edge,
        "tolerance_from_law": tol_law, "error_budget": budget,
        "variations": main.header["config"]["variations"], "dynamic": main.header["config"].get("dynamic"),
        "nic_design": a.nic_design, "array": prob.meta.get("array"),
        "command": _command(a),
        "notes": ("dynamic evaluation switched off (--settling-samples 0): no settling time, no stability"
                  if K == 0 else
                  f"settling/stability on the first {K} main-sweep samples (op-amp {a.part}, NIC design "
                  f"{a.nic_design}, DC NIC margin {a.nic_margin:g}); coupling and op-amp "
                  f"sweeps {max(2, K // 2)} dynamic samples per point; crosstalk enters through the linear "
                  "periodic-steady-state ripple model (circuitqp.analysis.dynamic.ripple)")}
    return summary, model


def _safe_path(p) -> str:
    from circuitqp.names import safe_path
    return safe_path(p, 400)


def _command(a) -> str:
    """The command line as the report quotes it; user paths and addresses through
    :func:`circuitqp.names.safe_path` (no backtick, angle bracket or line break reaches report.md/html)."""
    from circuitqp.names import safe_path
    return " ".join(["circuitqp report", safe_path(a.problem), "--samples", str(a.samples), "--settling-samples",
                     str(a.settling_samples), "--budget", f"{a.budget:g}", "--nic-design", a.nic_design,
                     "--out", safe_path(a.out)] +
                    ([] if a.scheduler is None else ["--scheduler", safe_path(a.scheduler)]))


# ------------------------------------------------------------------------------------------------ plots
def _plots(results, s, model) -> dict:
    """{file name: PNG bytes} of the report's plots (rendered in memory; written with the other files)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from circuitqp.analysis import errormodel as EM
    from circuitqp.fileio import figure_png
    paths = {}

    def save(fig, name):
        fig.tight_layout()
        paths[name] = figure_png(fig, dpi=90)
        plt.close(fig)

    main = results["main"]
    waves = [r for r in main.records if r.get("wave")]
    if waves:
        n = len(waves[0]["wave"]["x"])
        fig, axes = plt.subplots(1, n, figsize=(3 * n, 2.6))
        for j, ax in enumerate(np.atleast_1d(axes)):
            for r in waves:
                t = np.array(r["wave"]["t"]) * 1e3
                y = np.array([np.nan if v is None else v for v in r["wave"]["x"][j]])
                ax.plot(t, y, lw=1, label=f"#{r['index']}")
                if r.get("settling_time_s"):
                    ax.axvline(r["settling_time_s"] * 1e3, color="0.6", lw=0.6, ls=":")
            ax.set_title(f"x{j}")
            ax.set_xlabel("t (ms)")
        np.atleast_1d(axes)[0].legend(fontsize=6)
        save(fig, "settling_waveforms.png")
    E = main.errors()
    if E.size:
        fig, axes = plt.subplots(1, E.shape[1], figsize=(3 * E.shape[1], 2.6))
        for j, ax in enumerate(np.atleast_1d(axes)):
            ax.hist(E[:, j], bins=40)
            ax.set_title(f"x{j} error (DC)")
        save(fig, "error_hist.png")
    laws = model.laws
    for key, rows, xk, xlabel, name, logx in (
            ("tol_pct", s["tolerance_sweep"], "tol_pct", "resistor tolerance (%)", "error_vs_tolerance.png", True),
            ("digipot_bits", s["digipot_sweep"], "bits", "digipot resolution (bits)", "error_vs_digipot_bits.png",
             False),
            ("c_couple_pf", s["coupling_sweep"], "c_pf", "coupling capacitance (pF)", "error_vs_coupling.png", True)):
        rws = [r for r in rows if r["rms_error_pct_range"] is not None]
        if not rws:
            continue
        fig, ax = plt.subplots(figsize=(4, 3))
        xs = np.array([r[xk] for r in rws], float)
        ax.plot(xs, [r["rms_error_pct_range"] for r in rws], "o", label="measured")
        if key in laws:
            g = np.geomspace(max(xs.min(), 1e-3), xs.max(), 50) if logx else np.linspace(xs.min(), xs.max(), 50)
            rng = np.asarray([np.nan if v is None else v for v in model.to_json()["out_range"]], float)
            fin = np.isfinite(rng) & (rng > 0)
            pred = [float(np.sqrt(np.mean(((EM._law_eval(laws[key], v) + EM.law_bias(laws[key], v) ** 2)[fin]
                                           / rng[fin] ** 2))) * 100) for v in g]
            ax.plot(g, pred, "-", label="law: bias + " + laws[key]["formula"].replace("_j", ""))
        ax.axhline(s["budget_pct_range"], color="r", lw=0.8, ls="--", label="budget")
        if logx:
            ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("RMS error (% of range)")
        ax.legend(fontsize=6)
        save(fig, name)
    bars = []
    if s["stable_fraction"] is not None:
        bars.append(("main", s["stable_fraction"]))
    bars += [(r["part"], r["stable_fraction"]) for r in s["opamp_sweep"]]
    bars += [(f"{r['c_pf']:g} pF", r["stable_fraction"]) for r in s["coupling_sweep"]]
    if bars:
        fig, ax = plt.subplots(figsize=(max(4, 0.7 * len(bars)), 3))
        ax.bar(range(len(bars)), [b[1] or 0 for b in bars])
        ax.set_xticks(range(len(bars)))
        ax.set_xticklabels([b[0] for b in bars], rotation=45, fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("stable fraction")
        save(fig, "stability_fraction.png")
    return paths


# ------------------------------------------------------------------------------------------------ text
def _markdown(s, plots) -> str:
    f = lambda v: "n/a" if v is None else f"{v:.4g}"
    st = s["settling_time_s"]
    answer = lambda v, unit: "none of the tested values" if v is None else f"{v}{unit}"
    lines = [f"# Accuracy report: {s['problem']}", "",
             f"Command: `{s['command']}`", "",
             "## Answers", "",
             f"Error budget: {s['budget_pct_range']:g} % RMS of the output range"
             + ("" if s["latency_budget_s"] is None else f", settling within {s['latency_budget_s']:g} s") + ".", "",
             f"- **cheapest resistor tolerance**: {answer(s['cheapest_tolerance_pct'], ' %')}",
             f"- **cheapest digipot resolution** (rows {s['digipot_rows']}): "
             f"{answer(s['cheapest_digipot_bits'], ' bits')}",
             f"- **cheapest op-amp** (order {', '.join(s['part_order'])}; stable on every sample): "
             f"{'not evaluated (dynamic evaluation off)' if s['dynamic_off'] else answer(s['cheapest_opamp'], '')}",
             ] + [f"- note: {e}" for e in s["answer_notes"]] + ([] if not s["tolerance_from_law"] else [
             f"- from the tolerance law: largest tolerance within the budget "
             f"{f(s['tolerance_from_law']['largest_tol_pct_within_budget'])} %"
             + (" (extrapolated beyond the sweep; the bias is held at its end value)"
                if s["tolerance_from_law"]["extrapolated"] else "")
             + (" (the search grid's limit)" if s["tolerance_from_law"]["largest_tol_pct_within_budget"]
                == s["tolerance_from_law"]["grid_max_pct"] else "")]) + [
             "", "## Main sweep", "",
             f"- NIC design {s['nic_design']}; array: {_array_text(s['array'])}",
             f"- samples: {s['samples']}, DC-valid fraction {f(s['dc_valid_fraction'])}",
             f"- KKT certificates against the nominal QP (tolerance of circuitqp.certificate for Monte Carlo): "
             f"{s['certificates']['certified']} certified, {s['certificates']['failed_certificate']} failed (their "
             f"answers are off by more than the tolerance, as the parts make them), "
             f"{s['certificates']['uncertified']} not checked",
             f"- RMS error (DC): {f(s['rms_error'])} ({f(s['rms_error_pct_range'])} % of range)",
             f"- RMS error at the ADC instant (op-amp realization, {s['settling_samples']} samples): "
             f"{f(s['rms_error_dynamic'])} ({f(s['rms_error_dynamic_pct_range'])} % of range)",
             "- settling time (s): " + ("n/a (dynamic evaluation off)" if st is None else
                                          f"median {f(st['median'])}, p95 {f(st['p95'])}, max {f(st['max'])}"
                                          f" ({s['settling']['count']} settled, {s['settling']['not_settled']} not "
                                          f"settled, {s['settling']['unstable']} unstable)"),
             f"- stable fraction: {f(s['stable_fraction'])}",
             f"- error model: `{_safe_path(s['error_model'])}`; held-out predicted RMS {f(s['validation']['predicted_rms'])} vs "
             f"measured {f(s['validation']['measured_rms'])} (rel. diff {f(s['validation']['rel_diff'])})",
             f"- {s['notes']}", ""]
    for name, v in s["law_validation"].items():
        lines.append(f"- law `{name}` leave-one-out: max rel. diff {f(v['max_rel_diff'])} over "
                     f"{len(v['points'])} held-out points")
    eb = s.get("error_budget")
    if eb:
        lines += ["", "## Error budget by source", "",
                  "Each source alone (every other source off), then all together. DC rows: exact DC of the ideal "
                  "array; dynamic rows: op-amp realization at the ADC instant (the realization's own error is the "
                  f"'{BUDGET_NONE}' row). % of the output range (RMS over outputs).", "",
                  "| source | kind | evaluated/samples | RMS % | bias % | noise % |", "|---|---|---|---|---|---|"]
        for r in eb["rows"]:
            lines.append(f"| {r['source']} | {r['kind']} | {r['evaluated']}/{r['samples']} | "
                         f"{f(r['rms_error_pct_range'])} | "
                         f"{f(r['bias_pct_range'])} | {f(r['noise_pct_range'])} |")
        for kind, c in eb["consistency"].items():
            lines.append("")
            lines.append(f"- {kind} consistency: noise of all together {f(c['noise_all_pct'])} % vs the quadrature "
                         f"sum of the single sources {f(c['noise_sum_pct'])} % (ratio of mean squares "
                         f"{f(c['noise_ratio'])}); bias of all {f(c['bias_all_pct'])} % vs the sum of the single "
                         f"biases {f(c['bias_sum_pct'])} % (residual {f(c['bias_residual_pct'])} %). Independent "
                         "sources add (ratio ~1); sources that interact do not — the NIC set resistors are trimmed "
                         "to the realized stars, so the NIC source compensates part of the resistor error")
    lines += ["", "## Tolerance sweep (DC)", "", "| tolerance % | samples | DC-valid | RMS error | % of range |",
              "|---|---|---|---|---|"]
    for r in s["tolerance_sweep"]:
        lines.append(f"| {r['tol_pct']:g} | {r['samples']} | {f(r['dc_valid_fraction'])} | {f(r['rms_error'])} | "
                     f"{f(r['rms_error_pct_range'])} |")
    lines += ["", "## Digipot sweep (DC)", "", "| bits | samples | DC-valid | RMS error | % of range |",
              "|---|---|---|---|---|"]
    for r in s["digipot_sweep"]:
        lines.append(f"| {r['bits']} | {r['samples']} | {f(r['dc_valid_fraction'])} | {f(r['rms_error'])} | "
                     f"{f(r['rms_error_pct_range'])} |")
    for title, rows, k in (("Coupling-capacitance sweep (op-amp realization)", s["coupling_sweep"], "c_pf"),
                           ("Op-amp sweep", s["opamp_sweep"], "part")):
        lines += ["", f"## {title}", "", f"| {k} | samples | stable | RMS error | % of range | settling p95 (s) |",
                  "|---|---|---|---|---|---|"]
        for r in rows:
            p95 = (r["settling_time_s"] or {}).get("p95")
            lines.append(f"| {r[k]} | {r['samples']} | {f(r['stable_fraction'])} | {f(r['rms_error'])} | "
                         f"{f(r['rms_error_pct_range'])} | {f(p95)} |")
    lines += [""] + [f"![{os.path.basename(p)}]({os.path.basename(p)})" for p in plots] + [""]
    return "\n".join(lines)


def _array_text(arr) -> str:
    if not arr or arr.get("kind") != "board":
        return {"default": "the default synthesis (synth.ArrayConfig, +-2.5 V)",
                "design file": "the --design file"}.get((arr or {}).get("kind"), "n/a")
    h = arr["nic_headroom"]
    return (f"board (every node and input within {arr['v_rail'] * (1 - arr['headroom']):.4g} V: the op-amps' "
            f"{arr['v_rail']:.4g} V swing at the low rail over (1 + input spread)(1 + R1/R2); NIC headroom >= "
            f"{arr['min_headroom']:g} {'met' if arr['headroom_met'] else 'NOT met'}, weakest row "
            f"{arr['worst_row']} at {min(h.values()):.3g}; rows scaled: "
            + ", ".join(f"{r} x{v:.3g}" for r, v in arr["row_factors"].items()) + ")")


def _html(md, plots) -> str:
    body = []
    for line in md.splitlines():
        if line.startswith("!["):
            continue
        body.append(html.escape(line))
    return ("<html><head><meta charset='utf-8'><title>circuitqp report</title></head><body><pre>"
            + "\n".join(body) + "</pre>" + "".join(f'<p><img src="{os.path.basename(p)}"></p>' for p in plots)
            + "</body></html>\n")
