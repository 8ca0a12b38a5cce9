"""Standard-deck devices (issue 11 items 5 and 6): SPICE's junction diode (CJO, VJ, M, FC, TT, RS, BV, IBV) and
mutual inductance K, native engine vs real ngspice (the killable worker) on the very deck text, plus analytic
solutions and conservation laws.

ngspice runs each deck as it is, its internal step capped by the deck's ``.tran`` TMAX (and ``method=gear`` /
``reltol`` where the deck says so) so that it is at the accuracy compared; the native integrator uses its own
defaults (reltol 1e-5, vntol 1 uV, steps capped at the output step).

Stated tolerance: every deck within 1 mV on the common output grid. The reverse-recovery deck meets it on a
0.1 ns grid; on a 0.5 ns grid the native run differs from its own 10 ps-step solution by 1.97 mV at the recovery
snap (slope 0.26 V/ns there: the snap moves by 7.6 ps, the stored charge integrated with a per-step error of a
few uV on the flat forward voltage), and ngspice with TMAX 10 ps agrees with that fine solution within 0.25 mV
(docs/transient.md, "Junction charge, breakdown and mutual inductance").
"""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.sim.mna import Circuit
from circuitqp.sim.ngspice_proc import run_op_isolated, run_transient_isolated
from circuitqp.sim.op import operating_point
from circuitqp.sim.transient import transient

TOL = 1e-3   # V, native vs ngspice on the common grid

DECKS = {
    # name: (deck, node, native method(s) to compare)
    "rectifier_cjo_tt": ("""half-wave rectifier, 1N4148-like junction with charge storage
V1 in 0 SIN(0 5 100k)
D1 in out d4148
R1 out 0 1k
C1 out 0 10n
.model d4148 D(IS=2.52n N=1.752 RS=0.568 CJO=4p VJ=0.6 M=0.4 FC=0.5 TT=20n BV=100 IBV=100u)
.options reltol=1e-6
.tran 10n 20u 0 1n
.end
""", "out", ("auto",)),
    "reverse_recovery_tt": ("""reverse recovery of a TT diode
V1 in 0 PULSE(1 -1 300n 1n 1n 1u 3u)
R1 in a 100
D1 a 0 dtt
.model dtt D(IS=1e-14 N=1 TT=100n CJO=2p VJ=0.7 M=0.5)
.options reltol=1e-6 method=gear
.tran 0.1n 360n 0 10p
.end
""", "a", ("auto",)),
    "zener_clamp_bv_ibv": ("""zener clamp
V1 in 0 SIN(0 10 10k)
R1 in a 1k
D1 0 a dz
.model dz D(IS=1e-14 N=1 BV=5.1 IBV=1m)
.tran 100n 100u 0 10n
.end
""", "a", ("auto",)),
    "series_rs_diode": ("""diode with series resistance
V1 in 0 PULSE(0 2 0 1u 1u 5u 12u)
D1 in a drs
R1 a 0 100
.model drs D(IS=1e-12 N=1.2 RS=20)
.tran 10n 12u 0 1n
.end
""", "a", ("auto",)),
    "varactor_fc_linearisation": ("""depletion capacitance swept through FC*VJ by a SIN
V1 in 0 SIN(0.2 0.6 1meg)
R1 in a 1k
D1 a 0 dvar
.model dvar D(IS=1e-16 N=1 CJO=100p VJ=0.5 M=0.45 FC=0.3)
.options reltol=1e-6
.tran 2n 3u 0 0.2n
.end
""", "a", ("auto",)),
    "transformer_k09_pulse": ("""coupled LC transformer k=0.9
V1 in 0 PULSE(0 1 0 1n 1n 1u 2u)
R1 in p 10
L1 p 0 10u
L2 s 0 40u
K1 L1 L2 0.9
C2 s 0 1n
R2 s 0 200
.tran 1n 5u 0 0.1n
.end
""", "s", ("auto", "bdf")),
    "transformer_k1_reversed_dot": ("""k=1 coupling, secondary dot reversed
V1 in 0 PULSE(0 1 0 10n 10n 1u 2u)
R1 in p 50
L1 p 0 100u
L2 0 s 25u
K1 L1 L2 1
R2 s 0 100
.tran 2n 4u 0 0.2n
.end
""", "s", ("auto", "bdf")),
}


def _tran(nl):
    tr = [a for a in nl.analyses if a["type"] == "tran"][-1]
    return tr["step"], tr["stop"]


@pytest.mark.parametrize("name", sorted(DECKS))
def test_native_matches_ngspice_on_the_same_deck(name):
    text, node, methods = DECKS[name]
    nl = read_spice(text)
    step, stop = _tran(nl)
    ref = run_transient_isolated(text, step, stop, timeout=120)
    for method in methods:
        nat = transient(nl, method=method)
        assert np.allclose(nat.time, ref.time)
        err = float(np.abs(nat.node(node) - ref.node(node)).max())
        assert err < TOL, f"{name} ({nat.engine}): V({node}) differs by {err * 1e3:.3f} mV"
        assert nat.completed and nat.stable
    # the swing is real (the comparison is not of two flat lines)
    assert np.ptp(ref.node(node)) > 0.1


def test_auto_routes_junction_charge_to_the_integrator_and_the_exact_engine_refuses_it():
    nl = read_spice(DECKS["reverse_recovery_tt"][0])
    assert transient(nl, 1e-9, 50e-9).engine == "native-bdf"
    with pytest.raises(InputError, match="D1"):
        transient(nl, 1e-9, 50e-9, method="exact")
    # a near-ideal model (N <= 0.05) is an ideal switch only while it stores no charge and does not break down
    near = read_spice("n\nV1 a 0 DC 1\nR1 a b 1k\nD1 b 0 dn\n.model dn D(IS=1e-14 N=0.01 CJO=1p)\n.tran 1n 10n\n.end\n")
    assert [type(d).__name__ for d in Circuit(near).devices if d.name == "D1"] == ["ShockleyDiode"]
    zen = read_spice(DECKS["zener_clamp_bv_ibv"][0])
    with pytest.raises(InputError, match="D1.*BV"):
        Circuit(zen, diode="ideal")


def test_k_is_linear_so_the_exact_engine_integrates_it_and_agrees_with_the_integrator():
    nl = read_spice(DECKS["transformer_k09_pulse"][0])
    ex, bdf = transient(nl, method="auto"), transient(nl, method="bdf")
    assert ex.engine == "native-exact" and bdf.engine == "native-bdf"
    assert np.abs(ex.node("s") - bdf.node("s")).max() < 2e-4


def test_unity_coupling_is_an_ideal_transformer():
    # k = 1: v2 = (M / L1) v1 exactly, M = sqrt(L1 L2); L2 is connected 0 -> s (dot at ground), so
    # V(s) = -sqrt(L2 / L1) V(p) = -V(p) / 2 at every instant
    nl = read_spice(DECKS["transformer_k1_reversed_dot"][0])
    for method in ("auto", "bdf"):
        r = transient(nl, method=method)
        ratio = math.sqrt(25e-6 / 100e-6)
        assert np.abs(r.node("s") + ratio * r.node("p")).max() < 1e-9 * max(1.0, np.abs(r.node("p")).max())
        assert np.abs(r.node("p")).max() > 0.3


def test_small_signal_depletion_capacitance_gives_the_rc_time_constant():
    """A 1 mV step at a 5 V reverse bias through 10 kOhm charges C_j(V_R) = CJO / (1 + V_R/VJ)^M: the RC ramp
    response with tau = R C_j (35 ns, against 100 ns for CJO), within the gmin offset (5e-8 V) and the 1e-4
    relative change of C_j over the step."""
    VR, DV, R, CJO, VJ, M, T0, TR = 5.0, 1e-3, 10e3, 10e-12, 0.7, 0.5, 10e-9, 0.1e-9
    deck = f"""depletion capacitance, small signal at a reverse bias
V1 in 0 PULSE({-VR} {-VR - DV} {T0} {TR} {TR} 1 2)
R1 in a {R}
D1 a 0 dvar
.model dvar D(IS=1e-16 CJO={CJO} VJ={VJ} M={M})
.tran 0.5n 300n
.end
"""
    r = transient(read_spice(deck))
    tau = R * CJO / (1 + VR / VJ) ** M
    t = r.time - T0
    ramp = np.where(t <= 0, 0.0, np.where(t <= TR, (t - tau * (1 - np.exp(-t / tau))) / TR,
                                           1 - (tau / TR) * (np.exp(TR / tau) - 1) * np.exp(-t / tau)))
    err = np.abs(r.node("a") - (-VR - DV * ramp)).max()
    assert err < 2e-4 * DV
    # with the zero-bias capacitance the response would be off by a third of the step
    tau0 = R * CJO
    wrong = np.where(t <= TR, 0.0, 1 - (tau0 / TR) * (np.exp(TR / tau0) - 1) * np.exp(-t / tau0))
    assert np.abs(r.node("a") - (-VR - DV * wrong)).max() > 0.2 * DV


@settings(max_examples=5, deadline=None)
@given(amp=st.floats(-8.0, 0.8), m=st.floats(0.2, 0.9), fc=st.floats(0.0, 0.95), tt=st.sampled_from([0.0, 2e-9]))
def test_junction_charge_is_conserved_on_a_floating_node(amp, m, fc, tt):
    """Node m hangs between a 2 pF capacitor and a junction that barely conducts (IS = 1e-20 A): the charge
    q_D(v_m) + C1 (v_m - v_in) is conserved, so after the source returns to 0 V, v_m returns to 0 V whatever the
    nonlinear path (depletion law, FC linearisation, diffusion charge) - up to the gmin leakage (1e-12 S)."""
    deck = f"""charge conservation
V1 in 0 PULSE(0 {amp!r} 10n 20n 30n 40n 1)
C1 in m 2p
D1 m 0 dv
.model dv D(IS=1e-20 CJO=5p VJ=0.7 M={m!r} FC={fc!r} TT={tt!r})
.tran 1n 200n
.end
"""
    r = transient(read_spice(deck))
    v = r.node("m")
    swing = float(np.abs(v).max())
    leak = 1e-12 * swing * 100e-9 / 2e-12             # gmin current x pulse duration / C1 (V), bound
    assert abs(v[-1]) <= 1e-6 * swing + 2 * leak + 1e-9
    if abs(amp) > 0.05:
        assert swing > 0.01 * abs(amp)               # the junction really moved


def test_a_linear_junction_charge_is_exactly_a_capacitor():
    """M = 0 makes the depletion charge CJO v on both sides of FC VJ: the companion model of q must then be the
    integrator's linear capacitor stamp (same BDF2/BE coefficients), so the waveform equals the diode without CJO
    in parallel with a CJO capacitor."""
    a = """linear charge
V1 in 0 SIN(0 3 1meg)
R1 in a 1k
D1 a 0 dm
.model dm D(IS=1e-14 N=1 CJO=20p M=0)
.tran 2n 3u
.end
"""
    b = a.replace(" CJO=20p M=0", "").replace("D1 a 0 dm", "D1 a 0 dm\nC1 a 0 20p")
    ra, rb = transient(read_spice(a)), transient(read_spice(b))
    assert np.ptp(ra.node("a")) > 3.0                     # forward conduction and a 3 V reverse swing
    assert np.abs(ra.node("a") - rb.node("a")).max() < 1e-9


def test_operating_points_with_charge_and_coupling_match_ngspice():
    """Charges are open and K is irrelevant at DC: the native operating point equals ngspice's .op (ngspice at
    tight tolerances: with its default reltol 1e-3 its own .op moves by 1e-4 V here)."""
    text = """dc with a zener, stored charge and coupled inductors
V1 in 0 DC 12
R1 in a 1k
D1 0 a dz
D2 a b dq
R2 b 0 20k
L1 b c 1m
L2 d 0 1m
K1 L1 L2 0.7
R3 c 0 50k
R4 d 0 1k
.model dz D(IS=1e-14 BV=5.1 IBV=1m)
.model dq D(IS=1e-12 N=1.5 RS=5 CJO=3p TT=10n)
.options reltol=1e-9 abstol=1e-15 vntol=1e-12
.op
.end
"""
    nl = read_spice(text)
    ckt = Circuit(nl)
    x = operating_point(ckt, 0.0)
    ng = run_op_isolated(text, timeout=60)
    for node in ("a", "b", "c", "d"):
        assert abs(x[ckt.index[node]] - ng[node]) < 1e-6, node
    assert 5.0 < x[ckt.index["a"]] < 5.3                # clamped near BV


@pytest.mark.parametrize("name", ["zener_clamp_bv_ibv", "transformer_k09_pulse"])
def test_cli_native_engine_runs_the_deck(tmp_path, capsys, name):
    from circuitqp.cli import main
    p = tmp_path / f"{name}.cir"
    p.write_text(DECKS[name][0])
    code = main(["transient", str(p), "--engine", "native", "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    d = json.loads(out.out)
    assert d["engine"].startswith("native") and np.ptp(d["nodes"][DECKS[name][1]]) > 0.1


@pytest.mark.parametrize("card,line,needle", [
    ("K1 L1 L2 1.5", 5, "K1: coupling coefficient 1.5"),
    ("K1 L1 L9 0.5", 5, "K1: no inductor named L9"),
    ("K1 L1 R1 0.5", 5, "K1 couples inductors"),
    ("D1 b 0 dm\n.model dm D(IS=1e-14 CJO=2p M=0.95)", 5, "D1: diode model dm: M = 0.95"),
    ("D1 b 0 dm\n.model dm D(IS=1e-14 LEVEL=3)", 5, "LEVEL"),
])
def test_cli_refusals_exit_2_naming_the_card_and_line(tmp_path, capsys, card, line, needle):
    from circuitqp.cli import main
    p = tmp_path / "bad.cir"
    p.write_text(f"bad\nV1 a 0 DC 1\nR1 a b 1k\nL1 b 0 1u\n{card}\n.tran 1n 10n\n.end\n")
    code = main(["transient", str(p), "--engine", "native"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"bad.cir:{line}" in err and needle in err, err


def test_coupled_inductor_initial_currents_with_uic_match_ngspice():
    text = """k with ic
L1 a 0 10u IC=1m
L2 b 0 10u IC=0.5m
K1 L1 L2 0.8
R1 a 0 10
R2 b 0 20
.tran 1n 3u 0 0.1n uic
.end
"""
    nat = transient(read_spice(text))
    ref = run_transient_isolated(text, 1e-9, 3e-6, timeout=60)
    # the t = 0 sample of a UIC start shows the IC state, not ngspice's first solution (test_engine_v2)
    assert np.abs(nat.node("b")[1:] - ref.node("b")[1:]).max() < TOL
