"""Computation-time budget of one position-control step (Table I) and the loop rate it supports.

Digital (Crazyflie 2.1 STM32F405, Cortex-M4F at 168 MHz):
    t_digital = t_qp (CVXGEN, measured 8.9 ms in the paper — a parameter) + t_arith
Hybrid (digital arithmetic + analog QP):
    t_hybrid = t_arith + t_circuit_params + t_dac + t_digipot + t_settle + t_adc

* t_arith: operation count of the per-step arithmetic (LQR eq. 17, CBF rows eq. 4/18, CLF row, I-O linearization
  eq. 19, thrust/attitude reference) x cycles per operation / f_clk; t_circuit_params adds the resistor and voltage
  computation of eqs. (8)-(10) for the transformed array (16) (one division per nonzero conductance and per row).
  Cycle costs: 4 cycles per multiply-add including loads/stores, 14 cycles per single-precision divide/sqrt
  (Cortex-M4F VDIV/VSQRT), both parameters.
* t_dac: MAX5725 octal 12-bit DAC, 24-bit SPI frame per channel (8 command/address bits + 16 data bits) at the
  21 MHz SPI clock (APB2 84 MHz / 4 on the STM32F405): n_voltages * 24 / 21e6 s, plus one LDAC/CS gap per frame
  (``spi_gap_s``, 50 ns). One MAX5725 drives 8 inputs; more inputs chain more DACs on the same bus.
* t_digipot: one 16-bit SPI frame per programmable resistor (the changing constraint coefficients) at 21 MHz,
  plus the digipot's wiper settling (``digipot_settle_s``, default 2 us — typical for SPI digipots).
* t_settle: analog settling window of the array — a parameter; its default is whatever makes the default hybrid
  total equal the paper's 0.6 ms estimate (Table I by construction). The budget FROM SIMULATION is
  :func:`table_i_from_board`: the fixed board's simulated settling distribution (``circuitqp.board``) plus the
  datasheet interface times of its parts (MCP4251 SPI, DAC7578 I2C, STM32F405 ADC), settling counted once.
* t_adc: the STM32F405's 12-bit ADC at 36 MHz ADCCLK, 15 cycles conversion + 3 cycles sampling per channel = 0.5 us
  per output read (mu_qp, 3 channels by default).

The control computation delay is applied in the loop: a command computed from the measurement at t_k takes effect
at t_k + budget. A loop period shorter than the budget is refused (InputError with the breakdown).
"""
from __future__ import annotations

from dataclasses import dataclass, field, asdict

from circuitqp.errors import InputError

PAPER_DIGITAL_S = 8.9e-3
PAPER_HYBRID_S = 0.6e-3
STANDARD_RATES_HZ = (2000.0, 1000.0, 500.0, 200.0, 100.0, 50.0, 20.0, 10.0)


@dataclass(frozen=True)
class MCU:
    """Digital side: clock [Hz] and cycle costs."""

    f_clk: float = 168e6
    cycles_mac: float = 4.0
    cycles_div: float = 14.0


def arithmetic_ops(n_obstacles: int = 4) -> dict:
    """Operation counts (multiply-adds, divides/sqrts) of the per-step digital arithmetic outside the QP."""
    k = n_obstacles
    mac = 0
    div = 0
    mac += 18 + 6                        # eq. 17: 3x6 gain times error, error build
    mac += k * (3 * 3 + 3 * 4 + 6)       # obstacle kinematics + e, de, W e, B, B', B'', row assembly
    div += k * 3                         # 1 / axis^2 (or precomputed)
    mac += 36 + 12 + 6                   # CLF: P x_e, V, drift, row
    mac += 3 + 6                         # box bounds shift, eq. 19
    mac += 12                            # ||f_d||, desired body axis
    div += 2                             # normalization
    return {"mac": mac, "div": div}


def circuit_param_ops(n_rows: int, n_vars: int = 4) -> dict:
    """Operations of eqs. (8)-(10) for the transformed array (16): 2 n_vars columns per row (A+ | A-)."""
    cols = 2 * n_vars
    return {"mac": n_rows * cols, "div": n_rows * (cols + 2)}


@dataclass(frozen=True)
class TimingModel:
    """Budget parameters [s, Hz]; see the module docstring. ``settle_s`` None = the default that makes the
    default hybrid total equal the paper's 0.6 ms."""

    mcu: MCU = field(default_factory=MCU)
    qp_digital_s: float = PAPER_DIGITAL_S
    spi_hz: float = 21e6
    dac_bits_per_frame: int = 24
    spi_gap_s: float = 50e-9
    digipot_bits: int = 16
    digipot_settle_s: float = 2e-6
    adc_s_per_channel: float = 0.5e-6
    n_adc_channels: int = 3
    settle_s: float | None = None
    extra_latency_s: float = 0.0
    n_obstacles: int = 4

    def _ops_time(self, ops: dict) -> float:
        return (ops["mac"] * self.mcu.cycles_mac + ops["div"] * self.mcu.cycles_div) / self.mcu.f_clk

    def array_size(self) -> tuple[int, int, int]:
        """(rows with input voltages, programmable resistors, outputs) of the transformed MAV array (16).
        Rows: K CBF + 1 CLF + 7 bounds (box 6, delta >= 0) inequality rows; the changing coefficients are the
        K + 1 dynamic rows' 4 nonzeros each plus their negative resistors."""
        k = self.n_obstacles
        rows = k + 1 + 7
        pots = (k + 1) * (4 + 1)
        return rows, pots, self.n_adc_channels

    def digital(self) -> dict:
        """Breakdown of the purely digital step [s]."""
        arith = self._ops_time(arithmetic_ops(self.n_obstacles))
        parts = {"arithmetic": arith, "qp_cvxgen": self.qp_digital_s}
        parts["total"] = sum(parts.values())
        return parts

    def _hybrid_fixed(self) -> dict:
        rows, pots, outs = self.array_size()
        arith = self._ops_time(arithmetic_ops(self.n_obstacles))
        params = self._ops_time(circuit_param_ops(rows))
        dac = rows * (self.dac_bits_per_frame / self.spi_hz + self.spi_gap_s)
        digipot = pots * (self.digipot_bits / self.spi_hz + self.spi_gap_s) + self.digipot_settle_s
        adc = outs * self.adc_s_per_channel
        return {"arithmetic": arith, "circuit_params": params, "dac": dac, "digipot": digipot, "adc": adc}

    def default_settle_s(self) -> float:
        """Settling time that makes the default hybrid total 0.6 ms (the paper's Table I estimate)."""
        fixed = TimingModel(n_obstacles=self.n_obstacles)._hybrid_fixed()
        return PAPER_HYBRID_S - sum(fixed.values())

    def hybrid(self) -> dict:
        """Breakdown of the hybrid step [s]."""
        parts = self._hybrid_fixed()
        parts["settle"] = self.default_settle_s() if self.settle_s is None else self.settle_s
        if self.extra_latency_s:
            parts["extra_latency"] = self.extra_latency_s
        parts["total"] = sum(parts.values())
        return parts

    def budget(self, backend: str) -> dict:
        """Breakdown for a backend name: 'digital' uses :meth:`digital`, the analog backends :meth:`hybrid`."""
        if backend == "digital":
            return self.digital()
        if backend in ("analog-model", "analog-ideal", "analog-circuit", "exact"):
            return self.hybrid()
        raise InputError(f"timing: unknown backend {backend!r}")

    def check_rate(self, rate_hz: float, backend: str) -> dict:
        """Return the budget breakdown if a loop at ``rate_hz`` fits it; raise InputError (with the breakdown)
        otherwise."""
        b = self.budget(backend)
        if not (rate_hz > 0):
            raise InputError(f"--rate {rate_hz}: must be > 0 Hz")
        period = 1.0 / rate_hz
        if b["total"] > period * (1 + 1e-12):
            raise InputError(f"--rate {rate_hz:g} Hz (period {period * 1e3:.3f} ms) is faster than the {backend} "
                             f"budget supports: {format_budget(b)}; max rate {1.0 / b['total']:.1f} Hz")
        return b

    def to_dict(self) -> dict:
        """Parameters, JSON-ready."""
        return asdict(self)


def format_budget(b: dict) -> str:
    """'total 8.920 ms = arithmetic 0.020 ms + qp_cvxgen 8.900 ms'."""
    parts = " + ".join(f"{k} {v * 1e3:.4f} ms" for k, v in b.items() if k != "total")
    return f"total {b['total'] * 1e3:.4f} ms = {parts}"


def max_rate(b: dict) -> float:
    """Largest loop rate [Hz] the budget supports, 1 / total."""
    return 1.0 / b["total"]


def position_loop_rate(b: dict, rates=STANDARD_RATES_HZ) -> float:
    """Largest standard loop rate (2000, 1000, 500, 200, 100, 50, ... Hz) the budget supports (Table I)."""
    for r in rates:
        if 1.0 / r >= b["total"]:
            return r
    raise InputError(f"no standard loop rate fits the budget: {format_budget(b)}")


def table_i(model: TimingModel | None = None) -> list[dict]:
    """Rows of Table I: method, computational time [ms], position loop rate [Hz], max rate [Hz], breakdown."""
    m = model or TimingModel()
    out = []
    for name, b in (("Digital", m.digital()), ("Hybrid", m.hybrid())):
        out.append({"method": name, "time_ms": b["total"] * 1e3, "loop_hz": position_loop_rate(b),
                    "max_hz": max_rate(b), "breakdown_ms": {k: v * 1e3 for k, v in b.items()}})
    return out


def table_i_from_board(settling_s, config=None, quantile: float = 0.95) -> dict:
    """Table I's hybrid row from a board simulation: ``settling_s`` (array of s, None/NaN = not settled) of the
    board (``circuitqp.board``, e.g. the per-step settling times of a flight), ``config`` its BoardConfig;
    time [ms] = arithmetic + circuit parameters + digipot SPI + DAC I2C + the settling ``quantile`` + ADC, the
    loop rate it supports and the paper's 0.6 ms (see :func:`circuitqp.control.board_timing.table_i_board`)."""
    from circuitqp.control.board_timing import table_i_board
    return table_i_board(settling_s, config, quantile)
