"""circuitqp — analog quadratic-programming solver circuits.

Data path (docs/architecture.md): ``qp`` (problem) -> ``reductions`` (invertible steps to circuit form) ->
``array`` (resistor array) -> ``netlist`` (IR, SPICE/PySpice writers) -> ``sim`` (MNA, DC, transient, ngspice)
-> results -> ``analysis`` (Monte Carlo, error models, report) and ``control`` (closed-loop MAV flights).

The public Python API (docs/api.md) is the handful of entry points below, imported lazily on first use so that
``import circuitqp`` stays cheap and free of import cycles::

    import circuitqp as cq
    qp = cq.load_problem("problem.json")          # or cq.QP(H, f, A_ineq, b_ineq, ...)
    design = cq.synthesize(qp)                     # resistor array + readout
    dc = cq.solve_dc(design.netlist)               # exact ideal-diode operating point
    answer = design.answer(dc.voltages)            # x, duals and its KKT certificate
    cq.certify(qp, answer.x)                       # or check any x against the QP

``realize``, ``transient``, ``run_sweep`` (``monte_carlo``), ``report``, ``refine`` and ``fly`` complete it.
"""
from __future__ import annotations

import importlib as _importlib
import sys as _sys
import types as _types

from circuitqp.errors import CircuitQPError, InputError  # noqa: F401
from circuitqp.qp import QP  # noqa: F401

__version__ = "0.1.0"

#: public name -> (module, attribute): the entry points of the Python API (each has its own docstring).
_API = {
    "load_problem": ("circuitqp.io", "load_problem"),
    "synthesize": ("circuitqp.synth", "synthesize"),
    "realize": ("circuitqp.realize", "realize"),
    "solve_dc": ("circuitqp.sim.dc", "solve_dc"),
    "transient": ("circuitqp.sim.transient", "transient"),
    "run_sweep": ("circuitqp.analysis.montecarlo", "run_sweep"),
    "monte_carlo": ("circuitqp.analysis.montecarlo", "run_sweep"),
    "report": ("circuitqp.analysis.report", "report"),
    "refine": ("circuitqp.refine", "refine"),
    "fly": ("circuitqp.control.flight", "fly"),
    "certify": ("circuitqp.certificate", "certify"),
}
#: entry points that share their name with a submodule (``circuitqp.realize``, ``circuitqp.refine``): the module
#: is returned, made callable as the function, so ``from circuitqp import realize`` keeps giving the module.
_SUBMODULE_NAMES = {"realize", "refine"}

__all__ = ["QP", "CircuitQPError", "InputError", *_API]


class _CallableModule(_types.ModuleType):
    """A submodule that, called, runs its same-named entry point (see ``_SUBMODULE_NAMES``)."""

    def __call__(self, *args, **kwargs):
        return getattr(self, self.__name__.rsplit(".", 1)[1])(*args, **kwargs)


class _Package(_types.ModuleType):
    """The package module: when the import system binds ``circuitqp.realize``/``circuitqp.refine`` (a submodule
    imported directly), the module is made callable first, so ``circuitqp.realize(...)`` always works."""

    def __setattr__(self, name, value):
        if name in _SUBMODULE_NAMES and isinstance(value, _types.ModuleType) and not callable(value):
            value.__class__ = _CallableModule
        super().__setattr__(name, value)


def __getattr__(name: str):
    try:
        mod_name, attr = _API[name]
    except KeyError:
        raise AttributeError(f"module 'circuitqp' has no attribute {name!r}") from None
    mod = _importlib.import_module(mod_name)
    if name in _SUBMODULE_NAMES:
        if not callable(mod):
            mod.__class__ = _CallableModule
        return mod
    value = getattr(mod, attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))


_sys.modules[__name__].__class__ = _Package
