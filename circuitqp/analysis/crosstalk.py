"""Physical crosstalk model of the tethered Section V prototype and a fast, exact periodic-steady-state evaluator.

The circuit
    The input-saturation-only safety filter of Section V (min 1/2 mu_qp' H mu_qp s.t. mu_min <= mu_d + mu_qp <=
    mu_max, no CBF/CLF rows) is synthesized ONCE (:func:`saturation_circuit`): the resistors are fixed (the
    prototype PCB could not retune them in flight), only the six row-source voltages change every control step
    (the DAC). Volts per unit are fixed by the output full scale ``full_scale`` [m/s^2]: a bound of +-full_scale
    maps to alpha times the DAC/rail limit v_rail (1 - headroom), alpha < 1 chosen (:func:`fit_headroom`) so that
    the NICs of rows active at full scale stay inside their rails; DAC outputs clip at the limit. The array is
    realized with OPA2365 op-amp NICs (``circuitqp.realize.realize(netlist, "opamp")``) with the prototype's NIC
    compensation, ``circuitqp.realize.PREVIOUS_REFERENCE["nic_comp"]`` (1 nF across R2), which low-passes the motor
    PWM. The fast ``REFERENCE`` board (auto compensation across the set resistor, ~15 us settling) follows the PWM
    instead: on this tether it raised the prototype ripple RMS 0.46 -> 0.55 m/s^2 and flagged every phase as a diode
    flip risk, so a fast board needs an ADC anti-alias filter or PWM-synchronous sampling (not modelled here).

The crosstalk (``CrosstalkPreset``, built with ``circuitqp.realize.Parasitics`` / ``Aggressor``)
    The tether is a bundle of 44-AWG wires carrying the six DAC lines (row-source nets s*) and the six ADC lines
    (readout nets z*, zn*), ordered as in ``bundle`` (interleaved DAC/ADC). Each wire has capacitance ``c_wire``
    to the return wires, consecutive wires couple through ``c_adj`` (``Parasitics.adjacency``). The four motor
    PWM drives (square waves of the battery voltage ``pwm_amplitude`` at ``pwm_frequency``, edges ``pwm_edge``,
    duty = sqrt(thrust / f_max), the brushed-motor thrust being roughly quadratic in duty) couple into the ADC
    lines (``Aggressor``): the lines of the variables z* lie in the bundle's outer layer facing the motor wiring
    (``c_agg / 4`` per motor), those of their negated copies zn* one layer further in (x ``agg_falloff``); the
    readout mu_j ~ V(z_j) - V(zn_j) sees the difference. The ADC samples the readout nets at
    t_k + ``sample_delay`` (+ a seeded Gaussian trigger jitter ``sample_jitter``), i.e. at a PWM phase
    frac(f_pwm t_sample) that drifts from step to step.

The evaluator (:class:`CrosstalkEvaluator`)
    The realized circuit is piecewise linear (ideal diodes in the rows and in the op-amp clamps). For the settled
    diode set S the analog answer at the sample instant is, by superposition,

        x(t_s) = x_DC,S(DAC values) + x_PSS,S(PWM duties, amplitude, phase of t_s)

    x_DC: the exact PL operating point, from a per-S cache of G_S^-1 U (a new S is found by the transient engine's
    own operating-point search and then cached); x_PSS: the periodic steady state of the linear descriptor system
    of S (``Circuit.reduce``: y' = A y + B w + Bd w') driven by the trapezoidal PWM, in closed form per mode
    (A = V diag(lambda) V^-1; over each linear piece of the wave int e^{lambda(t-s)} (p + q s) ds is written with
    phi1(z) = (e^z - 1)/z and phi2(z) = (e^z - 1 - z)/z^2, and the periodic solution is the one-period
    integral divided by 1 - e^{lambda T}). No harmonic truncation, no time stepping: the result is exact for the
    model as long as no diode switches during the PWM cycle; the evaluator checks that (switching functions
    evaluated over a grid of phases) and reports a step where one could (``flip_risk``). It is validated against
    the native transient engine in tests/analysis/test_fig6.py.

CALIBRATION: the "prototype" preset's aggressor coupling ``c_agg`` is the one parameter fitted to the paper's
measurement (RMS error of mu_qp of 4-5 % of the solver output range, Section V); every other number is a physical
estimate stated in :data:`PRESETS`. See docs/fig6.md and ``tools/reproduce_fig6.py --calibrate``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from circuitqp.errors import InputError, SimulationError

# ------------------------------------------------------------------------------------------------ errors


class CrosstalkInputError(InputError):
    """Bad crosstalk-model input (base class of the errors below)."""


class UnknownPresetError(CrosstalkInputError):
    """A crosstalk preset name that is not in :data:`PRESETS`."""


class CapacitanceError(CrosstalkInputError):
    """A negative or non-finite capacitance [F]."""


class CrosstalkParameterError(CrosstalkInputError):
    """Another out-of-range crosstalk parameter (frequency, duty, falloff, jitter...)."""


# ------------------------------------------------------------------------------------------------ presets
#: Crazyflie 2.x brushed-motor PWM: timer clock 84 MHz / 256 counts (8-bit PWM, no prescaler) = 328.125 kHz
#: (Bitcraze crazyflie-firmware, motors driver). Battery: 1S LiPo, 3.7 V nominal.
PWM_FREQUENCY = 84e6 / 256
BATTERY_V = 3.7


@dataclass(frozen=True)
class CrosstalkPreset:
    """Crosstalk parameters (SI units). Capacitances in F, times in s, frequency in Hz, amplitude in V.

    c_agg: total motor-PWM -> ADC-line coupling of an outer-layer (z*) line (split over the 4 motors);
    agg_falloff: coupling ratio of the inner-layer (zn*) lines (0..1]; c_adj: mutual capacitance of adjacent
    tether wires; c_wire: each tether wire to the return wires; bundle: "interleaved" (DAC and ADC lines
    alternate, the ADC line of each variable pair on different positions) ; sample_delay / sample_jitter: ADC
    sample instant after the control instant and its RMS trigger jitter; c_variable / c_row / c_nic: board
    parasitics (as ``circuitqp.realize.Parasitics``)."""

    name: str
    c_agg: float
    c_adj: float
    c_wire: float = 20e-12
    agg_falloff: float = 0.6
    bundle: str = "interleaved"
    pwm_amplitude: float = BATTERY_V
    pwm_frequency: float = PWM_FREQUENCY
    pwm_edge: float = 30e-9
    n_motors: int = 4
    sample_delay: float = 100e-6
    sample_jitter: float = 1e-6
    c_variable: float = 5e-12
    c_row: float = 5e-12
    c_nic: float = 2e-12
    note: str = ""

    def validate(self) -> "CrosstalkPreset":
        """Raise a :class:`CrosstalkInputError` subclass for a bad number; return self."""
        for k in ("c_agg", "c_adj", "c_wire", "c_variable", "c_row", "c_nic"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise CapacitanceError(f"crosstalk preset {self.name!r}: {k} = {v!r} F must be a finite "
                                       "capacitance >= 0")
        if not (math.isfinite(self.pwm_frequency) and self.pwm_frequency > 0):
            raise CrosstalkParameterError(f"crosstalk preset {self.name!r}: pwm_frequency = {self.pwm_frequency!r}"
                                          " Hz must be > 0")
        if not (self.pwm_edge > 0 and 4 * self.pwm_edge < 1.0 / self.pwm_frequency):
            raise CrosstalkParameterError(f"crosstalk preset {self.name!r}: pwm_edge = {self.pwm_edge!r} s must be"
                                          f" > 0 and < a quarter period ({0.25 / self.pwm_frequency:g} s)")
        if not (math.isfinite(self.pwm_amplitude) and self.pwm_amplitude >= 0):
            raise CrosstalkParameterError(f"crosstalk preset {self.name!r}: pwm_amplitude = "
                                          f"{self.pwm_amplitude!r} V must be >= 0")
        if not (0 < self.agg_falloff <= 1):
            raise CrosstalkParameterError(f"crosstalk preset {self.name!r}: agg_falloff = {self.agg_falloff!r}"
                                          " must be in (0, 1]")
        if self.bundle not in BUNDLES:
            raise CrosstalkParameterError(f"crosstalk preset {self.name!r}: bundle {self.bundle!r}; use one of "
                                          f"{', '.join(BUNDLES)}")
        if not (isinstance(self.n_motors, int) and self.n_motors >= 1):
            raise CrosstalkParameterError(f"crosstalk preset {self.name!r}: n_motors = {self.n_motors!r} must be "
                                          "an integer >= 1")
        for k in ("sample_delay", "sample_jitter"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise CrosstalkParameterError(f"crosstalk preset {self.name!r}: {k} = {v!r} s must be >= 0")
        return self

    def replace(self, **kw) -> "CrosstalkPreset":
        """Copy with fields changed (validated)."""
        return replace(self, **kw).validate()

    def to_json(self) -> dict:
        """Plain dict of the parameters."""
        return asdict(self)


BUNDLES = ("interleaved",)

#: CALIBRATED: ``c_agg`` of "prototype" was fitted (``tools/reproduce_fig6.py --calibrate``: secant iteration on
#: log c_agg over the default 12 s flight, seed 0; history 11.0 pF -> 1.69 %, 29.3 -> 3.56 %, 39.8 -> 4.28 %,
#: 43.2 -> 4.48 %, 43.64 -> 4.499 %) so that the RMS error of mu_qp is 4.5 % of the solver output range, the middle
#: of the paper's measured 4-5 % (Section V). It is an EFFECTIVE coupling: it also stands for the inductive pickup
#: of the motor currents, which this capacitive model does not separate. The other numbers are estimates:
#: c_adj = 40 pF (adjacent enamelled 44-AWG wires, ~40 pF/m over a ~1 m tether), c_wire = 20 pF (each wire to the
#: return wires), inner layer coupled at 0.6 of the outer. "improved" is the same circuit with a shielded tether
#: (grounded braid between the motor wiring and the bundle: c_agg / 20) and a grounded guard wire between
#: neighbouring wires (mutual capacitance 40 -> 5 pF, the rest moves to ground: c_wire 20 -> 55 pF).
PROTOTYPE_C_AGG = 43.64e-12
PRESETS = {
    "prototype": CrosstalkPreset(name="prototype", c_agg=PROTOTYPE_C_AGG, c_adj=40e-12, c_wire=20e-12,
                                 note="c_agg CALIBRATED to the paper's 4-5 % RMS (Section V); others estimated"),
    "improved": CrosstalkPreset(name="improved", c_agg=PROTOTYPE_C_AGG / 20, c_adj=5e-12, c_wire=55e-12,
                                note="shielded tether (c_agg / 20) with guard wires (c_adj 5 pF, c_wire 55 pF)"),
    "none": CrosstalkPreset(name="none", c_agg=0.0, c_adj=0.0, c_wire=20e-12, note="no coupling (reference)"),
}


def get_preset(name, **overrides) -> CrosstalkPreset:
    """Preset by name (or a :class:`CrosstalkPreset` passed through), with field overrides; validated.
    Raises :class:`UnknownPresetError` for an unknown name."""
    if isinstance(name, CrosstalkPreset):
        p = name
    else:
        try:
            p = PRESETS[str(name)]
        except KeyError:
            raise UnknownPresetError(f"crosstalk preset {name!r}: unknown; use one of {', '.join(PRESETS)}") \
                from None
    if overrides:
        bad = set(overrides) - set(p.__dataclass_fields__)
        if bad:
            raise CrosstalkParameterError(f"crosstalk preset {p.name!r}: unknown field(s) {sorted(bad)}")
        p = replace(p, **overrides)
    return p.validate()


# ------------------------------------------------------------------------------------------------ the circuit
@dataclass
class SaturationCircuit:
    """The fixed Section V filter circuit. design: ``circuitqp.synth.Design`` of the reference box; netlist: its
    ideal netlist with the FIXED readout (x = matrix @ V + offset, x = mu_qp (3,) [m/s^2]); rowsrc (6,) source
    names of the rows [ub_x, ub_y, ub_z, -lb_x, -lb_y, -lb_z] in netlist order; gain (6,) volts per unit of each
    row's right-hand side; v_dac: DAC/rail limit [V]; full_scale [m/s^2]; h (3,) diagonal Hessian; alpha: the
    headroom factor applied to the synthesized volts per unit."""

    design: object
    netlist: object
    rowsrc: list
    gain: np.ndarray
    v_dac: float
    full_scale: float
    h: np.ndarray
    row_b: np.ndarray = field(default=None)
    alpha: float = 1.0

    def dac_values(self, lb, ub) -> np.ndarray:
        """Row-source voltages (6,) [V] for the box lb <= mu_qp <= ub (3,) each [m/s^2], clipped to the DAC range."""
        b = np.concatenate([np.asarray(ub, float), -np.asarray(lb, float)])
        return np.clip(self.gain * b, -self.v_dac, self.v_dac)

    @property
    def output_range(self) -> float:
        """Solver output range [m/s^2]: the full-scale span 2 * full_scale of every mu_qp channel."""
        return 2.0 * self.full_scale


def saturation_circuit(h=(1.0, 1.0, 1.0), full_scale: float = 5.0, config=None,
                       headroom: bool = True) -> SaturationCircuit:
    """Synthesize the Section V saturation filter once for the reference box |mu_qp,j| <= full_scale [m/s^2]
    (all rows inactive, every DAC at its limit), with balance iterations off so the resistors depend on H and
    the row structure only. The map from a row's right-hand side to its source voltage is linear (eq. 10 times
    the fixed volts per unit), so every later box is a DAC update of this one circuit. With ``headroom`` the
    volts per unit are then lowered (:func:`fit_headroom`) until full-scale answers with active rows keep every
    op-amp out of its rails."""
    from circuitqp import synth
    from circuitqp.qp import QP
    h = np.asarray(h, float).reshape(-1)
    if h.shape != (3,) or not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise CrosstalkParameterError(f"saturation_circuit: h = {h.tolist()} must be 3 finite positive numbers")
    if not (math.isfinite(full_scale) and full_scale > 0):
        raise CrosstalkParameterError(f"saturation_circuit: full_scale = {full_scale!r} m/s^2 must be > 0")
    cfg = config or synth.ArrayConfig(balance_iterations=0, nodeset=False)
    b = np.full(6, float(full_scale))
    qp = QP(H=np.diag(h), A_ineq=np.vstack([np.eye(3), -np.eye(3)]), b_ineq=b, name="section5_saturation_filter")
    d = synth.synthesize(qp, config=cfg)
    src = [c for c in d.netlist.by_role("rowsrc")]
    rows = [int(c.meta["row"]) for c in src]
    if sorted(rows) != list(range(6)):
        raise SimulationError(f"saturation_circuit: expected 6 row sources, got rows {rows}")
    src = sorted(src, key=lambda c: int(c.meta["row"]))
    vin = np.array([c.value for c in src], float)
    gain = vin / b
    v_dac = cfg.v_rail * (1.0 - cfg.headroom)
    if np.any(np.abs(vin) > v_dac * (1 + 1e-9)) or np.any(gain <= 0):
        raise SimulationError("saturation_circuit: the reference synthesis clamped a row; cannot derive the DAC map")
    circ = SaturationCircuit(design=d, netlist=d.netlist, rowsrc=[c.name for c in src], gain=gain, v_dac=v_dac,
                             full_scale=float(full_scale), h=h, row_b=b, alpha=1.0)
    return rescale(circ, fit_headroom(circ)) if headroom else circ


def rescale(circ: SaturationCircuit, alpha: float) -> SaturationCircuit:
    """The same circuit with volts per unit multiplied by ``alpha`` (DAC gains x alpha, readout / alpha): exact for
    the array, whose only other sources are the op-amp rails (they matter only when an op-amp clips)."""
    from circuitqp.netlist.ir import Readout
    from circuitqp.realize import copy_netlist
    nl = copy_netlist(circ.netlist)
    ro = circ.netlist.readout
    nl.readout = Readout(list(ro.nodes), np.asarray(ro.dense(), float) / alpha, np.asarray(ro.offset, float))
    for name in circ.rowsrc:
        nl[name].value = float(nl[name].value) * alpha
    return replace(circ, netlist=nl, gain=circ.gain * alpha, alpha=circ.alpha * alpha)


def worst_case_boxes(full_scale: float):
    """Boxes (lb, ub) (3,) each [m/s^2] whose solutions sit at +-full_scale with the active rows carrying the
    largest currents: each axis alone at +-FS, and the 8 corners with all three axes at +-FS (other bounds at
    10 FS, i.e. DAC-clipped and inactive)."""
    F = float(full_scale)
    out = []
    for j in range(3):
        for sg in (1.0, -1.0):
            lb, ub = np.full(3, -10 * F), np.full(3, 10 * F)
            if sg > 0:
                lb[j] = F
            else:
                ub[j] = -F
            out.append((lb, ub))
    for sgn in np.array(np.meshgrid([1, -1], [1, -1], [1, -1])).reshape(3, -1).T:
        lb, ub = np.where(sgn > 0, F, -10 * F), np.where(sgn > 0, 10 * F, -F)
        out.append((lb.astype(float), ub.astype(float)))
    return out


def fit_headroom(circ: SaturationCircuit, factor: float = 0.9, min_alpha: float = 0.05) -> float:
    """Largest alpha = factor^k (k = 0, 1, ...) for which the realized circuit solves every
    :func:`worst_case_boxes` box to within 1e-3 * full_scale with no op-amp clamp conducting (the synthesis'
    voltage scaling looks at the reference box only, where no row carries current; active rows need more NIC
    output swing). Raises SimulationError when even ``min_alpha`` fails."""
    a = 1.0
    boxes = worst_case_boxes(circ.full_scale)
    while a >= min_alpha:
        ev = CrosstalkEvaluator(rescale(circ, a), "none")
        ok = True
        for lb, ub in boxes:
            mu, info = ev.solve(lb, ub, np.full(ev.preset.n_motors, 0.5), 0.0, check=False)
            exact = np.clip(0.0, lb, ub)
            clamps = [dv.name for dv, st in zip(ev.ckt.pl, info["states"]) if st and not dv.name.startswith("DR")]
            if clamps or np.max(np.abs(mu - exact)) > 1e-3 * circ.full_scale:
                ok = False
                break
        if ok:
            return a
        a *= factor
    raise SimulationError(f"saturation_circuit: no volts-per-unit scale >= {min_alpha} keeps the op-amps out of "
                          "their rails at full scale")


def bundle_order(circ: SaturationCircuit, layout: str = "interleaved") -> list:
    """Tether wire order (net names): the DAC line of row i, then ADC line i, alternating (the ADC lines are the
    readout nets z0, zn0, z1, ... in readout order, the DAC lines the row-source nets). The adjacency chain of
    :func:`build_netlist` adds a return (ground) wire at both ends."""
    if layout not in BUNDLES:
        raise CrosstalkParameterError(f"bundle layout {layout!r}: use one of {', '.join(BUNDLES)}")
    dac = [circ.netlist[n].nodes[0] for n in circ.rowsrc]
    adc = list(circ.netlist.readout.nodes)
    out = []
    for k in range(max(len(dac), len(adc))):
        if k < len(dac):
            out.append(dac[k])
        if k < len(adc):
            out.append(adc[k])
    return out


def build_netlist(circ: SaturationCircuit, preset: CrosstalkPreset, duties=None, vin=None):
    """The realized netlist with tether parasitics and the motor aggressors (role "aggressor"). duties (n_motors,)
    set each motor's PWM duty in the exported PULSE sources (default 0.5; the evaluator takes duties per step);
    vin (6,) [V] sets the DAC values (default: the reference box). Returns (netlist, motor_of (A,) int: the
    motor of each aggressor source VAGG<j>)."""
    from circuitqp import realize as rz
    preset = get_preset(preset)
    duties = np.full(preset.n_motors, 0.5) if duties is None else np.asarray(duties, float).reshape(-1)
    if duties.size != preset.n_motors:
        raise CrosstalkParameterError(f"build_netlist: {duties.size} duties for {preset.n_motors} motors")
    order = bundle_order(circ, preset.bundle)
    adc = set(circ.netlist.readout.nodes)
    aggs, motor_of = [], []
    if preset.c_agg > 0 and preset.pwm_amplitude > 0:
        for m in range(preset.n_motors):
            for net in order:
                if net not in adc:
                    continue
                c = preset.c_agg / preset.n_motors * (preset.agg_falloff if net.startswith("zn") else 1.0)
                aggs.append(rz.Aggressor(victims=[net], amplitude=preset.pwm_amplitude,
                                         frequency=preset.pwm_frequency, c_couple=c,
                                         duty=float(_clip_duty(duties[m], preset)), edge=preset.pwm_edge))
                motor_of.append(m)
    # each tether wire's capacitance to the returns is added to its net (DAC lines are stiff, ADC lines see it)
    coupling = [(net, "0", preset.c_wire) for net in order if preset.c_wire > 0]
    adjacency = [(["0"] + order + ["0"], preset.c_adj)] if preset.c_adj > 0 else []   # return wires outside
    par = rz.Parasitics(c_variable=preset.c_variable, c_row=preset.c_row, c_nic=preset.c_nic,
                        coupling=coupling, adjacency=adjacency, aggressors=aggs)
    nl = rz.realize(circ.netlist, "opamp", nic_comp=rz.PREVIOUS_REFERENCE["nic_comp"], parasitics=par)
    if vin is not None:
        vin = np.asarray(vin, float).reshape(-1)
        for name, v in zip(circ.rowsrc, vin):
            nl[name].value = float(v)
    nl.meta["crosstalk_preset"] = preset.to_json()
    return nl, np.array(motor_of, int)


def _clip_duty(d, preset: CrosstalkPreset):
    lo = 2.0 * preset.pwm_edge * preset.pwm_frequency
    return np.clip(d, max(0.02, lo), min(0.98, 1.0 - lo))


def motor_duty(thrust, f_max: float) -> np.ndarray:
    """PWM duty (n,) of brushed motors from their thrusts (n,) [N]: sqrt(f / f_max) (thrust ~ duty^2), in [0, 1]."""
    return np.sqrt(np.clip(np.asarray(thrust, float) / f_max, 0.0, 1.0))


# ------------------------------------------------------------------------------------------------ PSS core
def _phi12(z: np.ndarray):
    """phi1(z) = (e^z - 1)/z and phi2(z) = (e^z - 1 - z)/z^2 for complex z (series near 0)."""
    z = np.asarray(z, complex)
    small = np.abs(z) < 1e-3
    zs = np.where(small, 1.0, z)
    p1 = np.expm1(zs) / zs
    p2 = (p1 - 1.0) / zs
    zz = z[small]
    p1[small] = 1 + zz / 2 + zz ** 2 / 6 + zz ** 3 / 24
    p2[small] = 0.5 + zz / 6 + zz ** 2 / 24 + zz ** 3 / 120
    return p1, p2


def trapezoid(duty: float, period: float, edge: float, amplitude: float = 1.0):
    """Breakpoints of one period of the PULSE wave of ``circuitqp.realize.add_parasitics`` (offset 0): times (5,)
    [s] 0, edge, duty*T, duty*T + edge, T and values (5,) [V] 0, A, A, 0, 0."""
    dT = duty * period
    return (np.array([0.0, edge, dT, dT + edge, period]), np.array([0.0, amplitude, amplitude, 0.0, 0.0]))


def wave_at(duty, period, edge, amplitude, t):
    """Value and slope of the trapezoid at times t (any shape) [V, V/s]."""
    tb, vb = trapezoid(duty, period, edge, amplitude)
    tt = np.mod(t, period)
    v = np.interp(tt, tb, vb)
    k = np.diff(vb) / np.diff(tb)
    idx = np.clip(np.searchsorted(tb, tt, side="right") - 1, 0, 3)
    return v, k[idx]


def modal_pss(lam, beta, delta, duty, period, edge, amplitude, t_s) -> np.ndarray:
    """Periodic steady state of the modes xi' = lam xi + beta w_m + delta w_m' driven by trapezoids w_m (one per
    column m), at phase times t_s (P,) in [0, T) [s].

    lam (r,) complex [1/s]; beta, delta (r,) or (r, M) complex; duty scalar or (M,); period, edge [s];
    amplitude [V]. Returns xi (r, P) or (r, M, P). Exact closed form: with c_j = d_j (p_j phi1(lam d_j) +
    q_j d_j phi2(lam d_j)) the response of piece j (length d_j, w = w_j + k_j s, p_j = beta w_j + delta k_j,
    q_j = beta k_j), xi(0) = sum_j e^{lam (T - b_j)} c_j / (1 - e^{lam T}) and
    xi(t) = e^{lam t} xi(0) + sum_{b_j <= t} e^{lam (t - b_j)} c_j + (partial piece containing t)."""
    single = np.ndim(beta) == 1
    lam = np.asarray(lam, complex)
    beta = np.asarray(beta, complex).reshape(lam.size, -1)
    delta = np.asarray(delta, complex).reshape(lam.size, -1)
    M = beta.shape[1]
    duty = np.broadcast_to(np.asarray(duty, float), (M,))
    t_s = np.atleast_1d(np.asarray(t_s, float))
    den = -np.expm1(lam * period)
    if np.any(lam.real >= 0) or np.any(np.abs(den) < 1e-300):
        raise SimulationError("periodic steady state: the circuit has a mode with Re(lambda) >= 0; no PSS exists")
    A = float(amplitude)
    dT = duty * period
    # pieces (M, 4): starts, ends, start values, slopes
    a = np.stack([np.zeros(M), np.full(M, edge), dT, dT + edge], axis=1)
    b = np.stack([np.full(M, edge), dT, dT + edge, np.full(M, period)], axis=1)
    w0 = np.tile([0.0, A, A, 0.0], (M, 1))
    k = np.tile([A / edge, 0.0, -A / edge, 0.0], (M, 1))
    d = b - a
    L = lam[:, None, None]                                              # (r, 1, 1)
    p = beta[:, :, None] * w0[None] + delta[:, :, None] * k[None]      # (r, M, 4)
    q = beta[:, :, None] * k[None]
    p1, p2 = _phi12(L * d[None])
    c = d[None] * (p * p1 + q * d[None] * p2)                           # (r, M, 4)
    xi0 = np.sum(np.exp(L * (period - b)[None]) * c, axis=2) / den[:, None]   # (r, M)
    # at the sample times
    J = np.stack([np.clip(np.searchsorted(b[m], t_s, side="right"), 0, 3) for m in range(M)])  # (M, P)
    out = np.exp(lam[:, None, None] * t_s[None, None, :]) * xi0[:, :, None]                 # (r, M, P)
    for j in range(3):                                                  # full pieces ended before t
        done = (J > j)[None]                                            # (1, M, P)
        e = np.exp(L * np.maximum(t_s[None, None, :] - b[None, :, j:j + 1], 0.0))
        out += np.where(done, e * c[:, :, j:j + 1], 0.0)
    mi = np.arange(M)[:, None]
    tau = t_s[None, :] - a[mi, J]                                       # (M, P)
    pj = p[:, mi, J]                                                    # (r, M, P)
    qj = q[:, mi, J]
    z1, z2 = _phi12(L * tau[None])
    out += tau[None] * (pj * z1 + qj * tau[None] * z2)
    return out[:, 0, :] if single else out


# ------------------------------------------------------------------------------------------------ evaluator
class _StateModel:
    """Per diode-state-set cache: DC map, switching-function map, and the modal PSS data."""

    __slots__ = ("states", "M", "E", "R", "lam", "Wout", "beta", "delta", "Dw", "Dd", "tol_g")


class CrosstalkEvaluator:
    """Fast analog answer of the realized Section V circuit with crosstalk at an ADC sample instant.

    ``solve(lb, ub, duties, t_sample)`` -> (mu_qp (3,) [m/s^2], info). info: ``dc`` (3,) the crosstalk-free
    answer, ``ripple`` (3,) the aggressor part, ``states`` key, ``flip_risk`` (a diode could switch during the PWM
    cycle, so the PSS is not exact), ``phase`` (PWM phase in [0, 1)). Shapes: lb, ub (3,) [m/s^2]; duties
    (n_motors,) in [0, 1]; t_sample [s]."""

    def __init__(self, circ: SaturationCircuit, preset="prototype", flip_check_phases: int = 16):
        from circuitqp.sim.mna import Circuit
        self.circ = circ
        self.preset = get_preset(preset)
        self.netlist, self.motor_of = build_netlist(circ, self.preset)
        self.ckt = Circuit(self.netlist)
        ckt = self.ckt
        self.src_col = {n.upper(): i for i, n in enumerate(ckt.source_names)}
        self.vin_cols = np.array([self.src_col[n.upper()] for n in circ.rowsrc], int)
        self.agg_cols = np.array([i for i, n in enumerate(ckt.source_names) if n.upper().startswith("VAGG")], int)
        if self.agg_cols.size != self.motor_of.size:
            raise SimulationError("crosstalk evaluator: aggressor sources do not match the netlist")
        self.w0 = ckt.w(0.0)
        self.w0[self.agg_cols] = 0.0
        ro = self.netlist.readout
        self.ro_rows = np.array([ckt.index[n] for n in ro.nodes], int)
        self.ro_mat = np.asarray(ro.dense(), float)
        self.ro_off = np.asarray(ro.offset, float)
        self.n_phase = int(flip_check_phases)
        self._cache = {}
        self._last = None
        self.misses = 0
        # aggregation of aggressor columns per motor
        nm = self.preset.n_motors
        S = np.zeros((ckt.m, nm))
        for j, m in zip(self.agg_cols, self.motor_of):
            S[j, m] = 1.0
        self._S = S

    # ---------------------------------------------------------------------------- DC
    def _model(self, states, w) -> _StateModel:
        key = tuple(states)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        import scipy.sparse.linalg as spla
        from circuitqp.sim.events import _event_rows, _event_tols, _scales
        ckt = self.ckt
        ckt.set_states(key)
        lu = spla.splu(ckt.G.tocsc())
        M = lu.solve(np.asarray(ckt.U.todense()))               # (N, m)
        Ev = _event_rows(ckt)
        sm = _StateModel()
        sm.states = key
        sm.M = M
        sm.E = np.asarray(Ev @ M)                               # (p, m)
        sm.R = self.ro_mat @ M[self.ro_rows]                    # (3, m)
        sm.tol_g = _event_tols(ckt, *_scales(ckt, M @ w))        # the engine's switching tolerances
        if self.agg_cols.size:
            red = ckt.reduce(key)
            lam, V = np.linalg.eig(red.A)
            if np.any(lam.real >= 0):
                raise SimulationError(f"crosstalk evaluator: diode state set has unstable modes "
                                      f"(max Re lambda {lam.real.max():.3g} 1/s)")
            if np.linalg.cond(V) > 1e8:      # the modal form would lose accuracy (nearly defective A)
                raise SimulationError("crosstalk evaluator: the linearized circuit is nearly defective (eigenvector"
                                      f" condition {np.linalg.cond(V):.3g}); the modal PSS is not reliable")
            Vinv = np.linalg.inv(V)
            Bm = red.B @ self._S                                # (r, motors)
            Bdm = red.Bd @ self._S
            out_rows = np.vstack([self.ro_mat @ np.asarray(red.Oy)[self.ro_rows], np.asarray(Ev @ red.Oy)])
            sm.lam = lam
            sm.Wout = out_rows @ V                               # (3 + p, r) complex
            sm.beta = Vinv @ Bm                                  # (r, motors)
            sm.delta = Vinv @ Bdm
            Ow = np.vstack([self.ro_mat @ np.asarray(red.Ow)[self.ro_rows], np.asarray(Ev @ red.Ow)])
            Od = np.vstack([self.ro_mat @ np.asarray(red.Od)[self.ro_rows], np.asarray(Ev @ red.Od)])
            sm.Dw = Ow @ self._S                                 # (3 + p, motors)
            sm.Dd = Od @ self._S
        self._cache[key] = sm
        return sm

    def dc(self, vin):
        """Exact piecewise-linear DC answer for DAC values vin (6,) [V]: (mu_qp (3,), state model, switching
        functions (p,)). A cached diode-state set is accepted when all its switching functions are >= -tol."""
        w = self.w0.copy()
        w[self.vin_cols] = vin
        sm = self._last
        if sm is not None:
            g = sm.E @ w
            if np.all(g >= -sm.tol_g):
                return sm.R @ w + self.ro_off, sm, g
        # new state set: the engine's own operating-point search (greedy from the last set, then Lemke)
        from circuitqp.sim.op import operating_point
        self.misses += 1
        self.ckt.set_values({n: float(v) for n, v in zip(self.circ.rowsrc, vin)})
        operating_point(self.ckt, 0.0, hint=None if sm is None else sm.states)
        sm = self._model(self.ckt.states(), w)
        self._last = sm
        return sm.R @ w + self.ro_off, sm, sm.E @ w

    # ---------------------------------------------------------------------------- ripple
    def ripple(self, sm: _StateModel, duties, phase_t, check: bool = True):
        """Aggressor part at PWM phase time ``phase_t`` [s] in [0, T): (readout ripple (3,), min over a phase grid
        of each switching function's ripple (p,) or None)."""
        p = self.preset
        nout = 3
        if not self.agg_cols.size:
            return np.zeros(nout), None
        T = 1.0 / p.pwm_frequency
        times = np.concatenate([[phase_t], (np.arange(self.n_phase) + 0.5) * T / self.n_phase]) if check \
            else np.array([phase_t])
        d = _clip_duty(np.asarray(duties, float).reshape(-1), p)
        xi = modal_pss(sm.lam, sm.beta, sm.delta, d, T, p.pwm_edge, p.pwm_amplitude, times)   # (r, M, P)
        ys = (sm.Wout @ xi.sum(axis=1)).real
        for m in range(p.n_motors):
            w, wd = wave_at(d[m], T, p.pwm_edge, p.pwm_amplitude, times)
            ys += sm.Dw[:, m:m + 1] * w[None] + sm.Dd[:, m:m + 1] * wd[None]
        gmin = ys[nout:].min(axis=1) if check else None
        return ys[:nout, 0], gmin

    def solve(self, lb, ub, duties, t_sample: float, check: bool = True):
        """Analog mu_qp (3,) [m/s^2] sampled at ``t_sample`` [s] for the box lb..ub (3,) and motor duties; see the
        class docstring for info."""
        vin = self.circ.dac_values(lb, ub)
        x_dc, sm, g = self.dc(vin)
        T = 1.0 / self.preset.pwm_frequency
        ph = math.fmod(t_sample, T)
        ph = ph + T if ph < 0 else ph
        rip, gmin = self.ripple(sm, duties, ph, check=check)
        flip = bool(np.any(g + gmin < -sm.tol_g)) if gmin is not None else False
        return x_dc + rip, {"dc": x_dc, "ripple": rip, "states": sm.states, "flip_risk": flip, "phase": ph / T,
                            "vin": vin}


# ------------------------------------------------------------------------------------------------ validation
def transient_reference(ev: CrosstalkEvaluator, lb, ub, duties, periods_settle: float = 160.0,
                        samples_per_period: int = 8, method: str = "exact"):
    """Native transient (``circuitqp.sim.transient``, exact engine) of the same netlist with the given DAC box and
    motor duties, run from its DC operating point for ``periods_settle`` PWM periods plus one; returns (times
    (k,) phase times in [0, T) [s], transient readout (3, k) [m/s^2] sampled on the last period, evaluator
    readout (3, k) at the same phases). ``method``: the native engine, "exact" or "bdf"."""
    from circuitqp.sim import transient as tr
    p = ev.preset
    T = 1.0 / p.pwm_frequency
    vin = ev.circ.dac_values(lb, ub)
    nl, _ = build_netlist(ev.circ, p, duties=np.asarray(duties, float), vin=vin)
    step = T / samples_per_period
    n_total = int(round(periods_settle)) + 1
    stop = n_total * T
    res = tr.transient(nl, step, stop, stability=False, method=method)
    y = res.readout(nl.readout)
    k0 = int(round((n_total - 1) * T / step))
    tt = res.time[k0:k0 + samples_per_period]
    yt = y[:, k0:k0 + samples_per_period]
    ph = np.mod(tt, T)
    ph = np.where(ph > T * (1 - 1e-9), 0.0, ph)
    ye = np.column_stack([ev.solve(lb, ub, duties, float(t), check=False)[0] for t in ph])
    return ph, yt, ye
