"""Netlist IR -> PySpice ``Circuit`` (the same elements as the SPICE text writer)."""
from __future__ import annotations

from circuitqp.names import safe_text
from circuitqp.netlist.ir import Netlist
from circuitqp.netlist.spice import _ident


def to_pyspice(nl: Netlist):
    """A ``PySpice.Spice.Netlist.Circuit`` with the IR's models, elements and options (SI values, no units)."""
    import logging
    logging.getLogger("PySpice").setLevel(logging.CRITICAL)
    from PySpice.Spice.Netlist import Circuit
    c = Circuit(safe_text(nl.title, 200, fallback="circuitqp"))    # user text: one safe line
    for name, (mtype, params) in nl.models.items():
        c.model(_ident(name), _ident(mtype), **{_ident(k): v for k, v in params.items()})
    for comp in nl.components:
        short = comp.name[1:]
        n = comp.nodes
        if comp.kind == "R":
            c.R(short, n[0], n[1], comp.value)
        elif comp.kind == "C":
            c.C(short, n[0], n[1], comp.value)
        elif comp.kind == "L":
            c.L(short, n[0], n[1], comp.value)
        elif comp.kind == "G":
            c.VCCS(short, n[0], n[1], n[2], n[3], transconductance=comp.value)
        elif comp.kind == "E":
            c.VCVS(short, n[0], n[1], n[2], n[3], voltage_gain=comp.value)
        elif comp.kind == "V":
            c.V(short, n[0], n[1], comp.value or 0.0)
        elif comp.kind == "I":
            c.I(short, n[0], n[1], comp.value or 0.0)
        elif comp.kind == "D":
            c.D(short, n[0], n[1], model=_ident(comp.model))
        else:
            raise ValueError(f"{comp.name}: kind {comp.kind} has no PySpice mapping here")
    return c
