"""Device models that stamp themselves into MNA (see ``base`` for the protocol) and the factory that turns a
netlist IR into devices.

Diodes: ``diode="ideal"`` makes every D an ideal piecewise-linear switch (a model with reverse breakdown BV is
refused), ``"shockley"`` uses its ``.model`` (SPICE's junction diode: IS, N, RS, CJO, VJ, M, FC, TT, BV, IBV),
``"auto"`` (default) treats near-ideal models (N <= 0.05, i.e. a forward drop of about a millivolt or less, RS = 0,
no charge storage, no breakdown) as ideal and the rest as junction diodes.
"""
from __future__ import annotations

from circuitqp.devices.base import Device, JacobianStamper, SetupContext, Stamper  # noqa: F401
import math

from circuitqp.devices.diode import IdealDiode, ShockleyDiode, diode_params, has_dynamics
from circuitqp.devices.linear import (CCCS, CCVS, VCCS, VCVS, Capacitor, CurrentSource, Inductor,  # noqa: F401
                                      MutualInductance, Resistor, VoltageSource)
from circuitqp.netlist.ir import KIND
from circuitqp.netlist.waveforms import from_wave
from circuitqp.errors import NetlistError

NEAR_IDEAL_N = 0.05


def _diode(c, netlist, diode, tstep, tstop, gmin):
    if c.model not in netlist.models:
        raise NetlistError(f"{c.name}: diode model {c.model!r} is not defined (.model {c.model} D(...))")
    mtype, params = netlist.models[c.model]
    if str(mtype).upper() != "D":
        raise NetlistError(f"{c.name}: model {c.model} has type {mtype}, a diode needs type D")
    try:
        p = diode_params(params, c.model)
    except NetlistError as exc:
        where = (c.meta or {}).get("where")           # file:line of the card and of its .model (SPICE reader)
        mwhere = ((getattr(netlist, "meta", None) or {}).get("model_where") or {}).get(c.model)
        raise NetlistError(f"{where + ': ' if where else ''}{c.name}: {exc}"
                           + (f" (.model at {mwhere})" if mwhere else "")) from None
    if diode == "ideal" and math.isfinite(p["BV"]):
        raise NetlistError(f"{c.name}: model {c.model} breaks down at BV = {p['BV']:g} V, which an ideal diode "
                           "cannot represent (use the junction model: diode='auto' or 'shockley')")
    # an ideal switch stores no charge and does not break down: near-ideal models with CJO/TT/BV stay junctions
    ideal = diode == "ideal" or (diode == "auto" and p["N"] <= NEAR_IDEAL_N and p["RS"] == 0.0
                                 and not has_dynamics(p))
    if ideal:
        return IdealDiode(c.name, c.nodes)
    reltol = float(netlist.options.get("reltol", 1e-3)) if netlist.options else 1e-3
    return ShockleyDiode(c.name, c.nodes, p["IS"], p["N"], p["RS"], gmin=gmin, CJO=p["CJO"], VJ=p["VJ"],
                         M=p["M"], FC=p["FC"], TT=p["TT"], BV=p["BV"], IBV=p["IBV"], NBV=p["NBV"], reltol=reltol)


def _mutual(c, *_):
    # the inductors are found by name when the device stamps (NetlistError naming K when one is missing)
    return MutualInductance(c.name, tuple((c.meta or {}).get("refs", ())), c.value)


# device factories by the name in each kind's row of circuitqp.netlist.ir.KIND (KindSpec.device):
# factory(component, netlist, diode, tstep, tstop, gmin) -> Device
FACTORIES = {
    "resistor": lambda c, *_: Resistor(c.name, c.nodes, c.value),
    "capacitor": lambda c, *_: Capacitor(c.name, c.nodes, c.value),
    "inductor": lambda c, *_: Inductor(c.name, c.nodes, c.value),
    "voltage_source": lambda c, nl, d, tstep, tstop, g: VoltageSource(c.name, c.nodes,
                                                                      from_wave(c.wave, c.value, tstep, tstop)),
    "current_source": lambda c, nl, d, tstep, tstop, g: CurrentSource(c.name, c.nodes,
                                                                      from_wave(c.wave, c.value, tstep, tstop)),
    "vccs": lambda c, *_: VCCS(c.name, c.nodes, c.value),
    "vcvs": lambda c, *_: VCVS(c.name, c.nodes, c.value),
    "diode": _diode,
    "mutual": _mutual,
    "cccs": lambda c, *_: CCCS(c.name, c.nodes, c.value, (c.meta or {}).get("refs", ("",))[0]),
    "ccvs": lambda c, *_: CCVS(c.name, c.nodes, c.value, (c.meta or {}).get("refs", ("",))[0]),
}


_NO_DEVICE = {"X": "subcircuit instances are not supported by the native engine; flatten the subcircuit "
                   "(circuitqp.realize builds op-amp circuits from primitives)"}


def build(netlist, diode: str = "auto", tstep: float = 1e-9, tstop: float = float("inf")) -> list:
    """Devices for every component of ``netlist`` (circuitqp.netlist.ir.Netlist), each made by the factory its
    kind's row of :data:`circuitqp.netlist.ir.KIND` names (:data:`FACTORIES`).

    tstep/tstop (s) give SPICE's defaults for PULSE edges and width. Raises NetlistError for unsupported cards."""
    if diode not in ("auto", "ideal", "shockley"):
        raise NetlistError(f"diode treatment {diode!r}: use 'auto', 'ideal' or 'shockley'")
    gmin = float(netlist.options.get("gmin", 1e-12)) if netlist.options else 1e-12
    out = []
    for c in netlist.components:
        factory = FACTORIES.get(KIND[c.kind].device)
        if factory is None:
            raise NetlistError(f"{c.name}: " + _NO_DEVICE.get(c.kind, f"unsupported element kind {c.kind}"))
        out.append(factory(c, netlist, diode, tstep, tstop, gmin))
    return out
