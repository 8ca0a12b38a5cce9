"""QP -> resistor array -> netlist: the reduction chain, physical scaling, and the Design object.

    design = synthesize(qp)               # exact Hessian shaping by default
    design.netlist.write("out.cir")       # SPICE + out.readout.json
    x = design.solve_ideal()              # exact piecewise-linear DC of the ideal circuit, mapped back
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from circuitqp.array import ArrayProblem
from circuitqp.errors import InputError
from circuitqp.netlist.ir import Netlist, Readout
from circuitqp.qp import QP
from circuitqp.reductions import (AffineMap, Chain, ChangeOfVariables, HessianShaping, OneSidedRows, RowFactors,
                                  RowScaling, ShiftLinearTerm, SignSplit)
from circuitqp.reductions.circuit_steps import RowBalancing, VoltageScaling


@dataclass
class ArrayConfig:
    """Physical limits: resistor range (ohm), rails (V, symmetric), headroom fraction kept below the rails,
    smallest full-scale signal on a variable node (V), the near-ideal diode model for SPICE, and ``off_guard`` (V):
    the smallest reverse voltage kept on a non-conducting diode (see :func:`_guard_off_rows`; 0 disables).

    SPICE defaults (measured, docs/netlists.md "Accuracy"): diode N=1e-4 with each conducting row's source
    trimmed by its forward drop (``nodeset=True`` also writes the trim, see :func:`_nodeset`), ``.op`` reltol=1e-6.
    A stiffer diode (smaller N) shrinks the untrimmed drop but ngspice's own rounding grows with the diode
    conductance I/(N*Vt); a larger reltol lets Newton stop early."""

    r_min: float = 100.0
    r_max: float = 10e6
    v_rail: float = 2.5
    headroom: float = 0.1
    min_signal: float = 1e-3
    balance_iterations: int = 8
    nodeset: bool = True
    off_guard: float = 1e-4
    diode_model: tuple = ("DQP", {"IS": 1e-12, "N": 1e-4})
    spice_options: dict = field(default_factory=lambda: {"reltol": 1e-6, "abstol": 1e-12, "vntol": 1e-9,
                                                         "itl1": 1000})
    spice_tran_options: dict = field(default_factory=lambda: {"reltol": 1e-9, "abstol": 1e-15, "vntol": 1e-12,
                                                              "gmin": 1e-15})

    def __post_init__(self):
        if not (0 < self.r_min < self.r_max and np.isfinite(self.r_max)):
            raise InputError(f"resistor range [{self.r_min}, {self.r_max}] ohm: need 0 < R_min < R_max < inf")
        if not (self.v_rail > 0 and np.isfinite(self.v_rail)):
            raise InputError(f"rail {self.v_rail} V: must be a positive number")
        if not (0 <= self.headroom < 1):
            raise InputError(f"headroom {self.headroom}: must be in [0, 1)")


@dataclass
class Design:
    """A synthesized QP circuit. ``netlist`` carries the readout map x = matrix @ V(nodes) + offset."""

    qp: QP
    netlist: Netlist
    array: ArrayProblem
    readout_map: AffineMap
    method: str
    hessian_error: float
    kappa: float
    volts_per_unit: float
    clamped_rows: list
    config: ArrayConfig
    dc_on: dict | None = field(default=None, repr=False)   # diode states of the final operating point (warm start)

    def solve_ideal(self) -> np.ndarray:
        """Original variables x (n,) from the exact DC operating point of the ideal circuit."""
        from circuitqp.sim.dc import solve_dc
        return solve_dc(self.netlist, check=False, initial_on=self.dc_on).readout(self.netlist)

    def answer(self, voltages: dict, reference_x=None, tol=None, engine: str = "ideal") -> "Answer":
        """x, multipliers and KKT certificate (against ``self.qp``) from node voltages (V; {node: V} including the
        row centres ``c<i>``, e.g. a DC result's ``voltages`` or ngspice's ``.op``).

        Multipliers come from the readout's dual map (row centre voltages, see
        :func:`circuitqp.reductions.array_steps.row_multiplier_readout`); when that is not exact (paper Hessian:
        the circuit's multipliers belong to its realized Hessian) or the voltages lack a centre node (e.g. a
        realization that renamed it), they are estimated by least squares on the active set and
        ``certificate.duals_source`` says so. ``tol``: see :func:`circuitqp.certificate.certify`; None = the
        default of ``engine`` ("ideal", "ngspice", "transient", "montecarlo"; the paper Hessian's O(1/d) error
        is not excused: such answers fail unless ``tol`` is widened on purpose)."""
        from circuitqp.certificate import certify_voltages, default_tol
        if tol is None:
            tol = default_tol(engine)
        x, duals, cert = certify_voltages(self.qp, self.netlist.readout, voltages, reference_x=reference_x, tol=tol,
                                          exact=self.method != "paper",
                                          why_not="paper Hessian: the circuit's multipliers belong to its "
                                                  "realized Hessian, not to H")
        cert.meta.update({"engine": engine, "hessian": self.method, "qp": self.qp.name})
        return Answer(x=x, duals=duals, certificate=cert)

    def summary(self) -> dict:
        """Counts and figures of merit for a one-line report."""
        c = self.netlist.counts()
        rs = [comp.value for comp in self.netlist.by_kind("R")]
        neg = [-1.0 / comp.value for comp in self.netlist.by_role("negres")]
        allr = np.abs(np.array(rs + neg)) if rs or neg else np.zeros(1)
        return {
            "name": self.qp.name, "variables": self.qp.n, "nodes": c["nodes"], "resistors": c.get("R", 0),
            "negative_resistors": len(neg), "diodes": c.get("D", 0), "sources": c.get("V", 0),
            "r_min_ohm": float(allr.min()), "r_max_ohm": float(allr.max()), "hessian": self.method,
            "hessian_error": self.hessian_error, "kappa": self.kappa, "volts_per_unit": self.volts_per_unit,
            "clamped_rows": len(self.clamped_rows),
        }

    def summary_line(self) -> str:
        s = self.summary()
        return (f"{s['name']}: {s['nodes']} nodes, {s['resistors']} resistors, {s['negative_resistors']} negative "
                f"resistors, {s['diodes']} diodes, R {s['r_min_ohm']:.4g}..{s['r_max_ohm']:.4g} ohm, "
                f"Hessian error {s['hessian_error']:.3g} ({s['hessian']}, kappa {s['kappa']:.4g}), "
                f"{s['volts_per_unit']:.4g} V/unit")


def qp_steps(hessian: str = "exact") -> list:
    """The QP-level steps of the chain: one-sided rows, change of variables, linear shift."""
    return [OneSidedRows(), ChangeOfVariables(allow_dominant=(hessian == "exact")), ShiftLinearTerm()]


def reduce_qp(qp: QP, hessian: str = "exact"):
    """QP-level chain (one-sided rows, change of variables, linear shift): returns (reduced QP, AffineMap x(y))."""
    chain = Chain(qp_steps(hessian))
    red, inv = chain.apply(qp)
    return red, Chain.compose(inv)


def synthesis_chain(hessian: str = "exact", kappa: float | None = None, d: float | None = None,
                    config: ArrayConfig | None = None, row_factors: dict | None = None) -> Chain:
    """The whole reduction chain from a (checked) QP to the array as built: the QP steps, SignSplit, RowScaling,
    RowFactors (only with ``row_factors`` {row_origin: factor}: rows made stronger, e.g. for NIC headroom),
    RowBalancing (HessianShaping inside; the exact array DC solver ranks its rounds) and VoltageScaling.
    ``Chain.apply(qp)`` returns (:class:`circuitqp.reductions.circuit_steps.CircuitArray`, inverse data);
    ``Chain.compose(inverse data)`` is the readout x = P V(array nodes) + o."""
    from circuitqp.sim.dc import solve_dc_array
    config = config or ArrayConfig()
    shaping = HessianShaping(hessian, kappa=kappa, d=d)
    return Chain(qp_steps(hessian) + [
        SignSplit(),
        RowScaling(config.r_min, config.r_max),
        *([RowFactors(row_factors)] if row_factors else []),
        RowBalancing(shaping, solve_dc_array, config, iterations=config.balance_iterations),
        VoltageScaling(config, solve_dc_array),
    ])


def synthesize(qp: QP, hessian: str = "exact", kappa: float | None = None, d: float | None = None,
               config: ArrayConfig | None = None, regularize: float = 0.0, check: bool = True,
               row_factors: dict | None = None, label: str | None = None) -> Design:
    """Synthesize the analog array for ``qp``: ``synthesis_chain(...).apply(qp)``, the readout its composed
    inverse, then the netlist of the array.

    hessian: "exact" (default; realized Hessian = kappa*H to rounding) or "paper" (eq. 15 with scale ``d``,
    error O(1/d)); kappa: fixed Hessian scale (exact only); regularize: add regularize*I to H explicitly;
    row_factors: {row_origin: factor} rows scaled up after RowScaling (:class:`RowFactors`); label: a note on the
    array in the title and the deck comments.
    Raises the InputError family for bad or unrealizable problems (RangeError names the row/variable)."""
    config = config or ArrayConfig()
    if hessian not in ("exact", "paper"):
        raise InputError(f"--hessian {hessian!r}: use 'exact' or 'paper'")
    if kappa is not None and hessian != "exact":
        raise InputError("--kappa applies to the exact Hessian method only")
    if check:
        qp = qp.check_convex(regularize)
        qp.check_feasible()
    elif regularize:
        qp = qp.replace(H=qp.H + regularize * sp.identity(qp.n, format="csr"))
    chain = synthesis_chain(hessian, kappa, d, config, row_factors=row_factors)
    built, inverse = chain.apply(qp)
    arr, s, vin_final = built.arr, built.arr.volts_per_unit, built.vin
    vmap = Chain.compose(inverse)            # x from the 2n array node voltages (V)
    readout = Readout(arr.roles().variables, vmap.P, vmap.o, duals=_dual_readout(qp, arr, s))
    title = f"circuitqp {qp.name} ({hessian} Hessian{', ' + label if label else ''})"
    nl = arr.to_netlist(readout, config.diode_model, title=title, vin_override=vin_final)
    nl.options = dict(config.spice_options)
    nl.meta["tran_options"] = dict(config.spice_tran_options)
    nl.meta["comments"] = {"problem": qp.name, "variables": qp.n, "hessian": hessian,
                           "kappa": f"{arr.kappa:.6g}", "volts_per_unit": f"{s:.6g}"}
    if label:
        nl.meta["comments"]["array"] = label
    nl.check()
    if config.nodeset:
        nl.meta["nodeset"] = _nodeset(nl, config.diode_model[1], initial_on=built.diode_on, op=built.op)
    return Design(qp=qp, netlist=nl, array=arr, readout_map=AffineMap(readout.matrix, readout.offset),
                  method=hessian, hessian_error=arr.hessian_error(), kappa=arr.kappa, volts_per_unit=s,
                  clamped_rows=built.clamped, config=config, dc_on=built.diode_on)


def _dual_readout(qp: QP, arr: ArrayProblem, s: float) -> dict:
    """{group: Readout} of the original QP's multipliers from node voltages (array nodes and row centres): the
    array's row multipliers (:func:`circuitqp.reductions.array_steps.row_multiplier_readout`, which undoes the
    voltage scaling s, the row scaling and kappa) mapped through OneSidedRows' row selection
    (:func:`circuitqp.reductions.qp_steps.original_multiplier_maps`)."""
    from circuitqp.reductions.array_steps import row_multiplier_readout
    from circuitqp.reductions.qp_steps import original_multiplier_maps
    dnodes, M = row_multiplier_readout(arr, s)
    out = {}
    for g, Sel in original_multiplier_maps(qp, arr.row_origin).items():
        D = sp.csr_matrix(Sel @ M)
        used = np.unique(D.indices)                       # keep only the nodes the group reads
        out[g] = Readout([dnodes[j] for j in used], D[:, used], np.zeros(D.shape[0]))
    return out


@dataclass
class Answer:
    """An answer read from circuit voltages: x (n,) in the QP's units, ``duals`` {"ineq" (p,), "eq" (q,), "lb"
    (n,), "ub" (n,)} (convention of circuitqp.certificate) and its :class:`circuitqp.certificate.Certificate`."""

    x: np.ndarray
    duals: dict
    certificate: object

    def as_dict(self) -> dict:
        """JSON-safe: x, duals and the certificate."""
        return {"x": [float(v) for v in self.x], "duals": {k: [float(v) for v in np.asarray(d)]
                                                            for k, d in self.duals.items()},
                "certificate": self.certificate.as_dict()}


def _nodeset(nl: Netlist, diode: dict, initial_on: dict | None = None, op=None) -> dict:
    """SPICE starting point and diode-drop trim for ``nl`` at its exact piecewise-linear operating point ``op``
    (the DCResult of ``nl``; computed when None). Returns the ``.nodeset`` map {node: V} and sets
    ``nl.meta["diode_trim"]`` = {row source name: dV (V)}, which :func:`circuitqp.netlist.spice.write_spice` adds to
    those sources' DC values (the IR keeps the ideal values, so the ideal engines are unchanged).

    * Nodesets only on the two nodes of every diode (row centre = anode, cathode): anode at the PL voltage, cathode
      at the PL voltage minus the Shockley drop N*Vt*ln(1 + I/IS) at the PL current (Vt at 300.15 K), so ngspice's
      first diode evaluation is the answer's. Never on other nodes: ngspice replaces a nodeset node's matrix row by
      ``V = nodeset`` during MODEINITJCT/INITFIX and picks its pivot order on that matrix; an equality-row centre's
      true diagonal is exactly 0 (its negative resistor cancels the star), so the order is then kept with a zero
      pivot and the iteration "converges" to a wrong point (3.2 % off on a 2-variable QP), and nodesets on the
      variable nodes empty the centres' columns (singular matrix, gmin stepping).
    * Trim: a conducting row's source is lowered by its diode's drop at the design current, so the Shockley circuit
      has the ideal operating point (cathode = centre - drop, source - drop: the negative resistor carries the
      ideal current). A diode whose cathode is not the plain two-element node (diode + negative-resistor G card to
      a source node driven by one V card to ground) gets no trim."""
    from circuitqp.sim.dc import solve_dc
    if op is None:
        op = solve_dc(nl, check=False, initial_on=initial_on)   # warm start for the sparse active-set method
    at = {}
    for c in nl.components:
        for node in set(c.nodes):
            at.setdefault(node, []).append(c)
    vt = 1.380649e-23 * 300.15 / 1.602176634e-19
    ns, trim = {}, {}
    for name, on in op.diode_on.items():
        d = nl[name]
        anode, cathode = d.nodes[0], d.nodes[1]
        params = nl.models.get(d.model, ("D", diode))[1] if d.model else diode
        n_vt = vt * float(params.get("N", 1.0))
        IS = float(params.get("IS", 1e-14))
        drop = n_vt * np.log1p(max(op.currents[name], 0.0) / IS) if on else 0.0
        for node, v in ((anode, op.voltages[anode]), (cathode, op.voltages[cathode] - drop)):
            if node != "0":
                ns[node] = v
        src = _row_source(at, d, cathode) if on else None
        if src is not None and drop > 0:
            trim[src.name] = -drop if src.nodes[1] == "0" else drop
    nl.meta["diode_trim"] = trim
    return ns


def _row_source(at: dict, diode, cathode: str):
    """The V card driving the negative resistor behind ``diode``'s cathode, when the cathode node holds only the
    diode and one self-controlled G card (cathode, s, cathode, s) whose far node s holds only that G card and one V
    card between s and ground; else None."""
    here = at.get(cathode, [])
    if cathode == "0" or len(here) != 2:
        return None
    g = next((c for c in here if c is not diode), None)
    if g is None or g.kind != "G" or len(g.nodes) != 4 or g.nodes[0] != cathode or tuple(g.nodes[2:]) != g.nodes[:2]:
        return None
    far = g.nodes[1]
    there = at.get(far, [])
    if far == "0" or len(there) != 2:
        return None
    v = next((c for c in there if c is not g), None)
    if v is None or v.kind != "V" or v.wave is not None or "0" not in v.nodes or far not in v.nodes:
        return None
    return v
