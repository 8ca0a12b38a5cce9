"""The fixed board: restamped values equal a fresh realization, a step from the previous state equals one
continuous transient across the DAC updates, the firmware map solves the QP, parallel flights equal sequential."""
import numpy as np
import pytest

from circuitqp.board.design import mav_like_qp
from circuitqp.board.model import Board, BoardConfig, BoardError, dac_names
from circuitqp.control.fastqp import solve_diag_qp
from circuitqp.sim.mna import Circuit


def _qp(rng, K=4, active=False):
    """A MAV-shaped QP: K CBF rows on mu_qp, the CLF row (delta coefficient -1), the 7 box rows."""
    return mav_like_qp(rng, BoardConfig().h_design, K, push=-8.0 if active else None)


@pytest.fixture(scope="module")
def board():
    return Board(BoardConfig(), seed=7)


def test_restamp_matches_a_fresh_realization(board):
    rng = np.random.default_rng(1)
    p1 = board.program(*_qp(rng))
    p2 = board.program(*_qp(rng, active=True))
    board.apply(p1)
    board.apply(p2)                                   # restamped on the persistent circuit
    fresh = Circuit(board.netlist_for(p2))
    assert fresh.names == board.ckt.names
    changed = int(np.count_nonzero(p1.codes != p2.codes))
    assert changed > 0
    for a, b in ((board.ckt.G, fresh.G), (board.ckt.C, fresh.C)):
        A, B = a.toarray(), b.toarray()
        scale = np.abs(B).max()
        assert np.abs(A - B).max() <= 1e-12 * scale
    w_board = np.array([w.value(1.0) for w in board.ckt.waves])
    w_fresh = np.array([w.value(1.0) for w in fresh.waves])
    assert np.abs(w_board - w_fresh).max() <= 1e-12


def test_firmware_map_solves_the_qp_within_the_quantization(board):
    rng = np.random.default_rng(2)
    h, A, b = _qp(rng, active=True)
    prog = board.program(h, A, b)
    x = board.reset(prog)                             # DC operating point of the programmed board
    got = board.fw.cfg.k ** -1 * 0.5 * (board.readout_nodes(x)[:4] - board.readout_nodes(x)[4:])
    z, st, lam = solve_diag_qp(h, np.zeros(4), A, b, np.full(4, -np.inf), np.full(4, np.inf))
    assert st == 0 and lam[0] > 0                      # the pushed row is active
    rng_ = np.asarray(board.cfg.ranges)
    # 8-bit rheostats, 12-bit DAC and 1 % resistors: mu_qp within 3 % of its range
    assert np.all(np.abs(got[:3] - z[:3]) <= 0.03 * rng_)
    assert np.abs(got[:3] - z[:3]).max() > 0          # the board is not the exact solver


def test_bad_input_is_named():
    from circuitqp.board.model import Firmware
    with pytest.raises(BoardError, match="expected h"):
        Firmware(BoardConfig()).program(np.ones(4), np.zeros((3, 4)), np.zeros(3))
    with pytest.raises(BoardError, match="ranges"):
        BoardConfig(ranges=(1.0, -1.0, 1.0))


def _shift(h, A, b, d):
    b = b.copy()
    b[0] += 20 * d                                      # the active CBF row's offset moved
    b[-7:-1] += d                                       # mu_d moved: only the DAC codes change
    return h, A, b


@pytest.mark.parametrize("fast", [False, True])
def test_step_from_previous_state_equals_a_continuous_transient(fast):
    from circuitqp.sim.transient import transient
    bd = Board(BoardConfig(), seed=11, fast=fast)
    rng = np.random.default_rng(3)
    h, A, b = _qp(rng, active=True)
    pa = bd.program(h, A, b)
    pb = bd.program(*_shift(h, A, b, 0.6))
    pc = bd.program(*_shift(h, A, b, -0.4))
    assert pa.key == pb.key == pc.key and np.any(pa.dac != pb.dac) and np.any(pb.dac != pc.dac)
    T = 100e-6
    bd.reset(pa)
    r1 = bd.step(pb, T, settle_stop=False)
    v1 = bd.readout_nodes(bd.x).copy()
    r2 = bd.step(pc, T, settle_stop=False)
    v2 = bd.readout_nodes(bd.x).copy()
    assert r1["stable"] and r2["stable"]
    # one continuous transient of the same board: VIN steps a -> b at 0 and b -> c at T (1 ns ramps)
    nl = bd.netlist_for(pa)
    for i, n in enumerate(dac_names(bd.cfg)):
        va, vb, vc = (float(bd.fw.dac_volts(p.dac[i])) for p in (pa, pb, pc))
        nl[n].value = va
        nl[n].wave = ("PWL", [(0.0, va), (1e-9, vb), (T, vb), (T + 1e-9, vc)])
    res = transient(nl, T / 200, 2 * T, stability=False)
    ref = np.array([[res.node(n)[k] for n in nl.readout.nodes] for k in (200, 400)])
    lsb = bd.cfg.adc.lsb
    tol = 1e-6 if not fast else lsb           # the closed form takes the 1 ns ramp as an ideal step
    assert np.abs(v1 - ref[0]).max() <= tol
    assert np.abs(v2 - ref[1]).max() <= tol
    assert np.abs(ref[1] - ref[0]).max() > 4 * lsb     # the second update moved the nets


def test_parallel_flights_are_bit_identical_to_sequential():
    from circuitqp.control.fleet import board_seeds, fly_boards
    seq = fly_boards(2, seed=5, duration=0.004, scheduler=None)
    par = fly_boards(2, seed=5, duration=0.004, scheduler="threads")
    assert [f["board_seed"] for f in seq] == board_seeds(2, 5)
    assert seq[0]["board_seed"] != seq[1]["board_seed"]
    for a, b in zip(seq, par):
        assert a["board_seed"] == b["board_seed"]
        np.testing.assert_array_equal(a["mu_qp"], b["mu_qp"])
        np.testing.assert_array_equal(a["settling_s"], b["settling_s"])


def test_table_i_from_board_counts_settling_once():
    from circuitqp.control.board_timing import hybrid_budget, interface_times, table_i_board
    from circuitqp.control.timing import STANDARD_RATES_HZ, table_i_from_board
    rng = np.random.default_rng(4)
    ts = rng.uniform(5e-6, 80e-6, 200)
    b = hybrid_budget(ts)
    assert b["settle"] == np.quantile(ts, 0.95, method="higher")
    assert b["total"] == pytest.approx(sum(v for k, v in b.items() if k != "total"), rel=1e-15)
    it = interface_times()
    assert b["total"] - b["settle"] == pytest.approx(it.step_s(), rel=1e-12)
    row = table_i_from_board(ts)
    assert row == table_i_board(ts)
    fits = [r for r in STANDARD_RATES_HZ if 1.0 / r >= b["total"]]
    assert row["loop_hz"] == max(fits)
    # a board that does not settle in 10 % of the steps has no p95 budget
    bad = list(ts[:180]) + [None] * 20
    assert table_i_board(bad)["time_ms"] is None and table_i_board(bad)["loop_hz"] is None


def test_closed_form_event_path_equals_the_event_driven_engine():
    """A step that switches row diodes (a CBF row becomes active, then inactive): the closed form's event path
    (modal solution per diode set, crossings proven/located on a bounded grid) equals the general event-driven
    engine from the same state to one ADC LSB (it takes the 1 ns DAC ramp as an ideal step)."""
    rng = np.random.default_rng(5)
    h, A, b = _qp(rng, active=False)
    b_act = b.copy()
    b_act[0] = -8.0
    T = 100e-6
    out = {}
    for fast in (False, True):
        bd = Board(BoardConfig(), seed=13, fast=fast)
        bd.reset(bd.program(h, A, b))
        v = []
        for bb in (b_act, b):
            r = bd.step(bd.program(h, A, bb), T, settle_stop=False)
            assert r["stable"]
            v.append(bd.readout_nodes(bd.x).copy())
        out[fast] = (np.array(v), dict(bd.counters))
    lsb = BoardConfig().adc.lsb
    assert out[True][1].get("piecewise", 0) >= 1 and out[True][1].get("piecewise_events", 0) >= 1
    assert np.abs(out[True][0] - out[False][0]).max() <= lsb
    assert np.abs(out[True][0][0] - out[True][0][1]).max() > 2 * lsb      # the active row moved the nets
