"""The native transient engines by name: one protocol and the ENGINES registry (``transient(method=...)``).

Protocol (every registered engine): ``make(ckt)`` returns an object with

    integrate(t_out (T,) s, x0 (N,), rows_out (k,) int, v_limit V, q0 (N,) | None) -> (Y (k, T), x_end (N,), info)

where ``info`` holds at least ``"diverged"`` (bool), ``"t_end"`` (s) and ``"message"``, and the object has a
``counters`` dict. ``q0`` is the charge/flux vector C x(0-) of a SPICE UIC start with IC= values; an engine that
cannot start from charges declares ``charges=False`` (``method="auto"`` then picks the stiff integrator).

An :class:`EngineSpec` also declares what the front end (circuitqp.sim.transient.transient) needs to know:
``smooth`` (accepts smooth nonlinear devices), ``charges`` (accepts q0) and ``fallback`` (the engine that takes
over under ``method="auto"`` when this one raises HigherIndexError or a non-singular SimulationError), and
``label`` (the result's ``engine`` is ``"native-<label>"``) and ``title`` (its name in messages). The engines
register themselves where they are defined (circuitqp.sim.transient), so this module imports none of them; the
``method="auto"`` rule is ``circuitqp.sim.transient.choose_method`` (one function).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from circuitqp.errors import InputError


@dataclass(frozen=True)
class EngineSpec:
    """One registered engine (module docstring)."""

    name: str
    make: Callable
    smooth: bool
    charges: bool
    fallback: str | None = None
    label: str | None = None
    title: str = ""

    @property
    def result_label(self) -> str:
        return self.label or self.name


ENGINES: dict = {}


def register(spec: EngineSpec) -> EngineSpec:
    """Add ``spec`` to :data:`ENGINES` (a name registered twice is replaced: module reloads)."""
    ENGINES[spec.name] = spec
    return spec


def engine(name: str) -> EngineSpec:
    """The engine registered as ``name``; InputError listing the choices otherwise."""
    try:
        return ENGINES[name]
    except (KeyError, TypeError):
        raise InputError(f"method {name!r}: use 'auto' or one of {', '.join(repr(k) for k in ENGINES)}") from None
