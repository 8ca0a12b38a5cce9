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

Krylov combination (``accelerate="auto"``, default: "krylov" for a positive definite H on the ideal/native engines,
"anderson" for a singular H's proximal rounds and for ngspice). Anderson:
on one diode state the board is a fixed linear map M, so
the MCU keeps the pairs (u_j, z_j = M F(u_j)) of the rounds (round 0 = the pair (0, u_0)) and takes
``u_{k+1} = sum_j alpha_j (u_j + z_j)`` with alpha minimizing |W sum alpha_j z_j| (sum alpha_j = 1): Anderson
type II = GMRES on M K, exact after |S| + 1 board answers because the board's error has rank <= |S| (only the
working set's row inputs pass through the analog part). Reusable per-round primitive for any linear(ized) QP
backend: ``_anderson(hist, n, weights, extra) -> (u_next, z_predicted)`` with ``hist`` = [(u_j (N,), z_j (N,))]
(first n entries primal, rest multipliers weighted by ``weights``), ``extra`` = known (du, dz) pairs.
"krylov" (flexible GMRES on the exact residual, :func:`_krylov`): the candidates are the points p_j = u_j + z_j the
rounds reached; each one's exact residual is computed digitally (stationarity shift x0 = -H_c^-1 g and the working
set's row residual b'_S after it) and mapped to an error estimate through the board's map as measured (exact on the
span of the residuals the board answered, diagonal Schur elsewhere); the next iterate is the affine combination with
the smallest estimated error plus that estimate (one digital step). Digital work per round: 2 H_c LU back-solves
per new pair (4 with the Jacobi images), a least-squares with |S| rows and <= window + 2 columns per candidate.

Speed: the ideal engine assembles the board's DC port system once (:meth:`FixedCircuit._port_system`) and solves
every round with one cached LU per diode state, pivoting from the last state on the same matrix when it changes
(the full :func:`circuitqp.sim.dc.solve_dc` only when that fails). Badly scaled variables: ``scale_variables="auto"``
re-synthesizes with x = d * y (:func:`column_scaling`) when the unscaled array is out of the resistor range.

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
# round 0 on a board without an operating point for the design's inputs: the inequality rows are relaxed by these
# fractions of max(1, |b|_inf), smallest first (docs/refinement.md, "Round 0 without an operating point")
ROUND0_RELAX = (1e-3, 1e-2, 3e-2, 1e-1)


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
        self.roles = design.array.roles()           # declared names of the array's rows (no names rebuilt)
        self.tail = [self.roles.tail[int(i)] for i in self.rows]
        self.nominal = nl
        self.board_specs = V.parse_variations(board or [])
        rng = np.random.default_rng(board_seed)
        self.board = V.apply_variations(nl, self.board_specs, rng) if self.board_specs else copy_for_variation(nl)
        self.signature = _conductance_signature(self.board)
        self.v_design = np.array([self.board[nm].value for nm in self.src], dtype=float)
        self._on = design.dc_on
        self.fallback_solves = 0        # ideal engine: solves that needed the full piecewise-linear search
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

    def lam_weights(self) -> np.ndarray:
        """|H_c^-1 A_i'|_2 per one-sided row (m,): the size of the x displacement a unit multiplier error on row i
        causes (the Krylov combiner's weight of the multiplier part; digital, one LU solve per row)."""
        if not hasattr(self, "_lamw"):
            At = self.A.T.tocsc()
            self._lamw = np.array([np.linalg.norm(self._lu.solve(At[:, i].toarray().reshape(-1)))
                                   for i in range(self.m)], float)
        return self._lamw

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

    # ------------------------------------------------------------------ the board's fixed linear network
    def _port_system(self):
        """The board's DC port form, assembled ONCE (its conductances never change): Y x = u + B i with
        u = u0 + U v affine in the row-source voltages v (checked against a second assembly)."""
        if getattr(self, "_ps", False) is False:
            self._ps = None
            try:
                from circuitqp.sim.mna import PortSystem
                vals = [self.board[nm].value for nm in self.src]
                for nm in self.src:
                    self.board[nm].value = 0.0
                m0 = PortSystem.from_netlist(self.board)
                for nm, val in zip(self.src, vals):
                    self.board[nm].value = val
                m1 = PortSystem.from_netlist(self.board)
                cols = [m0.bidx[nm] for nm in self.src]
                u_pred = m0.u.copy()
                u_pred[cols] += np.asarray(vals, float)
                same = (m0.nodes == m1.nodes and (abs(m0.Y - m1.Y)).max() == 0 and (abs(m0.B - m1.B)).max() == 0
                        and np.allclose(u_pred, m1.u, rtol=0, atol=1e-15 * max(1.0, float(np.abs(m1.u).max()))))
                if same:
                    self._ps = (m0, np.array(cols, int), {})
            except Exception:   # noqa: BLE001 - the fast path is an optimization; solve_dc stays the reference
                self._ps = None
        return self._ps

    def _fixed_state_solve(self, v: np.ndarray):
        """Exact DC of the board at row sources ``v`` with the last diode states, when they are consistent
        (on: i >= 0, off: v <= 0, to 1e-7 of the scales, as circuitqp.sim.dc checks): one triangular solve with a
        cached LU per diode state (the board's matrix is fixed; only the DAC values change). None when the states
        are not consistent (the caller runs the full piecewise-linear solve)."""
        ps = self._port_system() if self._on is not None else None
        if ps is None:
            return None
        m, cols, lus = ps
        on = np.array([bool(self._on.get(d.name, False)) for d in m.diodes], bool)
        key = np.packbits(on).tobytes()
        if key not in lus:
            k_on = np.flatnonzero(on)
            Bon = m.B[:, k_on]
            K = sp.bmat([[m.Y, -Bon], [Bon.T, None]], format="csc") if k_on.size else m.Y.tocsc()
            try:
                lus[key] = (m.factor(K), k_on)
            except Exception:   # noqa: BLE001 - singular state: let the full solve decide
                return None
            if len(lus) > 16:
                lus.pop(next(iter(lus)))
        u = m.u.copy()                  # assembled with every row source at 0 V
        u[cols] += np.asarray(v, float)
        nn = len(m.nodes)

        def with_state(key_s):
            """(consistent, x, currents, on) of a cached state: one triangular solve with its LU."""
            lu_s, k_s = lus[key_s]
            on_s = np.zeros(len(m.diodes), bool)
            on_s[k_s] = True
            xs = lu_s.solve(np.concatenate([u, np.zeros(k_s.size)]))
            cur_s = np.zeros(len(m.diodes))
            cur_s[k_s] = xs[m.N:m.N + k_s.size]
            xv_s = xs[:m.N]
            vd = -(m.B.T @ xv_s)
            vscale = max(1.0, float(np.abs(xv_s[:nn]).max(initial=0.0)))
            iscale = max(1e-12, float(np.abs(cur_s).max(initial=0.0)))
            ok = not (np.any(vd[~on_s] > 1e-7 * vscale) or np.any(cur_s[on_s] < -1e-7 * iscale))
            return ok, xv_s, cur_s, on_s

        ok, xv, cur, _ = with_state(key)
        lu, k_on = lus[key]
        if not ok:
            # a state met before (rounds that alternate between active sets, e.g. a row leaving and coming back):
            # its cached LU, one triangular solve each, before any pivoting or factorization
            for key_s in reversed(list(lus)):
                if key_s != key:
                    ok_s, xv_s, cur_s, on_s = with_state(key_s)
                    if ok_s:
                        ok, xv, cur, on = True, xv_s, cur_s, on_s
                        break
        if not ok:
            # another state: circuitqp.sim.dc's block principal pivoting from these states on the SAME assembled
            # system (no re-assembly, no dense Lemke); None -> the caller's full solve
            # The pivoting starts from the cached LU of the last state (bordered solves of it: no factorization for
            # the trial states) and the final state's own LU (its exact confirmation) is cached for the next rounds:
            # one factorization per diode-state change instead of three (start, confirmation, next round)
            import copy
            from circuitqp.sim.dc import _active_set, _StateSolver
            m2 = copy.copy(m)
            m2.u = u
            ss = _StateSolver(m2).adopt(on, lu)
            try:
                res = _active_set(m2, None, on, 60, solver=ss)
            except Exception:   # noqa: BLE001 - e.g. a singular start state: the full solve decides
                res = None
            if res is None:
                return None
            xv, cur, on, _ = res
            xv = xv[:m.N]
            if ss.base is not None and np.array_equal(ss.base, on):
                key2 = np.packbits(on).tobytes()
                if key2 not in lus:
                    lus[key2] = (ss.lu, np.flatnonzero(on))
                    if len(lus) > 16:
                        lus.pop(next(iter(lus)))
        volts = {GROUND: 0.0, **{nm: float(xv[i]) for nm, i in m.idx.items()}}
        return volts, {d.name: bool(on[k]) for k, d in enumerate(m.diodes)}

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
            fast = self._fixed_state_solve(v)
            if fast is not None:
                volts, on = fast
            else:
                from circuitqp.sim.dc import solve_dc
                op = solve_dc(self.board, check=False, initial_on=self._on)
                volts, on = op.voltages, op.diode_on
                self.fallback_solves += 1
            self._on = on
        elif self.engine == "native":
            from circuitqp.sim.mna import Circuit
            from circuitqp.sim.op import operating_point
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
            on[self.row_ineq] = [bool(res["on"].get(self.roles.diode[int(i)], False))
                                  for i in self.rows[self.row_ineq]]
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
    solves of the round), ``conductances_fixed`` (the board's R/G values equal round 0's), ``mode``: "one-shot" /
    "relaxed" (round 0; see RefineResult.round0_relaxation), "superposition", "plain", "fallback", "rejected"."""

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
    ``stopped``: why the rounds ended early ("" when all ran; e.g. a round found no operating point),
    ``accelerate``: the combiner the rounds used ("krylov", "anderson" or "none"; "auto" resolved);
    ``round0_relaxation``: how far (QP units) round 0 raised every inequality row's right-hand side because the
    board had no operating point for the design's own inputs (0: not needed; round 0's mode is then "relaxed")."""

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
    accelerate: str = ""
    round0_relaxation: float = 0.0

    @property
    def multipliers(self) -> dict:
        return self.rounds[-1].multipliers

    def as_dict(self) -> dict:
        return {"x": [float(v) for v in self.x], "rho": self.rho, "rho_rule": self.rho_rule,
                "analog_time_s": self.analog_time_s, "engine": self.engine, "board": self.board,
                "reference": self.reference, "design": self.design_summary, "stopped": self.stopped,
                "accelerate": self.accelerate, "round0_relaxation": self.round0_relaxation,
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


def _anderson(hist: list, n: int, lam_weight: float | None, extra=()) -> tuple:
    """Anderson (type II) step on the refinement fixed point u -> u + M F(u): the pairs (u_j, z_j = M F(u_j)) of
    one diode state (M linear), alpha = argmin |W sum_j alpha_j z_j|_2 with sum_j alpha_j = 1, and the next
    iterate sum_j alpha_j (u_j + z_j) (= GMRES on M K for a fixed M, Walker & Ni 2011). W weights the multiplier
    part by ``lam_weight`` (1 when None)."""
    u_last, z_last = hist[-1]
    diffs = [((uj + zj) - (u_last + z_last), zj - z_last) for uj, zj in hist[:-1]] + [(du + dz, dz)
                                                                                      for du, dz in extra]
    if not diffs:
        return u_last + z_last, z_last
    w = np.ones(z_last.size)
    w[n:] = 1.0 if lam_weight is None else lam_weight
    D = np.stack([dz * w for _, dz in diffs], axis=1)
    gam, *_ = np.linalg.lstsq(D, -z_last * w, rcond=1e-12)
    out = u_last + z_last
    zp = z_last.copy()
    for g_j, (dv, dz) in zip(gam, diffs):
        out = out + g_j * dv
        zp = zp + g_j * dz
    return out, zp


def _krylov(points: list, resids: list, corrections: list) -> tuple:
    """Flexible-GMRES step on the EXACT residual (digital): the candidates are the points p_j = u_j + z_j the
    rounds reached (u_j the start, z_j the board's correction; any inner solver, even one that changes between
    rounds; shapes (N,)), ``resids`` a vector R(p_j) per point, affine in p and computed exactly (the exact
    residual, or as in :func:`refine` the error estimated from it through the board's measured map), and the next
    iterate is the affine combination sum_j alpha_j p_j (sum alpha_j = 1) whose sum_j alpha_j R(p_j) =
    R(sum alpha_j p_j) is smallest in the 2-norm. Unlike the Anderson step (:func:`_anderson`, which minimizes the board's
    predicted correction BEFORE the step), this minimizes the residual AFTER it, so the board's error operator E
    is inside the minimized polynomial (one Krylov degree more per round for a fixed board). Returns (u_next,
    z_pred = sum_j alpha_j z_j, the combined correction, for the next round's scale)."""
    p_last, r_last, z_last = points[-1], resids[-1], corrections[-1]
    if len(points) == 1:
        return p_last.copy(), z_last.copy()
    D = np.stack([rj - r_last for rj in resids[:-1]], axis=1)
    gam, *_ = np.linalg.lstsq(D, -r_last, rcond=1e-12)
    out, zp = p_last.copy(), z_last.copy()
    for g_j, pj, zj in zip(gam, points[:-1], corrections[:-1]):
        out += g_j * (pj - p_last)
        zp += g_j * (zj - z_last)
    return out, zp


def _rel(x, ref) -> float:
    return float(np.abs(x - ref).max(initial=0.0) / max(1.0, float(np.abs(ref).max(initial=0.0))))


# RangeErrors of synthesis that a larger rho cannot remove: a constraint row's own coefficient span (rows do not
# contain rho), a rank-deficient A_eq, and the rail range of the solution (rho changes it only through x0)
_RHO_CANNOT_FIX = ("coefficients span a dynamic range", "looks rank deficient", "the solution spans only")


def _rho_can_fix(exc: Exception) -> bool:
    """True when a synthesis RangeError is about the Hessian's realization (shaping resistors, dominance), which a
    larger proximal weight rho can fix; False for row spans, rank deficiency and the rail range (each re-synthesis
    of a few hundred variables costs seconds, and the x10 ladder used to try all seven)."""
    msg = str(exc)
    return not any(t in msg for t in _RHO_CANNOT_FIX)



def column_scaling(qp: QP, iters: int = 8) -> np.ndarray:
    """Variable scaling d (n,) (powers of 2) for x = d * y: each column of [A_ineq; A_eq; H] is divided by the
    geometric mean of its largest and smallest nonzero magnitude, ``iters`` passes (Ruiz-style, in the log domain).
    It narrows the per-row coefficient spans the resistor range must hold and lifts tiny solutions; rows are not
    touched (the array scales rows itself), so multipliers of the rows are unchanged."""
    M = sp.vstack([qp.A_ineq, qp.A_eq, qp.H]).tocsc()
    d = np.ones(qp.n)
    for _ in range(iters):
        Ms = (M @ sp.diags(d)).tocsc()
        Ms.data = np.abs(Ms.data)
        for j in range(qp.n):
            col = Ms.data[Ms.indptr[j]:Ms.indptr[j + 1]]
            col = col[col > 0]
            if col.size:
                d[j] /= np.sqrt(float(col.max()) * float(col.min()))
    return 2.0 ** np.round(np.log2(d))


def max_row_span(qp: QP) -> float:
    """Largest coefficient span sum_k |a_ik| / min_k |a_ik| over the rows of [A_ineq; A_eq] (what the array's row
    scaling must fit into R_max / R_min; 1 for a QP without rows)."""
    M = sp.vstack([qp.A_ineq, qp.A_eq]).tocsr()
    M.data = np.abs(M.data)
    M.eliminate_zeros()
    out = 1.0
    for i in range(M.shape[0]):
        row = M.data[M.indptr[i]:M.indptr[i + 1]]
        if row.size:
            out = max(out, float(row.sum() / row.min()))
    return out


def span_scaling(qp: QP, weight_h: float = 0.1, weight_d: float = 1e-3, max_log: float = 30.0) -> np.ndarray:
    """Variable scaling d (n,) for x = d * y that minimizes the widest row span of the constraint matrix (one LP in
    y = ln d, HiGHS): min t_A + ``weight_h`` t_H + ``weight_d`` sum |y_k| s.t. for every row i with two or more
    nonzeros u_i - w_i <= t_A, w_i <= ln|a_ik| + y_k <= u_i, and the same over all nonzeros of H with y_j + y_k
    (t_H, the Hessian's own span). :func:`column_scaling`'s geometric means balance the columns but not the worst
    row, which is what RowScaling refuses (e.g. PRIMALC2's row 5 stays at 1.17e5 > 1e5 after it); rows are not
    touched, so row multipliers are unchanged. |y_k| <= ``max_log``."""
    from scipy.optimize import linprog
    n = qp.n
    M = sp.vstack([qp.A_ineq, qp.A_eq]).tocsr()
    M.data = np.abs(M.data)
    M.eliminate_zeros()
    rows = [i for i in range(M.shape[0]) if M.indptr[i + 1] - M.indptr[i] >= 2]
    Hc = sp.coo_matrix(qp.H)
    keep = Hc.data != 0
    hr, hc, hv = Hc.row[keep], Hc.col[keep], np.log(np.abs(Hc.data[keep]))
    mr = len(rows)
    # variables: p (n), q (n) (y = p - q), u (mr), w (mr), t_A, uH, wH, t_H
    nv = 2 * n + 2 * mr + 4
    iu, iw, itA, iuH, iwH, itH = 2 * n, 2 * n + mr, 2 * n + 2 * mr, 2 * n + 2 * mr + 1, 2 * n + 2 * mr + 2, \
        2 * n + 2 * mr + 3
    R, C, V, b = [], [], [], []
    r = 0
    for a, i in enumerate(rows):
        cols = M.indices[M.indptr[i]:M.indptr[i + 1]]
        logs = np.log(M.data[M.indptr[i]:M.indptr[i + 1]])
        for k, c in zip(cols, logs):
            # y_k - u_i <= -c ;  -y_k + w_i <= c
            R += [r, r, r]; C += [k, n + k, iu + a]; V += [1.0, -1.0, -1.0]; b.append(-c); r += 1
            R += [r, r, r]; C += [k, n + k, iw + a]; V += [-1.0, 1.0, 1.0]; b.append(c); r += 1
        R += [r, r, r]; C += [iu + a, iw + a, itA]; V += [1.0, -1.0, -1.0]; b.append(0.0); r += 1
    for j, k, c in zip(hr, hc, hv):
        ys = [(j, 1.0), (k, 1.0)] if j != k else [(j, 2.0)]
        for sgn, tgt, rhs in ((1.0, iuH, -c), (-1.0, iwH, c)):
            for v_, coef in ys:
                R += [r, r]; C += [v_, n + v_]; V += [sgn * coef, -sgn * coef]
            R.append(r); C.append(tgt); V.append(-sgn); b.append(rhs); r += 1
    if hv.size:
        R += [r, r, r]; C += [iuH, iwH, itH]; V += [1.0, -1.0, -1.0]; b.append(0.0); r += 1
    cost = np.zeros(nv)
    cost[:2 * n] = weight_d
    cost[itA] = 1.0
    cost[itH] = weight_h
    bounds = [(0, max_log)] * (2 * n) + [(None, None)] * (2 * mr) + [(0, None), (None, None), (None, None), (0, None)]
    if r == 0:
        return np.ones(n)
    A_ub = sp.csr_matrix((V, (R, C)), shape=(r, nv))
    sol = linprog(cost, A_ub=A_ub, b_ub=np.array(b), bounds=bounds, method="highs")
    if sol.status != 0:
        return np.ones(n)
    y = sol.x[:n] - sol.x[n:2 * n]
    return np.exp(y)


def _lambda_min_estimate(H, iters: int = 50) -> float:
    """Estimate of the smallest eigenvalue of the symmetric positive (semi)definite H (n, n) (QP units): inverse
    iteration with one sparse LU of H itself (rate lambda_1 / lambda_2 per step), the Rayleigh quotient of the last
    iterate (never below lambda_min). 0 when H is singular (the LU fails) or empty."""
    import warnings
    n = H.shape[0]
    if n == 0:
        return 0.0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lu = spla.splu(sp.csc_matrix(H))
    except RuntimeError:
        return 0.0
    x = np.random.default_rng(0).standard_normal(n)
    x /= np.linalg.norm(x)
    lam = float(x @ (H @ x))
    for _ in range(iters):
        y = lu.solve(x)
        ny = float(np.linalg.norm(y))
        if not np.isfinite(ny) or ny == 0:
            return 0.0
        x = y / ny
        lam_new = float(x @ (H @ x))
        if abs(lam_new - lam) <= 1e-4 * abs(lam_new):
            return max(lam_new, 0.0)
        lam = lam_new
    return max(lam, 0.0)


def _synthesize_waiving_signal(qp: QP, hessian: str, config, regularize: float = 0.0) -> tuple:
    """synthesize(qp, regularize) -> (design, note): when the only refusal is round 0's minimum signal ("the
    solution spans only ..."), the design is made with that check waived (the rounds carry the multipliers
    digitally and rescale every correction to the full range, so only the one-shot answer is below the signal
    floor) and the note says so for the rule text; every other RangeError is raised."""
    import dataclasses

    from circuitqp.synth import synthesize
    try:
        return synthesize(qp, hessian=hessian, config=config, regularize=regularize), ""
    except RangeError as exc:
        if "the solution spans only" not in str(exc) or not config.min_signal:
            raise
        design = synthesize(qp, hessian=hessian, config=dataclasses.replace(config, min_signal=0.0),
                            regularize=regularize)
        return design, (f"; round 0 below the {config.min_signal:g} V minimum signal ({str(exc)[:90]}...), "
                        f"waived: the rounds are rescaled to the full range")


def _synthesize_proximal(qp: QP, rho0: float, hessian: str, config) -> tuple:
    """Synthesize H + rho I for the smallest rho = rho0 * 10^(j/2), j = 0..12, that the array realizes:
    (design, rho, note for the rule text). The proximal rate on a direction of curvature h is rho / (h + rho), so
    every half decade matters (QBEACONF: rho 1 -> 0.32 turns 0.92 into ~0.8 per round). A RangeError rho cannot
    fix (:func:`_rho_can_fix`) is raised at once; a board without an operating point at one rho (Lemke's ray on an
    ill-conditioned array) tries the next one, at most twice in a row."""
    import dataclasses

    from circuitqp.synth import synthesize
    rho_v, rays, extra = float(rho0), 0, ""
    for j in range(13):
        rho_v = float(rho0) * 10.0 ** (j / 2)
        try:
            try:
                design = synthesize(qp, hessian=hessian, config=config, regularize=rho_v)
            except RangeError as exc:
                if "the solution spans only" not in str(exc) or not config.min_signal:
                    raise
                # round 0 only: a row whose multiplier dwarfs the solution takes the rail range; the rounds carry
                # the multipliers digitally (lam_k) and rescale every correction to the full range (sigma), so the
                # one-shot signal check is waived for the design (stated in the rule)
                design = synthesize(qp, hessian=hessian, config=dataclasses.replace(config, min_signal=0.0),
                                    regularize=rho_v)
                extra = (f"; round 0 below the {config.min_signal:g} V minimum signal ({str(exc)[:90]}...), "
                         f"waived: the rounds are rescaled to the full range")
            break
        except RangeError as exc:
            if j == 12 or not _rho_can_fix(exc):
                raise
            rays = 0
        except InfeasibleError:
            rays += 1
            if j == 12 or rays > 2:
                raise
    note = f"; x10^({j}/2) = {rho_v:.4g}: the smallest of that ladder the array realizes" if j else ""
    return design, rho_v, note + extra


def _scaled_qp(qp: QP, d: np.ndarray) -> QP:
    D = sp.diags(d)
    return qp.replace(H=(D @ qp.H @ D).tocsr(), f=d * qp.f, A_ineq=(qp.A_ineq @ D).tocsr(),
                      A_eq=(qp.A_eq @ D).tocsr(), lb=qp.lb / d, ub=qp.ub / d, name=f"{qp.name}_scaled")


def refine(qp: QP, engine: str = "ideal", rounds: int = 3, rho: float | None = None, board_seed: int | None = None,
           tolerance: float = 0.0, board=None, reference: str | None = "daqp", timings: PartTimings | None = None,
           config=None, hessian: str = "exact", timeout: float = 60.0, dac_bits: int | None = None,
           adc_bits: int | None = None, eps_prior: float = 0.02, margin: float = 10.0, stop_kkt: float = 1e-13,
           max_retries: int = 4, design=None, dual_step: bool = True, guard: float | None = None,
           stop_when=None, accelerate: str = "auto", window: int = 50, drop_negative: bool = True,
           lam_weight: float | None = None, scale_variables: str = "auto",
           reject_growth: float = 10.0, krylov_norm: str = "error") -> RefineResult:
    """Solve ``qp`` on a fixed analog array with ``rounds`` refinement rounds after the one-shot round 0.

    engine: "ideal" (exact piecewise-linear DC of the board: circuitqp.sim.dc, with the board's fixed matrix
    assembled once and one cached LU per diode state), "native" (the native engine's DC operating point,
    circuitqp.sim.transient), "ngspice" (``.op`` in the killable worker, ``timeout`` s).
    rho: proximal weight; None = 0 for a positive definite H, :func:`choose_rho` for a singular one; a number
    forces it. board: variation specs (circuitqp.board.variations), or None with ``tolerance`` % > 0 (or a
    ``board_seed``) for :func:`board_variations`; the parts are drawn once with ``board_seed`` (default 0).
    reference: "daqp"/"qpoases" for rel_error (casadi; None skips it). dac_bits/adc_bits: quantize row sources
    and readings over +-v_rail. Signed multiplier corrections: the active rows get a dual margin
    beta = margin * eps * |last multiplier change|_inf (eps: the board's measured contraction, ``eps_prior``
    until measured) and the margin's own response (solve B, once per active set) is subtracted by superposition
    (docs/refinement.md); ``drop_negative``: a round whose signed multipliers on its working set are negative
    re-solves without those rows (held off at the rail); ``dual_step``: a fallback round's dual Newton step for
    rows pulled off; ``guard`` (V): smallest reverse voltage of a non-conducting row (default 1e-4 for ngspice,
    else 0). ``accelerate``: "auto" (default) = "krylov" for a positive definite H (rho = 0 or the realizability ladder's)
    on the ideal or native engine, else "anderson"; "krylov" combines the points the
    rounds of one diode state reached by their exact residuals (digital; :func:`_krylov`: flexible GMRES, the error
    of each point estimated through the board's measured map, plus that estimate as one digital step); "anderson"
    combines the stored rounds by a tiny least-squares on the board's predicted corrections (Anderson type II =
    GMRES on the board's fixed linear map, :func:`_anderson`; ``window`` pairs, multiplier part weighted by
    ``lam_weight`` (default |H_c^-1 A_i'|)); "none" = the stationary correction x + d / sigma. ``scale_variables``: "auto" re-synthesizes with the variable scaling of :func:`column_scaling`
    (x = d * y; the QP's objective and rows are unchanged, bounds scaled) when the unscaled array is out of the
    resistor range, "always", or "none"; the rounds are reported for the original x. ``reject_growth``: a round
    whose KKT figure exceeds max(reject_growth x the previous one, 1e-9) is not taken (mode "rejected", iterate
    unchanged, time charged; 0 disables). ``krylov_norm`` (accelerate "krylov"): what the combination minimizes,
    "error" (default: the error estimated through the board's measured map) or "residual" (the exact residual,
    stationarity as its displacement -H_c^-1 g and the working-set rows scaled by 1/sqrt(A_i H_c^-1 A_i'), once
    the diode state's history holds two board answers; measured in docs/refinement.md "Measured / Session 6").
    stop_kkt: stop once the
    KKT figure is below it; ``stop_when(round) -> bool``: another stop test. ``design``: reuse a synthesized
    design of H + rho I. A board without an operating point for the design's own inputs gets a relaxed round 0
    (inequality rows raised by ``ROUND0_RELAX`` x max(1, |b|_inf), smallest first, every try charged; round 0's
    mode "relaxed", ``RefineResult.round0_relaxation``); the rounds use the exact rows. Raises RefineError / the
    InputError family for bad input, SimulationError when the board has no operating point even relaxed."""
    kw = dict(engine=engine, rounds=rounds, rho=rho, board_seed=board_seed, tolerance=tolerance, board=board,
              reference=reference, timings=timings, config=config, hessian=hessian, timeout=timeout,
              dac_bits=dac_bits, adc_bits=adc_bits, eps_prior=eps_prior, margin=margin, stop_kkt=stop_kkt,
              max_retries=max_retries, design=design, dual_step=dual_step, guard=guard, stop_when=stop_when,
              accelerate=accelerate, window=window, drop_negative=drop_negative, lam_weight=lam_weight,
              reject_growth=reject_growth, krylov_norm=krylov_norm)
    if scale_variables not in ("auto", "always", "none"):
        raise RefineError(f"scale_variables {scale_variables!r}: use 'auto', 'always' or 'none'")
    if krylov_norm not in ("residual", "error"):
        raise RefineError(f"krylov_norm {krylov_norm!r}: use 'residual' or 'error'")
    if accelerate not in ("auto", "anderson", "krylov", "none"):
        raise RefineError(f"accelerate {accelerate!r}: use 'auto', 'krylov', 'anderson' or 'none'")
    if not (isinstance(reject_growth, (int, float)) and (reject_growth == 0 or reject_growth >= 1)):
        raise RefineError(f"reject_growth {reject_growth!r}: must be 0 (off) or a factor >= 1")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise RefineError(f"window {window!r}: must be an integer >= 1")
    if scale_variables == "none" or design is not None or not isinstance(qp, QP):
        return _refine(qp, **kw)
    if scale_variables == "auto":
        try:
            return _refine(qp, **kw)
        except RangeError as exc:
            why = str(exc)
    else:
        why = "asked for"
    d, how = _variable_scaling(qp, config)
    res = _refine(_scaled_qp(qp, d), **kw)
    return _unscale(qp, res, d, reference, why, how)


def _variable_scaling(qp: QP, config=None) -> tuple:
    """(d (n,), name): :func:`column_scaling`, or :func:`span_scaling` when the column scaling still leaves a row
    span wider than the resistor range R_max / R_min allows (the row RowScaling would refuse)."""
    r_min, r_max = (config.r_min, config.r_max) if config is not None else (100.0, 10e6)
    d = column_scaling(qp)
    if max_row_span(_scaled_qp(qp, d)) <= r_max / r_min:
        return d, "column_scaling"
    d2 = span_scaling(qp)
    if max_row_span(_scaled_qp(qp, d2)) < max_row_span(_scaled_qp(qp, d)):
        return d2, "span_scaling"
    return d, "column_scaling"


def _unscale(qp: QP, res: RefineResult, d: np.ndarray, reference, why: str,
             how: str = "column_scaling") -> RefineResult:
    """Map a run on the scaled QP (x = d * y) back to ``qp``: x, bound multipliers (/ d), certificates, errors."""
    from circuitqp.certificate import certify
    ref = None
    if reference:
        from circuitqp.reference import solve_reference
        ref = solve_reference(qp, reference)
    for rr in res.rounds:
        rr.x = d * rr.x
        mult = dict(rr.multipliers)
        mult["lb"] = np.asarray(mult["lb"]) / d
        mult["ub"] = np.asarray(mult["ub"]) / d
        rr.multipliers = mult
        rr.certificate = certify(qp, rr.x, mult["ineq"], mult["eq"], mult["lb"], mult["ub"],
                                 reference_x=None if ref is None else ref.x, tol=1e-6,
                                 duals_source="circuit (refined, variable-scaled)")
        rr.kkt = _kkt_figure(rr.certificate)
        if ref is not None:
            rr.rel_error = _rel(rr.x, ref.x)
            rr.obj_error = float(abs(qp.objective(rr.x) - ref.objective) / max(1.0, abs(ref.objective)))
    res.x = res.rounds[-1].x.copy()
    res.rho_rule = (f"variables scaled x = d * y (d in [{d.min():.3g}, {d.max():.3g}], circuitqp.refine."
                    f"{how}) because the unscaled array failed: {why[:120]}; " + res.rho_rule)
    if ref is not None:
        res.reference = {"solver": ref.solver, "objective": float(ref.objective)}
    return res


def _refine(qp: QP, *, engine, rounds, rho, board_seed, tolerance, board, reference, timings, config, hessian,
            timeout, dac_bits, adc_bits, eps_prior, margin, stop_kkt, max_retries, design, dual_step, guard,
            stop_when, accelerate, window, drop_negative, lam_weight, reject_growth,
            krylov_norm="error") -> RefineResult:
    """The run of :func:`refine` on ``qp`` as given (no variable scaling); every argument as there (no defaults
    here: :func:`refine` is the one place that states them)."""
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
    h_pd = False                   # H itself positive definite (checked): rho is 0 or only makes it realizable
    if design is None:
        design = None
        if rho is None:
            try:
                qp.check_convex()
                rho_v = 0.0
                h_pd = True
                try:
                    design, note = _synthesize_waiving_signal(qp, hessian, config)     # H-refine-mm
                    rule += note
                except RangeError as exc:
                    # positive definite but not realizable (e.g. the dense change of variables of a non-dominant
                    # H): first the smallest proximal weight of the ladder rho_r * 10^(j/2) below the dominance
                    # rule that the array realizes (a small rho often moves a row just inside the range: on the
                    # random QPs rho = 1e-3..1e-2 max|H_ij| instead of ~1.3, proximal rate rho/(h + rho) ~ 1e-2),
                    # then the dominance rule (H + rho I diagonally dominant: no dense change of variables)
                    rho_v, rule = choose_rho(qp, config.r_min, config.r_max, force=True)
                    if rho_v <= 0:
                        raise
                    rule = f"H positive definite but not realizable ({str(exc)[:80]}...): " + rule
                    rho_r = 100.0 * (config.r_min / config.r_max) * float(abs(qp.H).max())
                    for j in range(12):
                        rho_j = rho_r * 10.0 ** (j / 2)
                        if rho_j >= rho_v:
                            break
                        try:
                            design = synthesize(qp, hessian=hessian, config=config, regularize=rho_j)
                        except RangeError:
                            continue
                        rule = (f"H positive definite but not realizable ({str(exc)[:80]}...): rho = "
                                f"100 * (R_min/R_max) * max|H_ij| * 10^({j}/2) = {rho_j:.4g}, the smallest of "
                                f"that ladder the resistor range realizes (below the dominance rule's "
                                f"{rho_v:.4g})")
                        rho_v = rho_j
                        break
            except NotPositiveDefiniteError:
                rho_v, rule = choose_rho(qp, config.r_min, config.r_max)
        else:
            rho_v, rule = float(rho), f"rho = {float(rho):.4g} (given)"
        if design is not None:
            pass
        elif rho is None and rho_v > 0:
            # the smallest of rho * 10^(j/2) (j = 0..12) whose H + rho I the resistor range realizes
            design, rho_v, note = _synthesize_proximal(qp, rho_v, hessian, config)
            rule += note
        else:
            design = synthesize(qp, hessian=hessian, config=config, regularize=rho_v)
    else:
        rho_v = float(rho or 0.0)
        rule = "given design"
    if accelerate == "auto":
        # the exact-residual Krylov step models the board's error as living in the working set's row inputs only,
        # which holds when the digital shift -H_c^-1 g is the exact stationarity correction (H_c = H, rho = 0) or
        # nearly (H positive definite, rho from the ladder << its eigenvalues), and it trusts the measured map to be
        # linear (exact for the piecewise-linear ideal and native engines); for a singular H (the proximal error
        # is in every direction) or ngspice's Shockley diodes and tolerances the Anderson step is kept (measured:
        # docs/refinement.md)
        # "rho not above its eigenvalues" is checked (H-refine-mm): a positive definite H whose ladder/dominance rho
        # exceeds 2 lambda_min(H) (estimate; DUAL1: rho 8 vs 0.35, DUALC5: 3.6e4 vs 505) is a proximal run in
        # effect; the Krylov step stalled there (DUAL1 stopped in round 4, DUALC5 x0.995 per round) and Anderson
        # solves them (rounds 30, 27); random seed 150 (rho 0.70 vs 0.53) keeps Krylov (6.3e-4 vs Anderson 8.2e-3)
        pd_small_rho = rho_v == 0 or (h_pd and rho_v <= 2.0 * _lambda_min_estimate(qp.H))
        accelerate = "krylov" if pd_small_rho and engine != "ngspice" else "anderson"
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
    t0 = {}
    add_time(t0, timings.round_time(fc.m, n_adc))
    relax0, tries0 = 0.0, 0
    try:
        res = fc.solve(fc.v_design)
    except InfeasibleError as exc:
        # the board's perturbed rows are inconsistent for the design's inputs (equality rows leave a face on which
        # the 1 %-off inequality rows exclude each other: Lemke ray). Round 0 relaxes every inequality row by
        # t = ROUND0_RELAX[j] * max(1, |b|_inf) (QP units; the DAC raises its source by s alpha_i t / S_i) until
        # the board has an operating point; every try is charged. The rounds form their residuals from the
        # EXACT rows, so they converge to the QP itself, not to the relaxed one (the certificates check it).
        res = None
        bscale = max(1.0, float(np.abs(b_row).max(initial=0.0)))
        dv = fc.s * fc.alpha[fc.rows] / fc.S[fc.rows]
        for t in ROUND0_RELAX:
            tries0 += 1
            add_time(t0, timings.round_time(fc.m, n_adc))
            v_try = np.where(fc.row_ineq, np.minimum(fc.v_design + dv * t * bscale, rail), fc.v_design)
            try:
                res = fc.solve(v_try)
            except InfeasibleError:
                continue
            relax0 = t * bscale
            break
        if res is None:
            raise SimulationError(f"refine: the board (variations {fc.board_specs}, seed {seed}) has no consistent "
                                  f"operating point for the design's inputs, nor with its inequality rows relaxed "
                                  f"by up to {ROUND0_RELAX[-1]:g} x max(1, |b|) ({exc})") from None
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
    active = int(np.sum(fc.row_ineq & (lam > 0)))
    vin_nc = np.abs(res["v"])
    ratio = vmax / max(float(vin_nc.max(initial=0.0)), 1e-300)
    record(0, x, lam, 1.0, tries0, t0, active, "relaxed" if relax0 else "one-shot")
    eps = float(eps_prior)
    ineq = fc.row_ineq
    # Krylov (Anderson) history on one diode state: pairs (u_j, z_j) with u = (x, lam) the iterate a round started
    # from and z = the board's correction; round 0 is the pair (0, u_0) (the one-shot answer is the board's map
    # applied to the residual of u = 0)
    hist_key = np.packbits(ineq & on & (lam > 0)).tobytes()
    # (a relaxed round 0 answered another right-hand side: it is no pair of the exact residual map)
    hist = [(np.zeros(fc.n + fc.m), np.concatenate([x, lam]))] if accelerate != "none" and not relax0 else []
    lam_w = lam_weight
    if accelerate != "none" and lam_weight is None:
        lam_w = fc.lam_weights()
    extra = []
    hres = {}          # accelerate="krylov": digital pieces of each live pair (u_j, z_j) and of its point u_j + z_j

    def digital_pieces(p, S):
        """Exact digital pieces of the point p = (x, lam) (one H_c LU solve per piece, sparse products): the
        displacement x0 = -H_c^-1 (H x + f + A' lam) that fixes stationarity (the digital part of every
        correction), the working set's row residual after it, b'_S = (b - A (x + x0))_S (what the board's analog
        part answers), and its diagonal-Schur image J b'_S = (H_c^-1 A_S' w, -w on S), w = b'_S / diag(A_S H_c^-1
        A_S'): a rough estimate of the correction the board would return."""
        xk, lk = p[:fc.n], p[fc.n:]
        x0 = -fc._lu.solve(H @ xk + f + A.T @ lk)
        rows = np.flatnonzero(S)
        bp = (b_row - A @ (xk + x0))[rows]
        w = bp / fc.schur_diag(rows)
        jac = np.zeros(fc.n + fc.m)
        jac[:fc.n] = fc._lu.solve(A[rows].T @ w)
        jac[fc.n + rows] = -w
        return np.concatenate([x0, np.zeros(fc.m)]), bp, jac
    dl_prev = float(np.abs(lam[ineq]).max(initial=0.0))      # size of the last multiplier change (|lam_0 - 0|)
    cache = {}                                                # active set -> margin response per unit (d, nu)
    # node-voltage prediction for the next round's sigma: round 0's answer is the board's map of u = 0's residual
    z0 = float(np.abs(np.concatenate([x, lam])).max(initial=0.0))
    tail_per_lam = fc.s * fc.kappa / fc.alpha[fc.rows]          # V of a row's tail per unit multiplier
    scale_info = {"v_corr": vmax, "z_last": z0, "z_pred": z0, "z_next": eps_prior * z0} if z0 > 0 else {}

    def measure_b(act, sigma, beta, uB, uxB, tsum):
        """Solve B (the margin alone) for active set ``act``: cache its response per unit sigma * beta."""
        key = np.packbits(act).tobytes()
        if key in cache:
            return True
        vB = sigma * uB
        vB = np.where(ineq & ~act, target, vB)   # off rows: held off at the rail (their input cancels in A - B)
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
        if onB is not None and np.array_equal(onB[ineq], act[ineq]) and vmaxB <= rail:
            unit = 1.0 / (cB * sigma * beta)
            cache[key] = (dB * unit, nuB * unit, {nm: val * unit for nm, val in resB["volts"].items()})
            return True
        return False
    stopped = ""
    for k in range(1, rounds + 1):
        if (stop_kkt and out[-1].kkt <= stop_kkt) or (stop_when is not None and stop_when(out[-1])):
            break
        lam_prev = lam.copy()
        x_prev, on_prev = x.copy(), on.copy()
        act = ineq & on & (lam > 0)      # rows conducting in the last round
        lam_use = lam.copy()
        g0 = H @ x + f
        r = b_row - A @ x
        tsum = {}
        retries = 0
        sigma = None
        beta = margin * eps * dl_prev
        dropped = np.zeros(fc.m, bool)     # rows this round dropped for a negative multiplier
        widened = None                     # (act, on, lam_use) before this round widened its margin
        while True:
            if not act.any():
                beta = 0.0
            g = g0 + A.T @ lam_use                              # dual-shifted gradient (signed multipliers)
            gB = -(A[np.flatnonzero(act)].T @ np.full(int(act.sum()), beta)) if beta > 0 else np.zeros(fc.n)
            u, ux0 = fc.inputs(g + gB, r)                      # physical solve A at sigma = 1
            uB, uxB = fc.inputs(gB, np.where(act | ~ineq, 0.0, r))   # the margin alone (solve B) at sigma = 1
            clampable = (ineq & ~act & (u > 0)) | dropped
            if sigma is None:
                umax = float(np.abs(u[~clampable]).max(initial=0.0))
                sigma = min(target / max(umax * max(ratio, 1.0), 1e-300), 1e300)
                if scale_info.get("v_corr") is not None and scale_info.get("z_next"):
                    # predicted node voltages per unit sigma: the correction (its size from the Krylov
                    # prediction and the measured contraction) plus the margin's own response
                    key_now = np.packbits(act).tobytes()
                    vm1 = cache[key_now][2] if key_now in cache else None
                    v_margin = (max(abs(val) for val in vm1.values()) if vm1 is not None
                                else float(tail_per_lam[act].max(initial=0.0)))
                    pred = (scale_info["v_corr"] * scale_info["z_next"] / scale_info["z_last"]
                            + v_margin * beta)
                    if pred > 0:
                        sigma = min(target / (1.25 * pred), 1e300)
            v = sigma * u
            clamp = (clampable & (v > target)) | dropped    # rows dropped this round are held off at the rail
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
                if widened is not None and widened is not False and retries < max_retries:
                    # the widened margin has no operating point: take the board's own verdict instead (the rows
                    # that left leave with multiplier 0)
                    act0, on0, lam0 = widened
                    widened = False
                    beta /= 10.0
                    lam_use = lam0
                    lam_use[act0 & ~on0] = 0.0
                    act = ineq & on0
                    retries += 1
                    continue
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
                came = ineq & on_a & ~act
                if np.any(left) and beta < float(lam_use[left].max()) and widened is not False:
                    beta *= 10.0            # the margin was smaller than a multiplier's error: widen it
                    act = act | came
                    widened = (act.copy(), on_a.copy(), lam_use.copy())
                else:
                    lam_use[left] = 0.0     # rows that leave even with the full margin: their multiplier is 0
                    act = ineq & on_a
                    beta = beta if beta > 0 else margin * eps * max(dl_prev, float(np.abs(lam_use).max()))
                continue
            if (drop_negative and retries < max_retries and beta > 0 and np.array_equal(on_a[ineq], act[ineq])
                    and measure_b(act, sigma, beta, uB, uxB, tsum)):
                # active-set-aware round: the board's signed multipliers on the working set say which rows leave
                # (lam_new < 0, a primal-dual active-set step); re-solve this round without them
                dB1, nuB1, _ = cache[np.packbits(act).tobytes()]
                lam_new = lam_use + (nu_s - nuB1 * sigma * beta) / sigma
                neg = act & (lam_new < 0)
                if np.any(neg):
                    retries += 1
                    dropped |= neg
                    act = act & ~neg
                    lam_use[neg] = 0.0
                    continue
            break
        if stopped:
            break
        mode = "fallback"
        if beta > 0 and np.array_equal(on_a[ineq], act[ineq]):
            # superposition: the same diode states in A and B, so A - B is the board's answer to the residual
            key = np.packbits(act).tobytes()
            if measure_b(act, sigma, beta, uB, uxB, tsum):
                dB1, nuB1, vB1 = cache[key]
                d = d - dB1 * sigma * beta
                nu_s = nu_s - nuB1 * sigma * beta
                mode = "superposition"
                # node voltages of the correction alone (A - B) and of the unit margin: the next round's scale
                vAB = max(abs(val - sigma * beta * vB1.get(nm, 0.0)) for nm, val in res["volts"].items())
                scale_info.update(v_corr=vAB / sigma, v_margin=max(abs(val) for val in vB1.values()))
        elif beta == 0:
            mode = "plain"
        nu = nu_s / sigma
        nu[clamp] = 0.0
        dx = d / sigma
        if mode in ("superposition", "plain"):
            S = act | ~ineq
            nu = np.where(S, nu, 0.0)
            key = np.packbits(act).tobytes()
            u_in = np.concatenate([x, lam_use])
            z = np.concatenate([dx, nu])
            if accelerate != "none":
                if key != hist_key:
                    hist, hist_key, extra = [], key, []
                hist.append((u_in, z))
                hist = hist[-(window + 1):]
                if not extra and key in cache and mode == "superposition":
                    # solve B is the board's answer to a known residual too: the dual shift du = (0, 1 on the
                    # active rows) has dz = -M K du = -(dB, nuB) per unit, one more Krylov direction
                    dB1, nuB1, _ = cache[key]
                    du = np.concatenate([np.zeros(fc.n), act.astype(float)])
                    extra = [(du, -np.concatenate([dB1, np.where(S, nuB1, 0.0)]))]
                if accelerate == "anderson":
                    unew, zpred = _anderson(hist, fc.n, lam_w, extra)
                else:
                    # flexible GMRES on the exact residual: the candidates are the points p_j = u_j + z_j the
                    # rounds reached (and B's shifted one); each one's error is estimated from its exact residual
                    # b'_S(p_j) through the board's map as measured: exact on the span of the residuals the board
                    # answered (its answers minus their digital shifts), diagonal Schur on the rest
                    pairs = list(hist) + [(hist[-1][0] + du, hist[-1][1] + dz) for du, dz in extra]
                    live = {}
                    for e in pairs:
                        kk = (id(e[0]), id(e[1]))
                        if kk not in hres:
                            sh_b, bp_b, jac_b = digital_pieces(e[0], S)        # before: what the board answered
                            sh_a, bp_a, jac_a = digital_pieces(e[0] + e[1], S)  # after: the candidate point
                            hres[kk] = (bp_b, e[1] - sh_b, jac_b, sh_a, bp_a, jac_a, e)
                        live[kk] = hres[kk]
                    hres = live
                    rec_ = list(live.values())
                    Rb = np.stack([q[0] for q in rec_], axis=1)
                    Zb = np.stack([q[1] for q in rec_], axis=1)
                    Jb = np.stack([q[2] for q in rec_], axis=1)
                    ehat = []
                    for q in rec_:
                        coef = (np.linalg.lstsq(Rb, q[4], rcond=1e-10)[0] if Rb.size
                                else np.zeros(Rb.shape[1]))
                        ehat.append(q[3] + Zb @ coef + q[5] - Jb @ coef)
                    w_e = np.ones(fc.n + fc.m)
                    w_e[fc.n:] = lam_w
                    pts = [q[6][0] + q[6][1] for q in rec_]
                    zs_ = [q[6][1] for q in rec_]
                    # the combination minimizing the estimated error, plus that estimated error itself (one
                    # digital step with the board's measured map: p(alpha) + e_hat(alpha))
                    if krylov_norm == "residual" and len(hist) >= 2:
                        # FGMRES proper: minimize the EXACT residual of the combination (digital, affine in the
                        # point), its stationarity part as the displacement x0 = -H_c^-1 g that fixes it and its
                        # working-set rows b'_S scaled by 1/sqrt(A_i H_c^-1 A_i') (Jacobi); only the final step
                        # uses the board's measured map (docs/refinement.md, "Measured / Session 6"). Right after
                        # a diode-state change (one answer of the new state) the estimated error is minimized
                        # instead (measured: seed 1 of the benchmark, whose state changes every round, 4.0e-6
                        # with the residual there, 1.2e-7 without). Digital cost: |S| cached Schur diagonals, no
                        # extra back-solve (x0 and b'_S are the pieces above)
                        sq = np.sqrt(fc.schur_diag(np.flatnonzero(S)))
                        rs_ = [np.concatenate([q[3][:fc.n], q[4] / sq]) for q in rec_]
                    else:   # "error": the estimated error e_hat (session 5)
                        rs_ = [w_e * e for e in ehat]
                    unew, zpred = _krylov([pp + e for pp, e in zip(pts, ehat)], rs_, zs_)
            else:
                unew, zpred = u_in + z, z
            x = unew[:fc.n].copy()
            lam = unew[fc.n:].copy()
            zs = float(np.abs(z).max(initial=0.0))
            if scale_info.get("z_pred"):
                scale_info["eps_z"] = float(np.clip(zs / scale_info["z_pred"], 1e-4, 1.0))
            scale_info.update(z_last=zs, z_pred=float(np.abs(zpred).max(initial=0.0)))
            scale_info["z_next"] = scale_info.get("eps_z", eps_prior) * scale_info["z_pred"]
        else:
            hist, hist_key = [], None
            x = x + dx
            scale_info.clear()
        if mode in ("superposition", "plain"):
            pass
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
        # a proximal run's (singular H, rho > 0) plain step right after a rejection (history cleared, margin
        # removed by superposition) is one proximal-point step, which never moves away from the solution set on the
        # exact board although its KKT figure may grow by far more than 10x when the active set changes (PRIMALC2:
        # KKT 9.2e-5 at objective error 0.75): it is taken instead of stopping (H-refine-mm, session 6)
        prox_plain = (rho_v > 0 and not h_pd and out[-2].mode == "rejected" and mode in ("superposition", "plain"))
        if reject_growth and out[-1].kkt > max(reject_growth * out[-2].kkt, 1e-9) and not prox_plain:
            # the MCU checks the KKT figure of every candidate (digital, exact data): a round that made it more
            # than ``reject_growth`` x worse (a near-singular operating point read at a tiny scale, an active set
            # the board could not settle) is not taken; the iterate stays, the round's time is still charged
            out.pop()
            x, lam, on = x_prev, lam_prev, on_prev
            hist, hist_key, extra = [], None, []
            scale_info.clear()
            record(k, x, lam, sigma, retries, tsum, int(np.sum(ineq & (lam > 0))), "rejected")
            if out[-2].mode == "rejected":
                # the same iterate and history give the same candidate again: stop instead of repeating it
                stopped = f"round {k}: rejected twice in a row (KKT figure grew > {reject_growth:g}x)"
                break
    total = float(sum(r.time["total"] for r in out))
    return RefineResult(x=out[-1].x.copy(), rounds=out, rho=rho_v, rho_rule=rule, analog_time_s=total,
                        engine=engine, board=[v.spec() for v in fc.board_specs], reference=refinfo,
                        design_summary=design.summary(), stopped=stopped, accelerate=accelerate,
                        round0_relaxation=relax0)
