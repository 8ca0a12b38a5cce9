"""Circuits shared by the transient-engine tests (seeded)."""
import numpy as np

from circuitqp.netlist.ir import Component as K
from circuitqp.netlist.ir import Netlist


def random_qp(seed: int, n: int = 3, p: int = 4, q: int = 1):
    """Strictly convex QP with a non-diagonal H, inequality rows (some active), an equality row, bounds."""
    from circuitqp.qp import QP
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    H = M @ M.T + n * np.eye(n)
    f = rng.standard_normal(n)
    A = rng.standard_normal((p, n))
    x0 = rng.uniform(-0.5, 0.5, n)                       # a feasible point by construction
    b = A @ x0 + rng.uniform(0.0, 0.5, p)
    Aeq = rng.standard_normal((q, n)) if q else None
    beq = Aeq @ x0 if q else None
    return QP(H, f, A, b, Aeq, beq, lb=-2 * np.ones(n), ub=2 * np.ones(n), name=f"rand{seed}")


def rc_netlist(r=1e3, c=1e-9, wave=("PULSE", 0.0, 1.0, 0.0, 1e-9, 1e-9, 1.0, 2.0)):
    return Netlist(title="rc", components=[K("V", "V1", ("in", "0"), 0.0, wave=wave), K("R", "R1", ("in", "out"), r),
                                           K("C", "C1", ("out", "0"), c)])


def from_rest(nl, t_rise=1e-9):
    """Row sources start at 0 V and switch to their values at t = 0 (the array solving from rest)."""
    from circuitqp.realize import copy_netlist, input_step
    nl = copy_netlist(nl)
    vals = {c.name: c.value for c in nl.by_role("rowsrc")}
    for k in vals:
        nl[k].value = 0.0
    return input_step(nl, vals, t_rise=t_rise)


OPT = {"reltol": 1e-6, "vntol": 1e-9, "abstol": 1e-13}


def opamp_circuits():
    """(name, netlist, step, stop, ngspice tmax) of small op-amp macro-model circuits (OPA2365)."""
    from circuitqp.devices.opamp import PARTS, MacroBuilder
    out = []
    nl = Netlist(title="follower", options=dict(OPT), components=[
        K("V", "V1", ("in", "0"), 0.0, wave=("PULSE", 0, 1, 1e-7, 1e-9, 1e-9, 2e-6, 4e-6)),
        K("R", "RL", ("out", "0"), 10e3)])
    MacroBuilder(nl, PARTS["OPA2365"]).opamp("u1", "in", "out", "out")
    out.append(("follower", nl, 1e-9, 4e-6, 1e-10))
    nl = Netlist(title="integrator", options=dict(OPT), components=[
        K("V", "V1", ("in", "0"), 0.0, wave=("PULSE", 0, 0.5, 1e-7, 1e-9, 1e-9, 10e-6, 20e-6)),
        K("R", "R1", ("in", "n"), 1e3), K("C", "C1", ("n", "out"), 1e-9), K("R", "RL", ("out", "0"), 10e3)])
    MacroBuilder(nl, PARTS["OPA2365"]).opamp("u1", "0", "n", "out")
    out.append(("integrator_saturating", nl, 1e-8, 20e-6, 1e-9))
    for port, rs, cc in (("ocs", 20e3, 100e-12), ("scs", 1e3, 0.0)):
        nl = Netlist(title=f"nic_{port}", options=dict(OPT), components=[
            K("V", "V1", ("in", "0"), 0.0, wave=("PULSE", 0, 0.2, 1e-7, 1e-9, 1e-9, 2e-6, 4e-6)),
            K("R", "RS", ("in", "p"), rs), K("C", "CP", ("p", "0"), 5e-12)])
        MacroBuilder(nl, PARTS["OPA2365"]).nic("x1", "p", "0", 1 / 10e3, port=port, ratio=0.1, c_comp=cc)
        out.append((f"nic_{port}", nl, 1e-9, 4e-6, 1e-10))
    return out


def chatter_netlist() -> Netlist:
    """Two ideal diodes in anti-series with a negative resistor (the reference board's DR11 at t = 0): at zero
    current the on state has a falling current and the off state a forward-going voltage, so some instants have no
    consistent state set at the slope level."""
    return Netlist(title="chatter", components=[
        K("V", "V1", ("in", "0"), 0.0, wave=("PWL", [(0.0, 0.0), (1e-6, 1.0), (2e-6, -1.0)])),
        K("R", "R1", ("in", "a"), 1e3), K("C", "C1", ("a", "0"), 1e-12),
        K("D", "D1", ("a", "b"), model="DI"), K("D", "D2", ("0", "b"), model="DI"),
        K("G", "GN", ("b", "0", "b", "0"), -2e-3), K("R", "R2", ("b", "0"), 400.0),
        K("C", "C2", ("b", "0"), 1e-12)], models={"DI": ("D", {"N": 1e-6})})
