"""Regression: a slow crossing (switching function within tolerance at the located event, below -tol just after
it) used to end in "switching does not advance (Zeno)"; the exact engine now takes the switch and agrees with
BDF2. The variant is draw 798 of the benchmark's seeded tolerance variants of the MAV array with the
previous REFERENCE design (1 nF across R2: circuitqp.realize.PREVIOUS_REFERENCE), where the slow crossing was found."""
import numpy as np

from circuitqp.realize import PREVIOUS_REFERENCE as REFERENCE, Parasitics, copy_netlist, input_step, realize
from circuitqp.sim.transient import transient


def reference_dac_variant(design, k=798, seed=0):
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    base = realize(design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_ratio=REFERENCE["nic_ratio"],
                   nic_r2=REFERENCE["nic_r2"], nic_margin=REFERENCE["nic_margin"],
                   nic_min_headroom=REFERENCE["nic_min_headroom"], parasitics=par)
    # tools/bench_transient.py variants(): 1 % resistors, 20 % parasitic C, 10 % compensation C
    rng = np.random.default_rng(seed)
    res = [c for c in base.components if c.kind == "R" and c.role in ("star", "cancel", "ground", "nic")]
    pc = [c for c in base.components if c.kind == "C" and c.role == "parasitic"]
    cc = [c for c in base.components if c.kind == "C" and c.role == "nic"]
    for _ in range(k + 1):
        v = {c.name: c.value * (1 + 0.01 * rng.standard_normal()) for c in res}
        v.update({c.name: c.value * (1 + 0.2 * rng.uniform(-1, 1)) for c in pc})
        v.update({c.name: c.value * (1 + 0.1 * rng.uniform(-1, 1)) for c in cc})
    nl = copy_netlist(base)
    for name, val in v.items():
        nl[name].value = val
    vals = {c.name: c.value for c in nl.by_role("rowsrc")}
    for name, val in vals.items():
        nl[name].value = 0.99 * val
    return input_step(nl, vals, t_rise=1e-8)


def test_slow_crossing_switches_and_matches_bdf(mav_design):
    nl = reference_dac_variant(mav_design)
    ex = transient(nl, 5e-7, 6e-4)
    assert ex.completed and ex.counters.get("forced_switches", 0) >= 1
    bdf = transient(nl, 5e-7, 6e-4, method="bdf")
    assert max(float(np.abs(ex.nodes[n] - bdf.nodes[n]).max()) for n in ex.nodes) < 1e-3
    assert np.abs(ex.readout(nl.readout)[:, -1] - bdf.readout(nl.readout)[:, -1]).max() < 1e-9
