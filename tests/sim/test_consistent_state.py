"""The exact engine's consistent-state search (``ExactEngine.consistent``, issue 11 "no cycling"): a terminating
search over the complementary bases of the value-then-slope LCP (greedy first try, Murty's least-index principal
pivoting, least-violation fallback). Laws: the returned set satisfies the complementarity conditions within
tolerance or the fallback is counted; it never raises cycling; the circuit's states follow the returned set."""
import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError, SimulationError, SingularCircuitError
from circuitqp.netlist.ir import Component as K
from circuitqp.netlist.ir import Netlist
from simcircuits import chatter_netlist
from circuitqp.sim.events import _event_tols, _scales
from circuitqp.sim.mna import Circuit
from circuitqp.sim.transient import ExactEngine, operating_point, transient


@st.composite
def pl_circuits(draw, negative=True):
    """Random small circuits of resistors (a negative one optional), capacitors, ideal diodes (also parallel and
    anti-series pairs) and PULSE/PWL sources."""
    n = draw(st.integers(2, 5))
    nets = [f"n{i}" for i in range(n)]
    comps = [K("V", "V1", ("n0", "0"), 0.0, wave=("PULSE", -1.0, 1.0, 0.0, 1e-8, 1e-8, 2e-7, 5e-7))]
    comps.append(K("V", "V2", ("s2", "0"), 0.0, wave=("PWL", [(0.0, 0.0), (3e-7, 0.5), (6e-7, -0.5)])))
    comps.append(K("R", "RS2", ("s2", nets[-1]), draw(st.floats(100, 1e4))))
    for i in range(1, n):
        comps.append(K("R", f"R{i}", (nets[i - 1], nets[i]), draw(st.floats(100, 1e4))))
        comps.append(K("R", f"RG{i}", (nets[i], "0"), draw(st.floats(1e3, 1e5))))
        if draw(st.booleans()):
            comps.append(K("C", f"C{i}", (nets[i], "0"), draw(st.floats(1e-12, 1e-10))))
    k = 0
    for _ in range(draw(st.integers(1, 6))):
        a, b = draw(st.sampled_from(nets + ["0"])), draw(st.sampled_from(nets + ["0"]))
        if a != b:
            comps.append(K("D", f"D{k}", (a, b), model="DI"))
            k += 1
    if negative and draw(st.booleans()):
        i = draw(st.integers(1, n - 1))
        comps.append(K("G", "GNEG", (nets[i], "0", nets[i], "0"), -draw(st.floats(1e-5, 5e-4))))
    return Netlist(title="randpl", components=comps, models={"DI": ("D", {"N": 1e-6})})


def _violation(eng, t, x, tstop, tol):
    """The lexicographic violation of the circuit's present state set (in tolerance units), recomputed."""
    m = eng.model(eng.ckt.states())
    return eng._violation(m, x, eng._wvals(t), tol / (1e-3 * tstop), tol)[1]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pl_circuits(), st.integers(0, 2**31 - 1), st.floats(0.0, 8e-7))
def test_consistent_returns_a_complementary_state_or_counts_the_fallback_and_never_cycles(nl, seed, t):
    try:
        ckt = Circuit(nl, diode="ideal")
    except (SingularCircuitError, InputError):
        return      # a floating net or a source loop: not a switching question
    rng = np.random.default_rng(seed)
    x = np.zeros(ckt.N)
    x[ckt.is_node] = rng.uniform(-1.0, 1.0, int(ckt.is_node.sum()))
    ckt.set_states(rng.integers(0, 2, len(ckt.pl)))
    eng = ExactEngine(ckt)
    tstop = 1e-6
    tol = _event_tols(ckt, *_scales(ckt, x))
    try:
        m, xf = eng.consistent(t, x, tstop, tol)
    except SingularCircuitError:
        for key in itertools.product((0, 1), repeat=len(ckt.pl)):    # only when every state set is singular
            with pytest.raises(SingularCircuitError):
                eng.model(key)
        return
    assert m is eng.model(ckt.states())
    assert xf.shape == (ckt.N,) and np.all(np.isfinite(xf))
    viol = _violation(eng, t, x, tstop, tol)
    fell_back = eng.counters.get("lcp_fallback", 0)
    assert fell_back in (0, 1)
    if not fell_back:
        assert np.all(viol <= 1.0)
    else:
        # few devices (<= EXHAUSTIVE_MAX): a fallback means that no state set is complementary
        assert len(ckt.pl) <= eng.EXHAUSTIVE_MAX
        for key in itertools.product((0, 1), repeat=len(ckt.pl)):
            try:
                m = eng.model(key)
            except SingularCircuitError:
                continue
            assert np.any(eng._violation(m, x, eng._wvals(t), tol / (1e-3 * tstop), tol)[1] > 1.0)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pl_circuits(negative=False), st.integers(0, 2**31 - 1))
def test_least_index_pivoting_alone_solves_the_passive_lcp(nl, seed):
    """Resistive circuits with ideal diodes (no capacitor on a diode's nets at DC: C open): the port matrix is a
    symmetric positive definite (hence P) matrix where no state set is singular, so Murty's least-index pivoting
    alone (greedy switched off) ends at a complementary state set, the one the DC operating point finds."""
    nl = Netlist(title=nl.title, components=[c for c in nl.components if c.kind != "C"], models=nl.models)
    try:
        ckt = Circuit(nl, diode="ideal")
        x_op = operating_point(ckt, 0.0)
    except (SingularCircuitError, SimulationError, InputError):
        return
    rng = np.random.default_rng(seed)
    ckt.set_states(rng.integers(0, 2, len(ckt.pl)))
    eng = ExactEngine(ckt)
    eng.GREEDY_MAX = eng.EXHAUSTIVE_MAX = 0
    tol = _event_tols(ckt, *_scales(ckt, x_op))
    try:
        m, xf = eng.consistent(0.0, x_op, 1e-6, tol)
    except SingularCircuitError:
        return
    if eng.counters.get("lcp_fallback", 0):
        # a fallback is allowed only where a singular state set stopped the pivoting (not a P-matrix LCP)
        assert any(e is None for e in _evaluated(eng, ckt, x_op, tol))
        return
    assert eng.counters["lcp_pivoting"] == 1
    assert np.all(_violation(eng, 0.0, x_op, 1e-6, tol) <= 1.0)
    # the DC solution is unique in the node voltages: the pivoting's state set reproduces it
    assert np.allclose(xf[ckt.is_node], x_op[ckt.is_node], atol=1e-6)


def _evaluated(eng, ckt, x, tol):
    """Try every single flip of the present set: None where the set is singular (evidence of a non-P LCP)."""
    out = []
    base = ckt.states()
    for k in range(len(base)):
        s = list(base)
        s[k] = 1 - s[k]
        try:
            eng.model(tuple(s))
            out.append(1)
        except SingularCircuitError:
            out.append(None)
    eng.model(base)
    return out


def test_a_state_without_consistent_set_falls_back_instead_of_cycling():
    """A row diode on a negative-resistance net (the reference board's DR11 at t = 0): at zero current its on
    state has a falling current and its off state a forward-going voltage, so no state set is consistent at the
    slope level. consistent() returns the least-violation set (counted) instead of raising cycling, and
    transient(method="auto") completes."""
    nl = chatter_netlist()
    res = transient(nl, 1e-8, 3e-6, method="auto")
    assert res.completed
    assert np.all(np.isfinite(res.node("a")))
    assert "cycling" not in (res.counters.get("fallback") or "")


def test_the_reference_board_step_agrees_between_the_closed_form_and_the_event_driven_engine():
    """The step that used to end in "cycling among DUN0_WL, DR11" (tests/board/test_board_config.py): the event
    driven engine alone (fast=False) and the board's closed-form event path agree on the sampled readout."""
    from circuitqp.board.design import mav_like_qp
    from circuitqp.board.model import Board, BoardConfig
    rng = np.random.default_rng(5)
    h, A, b = mav_like_qp(rng, BoardConfig().h_design, 4, push=None)
    b_act = b.copy()
    b_act[0] = -8.0
    got = {}
    for fast in (False, True):
        bd = Board(BoardConfig.reference(), seed=13, fast=fast)
        bd.reset(bd.program(h, A, b))
        got[fast] = []
        for bb in (b_act, b):
            r = bd.step(bd.program(h, A, bb), 100e-6, settle_stop=False)
            assert r["stable"], r.get("message")
            got[fast].append(r["x_exact"])
    for a, c in zip(got[False], got[True]):
        assert np.allclose(a, c, rtol=0.0, atol=1e-6)      # problem units (the readout spans ~1)
