"""Op-amp realization of MPC arrays with small NIC headroom: the DC answer of the realized circuit is the QP's.

Regression for the 100-variable ``testing.mpc_qp(6, 4, 10)`` case, whose REFERENCE op-amp realization settled to
an equilibrium 1.65 off the optimum. Causes (found on it and on the 30-variable ``mpc_qp(4, 2, 5)`` used here,
which fails the same way): the ``nic_margin="auto"`` margins (NICs strengthened by 2-5 % where the headroom is
0.05-5 %; the arrays amplify NIC conductance errors ~1/headroom), the finite open-loop gain of the op-amps (each
NIC 1.2e-5 too strong) and NIC op-amps driven into their output clamp. Checked with the native DC and ngspice .op.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from circuitqp import testing
from circuitqp.devices.opamp import PARTS, MacroBuilder
from circuitqp.errors import RangeError
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.realize import (RAIL_GUARD, REFERENCE, _compensate, _dc_voltages, nic_dc_conductance, nic_headroom,
                               realize)
from circuitqp.reference import solve_reference
from circuitqp.synth import synthesize

REF_KW = {k: REFERENCE[k] for k in ("part", "nic_port", "nic_ratio", "nic_r2", "nic_comp", "nic_margin",
                                    "nic_min_headroom")}
OPAMP_TOL = 1e-3      # circuitqp.certificate ENGINE_TOL["transient-opamp"] (relative)


@pytest.fixture(scope="module")
def mpc30():
    qp = testing.mpc_qp(4, 2, 5)
    design = synthesize(qp)
    return qp, design, solve_reference(qp).x


@pytest.fixture(scope="module")
def mpc30_ref(mpc30):
    """The REFERENCE op-amp realization of the 30-variable array."""
    return realize(mpc30[1].netlist, "opamp", **REF_KW)


@pytest.fixture(scope="module")
def mpc30_headroom(mpc30):
    return nic_headroom(mpc30[1].netlist)


def _dc_x(nl):
    v = _dc_voltages(nl)
    assert v is not None, "no DC operating point"
    return v, np.asarray(nl.readout.apply(v), float)


def _clamp(part=REFERENCE["part"]):
    m = PARTS[part]
    return m.v_neg + m.swing, m.v_pos - m.swing


def test_array_has_small_headroom(mpc30_headroom):
    """The case is the intended one: NICs with headroom far below the 5 % that 'auto' margins aim for."""
    h = mpc30_headroom
    assert min(h.values()) < 0.005
    assert sum(v < REF_KW["nic_min_headroom"] for v in h.values()) >= 10


def test_previous_reference_realization_was_off(mpc30):
    """The previous behaviour (margins at any accuracy cost, ideal-op-amp NIC values, ratio 0.1 everywhere)
    reproduces the failure: its DC answer is far from the optimum."""
    _, design, xr = mpc30
    old = realize(design.netlist, "opamp", nic_exact=False, nic_margin_tol=1e9, **REF_KW)
    _, x = _dc_x(old)
    assert np.abs(x - xr).max() > 0.1 * max(1.0, np.abs(xr).max())


def test_reference_realization_dc_is_the_optimum(mpc30, mpc30_ref, mpc30_headroom):
    """REFERENCE realization: native DC within the op-amp certificate tolerance of the optimum, every op-amp
    output stage inside its clamp minus the guard, margins dropped when they would cost accuracy."""
    _, design, xr = mpc30
    nl = mpc30_ref
    meta = nl.meta["realization"]
    v, x = _dc_x(nl)
    scale = max(1.0, np.abs(xr).max())
    assert np.abs(x - xr).max() <= OPAMP_TOL * scale
    assert meta["nic_margin_error"] <= 1e-4 * scale
    lo, hi = _clamp()
    y = np.array([val for net, val in v.items() if net.endswith("_y")])
    assert y.size == len(mpc30_headroom)
    assert y.max() <= hi - RAIL_GUARD + 1e-6 and y.min() >= lo + RAIL_GUARD - 1e-6
    assert meta["nic_ratio_lowered"], "this array needs a lowered R1/R2 somewhere"
    for row, r in meta["nic_ratio_lowered"].items():
        assert 0 < r < REF_KW["nic_ratio"]
        assert nl[f"RN{row}_1"].value == pytest.approx(r * REF_KW["nic_r2"], rel=1e-12)


def test_reference_realization_ngspice_op(mpc30, mpc30_ref):
    """Independent check: ngspice .op of the same realized netlist (killable worker) gives the optimum too."""
    from circuitqp.sim.ngspice_proc import run_op_isolated
    _, design, xr = mpc30
    nl = mpc30_ref
    v = run_op_isolated(nl, timeout=60)
    x = np.asarray(nl.readout.apply(v), float)
    assert np.abs(x - xr).max() <= OPAMP_TOL * max(1.0, np.abs(xr).max())
    lo, hi = _clamp()
    y = np.array([val for net, val in v.items() if net.endswith("_y")])
    assert y.max() < hi and y.min() > lo


def test_array_beyond_the_rails_is_refused():
    """mpc_qp(2, 1, 5): NIC op-amps whose DC output stage would sit beyond the clamp for every R1/R2 (port
    voltage plus the R_O drop of the NIC current) are refused with a RangeError naming the rows; the previous
    realization of it did saturate an op-amp and was off."""
    qp = testing.mpc_qp(2, 1, 5)
    design = synthesize(qp)
    kw = {**REF_KW, "part": "OPA2365"}    # the ADA4807 (5 ohm R_O) of REFERENCE fits these rails
    with pytest.raises(RangeError, match=r"row \d+ \(GN\d+\): port .* beyond the clamp by"):
        realize(design.netlist, "opamp", **kw)
    old = realize(design.netlist, "opamp", nic_exact=False, nic_margin_tol=1e9, **kw)
    v, x = _dc_x(old)
    lo, hi = _clamp("OPA2365")
    y = np.array([val for net, val in v.items() if net.endswith("_y")])
    assert y.max() >= hi - 1e-3 or y.min() <= lo + 1e-3
    xr = solve_reference(qp).x
    assert np.abs(x - xr).max() > OPAMP_TOL * max(1.0, np.abs(xr).max())


@settings(max_examples=30, deadline=None)
@given(g=st.floats(1e-7, 1e-2), ratio=st.floats(1e-3, 1.0), a0=st.floats(1e3, 1e8), rout=st.floats(0.0, 200.0),
       port=st.sampled_from(["ocs", "scs"]))
def test_compensation_inverts_the_dc_conductance(g, ratio, a0, rout, port):
    """Law: the compensated set value realizes the target conductance exactly at DC."""
    assume((1 + ratio) ** 2 / (ratio * a0) < 0.5)      # first-order loss of the NIC below half its value
    m = PARTS["OPA2365"].replace(a0=a0, rout=rout)
    g_set = _compensate(g, ratio, 10e3, m, port)
    assert nic_dc_conductance(g_set, ratio, 10e3, a0, rout, port) == pytest.approx(g, rel=1e-9)


def test_unrealizable_nic_is_refused():
    """An scs NIC whose op-amp gain cannot make up R1/R2 (A0 = 1000, R1/R2 = 1e-3: the NIC comes out with the
    wrong sign) raises RangeError instead of realizing a wrong conductance."""
    m = PARTS["OPA2365"].replace(a0=1e3)
    assert nic_dc_conductance(1e-3, 1e-3, 10e3, m.a0, m.rout, "scs") <= 0
    with pytest.raises(RangeError, match="cannot realize"):
        _compensate(1e-3, 1e-3, 10e3, m, "scs")


@pytest.mark.parametrize("port", ["ocs", "scs"])
def test_dc_conductance_formula_matches_the_macro_model(port):
    """nic_dc_conductance against the DC solution of the very macro-model NIC the realization builds."""
    m = PARTS["OPA2365"]
    g, ratio, r2, va = 2e-3, 0.1, 10e3, 0.3
    nl = Netlist(title="nic")
    nl.add(Component("V", "VA", ("a", "0"), va))
    MacroBuilder(nl, m).nic("n0", "a", "0", g, port=port, ratio=ratio, r2=r2)
    v = _dc_voltages(nl)
    i_port = (v["a"] - v["n0_o"]) / (ratio / g)         # current a -> o through Z
    assert -i_port / va == pytest.approx(nic_dc_conductance(g, ratio, r2, m.a0, m.rout, port), rel=1e-7)
    assert nic_dc_conductance(g, ratio, r2, m.a0, m.rout, port) != pytest.approx(g, rel=1e-6)
