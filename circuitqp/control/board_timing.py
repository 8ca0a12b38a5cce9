"""Step time of the board from its parts (datasheet interface times, :mod:`circuitqp.board.parts`) and its
simulated settling: Table I's hybrid row without a calibrated settle term, settling counted once.

    t_hybrid = t_arith + t_circuit_params + t_digipot + t_dac + t_settle + t_adc

* t_arith, t_circuit_params: :func:`circuitqp.control.timing.arithmetic_ops` / ``circuit_param_ops`` for the
  board's rows on the STM32F405 (``MCU``);
* t_digipot: one 16-bit MCP4251 write per changed rheostat at 10 MHz SCK, plus a 50 ns chip-select gap each;
* t_dac: one DAC7578 channel update (36 SCL cycles) per row source at 3.4 MHz (I2C high-speed mode);
* t_settle: a quantile of the board's simulated settling times (to one ADC LSB on every ADC net, from the previous
  step's state) — or the sample instant the firmware waits;
* t_adc: the STM32F405 ADC, 15 ADCCLK cycles at 36 MHz per channel, two channels (z_j, zn_j) per read variable.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from circuitqp.board.model import BoardConfig, dac_names, pot_names
from circuitqp.control.timing import MCU, PAPER_HYBRID_S, STANDARD_RATES_HZ, arithmetic_ops, circuit_param_ops
from circuitqp.errors import InputError

CS_GAP_S = 50e-9


@dataclass(frozen=True)
class InterfaceTimes:
    """Per-step digital and interface times [s] of one board (settling excluded)."""

    arithmetic: float
    circuit_params: float
    digipot_per_write: float
    dac: float
    adc: float
    n_pots: int

    def step_s(self, n_pots_written: int | None = None) -> float:
        """Interface + arithmetic time [s] of a step that writes ``n_pots_written`` rheostats (all when None)."""
        n = self.n_pots if n_pots_written is None else int(n_pots_written)
        return self.arithmetic + self.circuit_params + n * self.digipot_per_write + self.dac + self.adc


def interface_times(cfg: BoardConfig | None = None, mcu: MCU | None = None, read_vars: int = 3) -> InterfaceTimes:
    """:class:`InterfaceTimes` of a board design (see module docstring)."""
    cfg = cfg or BoardConfig()
    mcu = mcu or MCU()

    def ops_time(ops):
        return (ops["mac"] * mcu.cycles_mac + ops["div"] * mcu.cycles_div) / mcu.f_clk

    rows = cfg.n_rows
    arith = ops_time(arithmetic_ops(cfg.n_obstacles))
    params = ops_time(circuit_param_ops(rows))
    per_pot = cfg.pot.bits_per_write / cfg.pot.spi_hz + CS_GAP_S
    dac = len(dac_names(cfg)) * cfg.dac.clocks_per_channel / cfg.dac.i2c_hz
    adc = 2 * read_vars * cfg.adc.s_per_channel
    return InterfaceTimes(arith, params, per_pot, dac, adc, len(pot_names(cfg)))


def hybrid_budget(settling_s, cfg: BoardConfig | None = None, quantile: float = 0.95,
                  pots_written: int | None = None) -> dict:
    """Breakdown [s] of the hybrid step from simulated settling times ``settling_s`` (array of s; None/NaN entries
    = did not settle, counted as +inf so they push the quantile up): arithmetic, circuit_params, digipot, dac,
    settle (the ``quantile`` of the settling times), adc, total."""
    if not 0 < quantile <= 1:
        raise InputError(f"quantile {quantile!r}: must be in (0, 1]")
    ts = np.array([np.inf if v is None else float(v) for v in np.ravel(np.asarray(settling_s, dtype=object))])
    if ts.size == 0:
        raise InputError("hybrid_budget: no settling times given")
    ts = np.where(np.isnan(ts), np.inf, ts)
    it = interface_times(cfg)
    n = it.n_pots if pots_written is None else int(pots_written)
    settle = float(np.quantile(ts, quantile, method="higher"))
    parts = {"arithmetic": it.arithmetic, "circuit_params": it.circuit_params,
             "digipot": n * it.digipot_per_write, "dac": it.dac, "settle": settle, "adc": it.adc}
    parts["total"] = sum(parts.values())
    return parts


def highest_safe_rate(budget: dict, rates=STANDARD_RATES_HZ) -> float | None:
    """Largest standard loop rate [Hz] whose period holds the budget's total, or None."""
    for r in rates:
        if 1.0 / r >= budget["total"]:
            return r
    return None


def table_i_board(settling_s, cfg: BoardConfig | None = None, quantile: float = 0.95) -> dict:
    """Table I's hybrid row from the board simulation: time [ms], loop rate [Hz], max rate, breakdown [ms],
    the paper's 0.6 ms for comparison."""
    b = hybrid_budget(settling_s, cfg, quantile)
    fin = bool(np.isfinite(b["total"]))
    return {"method": "Hybrid (board simulation)", "time_ms": b["total"] * 1e3 if fin else None,
            "loop_hz": highest_safe_rate(b), "max_hz": 1.0 / b["total"] if fin else 0.0,
            "breakdown_ms": {k: (v * 1e3 if np.isfinite(v) else None) for k, v in b.items()},
            "paper_ms": PAPER_HYBRID_S * 1e3, "quantile": quantile,
            "note": None if fin else "the settling quantile did not settle within the sample instant"}
