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

Refinement rounds (``refine_rounds`` K, :mod:`circuitqp.control.rounds`): every extra round re-solves the residual
problem on the same array (same digipot codes), so it costs one DAC write of every row source, one settling window
and one ADC read, each counted once per round, plus the MCU arithmetic that forms the residual problem
(:func:`refine_round_ops`) and the backend's ``extra_latency_s``; they appear as ``round_dac``, ``round_settle``,
``round_adc``, ``round_arithmetic`` (and ``round_extra_latency``) in the breakdown, each already multiplied by K.

The control computation delay is applied in the loop: a command computed from the measurement at t_k takes effect
at t_k + budget. A loop period shorter than the budget is refused (InputError with the breakdown).

The board's own budget (datasheet interface times of its parts + its simulated settling, Table I from the board:
:func:`interface_times`, :func:`hybrid_budget`, :func:`table_i_board`, :func:`table_i_from_board`) lives here too;
:mod:`circuitqp.control.board_timing` re-exports it under its old names (this module imports nothing from that one,
so the two no longer form an import cycle). Given a flight's per-step ``pots_written`` (rheostats whose code
changed, ``circuitqp.control.fleet.fly_board``), each step's SPI time counts its own writes and Table I is the
quantile of the per-step times; without it every rheostat is written every step (the worst case).
"""
from __future__ import annotations

from dataclasses import dataclass, field, asdict

import numpy as np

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


def refine_round_ops(n_rows: int, n_vars: int = 4) -> dict:
    """Operations of one refinement round's residual problem (:mod:`circuitqp.control.rounds`) for ``n_rows``
    constraint rows (bounds included) and ``n_vars`` variables: slacks G x, the multiplier estimate (NNLS on at
    most n_vars active rows: ~2 n^3), the shifted linear term and right-hand sides G u, the range prediction
    (an n x n least-squares solve, ~n^3) and the DAC values (one multiply-add and one division per row), the
    correction x + e / sigma - u. Upper bounds of the counts, not a profile."""
    m, n = int(n_rows), int(n_vars)
    mac = 3 * m * n + 3 * n ** 3 + m + 3 * n
    div = m + 3 * n
    return {"mac": mac, "div": div}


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
    refine_rounds: int = 0

    def __post_init__(self):
        k = self.refine_rounds
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise InputError(f"--rounds {k!r}: must be an integer >= 0")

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

    def round_parts(self) -> dict:
        """One extra refinement round [s]: DAC write of every row source, one settling window, one ADC read (each
        once), the residual arithmetic (:func:`refine_round_ops`) and the backend's extra latency."""
        rows, _, outs = self.array_size()
        out = {"round_dac": rows * (self.dac_bits_per_frame / self.spi_hz + self.spi_gap_s),
               "round_settle": self.default_settle_s() if self.settle_s is None else self.settle_s,
               "round_adc": outs * self.adc_s_per_channel,
               "round_arithmetic": self._ops_time(refine_round_ops(rows, 4))}
        if self.extra_latency_s:
            out["round_extra_latency"] = self.extra_latency_s
        return out

    def hybrid(self) -> dict:
        """Breakdown of the hybrid step [s] (with ``refine_rounds`` K > 0: plus K x :meth:`round_parts`)."""
        parts = self._hybrid_fixed()
        parts["settle"] = self.default_settle_s() if self.settle_s is None else self.settle_s
        if self.extra_latency_s:
            parts["extra_latency"] = self.extra_latency_s
        if self.refine_rounds:
            for k, v in self.round_parts().items():
                parts[k] = self.refine_rounds * v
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
            extra = (f" with {self.refine_rounds} extra refinement round(s)" if self.refine_rounds and
                     backend != "digital" else "")
            raise InputError(f"--rate {rate_hz:g} Hz (period {period * 1e3:.3f} ms) is faster than the {backend} "
                             f"budget{extra} supports: {format_budget(b)}; max rate {1.0 / b['total']:.1f} Hz "
                             f"(largest standard rate {_std_rate_text(b)})")
        return b

    def to_dict(self) -> dict:
        """Parameters, JSON-ready."""
        return asdict(self)


def _std_rate_text(b: dict) -> str:
    for r in STANDARD_RATES_HZ:
        if 1.0 / r >= b["total"]:
            return f"{r:g} Hz"
    return "none"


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


# ------------------------------------------------------------------------------------------------ the board's budget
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


def interface_times(cfg=None, mcu: MCU | None = None, read_vars: int = 3) -> InterfaceTimes:
    """:class:`InterfaceTimes` of a board design ``cfg`` (:class:`circuitqp.board.model.BoardConfig`, default
    board when None): arithmetic and circuit parameters on the STM32F405; one 16-bit MCP4251 write per rheostat at
    its SPI clock + 50 ns chip-select gap; one DAC7578 channel update per row source (I2C); two ADC channels
    (z_j, zn_j) per read variable."""
    from circuitqp.board.model import BoardConfig, dac_names, pot_names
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


def hybrid_budget(settling_s, cfg=None, quantile: float = 0.95, pots_written=None, rounds: int = 0) -> dict:
    """Breakdown [s] of the board's hybrid step from simulated settling times ``settling_s`` (array of s;
    None/NaN entries = did not settle, counted as +inf so they push the quantile up): arithmetic, circuit_params,
    digipot, dac, settle, adc, total. ``rounds`` K > 0 extra refinement rounds add K x (dac + settle + adc +
    residual arithmetic) as ``round_*`` entries (no digipot writes: the codes do not change between rounds).

    ``pots_written``: None = every rheostat written every step (the worst case) and ``settle`` = the ``quantile``
    of the settling times; an int = that many rheostats per step; an array (one count per entry of
    ``settling_s``, e.g. a flight's ``pots_written``: the rheostats whose code changed) = the step times
    t_k = interface(n_k) + settle_k (+ rounds) are formed per step and the breakdown is that of the step at the
    ``quantile`` of t_k (``quantile_step``: its index; ``pots_written``: its count)."""
    if not 0 < quantile <= 1:
        raise InputError(f"quantile {quantile!r}: must be in (0, 1]")
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 0:
        raise InputError(f"rounds {rounds!r}: must be an integer >= 0")
    ts = np.array([np.inf if v is None else float(v) for v in np.ravel(np.asarray(settling_s, dtype=object))])
    if ts.size == 0:
        raise InputError("hybrid_budget: no settling times given")
    ts = np.where(np.isnan(ts), np.inf, ts)
    it = interface_times(cfg)
    per_step = pots_written is not None and np.ndim(pots_written) > 0
    if per_step:
        n_k = np.asarray(pots_written)
        if n_k.shape != ts.shape or not np.all(np.isfinite(n_k.astype(float))) or np.any(n_k < 0) \
                or np.any(n_k != np.round(n_k)):
            raise InputError(f"pots_written: need one integer count >= 0 per settling time ({ts.size}), got shape "
                             f"{n_k.shape}")
        n_k = n_k.astype(int)
    else:
        n = it.n_pots if pots_written is None else int(pots_written)
        if n < 0:
            raise InputError(f"pots_written {pots_written!r}: must be >= 0")
        n_k = np.full(ts.size, n)
    extra = {}
    if rounds:
        from circuitqp.board.model import BoardConfig
        c = cfg or BoardConfig()
        mcu = MCU()
        ops = refine_round_ops(c.n_rows, 4)
        extra = {"dac": rounds * it.dac, "adc": rounds * it.adc,
                 "arithmetic": rounds * (ops["mac"] * mcu.cycles_mac + ops["div"] * mcu.cycles_div) / mcu.f_clk}
    if per_step:
        with np.errstate(invalid="ignore"):
            tot = (it.arithmetic + it.circuit_params + n_k * it.digipot_per_write + it.dac + it.adc + ts
                   + sum(extra.values()) + rounds * ts)
        order = np.argsort(tot, kind="stable")
        k = int(order[int(np.ceil(quantile * (ts.size - 1)))])
        settle, n = float(ts[k]), int(n_k[k])
    else:
        k = None
        settle, n = float(np.quantile(ts, quantile, method="higher")), int(n_k[0])
    parts = {"arithmetic": it.arithmetic, "circuit_params": it.circuit_params,
             "digipot": n * it.digipot_per_write, "dac": it.dac, "settle": settle, "adc": it.adc}
    if rounds:
        parts.update(round_dac=extra["dac"], round_settle=rounds * settle, round_adc=extra["adc"],
                     round_arithmetic=extra["arithmetic"])
    parts["total"] = sum(parts.values())
    if per_step:
        parts["quantile_step"] = k
        parts["pots_written"] = n
    return parts


def highest_safe_rate(budget: dict, rates=STANDARD_RATES_HZ) -> float | None:
    """Largest standard loop rate [Hz] whose period holds the budget's total, or None."""
    for r in rates:
        if 1.0 / r >= budget["total"]:
            return r
    return None


def table_i_board(settling_s, cfg=None, quantile: float = 0.95, rounds: int = 0, pots_written=None) -> dict:
    """Table I's hybrid row from the board simulation: time [ms], loop rate [Hz], max rate, breakdown [ms],
    the paper's 0.6 ms for comparison (``rounds``: extra refinement rounds; ``pots_written``: rheostats written
    per step, None = all every step: :func:`hybrid_budget`)."""
    b = hybrid_budget(settling_s, cfg, quantile, pots_written=pots_written, rounds=rounds)
    idx = {k: b.pop(k) for k in ("quantile_step", "pots_written") if k in b}
    fin = bool(np.isfinite(b["total"]))
    return {"method": "Hybrid (board simulation)", "time_ms": b["total"] * 1e3 if fin else None,
            "loop_hz": highest_safe_rate(b), "max_hz": 1.0 / b["total"] if fin else 0.0,
            "breakdown_ms": {k: (v * 1e3 if np.isfinite(v) else None) for k, v in b.items()}, **idx,
            "paper_ms": PAPER_HYBRID_S * 1e3, "quantile": quantile, "rounds": int(rounds),
            "note": None if fin else "the settling quantile did not settle within the sample instant"}


def table_i_from_board(settling_s, config=None, quantile: float = 0.95, rounds: int = 0, pots_written=None) -> dict:
    """Table I's hybrid row from a board simulation: ``settling_s`` (array of s, None/NaN = not settled) of the
    board (``circuitqp.board``, e.g. the per-step settling times of a flight), ``config`` its BoardConfig;
    time [ms] = arithmetic + circuit parameters + digipot SPI + DAC I2C + the settling + ADC (+ the ``rounds``
    extra refinement rounds), the loop rate it supports and the paper's 0.6 ms (:func:`table_i_board`).
    ``pots_written`` (one count per step, e.g. a flight's: the rheostats whose code changed): the SPI time of
    each step counts its own writes and the row is the ``quantile`` of the per-step times; None: all rheostats
    every step plus the settling ``quantile``."""
    return table_i_board(settling_s, config, quantile, rounds=rounds, pots_written=pots_written)
