"""Compatibility re-export: the source waveforms moved to :mod:`circuitqp.netlist.waveforms` (netlist data, built
by the SPICE reader and used by the devices; docs/architecture.md). New code imports them from there."""
from circuitqp.netlist.waveforms import PWL, Am, Exp, Pulse, Sffm, Sine, Waveform, from_wave  # noqa: F401
