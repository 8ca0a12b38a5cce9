"""Hybrid iterative refinement: digital accuracy from a part-tolerance-limited analog array in a few DAC rounds,
and proximal rounds for QPs whose Hessian is singular (LPs, semidefinite QPs).

    res = refine(qp, engine="ideal", rounds=3, board_seed=1, tolerance=1.0)
    res.x, res.rounds[-1].rel_error, res.rounds[-1].certificate, res.analog_time_s

The circuit is synthesized ONCE (:class:`FixedCircuit`): the array realizes H_c = H + rho*I (rho = 0 for a
positive definite H) and the constraint rows; a "board" draws its part values once (seeded resistor tolerance and
NIC mismatch, :mod:`circuitqp.board.variations`). Round 0 applies the design's row inputs, as a one-shot solve
does. Every later round k forms the residual (correction) problem of the current iterate (x_k, lambda_k)::

    min_d  1/2 d' H_c d + (H x_k + f + A' lam_hat)' d     s.t.  A_i d <= b_i - A_i x_k   (inequality rows)
                                                                A_i d  = b_i - A_i x_k   (equality rows)

(A, b: the one-sided rows of the array: A_ineq rows, bounds, A_eq rows), with lam_hat = lam_k the multipliers read
from the circuit in the previous round, multiplies its linear term and right-hand sides by a scale factor sigma so
the row inputs and node voltages use the full rail range (scaled iterative refinement, Weber, Sager & Gleixner
2019), sets ONLY the row sources (the DAC) to the new values, reads the node and row voltages (the ADC), and
corrects ``x_{k+1} = x_k + d / sigma``, ``lam_{k+1} = lam_k + nu / sigma`` (nu: the circuit's row multipliers).
The diodes only pass nu >= 0, so the active rows get a dual margin whose own response (one more solve per active
set) is subtracted by superposition, giving signed corrections (the board is linear for fixed diode states). The
conductances never change between rounds (checked every round, ``RefineRound.conductances_fixed``). With rho > 0
each round is an inexact proximal-point step from x_k (the linear term uses the true H, the circuit H + rho I).
Theory and measured rates: docs/refinement.md.

Modelled analog time of a round (:class:`PartTimings`): DAC frames for every row source that changes + the DAC's
output settling + the array's settling window + one ADC conversion per read channel (variable nodes z_j, zn_j and
each constraint row's tail node). Sources of the figures: :class:`PartTimings`.
"""
from __future__ import annotations

import time as _time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.array import INEQ
from circuitqp.errors import (InfeasibleError, InputError, NgspiceError, NotPositiveDefiniteError, RangeError,
                              SimulationError)
from circuitqp.netlist.ir import GROUND, Component, Netlist
from circuitqp.qp import QP

ENGINES = ("ideal", "native", "ngspice")


class RefineError(InputError):
    """Bad refinement parameters (rounds, rho, tolerance, engine, timings)."""


# ------------------------------------------------------------------------------------------------------ timings
@dataclass(frozen=True)
class PartTimings:
    """Per-round interface timing (s). Defaults and their sources:

    * ``dac_frame_s`` = 24 bit / 21 MHz: MAX5725 (Maxim 19-6432) 24-bit SPI frame per channel at the STM32F405's
      21 MHz SPI clock, plus ``dac_gap_s`` = 50 ns CS gap per frame (as :mod:`circuitqp.control.timing`);
    * ``dac_settle_s`` = 4.5 us: MAX5725 output settling time (data sheet, typical, 1/4 to 3/4 scale);
    * ``settle_s``: the array's settling window per round. Default 0.5435 ms = the paper's Table I hybrid budget
      (0.6 ms) minus its other terms (``TimingModel().default_settle_s()``); the op-amp reference design measures
      0.29 ms to 1 % of range (docs/transient.md), so the default is a conservative allocation, not a measurement;
    * ``adc_s_per_channel`` = 0.5 us: STM32F405 12-bit ADC at 36 MHz, 15 + 3 cycles per channel (ST DS8626).
    """

    dac_frame_s: float = 24 / 21e6
    dac_gap_s: float = 50e-9
    dac_settle_s: float = 4.5e-6
    settle_s: float = 0.6e-3 - 5.64928571428572e-05
    adc_s_per_channel: float = 0.5e-6

    def __post_init__(self):
        for k in ("dac_frame_s", "dac_gap_s", "dac_settle_s", "settle_s", "adc_s_per_channel"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise RefineError(f"PartTimings.{k} = {v!r}: must be a finite number >= 0 (s)")

    def round_time(self, n_dac: int, n_adc: int) -> dict:
        """Breakdown {dac, dac_settle, settle, adc, total} (s) of one round writing ``n_dac`` row sources and
        reading ``n_adc`` channels."""
        t = {"dac": n_dac * (self.dac_frame_s + self.dac_gap_s), "dac_settle": self.dac_settle_s if n_dac else 0.0,
             "settle": self.settle_s, "adc": n_adc * self.adc_s_per_channel}
        t["total"] = sum(t.values())
        return t


# ------------------------------------------------------------------------------------------------------ board
def board_variations(tolerance: float, nic_tol: float = 0.0, nic_margin: float = 0.0) -> list:
    """Variation specs of a board with ``tolerance`` % resistors (uniform, every R) and the NIC set resistors
    trimmed to the realized stars with ``nic_tol`` % mismatch and conductance margin ``nic_margin`` (fraction).
    Defaults: an exactly trimmed NIC (each row stays a hard constraint; only its star weights and the Hessian's
    resistors carry the tolerance). ``nic_tol=0.1, nic_margin=-0.01`` is the report's main-sweep board (NICs 1 %
    stronger, needed for the op-amp realization's stability), on which the rounds converge at the slower penalty
    rate of docs/refinement.md."""
    return [{"name": "resistor_tol", "tol_pct": float(tolerance)},
            {"name": "nic_mismatch", "tol_pct": float(nic_tol), "matched": True, "margin": float(nic_margin)}]


def _conductance_signature(nl: Netlist) -> np.ndarray:
    """Values of every R (ohm) and G (S) element, netlist order: what the digipots/parts realize."""
    return np.array([c.value for c in nl.components if c.kind in ("R", "G")], dtype=float)


# ------------------------------------------------------------------------------------------------------ fixed circuit
class FixedCircuit:
    """A synthesized array whose conductances are fixed and whose row sources take new values ("fixed circuit,
    new right-hand side"): the DAC path of every refinement round.

    ``design``: a :class:`circuitqp.synth.Design` (its H is H_c, e.g. H + rho I); ``board``: variation specs
    (:func:`board_variations`) drawn once with ``board_seed``, or None for the nominal parts. Every constraint row
    gets a row source (a zero-input equality row tied to ground in the design gets a 0 V source, so it can be
    driven). ``inputs(f, rhs)`` maps a linear term f (n,) and one-sided right-hand sides rhs (m,) to row-source
    voltages (V, (rows,)) and the readout offset x0 = -H_c^-1 f (n,) exactly as synthesize's reductions do
    (ShiftLinearTerm, then v_in = s * alpha_i * b'_i / S_i), without re-synthesis."""

    def __init__(self, design, board=None, board_seed: int | None = None, engine: str = "ideal",
                 timeout: float = 60.0, dac_bits: int | None = None, adc_bits: int | None = None):
        from circuitqp.board import variations as V
        if engine not in ENGINES:
            raise RefineError(f"engine {engine!r}: use one of {', '.join(ENGINES)}")
        self.design, self.engine, self.timeout = design, engine, float(timeout)
        self.dac_bits, self.adc_bits = dac_bits, adc_bits
        arr = design.array
        self.arr = arr
        qpc = design.qp
        n = qpc.n
        self.n = n
        self.s = float(design.volts_per_unit)
        self.kappa = float(arr.kappa)
        self.S = arr.row_sums()
        self.alpha = np.asarray(arr.info.get("row_scale"), float)
        self.kind = np.asarray(arr.kind)
        origin = list(arr.row_origin)
        self.origin = origin
        split = np.array([o[0] == "split" for o in origin])
        self.rows = np.flatnonzero(~split)            # constraint rows (circuit row index)
        self.m = self.rows.size
        # one-sided rows in x: A_row (m, n), and where each right-hand side comes from
        A_in, A_eq = qpc.A_ineq.tocsr(), qpc.A_eq.tocsr()
        blocks = []
        for i in self.rows:
            kind, j = origin[i]
            if kind == "A_ineq":
                blocks.append(A_in[j])
            elif kind == "A_eq":
                blocks.append(A_eq[j])
            elif kind in ("ub", "fixed"):
                blocks.append(sp.csr_matrix(([1.0], ([0], [j])), shape=(1, n)))
            elif kind == "lb":
                blocks.append(sp.csr_matrix(([-1.0], ([0], [j])), shape=(1, n)))
            else:  # pragma: no cover - synthesize only makes these kinds
                raise SimulationError(f"unknown row origin {kind!r}")
        self.A = sp.vstack(blocks).tocsr() if blocks else sp.csr_matrix((0, n))
        self.row_ineq = self.kind[self.rows] == INEQ
        Hc = sp.csc_matrix(qpc.H)
        self._lu = spla.splu(Hc)
        self.Hc = qpc.H
        # the row sources: every constraint row gets one
        from circuitqp.board.variations import copy_for_variation
        nl = copy_for_variation(design.netlist)
        src = {}
        for c in list(nl.components):
            if c.role == "rowsrc":
                src[int(c.meta["row"])] = c.name
        for c in list(nl.components):
            if c.role == "negres" and GROUND in (c.nodes[1],):
                i = int(c.meta["row"])
                node = f"s{i}"
                c.nodes = (c.nodes[0], node, c.nodes[2], node)
                nl.add(Component("V", f"VIN{i}", (node, GROUND), 0.0, role="rowsrc", meta={"row": i}))
                src[i] = f"VIN{i}"
        self.src = [src[int(i)] for i in self.rows]
        self.tail = [(f"m{i}" if self.kind[i] == INEQ else f"c{i}") for i in self.rows]
        self.nominal = nl
        self.board_specs = V.parse_variations(board or [])
        rng = np.random.default_rng(board_seed)
        self.board = V.apply_variations(nl, self.board_specs, rng) if self.board_specs else copy_for_variation(nl)
        self.signature = _conductance_signature(self.board)
        self.v_design = np.array([self.board[nm].value for nm in self.src], dtype=float)
        self._on = design.dc_on
        self._self_check()

    # ------------------------------------------------------------------ maps
    def rhs(self, qp: QP) -> np.ndarray:
        """One-sided right-hand sides (m,) of ``qp`` (same structure as the design's QP) in circuit row order."""
        out = np.empty(self.m)
        for k, i in enumerate(self.rows):
            kind, j = self.origin[i]
            out[k] = {"A_ineq": lambda: qp.b_ineq[j], "A_eq": lambda: qp.b_eq[j], "ub": lambda: qp.ub[j],
                      "fixed": lambda: qp.ub[j], "lb": lambda: -qp.lb[j]}[kind]()
        return out

    def inputs(self, f: np.ndarray, rhs: np.ndarray):
        """Row-source voltages v (m,) (V, unclamped) and readout offset x0 (n,) for linear term f (n,) and
        one-sided right-hand sides rhs (m,): x0 = -H_c^-1 f, b' = rhs - A x0, v_i = s alpha_i b'_i / S_i."""
        x0 = -self._lu.solve(np.asarray(f, float))
        bp = np.asarray(rhs, float) - self.A @ x0
        v = self.s * self.alpha[self.rows] * bp / self.S[self.rows]
        return v, x0

    def schur_diag(self, rows: np.ndarray) -> np.ndarray:
        """A_i H_c^-1 A_i' for the given one-sided rows (k,) (digital: one solve with H_c's LU per new row)."""
        if not hasattr(self, "_schur"):
            self._schur = {}
        out = np.empty(len(rows))
        for k, i in enumerate(rows):
            i = int(i)
            if i not in self._schur:
                a = self.A[i].toarray().reshape(-1)
                self._schur[i] = max(float(a @ self._lu.solve(a)), 1e-300)
            out[k] = self._schur[i]
        return out

    def multipliers(self, pi: np.ndarray) -> np.ndarray:
        """Row multipliers (m,) in the QP's units from the rows' normalized currents pi_i = v_in,i - V(tail_i) (V):
        lam_i = alpha_i pi_i / (s kappa) (stationarity of the array, H_n v + W' pi = 0, mapped through the sign
        split, the row scaling and the voltage scale)."""
        return self.alpha[self.rows] * pi / (self.s * self.kappa)

    def split_duals(self, qp: QP, lam: np.ndarray) -> dict:
        """Row multipliers (m,) -> {"ineq" (p,), "eq" (q,), "lb" (n,), "ub" (n,)} (circuitqp.certificate's
        convention: H x + f + A_ineq' y_ineq + A_eq' y_eq + y_ub - y_lb = 0)."""
        out = {"ineq": np.zeros(qp.p), "eq": np.zeros(qp.q), "lb": np.zeros(qp.n), "ub": np.zeros(qp.n)}
        for k, i in enumerate(self.rows):
            kind, j = self.origin[i]
            v = float(lam[k])
            if kind == "A_ineq":
                out["ineq"][j] += v
            elif kind == "A_eq":
                out["eq"][j] += v
            elif kind == "ub":
                out["ub"][j] += v
            elif kind == "lb":
                out["lb"][j] += v
            else:   # fixed variable: one free multiplier, split by sign
                out["ub"][j] += max(v, 0.0)
                out["lb"][j] += max(-v, 0.0)
        return out

    def _self_check(self) -> None:
        """The input map reproduces the design's own row inputs (rows synthesize did not clamp or guard)."""
        v, _ = self.inputs(self.design.qp.f, self.rhs(self.design.qp))
        target = self.design.array.v_in()[self.rows]
        scale = max(float(np.abs(target).max(initial=0.0)), 1e-300)
        if not np.allclose(v, target, rtol=1e-7, atol=1e-9 * scale):
            k = int(np.argmax(np.abs(v - target)))
            raise SimulationError(f"refine: the input map disagrees with the design at row {int(self.rows[k])} "
                                  f"({v[k]:.6g} V vs {target[k]:.6g} V)")

    # ------------------------------------------------------------------ one analog solve
    def solve(self, v: np.ndarray) -> dict:
        """Set the row sources to ``v`` (V, (m,); quantized by the DAC when ``dac_bits``), solve the board with the
        engine, and return {"volts": {node: V}, "on": diode states or None, "v": the applied sources}. Raises
        SimulationError when the conductances changed (they must not)."""
        from circuitqp.board.variations import quantize
        rail = self.design.config.v_rail
        v = np.asarray(v, float)
        if self.dac_bits:
            v = quantize(v, self.dac_bits, -rail, rail)
        for nm, val in zip(self.src, v):
            self.board[nm].value = float(val)
        if not np.array_equal(_conductance_signature(self.board), self.signature):   # pragma: no cover
            raise SimulationError("refine: the board's conductances changed between rounds")
        on = None
        if self.engine == "ideal":
            from circuitqp.sim.dc import solve_dc
            op = solve_dc(self.board, check=False, initial_on=self._on)
            volts, on = op.voltages, op.diode_on
            self._on = on
        elif self.engine == "native":
            from circuitqp.sim.mna import Circuit
            from circuitqp.sim.transient import operating_point
            ckt = Circuit(self.board)
            x = operating_point(ckt)
            volts = {GROUND: 0.0, **{nm: float(x[ckt.index[nm]]) for nm in self.board.nodes() if nm != GROUND}}
        else:
            from circuitqp.sim.dc import solve_dc
            from circuitqp.sim.ngspice_proc import run_op_isolated
            from circuitqp.synth import _nodeset
            try:    # Newton's starting point: the piecewise-linear point of the same board (as synthesize does)
                op = solve_dc(self.board, check=False, initial_on=self._on)
                self._on = op.diode_on
                self.board.meta["nodeset"] = _nodeset(self.board, self.design.config.diode_model[1], op=op)
            except SimulationError:
                self.board.meta.pop("nodeset", None)
            try:
                volts = run_op_isolated(self.board, timeout=self.timeout)
            except NgspiceError:
                if "nodeset" not in self.board.meta:
                    raise
                self.board.meta.pop("nodeset")      # Newton from ngspice's own start, once
                volts = run_op_isolated(self.board, timeout=self.timeout)
        if self.adc_bits:
            volts = {k: float(quantize(val, self.adc_bits, -rail, rail)) for k, val in volts.items()}
        return {"volts": volts, "on": on, "v": v}

    def states(self, res: dict, lam: np.ndarray) -> np.ndarray:
        """Conducting rows (m,) bool: equality rows always; inequality rows from the ideal engine's diode states, or
        (native, ngspice) a row multiplier above 1e-7 of the largest."""
        on = ~self.row_ineq.copy()
        if res.get("on") is not None:
            on[self.row_ineq] = [bool(res["on"].get(f"DR{int(i)}", False)) for i in self.rows[self.row_ineq]]
        else:
            thr = 1e-7 * max(float(np.abs(lam).max(initial=0.0)), 1e-300)
            on[self.row_ineq] = lam[self.row_ineq] > thr
        return on

    def read(self, res: dict, x0: np.ndarray):
        """(d (n,) in the QP's units, row multipliers (m,), max |V| over every node (V)) from a solve result."""
        volts = res["volts"]
        ro = self.design.netlist.readout
        vv = np.array([volts.get(nm, 0.0) for nm in ro.nodes], float)
        d = np.asarray(ro.matrix @ vv).reshape(-1) + x0
        tails = np.array([volts.get(t, 0.0) for t in self.tail], float)
        pi = res["v"] - tails
        vmax = max(abs(val) for val in volts.values())
        return d, self.multipliers(pi), float(vmax)


# ------------------------------------------------------------------------------------------------------ results
@dataclass
class RefineRound:
    """One round: iterate x (n,), multipliers {"ineq","eq","lb","ub"}, ``rel_error`` |x - x_ref|_inf /
    max(1, |x_ref|_inf), ``obj_error`` |f(x) - f_ref| / max(1, |f_ref|), the KKT ``certificate``
    (circuitqp.certificate), ``kkt`` = max of its four KKT figures, ``scale`` sigma (1 in round 0), ``retries``
    (re-solves after an over-range / clamped-row check), ``time`` {dac, dac_settle, settle, adc, total} (s, all
    solves of the round), ``conductances_fixed`` (the board's R/G values equal round 0's)."""

    k: int
    x: np.ndarray
    multipliers: dict
    rel_error: float | None
    obj_error: float | None
    kkt: float
    certificate: object
    scale: float
    retries: int
    time: dict
    conductances_fixed: bool
    active: int
    mode: str = "one-shot"
    wall_s: float = 0.0

    def as_dict(self) -> dict:
        return {"round": self.k, "x": [float(v) for v in self.x],
                "multipliers": {k: [float(v) for v in np.asarray(d)] for k, d in self.multipliers.items()},
                "rel_error": self.rel_error, "obj_error": self.obj_error, "kkt": self.kkt,
                "certificate": self.certificate.as_dict() if self.certificate is not None else None,
                "scale": self.scale, "retries": self.retries, "time_s": self.time,
                "conductances_fixed": self.conductances_fixed, "active_rows": self.active, "mode": self.mode,
                "wall_s": self.wall_s}


@dataclass
class RefineResult:
    """Result of :func:`refine`: final x (n,), ``rounds`` (list of RefineRound, round 0 first), ``rho`` (the
    proximal weight realized, 0 for positive definite H), ``rho_rule`` (how it was chosen), ``analog_time_s``
    (sum of the modelled round times, s), ``engine``, ``board`` (variation specs), ``reference`` info,
    ``stopped``: why the rounds ended early ("" when all ran; e.g. a round found no operating point)."""

    x: np.ndarray
    rounds: list
    rho: float
    rho_rule: str
    analog_time_s: float
    engine: str
    board: list
    reference: dict
    design_summary: dict = field(default_factory=dict)
    stopped: str = ""

    @property
    def multipliers(self) -> dict:
        return self.rounds[-1].multipliers

    def as_dict(self) -> dict:
        return {"x": [float(v) for v in self.x], "rho": self.rho, "rho_rule": self.rho_rule,
                "analog_time_s": self.analog_time_s, "engine": self.engine, "board": self.board,
                "reference": self.reference, "design": self.design_summary, "stopped": self.stopped,
                "rounds": [r.as_dict() for r in self.rounds]}


# ------------------------------------------------------------------------------------------------------ rho
def choose_rho(qp: QP, r_min: float = 100.0, r_max: float = 10e6, force: bool = False) -> tuple:
    """Proximal weight rho (QP units of H) for a singular H, and the rule as text.

    The array realizes kappa (H + rho I) with conductances in [1/r_max, 1/r_min]; the smallest diagonal it can
    realize next to the largest is about (r_min / r_max) of it, and the proximal rate on a direction of curvature
    h is rho / (h + rho), so rho is made as small as the resistor range allows with a 100x margin:
    ``rho = 100 * (r_min / r_max) * max|H_ij|`` (= 1e-3 max|H_ij| for the default 100 ohm..10 Mohm). An LP (H = 0)
    has no Hessian scale; its prox step is a projected step of length |f| / rho, so rho is set from the data so
    that the step is 100x the size of the problem: ``rho = 0.01 max|f| / max(1, max finite |bound|, max|b|)``
    (small rho: the regularized LP's solution is an LP solution for rho below a threshold, Mangasarian & Meyer
    1979, so round 0 already lands on an optimal vertex and the rounds remove the board's error). ``force``: a
    positive definite H that the array cannot realize gets the same rule (its dominance deficit makes it fit)."""
    hmax = float(abs(qp.H).max()) if qp.H.nnz else 0.0
    if hmax > 0:
        from circuitqp.reductions.qp_steps import dominance_margin
        deficit = float(max(0.0, -float(dominance_margin(qp.H).min())))
        rho_r = 100.0 * (r_min / r_max) * hmax
        rho = max(rho_r, 1.05 * deficit)
        return rho, (f"rho = max(100 * (R_min/R_max) * max|H_ij|, 1.05 * dominance deficit) = max({rho_r:.4g}, "
                     f"{1.05 * deficit:.4g}) = {rho:.4g} (H + rho I diagonally dominant: no dense change of "
                     f"variables)")
    fin = [np.abs(v[np.isfinite(v)]) for v in (qp.lb, qp.ub, qp.b_ineq, qp.b_eq)]
    size = max([1.0] + [float(v.max()) for v in fin if v.size])
    fmax = float(np.abs(qp.f).max(initial=0.0))
    rho = 0.01 * max(fmax, 1e-12) / size
    return rho, f"LP: rho = 0.01 max|f| / max(1, max|bound|, max|b|) = 0.01 * {fmax:.4g} / {size:.4g} = {rho:.4g}"


# ------------------------------------------------------------------------------------------------------ refine
def _kkt_figure(cert) -> float:
    return float(max(cert.primal_infeasibility, cert.stationarity, cert.dual_infeasibility, cert.complementarity))


def _rel(x, ref) -> float:
    return float(np.abs(x - ref).max(initial=0.0) / max(1.0, float(np.abs(ref).max(initial=0.0))))


def refine(qp: QP, engine: str = "ideal", rounds: int = 3, rho: float | None = None, board_seed: int | None = None,
           tolerance: float = 0.0, board=None, reference: str | None = "daqp", timings: PartTimings | None = None,
           config=None, hessian: str = "exact", timeout: float = 60.0, dac_bits: int | None = None,
           adc_bits: int | None = None, eps_prior: float = 0.02, margin: float = 10.0, stop_kkt: float = 1e-13,
           max_retries: int = 4, design=None, dual_step: bool = True, guard: float | None = None,
           stop_when=None) -> RefineResult:
    """Solve ``qp`` on a fixed analog array with ``rounds`` refinement rounds after the one-shot round 0.

    engine: "ideal" (exact piecewise-linear DC of the board, circuitqp.sim.dc), "native" (the native engine's DC
    operating point, circuitqp.sim.transient), "ngspice" (``.op`` in the killable worker, ``timeout`` s).
    rho: proximal weight; None = 0 for a positive definite H, :func:`choose_rho` for a singular one; a number
    forces it. board: variation specs (circuitqp.board.variations), or None with ``tolerance`` % > 0 (or a
    ``board_seed``) for :func:`board_variations`; the parts are drawn once with ``board_seed`` (default 0).
    reference: "daqp"/"qpoases" for rel_error (casadi; None skips it). dac_bits/adc_bits: quantize row sources
    and readings over +-v_rail. Signed multiplier corrections: the active rows get a dual margin
    beta = margin * eps * |last multiplier change|_inf (eps: the board's measured contraction, ``eps_prior``
    until measured) and the margin's own response (solve B, once per active set) is subtracted by superposition
    (docs/refinement.md); ``dual_step``: a fallback round's dual Newton step for rows pulled off; ``guard`` (V):
    smallest reverse voltage of a non-conducting row (default 1e-4 for ngspice, else 0). stop_kkt: stop once the
    KKT figure is below it; ``stop_when(round) -> bool``: another stop test. ``design``: reuse a synthesized
    design of H + rho I. Raises RefineError / the InputError family for bad input, SimulationError when the
    board has no operating point for the design's own inputs."""
    from circuitqp.certificate import certify
    from circuitqp.synth import ArrayConfig, synthesize
    t_wall = _time.perf_counter()
    if not isinstance(qp, QP):
        raise RefineError(f"refine: qp must be a circuitqp.qp.QP, got {type(qp).__name__}")
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 0 or rounds > 10000:
        raise RefineError(f"--rounds {rounds!r}: must be an integer in 0..10000")
    if engine not in ENGINES:
        raise RefineError(f"--engine {engine!r}: use one of {', '.join(ENGINES)}")
    if rho is not None and not (isinstance(rho, (int, float)) and np.isfinite(rho) and rho >= 0):
        raise RefineError(f"--rho {rho!r}: must be a finite number >= 0")
    if not (isinstance(tolerance, (int, float)) and np.isfinite(tolerance) and 0 <= tolerance < 100):
        raise RefineError(f"--tolerance {tolerance!r}: must be a percentage in [0, 100)")
    if not (isinstance(eps_prior, (int, float)) and 0 < eps_prior < 1):
        raise RefineError(f"eps_prior {eps_prior!r}: must be in (0, 1)")
    if not (isinstance(margin, (int, float)) and np.isfinite(margin) and margin >= 0):
        raise RefineError(f"margin {margin!r}: must be a finite number >= 0")
    timings = timings or PartTimings()
    if guard is None:
        guard = 1e-4 if engine == "ngspice" else 0.0
    config = config or ArrayConfig()
    if board is None and (tolerance > 0 or board_seed is not None):
        board = board_variations(tolerance)
    seed = 0 if board_seed is None else int(board_seed)
    # ---- the circuit, built once ------------------------------------------------------------------------------
    rule = "H positive definite: no proximal term"
    if design is None:
        design = None
        if rho is None:
            try:
                qp.check_convex()
                rho_v = 0.0
                try:
                    design = synthesize(qp, hessian=hessian, config=config)
                except RangeError as exc:
                    # positive definite but not realizable (e.g. the dense change of variables of a non-dominant
                    # H): the proximal term makes H + rho I diagonally dominant instead
                    rho_v, rule = choose_rho(qp, config.r_min, config.r_max, force=True)
                    if rho_v <= 0:
                        raise
                    rule = f"H positive definite but not realizable ({str(exc)[:80]}...): " + rule
            except NotPositiveDefiniteError:
                rho_v, rule = choose_rho(qp, config.r_min, config.r_max)
        else:
            rho_v, rule = float(rho), f"rho = {float(rho):.4g} (given)"
        if design is not None:
            pass
        elif rho is None and rho_v > 0:
            # the smallest of rho * 10^j (j = 0..6) whose H + rho I the resistor range realizes
            for j in range(7):
                try:
                    design = synthesize(qp, hessian=hessian, config=config, regularize=rho_v)
                    break
                except RangeError:
                    if j == 6:
                        raise
                    rho_v *= 10.0
            if j:
                rule += f"; x10^{j} = {rho_v:.4g}: the smallest that fits the resistor range"
        else:
            design = synthesize(qp, hessian=hessian, config=config, regularize=rho_v)
    else:
        rho_v = float(rho or 0.0)
        rule = "given design"
    fc = FixedCircuit(design, board=board, board_seed=seed, engine=engine, timeout=timeout, dac_bits=dac_bits,
                      adc_bits=adc_bits)
    ref = None
    refinfo = {}
    if reference:
        from circuitqp.reference import solve_reference
        ref = solve_reference(qp, reference)
        refinfo = {"solver": ref.solver, "objective": float(ref.objective)}
    b_row = fc.rhs(qp)
    A = fc.A
    H = qp.H
    f = qp.f
    rail = config.v_rail
    target = rail * (1 - config.headroom)
    n_adc = 2 * fc.n + fc.m
    out = []

    def record(k, x, lam, sigma, retries, tsum, active, mode="one-shot"):
        duals = fc.split_duals(qp, lam)
        cert = certify(qp, x, duals["ineq"], duals["eq"], duals["lb"], duals["ub"],
                       reference_x=None if ref is None else ref.x, tol=1e-6, duals_source="circuit (refined)")
        rel = None if ref is None else _rel(x, ref.x)
        oe = None if ref is None else float(abs(qp.objective(x) - ref.objective) / max(1.0, abs(ref.objective)))
        fixed = bool(np.array_equal(_conductance_signature(fc.board), fc.signature))
        out.append(RefineRound(k=k, x=x.copy(), multipliers=duals, rel_error=rel, obj_error=oe,
                               kkt=_kkt_figure(cert),
                               certificate=cert, scale=float(sigma), retries=retries, time=tsum,
                               conductances_fixed=fixed, active=int(active), mode=mode,
                               wall_s=_time.perf_counter() - t_wall))

    def add_time(tsum, t):
        for key, val in t.items():
            tsum[key] = tsum.get(key, 0.0) + val

    # ---- round 0: the design's own inputs ------------------------------------------------------------------------
    try:
        res = fc.solve(fc.v_design)
    except InfeasibleError as exc:
        raise SimulationError(f"refine: the board (variations {fc.board_specs}, seed {seed}) has no consistent "
                              f"operating point for the design's inputs ({exc})") from None
    x0_design = np.asarray(design.netlist.readout.offset, float)
    x, lam, vmax = fc.read(res, x0_design)
    clamped0 = set(int(i) for i in design.clamped_rows)
    for k, i in enumerate(fc.rows):
        if int(i) in clamped0:
            lam[k] = 0.0
    on = fc.states(res, lam)
    for k, i in enumerate(fc.rows):
        if int(i) in clamped0:
            on[k] = False
    lam = np.where(fc.row_ineq & ~on, 0.0, lam)     # a row that does not conduct has no multiplier
    t0 = {}
    add_time(t0, timings.round_time(fc.m, n_adc))
    active = int(np.sum(fc.row_ineq & (lam > 0)))
    vin_nc = np.abs(fc.v_design)
    ratio = vmax / max(float(vin_nc.max(initial=0.0)), 1e-300)
    record(0, x, lam, 1.0, 0, t0, active)
    eps = float(eps_prior)
    ineq = fc.row_ineq
    dl_prev = float(np.abs(lam[ineq]).max(initial=0.0))      # size of the last multiplier change (|lam_0 - 0|)
    cache = {}                                                # active set -> margin response per unit (d, nu)
    stopped = ""
    for k in range(1, rounds + 1):
        if (stop_kkt and out[-1].kkt <= stop_kkt) or (stop_when is not None and stop_when(out[-1])):
            break
        lam_prev = lam.copy()
        act = ineq & on & (lam > 0)      # rows conducting in the last round
        lam_use = lam.copy()
        g0 = H @ x + f
        r = b_row - A @ x
        tsum = {}
        retries = 0
        sigma = None
        beta = margin * eps * dl_prev
        while True:
            if not act.any():
                beta = 0.0
            g = g0 + A.T @ lam_use                              # dual-shifted gradient (signed multipliers)
            gB = -(A[np.flatnonzero(act)].T @ np.full(int(act.sum()), beta)) if beta > 0 else np.zeros(fc.n)
            u, ux0 = fc.inputs(g + gB, r)                      # physical solve A at sigma = 1
            uB, uxB = fc.inputs(gB, np.where(act | ~ineq, 0.0, r))   # the margin alone (solve B) at sigma = 1
            clampable = ineq & ~act & (u > 0)
            if sigma is None:
                umax = float(np.abs(u[~clampable]).max(initial=0.0))
                sigma = min(target / max(umax * max(ratio, 1.0), 1e-300), 1e300)
            v = sigma * u
            clamp = clampable & (v > target)
            v = np.where(clamp, target, v)
            if guard > 0:   # SPICE: a non-conducting row keeps a reverse voltage of at least ``guard`` (V)
                v = np.where(clampable & ~clamp, np.maximum(v, guard), v)
            over = (~clamp) & (np.abs(v) > target * (1 + 1e-9))
            if np.any(over):
                sigma = sigma * target / float(np.abs(v[over]).max())
                continue
            add_time(tsum, timings.round_time(fc.m, n_adc))
            try:
                res = fc.solve(v)
            except (InfeasibleError, SimulationError) as exc:
                # the rows tightened at the rail cut off the correction (no operating point inside the rails), or
                # SPICE did not converge: the same correction at a smaller scale
                if retries >= max_retries:
                    stopped = f"round {k}: no operating point after {retries + 1} solves ({type(exc).__name__})"
                    break
                retries += 1
                sigma *= 0.25
                continue
            d, nu_s, vmax = fc.read(res, sigma * ux0)
            on_a = fc.states(res, nu_s)
            bad_clamp = clamp & on_a
            umax_used = float(np.abs(v[~clamp]).max(initial=0.0))
            ratio = vmax / max(umax_used, 1e-300)
            if retries < max_retries and (vmax > rail or np.any(bad_clamp)):
                retries += 1
                shrink = min(target / vmax, 1.0) if vmax > rail else 1.0
                if np.any(bad_clamp):   # a row tightened at the rail conducts: bring it inside the range
                    shrink = min(shrink, 0.5 * float(np.min(target / (sigma * u[bad_clamp]))))
                sigma *= shrink
                continue
            if retries < max_retries and beta > 0 and not np.array_equal(on_a[ineq], act[ineq]):
                # the active set changed: rows that left drop their multiplier, rows that came on join; again
                retries += 1
                left = act & ~on_a
                if np.any(left) and beta < float(lam_use[left].max()):
                    beta *= 10.0            # the margin was smaller than a multiplier's error: widen it
                    act = act | (ineq & on_a)
                else:
                    lam_use[left] = 0.0     # rows that leave even with the full margin: their multiplier is 0
                    act = ineq & on_a
                    beta = beta if beta > 0 else margin * eps * max(dl_prev, float(np.abs(lam_use).max()))
                continue
            break
        if stopped:
            break
        mode = "fallback"
        if beta > 0 and np.array_equal(on_a[ineq], act[ineq]):
            # superposition: the same diode states in A and B, so A - B is the board's answer to the residual
            key = np.packbits(act).tobytes()
            if key not in cache:
                vB = sigma * uB
                vB = np.where(ineq & ~act & (vB > target), target, vB)   # off rows: kept off, clamped as in A
                cB = 1.0
                for _ in range(2):      # B is positively homogeneous: an over-range B is re-measured smaller
                    add_time(tsum, timings.round_time(fc.m, n_adc))
                    try:
                        resB = fc.solve(cB * vB)
                        dB, nuB, vmaxB = fc.read(resB, cB * sigma * uxB)
                        onB = fc.states(resB, nuB)
                    except (InfeasibleError, SimulationError):
                        onB, vmaxB = None, np.inf
                        break
                    if vmaxB <= rail:
                        break
                    cB *= target / vmaxB
                dB, nuB = (dB / cB, nuB / cB) if onB is not None else (None, None)
                if onB is not None and np.array_equal(onB[ineq], act[ineq]) and vmaxB <= rail:
                    cache[key] = (dB / (sigma * beta), nuB / (sigma * beta))
            if key in cache:
                dB1, nuB1 = cache[key]
                d = d - dB1 * sigma * beta
                nu_s = nu_s - nuB1 * sigma * beta
                mode = "superposition"
        elif beta == 0:
            mode = "plain"
        nu = nu_s / sigma
        nu[clamp] = 0.0
        dx = d / sigma
        x = x + dx
        if mode in ("superposition", "plain"):
            lam = lam_use + nu
        else:   # the margin stays in: lam_hat = lam - beta on the active rows
            lam_hat = np.where(act, lam_use - beta, lam_use)
            lam = lam_hat + nu
            if dual_step:
                # rows the shifted multiplier pulled off (diode off): one dual Newton step on that row alone,
                # lam_i -= slack_i / (A_i H_c^-1 A_i')
                off = act & ~on_a
                if np.any(off):
                    slack = (r - A @ dx)[off]
                    lam[off] = lam_hat[off] - np.maximum(slack, 0.0) / fc.schur_diag(np.flatnonzero(off))
        lam[ineq] = np.maximum(lam[ineq], 0.0)
        on = on_a.copy()
        dl = float(np.abs((lam - lam_prev)[ineq]).max(initial=0.0))
        if dl > 0 and dl_prev > 0 and mode == "superposition":
            eps = float(np.clip(dl / dl_prev, 1e-9, 0.5))     # the board's measured contraction
        dl_prev = max(dl, 1e-300)
        record(k, x, lam, sigma, retries, tsum, int(np.sum(ineq & (lam > 0))), mode)
    total = float(sum(r.time["total"] for r in out))
    return RefineResult(x=out[-1].x.copy(), rounds=out, rho=rho_v, rho_rule=rule, analog_time_s=total,
                        engine=engine, board=[v.spec() for v in fc.board_specs], reference=refinfo,
                        design_summary=design.summary(), stopped=stopped)
