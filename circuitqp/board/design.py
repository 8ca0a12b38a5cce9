"""Compensation / impedance design search for the fixed MAV board (issue 13, "a fast board").

A candidate (:class:`Candidate`) fixes what a board designer chooses once: the NIC compensation (a capacitor
across every NIC's R2, or ``circuitqp.realize.AutoComp``: a capacitor across each NIC's set resistor sized from
its port capacitance), the op-amp part (``circuitqp.devices.opamp.PARTS``), the impedance of the fixed rows
(box and mirror star resistors scaled by ``box_scale`` / ``mirror_scale``), the row-net capacitance and the
mirror NICs' margin.
:func:`evaluate` builds ``draws`` seeded tolerance draws of that board (:class:`circuitqp.board.model.Board`),
puts each at the DC operating point of a MAV-shaped QP, applies one control step (new DAC codes) and integrates it
from the previous state until every ADC net is within one 12-bit LSB of its final value. Per draw it records

* stability from the real analysis: the transient's verdict (modal model of every diode-state set it passes
  through) AND the eigenvalues of the linearization (``circuitqp.sim.stability.analyze``) at the diode-state set
  before and after the step; the slowest eigenvalue (1/s, the worst stable margin) is kept;
* the settling time to one ADC LSB (``Board.step``);
* the supply power (:func:`board_power`): op-amp quiescent current from the part's data sheet times the supply,
  plus the current each op-amp output and DAC channel delivers at the settled state times its rail;
* the DC error of the settled board against the QP optimum (casadi/daqp), in % of each mu_qp output's range.

:func:`search_design` evaluates a list of candidates and picks the fastest that is stable on every draw, settled on
every draw, within the power budget and not less accurate at DC than the baseline (the first candidate, today's
design). ``tools/board_settling.py --search`` runs it; docs/transient.md ("Fast board") has the result and the
argument for the chosen design's stability; ``circuitqp.realize.REFERENCE`` is that design
(:func:`board_config` turns it into a ``BoardConfig``).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace

import numpy as np

from circuitqp.errors import InputError

#: Typical quiescent current per amplifier (A) at VS = 5 V, no load, from each part's data sheet
#: (electrical-characteristics table; typical values, the maximum is 10-40 % higher).
PART_IQ = {
    "OPA2365": (4.6e-3, "TI SBOS365 (OPA365/OPA2365): IQ 4.6 mA typ per amplifier, VS = 5 V"),
    "TLV9062": (538e-6, "TI SBOS839 (TLV906x): IQ 538 uA typ per amplifier, VS = 5 V"),
    "ADA4807": (1.0e-3, "ADI ADA4807-1/-2: supply current 1.0 mA typ per amplifier, VS = 5 V"),
}

#: Power budget (W) of the analog board (NIC op-amps, array, DAC outputs; the MCU is not counted).
POWER_BUDGET_W = 0.5
TARGET_P95_S = 20e-6


class DesignError(InputError):
    """Bad design-search input: unknown part, non-positive scale or capacitance, too few draws."""


@dataclass(frozen=True)
class Candidate:
    """One board design: ``nic_comp`` (F across R2, or an ``AutoComp``), op-amp ``part``, ``box_scale`` and
    ``mirror_scale`` (box-row and mirror-row star resistors times these; 1 = today's 30 kohm / 20 kohm), row-net
    capacitance ``c_row`` (F: parasitic plus any capacitor placed on purpose) and the mirror NICs' margin
    ``nic_margin_mirror`` (negative = stronger; a systematic common-mode error)."""

    name: str
    nic_comp: object = 1e-9
    part: str = "OPA2365"
    box_scale: float = 1.0
    mirror_scale: float = 1.0
    c_row: float = 5e-12
    nic_margin_mirror: float = -0.05
    c_nic: float = 2e-12

    def __post_init__(self):
        from circuitqp.devices.opamp import PARTS
        from circuitqp.realize import AutoComp
        if isinstance(self.nic_comp, str):
            if self.nic_comp != "auto":
                raise DesignError(f"candidate {self.name!r}: nic_comp {self.nic_comp!r}: use F, 'auto' or AutoComp")
            object.__setattr__(self, "nic_comp", AutoComp())
        elif not isinstance(self.nic_comp, AutoComp) and not (
                isinstance(self.nic_comp, (int, float)) and np.isfinite(self.nic_comp) and self.nic_comp >= 0):
            raise DesignError(f"candidate {self.name!r}: nic_comp {self.nic_comp!r} must be >= 0 F or an AutoComp")
        if str(self.part).upper() not in PARTS:
            raise DesignError(f"candidate {self.name!r}: unknown op-amp {self.part!r}; known {sorted(PARTS)}")
        for k in ("box_scale", "mirror_scale"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise DesignError(f"candidate {self.name!r}: {k} {v!r} must be > 0")
        if not (np.isfinite(self.c_row) and self.c_row >= 0):
            raise DesignError(f"candidate {self.name!r}: c_row {self.c_row!r} F must be >= 0")
        if not (np.isfinite(self.nic_margin_mirror) and abs(self.nic_margin_mirror) < 0.5):
            raise DesignError(f"candidate {self.name!r}: nic_margin_mirror {self.nic_margin_mirror!r} must be in "
                              "(-0.5, 0.5)")

    def config(self, base=None):
        """The ``BoardConfig`` of this candidate (other fields from ``base``, default ``BoardConfig()``). The
        scales count from the previous board's stars (``BoardConfig.previous()``: 30 kohm box, 20 kohm mirror),
        whatever ``base.r_box`` / ``base.r_mirror`` are."""
        from circuitqp.board.model import BoardConfig
        from circuitqp.realize import AutoComp
        base = base or BoardConfig()
        unit = BoardConfig.previous()
        comp = self.nic_comp
        if isinstance(comp, AutoComp) and comp.digipot_ratio is None:
            comp = replace(comp, digipot_ratio=base.nic_ratio_dyn)     # the board sets the rheostat NICs' R1 later
        return replace(base, nic_comp=comp, part=str(self.part).upper(),
                       r_box=unit.r_box * self.box_scale, r_mirror=unit.r_mirror * self.mirror_scale,
                       c_row=self.c_row, c_nic=self.c_nic, nic_margin_mirror=self.nic_margin_mirror)

    def with_port_capacitance(self, factor: float) -> "Candidate":
        """The same board with every row net's capacitance times ``factor`` but the compensation capacitors of
        the nominal design (an ``AutoComp`` is re-sized by (1 + excess) / factor - 1; a fixed C across R2 stays):
        the test of the compensation margin against a wrong parasitic estimate. For factor > 1 the NIC nets'
        parasitic capacitance is also removed (``c_nic`` = 0: the divider's capacitance helps the compensation,
        so its absence is the worst case)."""
        from circuitqp.realize import AutoComp
        comp = self.nic_comp
        if isinstance(comp, AutoComp):
            comp = replace(comp, excess=(1.0 + comp.excess) / factor - 1.0, floor=comp.floor * factor)
        return replace(self, name=f"{self.name} [C_row x{factor:g}]", nic_comp=comp, c_row=self.c_row * factor,
                       c_nic=0.0 if factor > 1 else self.c_nic)

    def describe(self) -> dict:
        from circuitqp.realize import AutoComp
        comp = (f"C_Z auto, excess {self.nic_comp.excess:g}" if isinstance(self.nic_comp, AutoComp)
                else f"{float(self.nic_comp) * 1e12:g} pF across R2")
        return {"name": self.name, "compensation": comp, "part": str(self.part).upper(),
                "box_scale": self.box_scale, "mirror_scale": self.mirror_scale, "c_row_pf": self.c_row * 1e12,
                "nic_margin_mirror": self.nic_margin_mirror}


def reference_candidate(ref=None):
    """The candidate of ``circuitqp.realize.REFERENCE`` (or of ``ref``, e.g. ``PREVIOUS_REFERENCE``)."""
    from circuitqp.realize import REFERENCE, AutoComp
    ref = REFERENCE if ref is None else ref
    b = ref["board"]
    comp = ref["nic_comp"]
    if comp == "auto":
        comp = AutoComp(ref.get("nic_comp_excess", AutoComp().excess))
    return Candidate("REFERENCE" if ref is REFERENCE else "given", nic_comp=comp, part=ref["part"],
                     box_scale=b["box_scale"], mirror_scale=b["mirror_scale"], c_row=ref["c_row"],
                     c_nic=ref["c_nic"], nic_margin_mirror=b["nic_margin_mirror"])


def board_config(ref=None, **overrides):
    """``BoardConfig`` of the ``REFERENCE`` board design (or of ``ref``; ``overrides``: other BoardConfig
    fields)."""
    from circuitqp.board.model import BoardConfig
    from circuitqp.realize import REFERENCE
    ref = REFERENCE if ref is None else ref
    cfg = reference_candidate(ref).config(BoardConfig())
    cfg = replace(cfg, c_variable=ref["c_variable"])
    return replace(cfg, **overrides) if overrides else cfg


def default_candidates() -> list:
    """The search grid: today's design first (the DC-accuracy baseline), then compensation, op-amp, fixed-row
    impedance, row capacitance and mirror margin varied one or two at a time around C_Z auto."""
    from circuitqp.realize import AutoComp
    a = AutoComp
    best = dict(part="ADA4807", box_scale=1 / 3, mirror_scale=2.0, nic_margin_mirror=0.0)
    return [
        Candidate("today: 1 nF across R2, mirror -5 %", 1e-9),
        Candidate("100 pF across R2, mirror -5 %", 1e-10),
        Candidate("C_Z x2, mirror -5 %", a(1.0)),
        Candidate("C_Z x2", a(1.0), nic_margin_mirror=0.0),
        Candidate("C_Z x1.75", a(0.75), nic_margin_mirror=0.0),
        Candidate("C_Z x1.5", a(0.5), nic_margin_mirror=0.0),
        Candidate("C_Z x1.25", a(0.25), nic_margin_mirror=0.0),
        Candidate("C_Z x1.75, TLV9062", a(0.75), part="TLV9062", nic_margin_mirror=0.0),
        Candidate("C_Z x1.75, ADA4807", a(0.75), part="ADA4807", nic_margin_mirror=0.0),
        Candidate("C_Z x1.75, box rows x1/3", a(0.75), box_scale=1 / 3, nic_margin_mirror=0.0),
        Candidate("C_Z x1.75, box and mirror rows x1/3", a(0.75), box_scale=1 / 3, mirror_scale=1 / 3,
                  nic_margin_mirror=0.0),
        Candidate("C_Z x1.75, mirror rows x2", a(0.75), mirror_scale=2.0, nic_margin_mirror=0.0),
        Candidate("C_Z x1.75, mirror rows x4", a(0.75), mirror_scale=4.0, nic_margin_mirror=0.0),
        Candidate("C_Z x1.75, row nets 10 pF", a(0.75), c_row=10e-12, nic_margin_mirror=0.0),
        Candidate("C_Z x2, ADA4807, box x1/3, mirror x2", a(1.0), **best),
        Candidate("C_Z x1.75, ADA4807, box x1/3, mirror x2", a(0.75), **best),
        Candidate("C_Z x1.5, ADA4807, box x1/3, mirror x2", a(0.5), **best),
        Candidate("C_Z x1.25, ADA4807, box x1/3, mirror x2", a(0.25), **best),
    ]


# ------------------------------------------------------------------------------------------------ the step
def mav_like_qp(rng, h, K: int = 4, push: float | None = -8.0):
    """(h (4,), A (K+8, 4), b (K+8,)) of a MAV-shaped filter QP: K CBF rows (random), the CLF row (delta
    coefficient -1), the 7 box rows in ``circuitqp.board.model.BOX_ROWS`` order. ``push``: offset (m/s^2) of CBF
    row 0, negative = a row that must be pushed against (active); None keeps its random offset."""
    from circuitqp.board.model import BOX_ROWS
    A = np.zeros((K + 1 + 7, 4))
    A[:K, :3] = rng.uniform(-30, 30, (K, 3))
    A[K, :3] = rng.uniform(-5, 5, 3)
    A[K, 3] = -1.0
    b = np.empty(K + 1 + 7)
    b[:K + 1] = rng.uniform(5, 40, K + 1)
    if push is not None:
        b[0] = push
    box = rng.uniform(4, 8, 3)
    for r, (j, sg) in enumerate(BOX_ROWS):
        A[K + 1 + r, j] = sg
        b[K + 1 + r] = 0.0 if j == 3 else box[j]
    return np.asarray(h, float), A, b


def step_qps(cfg, codes: bool = False, qp_seed: int = 12345):
    """((h, A, b) before, (h, A2, b2) after) of the benchmark's control step: the active CBF row's offset moves by
    6 and the box bounds by 0.8 (DAC codes only); ``codes``: the CBF coefficients change by up to 10 % too."""
    rng = np.random.default_rng(qp_seed)
    h, A, b = mav_like_qp(rng, cfg.h_design)
    b2 = b.copy()
    b2[0] += 6.0
    b2[-7:-1] += 0.8
    A2 = A.copy()
    if codes:
        A2[:4, :3] *= rng.uniform(0.9, 1.1, (4, 3))
    return (h, A, b), (h, A2, b2)


def qp_optimum(h, A, b) -> np.ndarray:
    """x* (4,) of min 1/2 x' diag(h) x s.t. A x <= b (casadi/daqp)."""
    import scipy.sparse as sp
    from circuitqp.qp import QP
    from circuitqp.reference import solve_reference
    return np.asarray(solve_reference(QP(sp.diags(np.asarray(h, float)), A_ineq=A, b_ineq=b)).x, float)


# ------------------------------------------------------------------------------------------------ power
def board_power(board, x=None) -> dict:
    """Supply power (W) of ``board`` at state ``x`` (default its present state): op-amp quiescent power
    (``PART_IQ`` x (V+ - V-) per NIC/superdiode op-amp), the power each op-amp output draws from the rail it
    sources from (|I_out| x |V_rail|, I_out through the macro-model's R_O), the DAC outputs' |V I|, and the
    dissipation in the array's resistors (part of the former two, listed for reference)."""
    from circuitqp.devices.opamp import opamp_model
    cfg = board.cfg
    model = opamp_model(cfg.part)
    iq = PART_IQ.get(model.part, (None, ""))[0]
    if iq is None:
        raise DesignError(f"no quiescent current recorded for op-amp {model.part!r} (PART_IQ)")
    x = board.x if x is None else x
    ckt = board.ckt
    idx = {n: i for i, n in enumerate(ckt.names)}

    def v(n):
        return 0.0 if n == "0" else float(x[idx[n]])

    n_op, p_out, p_res, p_dac = 0, 0.0, 0.0, 0.0
    for c in board.netlist.components:
        if c.kind == "R" and c.name.endswith("_O") and c.role in ("nic_opamp", "sd_opamp"):
            n_op += 1
            i = (v(c.nodes[0]) - v(c.nodes[1])) / ckt.device(c.name).value
            p_out += abs(i) * (model.v_pos if i > 0 else -model.v_neg)
        elif c.kind == "R" and c.role in ("star", "cross", "ground", "nic", "superdiode"):
            p_res += (v(c.nodes[0]) - v(c.nodes[1])) ** 2 / ckt.device(c.name).value
    # DAC channel currents: KCL at each source net from the resistive elements touching it
    for c in board.netlist.components:
        if c.kind == "V" and c.role == "rowsrc":
            net = c.nodes[0]
            i = 0.0
            for e in board.netlist.components:
                if e.kind == "R" and net in e.nodes[:2]:
                    other = e.nodes[1] if e.nodes[0] == net else e.nodes[0]
                    i += (v(net) - v(other)) / ckt.device(e.name).value
            p_dac += abs(v(net) * i)
    p_q = n_op * iq * (model.v_pos - model.v_neg)
    return {"total_w": p_q + p_out + p_dac, "quiescent_w": p_q, "opamp_output_w": p_out, "dac_w": p_dac,
            "resistors_w": p_res, "opamps": n_op, "iq_a": iq, "iq_source": PART_IQ[model.part][1]}


# ------------------------------------------------------------------------------------------------ evaluation
def board_seeds(n: int, seed: int) -> list:
    """Part seeds (n,) of boards 0..n-1 drawn from ``seed`` (as ``circuitqp.control.fleet.board_seeds``, which
    this layer may not import)."""
    return [int(s) for s in np.random.SeedSequence(int(seed)).generate_state(int(n), dtype=np.uint32)]


def _draws(cfg, draws: int, seed: int, sample_s: float, codes: bool, full: bool = True) -> dict:
    """Per-draw records of the benchmark step on ``draws`` boards of ``cfg`` (see :func:`evaluate`); ``full=False``
    records stability only (eigen-analysis at the DC points before and after the step; no transient, power or DC
    error)."""
    from circuitqp.board.model import Board
    from circuitqp.sim.stability import analyze
    from circuitqp.sim.op import operating_point
    (h, A, b), (h2, A2, b2) = step_qps(cfg, codes)
    x_star = qp_optimum(h2, A2, b2) if full else None
    ranges = np.asarray(cfg.ranges, float)
    rec = {"settling": [], "ok": [], "eig": [], "power": [], "err": [], "msgs": []}
    for s in board_seeds(int(draws), seed):
        bd = Board(cfg, seed=s)
        bd.reset(bd.program(h, A, b))
        v0 = analyze(bd.ckt, states=bd.ckt.states())
        if not full or not v0.stable:
            # eigen-analysis only (an unstable board's transient is slow and says nothing more): the DC point of
            # the step's new codes and its diode-state set
            bd.reset(bd.program(h2, A2, b2))
            r = {"settling_time_s": None, "stable": v0.stable}
        else:
            r = bd.step(bd.program(h2, A2, b2), sample_s)
        v1 = analyze(bd.ckt, states=bd.ckt.states())
        ok = bool(r["stable"]) and v0.stable and v1.stable
        rec["settling"].append(r["settling_time_s"])
        rec["ok"].append(ok)
        rec["eig"].append(max(float(v0.eigenvalues.real.max(initial=-np.inf)),
                              float(v1.eigenvalues.real.max(initial=-np.inf))))
        rec["msgs"].append(r.get("message", ""))
        if full and ok:
            rec["power"].append(board_power(bd)["total_w"])
            xdc = operating_point(bd.ckt, 0.0)
            xr = np.asarray(bd.netlist.readout.matrix, float) @ bd.readout_nodes(xdc)
            rec["err"].append((xr[:3] - x_star[:3]) / ranges * 100.0)
        else:
            rec["power"].append(np.nan)
            rec["err"].append(np.full(3, np.nan))
    return rec


#: Row-net capacitance factors at which :func:`evaluate` re-checks stability with the nominal compensation: the
#: 5 pF parasitic estimate of a compact two-layer board may be 2x high or 50 % low.
C_FACTORS = (0.5, 1.5)


def evaluate(candidate, draws: int = 20, seed: int = 0, sample_s: float = 1e-3, codes: bool = False,
             base=None, c_factors=C_FACTORS) -> dict:
    """Evaluate ``candidate`` (a :class:`Candidate` or a ``BoardConfig``) on ``draws`` boards (part seeds
    :func:`board_seeds`, the same as ``circuitqp.control.fleet.board_seeds``); see the module docstring. Returns
    the per-draw settling times and summary figures: ``stable`` (draws stable by the transient AND both
    eigen-analyses), ``settled``, ``settle_p50_s`` / ``settle_p95_s`` (None unless every draw settled) /
    ``settle_max_s``, ``worst_slowest_eig`` (1/s, the largest real part over all draws' analyses),
    ``power_w_max`` / ``power_w_median``, ``dc_rms_pct`` (RMS over draws and the three mu_qp outputs of
    (x - x*) / range, %), ``dc_max_pct``, and for a Candidate ``c_spread`` {factor: stable draws} with every
    row-net capacitance times factor and the nominal compensation (:meth:`Candidate.with_port_capacitance`)."""
    from circuitqp.board.model import BoardConfig
    if isinstance(draws, bool) or not isinstance(draws, (int, np.integer)) or draws < 1:
        raise DesignError(f"draws {draws!r} must be an integer >= 1")
    if not (np.isfinite(sample_s) and sample_s > 0):
        raise DesignError(f"sample_s {sample_s!r} s must be > 0")
    cfg = candidate.config(base) if isinstance(candidate, Candidate) else candidate
    if not isinstance(cfg, BoardConfig):
        raise DesignError(f"candidate {candidate!r}: need a Candidate or a BoardConfig")
    t_cpu, t_wall = time.process_time(), time.perf_counter()
    rec = _draws(cfg, draws, seed, sample_s, codes)
    spread = {}
    if isinstance(candidate, Candidate):
        for f in c_factors:
            rs = _draws(candidate.with_port_capacitance(f).config(base), draws, seed, sample_s, codes, full=False)
            spread[f"{f:g}"] = int(sum(rs["ok"]))
    ts = rec["settling"]
    arr = np.array([np.nan if t is None else t for t in ts])
    fin = arr[np.isfinite(arr)]
    e = np.array(rec["err"])
    pw = np.array(rec["power"])
    return {"candidate": candidate.describe() if isinstance(candidate, Candidate) else {"name": "config"},
            "draws": int(draws), "seed": int(seed), "codes_change": bool(codes), "sample_s": sample_s,
            "stable": int(sum(rec["ok"])), "settled": int(fin.size),
            "settle_p50_s": float(np.median(fin)) if fin.size else None,
            "settle_p95_s": float(np.quantile(arr, 0.95, method="higher")) if fin.size == arr.size else None,
            "settle_max_s": float(fin.max()) if fin.size else None,
            "worst_slowest_eig": float(np.max(rec["eig"])), "c_spread": spread,
            "power_w_median": float(np.nanmedian(pw)) if np.isfinite(pw).any() else None,
            "power_w_max": float(np.nanmax(pw)) if np.isfinite(pw).any() else None,
            "dc_rms_pct": float(np.sqrt(np.nanmean(e ** 2))) if np.isfinite(e).any() else None,
            "dc_max_pct": float(np.nanmax(np.abs(e))) if np.isfinite(e).any() else None,
            "settling_s": [None if t is None else float(t) for t in ts],
            "messages": [m for m in rec["msgs"] if m],
            "cpu_s": time.process_time() - t_cpu, "wall_s": time.perf_counter() - t_wall,
            "load_average": list(os.getloadavg())}


@dataclass
class SearchResult:
    """Rows (one :func:`evaluate` dict per candidate, with ``feasible`` and ``why``), the chosen row (None when no
    candidate is feasible) and the constraints used."""

    rows: list
    chosen: dict | None
    constraints: dict = field(default_factory=dict)

    def table(self) -> str:
        """Markdown table: candidate | p95 settling | worst stable margin | power | DC error | verdict."""
        lines = ["| candidate | stable | stable with C_row x" + " / x".join(
                     self.constraints.get("c_factors", ())) + " | p95 settling (us) | slowest eigenvalue (1/s) | "
                 "power max (W) | DC RMS error (% of range) | verdict |", "|---|---|---|---|---|---|---|---|"]
        for r in self.rows:
            p95 = "-" if r["settle_p95_s"] is None else f"{r['settle_p95_s'] * 1e6:.3g}"
            pw = "-" if r["power_w_max"] is None else f"{r['power_w_max']:.3g}"
            dc = "-" if r["dc_rms_pct"] is None else f"{r['dc_rms_pct']:.4g}"
            mark = "**chosen**" if self.chosen is r else (
                ("feasible, meets the target" if r.get("meets_target") else "feasible") if r["feasible"] else r["why"])
            sp = " / ".join(str(n) for n in r.get("c_spread", {}).values()) or "-"
            lines.append(f"| {r['candidate']['name']} | {r['stable']}/{r['draws']} | {sp} | {p95} | "
                         f"{r['worst_slowest_eig']:.3g} | {pw} | {dc} | {mark} |")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {"rows": self.rows, "chosen": None if self.chosen is None else self.chosen["candidate"],
                "constraints": self.constraints}


def search_design(candidates=None, draws: int = 20, seed: int = 0, power_budget_w: float = POWER_BUDGET_W,
                  target_p95_s: float = TARGET_P95_S, dc_tol: float = 0.05, codes: bool = False,
                  c_factors=C_FACTORS, progress=None) -> SearchResult:
    """Evaluate ``candidates`` (default :func:`default_candidates`; the first is the DC-accuracy baseline) on the
    same ``draws`` boards and choose, among the feasible ones that meet ``target_p95_s``, the one of least power
    (W, to 1 mW; then the faster), or the fastest feasible when none meets it. Feasible: stable and
    settled on every draw, also stable with the row capacitances times each of ``c_factors`` (nominal
    compensation), within ``power_budget_w`` (W, max over draws) and at most (1 + ``dc_tol``) x the
    baseline's DC RMS error (``meets_target`` per row). ``progress``: called with each finished row."""
    cands = default_candidates() if candidates is None else list(candidates)
    if not cands:
        raise DesignError("search_design: no candidates")
    if not (np.isfinite(power_budget_w) and power_budget_w > 0):
        raise DesignError(f"power_budget_w {power_budget_w!r} must be > 0 W")
    rows = []
    for c in cands:
        r = evaluate(c, draws, seed, codes=codes, c_factors=c_factors)
        rows.append(r)
        if progress is not None:
            progress(r)
    base_dc = rows[0]["dc_rms_pct"]
    dc_limit = None if base_dc is None else base_dc * (1.0 + dc_tol)
    for r in rows:
        why = []
        if r["stable"] < r["draws"]:
            why.append(f"unstable on {r['draws'] - r['stable']} draws")
        bad = {f: r["draws"] - n for f, n in r.get("c_spread", {}).items() if n < r["draws"]}
        if bad:
            why.append("unstable with row capacitance " + ", ".join(f"x{f} ({n} draws)" for f, n in bad.items()))
        if r["settle_p95_s"] is None:
            why.append(f"not settled on {r['draws'] - r['settled']} draws")
        if r["power_w_max"] is None or r["power_w_max"] > power_budget_w:
            why.append("over the power budget")
        if dc_limit is not None and (r["dc_rms_pct"] is None or r["dc_rms_pct"] > dc_limit):
            why.append("DC error above the baseline")
        r["feasible"] = not why
        r["why"] = "; ".join(why)
        r["meets_target"] = bool(r["feasible"] and r["settle_p95_s"] <= target_p95_s)
    feas = [r for r in rows if r["feasible"]]
    hit = [r for r in feas if r["meets_target"]]
    if hit:            # the target met: the least power among those that meet it (then the faster)
        chosen = min(hit, key=lambda r: (round(r["power_w_max"], 3), r["settle_p95_s"]))
    else:
        chosen = min(feas, key=lambda r: (r["settle_p95_s"], r["power_w_max"])) if feas else None
    return SearchResult(rows, chosen, {"draws": int(draws), "seed": int(seed), "power_budget_w": power_budget_w,
                                       "target_p95_s": target_p95_s, "dc_limit_pct": dc_limit,
                                       "c_factors": tuple(f"{f:g}" for f in c_factors),
                                       "baseline": rows[0]["candidate"]["name"]})
