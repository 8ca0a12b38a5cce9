"""Engine v2 (issue 11): the stiff BDF2 integrator with factor reuse and the terminating switching rule, IC=/.ic/
uic/tstart, negative resistors; native vs ngspice (same deck text) and analytic solutions."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError, SimulationError, SingularCircuitError
from circuitqp.netlist.ir import Component as K
from circuitqp.netlist.ir import Netlist
from simcircuits import chatter_netlist
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.sim.integrator import FactorCache, StiffEngine
from circuitqp.sim.mna import Circuit
from circuitqp.sim.ngspice_proc import run_transient_isolated
from circuitqp.sim.transient import operating_point, output_grid, transient

TOL = 1e-3   # V, native vs ngspice on a common grid


def deck(tmp_path, text, name="d.cir"):
    p = tmp_path / name
    p.write_text(text)
    return str(p), text


def ng(text, step, stop, start=0.0):
    return run_transient_isolated(text, step, stop, start, tmax=step / 10, timeout=60)


# ------------------------------------------------------------------------------------------ initial conditions
RC_UIC = """rc discharge from IC
C1 a 0 1u IC=1
R1 a 0 1k
.options reltol=1e-6 abstol=1e-13 vntol=1e-9
.tran 10u 5m uic
.end
"""


def test_capacitor_ic_with_uic_discharges_like_the_exponential_in_both_engines(tmp_path):
    path, text = deck(tmp_path, RC_UIC)
    nl = read_spice(path)
    nat = transient(nl)
    t = nat.time
    ana = np.exp(-t / 1e-3)                              # R C = 1 ms, v(0) = IC = 1 V
    # a linear circuit: the consistent UIC start holds the IC charge, so the exact engine integrates it in closed form
    assert nat.engine == "native-exact"
    assert np.abs(nat.node("a") - ana).max() < 1e-9
    ref = ng(text, 10e-6, 5e-3)
    assert np.abs(ref.node("a") - ana).max() < TOL
    assert np.abs(nat.node("a") - ref.node("a")).max() < TOL


def test_without_uic_the_capacitor_ic_is_ignored_like_spice(tmp_path):
    path, text = deck(tmp_path, RC_UIC.replace(" uic", ""))
    nat = transient(read_spice(path))
    assert np.abs(nat.node("a")).max() < 1e-12           # the operating point is 0 V and nothing drives it
    ref = ng(text, 10e-6, 5e-3)
    assert np.abs(ref.node("a")).max() < TOL


def test_inductor_ic_with_uic(tmp_path):
    text = """rl decay
L1 a 0 1m IC=2m
R1 a 0 10
.tran 1u 300u uic
.end
"""
    path, _ = deck(tmp_path, text)
    nl = read_spice(path)
    nat = transient(nl, branches=True)
    ckt = Circuit(nl)
    # the branch current of L1 decays as i0 exp(-t R/L); v(a) = -R i (current leaves a through L to ground)
    ana = -10.0 * 2e-3 * np.exp(-nat.time * 10.0 / 1e-3)
    assert "I(L1)" in ckt.names
    assert np.abs(nat.node("a")[1:] - ana[1:]).max() < 1e-4
    ref = ng(text, 1e-6, 300e-6)
    assert np.abs(nat.node("a")[1:] - ref.node("a")[1:]).max() < TOL


def test_dot_ic_forces_the_operating_point_then_releases(tmp_path):
    text = """dot-ic
V1 in 0 DC 0
R1 in a 1k
C1 a 0 1u
.ic V(a)=1
.tran 10u 4m
.end
"""
    path, _ = deck(tmp_path, text)
    nat = transient(read_spice(path))
    ana = np.exp(-nat.time / 1e-3)
    assert np.abs(nat.node("a") - ana).max() < 1e-4
    ref = ng(text, 10e-6, 4e-3)
    assert np.abs(nat.node("a") - ref.node("a")).max() < TOL


def test_tstart_gives_output_from_tstart_only(tmp_path):
    path, text = deck(tmp_path, RC_UIC.replace(".tran 10u 5m uic", ".tran 10u 5m 2m uic"))
    nl = read_spice(path)
    nat = transient(nl)
    assert nat.time[0] == pytest.approx(2e-3) and nat.time[-1] == pytest.approx(5e-3)
    assert np.abs(nat.node("a") - np.exp(-nat.time / 1e-3)).max() < 1e-4
    ref = ng(text, 10e-6, 5e-3, 2e-3)
    assert np.allclose(ref.time, nat.time)
    # ngspice saves its first point after tstart (the grid clamps to it), so its t = tstart sample lags by one
    # internal step; from the second sample on both agree
    assert np.abs(nat.node("a")[1:] - ref.node("a")[1:]).max() < TOL


# ------------------------------------------------------------------------------------------ negative resistors
def test_negative_r_card_stamps_the_negative_conductance(tmp_path):
    text = """negative r
V1 in 0 DC 1
R1 in a 1k
R2 a 0 -2k
C1 a 0 1n
.tran 0.1u 20u
.end
"""
    path, _ = deck(tmp_path, text)
    nl = read_spice(path)
    x = operating_point(Circuit(nl))
    # KCL at a: (1 - v)/1k + v/2k = 0 -> v = 2 V
    assert x[Circuit(nl).index["a"]] == pytest.approx(2.0, rel=1e-12)
    res = transient(nl)
    assert res.stable and np.abs(res.node("a") - 2.0).max() < 1e-9
    ref = ng(text, 0.1e-6, 20e-6)
    assert np.abs(res.node("a") - ref.node("a")).max() < TOL


# ------------------------------------------------------------------------------------------ linear algebra
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.integers(1, 6))
def test_woodbury_update_equals_a_fresh_factorization(seed, flips):
    """Law: after switching a few ideal diodes, the low-rank (Woodbury) solve on the cached LU equals a direct
    solve of the new matrix."""
    rng = np.random.default_rng(seed)
    n = 8
    comps = [K("V", "V1", ("n0", "0"), 1.0)]
    for i in range(n):
        comps.append(K("R", f"R{i}", (f"n{i}", f"n{i + 1}"), float(rng.uniform(100, 1e4))))
        comps.append(K("C", f"C{i}", (f"n{i + 1}", "0"), float(rng.uniform(1e-12, 1e-9))))
        comps.append(K("D", f"D{i}", (f"n{i + 1}", "0"), model="DI"))
        comps.append(K("R", f"RG{i}", (f"n{i + 1}", "0"), float(rng.uniform(1e3, 1e5))))
    nl = Netlist(title="ladder", components=comps, models={"DI": ("D", {"N": 1e-6})})
    ckt = Circuit(nl, diode="ideal")
    fc = FactorCache(ckt, max_rank=48)
    alpha = 1e9
    b = rng.standard_normal(ckt.N)
    fc.solve(alpha, b)                                  # factor in the all-off base state
    states = np.zeros(len(ckt.pl), int)
    states[rng.choice(len(ckt.pl), size=min(flips, len(ckt.pl)), replace=False)] = 1
    ckt.set_states(states)
    x = fc.solve(alpha, b)
    import scipy.sparse.linalg as spla
    ref = spla.spsolve((ckt.G + alpha * ckt.C).tocsc(), b)
    assert fc.counters["factorizations"] == 1 and fc.counters["woodbury_solves"] == 1
    assert np.allclose(x, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


# ------------------------------------------------------------------------------------------ termination
@st.composite
def pl_circuits(draw):
    """Random small circuits of resistors (some negative), capacitors, ideal diodes and PULSE/PWL sources."""
    n = draw(st.integers(2, 5))
    nets = [f"n{i}" for i in range(n)]
    comps = [K("V", "V1", ("n0", "0"), 0.0, wave=("PULSE", -1.0, 1.0, 0.0, 1e-8, 1e-8, 2e-7, 5e-7))]
    comps.append(K("V", "V2", ("s2", "0"), 0.0, wave=("PWL", [(0.0, 0.0), (3e-7, 0.5), (6e-7, -0.5)])))
    comps.append(K("R", "RS2", ("s2", nets[-1]), draw(st.floats(100, 1e4))))
    k = 0
    for i in range(1, n):
        comps.append(K("R", f"R{i}", (nets[i - 1], nets[i]), draw(st.floats(100, 1e4))))
        comps.append(K("R", f"RG{i}", (nets[i], "0"), draw(st.floats(1e3, 1e5))))
        comps.append(K("C", f"C{i}", (nets[i], "0"), draw(st.floats(1e-12, 1e-10))))
    for _ in range(draw(st.integers(1, 4))):
        a, b = draw(st.sampled_from(nets + ["0"])), draw(st.sampled_from(nets + ["0"]))
        if a != b:
            comps.append(K("D", f"D{k}", (a, b), model="DI"))
            k += 1
    if draw(st.booleans()):
        i = draw(st.integers(1, n - 1))
        comps.append(K("G", "GNEG", (nets[i], "0", nets[i], "0"), -draw(st.floats(1e-5, 5e-4))))
    return Netlist(title="randpl", components=comps, models={"DI": ("D", {"N": 1e-6})})


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pl_circuits())
def test_switching_rule_terminates_with_bounded_work(nl):
    """Law: the stiff integrator never reports cycling or Zeno; its work per accepted step is bounded by the
    rule's constants (cuts + switches + LTE rejections per step <= 8 + log2(h/h_ev) + max_flips + log2 ladder)."""
    try:
        ckt = Circuit(nl, diode="ideal")
        x0 = operating_point(ckt, 0.0)
    except (SingularCircuitError, SimulationError, InputError):
        return      # a floating net, a diode loop or no consistent DC state: the DC solver's verdict
    t_out = output_grid(2e-8, 8e-7)
    eng = StiffEngine(ckt)
    Y, xe, info = eng.integrate(t_out, x0, np.arange(ckt.n_nets))
    c = eng.counters
    assert info["diverged"] or np.all(np.isfinite(Y))
    per_step = (c["rejected"] + c["events"]) / max(c["steps"], 1)
    assert per_step <= 8 + np.log2(1e7) + eng.max_flips + 40
    assert c["steps"] <= 1e6


def test_a_diode_pair_without_consistent_state_is_integrated_not_refused():
    """Two ideal diodes in anti-series with a negative resistor: from rest some steps have no consistent state set
    within tolerance; the rule accepts the least-violating one (counted) instead of raising."""
    nl = chatter_netlist()
    res = transient(nl, 1e-8, 3e-6, method="bdf")
    assert res.completed
    assert np.all(np.isfinite(res.node("a")))


# ------------------------------------------------------------------------------------------ large arrays
def test_method_auto_uses_the_integrator_for_a_large_array_and_reaches_its_equilibrium():
    """A 30-variable MPC array in the op-amp realization (N > EXACT_MAX_UNKNOWNS): auto picks the stiff
    integrator; the waveform ends at the circuit's DC equilibrium for its final state set (same diode states)."""
    from circuitqp import testing
    from circuitqp.realize import REFERENCE, Parasitics, input_step, realize
    from circuitqp.sim.transient import EXACT_MAX_UNKNOWNS
    from circuitqp.synth import synthesize
    design = synthesize(testing.mpc_qp(4, 2, 5))
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    nl = realize(design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_margin=REFERENCE["nic_margin"],
                 nic_min_headroom=REFERENCE["nic_min_headroom"], parasitics=par)
    vals = {c.name: c.value for c in nl.by_role("rowsrc")}
    for k in vals:
        nl[k].value = 0.99 * vals[k]
    nl = input_step(nl, vals, t_rise=1e-8)
    ckt = Circuit(nl)
    assert ckt.N > EXACT_MAX_UNKNOWNS
    # slowest modes ~ -100 /s: run 60 ms so that the waveform has settled to its equilibrium
    res = transient(nl, 6e-5, 6e-2, circuit=ckt)
    assert res.engine == "native-bdf" and res.completed and res.stable
    x_end = np.array([res.nodes[n][-1] for n in ckt.node_names()])
    x_dc = operating_point(ckt, 6e-2, hint=ckt.states())[:ckt.n_nets]
    assert np.abs(x_end - x_dc).max() < 1e-3 * max(1.0, np.abs(x_dc).max())


# ------------------------------------------------------------------------------------------ more decks vs ngspice
def test_series_rlc_from_initial_conditions_matches_the_analytic_ringdown(tmp_path):
    text = """rlc ringdown
C1 a 0 1n IC=1
L1 a b 10u IC=0
R1 b 0 20
.options reltol=1e-6 abstol=1e-13 vntol=1e-9
.tran 5n 2u uic
.end
"""
    path, _ = deck(tmp_path, text)
    nat = transient(read_spice(path))
    R, L, C = 20.0, 10e-6, 1e-9
    a = R / (2 * L)
    wd = np.sqrt(1 / (L * C) - a * a)
    t = nat.time
    ana = np.exp(-a * t) * (np.cos(wd * t) + a / wd * np.sin(wd * t))    # v_C(0) = 1 V, i_L(0) = 0
    assert np.abs(nat.node("a") - ana).max() < 1e-3
    ref = ng(text, 5e-9, 2e-6)
    assert np.abs(nat.node("a") - ref.node("a")).max() < TOL


@pytest.mark.parametrize("src", ["EXP(0 1 100n 200n 1u 300n)", "SIN(0.5 0.5 2meg 0 0 0)"])
def test_exp_and_sin_sources_into_rc(tmp_path, src):
    text = f"""src rc
V1 in 0 {src}
R1 in a 1k
C1 a 0 100p
.options reltol=1e-6 abstol=1e-13 vntol=1e-9
.tran 5n 2u
.end
"""
    path, _ = deck(tmp_path, text)
    nl = read_spice(path)
    nat = transient(nl, method="bdf")
    ref = ng(text, 5e-9, 2e-6)
    assert np.abs(nat.node("a") - ref.node("a")).max() < TOL
    assert np.abs(nat.node("a")).max() > 0.1           # the source drives the RC


def test_ideal_diode_clamp_through_the_stiff_integrator_against_ngspice(tmp_path):
    text = """clamp
V1 in 0 PULSE(-1 1 100n 20n 20n 400n 1u)
R1 in a 1k
C1 a 0 10p
D1 a k dn
V2 k 0 DC 0.3
.model dn D(IS=1e-14 N=1e-3)
.options reltol=1e-6 abstol=1e-13 vntol=1e-9
.tran 2n 2u
.end
"""
    path, _ = deck(tmp_path, text)
    nl = read_spice(path)
    nat = transient(nl, method="bdf")
    assert nat.counters["events"] >= 2                    # the diode turns on and off each period
    assert nat.node("a").max() == pytest.approx(0.3, abs=1e-6)
    ref = ng(text, 2e-9, 2e-6)
    assert np.abs(nat.node("a") - ref.node("a")).max() < TOL


@pytest.mark.parametrize("model,what", [("D(IS=1e-14 CJO=2p M=0.95)", "M"), ("D(IS=1e-14 TT=-5n)", "TT"),
                                        ("D(IS=1e-14 BV=-50 IBV=1e-10)", "BV"), ("D(IS=1e-14 LEVEL=3)", "LEVEL"),
                                        ("D(IS=1e-14 FC=0.99)", "FC")])
def test_unmodelled_diode_parameters_are_refused_naming_the_card(tmp_path, model, what):
    # CJO/VJ/M/FC/TT/BV/IBV are modelled (tests/sim/test_crossval_devices.py); what SPICE itself would not accept
    # (M, FC beyond ngspice's limits, negative TT/BV) or another diode level is refused naming the element
    from circuitqp.errors import NetlistError
    path, _ = deck(tmp_path, f"t\nV1 a 0 DC 1\nR1 a b 1k\nDX1 b 0 dm\n.model dm {model}\n.tran 1n 10n\n.end\n")
    with pytest.raises(NetlistError, match=f"DX1.*{what}"):
        transient(read_spice(path))


DECKS = {
    "shockley_rs_rectifier": """rect
V1 in 0 SIN(0 2 1meg 0 0 0)
D1 in a dr
.model dr D(IS=1e-14 N=1.0 RS=10)
R1 a 0 1k
C1 a 0 1n
.options reltol=1e-6 abstol=1e-13 vntol=1e-9
.tran 5n 3u
.end
""",
    "pwl_current_into_rc": """ipwl
I1 0 a PWL(0 0 100n 1m 1u 1m 1.2u -0.5m)
R1 a 0 1k
C1 a 0 100p
.options reltol=1e-6 abstol=1e-13 vntol=1e-9
.tran 5n 2u
.end
""",
    "vcvs_amplifier_rc": """vcvs
V1 in 0 PULSE(0 0.1 50n 10n 10n 500n 1u)
R1 in a 1k
C1 a 0 50p
E1 out 0 a 0 10
R2 out b 1k
C2 b 0 20p
.options reltol=1e-6 abstol=1e-13 vntol=1e-9
.tran 2n 1.5u
.end
""",
    "vccs_with_negative_conductance": """vccs
V1 in 0 PULSE(0 1 20n 5n 5n 300n 600n)
R1 in a 2k
G1 0 b a 0 0.25m
R2 b 0 -4k
R3 b 0 2k
C1 b 0 30p
.options reltol=1e-6 abstol=1e-13 vntol=1e-9
.tran 2n 1.2u
.end
""",
}


@pytest.mark.parametrize("name", sorted(DECKS))
def test_more_decks_against_ngspice(tmp_path, name):
    text = DECKS[name]
    path, _ = deck(tmp_path, text)
    nl = read_spice(path)
    nat = transient(nl)
    tr = nl.analyses[-1]
    ref = ng(text, tr["step"], tr["stop"])
    err = max(float(np.abs(nat.nodes[k] - ref.nodes[k]).max()) for k in nat.nodes)
    assert nat.completed and err < TOL, f"{name}: {err:.3g} V"
    assert max(float(np.abs(v).max()) for v in nat.nodes.values()) > 0.05


def test_mav_array_under_a_pwm_aggressor_in_the_time_domain(mav_design):
    """The REFERENCE MAV array after a DAC update with a 100 kHz, 3.3 V PWM aggressor coupled through 1 pF into
    every variable net: the stiff integrator and the exact engine give the same readout waveform."""
    from circuitqp.realize import REFERENCE, Aggressor, Parasitics, add_parasitics, input_step, net_class, realize
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    nl = realize(mav_design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_margin=REFERENCE["nic_margin"],
                 nic_min_headroom=REFERENCE["nic_min_headroom"], parasitics=par)
    vals = {c.name: c.value for c in nl.by_role("rowsrc")}
    for k, v in vals.items():
        nl[k].value = 0.99 * v
    nl = input_step(nl, vals, t_rise=1e-8)
    victims = [n for n in nl.nodes() if n != "0" and net_class(nl, n) == "variable"]
    nl = add_parasitics(nl, Parasitics(aggressors=[Aggressor(victims, 3.3, 100e3, 1e-12)]))
    bdf = transient(nl, 1e-7, 3e-5, method="bdf")
    ex = transient(nl, 1e-7, 3e-5, method="exact")
    assert bdf.completed and ex.completed and bdf.counters["events"] >= 1
    yb, ye = bdf.readout(nl.readout), ex.readout(nl.readout)
    ripple = float(np.ptp(ye[:, ye.shape[1] // 2:], axis=1).max())
    assert ripple > 1e-4                                   # the aggressor is visible in the readout
    assert np.abs(yb - ye).max() < 0.05 * ripple


# ------------------------------------------------------------------------------------------ scale machinery
def _ladder(seed, n=8):
    rng = np.random.default_rng(seed)
    comps = [K("V", "V1", ("n0", "0"), 1.0, wave=("PWL", [(0.0, 0.0), (float(rng.uniform(1e-8, 1e-7)), 1.0)]))]
    for i in range(n):
        comps.append(K("R", f"R{i}", (f"n{i}", f"n{i + 1}"), float(rng.uniform(100, 1e4))))
        comps.append(K("C", f"C{i}", (f"n{i + 1}", "0"), float(rng.uniform(1e-12, 1e-9))))
        comps.append(K("D", f"D{i}", (f"n{i + 1}", "0"), model="DI"))
        comps.append(K("D", f"DA{i}", (f"n{i + 1}", f"n{i}"), model="DI"))
        comps.append(K("R", f"RG{i}", (f"n{i + 1}", "0"), float(rng.uniform(1e3, 1e5))))
        comps.append(K("V", f"VB{i}", (f"b{i}", "0"), float(rng.uniform(-1, 1))))
        comps.append(K("R", f"RB{i}", (f"b{i}", f"n{i + 1}"), float(rng.uniform(1e3, 1e4))))
    return rng, Netlist(title="ladder", components=comps, models={"DI": ("D", {"N": 1e-6})})


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.lists(st.integers(0, 15), min_size=1, max_size=12))
def test_vectorized_state_bookkeeping_equals_the_devices(seed, flips):
    """Law: after any sequence of switches, the integrator's vectorized bookkeeping (state vector, switching-
    function matrix on a fixed pattern, current/voltage flags) equals what the devices themselves give."""
    from circuitqp.sim.events import _event_rows
    from circuitqp.sim.integrator import _PLState
    _, nl = _ladder(seed)
    ckt = Circuit(nl, diode="ideal")
    pls = _PLState(ckt)
    for k in flips:
        pls.flip([k % len(ckt.pl)])
        assert tuple(pls.st.tolist()) == ckt.states()
        ref = _event_rows(ckt)
        assert abs(pls.ev - ref).max() == 0.0
        x = np.random.default_rng(k).standard_normal(ckt.N)
        assert np.array_equal(pls.ev @ x, ref @ x)
        cur = np.array([any(not ckt.is_node[i] for i in d.event()[0]) for d in ckt.pl])
        assert np.array_equal(pls.cur(), cur)
        G_ref = Circuit(nl, diode="ideal")
        G_ref.set_states(ckt.states())
        assert abs(ckt.G - G_ref.G).max() == 0.0          # the switched devices were restamped
    key = pls.key()
    pls.flip(np.arange(len(ckt.pl)))
    pls.set(key)
    assert pls.key() == key and tuple(pls.st.tolist()) == ckt.states()


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.floats(0.5, 2.0), st.integers(0, 4))
def test_krylov_solve_on_a_nearby_factorization_equals_a_direct_solve(seed, ratio, flips):
    """Law: for a coefficient within a factor 2 of a cached one (and a few switched diodes), the preconditioned
    GMRES solve equals the direct sparse solve of G + alpha C."""
    import scipy.sparse.linalg as spla
    rng, nl = _ladder(seed)
    ckt = Circuit(nl, diode="ideal")
    fc = FactorCache(ckt, krylov_min=0)
    alpha0 = float(rng.uniform(1e7, 1e10))
    b = rng.standard_normal(ckt.N)
    fc.solve(alpha0, b)
    if flips:
        states = np.array(ckt.states())
        states[rng.choice(len(ckt.pl), size=flips, replace=False)] ^= 1
        ckt.set_states(states)
    alpha = alpha0 * ratio
    try:
        ref = spla.spsolve((ckt.G + alpha * ckt.C).tocsc(), b)
    except RuntimeError:
        return                       # a singular switched state set: nothing to compare
    if not np.all(np.isfinite(ref)):
        return
    x = fc.solve(alpha, b)
    assert np.allclose(x, ref, rtol=1e-8, atol=1e-9 * np.abs(ref).max())
    if ratio != 1.0:
        assert fc.counters["krylov_solves"] + fc.counters["factorizations"] >= 2


def test_source_vector_equals_the_circuit_sources():
    """Law: the integrator's folded source vector (DC part once, varying waves per call, constant after the last
    PWL corner) equals Circuit.u(t) at every time."""
    from circuitqp.sim.integrator import _source_vector
    _, nl = _ladder(3)
    nl.components.append(K("V", "VP", ("p", "0"), 0.0, wave=("PULSE", 0.0, 1.0, 1e-8, 1e-9, 1e-9, 5e-8, 1e-7)))
    nl.components.append(K("R", "RP", ("p", "n2"), 1e3))
    ckt = Circuit(nl, diode="ideal")
    u = _source_vector(ckt)
    for t in np.concatenate([[0.0], np.geomspace(1e-10, 1e-5, 60)]):
        assert np.allclose(u(t), ckt.u(t), rtol=0, atol=1e-15)


def test_transient_records_only_the_requested_nodes():
    """``transient(nodes=...)``: only those nets are stored, with the same samples as a full run; an unknown net is
    an InputError naming it."""
    _, nl = _ladder(5)
    full = transient(nl, 1e-8, 1e-6, method="bdf", diode="ideal")
    part = transient(nl, 1e-8, 1e-6, method="bdf", diode="ideal", nodes=["n3", "n7"])
    assert list(part.nodes) == ["n3", "n7"]
    for n in part.nodes:
        assert np.array_equal(part.nodes[n], full.nodes[n])
    with pytest.raises(InputError, match="nope"):
        transient(nl, 1e-8, 1e-6, nodes=["nope"])


def test_large_array_operating_point_from_the_sparse_dc_hint():
    """More than BLOCK_PIVOT_MIN diodes (the 100-variable op-amp array, 1,640 ideal diodes): the operating point
    takes its diode states from the sparse active-set DC and is consistent (every switching function >= -tol)
    and solves the MNA of its state set."""
    from circuitqp import testing
    from circuitqp.realize import REFERENCE, Parasitics, realize
    from circuitqp.sim.events import _event_rows, _event_tols, _scales
    from circuitqp.sim.op import BLOCK_PIVOT_MIN
    from circuitqp.synth import synthesize
    design = synthesize(testing.mpc_qp(6, 4, 10))
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    nl = realize(design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_margin=REFERENCE["nic_margin"],
                 nic_min_headroom=REFERENCE["nic_min_headroom"], parasitics=par)
    ckt = Circuit(nl)
    assert len(ckt.pl) > BLOCK_PIVOT_MIN
    x = operating_point(ckt, 0.0)
    g = _event_rows(ckt) @ x
    assert np.all(g >= -_event_tols(ckt, *_scales(ckt, x)))
    assert np.allclose((ckt.G @ x), ckt.u(0.0), atol=1e-9 * np.abs(ckt.u(0.0)).max())
