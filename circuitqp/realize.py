"""Realizations of a QP array netlist and the parasitics model builder.

``realize(netlist, "ideal")`` keeps the foundation's elements (negative resistors as self-controlled G, near-ideal
diodes). ``realize(netlist, "opamp", part="OPA2365")`` replaces every negative resistor (role ``negres``) by an
op-amp negative-impedance converter and, with ``diodes="superdiode"``, every row diode (role ``diode``) by an
op-amp ideal-diode controller (``circuitqp.devices.opamp``). The op-amp parameters come from
``circuitqp.devices.opamp.PARTS``: the default OPA2365 (TI SBOS365, typical values at VS = 5 V: A_OL = 120 dB,
GBW = 50 MHz, SR = 25 V/us, output swing 10 mV from the rails, R_O ~ 30 ohm from the Z_O plot), supplied from the
array's rails (+-2.5 V by default).

Parasitics (``Parasitics``): capacitance to ground per net class (``variable`` z*/zn*, ``row`` c*/m*, ``source``
s*, ``nic`` NIC/superdiode outputs and dividers), coupling capacitors between listed net pairs or along an
adjacency list (a tether bundle order, PCB neighbours), and PWM aggressors: a square wave of given amplitude,
frequency and duty cycle coupled through a capacitor into victim nets. ``input_step`` switches sources from a
previous to a new value at t = 0 (a DAC update), with a short linear ramp.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field, replace

import numpy as np

from circuitqp.devices.opamp import MacroBuilder, opamp_model
from circuitqp.errors import InputError, NetlistError
from circuitqp.netlist.ir import GROUND, Component, Netlist

_VAR = re.compile(r"^zn?\d+$")
_ROW = re.compile(r"^[cm]\d+$")
_SRC = re.compile(r"^s\d+$")


def copy_netlist(nl: Netlist) -> Netlist:
    """Deep copy of a Netlist; alias of :meth:`circuitqp.netlist.ir.Netlist.copy` (kept for existing callers)."""
    return nl.copy()


def net_class(nl: Netlist, net: str) -> str:
    """Class of a net: "variable", "row", "source", "nic", "internal" (macro-model node, no parasitics), "rail",
    or "other"."""
    cls = nl.meta.get("net_class", {}).get(net)
    if cls:
        return cls
    if _VAR.match(net):
        return "variable"
    if _ROW.match(net):
        return "row"
    if _SRC.match(net):
        return "source"
    return "other"


def realize(netlist: Netlist, realization: str = "ideal", part="OPA2365", nic_port: str = "ocs",
            nic_ratio: float = 0.1, nic_r2: float = 10e3, nic_comp: "float | str | AutoComp" = 0.0,
            nic_margin: float = 0.0,
            diodes: str = "keep", superdiode_gm: float = 1e-2,
            rails: tuple | None = None, slew: bool = True, parasitics: "Parasitics | None" = None,
            nic_min_headroom: float = 0.05, nic_exact: bool = True, nic_margin_tol: float = 1e-4,
            nic_comp_excess: float | None = None, nic_comp_floor: float | None = None) -> Netlist:
    """A new netlist for ``realization`` "ideal" or "opamp" (see module docstring).

    part: OpAmpModel or a name in PARTS; nic_port: "ocs" (port at the inverting input, open-circuit stable) or
    "scs"; nic_ratio = R1/R2 (a negative resistor's ``meta["nic_ratio"]`` overrides it for that NIC)
    and nic_r2 (ohm) set the NIC's feedback divider; diodes: "keep" (near-ideal diodes)
    or "superdiode"; superdiode_gm (S): the superdiode pass transconductor (its current is at most superdiode_gm
    times the op-amp's output swing: 1e-2 S carries ~25 mA at 2.5 V, the array's largest row currents; 1e-4 S
    current-limited a 4.7 mA row); rails (V+, V-) override the part's supply; slew=False drops the slew-rate limiter;
    nic_margin: each NIC realizes (1 - nic_margin) of its negative conductance (robustness against resistor
    tolerances at the price of a realization error); a float for every NIC or a dict with row indices and/or
    the keys "ground" (NICs referenced to ground: the array's mirror/equality rows) and "source" (NICs referenced
    to a row source: inequality rows); a row index overrides its group, unlisted NICs get 0; or "auto": the
    NICs whose DC headroom (``nic_headroom``) is below ``nic_min_headroom`` are strengthened to reach it
    (``auto_margins``), the others realized exactly — as far as accuracy allows: those margins change the
    array's DC solution, so they are scaled down (one factor for all) until the predicted change of the readout
    (a DC solve of the ideal array with the strengthened conductances) is at most ``nic_margin_tol`` x
    max(1, |x|_inf) (``meta["realization"]["nic_margin_scale"]``, ``["nic_margin_error"]``).

    nic_exact (op-amp realization): realize each NIC's conductance exactly at DC for the finite open-loop gain A0
    and output resistance R_O of the macro-model (``nic_dc_conductance``: an ideal-op-amp NIC built with A0 = 1e6,
    R1/R2 = 0.1 comes out 1.2e-5 too strong, which arrays with small NIC headroom amplify 1000-fold), and keep
    every NIC op-amp in its linear range at the array's DC operating point: where R1/R2 = ``nic_ratio`` would
    drive the op-amp's output stage beyond its clamp (rail minus swing, with a 30 mV guard), that NIC gets the
    largest ratio that fits (``meta["realization"]["nic_ratio_lowered"]``); raises RangeError naming the rows
    when no ratio >= 1e-3 fits (the port voltage itself is too close to a rail).

    nic_comp: a capacitance (F) across every NIC's R2, or ``"auto"`` / ``AutoComp(excess, floor)`` (``ocs``
    port only): each NIC gets a
    capacitor C_Z across its set resistor Z, sized from the capacitance C_port at its port (``port_capacitance``:
    every capacitor on the port net and, through the row diode, on the row net, after the parasitics) as
    C_Z = (1 + ``nic_comp_excess``) max(C_port, ``nic_comp_floor``) / (R1/R2) (``nic_comp_z``; defaults
    ``COMP_EXCESS`` and ``COMP_FLOOR``). Why (docs/transient.md, "Fast board"): the NIC's slow pole is
    s = -h g / ((R1/R2) C_Z - C_port + (1 + r)^2 g / (r w_T)) (h the DC headroom ``nic_headroom``, g its
    conductance, r = R1/R2, w_T the op-amp's unity-gain frequency), so with (R1/R2) C_Z > C_port the NIC is stable
    and settles at about s = -h g / (excess C_port), independent of a rheostat Z's setting (C across R2 instead
    gives s = -h / (R2 C - C_port / g): sized for the smallest g, slow for the others);
    ``meta["realization"]["nic_comp_z"]`` = {row: C_Z}.

    The op-amp netlist's ``meta["op_hint"]`` = {diode name: 1} lists the diodes conducting at the ideal array's
    DC operating point (computed here anyway for the rail check and the margins); ``circuitqp.sim.op`` starts
    the operating point of a large realized circuit (more than 400 PL devices) from those states (the
    macro-models' own diodes off) instead of a cold start, which did not finish at 10,000 variables."""
    if realization not in ("ideal", "opamp"):
        raise InputError(f"realization {realization!r}: use 'ideal' or 'opamp'")
    volts = False                     # the ideal array's DC voltages, computed once when needed
    on_diodes = None                  # names of the diodes conducting at that DC point
    if not (isinstance(nic_margin_tol, (int, float)) and np.isfinite(nic_margin_tol) and nic_margin_tol > 0):
        raise InputError(f"nic_margin_tol = {nic_margin_tol!r}: must be a positive finite number")
    if isinstance(nic_margin, str):
        if nic_margin != "auto":
            raise InputError(f"nic_margin {nic_margin!r}: use a number, a dict or 'auto'")
        # the headroom condition g > G_ext is that of the port at the inverting input
        margin_info = {}
        if realization == "opamp" and nic_port == "ocs":
            volts, on_diodes = _dc_point(netlist)
            nic_margin, margin_info = accurate_margins(netlist, auto_margins(netlist, nic_min_headroom),
                                                       nic_margin_tol, volts=volts)
        else:
            nic_margin = 0.0
    else:
        margin_info = {}
    if isinstance(nic_margin, dict):
        bad = {k: v for k, v in nic_margin.items()
               if not ((isinstance(k, (int, np.integer)) or k in ("ground", "source")) and np.isfinite(v)
                       and abs(v) < 1)}
        if bad:
            raise InputError("nic_margin: need {row index | 'ground' | 'source': margin with |margin| < 1}, got "
                             f"{bad}")
    elif not (np.isfinite(nic_margin) and abs(nic_margin) < 1):
        raise InputError(f"nic_margin = {nic_margin}: must be a finite fraction with |margin| < 1")
    if diodes not in ("keep", "superdiode"):
        raise InputError(f"diodes {diodes!r}: use 'keep' or 'superdiode'")
    auto_comp = isinstance(nic_comp, (str, AutoComp))
    if auto_comp:
        digipot_ratio = None
        if isinstance(nic_comp, AutoComp):
            nic_comp_excess = nic_comp.excess if nic_comp_excess is None else nic_comp_excess
            nic_comp_floor = nic_comp.floor if nic_comp_floor is None else nic_comp_floor
            digipot_ratio = nic_comp.digipot_ratio
            if digipot_ratio is not None and not (isinstance(digipot_ratio, (int, float))
                                                  and np.isfinite(digipot_ratio) and digipot_ratio > 0):
                raise InputError(f"AutoComp.digipot_ratio = {digipot_ratio!r}: must be a positive R1/R2 or None")
            nic_comp = "auto"
        if nic_comp != "auto":
            raise InputError(f"nic_comp {nic_comp!r}: use a capacitance in F, 'auto' or an AutoComp")
        if nic_port != "ocs":
            raise InputError("nic_comp='auto' sizes the compensation of NICs with the port at the inverting input "
                             "(nic_port='ocs') only")
        nic_comp_excess = COMP_EXCESS if nic_comp_excess is None else nic_comp_excess
        nic_comp_floor = COMP_FLOOR if nic_comp_floor is None else nic_comp_floor
        if not (isinstance(nic_comp_excess, (int, float)) and np.isfinite(nic_comp_excess) and nic_comp_excess > -1):
            raise InputError(f"nic_comp_excess = {nic_comp_excess!r}: must be a finite fraction > -1 (> 0 for a "
                             "stable design; <= 0 only to test the margin)")
        if not (isinstance(nic_comp_floor, (int, float)) and np.isfinite(nic_comp_floor) and nic_comp_floor >= 0):
            raise InputError(f"nic_comp_floor = {nic_comp_floor!r} F: must be a finite capacitance >= 0")
    elif not (isinstance(nic_comp, (int, float)) and np.isfinite(nic_comp) and nic_comp >= 0):
        raise InputError(f"nic_comp = {nic_comp!r}: must be a capacitance >= 0 F or 'auto'")
    out = copy_netlist(netlist) if realization != "opamp" else None
    if realization == "opamp":
        model = opamp_model(part)
        if rails is not None:
            model = model.replace(v_pos=float(rails[0]), v_neg=float(rails[1]))
        if not slew:
            model = model.replace(sr=None)
        base = copy_netlist(netlist)
        out = Netlist(title=f"{netlist.title} [opamp {model.part}, NIC {nic_port}]", components=[],
                      models=base.models, analyses=base.analyses, options=base.options, readout=base.readout,
                      meta=base.meta)
        mb = MacroBuilder(out, model)
        if nic_exact and volts is False:
            volts, on_diodes = _dc_point(netlist)
        elif not nic_exact:
            volts = None
        lowered, unfit, nics = {}, [], {}
        for c in base.components:
            if c.role == "negres" and c.kind == "G":
                a, b, ca, cb = c.nodes
                if (ca, cb) != (a, b) or c.value >= 0:
                    raise NetlistError(f"{c.name}: a negative resistor must be 'G a b a b -g' with g > 0")
                row = c.meta.get("row", len(out.components))
                if isinstance(nic_margin, dict):
                    mg = nic_margin.get(row, nic_margin.get("ground" if b == GROUND else "source", 0.0))
                else:
                    mg = nic_margin
                g_target = -c.value * (1.0 - mg)
                ratio0 = _nic_ratio_of(c, nic_ratio)
                ratio, g_set = ratio0, g_target
                if nic_exact:
                    if volts is not None:
                        ratio = _fit_ratio(model, volts.get(a, 0.0), volts.get(b, 0.0), g_target, ratio0, nic_r2)
                        if ratio is None:
                            unfit.append((row, c.name, volts.get(a, 0.0), volts.get(b, 0.0), g_target, nic_r2))
                            continue
                        if ratio < ratio0:
                            lowered[row] = ratio
                    g_set = _compensate(g_target, ratio, nic_r2, model, nic_port)
                built = mb.nic(f"n{row}", a, b, g_set, port=nic_port, ratio=ratio,
                               r2=nic_r2, c_comp=0.0 if auto_comp else nic_comp, row=row, g_target=g_target)
                nics[row] = (a, built["out"], ratio if not (auto_comp and digipot_ratio and c.meta.get("digipot"))
                             else float(digipot_ratio))
            elif c.role == "diode" and c.kind == "D" and diodes == "superdiode":
                row = c.meta.get("row", len(out.components))
                mb.superdiode(f"sd{row}", c.nodes[0], c.nodes[1], gm_pass=superdiode_gm, row=row)
            else:
                out.add(c)
        if unfit:
            _raise_unfit(unfit, model)
        out.meta["realization"] = {"type": "opamp", "part": model.part, "source": model.source,
                                   "nic_port": nic_port, "nic_ratio": nic_ratio, "nic_r2": nic_r2,
                                   "nic_comp": nic_comp,
                                   **({"nic_comp_excess": float(nic_comp_excess),
                                       "nic_comp_floor": float(nic_comp_floor)} if auto_comp else {}),
                                   "nic_margin": dict(nic_margin) if isinstance(nic_margin, dict) else nic_margin,
                                   "diodes": diodes, "rails": [model.v_pos, model.v_neg],
                                   "slew_rate": model.sr, "gbw": model.gbw, "a0": model.a0,
                                   "nic_exact": bool(nic_exact), "nic_ratio_lowered": lowered,
                                   "rail_check": "done" if volts is not None else
                                   ("off" if not nic_exact else "skipped: no DC operating point"),
                                   **margin_info}
    else:
        out.meta["realization"] = {"type": "ideal"}
    if parasitics is not None:
        # ``out`` is this function's own netlist (its components copies of the input's): no second copy
        out = _add_parasitics(out, parasitics)
    if realization == "opamp" and auto_comp:
        _add_z_compensation(out, base, nics, nic_comp_excess, nic_comp_floor)
    if realization == "opamp" and on_diodes is not None:
        # the ideal array's diode states: the operating point of the op-amp array starts there
        # (circuitqp.sim.op.operating_point reads meta["op_hint"]; the macro-models' own diodes start off)
        out.meta["op_hint"] = {name: 1 for name in on_diodes if name in out}
    return out


COMP_EXCESS = 0.75      # nic_comp="auto": (R1/R2) C_Z = (1 + COMP_EXCESS) C_port (see docs/transient.md, Fast board)
COMP_FLOOR = 2e-12      # F: smallest port capacitance assumed by nic_comp="auto" (op-amp input + pad)


@dataclass(frozen=True)
class AutoComp:
    """``nic_comp`` value: per-NIC compensation across the set resistor (see :func:`realize`), sized as
    (R1/R2) C_Z = (1 + ``excess``) max(C_port, ``floor``) (``floor`` in F). ``"auto"`` is AutoComp(). The NIC
    stays stable while its real port capacitance is below (1 + excess) x the one it was sized for; excess <= 0
    (under-compensated) is accepted only to test that margin. ``digipot_ratio``: R1/R2 that the NICs set by a
    rheostat (negative resistors with ``meta["digipot"]``) will have when the array changes R1 after the
    realization (the board: ``BoardConfig.nic_ratio_dyn``); None = the ratio realized here."""

    excess: float = COMP_EXCESS
    floor: float = COMP_FLOOR
    digipot_ratio: float | None = None


def port_capacitance(nl: Netlist, port: str, through: tuple = ()) -> float:
    """Capacitance (F) at net ``port`` of ``nl``: every capacitor with a terminal on ``port`` or on one of the nets
    ``through`` (nets a conducting switch joins to it, e.g. the row net behind a row diode), counted in full
    whatever its other terminal (a coupling capacitor to a quiet net is a capacitor to AC ground). Elements of
    role "nic" (the NICs' own compensation) are not counted. Many ports: :func:`port_capacitances`."""
    return port_capacitances(nl, [(port, through)])[0]


def _capacitor_index(nl: Netlist) -> dict:
    """{net: [(position in nl.components, value F, other terminal)]} of the capacitors that ``port_capacitance``
    counts (role not "nic"), one entry per terminal (a capacitor between two nets is listed under both)."""
    idx = {}
    for k, c in enumerate(nl.components):
        if c.kind != "C" or c.role == "nic":
            continue
        a, b = c.nodes[0], c.nodes[1]
        idx.setdefault(a, []).append((k, float(c.value), b))
        if b != a:
            idx.setdefault(b, []).append((k, float(c.value), a))
    return idx


def port_capacitances(nl: Netlist, ports) -> list:
    """[``port_capacitance(nl, port, through)``] (F) for each ``(port, through)`` of ``ports``, from one index of
    the capacitors by net: O(components + capacitors at the ports), not O(ports x components). The sums are
    taken in netlist order, as the one-port scan does (same floating-point result)."""
    idx = _capacitor_index(nl)
    res = []
    for port, through in ports:
        nets = {port, *through} - {GROUND}
        hits = {}
        for n in nets:
            for k, v, other in idx.get(n, ()):
                if other not in nets:
                    hits[k] = v
        tot = 0.0
        for k in sorted(hits):
            tot += hits[k]
        res.append(tot)
    return res


def _add_z_compensation(out: Netlist, base: Netlist, nics: dict, excess: float, floor: float) -> None:
    """nic_comp="auto": add C_Z across each NIC's set resistor (``CN<row>_Z``, role "nic")."""
    partner = {}
    for c in base.components:
        if c.role == "diode" and c.kind == "D":
            a, k = c.nodes[0], c.nodes[1]
            partner.setdefault(a, []).append(k)
            partner.setdefault(k, []).append(a)
    sizes = {}
    items = list(nics.items())
    caps = port_capacitances(out, [(port, tuple(partner.get(port, ()))) for _, (port, _o, _r) in items])
    for (row, (port, o, ratio)), cp in zip(items, caps):
        cz = (1.0 + excess) * max(cp, floor) / ratio
        sizes[row] = cz
        out.add(Component("C", f"CN{row}_Z", (port, o), cz, role="nic",
                          meta={"nic": f"n{row}", "row": row, "port_capacitance": cp}))
    out.meta["realization"]["nic_comp_z"] = sizes


def _nic_ratio_of(c: Component, default: float) -> float:
    """R1/R2 of the NIC realizing negative resistor ``c``: ``c.meta["nic_ratio"]`` when the array fixes it for
    that row (e.g. a rheostat set resistor that needs a larger Z), else ``default``."""
    r = c.meta.get("nic_ratio", default)
    if not (isinstance(r, (int, float)) and np.isfinite(r) and r > 0):
        raise NetlistError(f"{c.name}: meta nic_ratio = {r!r} must be a positive number (R1/R2)")
    return float(r)


def nic_headroom(netlist: Netlist) -> dict:
    """DC stability headroom of each negative resistor of an array netlist if realized by an ``ocs`` NIC.

    A NIC with its port at the inverting input is stable at DC while its conductance g exceeds the conductance
    G_ext that the rest of the circuit presents at its port (sources zeroed, the other negative resistors ideal,
    diodes in their DC operating-point states): the op-amp's DC loop gain is A0*(R2/(R1+R2) - R_ext/(R_ext+Z)),
    negative exactly when g > G_ext. Returns {row: 1 - G_ext/g}: the fraction by which that NIC may come out
    weaker (resistor tolerances) before the array turns unstable; 1.0 for an open port (inactive row)."""
    import scipy.sparse.linalg as spla
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.op import operating_point
    nl = netlist                    # read only: Circuit and the operating point do not change the netlist
    ckt = Circuit(nl)
    operating_point(ckt)
    try:
        lu = spla.splu(ckt.G.tocsc())
    except RuntimeError:
        raise NetlistError("nic_headroom: the DC matrix of the netlist is singular") from None
    idx = {n: i for i, n in enumerate(ckt.names[:ckt.n_nets])}
    keys, ia, ib, gs = [], [], [], []
    for c in nl.components:
        if c.role != "negres" or c.kind != "G":
            continue
        a, b = c.nodes[0], c.nodes[1]
        keys.append(c.meta.get("row", c.name))
        ia.append(idx[a] if a != GROUND else -1)
        ib.append(idx[b] if b != GROUND else -1)
        gs.append(-c.value)
    ia, ib, gs = np.array(ia, np.int64), np.array(ib, np.int64), np.array(gs, float)
    # driving-point resistances z = e' G^-1 e (e = e_a - e_b) with these negative resistors in place: one LU,
    # the right-hand sides solved in blocks of 64 columns (one multi-column SuperLU solve per block: 0.4 ms per
    # column against 1.1 ms for one-column solves at 1,000 variables; single-threaded BLAS, which the blocked
    # triangular solves call: threaded it was 25x slower on the loaded machine)
    from circuitqp.sim.transient import blas_threads
    blk = max(1, min(64, (1 << 24) // max(ckt.N, 1)))
    with blas_threads(1):
        z = _driving_point(lu, ckt.N, ia, ib, blk)
    out = {}
    for k, key in enumerate(keys):
        g = gs[k]
        zk = float(z[k])
        # without it (Sherman-Morrison: G + g e e^T): R_ext = z / (1 + g z)
        den = 1.0 + g * zk
        g_ext = den / zk if zk != 0 else np.inf
        out[key] = float(1.0 - g_ext / g)
    return out


def _driving_point(lu, n: int, ia: np.ndarray, ib: np.ndarray, blk: int) -> np.ndarray:
    """z_k = e_k' M^-1 e_k for e_k = unit(ia[k]) - unit(ib[k]) (index -1: ground), M = the LU's matrix (n, n),
    in blocks of ``blk`` right-hand sides."""
    z = np.empty(ia.size)
    for s0 in range(0, ia.size, blk):
        s1 = min(s0 + blk, ia.size)
        cols = np.arange(s1 - s0)
        E = np.zeros((n, s1 - s0))
        ma, mb = ia[s0:s1] >= 0, ib[s0:s1] >= 0
        E[ia[s0:s1][ma], cols[ma]] = 1.0
        E[ib[s0:s1][mb], cols[mb]] -= 1.0
        X = lu.solve(E)
        za = np.where(ma, X[np.where(ma, ia[s0:s1], 0), cols], 0.0)
        zb = np.where(mb, X[np.where(mb, ib[s0:s1], 0), cols], 0.0)
        z[s0:s1] = za - zb
    return z


def auto_margins(netlist: Netlist, min_headroom: float = 0.05) -> dict:
    """{row: margin} strengthening each NIC whose ``nic_headroom`` is below ``min_headroom`` just enough to reach
    it (negative margins: the NIC realizes more than its nominal conductance); rows with enough headroom are not
    listed (realized exactly)."""
    if not 0 <= min_headroom < 1:
        raise InputError(f"min_headroom = {min_headroom}: must be in [0, 1)")
    out = {}
    for row, h in nic_headroom(netlist).items():
        if h < min_headroom:
            # g' = g (1 - margin) with 1 - G_ext/g' = min_headroom  ->  1 - margin = (1 - h) / (1 - min_headroom)
            out[row] = 1.0 - (1.0 - h) / (1.0 - min_headroom)
    return out


def nic_dc_conductance(g_set: float, ratio: float, r2: float, a0: float, rout: float, port: str = "ocs") -> float:
    """DC conductance g (S, the NIC presents -g) of a NIC built for ``g_set`` (Z = ratio/g_set, R1 = ratio*r2,
    R2 = r2 ohm) around the macro-model op-amp of DC gain ``a0`` (V/V) and output resistance ``rout`` (ohm),
    reference at ground: exact for the linear macro-model (clamps off), equals ``g_set`` for a0 -> inf."""
    z, r1 = ratio / g_set, ratio * r2
    beta = r2 / (r1 + r2)
    # KCL at the output with e = A0 (V+ - V-): V(o)/V(a) below; i(a -> o) = (V(a) - V(o))/Z = -g V(a)
    if port == "ocs":
        vo = (a0 - rout / z) / (a0 * beta - 1.0 - rout / z - rout / (r1 + r2))
    else:
        vo = (a0 + rout / z) / (a0 * beta + 1.0 + rout / z + rout / (r1 + r2))
    return (vo - 1.0) / z


def _compensate(g_target: float, ratio: float, r2: float, model, port: str) -> float:
    """g_set (S) whose NIC realizes ``g_target`` at DC with the finite-gain macro-model (secant iterations)."""
    g = g_target
    for _ in range(8):
        ge = nic_dc_conductance(g, ratio, r2, model.a0, model.rout, port)
        if not (np.isfinite(ge) and ge > 0):
            break
        g_new = g * g_target / ge
        if abs(g_new - g) <= 1e-14 * g:
            return g_new
        g = g_new
    ge = nic_dc_conductance(g, ratio, r2, model.a0, model.rout, port)
    if np.isfinite(ge) and abs(ge - g_target) <= 1e-9 * g_target:
        return g
    from circuitqp.errors import RangeError
    raise RangeError(f"NIC of {g_target:.4g} S: the {model.part} macro-model (A0 = {model.a0:.3g}, R_O = "
                     f"{model.rout:g} ohm) cannot realize it with R1/R2 = {ratio:.3g} ({port}); the built NIC "
                     f"gives {ge:.4g} S; use a larger nic_ratio or an op-amp with more gain")


RAIL_GUARD = 0.03       # V kept between a NIC op-amp's DC output-stage voltage and its clamp
MIN_NIC_RATIO = 1e-3    # smallest R1/R2 the rail fit may choose
MIN_MARGIN_SCALE = 0.01  # auto margins scaled below this fraction are dropped (they would only add error)


def _fit_ratio(model, va: float, vb: float, g: float, ratio: float, r2: float):
    """Largest R1/R2 <= ``ratio`` keeping the NIC op-amp's output stage (before R_O) within its clamp minus
    RAIL_GUARD at the DC port voltages va, vb (V); None when none >= MIN_NIC_RATIO does.

    Output stage voltage e = V(a) + r (V(a) - V(b)) + R_O (V(a) - V(b)) (g + 1/R2) (the output current is
    g (V(a) - V(b)) into Z plus (V(a) - V(b))/R2 through the divider, independent of r)."""
    hi, lo = model.v_pos - model.swing - RAIL_GUARD, model.v_neg + model.swing + RAIL_GUARD
    v = va - vb
    c0 = va + model.rout * v * (g + 1.0 / r2)
    if not lo <= c0 <= hi:
        return None
    if v > 0:
        r = min(ratio, (hi - c0) / v)
    elif v < 0:
        r = min(ratio, (lo - c0) / v)
    else:
        r = ratio
    return r if r >= MIN_NIC_RATIO else None


def _raise_unfit(unfit, model):
    from circuitqp.errors import RangeError
    hi, lo = model.v_pos - model.swing - RAIL_GUARD, model.v_neg + model.swing + RAIL_GUARD
    worst = []
    for row, name, va, vb, g, r2 in unfit:
        e = va + MIN_NIC_RATIO * (va - vb) + model.rout * (va - vb) * (g + 1.0 / r2)
        over = e - hi if e > 0 else lo - e
        worst.append((over, row, name, va, vb))
    worst.sort(reverse=True)
    desc = "; ".join(f"row {row} ({name}): port {va:.4g} V, reference {vb:.4g} V, output beyond the clamp by "
                     f"{over:.3g} V" for over, row, name, va, vb in worst[:8])
    more = f" (and {len(worst) - 8} more)" if len(worst) > 8 else ""
    raise RangeError(f"op-amp realization: {len(worst)} NIC op-amp(s) ({model.part}, clamp {lo:.3g}..{hi:.3g} V "
                     f"with {RAIL_GUARD} V guard) would leave their linear range at the array's DC point for every "
                     f"R1/R2 >= {MIN_NIC_RATIO}: {desc}{more}; widen the rails or rescale the array (smaller d)")


def _dc_voltages(netlist: Netlist):
    """{net: V} of the ideal array's DC operating point, None when it cannot be computed."""
    return _dc_point(netlist)[0]


def _dc_point(netlist: Netlist):
    """({net: V}, [names of the conducting piecewise-linear devices]) of the DC operating point of ``netlist``;
    (None, None) when it cannot be computed."""
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.op import operating_point
    from circuitqp.errors import CircuitQPError
    try:
        ckt = Circuit(netlist)         # read only (no copy: 1.8 s per copy at 1,000 variables)
        x = operating_point(ckt)
    except (CircuitQPError, ValueError, RuntimeError, np.linalg.LinAlgError):
        return None, None
    out = {ckt.names[i]: float(x[i]) for i in range(ckt.n_nets)}
    out[GROUND] = 0.0
    return out, [d.name for d in ckt.pl if int(d.state) == 1]


def _dc_readout(netlist: Netlist, scale: dict | None = None, volts=None):
    """Readout (or all net voltages) of the DC point of ``netlist`` with negative resistors of the rows in
    ``scale`` multiplied by (1 - scale[row]); None when the DC fails. ``volts``: that DC point, if known."""
    nl = netlist
    if scale:
        # a netlist sharing every component but the rescaled negative resistors (copies); the input is unchanged
        comps = [replace(c, value=c.value * (1.0 - scale[c.meta.get("row")]))
                 if c.role == "negres" and c.kind == "G" and c.meta.get("row") in scale else c
                 for c in netlist.components]
        nl = Netlist(title=netlist.title, components=comps, models=netlist.models, analyses=netlist.analyses,
                     options=netlist.options, readout=netlist.readout, meta=netlist.meta)
    v = volts if (volts and not scale) else _dc_voltages(nl)
    if v is None:
        return None
    if nl.readout is not None:
        return np.asarray(nl.readout.apply(v), float)
    return np.array([v[k] for k in sorted(v)])


def accurate_margins(netlist: Netlist, margins: dict, tol: float = 1e-4, volts=None):
    """(margins scaled by one factor s in [0, 1], info): the largest s (geometric bisection, 13 DC solves at most)
    for which the ideal array's DC readout with the NICs strengthened by s x ``margins`` moves by at most
    tol x max(1, |x|_inf) from the unmodified one; s = 0 (no margins) when even s = MIN_MARGIN_SCALE exceeds it.
    info: {"nic_margin_scale": s, "nic_margin_error": that change}. Margins that move the answer more than that
    are a realization error, not robustness. ``volts``: the unmodified array's DC voltages when already known."""
    if not (np.isfinite(tol) and tol > 0):
        raise InputError(f"nic_margin_tol = {tol}: must be a positive finite number")
    if not margins:
        return {}, {"nic_margin_scale": 1.0, "nic_margin_error": 0.0}
    x0 = _dc_readout(netlist, volts=volts)
    if x0 is None:
        return {}, {"nic_margin_scale": 0.0, "nic_margin_error": None}
    budget = tol * max(1.0, float(np.abs(x0).max(initial=0.0)))

    def err(s):
        x = _dc_readout(netlist, {k: s * m for k, m in margins.items()})
        return np.inf if x is None else float(np.abs(x - x0).max(initial=0.0))

    e1 = err(1.0)
    if e1 <= budget:
        return dict(margins), {"nic_margin_scale": 1.0, "nic_margin_error": e1}
    e_min = err(MIN_MARGIN_SCALE)
    if e_min > budget:          # less than 1 % of the margins already costs the budget: realize the NICs exactly
        return {}, {"nic_margin_scale": 0.0, "nic_margin_error": 0.0}
    lo, e_lo, hi = MIN_MARGIN_SCALE, e_min, 1.0
    s = 0.5
    for _ in range(10):
        e = err(s)
        if e <= budget:
            lo, e_lo = s, e
        else:
            hi = s
        if hi - lo <= 0.1 * hi:
            break
        s = float(np.sqrt(lo * hi))
    out = {k: lo * m for k, m in margins.items()}
    return out, {"nic_margin_scale": lo, "nic_margin_error": e_lo}


@dataclass
class Aggressor:
    """PWM square wave (V, Hz, duty 0..1, edge time s) coupled through ``c_couple`` (F) into each victim net."""

    victims: list
    amplitude: float
    frequency: float
    c_couple: float
    duty: float = 0.5
    edge: float = 20e-9
    offset: float = 0.0

    def __post_init__(self):
        if not (self.frequency > 0 and 0 < self.duty < 1 and self.c_couple > 0 and self.edge > 0):
            raise InputError(f"aggressor: need frequency > 0, 0 < duty < 1, c_couple > 0, edge > 0 (got "
                             f"{self.frequency}, {self.duty}, {self.c_couple}, {self.edge})")
        if 2 * self.edge >= 1.0 / self.frequency:
            raise InputError(f"aggressor: edge {self.edge:g} s too long for {self.frequency:g} Hz")


@dataclass
class Parasitics:
    """Capacitances in F: per net class to ground, coupling pairs [(net_a, net_b, C)], adjacency lists
    [([net, net, ...], C)] coupling consecutive nets, and PWM aggressors."""

    c_variable: float = 0.0
    c_row: float = 0.0
    c_source: float = 0.0
    c_nic: float = 0.0
    coupling: list = field(default_factory=list)
    adjacency: list = field(default_factory=list)
    aggressors: list = field(default_factory=list)

    def __post_init__(self):
        for k in ("c_variable", "c_row", "c_source", "c_nic"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"parasitics.{k} = {v}: must be a finite capacitance >= 0 F")

    def to_json(self) -> dict:
        return {"c_variable": self.c_variable, "c_row": self.c_row, "c_source": self.c_source,
                "c_nic": self.c_nic, "coupling": [list(p) for p in self.coupling],
                "adjacency": [[list(a), c] for a, c in self.adjacency],
                "aggressors": [a.__dict__ for a in self.aggressors]}


def add_parasitics(netlist: Netlist, par: Parasitics) -> Netlist:
    """New netlist with the parasitic capacitors and aggressors of ``par`` (role "parasitic"/"aggressor")."""
    return _add_parasitics(copy_netlist(netlist), par)


def _add_parasitics(nl: Netlist, par: Parasitics) -> Netlist:
    """``add_parasitics`` in place on ``nl`` (returned)."""
    nets = set(nl.nodes())
    per = {"variable": par.c_variable, "row": par.c_row, "source": par.c_source, "nic": par.c_nic}
    k = 0
    for net in nl.nodes():
        c = per.get(net_class(nl, net), 0.0)
        if c > 0:
            nl.add(Component("C", f"CP{k}", (net, GROUND), c, role="parasitic", meta={"net": net}))
            k += 1
    pairs = [tuple(p) for p in par.coupling]
    for order, c in par.adjacency:
        pairs += [(a, b, c) for a, b in zip(order, order[1:])]
    for a, b, c in pairs:
        a, b = str(a).lower(), str(b).lower()
        for n in (a, b):
            if n != GROUND and n not in nets:
                raise NetlistError(f"coupling capacitor: net {n!r} is not in the netlist")
        if not c > 0:
            raise InputError(f"coupling capacitor {a}-{b}: C must be > 0, got {c}")
        nl.add(Component("C", f"CC{k}", (a, b), c, role="parasitic", meta={"pair": [a, b]}))
        k += 1
    for j, ag in enumerate(par.aggressors):
        net = f"agg{j}"
        per_ = 1.0 / ag.frequency
        pw = ag.duty * per_ - ag.edge
        nl.add(Component("V", f"VAGG{j}", (net, GROUND), ag.offset,
                         wave=("PULSE", ag.offset, ag.offset + ag.amplitude, 0.0, ag.edge, ag.edge, pw, per_),
                         role="aggressor", meta={"frequency": ag.frequency}))
        nl.meta.setdefault("net_class", {})[net] = "aggressor"
        for v in ag.victims:
            v = str(v).lower()
            if v not in nets:
                raise NetlistError(f"aggressor {j}: victim net {v!r} is not in the netlist")
            nl.add(Component("C", f"CA{j}_{k}", (net, v), ag.c_couple, role="aggressor", meta={"victim": v}))
            k += 1
    nl.meta["parasitics"] = par.to_json()
    return nl


def input_step(netlist: Netlist, new_values: dict, t_step: float = 0.0, t_rise: float = 1e-9) -> Netlist:
    """New netlist whose DC sources ``new_values`` {name: V} switch from their present value to the new one at
    ``t_step`` (s) with a linear ramp of ``t_rise`` (s) — a DAC update. The DC operating point (t = 0) uses the
    previous values."""
    if not (t_rise > 0 and t_step >= 0):
        raise InputError(f"input_step: need t_rise > 0 and t_step >= 0 (got {t_rise}, {t_step})")
    nl = copy_netlist(netlist)
    for name, v in new_values.items():
        if name not in nl:
            raise NetlistError(f"input_step: no source named {name!r}")
        c = nl[name]
        if c.kind not in ("V", "I"):
            raise NetlistError(f"input_step: {name} is a {c.kind}, not a source")
        if c.wave is not None:
            raise NetlistError(f"input_step: {name} already has a {c.wave[0]} waveform")
        v0 = c.value or 0.0
        pts = [(0.0, v0), (t_step + t_rise, float(v))] if t_step == 0 else \
            [(0.0, v0), (t_step, v0), (t_step + t_rise, float(v))]
        c.wave = ("PWL", pts)
    return nl


def qp_step(old: Netlist, new: Netlist, t_step: float = 0.0, t_rise: float = 1e-9) -> Netlist:
    """Input step between two syntheses of the same structure: every row source of ``old`` moves to its value in
    ``new`` (all other elements must agree)."""
    if len(old.components) != len(new.components):
        raise NetlistError("qp_step: the two netlists have different structures")
    vals = {}
    for a, b in zip(old.components, new.components):
        if (a.name, a.kind, a.nodes) != (b.name, b.kind, b.nodes):
            raise NetlistError(f"qp_step: element {a.name} differs between the netlists")
        if a.kind == "V" and a.role == "rowsrc":
            vals[a.name] = b.value
        elif a.value != b.value and not np.isclose(a.value, b.value, rtol=1e-12, atol=0):
            raise NetlistError(f"qp_step: {a.name} value differs ({a.value} vs {b.value}); only row sources may")
    return input_step(old, vals, t_step, t_rise)


#: Reference op-amp realization defaults used by the CLI for QP inputs and by the board (see docs/transient.md,
#: "Reference design" and "Fast board"): ADA4807 NICs with the port at the inverting input, R1/R2 = 0.1
#: (R2 = 10 kohm), compensation "auto" (each NIC gets C_Z across its set resistor with (R1/R2) C_Z = 1.75 x its
#: port capacitance, ``nic_comp_excess`` = COMP_EXCESS; the previous design had 1 nF across R2 and settled 60-100x
#: slower), every NIC with less than 5 % DC headroom strengthened to 5 % (``nic_margin="auto"``: for the MAV array
#: only the row-15 NIC, by 4.6 %, within the accuracy budget ``nic_margin_tol``), the parasitic capacitances
#: assumed for a compact two-layer board (F), and the board's fixed rows (``"board"``: box-row stars x1/3 =
#: 10 kohm, mirror-row stars x2 = 40 kohm, mirror NICs without margin; ``circuitqp.board.design.board_config``).
#: Pass ``nic_comp=REFERENCE["nic_comp"]``, ``nic_margin=REFERENCE["nic_margin"]`` (and ``nic_min_headroom``) to
#: ``realize``. The design search that chose it: ``circuitqp.board.design.search_design``.
REFERENCE = {"part": "ADA4807", "nic_port": "ocs", "nic_ratio": 0.1, "nic_r2": 10e3, "nic_comp": "auto",
             "nic_comp_excess": COMP_EXCESS, "nic_margin": "auto", "nic_min_headroom": 0.05,
             "c_variable": 5e-12, "c_row": 5e-12, "c_nic": 2e-12, "stop": 2e-3,
             "board": {"box_scale": 1 / 3, "mirror_scale": 2.0, "nic_margin_mirror": 0.0}}

#: The previous reference (until 2026-12-18): OPA2365, 1 nF across every NIC's R2; the board's mirror NICs 5 %
#: stronger. Kept for comparisons (``tools/board_settling.py --design previous``).
PREVIOUS_REFERENCE = {"part": "OPA2365", "nic_port": "ocs", "nic_ratio": 0.1, "nic_r2": 10e3, "nic_comp": 1e-9,
                      "nic_margin": "auto", "nic_min_headroom": 0.05,
                      "c_variable": 5e-12, "c_row": 5e-12, "c_nic": 2e-12, "stop": 2e-3,
                      "board": {"box_scale": 1.0, "mirror_scale": 1.0, "nic_margin_mirror": -0.05}}
