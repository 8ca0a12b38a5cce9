"""Dynamic evaluation of one Monte Carlo sample: op-amp realization, eigen-stability, settling after a DAC step.

For a varied ideal array (:func:`circuitqp.board.variations.apply_variations`) :func:`evaluate_dynamic`

1. realizes it with op-amp NICs (``circuitqp.realize.realize(.., "opamp", part=...)``, the ``REFERENCE`` NIC
   design and board parasitics by default) and applies the realized-stage sources (op-amp GBW, offset, rails,
   crosstalk: :func:`circuitqp.board.variations.apply_realized`);
2. checks small-signal stability at the DC operating point of the new inputs (``circuitqp.sim.stability``,
   eigenvalues of the linearization for that diode set) and at the diode set the transient ends in;
3. runs the native transient (``circuitqp.sim.transient``) from a DAC update: the row sources step from their
   previous values (0 V with ``step="rest"``, or ``(1 - step) v`` for a fraction ``step``) to the sample's values
   at t = 0 (``realize.input_step``, 1 ns ramp) and measures the settling time (``circuitqp.sim.metrics``) to one
   ADC LSB of each bounded output's range (``settle_bits``; 1 % of the waveform's swing for unbounded outputs).
   From rest every row diode sits at 0 V, a degenerate complementarity problem; when the operating point's Lemke
   pivoting fails there, the run starts from the zero state instead (``uic``: every capacitor discharged, equal to
   the rest state up to the op-amp offsets) and the record's ``start`` says so;
4. reads the outputs at the ADC sample instant ``t_adc`` (default: the end of the run; with a crosstalk aggressor
   the last instant before it at the sampled phase of the aggressor period) through the measurement sources (ADC).

Cost: about 0.3-1 s per MAV sample on one core (transient from rest, 26 diode events), so the report runs it on a
small subset of the Monte Carlo samples (``samples``: indices 0 .. samples-1 of a sweep).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from circuitqp.errors import CircuitQPError, InputError, SimulationError
from circuitqp.realize import REFERENCE, AutoComp


class DynamicConfigError(InputError):
    """Bad dynamic-evaluation settings (subset size, step, horizon, op-amp part)."""


@dataclass
class DynamicConfig:
    """Settings of the dynamic evaluation (SI units): ``samples`` sweep indices evaluated (0 = off); op-amp
    ``part`` (a name in ``circuitqp.devices.opamp.PARTS``) and the NIC design; parasitic capacitances (F) per net
    class; ``step`` "rest" or a fraction in (0, 1]; ``stop`` horizon (s); ``dt`` output step (s, default
    min(stop / 1000, aggressor period / 40)); ``t_adc`` ADC sample time (s, default ``stop``); ``settle_bits``;
    ``waves``: how many of the evaluated samples keep a decimated readout waveform (for plots).

    Defaults are ``circuitqp.realize.REFERENCE`` (the fast board): ``nic_comp`` "auto" (a capacitor across each
    NIC's set resistor sized from its port capacitance, ``nic_comp_excess``; a capacitance in F across R2, e.g.
    1e-9 for ``PREVIOUS_REFERENCE``, or an ``AutoComp`` / its dict are accepted too) and ``nic_margin`` "auto"
    (``realize``: only NICs with DC headroom below ``nic_min_headroom`` strengthened, scaled until the DC readout
    moves by <= 1e-4 relative; or a fraction for every NIC, 0 = exact)."""

    samples: int = 8
    part: str = REFERENCE["part"]
    nic_port: str = REFERENCE["nic_port"]
    nic_ratio: float = REFERENCE["nic_ratio"]
    nic_r2: float = REFERENCE["nic_r2"]
    nic_comp: object = REFERENCE["nic_comp"]
    nic_comp_excess: float | None = REFERENCE.get("nic_comp_excess")
    nic_margin: object = REFERENCE["nic_margin"]
    nic_min_headroom: float = REFERENCE["nic_min_headroom"]
    c_variable: float = REFERENCE["c_variable"]
    c_row: float = REFERENCE["c_row"]
    c_nic: float = REFERENCE["c_nic"]
    step: object = "rest"
    stop: float = REFERENCE["stop"]
    dt: float | None = None
    t_adc: float | None = None
    settle_bits: int = 12
    waves: int = 3

    def check(self) -> "DynamicConfig":
        from circuitqp.devices.opamp import PARTS
        if isinstance(self.samples, bool) or not isinstance(self.samples, (int, np.integer)) or self.samples < 0:
            raise DynamicConfigError(f"dynamic samples {self.samples!r} must be an integer >= 0")
        if str(self.part).upper() not in PARTS:
            raise DynamicConfigError(f"op-amp part {self.part!r}: known parts {', '.join(sorted(PARTS))}")
        self.part = str(self.part).upper()
        if self.nic_port not in ("ocs", "scs"):
            raise DynamicConfigError(f"nic_port {self.nic_port!r}: use 'ocs' or 'scs'")
        for k in ("nic_ratio", "nic_r2"):
            if not (np.isfinite(getattr(self, k)) and getattr(self, k) > 0):
                raise DynamicConfigError(f"{k} = {getattr(self, k)!r} must be > 0")
        if isinstance(self.nic_comp, dict):
            try:
                self.nic_comp = AutoComp(**self.nic_comp)
            except TypeError as e:
                raise DynamicConfigError(f"nic_comp {self.nic_comp!r}: an AutoComp needs excess, floor, "
                                         f"digipot_ratio ({e})") from None
        if isinstance(self.nic_comp, (str, AutoComp)):
            if isinstance(self.nic_comp, str) and self.nic_comp != "auto":
                raise DynamicConfigError(f"nic_comp {self.nic_comp!r}: use a capacitance in F, 'auto' or an AutoComp")
            if self.nic_port != "ocs":
                raise DynamicConfigError(f"nic_comp {self.nic_comp!r} sizes the compensation of 'ocs' NICs; "
                                         f"nic_port is {self.nic_port!r}")
        elif isinstance(self.nic_comp, bool) or not isinstance(self.nic_comp, (int, float, np.floating)) \
                or not (np.isfinite(self.nic_comp) and self.nic_comp >= 0):
            raise DynamicConfigError(f"nic_comp = {self.nic_comp!r}: use a capacitance >= 0 F, 'auto' or an AutoComp")
        if self.nic_comp_excess is not None and not (
                isinstance(self.nic_comp_excess, (int, float)) and not isinstance(self.nic_comp_excess, bool)
                and np.isfinite(self.nic_comp_excess) and self.nic_comp_excess > -1):
            raise DynamicConfigError(f"nic_comp_excess = {self.nic_comp_excess!r}: must be a finite fraction > -1")
        if isinstance(self.nic_margin, str):
            if self.nic_margin != "auto":
                raise DynamicConfigError(f"nic_margin {self.nic_margin!r}: use a fraction with |margin| < 1 or 'auto'")
        elif isinstance(self.nic_margin, bool) or not isinstance(self.nic_margin, (int, float, np.floating)) \
                or not (np.isfinite(self.nic_margin) and abs(self.nic_margin) < 1):
            raise DynamicConfigError(f"nic_margin = {self.nic_margin!r}: use a fraction with |margin| < 1 or 'auto'")
        if not (isinstance(self.nic_min_headroom, (int, float)) and 0 <= self.nic_min_headroom < 1):
            raise DynamicConfigError(f"nic_min_headroom = {self.nic_min_headroom!r} must be in [0, 1)")
        for k in ("c_variable", "c_row", "c_nic"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise DynamicConfigError(f"{k} = {v!r} F must be a finite capacitance >= 0")
        if self.step != "rest" and not (isinstance(self.step, (int, float)) and 0 < self.step <= 1):
            raise DynamicConfigError(f"step {self.step!r}: use 'rest' or a fraction in (0, 1]")
        if not (np.isfinite(self.stop) and self.stop > 0):
            raise DynamicConfigError(f"stop {self.stop!r} s must be > 0")
        if self.dt is not None and not (0 < self.dt < self.stop):
            raise DynamicConfigError(f"dt {self.dt!r} s must be in (0, stop)")
        if self.t_adc is not None and not (0 < self.t_adc <= self.stop):
            raise DynamicConfigError(f"t_adc {self.t_adc!r} s must be in (0, stop]")
        if isinstance(self.settle_bits, bool) or not isinstance(self.settle_bits, (int, np.integer)) \
                or not 1 <= self.settle_bits <= 24:
            raise DynamicConfigError(f"settle_bits {self.settle_bits!r} must be an integer in 1..24")
        if isinstance(self.waves, bool) or not isinstance(self.waves, (int, np.integer)) or self.waves < 0:
            raise DynamicConfigError(f"waves {self.waves!r} must be an integer >= 0")
        return self

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d) -> "DynamicConfig":
        if isinstance(d, DynamicConfig):
            return d.check()
        try:
            return cls(**dict(d)).check()
        except TypeError as e:
            raise DynamicConfigError(f"dynamic config: {e}") from None


def realize_sample(nl, cfg: DynamicConfig, variations, rng):
    """Op-amp realization of the (varied) ideal netlist ``nl`` with the board parasitics and the realized-stage
    sources applied (a new netlist)."""
    from circuitqp.board.variations import apply_realized
    from circuitqp.realize import Parasitics, realize
    par = Parasitics(c_variable=cfg.c_variable, c_row=cfg.c_row, c_nic=cfg.c_nic)
    excess = cfg.nic_comp_excess if isinstance(cfg.nic_comp, str) else None     # an AutoComp carries its own
    r = realize(nl, "opamp", part=cfg.part, nic_port=cfg.nic_port, nic_ratio=cfg.nic_ratio, nic_r2=cfg.nic_r2,
                nic_comp=cfg.nic_comp, nic_comp_excess=excess, nic_margin=cfg.nic_margin,
                nic_min_headroom=cfg.nic_min_headroom, parasitics=par)
    return apply_realized(r, variations, rng)


def _eps(Y, out_range, bits):
    from circuitqp.sim.metrics import tolerance
    e = tolerance(Y)                                   # 1 % of each output's swing
    if out_range is not None:
        r = np.asarray(out_range, float)
        fin = np.isfinite(r) & (r > 0)
        e = np.where(fin, np.where(fin, r, 1.0) / 2.0 ** bits, e)
    return e


def adc_instant(t_adc: float, meta: dict) -> float:
    """ADC sample time (s): ``t_adc``, or with an aggressor the last instant <= t_adc at the recorded phase."""
    ph = meta.get("adc_phase")
    if not ph:
        return float(t_adc)
    per = 1.0 / ph["frequency"]
    k = np.floor((t_adc - ph["phase"] * per) / per)
    return float(max(k, 0) * per + ph["phase"] * per)


def quiet(nl):
    """(copy of ``nl`` with every aggressor source held at its DC offset, {source name: original waveform})."""
    from circuitqp.realize import copy_netlist
    q = copy_netlist(nl)
    waves = {}
    for c in q.components:
        if c.kind == "V" and c.role == "aggressor" and c.wave is not None:
            waves[c.name] = c.wave
            c.wave = None
    return q, waves


def ripple(nl, sources, times, harmonics: int = 256) -> np.ndarray:
    """Readout ripple (n, len(times)) from :func:`ripple_nodes` through the readout matrix."""
    v = ripple_nodes(nl, sources, times, harmonics)
    M = np.asarray(nl.readout.dense(), float)
    V = np.vstack([v[n] if n != "0" else np.zeros(np.size(times)) for n in nl.readout.nodes])
    return M @ V


def ripple_nodes(nl, sources, times, harmonics: int = 256) -> dict:
    """Periodic steady-state ripple {readout node: (len(times),) V} caused by the aggressor sources of ``nl`` (names
    in ``sources``, PULSE waves as ``realize.Aggressor`` builds them; their DC offsets are in ``nl``), linearized
    at the DC operating point of ``nl`` (the diode set it selects): v~(t) = Re sum_k 2 c_k H(j k w) e^{j k w t}
    with H(s) = (G + s C)^-1 U[:, agg] and c_k the Fourier coefficients of the pulse (k = 1..harmonics). Valid
    while the ripple does not switch a diode (small-signal crosstalk); ``times`` in s from a rising edge."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from circuitqp.netlist.waveforms import Pulse
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.op import operating_point
    times = np.atleast_1d(np.asarray(times, float))
    base, waves = quiet(nl)
    base_ck = Circuit(base)
    x0 = operating_point(base_ck)
    G = base_ck.G
    if base_ck.nl:
        G = G + base_ck.nonlinear(x0)[1]
    C = base_ck.C
    nodes = [n for n in nl.readout.nodes if n != "0"]
    rows = [base_ck.names.index(n) for n in nodes]
    out = np.zeros((len(nodes), times.size))
    for name in sources:
        if name not in waves:
            continue
        s = base_ck.source_names.index(name)
        col = base_ck.U[:, s].toarray().ravel()
        wv = waves[name]
        pw = Pulse(*[float(v) for v in wv[1:]]) if wv[0] == "PULSE" else None
        if pw is None:
            raise InputError(f"ripple: {name} has a {wv[0]} waveform, expected PULSE")
        per = float(wv[7])
        K = 8192
        tt = np.arange(K) / K * per
        c = np.fft.rfft(pw.values(tt)) / K                  # c_k, k = 0..K/2
        w0 = 2 * np.pi / per
        for k in range(1, harmonics + 1):
            if abs(c[k]) < 1e-12 * abs(c[1]):
                continue
            A = sp.csc_matrix(G + 1j * k * w0 * C)
            h = spla.spsolve(A, col.astype(complex))[rows]
            out += 2.0 * np.real(np.outer(h * c[k], np.exp(1j * k * w0 * times)))
    return {n: out[i] for i, n in enumerate(nodes)}


def evaluate_dynamic(nl, variations, cfg: DynamicConfig, rng, x_ref, out_range=None, keep_wave: bool = False) -> dict:
    """Stability, settling time and ADC-instant error of one varied ideal netlist ``nl`` (see module docstring).

    Returns {"stable": bool, "max_re_1_per_s": largest real part of the operating-point eigenvalues (1/s),
    "settling_time_s": s or None (unstable or not settled within ``stop``), "x_dyn" (n,), "err_dyn" (n,) at the ADC
    instant, "t_adc_s", "wave": {"t": (T,), "x": (n, T)} when ``keep_wave``}; on a simulation failure
    {"stable": None, "dyn_error": message}."""
    from circuitqp.board.variations import measure
    from circuitqp.realize import input_step
    from circuitqp.sim.metrics import settling_time
    from circuitqp.sim.stability import analyze_netlist
    from circuitqp.sim.transient import transient
    try:
        r = realize_sample(nl, cfg, variations, rng)
        q, waves = quiet(r)                     # the aggressor enters through the linear ripple model below
        verdict = analyze_netlist(q)
        dom = verdict.dominant()
        out = {"stable": bool(verdict.stable), "max_re_1_per_s": None if dom is None else dom["re"],
               "settling_time_s": None, "x_dyn": None, "err_dyn": None}
        srcs = {c.name: c.value or 0.0 for c in q.by_role("rowsrc")}
        pre = q if not srcs else None
        from circuitqp.realize import copy_netlist
        pre = copy_netlist(q)
        for name, v in srcs.items():
            pre[name].value = 0.0 if cfg.step == "rest" else (1.0 - float(cfg.step)) * v
        st = input_step(pre, srcs, t_rise=1e-9)
        try:
            res = transient(st, cfg.dt or cfg.stop / 1000.0, cfg.stop)
            out["start"] = "operating point"
        except SimulationError as e:
            if cfg.step != "rest" or "Lemke" not in str(e):
                raise
            # from rest every row input is 0 V and every row diode sits at 0 V: a degenerate complementarity
            # problem the operating point's Lemke pivoting may cycle on. The rest state is then the zero state
            # (every capacitor discharged, uic), which it equals up to the op-amp offsets (uV, below the ADC LSB)
            res = transient(st, cfg.dt or cfg.stop / 1000.0, cfg.stop, uic=True)
            out["start"] = f"zero state (uic): the rest state's operating point failed ({e})"
        stable = bool(verdict.stable and res.stable)
        out["stable"] = stable
        t = res.time
        Y = res.readout(q.readout)
        if stable:
            out["settling_time_s"] = settling_time(t, Y, eps=_eps(Y, out_range, cfg.settle_bits))
            ta = adc_instant(cfg.t_adc or cfg.stop, r.meta)
            volts = {n: float(np.interp(ta, t, res.node(n))) for n in q.readout.nodes if n != "0"}
            volts["0"] = 0.0
            if waves:
                ph = r.meta["adc_phase"]
                rip = ripple_nodes(r, list(waves), [ph["phase"] / ph["frequency"]])
                for n, dv in rip.items():
                    volts[n] += float(dv[0])
                out["ripple"] = {n: float(dv[0]) for n, dv in rip.items()}
            x = measure(volts, r, variations)
            out.update(x_dyn=[float(v) for v in x], err_dyn=[float(v) for v in x - np.asarray(x_ref, float)],
                       t_adc_s=ta)
        if keep_wave:
            idx = np.unique(np.linspace(0, t.size - 1, min(t.size, 300)).round().astype(int))
            out["wave"] = {"t": t[idx].tolist(),
                           "x": [[float(v) if np.isfinite(v) else None for v in row] for row in Y[:, idx]]}
        return out
    except CircuitQPError as e:
        return {"stable": None, "settling_time_s": None, "x_dyn": None, "err_dyn": None,
                "dyn_error": f"{type(e).__name__}: {e}"}
