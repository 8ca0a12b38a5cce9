"""NIC DC headroom (g > G_ext for the port at the inverting input) and the robust reference design."""
import numpy as np
import pytest

from circuitqp.errors import InputError
from circuitqp.realize import REFERENCE, Parasitics, auto_margins, nic_headroom, realize
from circuitqp.sim.mna import Circuit
from circuitqp.sim.stability import analyze, analyze_netlist
from circuitqp.sim.transient import operating_point

PAR = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])


def opamp(design, **kw):
    return realize(design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], parasitics=PAR, **kw)


def test_dc_headroom_predicts_the_eigen_analysis(mav_design):
    h = nic_headroom(mav_design.netlist)
    weak = min(h, key=h.get)
    assert 0 < h[weak] < 0.05 and all(v >= 0.05 for r, v in h.items() if r != weak)
    # weakening that NIC by a bit less than its headroom keeps the array stable, a bit more makes it unstable
    assert analyze_netlist(opamp(mav_design, nic_margin={weak: 0.8 * h[weak]})).stable
    bad = analyze_netlist(opamp(mav_design, nic_margin={weak: 1.25 * h[weak]}))
    assert not bad.stable
    assert any(n.startswith((f"un{weak}_", f"n{weak}_")) for n in bad.dominant()["nets"])


def test_auto_margins_reach_the_minimum_headroom(mav_design):
    m = auto_margins(mav_design.netlist, 0.05)
    h = nic_headroom(mav_design.netlist)
    assert set(m) == {r for r, v in h.items() if v < 0.05}
    # realizing those NICs stronger by m gives them exactly 5 % headroom (same DC formula on the scaled netlist)
    from circuitqp.realize import copy_netlist
    nl = copy_netlist(mav_design.netlist)
    for c in nl.by_role("negres"):
        if c.meta.get("row") in m:
            c.value *= 1.0 - m[c.meta["row"]]
    h2 = nic_headroom(nl)
    for r in m:
        assert h2[r] == pytest.approx(0.05, abs=1e-9)
    with pytest.raises(InputError):
        auto_margins(mav_design.netlist, 1.5)
    with pytest.raises(InputError):
        opamp(mav_design, nic_margin="strong")
    with pytest.raises(InputError):
        opamp(mav_design, nic_margin={"rows": 0.1})


def test_reference_design_is_accurate_and_robust_to_resistor_tolerances(mav_design, mav_reference):
    ref = opamp(mav_design, nic_margin=REFERENCE["nic_margin"], nic_min_headroom=REFERENCE["nic_min_headroom"])
    exact = opamp(mav_design, nic_margin=0.0)
    rng = np.random.default_rng(11)
    res = {}
    for name, nl in (("ref", ref), ("exact", exact)):
        ckt = Circuit(nl)
        x = operating_point(ckt)
        hint = ckt.states()
        xr = nl.readout.apply({ckt.names[i]: x[i] for i in range(ckt.n_nets)})
        res[name] = {"err": float(np.abs(xr - mav_reference).max()), "stable": []}
        r = [c for c in nl.components if c.kind == "R" and c.role in ("star", "cancel", "ground", "nic")]
        draws = rng.standard_normal((16, len(r)))
        for k in range(16):
            ckt.set_values({c.name: c.value * (1 + 0.01 * z) for c, z in zip(r, draws[k])})
            operating_point(ckt, hint=hint)
            res[name]["stable"].append(analyze(ckt).stable)
    # the weak row's margin costs no accuracy on this QP, and every 1 %-resistor variant stays stable
    assert res["ref"]["err"] < 2 * res["exact"]["err"] + 1e-6
    assert all(res["ref"]["stable"])
    assert not all(res["exact"]["stable"])         # without the margin some variants tip over
