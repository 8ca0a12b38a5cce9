"""The last two steps of the chain, which need the array's exact operating point: row balancing (with the Hessian
shaping it re-runs) and voltage scaling into the rails.

Both take the DC solver as an argument (``solve(arr, vin=None, initial_on=None) -> DCResult``, i.e.
:func:`circuitqp.sim.dc.solve_dc_array`): reductions sit below the engines in the layers contract and never import
them. They know star weights, row inputs and node voltages, never devices.

* :class:`RowBalancing` (``ArrayProblem`` in siemens -> :class:`BalancedArray`): Hessian shaping, then rows whose
  centre voltage (their multiplier) dwarfs the variables get larger conductances and inactive rows smaller ones,
  for at most ``iterations`` rounds, keeping the design with the largest variable swing. Scaling a row's
  conductances and its b by the same factor keeps its constraint and its input voltage: the solution map is the
  identity on the 2n node values.
* :class:`VoltageScaling` (:class:`BalancedArray` -> :class:`CircuitArray`): volts per unit s so every node and
  input stays inside the rails, inputs of inactive rows clamped to the rail, weakly active rows given a reverse
  guard voltage. Inverse map: nu = V / s (:class:`circuitqp.reductions.base.UniformScale`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from circuitqp.array import EQ, INEQ, ArrayProblem
from circuitqp.errors import RangeError
from circuitqp.reductions.array_steps import HessianShaping, rescale_rows
from circuitqp.reductions.base import AffineMap, Reduction, UniformScale


@dataclass
class BalancedArray:
    """A shaped, balanced array (siemens, unit voltage scale: node voltage = value) and its exact DC operating
    point ``op`` (``voltages`` {node: V}, ``diode_on`` {diode: bool}) with the inputs ``arr.v_in()``."""

    arr: ArrayProblem
    op: object


@dataclass
class CircuitArray:
    """The array as built: ``arr`` (``volts_per_unit`` = s set), row inputs ``vin`` (V, (rows,)), the rows whose
    input was clamped to the rail, the diode states of its operating point and, when the off-row guard changed the
    inputs, the DCResult at those inputs (``op``; else None)."""

    arr: ArrayProblem
    vin: np.ndarray
    clamped: list
    diode_on: dict | None
    op: object = None


class RowBalancing(Reduction):
    """Hessian shaping plus row balancing (module docstring). ``shaping``: a :class:`HessianShaping`; ``solve``: the
    array DC solver; ``rails``: an object with ``v_rail`` (V), ``headroom``, ``min_signal`` (V) (e.g.
    :class:`circuitqp.synth.ArrayConfig`); ``iterations``: balancing rounds (0 when the shaping has a fixed kappa).

    Inverse map: the identity on the 2n node values (each row is scaled with its b)."""

    name = "row balancing"

    def __init__(self, shaping: HessianShaping, solve, rails, iterations: int = 8):
        self.shaping, self.solve, self.rails, self.iterations = shaping, solve, rails, int(iterations)

    def apply(self, arr: ArrayProblem):
        shaping, cfg = self.shaping, self.rails
        best = None
        prev_on = None          # diode states of the previous balancing step: warm start of the sparse DC
        tried_split = False
        for it in range(self.iterations + 1):
            try:
                shaped, _ = shaping.apply(arr)
            except RangeError:
                if best is None and it == 0 and not tried_split:
                    tried_split = True
                    arr = scale_split_rows(arr)
                    shaped, _ = shaping.apply(arr)   # still out of range: the RangeError stands
                elif best is None:
                    raise
                else:
                    break   # a balancing step left the resistor range: keep the best design so far
            # unit-scale operating point; the voltage scale it would get ranks the candidates
            op = self.solve(shaped, initial_on=prev_on)
            prev_on = op.diode_on
            vin = shaped.v_in()
            s, _, _ = voltage_scale(shaped, op, vin, cfg)
            var = max(abs(op.voltages.get(shaped.node_name(k), 0.0)) for k in range(2 * shaped.n)) * s
            if best is None or var > best[0] * 1.02:
                best = (var, shaped, op)
            if it == self.iterations or shaping.kappa is not None:
                break
            # balance: rows whose centre voltage (their multiplier, eq. KKT) dwarfs the variables get larger
            # conductances (offset ~ current / sum of conductances); inactive rows shrink, lowering kappa
            offs = row_offsets(shaped, op, vin)
            vref = max(var / s, 1e-300)
            factor = np.where(offs > 0, np.maximum(offs / vref, 1.0) ** 0.7, 0.5)
            if np.all(offs <= 1.5 * vref):
                break
            arr = rescale_rows(arr, factor)
        _, shaped, op = best
        return BalancedArray(shaped, op), AffineMap.identity(2 * shaped.n)


class VoltageScaling(Reduction):
    """Volts per unit and row inputs within the rails (module docstring). ``rails``: ``v_rail`` (V),
    ``headroom``, ``min_signal`` (V), ``off_guard`` (V; 0 disables the guard); ``solve``: the array DC solver (the
    guarded inputs are kept only when the guarded circuit has the same diode states).

    Inverse map: nu = V / s on the 2n node voltages (:class:`UniformScale`)."""

    name = "voltage scaling"

    def __init__(self, rails, solve):
        self.rails, self.solve = rails, solve

    def apply(self, bal: BalancedArray):
        cfg = self.rails
        op = bal.op
        s, vin_final, clamped = voltage_scale(bal.arr, op, bal.arr.v_in(), cfg)
        arr = dataclasses.replace(bal.arr, volts_per_unit=s)
        on = op.diode_on
        centre = np.array([op.voltages[c] for c in arr.roles().centre]) * s
        final_op = None
        if cfg.off_guard > 0:
            vin_guarded = guard_off_rows(arr, centre, vin_final, on, cfg)
            if vin_guarded is not None:
                op_g = self.solve(arr, vin_guarded, initial_on=on)
                if on is not None and op_g.diode_on == on:   # same diode states: the same operating point
                    vin_final, final_op = vin_guarded, op_g
        return CircuitArray(arr, vin_final, clamped, on, final_op), UniformScale(2 * arr.n, s)


def scale_split_rows(arr: ArrayProblem) -> ArrayProblem:
    """A split row adds its conductance sum to its variable's natural Hessian diagonal; scaling it with the target
    diagonal keeps variables with a small H_pp from forcing a large kappa (and tiny ground resistors elsewhere).
    Used when the default scaling does not fit the resistor range."""
    h = np.abs(sp.csr_matrix(arr.Ht).diagonal())
    factor = np.ones(arr.rows)
    for i, (kind, j) in enumerate(arr.row_origin):
        if kind == "split" and h.max() > 0:
            factor[i] = h[j] / h.max()
    return rescale_rows(arr, factor)


def guard_off_rows(arr: ArrayProblem, centre: np.ndarray, vin: np.ndarray, on: dict | None, cfg):
    """Raise the inputs (V, shape (rows,)) of inequality rows whose diode does not conduct at the exact operating
    point but sits within ``cfg.off_guard`` (V) of 0 V (weakly active rows: zero multiplier), so each has a reverse
    voltage of at least the guard, without passing the rail (with headroom). ``centre``: centre-node voltages (V,
    (rows,)) of that operating point (a non-conducting ideal diode carries no current, so its cathode sits at the
    row input and its voltage is centre - input). Returns the new inputs, or None when no row needs it;
    :class:`VoltageScaling` keeps them only if the guarded circuit's exact operating point has the same diode states.

    Loosening a row whose multiplier is zero keeps the KKT conditions at the same point, so the optimum is unchanged
    exactly (the ideal circuit's x is the same). It matters for SPICE: at a degenerate vertex (more active rows than
    the rank of the active constraint matrix, e.g. QPCBLEND: 87 active rows, rank 81) diodes at 0 V with zero
    current leave the multipliers (centre node voltages) undetermined, and ngspice's .op did not converge.
    The loosened inputs are specific to this QP's optimum (as are rail-clamped inputs): a caller that reuses the
    circuit with other row inputs should set ``off_guard=0``."""
    target = cfg.v_rail * (1 - cfg.headroom)
    out = np.array(vin, dtype=float, copy=True)
    on = on or {}
    changed = False
    diode = arr.roles().diode
    for i in range(arr.rows):
        if arr.kind[i] != INEQ or on.get(diode[i], False):
            continue
        need = cfg.off_guard + (centre[i] - out[i])     # diode voltage centre - input <= 0
        if need > 0:
            new = min(out[i] + need, max(out[i], target))
            if new > out[i]:
                out[i] = new
                changed = True
    return out if changed else None


def row_offsets(arr: ArrayProblem, op, vin: np.ndarray) -> np.ndarray:
    """|V_centre - V_in| of rows carrying current (equality rows, conducting inequality rows), unit scale."""
    out = np.zeros(arr.rows)
    roles = arr.roles()
    for i in range(arr.rows):
        if arr.kind[i] == EQ or op.diode_on.get(roles.diode[i], False):
            out[i] = abs(op.voltages[roles.centre[i]] - vin[i])
    return out


def voltage_scale(arr: ArrayProblem, op, vin: np.ndarray, cfg):
    """Volts-per-unit s so every node and source stays within the rails (with headroom). Inputs of inequality
    rows that are inactive at the operating point and would exceed the rail are lowered to the rail (tightening
    an inactive row keeps the optimum), provided the row stays inactive with a guard band. Returns
    (s, inputs (V, (rows,)), clamped row indices); RangeError when the solution would span less than
    ``cfg.min_signal`` (V) on the variable nodes."""
    V = op.voltages
    target = cfg.v_rail * (1 - cfg.headroom)
    roles = arr.roles()
    inactive = np.array([arr.kind[i] == INEQ and not op.diode_on.get(roles.diode[i], False)
                         for i in range(arr.rows)])
    centre = np.array([V[c] for c in roles.centre])
    var = np.array([V.get(arr.node_name(k), 0.0) for k in range(2 * arr.n)])
    fixed = np.concatenate([np.abs(var), np.abs(centre), np.abs(vin[~inactive])])
    big = float(fixed.max(initial=0.0))
    if big <= 1e-12 * float(np.abs(vin).max(initial=0.0)) or big == 0.0:
        # the operating point is (numerically) zero: scale by the inputs alone
        big = float(np.abs(vin).max(initial=0.0)) or 1.0
    s = target / big
    vin_s = vin * s
    clamped = []
    guard = 0.02 * cfg.v_rail
    for i in np.flatnonzero(inactive & (np.abs(vin_s) > target)):
        if vin_s[i] > 0 and centre[i] * s < target - guard:
            vin_s[i] = target
            clamped.append(int(i))
        else:   # cannot tighten: the input itself must fit
            s = min(s, target / abs(vin[i]))
    if clamped and s != target / big:
        vin_s = vin * s
        for i in clamped:
            vin_s[i] = target
    vmax_var = float(np.abs(var).max()) * s
    if vmax_var > 0 and vmax_var < cfg.min_signal:
        worst = int(np.argmax(np.abs(np.concatenate([centre, vin]))))
        raise RangeError(f"the solution spans only {vmax_var:.3g} V on the variable nodes (< {cfg.min_signal:g} V) "
                         f"because {'row ' + str(worst % arr.rows)} needs a voltage range of "
                         f"{big / float(np.abs(var).max()):.3g} x the solution; widen the rails or rescale the QP")
    return s, vin_s, clamped
