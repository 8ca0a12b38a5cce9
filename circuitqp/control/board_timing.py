"""Step time of the board from its parts (datasheet interface times, :mod:`circuitqp.board.parts`) and its
simulated settling: Table I's hybrid row without a calibrated settle term, settling counted once.

    t_hybrid = t_arith + t_circuit_params + t_digipot + t_dac + t_settle + t_adc   (+ K x (t_dac + t_settle + t_adc
                                                                                    + t_round_arith) for K rounds)

* t_arith, t_circuit_params: :func:`circuitqp.control.timing.arithmetic_ops` / ``circuit_param_ops`` for the
  board's rows on the STM32F405 (``MCU``);
* t_digipot: one 16-bit MCP4251 write per changed rheostat at 10 MHz SCK, plus a 50 ns chip-select gap each;
* t_dac: one DAC7578 channel update (36 SCL cycles) per row source at 3.4 MHz (I2C high-speed mode);
* t_settle: a quantile of the board's simulated settling times (to one ADC LSB on every ADC net, from the previous
  step's state) — or the sample instant the firmware waits;
* t_adc: the STM32F405 ADC, 15 ADCCLK cycles at 36 MHz per channel, two channels (z_j, zn_j) per read variable;
* extra refinement rounds (:mod:`circuitqp.control.rounds`): the digipot codes stay, each round is one DAC update,
  one settling and one ADC read.

The implementation lives in :mod:`circuitqp.control.timing` (one module for every budget; this module only
re-exports it, so ``control.timing`` and ``control.board_timing`` no longer import each other).
"""
from __future__ import annotations

from circuitqp.control.timing import (CS_GAP_S, InterfaceTimes, highest_safe_rate, hybrid_budget,  # noqa: F401
                                      interface_times, table_i_board, table_i_from_board)

__all__ = ["CS_GAP_S", "InterfaceTimes", "interface_times", "hybrid_budget", "highest_safe_rate", "table_i_board",
           "table_i_from_board"]
