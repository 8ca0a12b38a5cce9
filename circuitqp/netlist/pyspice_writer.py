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
        spec = comp.spec
        if spec.pyspice is None:
            raise ValueError(f"{comp.name}: kind {comp.kind} has no PySpice mapping here")
        method, keyword = spec.pyspice   # from the per-kind table circuitqp.netlist.ir.KIND
        if spec.value == "none":
            arg = _ident(comp.model)
        else:
            arg = (comp.value or 0.0) if spec.card == "source" else comp.value
        args = (comp.name[1:], *comp.nodes)
        if spec.card == "ccsource":                   # F/H: the controlling element's name, then the gain
            getattr(c, method)(*args, comp.meta["refs"][0], **{keyword: arg})
        elif keyword is None:
            getattr(c, method)(*args, arg)
        else:
            getattr(c, method)(*args, **{keyword: arg})
    return c
