"""Invertible steps from a user's QP to circuit form (CVXPY-style ``apply``/``invert``), one :class:`Chain`:

QP steps (:mod:`.qp_steps`): OneSidedRows, ChangeOfVariables, ShiftLinearTerm; array steps (:mod:`.array_steps`):
SignSplit, RowScaling, HessianShaping; steps on the operating point (:mod:`.circuit_steps`): RowBalancing (runs
HessianShaping each round), VoltageScaling. ``circuitqp.synth.synthesis_chain`` assembles them."""
from circuitqp.reductions.array_steps import HessianShaping, RowFactors, RowScaling, SignSplit  # noqa: F401
from circuitqp.reductions.base import AffineMap, Chain, IdentityMap, Reduction, UniformScale  # noqa: F401
from circuitqp.reductions.circuit_steps import (BalancedArray, CircuitArray, RowBalancing,  # noqa: F401
                                                VoltageScaling)
from circuitqp.reductions.qp_steps import ChangeOfVariables, OneSidedRows, ShiftLinearTerm  # noqa: F401
