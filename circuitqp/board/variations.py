"""Named, parameterized variation sources applied to a copy of a QP-array netlist (IR).

Each source is a small dataclass with ``validate(netlist)`` (checks parameters and that the netlist has the elements
it acts on; raises the :class:`VariationError` family before any work) and ``apply(netlist, rng)``, which changes
element values of a netlist the caller owns. :func:`apply_variations` copies the nominal netlist first, so the
original is never mutated. Sources that act on the measurement (ADC quantization) implement ``measure(voltages)``
instead, applied by :func:`measure` to the node voltages before the readout map. Sources marked (realized) act on
the op-amp realization (``realize(netlist, "opamp")``) through :func:`apply_realized`; they need the dynamic
evaluation of :mod:`circuitqp.analysis.dynamic` (:func:`apply_variations` skips them).

Sources (``make_variation(name, **params)`` / :data:`REGISTRY`):

==================  =====================================================================================
``resistor_tol``    every positive resistor ``R`` (optionally filtered by role/name): R (1 + e), e uniform in
                    [-tol, tol] or gaussian with sigma = tol / 3 (tolerance read as the 3-sigma bound)
``eseries``         snap resistors (and, optionally, the NICs' set resistance 1/g) to the nearest E24/E96/E192
``nic_mismatch``    NIC realizes g' = g (1 - margin) (1 + e1) / ((1 + e_set)(1 + e2)), Z = -R_set R2 / R1 with
                    three independent resistor errors of tolerance ``tol`` (same distributions as above)
``dac``             row sources (role ``rowsrc``) quantized to N bits over [v_min, v_max] (nearest code)
``adc``             variable-node voltages quantized to N bits over [v_min, v_max] before the readout
``digipot``         flagged resistors (``meta["digipot"]`` or the listed rows) become rheostats
                    R = R_W + R_FS code / 2**bits, nearest code in [0, 2**bits]
``opamp_gbw``       (realized) every op-amp's GBW (1 + e), e of tolerance ``spread_pct`` %, drawn per op-amp
``opamp_offset``    (realized) input offset per op-amp, uniform in +-``vos_v`` V (or gaussian, 3-sigma)
``opamp_rails``     (realized) supply rails V+ (1 + e1), V- (1 + e2), tolerance ``tol_pct`` %
``crosstalk``       (realized) ``c_pair`` F between adjacent nets, PWM aggressor (``amplitude`` V, ``frequency``
                    Hz) through ``c_aggressor`` F into victim nets; ADC ``sample_phase`` of the aggressor period
==================  =====================================================================================

Tolerances are in percent (``tol_pct=1.0`` is 1 %). Randomness comes only from the ``rng``
(:class:`numpy.random.Generator`) passed in, so a sample is reproducible from its seed.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from circuitqp.errors import InputError, RangeError
from circuitqp.board import eseries
from circuitqp.netlist.ir import Netlist


class VariationError(InputError):
    """A variation source has bad parameters or does not apply to the netlist."""


class UnknownVariationError(VariationError):
    """The variation name is not in the registry."""


class ToleranceError(VariationError):
    """A tolerance is negative or not finite."""


class BitsError(VariationError):
    """An N-bit resolution is not a positive integer."""


class NegativeValueError(VariationError):
    """A capacitance, voltage, frequency or other physical parameter is negative or not finite."""


def _check_tol(tol_pct, what: str) -> float:
    try:
        t = float(tol_pct)
    except (TypeError, ValueError):
        raise ToleranceError(f"{what}: tolerance {tol_pct!r} is not a number (percent)") from None
    if not math.isfinite(t) or t < 0:
        raise ToleranceError(f"{what}: tolerance {tol_pct!r} % must be a finite number >= 0")
    if t >= 100:
        raise ToleranceError(f"{what}: tolerance {tol_pct!r} % must be below 100 % (values would turn negative)")
    return t


def _check_bits(bits, what: str) -> int:
    if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)) or bits <= 0 or bits > 32:
        raise BitsError(f"{what}: bits {bits!r} must be an integer in 1..32")
    return int(bits)


def _check_dist(dist: str, what: str) -> str:
    if dist not in ("uniform", "gaussian"):
        raise VariationError(f"{what}: distribution {dist!r}: use 'uniform' or 'gaussian'")
    return dist


def _draw(rng: np.random.Generator, dist: str, tol: float, size: int) -> np.ndarray:
    """Relative errors (size,): uniform in [-tol, tol] or gaussian with sigma = tol / 3 (tol relative, not %)."""
    if dist == "uniform":
        return rng.uniform(-tol, tol, size)
    return rng.normal(0.0, tol / 3.0, size)


def _select(nl: Netlist, kind: str, roles, names, pred=None) -> list:
    out = []
    for c in nl.components:
        if c.kind != kind:
            continue
        if roles is not None and c.role not in roles:
            continue
        if names is not None and c.name not in names:
            continue
        if pred is not None and not pred(c):
            continue
        out.append(c)
    return out


def _negres(nl: Netlist) -> list:
    """Negative resistors: role ``negres`` or self-controlled G elements of negative conductance."""
    return [c for c in nl.by_kind("G") if c.role == "negres" or (
        c.nodes[0] == c.nodes[2] and c.nodes[1] == c.nodes[3] and (c.value or 0.0) < 0)]


class Variation:
    """Base class: ``name`` (registry key), ``validate(nl)``, ``apply(nl, rng)``, ``measure(volts)``, ``spec()``."""

    name = "base"
    random = True

    def validate(self, nl: Netlist) -> None:   # pragma: no cover - overridden
        pass

    def apply(self, nl: Netlist, rng: np.random.Generator) -> None:
        pass

    def measure(self, voltages: dict, nodes) -> dict:
        return voltages

    def spec(self) -> dict:
        """JSON-ready {"name", **params}; ``make_variation(**spec)`` rebuilds the source."""
        d = {k: (list(v) if isinstance(v, (tuple, set, frozenset)) else v) for k, v in asdict(self).items()}
        return {"name": self.name, **d}


@dataclass
class ResistorTolerance(Variation):
    """Resistor tolerance ``tol_pct`` (%); ``dist`` "uniform" (U(-tol, tol)) or "gaussian" (sigma = tol/3).
    ``roles``/``names`` restrict the resistors (None = all ``R`` elements)."""

    tol_pct: float = 1.0
    dist: str = "uniform"
    roles: list | None = None
    names: list | None = None
    name = "resistor_tol"

    def validate(self, nl):
        _check_tol(self.tol_pct, self.name)
        _check_dist(self.dist, self.name)
        if not _select(nl, "R", self.roles, self.names):
            raise VariationError(f"{self.name}: no resistor matches roles={self.roles} names={self.names}")

    def apply(self, nl, rng):
        comps = _select(nl, "R", self.roles, self.names)
        e = _draw(rng, self.dist, self.tol_pct / 100.0, len(comps))
        for c, ei in zip(comps, e):
            c.value = c.value * (1.0 + ei)


@dataclass
class ESeriesQuantization(Variation):
    """Snap resistors (ohm) to the nearest member of ``series`` (E24, E96 or E192; any IEC 60063 series works);
    ``negres``: also snap the NIC set resistance 1/|g| (S). Deterministic. Relative error <=
    ``eseries.worst_case_error(series)``."""

    series: str = "E96"
    negres: bool = True
    roles: list | None = None
    name = "eseries"
    random = False

    def validate(self, nl):
        try:
            eseries.normalize(self.series)
        except InputError as e:
            raise VariationError(f"{self.name}: {e}") from None

    def apply(self, nl, rng):
        for c in _select(nl, "R", self.roles, None):
            c.value = _snap(c.value, self.series, c.name)
        if self.negres:
            for c in _negres(nl):
                c.value = -1.0 / _snap(-1.0 / c.value, self.series, c.name)


def _snap(value: float, series: str, what: str) -> float:
    lo = 10.0 ** math.floor(math.log10(value))
    return eseries.snap(value, series, vmin=lo, vmax=lo * 10.0, what=what) if value > 0 else value


@dataclass
class NICMismatch(Variation):
    """Negative-resistor (NIC) mismatch: g' = g (1 - margin)(1 + e1) / ((1 + e_set)(1 + e2)) for Z = -R_set R2/R1,
    each e of tolerance ``tol_pct`` (%); ``margin`` > 0 makes every NIC weaker (fraction, e.g. 0.03). ``matched``:
    g starts from the row's realized star conductance sum (apply after ``resistor_tol``), not the nominal g."""

    tol_pct: float = 0.1
    dist: str = "uniform"
    margin: float = 0.0
    matched: bool = False
    name = "nic_mismatch"

    def validate(self, nl):
        _check_tol(self.tol_pct, self.name)
        _check_dist(self.dist, self.name)
        if not (math.isfinite(self.margin) and -1 < self.margin < 1):
            raise VariationError(f"{self.name}: margin {self.margin!r} must be a fraction in (-1, 1)")
        if not _negres(nl):
            raise VariationError(f"{self.name}: the netlist has no negative resistors")

    def apply(self, nl, rng):
        comps = _negres(nl)
        if self.matched:   # set resistor trimmed to the row's (already varied) star resistors, as the BOM builds it
            stars = {}
            for c in nl.by_kind("R"):
                if c.role == "star" and "row" in c.meta:
                    stars[c.meta["row"]] = stars.get(c.meta["row"], 0.0) + 1.0 / c.value
            for c in comps:
                if c.meta.get("row") in stars:
                    c.value = -stars[c.meta["row"]]
        e = _draw(rng, self.dist, self.tol_pct / 100.0, 3 * len(comps)).reshape(len(comps), 3)
        for c, (e1, es, e2) in zip(comps, e):
            c.value = c.value * (1.0 - self.margin) * (1.0 + e1) / ((1.0 + es) * (1.0 + e2))


def quantize(v, bits: int, v_min: float, v_max: float) -> np.ndarray:
    """Nearest of 2**bits codes v_min + k LSB, LSB = (v_max - v_min) / 2**bits, k = 0..2**bits - 1 (V). Values
    inside [v_min, v_max - LSB] are within LSB/2; outside they clip to the end codes."""
    lsb = (v_max - v_min) / 2.0 ** bits
    k = np.clip(np.round((np.asarray(v, float) - v_min) / lsb), 0, 2 ** bits - 1)
    return v_min + k * lsb


#: Converter presets. Voltages are relative to the array ground, which sits at mid-reference.
#: MAX5725 (Maxim/Analog Devices data sheet "MAX5723/MAX5724/MAX5725 Ultra-Small, Octal-Channel, 8-/10-/12-Bit
#: Buffered Output DACs with Internal Reference and SPI Interface", 19-6432): 12-bit, 8 channels, internal
#: reference 2.048/2.500/4.096 V or external reference up to VDDA (<= 5.5 V); here 5 V external -> +-2.5 V.
#: STM32F405 ADC (ST DS8626, STM32F405xx/407xx data sheet, "12-bit ADC characteristics"): 12-bit SAR, VREF+ up to
#: VDDA (1.8..3.6 V), total unadjusted error +-2 LSB typical; here VREF+ = 3.3 V, ground at 1.65 V -> +-1.65 V.
CONVERTER_PRESETS = {
    "MAX5725": {"bits": 12, "v_min": -2.5, "v_max": 2.5},
    "STM32F405": {"bits": 12, "v_min": -1.65, "v_max": 1.65},
}


def _converter_params(self, what):
    if self.preset is not None:
        if self.preset not in CONVERTER_PRESETS:
            raise VariationError(f"{what}: unknown preset {self.preset!r}; choose one of {sorted(CONVERTER_PRESETS)}")
        p = CONVERTER_PRESETS[self.preset]
        bits = self.bits if self.bits is not None else p["bits"]
        lo = p["v_min"] if self.v_min is None else self.v_min
        hi = p["v_max"] if self.v_max is None else self.v_max
    else:
        bits, lo, hi = (12 if self.bits is None else self.bits), self.v_min, self.v_max
        if lo is None or hi is None:
            raise VariationError(f"{what}: give v_min and v_max (V) or a preset")
    bits = _check_bits(bits, what)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise VariationError(f"{what}: range [{lo}, {hi}] V must be finite with v_min < v_max")
    return bits, float(lo), float(hi)


@dataclass
class _Converter(Variation):
    """A data converter: ``bits`` over [v_min, v_max] (V), each taken from ``preset`` when not given."""

    bits: int | None = None
    v_min: float | None = None
    v_max: float | None = None
    preset: str | None = None
    random = False

    def params(self):
        return _converter_params(self, self.name)


@dataclass
class DACQuantization(_Converter):
    """Row-input DAC: every ``rowsrc`` V source quantized to ``bits`` over [v_min, v_max] (V), or a ``preset``
    ("MAX5725", default 12 bit over +-2.5 V). A source outside the range is an error (it would clip)."""

    preset: str | None = "MAX5725"
    name = "dac"

    def validate(self, nl):
        bits, lo, hi = self.params()
        srcs = _select(nl, "V", ["rowsrc"], None)
        if not srcs:
            raise VariationError(f"{self.name}: the netlist has no row sources (role 'rowsrc')")
        for c in srcs:
            if not lo <= (c.value or 0.0) <= hi:
                raise RangeError(f"{self.name}: source {c.name} = {c.value:.4g} V is outside the DAC range "
                                 f"[{lo:g}, {hi:g}] V")

    def apply(self, nl, rng):
        bits, lo, hi = self.params()
        for c in _select(nl, "V", ["rowsrc"], None):
            c.value = float(quantize(c.value or 0.0, bits, lo, hi))


@dataclass
class ADCQuantization(_Converter):
    """Output ADC: the readout's node voltages quantized to ``bits`` over [v_min, v_max] (V) before the readout
    map, or a ``preset`` ("STM32F405", 12 bit over +-1.65 V about the array ground)."""

    preset: str | None = "STM32F405"
    name = "adc"

    def validate(self, nl):
        self.params()
        if nl.readout is None:
            raise VariationError(f"{self.name}: the netlist has no readout map (nothing to measure)")

    def measure(self, voltages, nodes):
        bits, lo, hi = self.params()
        out = dict(voltages)
        for n in nodes:
            if n != "0":
                out[n] = float(quantize(voltages[n], bits, lo, hi))
        return out


@dataclass
class Digipot(Variation):
    """Digital potentiometer as rheostat for the flagged resistors (``meta["digipot"]``) or the star resistors of
    ``rows``: R = r_wiper + r_full * code / 2**bits, nearest code in [0, 2**bits] (ohm). Defaults: MCP4251-104
    (8 bit, 100 kohm, 75 ohm typical wiper resistance; Microchip MCP414X/416X/424X/426X data sheet). A resistor above r_full + r_wiper is a RangeError."""

    bits: int = 8
    r_full: float = 100e3
    r_wiper: float = 75.0
    rows: list | None = None
    name = "digipot"
    random = False

    def targets(self, nl):
        if self.rows is not None:
            return [c for c in nl.by_kind("R") if c.role == "star" and c.meta.get("row") in set(self.rows)]
        return [c for c in nl.by_kind("R") if c.meta.get("digipot")]

    def validate(self, nl):
        _check_bits(self.bits, self.name)
        if not (self.r_full > 0 and math.isfinite(self.r_full)):
            raise VariationError(f"{self.name}: r_full {self.r_full!r} ohm must be positive")
        if not (self.r_wiper >= 0 and math.isfinite(self.r_wiper)):
            raise VariationError(f"{self.name}: r_wiper {self.r_wiper!r} ohm must be >= 0")
        ts = self.targets(nl)
        if not ts:
            raise VariationError(f"{self.name}: no digipot resistors (no meta['digipot'] flag, rows={self.rows})")
        for c in ts:
            if not self.r_wiper <= c.value <= self.r_wiper + self.r_full:
                raise RangeError(f"{self.name}: {c.name} = {c.value:.5g} ohm is outside the digipot range "
                                 f"[{self.r_wiper:g}, {self.r_wiper + self.r_full:g}] ohm")

    def setting(self, r: float) -> tuple:
        """(code, realized ohm) for a target resistance r (ohm)."""
        steps = 2 ** self.bits
        code = int(np.clip(round((r - self.r_wiper) / self.r_full * steps), 0, steps))
        return code, self.r_wiper + self.r_full * code / steps

    def apply(self, nl, rng):
        for c in self.targets(nl):
            _, r = self.setting(c.value)
            c.value = max(r, 1e-3)   # code 0 with zero wiper resistance: keep the element positive


# ------------------------------------------------------------------------------------------------ realized stage
def _check_nonneg(v, what: str, unit: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise NegativeValueError(f"{what} {v!r} is not a number ({unit})") from None
    if not math.isfinite(x) or x < 0:
        raise NegativeValueError(f"{what} = {v!r} {unit} must be a finite number >= 0")
    return x


def opamps(nl: Netlist) -> list:
    """Op-amp macro-model prefixes (``meta["opamp"]``) of a realized netlist, in netlist order."""
    seen = []
    for c in nl.components:
        p = c.meta.get("opamp") if c.role in ("opamp", "nic_opamp", "sd_opamp") else None
        if p and p not in seen:
            seen.append(p)
    return seen


class RealizedVariation(Variation):
    """A source acting on the op-amp realization (``circuitqp.realize.realize(.., "opamp")``), not on the ideal
    array: it needs the dynamic evaluation (:mod:`circuitqp.analysis.dynamic`). ``validate(nl)`` checks the
    parameters always and the elements when ``nl`` is a realized netlist; ``apply`` changes the realized copy."""

    stage = "realized"

    def check(self) -> None:   # pragma: no cover - overridden
        pass

    def validate(self, nl):
        self.check()
        if nl.meta.get("realization", {}).get("type") == "opamp" and not opamps(nl):
            raise VariationError(f"{self.name}: the realized netlist has no op-amps")


@dataclass
class OpAmpGBW(RealizedVariation):
    """Gain-bandwidth spread: every op-amp's GBW becomes GBW (1 + e), e of tolerance ``spread_pct`` (%) drawn per
    op-amp (uniform or gaussian 3-sigma). The macro-model's integrator capacitor C_Y = gm / (2 pi GBW) is scaled,
    so the slew rate (gm V_w / C_Y) scales with the GBW, as for a faster or slower die of the same design."""

    spread_pct: float = 20.0
    dist: str = "uniform"
    name = "opamp_gbw"

    def check(self):
        _check_tol(self.spread_pct, self.name)
        _check_dist(self.dist, self.name)

    def apply(self, nl, rng):
        ps = opamps(nl)
        e = _draw(rng, self.dist, self.spread_pct / 100.0, len(ps))
        for p, ei in zip(ps, e):
            nl[f"C{p.upper()}_Y"].value /= (1.0 + ei)


@dataclass
class OpAmpOffset(RealizedVariation):
    """Input offset voltage per op-amp, uniform in [-vos_v, vos_v] or gaussian with sigma = vos_v / 3 (V); default
    0.2 mV (OPA365/OPA2365 maximum at 25 degC, TI SBOS365). Modelled as the current gm * V_os injected where the
    macro-model's input transconductance drives (the integrator, or the slew limiter's node), which is exactly an
    offset source in series with the non-inverting input."""

    vos_v: float = 200e-6
    dist: str = "uniform"
    name = "opamp_offset"

    def check(self):
        _check_nonneg(self.vos_v, f"{self.name}: vos_v", "V")
        if self.vos_v >= 0.1:
            raise VariationError(f"{self.name}: vos_v = {self.vos_v!r} V is not an input offset (use < 0.1 V)")
        _check_dist(self.dist, self.name)

    def apply(self, nl, rng):
        from circuitqp.netlist.ir import GROUND, Component
        ps = opamps(nl)
        v = _draw(rng, self.dist, self.vos_v, len(ps))
        for p, vi in zip(ps, v):
            P = p.upper()
            g = nl[f"G{P}_A"] if f"G{P}_A" in nl else nl[f"G{P}_B"]
            nl.add(Component("I", f"IOS_{P}", (GROUND, g.nodes[1]), float(g.value * vi), role="opamp_offset",
                             meta={"opamp": p, "vos_v": float(vi)}))


@dataclass
class RailSpread(RealizedVariation):
    """Supply-rail spread: V+ -> V+ (1 + e1), V- -> V- (1 + e2), one draw per sample (one supply for every op-amp),
    tolerance ``tol_pct`` (%) uniform or gaussian; the output clamps follow (rail minus the part's swing)."""

    tol_pct: float = 5.0
    dist: str = "uniform"
    name = "opamp_rails"

    def check(self):
        _check_tol(self.tol_pct, self.name)
        _check_dist(self.dist, self.name)

    def validate(self, nl):
        super().validate(nl)
        if nl.meta.get("realization", {}).get("type") == "opamp" and not nl.by_role("opamp_rail"):
            raise VariationError(f"{self.name}: the realized netlist has no op-amp rail sources")

    def apply(self, nl, rng):
        from circuitqp.devices.opamp import opamp_model
        real = nl.meta.get("realization", {})
        swing = opamp_model(real.get("part", "OPA2365")).swing
        e1, e2 = _draw(rng, self.dist, self.tol_pct / 100.0, 2)
        for c in nl.by_role("opamp_rail"):
            if c.name.endswith("_OH"):
                c.value = (c.value + swing) * (1.0 + e1) - swing
            elif c.name.endswith("_OL"):
                c.value = (c.value - swing) * (1.0 + e2) + swing


@dataclass
class Crosstalk(RealizedVariation):
    """Electrical crosstalk (F, V, Hz): coupling capacitance ``c_pair`` between each adjacent pair of the nets
    ``adjacency`` ("variable": the array's variable nets z*/zn* in netlist order, "row": c*/m*, or a list of net
    names — a tether bundle or PCB neighbour order), and a PWM aggressor (square wave ``amplitude`` V at
    ``frequency`` Hz, ``duty``, rise/fall ``edge`` s) coupled through ``c_aggressor`` into each net of ``victims`` (same choices). The ADC
    samples at ``sample_phase`` (fraction of the aggressor period after its rising edge, in [0, 1)); None draws the
    phase uniformly per sample (an unsynchronized ADC). Zero capacitances switch that part off."""

    c_pair: float = 1e-12
    c_aggressor: float = 1e-12
    amplitude: float = 3.3
    frequency: float = 100e3
    duty: float = 0.5
    edge: float = 20e-9
    adjacency: object = "variable"
    victims: object = "variable"
    sample_phase: float | None = None
    name = "crosstalk"

    def check(self):
        _check_nonneg(self.c_pair, f"{self.name}: c_pair", "F")
        _check_nonneg(self.c_aggressor, f"{self.name}: c_aggressor", "F")
        _check_nonneg(self.amplitude, f"{self.name}: amplitude", "V")
        f = _check_nonneg(self.frequency, f"{self.name}: frequency", "Hz")
        if f == 0:
            raise NegativeValueError(f"{self.name}: frequency must be > 0 Hz")
        if not (_check_nonneg(self.edge, f"{self.name}: edge", "s") > 0 and 2 * self.edge < 1.0 / f):
            raise VariationError(f"{self.name}: edge {self.edge!r} s must be > 0 and below half the period")
        if not (isinstance(self.duty, (int, float)) and 0 < self.duty < 1):
            raise VariationError(f"{self.name}: duty {self.duty!r} must be in (0, 1)")
        if self.sample_phase is not None and not (isinstance(self.sample_phase, (int, float))
                                                  and 0 <= self.sample_phase < 1):
            raise VariationError(f"{self.name}: sample_phase {self.sample_phase!r} must be in [0, 1) or None")
        for what in ("adjacency", "victims"):
            v = getattr(self, what)
            if not (v in ("variable", "row") or (isinstance(v, (list, tuple)) and all(isinstance(n, str) for n in v))):
                raise VariationError(f"{self.name}: {what} {v!r}: use 'variable', 'row' or a list of net names")

    def nets(self, nl: Netlist, which) -> list:
        from circuitqp.realize import net_class
        if isinstance(which, str):
            return [n for n in nl.nodes() if n != "0" and net_class(nl, n) == which]
        return [str(n).lower() for n in which]

    def validate(self, nl):
        self.check()
        if nl.meta.get("realization", {}).get("type") == "opamp":
            have = set(nl.nodes())
            for what in ("adjacency", "victims"):
                ns = self.nets(nl, getattr(self, what))
                if not ns:
                    raise VariationError(f"{self.name}: {what} {getattr(self, what)!r} selects no net")
                miss = [n for n in ns if n not in have]
                if miss:
                    raise VariationError(f"{self.name}: {what}: nets {miss} are not in the netlist")

    def apply(self, nl, rng):
        from circuitqp.realize import Aggressor, Parasitics, add_parasitics
        adj = [(self.nets(nl, self.adjacency), self.c_pair)] if self.c_pair > 0 else []
        agg = [Aggressor(self.nets(nl, self.victims), self.amplitude, self.frequency, self.c_aggressor,
                         duty=self.duty, edge=self.edge)] if self.c_aggressor > 0 and self.amplitude > 0 else []
        phase = float(rng.uniform(0.0, 1.0)) if self.sample_phase is None else float(self.sample_phase)
        new = add_parasitics(nl, Parasitics(adjacency=adj, aggressors=agg))
        new.meta["adc_phase"] = {"frequency": float(self.frequency), "phase": phase}
        return new


REGISTRY = {cls.name: cls for cls in (ResistorTolerance, ESeriesQuantization, NICMismatch, DACQuantization,
                                      ADCQuantization, Digipot, OpAmpGBW, OpAmpOffset, RailSpread, Crosstalk)}


def realized(variations) -> list:
    """The sources of ``variations`` that act on the op-amp realization."""
    return [v for v in parse_variations(variations) if getattr(v, "stage", "ideal") == "realized"]


def make_variation(name: str, **params) -> Variation:
    """Build a variation source by registry name; unknown names or parameters raise :class:`VariationError`."""
    if name not in REGISTRY:
        raise UnknownVariationError(f"unknown variation {name!r}; choose one of {', '.join(REGISTRY)}")
    cls = REGISTRY[name]
    try:
        v = cls(**params)
    except TypeError as e:
        raise VariationError(f"variation {name!r}: {e}") from None
    return v


def parse_variations(items) -> list:
    """Variation objects from a list of Variation instances, spec dicts ({"name": ..., params}) or names."""
    out = []
    for k, it in enumerate(items or []):
        if isinstance(it, Variation):
            out.append(it)
        elif isinstance(it, str):
            out.append(make_variation(it))
        elif isinstance(it, dict):
            d = dict(it)
            if "name" not in d:
                raise VariationError(f"variation #{k}: spec {it!r} has no 'name'")
            out.append(make_variation(d.pop("name"), **d))
        else:
            raise VariationError(f"variation #{k}: {it!r} is not a Variation, a spec dict or a name")
    return out


def validate_all(nl: Netlist, variations) -> list:
    """Parse and validate every source against ``nl`` (raises before any work); returns the Variation list."""
    vs = parse_variations(variations)
    for v in vs:
        v.validate(nl)
    return vs


def copy_for_variation(nl: Netlist) -> Netlist:
    """Copy of ``nl`` whose components can take new values without touching ``nl`` (components are copied;
    models, readout and component meta are shared read-only; ``nodeset`` hints are dropped)."""
    import copy
    out = Netlist(title=nl.title, components=[copy.copy(c) for c in nl.components], models=nl.models,
                  analyses=list(nl.analyses), options=dict(nl.options), readout=nl.readout,
                  meta={k: v for k, v in nl.meta.items() if k != "nodeset"})
    return out


def apply_variations(nl: Netlist, variations, rng: np.random.Generator) -> Netlist:
    """A varied copy of ``nl`` (the original is untouched); sources applied in list order."""
    out = copy_for_variation(nl)
    for v in parse_variations(variations):
        if getattr(v, "stage", "ideal") != "realized":
            v.apply(out, rng)
    return out


def apply_realized(nl: Netlist, variations, rng: np.random.Generator) -> Netlist:
    """Apply the realized-stage sources (op-amp GBW, offset, rails, crosstalk) in list order to ``nl``, a realized
    netlist the caller owns (e.g. fresh from ``realize``); returns the result (crosstalk returns a new netlist
    with the coupling capacitors and aggressor sources)."""
    for v in realized(variations):
        r = v.apply(nl, rng)
        if isinstance(r, Netlist):
            nl = r
    return nl


def measure(voltages: dict, nl: Netlist, variations) -> np.ndarray:
    """Readout x (n,) after the measurement sources (ADC) act on the node voltages (V)."""
    v = voltages
    for var in parse_variations(variations):
        v = var.measure(v, nl.readout.nodes)
    return nl.readout.apply(v)


def certificate_tol(tol=None) -> dict:
    """Per-condition certificate tolerances of a Monte Carlo sample (None: the "montecarlo" default, 1e-2)."""
    from circuitqp.certificate import _tol_dict, default_tol
    return default_tol("montecarlo") if tol is None else _tol_dict(tol)


def sample_certificate(qp, nl: Netlist, voltages: dict, x, x_ref, tol=None, moved_inputs: bool = False) -> dict:
    """Record fields ``certified`` (bool, or None when not computed) and ``certificate`` (its ``as_dict()`` or
    None) of one varied sample: the answer ``x`` (n,) as measured (after ADC quantization), the multipliers from
    the nominal readout's dual map on the sample's raw node voltages (V), certified against ``qp`` with
    reference ``x_ref``. Not computed without a QP, or when the sample moved the row inputs (it then answers
    another QP than ``qp``)."""
    from circuitqp.certificate import certify_voltages
    if qp is None or moved_inputs:
        return {"certified": None, "certificate": None}
    _, _, cert = certify_voltages(qp, nl.readout, voltages, x=x, reference_x=x_ref, tol=certificate_tol(tol))
    d = cert.as_dict()
    d["failures"] = d["failures"][:5]
    return {"certified": bool(cert.ok), "certificate": d}
