"""Netlist IR (:mod:`.ir`, with the per-kind table :data:`.ir.KIND`), the SPICE writer (:mod:`.spice`), the one
SPICE reader (:mod:`.spice_reader`), the PySpice writer, source waveforms and expressions.

Importing the package registers the SPICE writer as ``ir.WRITERS["spice"]`` (used by ``Netlist.write``): the IR
never imports its writer, so ``ir`` and ``spice`` form no module cycle.
"""
from circuitqp.netlist import ir as _ir
from circuitqp.netlist.spice import write_spice as _write_spice

_ir.WRITERS.setdefault("spice", _write_spice)
