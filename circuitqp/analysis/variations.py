"""Compatibility re-export of :mod:`circuitqp.board.variations`.

The part-variation model (tolerances, E-series, converters, digipots, op-amp and rail spread, crosstalk) is a
property of the physical board, so it lives in the board layer, below refine and analysis (docs/architecture.md).
New code imports :mod:`circuitqp.board.variations`; this module keeps ``circuitqp.analysis.variations`` working.
"""
from circuitqp.board.variations import *  # noqa: F401,F403
from circuitqp.board.variations import REGISTRY, VariationError, copy_for_variation, quantize  # noqa: F401
