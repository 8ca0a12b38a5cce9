"""A fixed MAV safety-filter board, as it would be built, and its per-step operation.

Topology (fixed; ``board_template``): the transformed array of the CLF-CBF-QP in the variables
x = [mu_qp (3), delta] (diagonal Hessian h (4,), rows A x <= b), each variable x_j on two nets z_j = +k_j x_j and
zn_j = -k_j x_j (k_j [V per unit] fixed per board, ``BoardConfig.k``):

* dynamic rows d = 0..K (K CBF rows, then the CLF row; coefficients change every step): one MCP4251 rheostat
  channel from each of z_j and zn_j to the row node ``c<d>`` (``RS<d>_z<j>``, ``RS<d>_zn<j>``; the channel on the
  side of sign(a_dj) carries g = alpha_d |a_dj| / k_j, the other is disconnected through TCON), a row diode
  ``c<d> -> m<d>``, an op-amp NIC of -G_d (G_d = sum of the row's star conductances; its set resistor ``RN<d>_Z``
  is a rheostat too) from ``m<d>`` to the DAC node ``s<d>``, and the DAC channel ``VIN<d>`` = alpha_d b_d / G_d;
* box rows (x_j <= ub_j, -x_j <= -lb_j, -delta <= 0): one fixed resistor, diode, fixed NIC, DAC channel (b changes
  with mu_d every step);
* mirror rows j: fixed resistors z_j -> c, zn_j -> c and a fixed NIC of -2 g_m to ground (zn_j = -z_j);
* cross pairs j < l (rheostats) cancel the off-diagonal natural Hessian of the dynamic rows' stars: ``RX<j><l>_s*``
  (z_j-z_l and zn_j-zn_l) for a negative entry, ``RX<j><l>_a*`` (z_j-zn_l and zn_j-z_l) for a positive one;
* ground rheostats ``RB_z<j>``, ``RB_zn<j>`` set the diagonal to kappa h_j / k_j^2 (kappa chosen per step).

The firmware map (:meth:`Firmware.program`, the MCU's eqs. (8)-(10) for this array, closed form, no circuit
solve) turns (h, A, b) into digipot and DAC codes; it knows nominal parts and calibrated rheostat end-to-end
resistances, never the drawn tolerances. The board (:class:`Board`) draws its part tolerances once (seeded),
realizes the op-amp NICs and parasitics of ``circuitqp.realize.REFERENCE`` once, builds one MNA
(:class:`circuitqp.sim.mna.Circuit`) and per step only restamps the changed rheostat values and steps the DAC
sources, then integrates FROM THE PREVIOUS STEP'S STATE until the ADC nets settle to one ADC LSB (or the ADC sample
instant), and samples the ADC there.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from circuitqp.board.parts import DAC7578, MCP4251, STM32F405_ADC, ADCPart, DACPart, DigipotPart
from circuitqp.errors import InputError, SimulationError
from circuitqp.netlist.ir import GROUND, Component, Netlist, Readout

N_VAR = 4
OPEN = 1e15                     # a TCON-disconnected rheostat (ohm; the IR needs a finite value)
DIODE_MODEL = ("DQP", {"IS": 1e-12, "N": 1e-7})


_BLAS = []


def _blas_libs() -> list:
    """(get, set) thread-count functions of the loaded OpenBLAS libraries, looked up once per process
    (``circuitqp.sim.transient.blas_threads`` reads /proc/self/maps on every entry, 6 ms here)."""
    if not _BLAS:
        from circuitqp.sim.transient import blas_threads
        _BLAS.append(blas_threads._libs())
    return _BLAS[0]


class _GiveUp(Exception):
    """Internal: the board's closed-form event path cannot decide a step (the general engine takes it)."""


class BoardError(InputError):
    """Bad board configuration or a QP the board cannot take (shape, non-diagonal Hessian, delta coefficient)."""


def _auto_comp():
    """The REFERENCE board's ``nic_comp``: C_Z auto with REFERENCE's excess (AutoComp)."""
    from circuitqp.realize import REFERENCE, AutoComp
    return AutoComp(REFERENCE.get("nic_comp_excess", AutoComp().excess))


@dataclass(frozen=True)
class BoardConfig:
    """Fixed design of one board.

    ranges (3,) [m/s^2]: mu_qp full ranges (acceleration-box widths); h_design (4,): the filter's fixed Hessian
    diagonal (Fig. 5: H_qp = (10, 10, 1), rho = 0.01) that sets delta's scale and the mirror resistors;
    v_signal [V]: node voltage of a full-range mu_qp (k_j = v_signal / range_j); r_box [ohm]: box-row star
    resistors; r_mirror [ohm]: mirror-row stars of the variable with the smallest h/k^2 (see ``g_mirror``); tol: fixed-resistor tolerance (fraction, uniform); nic_tol: NIC feedback resistors (0.1 % parts);
    cal_tol: residual of the firmware's rheostat R_AB calibration; wiper_tol: wiper-resistance spread (the firmware
    assumes the typical value); nic_ratio_dyn: R1/R2 of the dynamic rows' NICs (R_Z = ratio / G on ``nic_pot``);
    diodes: "keep" (near-ideal row diodes) or "superdiode"; part: op-amp; c_*: parasitics [F]; nic_comp: F across
    every NIC's R2, or ``circuitqp.realize.AutoComp`` / "auto" (C_Z across each NIC's set resistor; an AutoComp
    without ``digipot_ratio`` gets ``nic_ratio_dyn`` when the board is realized, see :meth:`comp`);
    v_source_max [V]: the firmware clamps row sources (DAC values) to +-v_source_max, inside the op-amps' linear
    output range (a row source at the rail saturates its NIC even when the row does not conduct);
    nic_margin_fixed: margin of the box rows' NICs; nic_margin_mirror: margin of the mirror rows' NICs (negative =
    stronger: a mirror NIC cancels its two star resistors, whose far ends are held by the low ground rheostats of
    the variable, so its DC headroom is near zero and a 1 % resistor error makes it unstable; -5 % restores it at
    the price of a common-mode error 2 * margin * V(c); the C_Z compensation of :meth:`reference` needs none).

    The defaults are the fast REFERENCE board (:meth:`reference`, the same board as
    ``circuitqp.board.design.board_config()``: ADA4807, C_Z auto, box stars 10 kohm, mirror stars 40 kohm, no
    mirror margin); :meth:`previous` is the board until 2026-12-18 (``circuitqp.realize.PREVIOUS_REFERENCE``:
    OPA2365, 1 nF across R2, box stars 30 kohm, mirror stars 20 kohm, mirror -5 %) (docs/board.md, "Which board
    flies")."""

    ranges: tuple = (17.0, 17.0, 22.0)
    n_obstacles: int = 4
    h_design: tuple = (10.0, 10.0, 1.0, 0.01)
    v_signal: float = 1.2
    r_box: float = 10e3
    r_mirror: float = 40e3
    tol: float = 0.01
    nic_tol: float = 0.001
    cal_tol: float = 0.001
    wiper_tol: float = 0.2
    nic_ratio_dyn: float = 0.3
    pot: DigipotPart = MCP4251
    nic_pot: DigipotPart = field(default_factory=lambda: replace(MCP4251, part="MCP4251-103", r_ab=10e3))
    dac: DACPart = DAC7578
    adc: ADCPart = STM32F405_ADC
    diodes: str = "keep"
    part: str = "ADA4807"
    nic_comp: object = field(default_factory=_auto_comp)
    v_source_max: float = 2.2
    nic_margin_fixed: float = 0.0
    nic_margin_mirror: float = 0.0
    c_variable: float = 5e-12
    c_row: float = 5e-12
    c_nic: float = 2e-12
    kappa_margin: float = 0.05

    def __post_init__(self):
        r = np.asarray(self.ranges, float)
        if r.shape != (3,) or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise BoardError(f"board: ranges must be 3 positive numbers [m/s^2], got {self.ranges!r}")
        if not (isinstance(self.n_obstacles, (int, np.integer)) and 0 <= self.n_obstacles <= 64):
            raise BoardError(f"board: n_obstacles = {self.n_obstacles!r} must be an integer in 0..64")
        hd = np.asarray(self.h_design, float)
        if hd.shape != (N_VAR,) or not np.all(np.isfinite(hd)) or np.any(hd <= 0):
            raise BoardError(f"board: h_design must be {N_VAR} positive Hessian entries, got {self.h_design!r}")
        for nm in ("r_mirror", "v_signal", "r_box", "nic_ratio_dyn"):
            v = getattr(self, nm)
            if not (np.isfinite(v) and v > 0):
                raise BoardError(f"board: {nm} = {v!r} must be a positive number")
        for nm in ("tol", "nic_tol", "cal_tol", "wiper_tol"):
            v = getattr(self, nm)
            if not (np.isfinite(v) and 0 <= v < 0.5):
                raise BoardError(f"board: {nm} = {v!r} must be a fraction in [0, 0.5)")
        if self.diodes not in ("keep", "superdiode"):
            raise BoardError(f"board: diodes = {self.diodes!r}; use 'keep' or 'superdiode'")
        if self.v_signal > 0.95 * max(abs(self.adc.v_min), abs(self.adc.v_max)):
            raise BoardError(f"board: v_signal {self.v_signal} V does not fit the ADC window")
        from circuitqp.realize import AutoComp
        if isinstance(self.nic_comp, str):
            if self.nic_comp != "auto":
                raise BoardError(f"board: nic_comp {self.nic_comp!r}: use a capacitance in F, 'auto' or an AutoComp")
        elif not isinstance(self.nic_comp, AutoComp) and not (
                isinstance(self.nic_comp, (int, float)) and np.isfinite(self.nic_comp) and self.nic_comp >= 0):
            raise BoardError(f"board: nic_comp {self.nic_comp!r} must be >= 0 F, 'auto' or an AutoComp")
        if not (np.isfinite(self.nic_margin_mirror) and abs(self.nic_margin_mirror) < 0.5):
            raise BoardError(f"board: nic_margin_mirror {self.nic_margin_mirror!r} must be in (-0.5, 0.5)")

    @classmethod
    def previous(cls, **overrides) -> "BoardConfig":
        """The board until 2026-12-18 (``circuitqp.realize.PREVIOUS_REFERENCE``): OPA2365, 1 nF across every NIC's
        R2, box stars 30 kohm, mirror stars 20 kohm, mirror NICs 5 % stronger; ``overrides``: other fields."""
        kw = dict(part="OPA2365", nic_comp=1e-9, r_box=30e3, r_mirror=20e3, nic_margin_mirror=-0.05)
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def reference(cls, **overrides) -> "BoardConfig":
        """The fast board of ``circuitqp.realize.REFERENCE`` (= ``circuitqp.board.design.board_config()``):
        ADA4807, C_Z auto across each NIC's set resistor (AutoComp, REFERENCE's excess; the rheostat NICs sized
        for ``nic_ratio_dyn``), box stars 10 kohm, mirror stars 40 kohm, no mirror margin; ``overrides``: other
        fields."""
        kw = dict(part="ADA4807", nic_comp=_auto_comp(), r_box=10e3, r_mirror=40e3, nic_margin_mirror=0.0)
        kw.update(overrides)
        return cls(**kw)

    @property
    def comp(self):
        """The ``nic_comp`` the board is realized with: a capacitance (F) as given, "auto" / an AutoComp without
        ``digipot_ratio`` completed with ``digipot_ratio = nic_ratio_dyn`` (the rheostat NICs' R1/R2)."""
        from circuitqp.realize import AutoComp
        c = AutoComp() if isinstance(self.nic_comp, str) else self.nic_comp
        if isinstance(c, AutoComp) and c.digipot_ratio is None:
            c = replace(c, digipot_ratio=float(self.nic_ratio_dyn))
        return c

    @property
    def k(self) -> np.ndarray:
        """Volts per unit of each variable (4,): v_signal / range for mu_qp; delta's scale makes its node
        conductance per unit kappa, h_3 / k_3^2, equal to the smallest of the mu_qp ones (so no variable forces a
        large kappa, i.e. low ground rheostats, on the others)."""
        km = self.v_signal / np.asarray(self.ranges, float)
        h = np.asarray(self.h_design, float)
        c = float(np.min(h[:3] / km ** 2))
        return np.concatenate([km, [math.sqrt(h[3] / c)]])

    @property
    def g_mirror(self) -> np.ndarray:
        """Mirror-row star conductances (4,) [S]: 1 / r_mirror for the variables with the smallest h / k^2,
        scaled with h_j / k_j^2 for the others (each mirror NIC keeps the same DC headroom)."""
        hk = np.asarray(self.h_design, float) / self.k ** 2
        return hk / hk.min() / self.r_mirror

    @property
    def n_dyn(self) -> int:
        return self.n_obstacles + 1

    @property
    def n_rows(self) -> int:
        return self.n_dyn + 7 + N_VAR


BOX_ROWS = ((0, +1), (0, -1), (1, +1), (1, -1), (2, +1), (2, -1), (3, -1))   # (variable, sign), FilterData order
PAIRS = tuple((j, l) for j in range(N_VAR) for l in range(j + 1, N_VAR))


def _side(sign: int) -> str:
    return "z" if sign > 0 else "zn"


def pot_names(cfg: BoardConfig) -> list:
    """Names of every rheostat channel of the board, in a fixed order."""
    out = []
    for d in range(cfg.n_dyn):
        out += [f"RS{d}_{s}{j}" for j in range(N_VAR) for s in ("z", "zn")]
    out += [f"RN{d}_Z" for d in range(cfg.n_dyn)]
    for j, l in PAIRS:
        out += [f"RX{j}{l}_s0", f"RX{j}{l}_s1", f"RX{j}{l}_a0", f"RX{j}{l}_a1"]
    out += [f"RB_{s}{j}" for j in range(N_VAR) for s in ("z", "zn")]
    return out


def dac_names(cfg: BoardConfig) -> list:
    return [f"VIN{i}" for i in range(cfg.n_dyn + 7)]


def board_template(cfg: BoardConfig) -> Netlist:
    """The ideal board netlist (IR) with every element of the fixed topology; rheostats carry
    ``meta["digipot"] = True`` and start open (TCON disconnected) except the NIC set resistors, DAC sources start at
    0 V. Negative resistors are ``G a b a b -g`` (``role="negres"``) as ``circuitqp.realize`` expects."""
    nl = Netlist(title=f"circuitqp MAV filter board ({cfg.n_obstacles} obstacles)")
    nl.models[DIODE_MODEL[0]] = ("D", dict(DIODE_MODEL[1]))
    k = cfg.k
    g_open = 1e-9                  # placeholder conductance of the NIC before the first program
    row = 0
    for d in range(cfg.n_dyn):
        for j in range(N_VAR):
            for s in ("z", "zn"):
                nl.add(Component("R", f"RS{d}_{s}{j}", (f"c{row}", f"{s}{j}"), OPEN, role="star",
                                 meta={"row": row, "node": f"{s}{j}", "digipot": True}))
        nl.add(Component("D", f"DR{row}", (f"c{row}", f"m{row}"), None, model=DIODE_MODEL[0], role="diode",
                         meta={"row": row}))
        nl.add(Component("G", f"GN{row}", (f"m{row}", f"s{row}", f"m{row}", f"s{row}"), -g_open, role="negres",
                         meta={"row": row, "digipot": True, "nic_ratio": cfg.nic_ratio_dyn}))
        nl.add(Component("V", f"VIN{row}", (f"s{row}", GROUND), 0.0, role="rowsrc", meta={"row": row}))
        row += 1
    for j, sg in BOX_ROWS:
        node = f"{_side(sg)}{j}"
        nl.add(Component("R", f"RS{row}_{node}", (f"c{row}", node), cfg.r_box, role="star",
                         meta={"row": row, "node": node}))
        nl.add(Component("D", f"DR{row}", (f"c{row}", f"m{row}"), None, model=DIODE_MODEL[0], role="diode",
                         meta={"row": row}))
        nl.add(Component("G", f"GN{row}", (f"m{row}", f"s{row}", f"m{row}", f"s{row}"), -1.0 / cfg.r_box,
                         role="negres", meta={"row": row}))
        nl.add(Component("V", f"VIN{row}", (f"s{row}", GROUND), 0.0, role="rowsrc", meta={"row": row}))
        row += 1
    for j in range(N_VAR):
        for s in ("z", "zn"):
            nl.add(Component("R", f"RM{j}_{s}", (f"c{row}", f"{s}{j}"), 1.0 / cfg.g_mirror[j], role="star",
                             meta={"row": row, "node": f"{s}{j}"}))
        nl.add(Component("G", f"GN{row}", (f"c{row}", GROUND, f"c{row}", GROUND), -2.0 * cfg.g_mirror[j],
                         role="negres", meta={"row": row}))
        row += 1
    for j, l in PAIRS:
        nl.add(Component("R", f"RX{j}{l}_s0", (f"z{j}", f"z{l}"), OPEN, role="cross", meta={"digipot": True}))
        nl.add(Component("R", f"RX{j}{l}_s1", (f"zn{j}", f"zn{l}"), OPEN, role="cross", meta={"digipot": True}))
        nl.add(Component("R", f"RX{j}{l}_a0", (f"z{j}", f"zn{l}"), OPEN, role="cross", meta={"digipot": True}))
        nl.add(Component("R", f"RX{j}{l}_a1", (f"zn{j}", f"z{l}"), OPEN, role="cross", meta={"digipot": True}))
    for j in range(N_VAR):
        for s in ("z", "zn"):
            nl.add(Component("R", f"RB_{s}{j}", (f"{s}{j}", GROUND), 1.0 / (cfg.h_design[j] / k[j] ** 2 * 1e-7),
                             role="ground", meta={"digipot": True}))
    nodes = [f"z{j}" for j in range(N_VAR)] + [f"zn{j}" for j in range(N_VAR)]
    M = np.zeros((N_VAR, 2 * N_VAR))
    for j in range(N_VAR):
        M[j, j] = 0.5 / k[j]
        M[j, N_VAR + j] = -0.5 / k[j]
    nl.readout = Readout(nodes, M, np.zeros(N_VAR))
    for n in nodes:
        nl.meta.setdefault("net_class", {})[n] = "variable"
    return nl


# ============================================================================================================
@dataclass
class Program:
    """One step's settings: rheostat ``codes`` (n_pots,) int in :func:`pot_names` order (-1 = open), DAC codes
    ``dac`` (rows,) in :func:`dac_names` order, the firmware's kappa, ``clamped`` row indices whose DAC value hit
    the window, and ``key`` (bytes of the codes: equal keys = the same circuit matrices)."""

    codes: np.ndarray
    dac: np.ndarray
    kappa: float
    clamped: list
    key: bytes

    def code_dict(self, names) -> dict:
        return {n: int(c) for n, c in zip(names, self.codes)}


class Firmware:
    """Closed-form map (h, A, b) -> codes for a :class:`BoardConfig` (the MCU's circuit-parameter computation;
    compiled kernel :func:`circuitqp.board.kernels.firmware_map`).

    Dynamic row d: alpha_d is the candidate (largest conductance at R = R_W + f R_AB, f in ``ALPHA_TARGETS``) with
    the smallest relative quantization error of its stars plus its NIC set resistor; the NIC realizes the row's
    quantized conductance sum; cross rheostats cancel the stars' off-diagonal natural Hessian; kappa is the
    smallest (times 1 + kappa_margin) that keeps every ground conductance >= 2 / R_AB; DAC values alpha b / G
    (dynamic rows) and b k_j (box rows), clamped to the DAC window (``clamped``).
    ``r_ab_cal`` {pot name: ohm}: the calibrated end-to-end resistances (nominal when None)."""

    ALPHA_TARGETS = (1.0, 0.7, 0.5, 0.35, 0.25, 0.18, 0.125, 0.09, 0.0625)

    def __init__(self, cfg: BoardConfig, r_ab_cal: dict | None = None):
        self.cfg = cfg
        self.names = pot_names(cfg)
        self.idx = {n: i for i, n in enumerate(self.names)}
        nom = np.array([cfg.nic_pot.r_ab if n.startswith("RN") else cfg.pot.r_ab for n in self.names])
        if r_ab_cal is not None:
            nom = np.array([float(r_ab_cal.get(n, v)) for n, v in zip(self.names, nom)])
        self.r_ab = nom
        self.k = cfg.k
        self.g_m = cfg.g_mirror
        self.dac_lsb = (cfg.dac.v_max - cfg.dac.v_min) / 2 ** cfg.dac.bits
        nd = cfg.n_dyn
        self._star = np.array([[[self.idx[f"RS{d}_{s}{j}"] for s in ("z", "zn")] for j in range(N_VAR)]
                               for d in range(nd)], np.int64)           # (nd, 4, 2)
        self._nic = np.array([self.idx[f"RN{d}_Z"] for d in range(nd)], np.int64)
        self._cross = np.array([[self.idx[f"RX{j}{l}_{t}"] for t in ("s0", "s1", "a0", "a1")] for j, l in PAIRS],
                               np.int64)
        self._ground = np.array([[self.idx[f"RB_{s}{j}"] for s in ("z", "zn")] for j in range(N_VAR)], np.int64)
        self._pairs = np.array(PAIRS, np.int64)
        self._box_j = np.array([j for j, _ in BOX_ROWS], np.int64)
        self._alphas = np.array(self.ALPHA_TARGETS, float)

    def program(self, h, A, b) -> Program:
        """Codes for the QP min 1/2 x' diag(h) x s.t. A x <= b (rows: K+1 dynamic, then the 7 box rows in
        FilterData order; h (4,) > 0). Raises BoardError for a shape the board does not have or a row it cannot
        set."""
        from circuitqp.board.kernels import firmware_map
        cfg = self.cfg
        nd = cfg.n_dyn
        h = np.ascontiguousarray(h, dtype=float)
        A = np.ascontiguousarray(A, dtype=float)
        b = np.ascontiguousarray(b, dtype=float)
        if h.shape != (N_VAR,) or A.shape != (nd + 7, N_VAR) or b.shape != (nd + 7,):
            raise BoardError(f"board: expected h (4,), A ({nd + 7}, 4), b ({nd + 7},); got {h.shape}, {A.shape}, "
                             f"{b.shape}")
        if not (np.all(np.isfinite(h)) and np.all(h > 0) and np.all(np.isfinite(A))):
            raise BoardError("board: h must be positive and A finite")
        codes = np.empty(len(self.names), np.int64)
        dac = np.empty(nd + 7, np.int64)
        clamped = np.zeros(nd + 7, np.bool_)
        pot, npot = cfg.pot, cfg.nic_pot
        kappa, status = firmware_map(h, A, b, self.k, nd, self.r_ab, pot.r_wiper, pot.steps, pot.r_ab,
                                     npot.r_wiper, npot.steps, cfg.nic_ratio_dyn, self.g_m, self._star, self._nic,
                                     self._cross, self._ground, self._pairs, self._box_j, self._alphas,
                                     cfg.kappa_margin, cfg.dac.v_min, cfg.dac.v_max, cfg.dac.bits,
                                     -cfg.v_source_max, cfg.v_source_max, codes, dac, clamped)
        if 1 <= status <= 1000:
            raise BoardError(f"board: dynamic row {status - 1} has no coefficient")
        if status > 1000:
            raise BoardError(f"board: dynamic row {status - 1001} has no rheostat setting whose NIC set resistor "
                             "is in range")
        return Program(codes=codes, dac=dac, kappa=float(kappa), clamped=np.flatnonzero(clamped).tolist(),
                       key=codes.tobytes())

    def dac_volts(self, code) -> float:
        return self.cfg.dac.v_min + code * self.dac_lsb


# ============================================================================================================
@dataclass
class PartDraw:
    """Tolerances of one board, drawn once: rheostat R_AB and wiper (ohm) per channel, the firmware's calibrated
    R_AB, and multiplicative factors of every fixed resistor by name."""

    r_ab: dict
    r_wiper: dict
    r_ab_cal: dict
    factors: dict
    seed: int


def draw_parts(cfg: BoardConfig, realized: Netlist, seed: int) -> PartDraw:
    """Tolerance draw of one board from ``numpy.random.default_rng(seed)`` (uniform within each tolerance), in a
    fixed element order, so a board is reproducible from its seed."""
    rng = np.random.default_rng(seed)
    names = pot_names(cfg)
    r_ab, r_w, cal = {}, {}, {}
    for n in names:
        part = cfg.nic_pot if n.startswith("RN") else cfg.pot
        r_ab[n] = part.r_ab * (1 + rng.uniform(-part.r_ab_tol, part.r_ab_tol))
        r_w[n] = part.r_wiper * (1 + rng.uniform(-cfg.wiper_tol, cfg.wiper_tol))
        cal[n] = r_ab[n] * (1 + rng.uniform(-cfg.cal_tol, cfg.cal_tol))
    pots = set(names)
    factors = {}
    for c in realized.components:
        if c.kind != "R" or c.name in pots or c.role not in ("star", "nic", "superdiode"):
            continue
        t = cfg.nic_tol if c.role == "nic" and not c.name.endswith("_Z") else cfg.tol
        factors[c.name] = 1.0 + rng.uniform(-t, t)
    return PartDraw(r_ab=r_ab, r_wiper=r_w, r_ab_cal=cal, factors=factors, seed=int(seed))


def realize_board(cfg: BoardConfig) -> Netlist:
    """The board's realized netlist (op-amp NICs, optional superdiodes, REFERENCE parasitics) with the
    template's placeholder values. NIC elements of row d are ``RN<d>_Z``, ``RN<d>_1``, ``RN<d>_2`` (+ op-amp)."""
    from circuitqp import realize as rz
    par = rz.Parasitics(c_variable=cfg.c_variable, c_row=cfg.c_row, c_nic=cfg.c_nic)
    margins = {r: cfg.nic_margin_fixed for r in range(cfg.n_dyn + 7)}
    margins.update({cfg.n_dyn + 7 + j: cfg.nic_margin_mirror for j in range(N_VAR)})
    nl = rz.realize(board_template(cfg), "opamp", part=cfg.part, nic_comp=cfg.comp,
                    nic_margin=margins, diodes=cfg.diodes, parasitics=par)
    r2 = nl.meta["realization"]["nic_r2"]
    for d in range(cfg.n_dyn):
        nl[f"RN{d}_1"].value = cfg.nic_ratio_dyn * r2
        nl[f"RN{d}_Z"].meta["digipot"] = True
    return nl


class Board:
    """One built board (seeded part draw) with its persistent MNA. See the module docstring.

    ``program(h, A, b)`` computes the codes, ``apply(prog)`` restamps the circuit (only changed values),
    ``step(h, A, b, t_sample)`` does both and integrates from the previous state."""

    def __init__(self, cfg: BoardConfig | None = None, seed: int = 0, window_s: float = 20e-6,
                 points_per_window: int = 80, cache_size: int = 256, fast: bool = True):
        from circuitqp.sim.mna import Circuit
        self.cfg = cfg or BoardConfig()
        self.seed = int(seed)
        self.nominal = realize_board(self.cfg)
        self.parts = draw_parts(self.cfg, self.nominal, self.seed)
        self.fw = Firmware(self.cfg, self.parts.r_ab_cal)
        self.pot_names = self.fw.names
        self._rw = np.array([self.parts.r_wiper[n] for n in self.pot_names])
        self._rab = np.array([self.parts.r_ab[n] for n in self.pot_names])
        self._steps = np.array([(self.cfg.nic_pot if n.startswith("RN") else self.cfg.pot).steps
                                for n in self.pot_names], float)
        nl = self.netlist_for(None)
        self.netlist = nl
        self.ckt = Circuit(nl)
        self.window_s = float(window_s)
        self.fast = bool(fast)
        self._blas_set = False
        self.points = int(points_per_window)
        self.cache_size = int(cache_size)
        self._models = {}
        self._codes = None
        self._param = {}                   # diode-state tuple -> affine reduction in the rheostat conductances
        self.parametric = True
        self.eigen_update = True
        self._pot_g = np.full(len(self.pot_names), np.nan)     # stamped rheostat conductances (S)
        dn = dac_names(self.cfg)
        self._dac_dev = [self.ckt.device(n) for n in dn]
        self._dac_src = np.array([self.ckt._src_index[id(d)][0] for d in self._dac_dev], int)
        self._dac_v = np.zeros(len(dn))
        self._ramped = set()
        self._pot_dev = [self.ckt.device(n) for n in self.pot_names]
        self._w_static = np.array([wv.value(1.0) for wv in self.ckt.waves])
        ro = nl.readout
        self._ro_rows = np.array([self.ckt.names.index(n) for n in ro.nodes], int)
        self._ro_M = np.asarray(ro.matrix, float)
        self.x = None
        self.counters = {"steps": 0, "model_hits": 0, "model_misses": 0, "restamped": 0, "windows": 0,
                         "unsettled": 0, "unstable": 0}

    # ---------------------------------------------------------------------------------------------- values
    def pot_value(self, name: str, code: int) -> float:
        """Actual resistance (ohm) of rheostat ``name`` at ``code`` on this board (OPEN when disconnected)."""
        if code < 0:
            return OPEN
        part = self.cfg.nic_pot if name.startswith("RN") else self.cfg.pot
        return self.parts.r_wiper[name] + self.parts.r_ab[name] * code / part.steps

    def pot_values(self, codes: np.ndarray, idx=None) -> np.ndarray:
        """Actual resistances (ohm) of rheostats ``idx`` (default all, :func:`pot_names` order) at ``codes``
        (OPEN where code < 0)."""
        codes = np.asarray(codes)
        idx = slice(None) if idx is None else idx
        r = self._rw[idx] + self._rab[idx] * np.maximum(codes, 0) / self._steps[idx]
        return np.where(codes < 0, OPEN, r)

    def values_for(self, prog: Program | None) -> dict:
        """{realized element name: value} of every programmable element (rheostats in ohm, DAC in V)."""
        dn = dac_names(self.cfg)
        if prog is None:
            codes = np.array([128 if n.startswith("RN") else -1 for n in self.pot_names])
            vals = np.zeros(len(dn))
        else:
            codes = prog.codes
            vals = self.fw.dac_volts(np.asarray(prog.dac, float))
        out = dict(zip(self.pot_names, self.pot_values(codes).tolist()))
        out.update(zip(dn, np.asarray(vals, float).tolist()))
        return out

    def netlist_for(self, prog: Program | None) -> Netlist:
        """A freshly realized netlist of this board with ``prog``'s settings (tolerances applied), as a reference
        for the restamped circuit."""
        nl = self.nominal.copy()
        for name, f in self.parts.factors.items():
            nl[name].value = nl[name].value * f
        for name, v in self.values_for(prog).items():
            nl[name].value = v
        return nl

    # ---------------------------------------------------------------------------------------------- per step
    def program(self, h, A, b) -> Program:
        return self.fw.program(h, A, b)

    def apply(self, prog: Program) -> None:
        """Restamp the rheostats whose code changed (one restamp of G) and set the DAC sources to step from their
        present value to the new one at t = 0 (1 ns ramp, the DAC's LDAC update)."""
        from circuitqp.netlist.waveforms import PWL
        ckt = self.ckt
        codes = np.asarray(prog.codes)
        ch = np.arange(codes.size) if self._codes is None else np.flatnonzero(codes != self._codes)
        if ch.size:
            vals = self.pot_values(codes[ch], ch)
            devs = [self._pot_dev[i] for i in ch]
            for d, v in zip(devs, vals.tolist()):
                d.set_value(v)
            ckt.restamp(devs)
            self._pot_g[ch] = 1.0 / vals
            self.counters["restamped"] += int(ch.size)
        self._codes = codes.copy()
        v1s = self.fw.dac_volts(np.asarray(prog.dac, float))
        for i in np.flatnonzero(v1s != self._dac_v):
            v0, v1 = float(self._dac_v[i]), float(v1s[i])
            d = self._dac_dev[i]
            w = PWL([(0.0, v0), (1e-9, v1)])
            d.wave = w
            d.value = v1
            ckt.waves[self._dac_src[i]] = w
            self._ramped.add(int(i))
        self._dac_v = v1s.copy()

    def _hold_sources(self) -> None:
        """Replace the DAC ramps by their final DC values (after a step)."""
        ckt = self.ckt
        for i in self._ramped:
            d = self._dac_dev[i]
            d.set_value(float(self._dac_v[i]))
            ckt.waves[self._dac_src[i]] = d.wave
        self._ramped = set()

    def source_values(self) -> np.ndarray:
        """Source values w (m,) after the present DAC ramps (the final DC values)."""
        w = self._w_static.copy()
        w[self._dac_src] = self._dac_v
        return w

    # ---------------------------------------------------------------------------------------------- reduction
    _FIELDS = ("A", "B", "Bd", "Oy", "Ow", "Od", "Odd")
    AFFINE_RTOL = 1e-9

    def _reduced(self, states):
        """Reduced model (``circuitqp.sim.mna.Reduced``) of the present circuit in the diode-state set ``states``
        (already set on the circuit). For a fixed state set every field (A, B, Bd, Oy, Ow, Od, Odd) is an affine
        function of the rheostat conductances g (S): a rheostat joins two capacitive nets, so its conductance enters
        the dynamic rows and the reconstructed branch currents linearly and never the algebraic block. Per state set
        the board keeps a reference reduction at g_ref and, per rheostat k that has moved, the exact derivative
        dF/dg_k (two extra reductions with g_k + delta and g_k + 2 delta: affinity checked to AFFINE_RTOL); a new
        code set then costs F(g_ref) + sum_k (g_k - g_ref_k) dF/dg_k instead of a reduction. A state set whose
        fields are not affine in some g_k (or whose coordinates move) is reduced exactly at every code set."""
        ckt = self.ckt
        if not self.parametric:
            return ckt.reduce()
        g = self._pot_g
        ps = self._param.get(states)
        if ps is None:
            red = ckt.reduce()
            self._param[states] = {"g": g.copy(), "red": red, "D": {}, "ok": True}
            self._count("param_bases")
            return red
        if not ps["ok"]:
            return ckt.reduce()
        K = np.flatnonzero(g != ps["g"])
        D = ps["D"]
        missing = [int(k) for k in K if int(k) not in D]
        if missing:
            red = ckt.reduce()                         # exact at the present g: the new reference
            for grp in self._independent_groups(missing, red):
                batch = self._derivatives(grp, red) if len(grp) > 1 else None
                if batch is not None:
                    D.update(batch)
                    continue
                for k in grp:
                    dk = self._derivative(k, red)
                    if dk is None:
                        ps["ok"] = False
                        self._count("param_not_affine")
                        return red
                    D[k] = dk
            # free check of affinity along the way from the old reference (every derivative is known now)
            pred = self._affine(ps["red"], D, K, g[K] - ps["g"][K])
            for f in self._FIELDS:
                a, b = getattr(pred, f), getattr(red, f)
                if a.size and np.abs(a - b).max() > self.AFFINE_RTOL * max(np.abs(b).max(), 1e-300):
                    ps["ok"] = False
                    self._count("param_not_affine")
                    return red
            ps["g"], ps["red"] = g.copy(), red
            self._count("param_rebased")
            return red
        self._count("param_models")
        return self._affine(ps["red"], D, K, g[K] - ps["g"][K])

    def _affine(self, red0, D, K, dg):
        """F(g_ref) + sum_k dg_k dF/dg_k for every field of the reduction ``red0`` (see ``_reduced``)."""
        from circuitqp.sim.mna import Reduced
        out = {}
        for f in self._FIELDS:
            F = getattr(red0, f)
            copied = False
            for k, d in zip(K.tolist(), dg.tolist()):
                ent = D[int(k)].get(f)
                if ent is None:
                    continue
                if not copied:
                    F, copied = F.copy(), True         # fields no rheostat moves are shared (read-only)
                rows, V = ent
                if rows is None:
                    F += d * V
                else:
                    F[rows] += d * V
            out[f] = F
        return Reduced(ysel=red0.ysel, yproj=red0.yproj, info=dict(red0.info), **out)

    def _volt(self, red, k) -> np.ndarray:
        """l_k = a_k^T [Oy | Ow | Od | Odd] (the voltage across rheostat k in the reduced coordinates)."""
        a, b = self._pot_dev[k].idx
        M = np.hstack([red.Oy, red.Ow, red.Od, red.Odd]) if "_OM" not in red.info else red.info["_OM"]
        red.info["_OM"] = M
        return (M[a] if a >= 0 else 0.0) - (M[b] if b >= 0 else 0.0)

    def _independent_groups(self, ks, red) -> list:
        """Split rheostats ``ks`` greedily into groups with linearly independent voltage functionals l_k (a loop
        of rheostats, e.g. a cross pair and its two ground rheostats, makes them dependent), one batched
        derivative reduction each."""
        groups = []
        for k in ks:
            lk = self._volt(red, k)
            for g in groups:
                Lg = np.vstack(g[1] + [lk])
                sv = np.linalg.svd(Lg, compute_uv=False)
                if sv[-1] > 1e-6 * sv[0]:
                    g[0].append(k)
                    g[1].append(lk)
                    break
            else:
                groups.append(([k], [lk]))
        red.info.pop("_OM", None)
        return [g[0] for g in groups]

    def _derivatives(self, ks, red):
        """{k: derivative} (as ``_derivative``) of the rheostats ``ks`` from ONE reduction with all of them
        perturbed: rheostat k's current g_k a_k^T x enters every field through the functional
        l_k = a_k^T [Oy | Ow | Od | Odd] (its voltage), so dF/dg_k = f_k l_k^T and the joint difference
        sum_k delta_k f_k l_k^T is split by least squares on the known l_k. None when the split does not reproduce
        the difference to 1e-10 (dependent functionals) or the coordinates moved (then one reduction each)."""
        ckt = self.ckt
        devs = [self._pot_dev[k] for k in ks]
        r_old = [d.value for d in devs]
        g0 = 1.0 / np.array(r_old)
        delta = np.maximum(g0, 1e-4)
        try:
            for d, g, dl in zip(devs, g0, delta):
                d.set_value(1.0 / (g + dl))
            ckt.restamp(devs)
            r1 = ckt.reduce()
        finally:
            for d, v in zip(devs, r_old):
                d.set_value(v)
            ckt.restamp(devs)
        self._count("param_derivative_reductions")
        if not (np.array_equal(r1.ysel, red.ysel) and np.array_equal(r1.yproj, red.yproj)):
            return None

        def volt(M, dev):
            a, b = dev.idx
            return (M[a] if a >= 0 else 0.0) - (M[b] if b >= 0 else 0.0)

        groups = (("A", "B", "Bd"), ("Oy", "Ow", "Od", "Odd"))
        outs = {k: {} for k in ks}
        for fields in groups:
            src = ("Oy", "Ow", "Od", "Odd")[:len(fields)]
            L = np.array([np.concatenate([np.atleast_1d(volt(getattr(red, f), d)) for f in src]) for d in devs])
            dF = np.hstack([getattr(r1, f) - getattr(red, f) for f in fields])
            if not dF.size or not np.any(dF):
                continue
            sv = np.linalg.svd(L, compute_uv=False)
            if not (sv.size == len(ks) and sv[-1] > 1e-6 * sv[0]):
                return None                                    # (nearly) dependent functionals
            Fm = np.linalg.lstsq(L.T, dF.T, rcond=None)[0].T       # (rows, n): f_k delta_k
            if np.abs(dF - Fm @ L).max() > 1e-10 * np.abs(dF).max():
                return None
            widths = np.cumsum([0] + [getattr(red, f).shape[1] for f in fields])
            for j, k in enumerate(ks):
                fk = Fm[:, j] / delta[j]
                rows = np.flatnonzero(fk != 0.0)
                if not rows.size:
                    continue
                for i, f in enumerate(fields):
                    lk = L[j, widths[i]:widths[i + 1]]
                    if not np.any(lk):
                        continue
                    Dv = np.outer(fk[rows], lk)
                    outs[k][f] = (None, np.outer(fk, lk)) if rows.size > 0.5 * fk.size else (rows, Dv)
        self._count("param_batched", len(ks))
        return outs

    def _derivative(self, k, red):
        """{field: (rows or None, dF/dg_k)} of rheostat k at the present circuit (reduction ``red``) from one
        reduction with g_k + delta (exact for an affine field; ``_reduced`` checks the affinity); None when the
        dynamic coordinates changed."""
        ckt = self.ckt
        dev = self._pot_dev[k]
        r_old = dev.value
        g0 = 1.0 / r_old
        delta = max(g0, 1e-4)
        try:
            dev.set_value(1.0 / (g0 + delta))
            ckt.restamp([dev])
            r1 = ckt.reduce()
        finally:
            dev.set_value(r_old)
            ckt.restamp([dev])
        self._count("param_derivative_reductions")
        if not (np.array_equal(r1.ysel, red.ysel) and np.array_equal(r1.yproj, red.yproj)):
            return None
        out = {}
        for f in self._FIELDS:
            F0, F1 = getattr(red, f), getattr(r1, f)
            if F0.size == 0:
                continue
            Dv = (F1 - F0) / delta
            rows = np.flatnonzero(np.any(Dv != 0.0, axis=1))
            if rows.size:
                out[f] = (None, Dv) if rows.size > 0.5 * Dv.shape[0] else (rows, Dv[rows])
        return out

    EIGEN_KMAX = 5            # rank-1 eigen-updates per model before a fresh eigendecomposition is cheaper
    EIGEN_DEPTH = 32          # chained updates before a fresh eigendecomposition (rounding does not pile up)
    EIGEN_PARENTS = 48        # modal models kept per diode-state set as parents of eigen-updates

    def _rank1(self, ps, k):
        """(u, v) with dA/dg_k = u v^T for rheostat k in state set ``ps`` (None: A does not depend on g_k;
        False: not rank 1)."""
        ent = ps["D"][k]
        uv = ent.get("uv")
        if uv is None:
            a = ent.get("A")
            if a is None:
                uv = ent["uv"] = ()
            else:
                rows, Dv = a
                r = ps["red"].r
                Dd = Dv if rows is None else np.zeros((r, r))
                if rows is not None:
                    Dd[rows] = Dv
                i, j = np.unravel_index(int(np.argmax(np.abs(Dd))), Dd.shape)
                u = Dd[:, j].copy()
                v = Dd[i, :] / Dd[i, j]
                ok = np.abs(Dd - np.outer(u, v)).max() <= 1e-12 * np.abs(Dd).max()
                uv = ent["uv"] = (u, v) if ok else False
        return uv

    def _prepare_modal(self, m) -> None:
        """``_Model.prepare`` of the board's models (also when the event-driven engine asks): a rank-1
        eigen-update from a parent (``_modal_update``) or the eigendecomposition; a modal result becomes a parent
        of its state set."""
        if m.ready:
            return
        if not (self.eigen_update and self._modal_update(m)):
            type(m).prepare(m)
        ps = self._param.get(m.__dict__.get("_board_states"))
        if ps is not None and m.modal and m.r:
            from types import SimpleNamespace
            par = ps.setdefault("parents", [])
            # only what an update needs (the model itself, with its reduction, may leave the code-set cache)
            par.append(SimpleNamespace(r=m.r, lam=m.lam, V=m.V, Vinv=m.Vinv, _board_g=m._board_g,
                                       _board_depth=m.__dict__.get("_board_depth", 0)))
            if len(par) > self.EIGEN_PARENTS:
                del par[0]

    _PROBES: dict = {}

    @classmethod
    def _probe(cls, r: int) -> np.ndarray:
        """Fixed probe vector (r,) of the eigen-update residual check (seeded: runs are reproducible)."""
        z = cls._PROBES.get(r)
        if z is None:
            z = cls._PROBES[r] = np.random.default_rng(12345).uniform(0.5, 1.5, r) * \
                np.exp(2j * np.pi * np.arange(r) / max(r, 1))
        return z

    def _modal_update(self, m) -> bool:
        """Modal form of model ``m`` from a modal model of the same diode-state set (its parent: the one of the
        last EIGEN_PARENTS with the fewest rheostats set differently): the parent's A and m's differ by sum_k dg_k u_k v_k^T over the k rheostats whose code differs (rank 1 each,
        ``_rank1``), so each term is one rank-1 update of the eigendecomposition in the parent's modal coordinates
        (``kernels.secular_rank1``: the roots of the secular equation and explicit right/left eigenvectors).
        Accepted when every root converged and is simple, the eigenvector basis is as well conditioned as
        ``_Model.prepare`` requires, and the residual |A V - V diag(lam)| is at the rounding level of A; else False
        (the caller runs the eigendecomposition)."""
        from circuitqp.board.kernels import secular_rank1
        ps = self._param.get(m.__dict__.get("_board_states"))
        if ps is None or not ps["ok"]:
            return False
        pars = ps.get("parents")
        if not pars:
            return False
        # the parent: the modal model of this state set with the fewest rheostats set differently (the most
        # recent among equals; kappa moves all ground rheostats, and often back to an earlier setting)
        G = np.array([p_._board_g for p_ in pars])
        nd = np.count_nonzero(G != m._board_g[None, :], axis=1)
        i = int(len(pars) - 1 - np.argmin(nd[::-1]))
        par = pars[i]
        if par.r != m.r or par.__dict__.get("_board_depth", 0) >= self.EIGEN_DEPTH:
            return False
        dg = m._board_g - par._board_g
        K = np.flatnonzero(dg)
        if K.size > self.EIGEN_KMAX:
            return False
        lam, V, W = par.lam, par.V, par.Vinv
        r = m.r
        X = np.empty((r, r), complex)
        Y = np.empty((r, r), complex)
        for k in K.tolist():
            if k not in ps["D"]:
                return False
            uv = self._rank1(ps, k)
            if uv is False:
                return False
            if uv == ():
                continue
            u, v = uv
            mu = np.empty(r, complex)
            sv = np.empty(r, complex)
            st, kc = secular_rank1(lam, W @ (dg[k] * u), V.T @ v.astype(complex), 60, X, Y, mu, sv)
            if st != 0 or not kc < 1e6:
                self._count(f"eigen_update_failed_{st}")
                return False
            V = V @ X
            W = (Y / sv[:, None]) @ W
            lam = mu
        # residual on a fixed probe vector z (one O(r^2) product instead of A V): |A V z - V (lam z)| against the
        # rounding level of A times sum_i |z_i| |v_i|
        A = m.red.A
        z = self._probe(r)
        res = np.abs(A @ (V @ z) - V @ (lam * z)).max()
        if not res <= 1e-11 * np.abs(A).max() * float(np.abs(V).max(axis=0) @ np.abs(z)):
            self._count("eigen_update_residual")
            return False
        cond = np.linalg.norm(V, 1) * np.linalg.norm(W, 1)
        if not (np.isfinite(cond) and cond <= 1e8):
            return False
        # (no _flush of the products as in _Model.prepare: an updated basis is a product of well-scaled factors,
        # nothing in it approaches the subnormal range _flush guards against)
        m.modal = True
        m.lam = lam
        m.V, m.Vinv = V, W
        m.Bm = W @ m.red.B
        m.Bdm = W @ m.red.Bd
        m.EyV = m.Ey @ V
        m._OyV = None
        m.ready = True
        m._board_depth = par.__dict__.get("_board_depth", 0) + 1
        self._count("eigen_updates")
        self._count("eigen_update_rank1", int(K.size))
        return True

    def _engine(self, key):
        eng = _BoardEngine(self.ckt, self)
        cache = self._models.pop(key, None)        # LRU: a hit moves to the end
        if cache is not None:
            self._models[key] = cache
        if cache is None:
            if len(self._models) >= self.cache_size:
                self._models.pop(next(iter(self._models)))
            cache = self._models[key] = {}
            self.counters["model_misses"] += 1
        else:
            self.counters["model_hits"] += 1
        eng.cache = cache
        return eng

    def reset(self, prog: Program) -> np.ndarray:
        """Program the board and put it at its DC operating point (power-up settled); returns the state."""
        from circuitqp.sim.op import operating_point
        self.apply(prog)
        self._hold_sources()
        self.x = operating_point(self.ckt, 0.0)
        return self.x

    def readout_nodes(self, x) -> np.ndarray:
        """ADC-net voltages (8,) of a full state x."""
        return np.asarray(x)[self._ro_rows]

    def adc(self, volts: np.ndarray) -> np.ndarray:
        """Quantize ADC-net voltages (V) to the ADC codes' voltages."""
        a = self.cfg.adc
        lsb = a.lsb
        k = np.round((volts - a.v_min) / lsb)
        k = np.minimum(np.maximum(k, 0.0), 2 ** a.bits - 1)
        return a.v_min + k * lsb

    def step(self, prog: Program, t_sample: float, settle_stop: bool = True) -> dict:
        """See :meth:`_step`. The first call sets the process's OpenBLAS libraries to one thread (the products are
        small; several threads on a loaded machine wait for each other) and leaves them so."""
        if not self._blas_set:
            for get, set_ in _blas_libs():          # once per board: a set/restore per step costs ~0.5 ms
                if get() != 1:
                    set_(1)
            self._blas_set = True
        return self._step(prog, t_sample, settle_stop)

    def _step(self, prog: Program, t_sample: float, settle_stop: bool = True) -> dict:
        """Apply ``prog`` and integrate from the previous state. The run stops when every ADC net is within one
        ADC LSB of the final value of the present diode-state set and that set is stable (``settle_stop``), or at
        ``t_sample`` (s, the ADC sample instant after the update). Returns {"x" (4,) ADC readout, "x_exact" (4,)
        unquantized readout at the sample instant, "settling_time_s" (None if not settled by t_sample), "stable",
        "t_end", "states"}; the board's state becomes the state at the end of the run."""
        if not (np.isfinite(t_sample) and t_sample > 0):
            raise BoardError(f"board: t_sample = {t_sample!r} must be > 0 s")
        if self.x is None:
            self.reset(prog)
            return self._result(self.x, 0.0, True, 0.0)
        w_old = self.source_values()
        self.apply(prog)
        ckt = self.ckt
        eng = self._engine(prog.key)
        lsb = self.cfg.adc.lsb
        x = self.x
        if self.fast:
            fast = self._closed_form(eng, x, w_old, t_sample)
            if fast is not None:
                x, settled_at = fast
                self._hold_sources()
                self.x = x
                self.counters["steps"] += 1
                self.counters["closed_form"] = self.counters.get("closed_form", 0) + 1
                if settled_at is None:
                    self.counters["unsettled"] += 1
                return self._result(x, settled_at, True, t_sample)
            fast = self._piecewise(eng, x, w_old, t_sample)
            if fast is not None:
                x, settled_at = fast
                self.x = x
                self.counters["steps"] += 1
                self._count("piecewise")
                if settled_at is None:
                    self.counters["unsettled"] += 1
                return self._result(x, settled_at, True, t_sample)
        rows = self._ro_rows
        ev_start = eng.counters["events"]
        t0 = 0.0
        settled_at = None
        last_bad = 0.0
        stable = True
        win = self.window_s
        while True:
            t1 = min(t0 + win, t_sample)
            npts = max(2, int(round(self.points * (t1 - t0) / win)) + 1)
            win *= 2.0                        # windows double: fine resolution early, few windows late
            t_loc = np.linspace(0.0, t1 - t0, npts)
            if t0 > 0:
                self._hold_sources()          # the DAC ramp is over: later windows see constant sources
            ev0 = eng.counters["events"]
            try:
                Y, x, info = eng.run(t_loc, x, rows)
                self._count("engine_events", eng.counters["events"] - ev0)
            except SimulationError as exc:
                try:
                    Y, x, info = self._integrate_window(t_loc, x, rows)
                except SimulationError:
                    return self._sim_failed(exc)
            self.counters["windows"] += 1
            if info["diverged"]:
                stable = False
                self.counters["unstable"] += 1
                break
            m = eng.model(ckt.states())
            m.prepare()
            if m.r and np.max(m.lam.real) >= 0:
                stable = False
            y_inf, bound = self._steady(m, x)
            err = np.abs(Y - y_inf[:, None]).max(axis=0)
            bad = np.flatnonzero(err > lsb)
            if bad.size:
                last_bad = t0 + t_loc[bad[-1]]
            t0 = t1
            if stable and bound <= lsb:
                settled_at = last_bad
                if settle_stop:
                    break
            if t0 >= t_sample * (1 - 1e-12):
                break
        self._hold_sources()
        self.x = x
        if eng.counters["events"] == ev_start:
            self._count("engine_no_event")
        if settled_at is None:
            self.counters["unsettled"] += 1
        self.counters["steps"] += 1
        return self._result(x, settled_at, stable, t0)

    def _integrate_window(self, t_loc, x, rows):
        """One window on the stiff integrator (``circuitqp.sim.integrator.StiffEngine``: the same circuit, sources and
        state, the terminating switching rule) when the event-driven engine gives up (Zeno/chattering, no consistent
        state), as ``transient(method="auto")`` falls back; (Y (len(rows), T), x_end (N,), info)."""
        from circuitqp.sim.integrator import StiffEngine
        self._count("integrator_windows")
        return StiffEngine(self.ckt).integrate(np.asarray(t_loc, float), np.asarray(x, float), rows)

    def _sim_failed(self, exc) -> dict:
        """The event-driven engine and the stiff integrator both gave up on a window: the step is reported not stable
        with the message, and the board restarts from the DC operating point of its present settings."""
        from circuitqp.sim.op import operating_point
        self._hold_sources()
        self.counters["sim_failed"] = self.counters.get("sim_failed", 0) + 1
        self.counters["steps"] += 1
        self.x = operating_point(self.ckt, 0.0)
        out = self._result(self.x, None, False, 0.0)
        out["message"] = f"simulation failed: {exc}"
        return out

    def _closed_form(self, eng, x, w_old, t_sample):
        """Closed-form step when the present diode-state set has a cached modal model and a modal bound proves that
        no switching function changes sign: (state at t_sample, settling time or None), else None (the caller runs
        the event-driven engine). The DAC update is an ideal step at t = 0 (its 1 ns ramp enters as the jump
        Bd (w_new - w_old) of the dynamic coordinates). Settling time: the last instant on a 65-point grid up to
        the modal bound's settling instant at which an ADC net is more than one LSB from its final value."""
        ckt = self.ckt
        try:
            m = eng.model(ckt.states())              # the previous step's diode states with the new codes
        except SimulationError:
            self._count("cf_no_model")
            return None
        q = m.__dict__.get("_board")
        if q is None:
            q = self._prepare_closed_form(m, x)
        if q is False:
            self._count("cf_not_modal")
            return None
        from circuitqp.board.kernels import closed_form_step
        red = m.red
        w = self.source_values()
        k = q["k"]
        c, xi_inf, g_inf = np.empty(m.r, complex), np.empty(m.r, complex), np.empty(k["n_ev"])
        x_t = np.empty(x.size)
        lsb = self.cfg.adc.lsb
        crude_bad, settled0 = closed_form_step(k["Wr"], k["Wi"], k["yproj"], x[red.ysel], k["Bdm"], w - w_old,
                                               k["Bm"], w, q["inv_lam"], k["Er"], k["Ei"], k["Ew"], k["absEyV"],
                                               k["tol"], k["check"], k["absO"], lsb, m.lam, float(t_sample),
                                               k["Vr"], k["Vi"], k["Oy"], k["Ow"], c, xi_inf, g_inf, x_t)
        if crude_bad:
            bad = np.flatnonzero(g_inf - q["absEyV"] @ np.abs(c) < -q["tol"])
            if bad.size and not self._no_switch(q, m, c, g_inf, bad, t_sample):
                self._count("cf_bound")
                return None
        settled = None
        if settled0:
            settled = 0.0
        else:
            amp = q["absO"] * np.abs(c)[None, :]               # (8, r)
            tg = t_sample * q["geo"]
            bnd = (amp @ np.exp(-q["decay"][:, None] * tg[None, :])).max(axis=0)
            ok = np.flatnonzero(bnd <= lsb)
            if ok.size:
                tb = tg[ok[0]]
                tt = np.linspace(0.0, tb, 65)
                dev = np.abs((q["O"] @ (np.exp(m.lam[:, None] * tt[None, :]) * c[:, None])).real).max(axis=0)
                badi = np.flatnonzero(dev > lsb)
                settled = float(tt[badi[-1]]) if badi.size else 0.0
        return x_t, settled

    MAX_EVENTS = 64

    def _piecewise(self, eng, x, w_old, t_sample):
        """Event-driven closed form (the closed form's assumptions: the DAC update an ideal step at t = 0, sources
        constant after it): per diode-state set the modal solution; the first crossing of a switching function
        is found on a grid whose intervals are proven crossing-free by a derivative bound (see ``_no_switch``),
        subdivided where the bound is too weak, and located by Brent's method; the engine's ``consistent`` then
        picks the next state set. Returns (state at t_sample, settling time or None), or None (no modal/stable
        model, more than MAX_EVENTS events, no consistent set): the sources are then put back to their ramps
        and the state set to the step's start, for the general engine."""
        from scipy.optimize import brentq
        ckt = self.ckt
        states0 = ckt.states()
        ramped = set(self._ramped)
        self._hold_sources()
        w = self.source_values()
        tol = self._event_tols(x)
        segs = []
        try:
            m0 = eng.model(states0)
            y = m0.red.y_from_x(x) + m0.red.Bd @ (w - w_old)
            xf = m0.red.Oy @ y + m0.red.Ow @ w
            t = 0.0
            for _ in range(self.MAX_EVENTS):
                before = ckt.states()
                m, xf = eng.consistent(t, xf, t_sample, tol)
                if segs and ckt.states() == before and self._located is not None:
                    ckt.pl[self._located].switch()             # a slow crossing: take the switch it calls for
                    ckt.sync()
                    m, xf = eng.consistent(t, xf, t_sample, tol)
                    if ckt.states() == before:
                        raise _GiveUp("stuck")
                q = m.__dict__.get("_board")
                if q is None:
                    q = self._prepare_closed_form(m, xf)
                if q is False:
                    raise _GiveUp("not_modal")
                xi_inf = -(m.Bm @ w) * q["inv_lam"]
                c = m.Vinv @ m.red.y_from_x(xf) - xi_inf
                g_inf = (m.EyV @ xi_inf).real + m.Ew @ w
                te = self._first_crossing(m, q, c, g_inf, tol, t_sample - t, brentq)
                segs.append((t, m, q, xi_inf, c))
                if te is None:
                    break
                xi = xi_inf + np.exp(m.lam * te) * c
                xf = m.red.Oy @ (m.V @ xi).real + m.red.Ow @ w
                t += te
            else:
                raise _GiveUp("events")
        except (_GiveUp, SimulationError) as exc:
            self._count("piecewise_gave_up")
            self._count(f"gave_up_{exc.args[0] if isinstance(exc, _GiveUp) and exc.args else type(exc).__name__}")
            ckt.set_states(states0)
            self._ramp_sources(w_old, ramped)
            return None
        self._count("piecewise_events", len(segs) - 1)
        t_last, m, q, xi_inf, c = segs[-1]
        rows = self._ro_rows
        out_inf = (q["O"] @ xi_inf).real + m.red.Ow[rows] @ w
        lsb = self.cfg.adc.lsb
        last_bad = None
        for k, (tk, mk, qk, xik, ck) in enumerate(segs[:-1]):
            tt = np.linspace(0.0, segs[k + 1][0] - tk, 33)
            yk = (qk["O"] @ (xik[:, None] + np.exp(mk.lam[:, None] * tt[None, :]) * ck[:, None])).real
            dev = np.abs(yk + (mk.red.Ow[rows] @ w)[:, None] - out_inf[:, None]).max(axis=0)
            bad = np.flatnonzero(dev > lsb)
            if bad.size:
                last_bad = tk + tt[bad[-1]]
        T = t_sample - t_last
        amp = q["absO"] * np.abs(c)[None, :]
        settled = None
        if amp.sum(axis=1).max() <= lsb:
            settled = 0.0
        else:
            tg = T * q["geo"]
            bnd = (amp @ np.exp(-q["decay"][:, None] * tg[None, :])).max(axis=0)
            ok = np.flatnonzero(bnd <= lsb)
            if ok.size:
                tt = np.linspace(0.0, tg[ok[0]], 65)
                dev = np.abs((q["O"] @ (np.exp(m.lam[:, None] * tt[None, :]) * c[:, None])).real).max(axis=0)
                badi = np.flatnonzero(dev > lsb)
                settled = float(tt[badi[-1]]) if badi.size else 0.0
        if settled is not None:
            settled = t_last + settled if settled > 0 or last_bad is not None and last_bad >= t_last else (
                last_bad if last_bad is not None else 0.0)
        xi_t = xi_inf + np.exp(m.lam * T) * c
        x_t = m.red.Oy @ (m.V @ xi_t).real + m.red.Ow @ w
        return x_t, settled

    @property
    def _located(self):
        return getattr(self, "_loc", None)

    def _first_crossing(self, m, q, c, g_inf, tol, T, brentq, depth_max: int = 6):
        """Earliest time in (0, T] (s, from the segment start) at which a switching function of the modal
        solution g(t) = g_inf + Re(EyV (c exp(lam t))) crosses its switching level, or None when a derivative
        bound proves that none goes below -tol on [0, T]. Raises _GiveUp when the bound cannot decide."""
        self._loc = None
        cand = np.flatnonzero(g_inf - q["absEyV"] @ np.abs(c) < -tol)
        if not cand.size:
            return None
        lam = m.lam
        Ec = m.EyV[cand] * c[None, :]
        aE2 = np.abs(m.EyV[cand]) * (np.abs(c) * np.abs(lam) ** 2)[None, :]
        gi, tl = g_inf[cand], tol[cand]
        decay = q["decay"]

        budget = [64]                    # grid evaluations per segment before giving up (grazing functions)

        def check(ts):
            # second-order bound on [t_i, t_i + h]: g >= g_i + min(0, g'_i h) - h^2/2 sum_k |E_k c_k lam_k^2|
            # exp(Re(lam_k) t_i)
            budget[0] -= 1
            if budget[0] < 0:
                raise _GiveUp("budget")
            el = np.exp(lam[:, None] * ts[None, :])
            g = gi[:, None] + (Ec @ el).real
            gd = (Ec @ (lam[:, None] * el[:, :-1])).real
            d2 = aE2 @ np.exp(-decay[:, None] * ts[None, :-1])
            h = np.diff(ts)[None, :]
            return g, g[:, :-1] + np.minimum(gd * h, 0.0) - 0.5 * h * h * d2

        def scan(ts, depth):
            g, lo = check(ts)
            viol = (g < -tl[:, None]).any(axis=0)
            failing = (lo < -tl[:, None]).any(axis=0)
            jv = int(np.argmax(viol)) if viol.any() else ts.size
            for i in np.flatnonzero(failing):
                if i + 1 >= jv:
                    break
                if depth >= depth_max:
                    raise _GiveUp("depth")
                te = scan(np.linspace(ts[i], ts[i + 1], 17), depth + 1)
                if te is not None:
                    return te
            if jv >= ts.size:
                return None
            if jv == 0:
                return float(ts[0])
            a, b = float(ts[jv - 1]), float(ts[jv])
            best = b
            for r in np.flatnonzero(g[:, jv] < -tl):
                def ge(tt, r=r):
                    return gi[r] + float((Ec[r] @ np.exp(lam * tt)).real)
                ga = ge(a)
                level = 0.0 if ga > 0 else 0.5 * (ga - tl[r])
                if ga - level <= 0:
                    self._loc = int(cand[r])
                    return a
                try:
                    te = brentq(lambda s_: ge(s_) - level, a, best, xtol=1e-15 * max(b, 1e-300),
                                rtol=4 * np.finfo(float).eps, maxiter=200)
                except ValueError:
                    continue
                if te <= best:
                    best = te
                    self._loc = int(cand[r])
            return best

        return scan(np.concatenate([[0.0], T * np.geomspace(1e-7, 1.0, 96)]), 0)

    def _ramp_sources(self, v0s, ramped) -> None:
        """Put the DAC channels ``ramped`` back on their 1 ns ramps from ``v0s`` (source values (m,) before the
        update) to the present DAC values (undoes ``_hold_sources`` for the general engine)."""
        from circuitqp.netlist.waveforms import PWL
        ckt = self.ckt
        for i in ramped:
            v0, v1 = float(v0s[self._dac_src[i]]), float(self._dac_v[i])
            d = self._dac_dev[i]
            w = PWL([(0.0, v0), (1e-9, v1)])
            d.wave = w
            d.value = v1
            ckt.waves[self._dac_src[i]] = w
        self._ramped = set(ramped)

    def _no_switch(self, q, m, c, g_inf, rows, t_sample) -> bool:
        """Proof that the switching functions ``rows`` stay above -tol on [0, t_sample] (s) for the modal solution
        g(t) = g_inf + Re(EyV (c * exp(lam t))): on each interval [t_i, t_i+1] of a grid (0, then geometric),
        g(t) >= g(t_i) - (t_i+1 - t_i) * sum_k |EyV_k c_k lam_k| exp(Re(lam_k) t_i) (every mode decays).
        False when the grid cannot prove it (the caller runs the event-driven engine)."""
        tg = q.get("_tg")
        if tg is None or tg[-1] != t_sample:
            tg = np.concatenate([[0.0], t_sample * np.geomspace(1e-7, 1.0, 192)])
            q["_tg"] = tg
            q["_El"] = np.exp(m.lam[:, None] * tg[None, :])             # (r, T)
            q["_absEl"] = np.exp(-q["decay"][:, None] * tg[None, :])
            q["_h"] = np.diff(tg)
        E = m.EyV[rows]
        g = g_inf[rows, None] + ((E * c[None, :]) @ q["_El"]).real
        dmax = (np.abs(E) * (np.abs(c) * np.abs(m.lam))[None, :]) @ q["_absEl"][:, :-1]
        lo = g[:, :-1] - q["_h"][None, :] * dmax
        return bool(np.all(lo >= -q["tol"][rows, None]))

    def _event_tols(self, x) -> np.ndarray:
        """``circuitqp.sim.events._event_tols(ckt, *_scales(ckt, x))`` for the present diode states, with the
        per-device current/voltage classification cached per state set (the formula is the engine's)."""
        ckt = self.ckt
        key = ckt.states()
        cache = self.__dict__.setdefault("_tol_cur", {})
        cur = cache.get(key)
        if cur is None:
            cur = cache[key] = np.array([any(not ckt.is_node[i] for i in d.event()[0]) for d in ckt.pl], bool)
        v = np.abs(x[ckt.is_node]).max(initial=0.0)
        i = np.abs(x[~ckt.is_node]).max(initial=0.0)
        vs, is_ = max(v, 1e-3), max(i, 1e-9)
        return np.where(cur, 1e-9 * is_ + 1e-15, 1e-9 * vs + 1e-12)

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def _prepare_closed_form(self, m, x):
        """Per-model constants of :meth:`_closed_form` (cached on the model; False when it does not apply)."""
        m.prepare()                                  # _prepare_modal (BoardEngine models)
        if not m.modal or not m.r or np.max(m.lam.real) >= 0:
            m._board = False
            return False
        rows = self._ro_rows
        # the 8 ADC rows of Oy @ V only (the full N x r product is built lazily by the engine when it needs it)
        O = m.OyV[rows] if m.__dict__.get("_OyV") is not None else m.red.Oy[rows] @ m.V
        tol = None
        if self.ckt.pl:
            tol = self._event_tols(x)
        q = {"O": O, "absO": np.abs(O), "decay": -m.lam.real, "inv_lam": 1.0 / m.lam, "tol": tol,
             "absEyV": np.abs(m.EyV), "Ew": m.Ew, "geo": np.geomspace(1e-4, 1.0, 48)}
        red = m.red
        cc = np.ascontiguousarray
        n_ev = m.EyV.shape[0]
        q["k"] = {"Wr": cc(m.Vinv.real, dtype=float), "Wi": cc(m.Vinv.imag, dtype=float),
                  "yproj": cc(red.yproj, dtype=float), "Bdm": cc(m.Bdm, dtype=complex),
                  "Bm": cc(m.Bm, dtype=complex), "Er": cc(m.EyV.real, dtype=float),
                  "Ei": cc(m.EyV.imag, dtype=float), "Ew": cc(m.Ew, dtype=float),
                  "absEyV": cc(q["absEyV"], dtype=float), "check": tol is not None,
                  "tol": cc(tol if tol is not None else np.zeros(n_ev), dtype=float), "n_ev": n_ev,
                  "absO": cc(q["absO"], dtype=float), "Vr": cc(m.V.real, dtype=float),
                  "Vi": cc(m.V.imag, dtype=float), "Oy": cc(red.Oy, dtype=float),
                  "Ow": cc(red.Ow, dtype=float)}
        m._board = q
        return q

    def _steady(self, m, x) -> tuple:
        """(ADC-net voltages (8,) of the steady state of model m with the sources at their final values, a bound
        on how far those nets can still move from x without a further switching event (V): sum over modes of
        |output coefficient| * |modal amplitude|, each mode decaying; inf without a modal form)."""
        red = m.red
        w = self.source_values()
        rows = self._ro_rows
        if not red.r:
            return (red.Ow @ w)[rows], 0.0
        y_inf = np.linalg.solve(red.A, -(red.B @ w))
        xs = red.Oy[rows] @ y_inf + red.Ow[rows] @ w
        if not getattr(m, "modal", False):
            return xs, np.inf
        xi = m.Vinv @ (red.y_from_x(x) - y_inf)
        bound = float((np.abs(m.OyV[rows]) @ np.abs(xi)).max())
        return xs, bound

    def _result(self, x, settled, stable, t_end) -> dict:
        v = x[self._ro_rows]
        return {"x": self._ro_M @ self.adc(v), "x_exact": self._ro_M @ v, "settling_time_s": settled,
                "stable": bool(stable), "t_end": float(t_end), "states": self.ckt.states()}


def _board_engine_class():
    from circuitqp.sim.transient import ExactEngine, _Model, _event_rows

    class BoardEngine(ExactEngine):
        """The exact engine with the board's reductions (:meth:`Board._reduced`: affine in the rheostat
        conductances per diode-state set) instead of a reduction per (code set, state set)."""

        def __init__(self, ckt, board):
            super().__init__(ckt)
            self.board = board

        def model(self, states):
            key = tuple(states)
            m = self.cache.get(key)
            if m is None:
                self.ckt.set_states(key)
                m = _Model(self.board._reduced(key), _event_rows(self.ckt))
                m._board_states = key
                m._board_g = self.board._pot_g.copy()
                m.prepare = (lambda mm=m, bd=self.board: bd._prepare_modal(mm))
                self.cache[key] = m
                self.counters["reductions"] += 1
            elif key != tuple(self.ckt._stamped) or key != self.ckt.states():
                self.ckt.set_states(key)
            return m

    return BoardEngine


_ENGINE = []


def _BoardEngine(ckt, board):
    if not _ENGINE:
        _ENGINE.append(_board_engine_class())
    return _ENGINE[0](ckt, board)
