"""Extra refinement rounds per control step (circuitqp.control.rounds): round 0 is the backend, extra rounds solve
the scaled residual problem on the same array, the budget pays for every round, bad K is refused."""
import ast
import copy
import functools
import inspect

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.control import board_timing, timing
from circuitqp.control.backends import AnalogModelBackend, BoardCircuitBackend, ExactBackend
from circuitqp.control.crazyflie import accel_bounds
from circuitqp.control.flight import fly
from circuitqp.control.qp_builder import default_filter_config, example_obstacles, filter_data
from circuitqp.control.rounds import RefinedBackend, check_rounds, inner_error_pct, with_rounds
from circuitqp.control.scenario import fig5_scenario, simulate
from circuitqp.control.timing import TimingModel
from circuitqp.errors import InputError

BND = accel_bounds()
RANGES = BND.mu_max - BND.mu_min


class _Recorder:
    """Exact backend that keeps a copy of every QP it is given (the Fig. 5 filter's real numbers)."""

    name = "exact"
    latency_s = 0.0

    def __init__(self):
        self.be, self.data = ExactBackend(), []

    def solve(self, qp):
        self.data.append(copy.deepcopy(qp))
        return self.be.solve(qp)


@functools.lru_cache(maxsize=1)
def _qps():
    """Feasible QPs of the Fig. 5 filter along the ascent (t = 1.0 .. 3.5 s, every 10th step at 200 Hz), plus the
    example QP of eq. (6) (a CBF row active)."""
    rec = _Recorder()
    simulate(fig5_scenario(duration=3.5), 200.0, rec, 0.6e-3)
    cfg = default_filter_config()
    ex = filter_data(cfg, np.array([0.02, 0, 0.6]), np.array([0, 0, 0.6]), np.array([0, 0, 0.65]),
                     np.array([0, 0, 0.5]), np.zeros(3), example_obstacles())
    qps = [q for q in rec.data[200::10] + [ex] if ExactBackend().solve(q).info["status"] == "optimal"]
    assert len(qps) >= 10
    return tuple(qps)


@pytest.fixture(scope="module")
def fig5_qps():
    return list(_qps())


def _active_qps(qps):
    """The QPs whose exact answer has mu_qp != 0 (the filter intervenes: some row or bound is active)."""
    ex = ExactBackend()
    out = [q for q in qps if np.abs(ex.solve(q).x[:3]).max() > 1e-3]
    assert len(out) >= 3
    return out


# ------------------------------------------------------------------------------------------------ K = 0
def test_zero_rounds_is_the_inner_backend(fig5_qps):
    be = AnalogModelBackend(RANGES, sigma_pct=1.0, bias_pct=0.5, seed=3)
    assert with_rounds(be, 0) is be
    a = AnalogModelBackend(RANGES, sigma_pct=1.0, bias_pct=0.5, seed=3)
    b = RefinedBackend(AnalogModelBackend(RANGES, sigma_pct=1.0, bias_pct=0.5, seed=3), rounds=0)
    for q in fig5_qps:
        ra, rb = a.solve(q), b.solve(q)
        assert np.array_equal(ra.x, rb.x) and ra.latency_s == rb.latency_s


def test_zero_rounds_flight_identical_to_plain_flight():
    r0 = fly(1000.0, "analog-model", duration=0.3, seed=2, sigma_pct=1.0, bias_pct=0.5)
    r1 = fly(1000.0, "analog-model", duration=0.3, seed=2, sigma_pct=1.0, bias_pct=0.5, rounds=0)
    assert np.array_equal(r0.x, r1.x) and np.array_equal(r0.mu_qp, r1.mu_qp)
    assert r0.summary["budget_breakdown_s"] == r1.summary["budget_breakdown_s"]
    assert "rounds" not in r1.summary


# ------------------------------------------------------------------------------------------------ exact inner
@settings(max_examples=25, deadline=None)
@given(i=st.integers(0, 10 ** 6), k=st.integers(1, 4))
def test_rounds_on_an_exact_backend_keep_the_answer(i, k):
    """Law: the residual problem is an exact translation of the QP, so an exact inner solver's answer does not move
    (beyond 1e-9) however many rounds are added."""
    qps = _qps()
    q = qps[i % len(qps)]
    x0 = ExactBackend().solve(q).x
    r = RefinedBackend(ExactBackend(), k, ranges=RANGES).solve(q)
    assert len(r.info["rounds"]) == k
    assert all(e["accepted"] for e in r.info["rounds"])
    assert np.abs(r.x - x0).max() <= 1e-9 * max(1.0, np.abs(x0).max())


# ------------------------------------------------------------------------------------------------ analog-model
@pytest.mark.parametrize("bias", [2.0, -2.0])
def test_bias_error_falls_with_rounds(fig5_qps, bias):
    qps = _active_qps(fig5_qps)
    ex = ExactBackend()
    err = []
    for k in range(4):
        be = RefinedBackend(AnalogModelBackend(RANGES, sigma_pct=0.0, bias_pct=bias), k)
        err.append(max(np.abs(be.solve(q).x[:3] - ex.solve(q).x[:3]).max() for q in qps))
    assert all(b < a for a, b in zip(err, err[1:])), err
    assert err[2] < 0.1 * err[0], err


def test_noise_rms_falls_with_rounds(fig5_qps):
    qps = _active_qps(fig5_qps)
    ex = ExactBackend()
    rms = []
    for k in range(3):
        be = RefinedBackend(AnalogModelBackend(RANGES, sigma_pct=1.0, bias_pct=0.5, seed=7), k)
        e = [be.solve(q).x[:3] - ex.solve(q).x[:3] for q in qps for _ in range(5)]
        rms.append(float(np.sqrt(np.mean(np.square(e)))))
    assert rms[1] < rms[0] and rms[2] < rms[1], rms


def test_error_prior_from_the_backend():
    be = AnalogModelBackend(RANGES, sigma_pct=1.5, bias_pct=[0.5, -2.0, 0.0])
    assert inner_error_pct(be) == pytest.approx(3 * 1.5 + 2.0)
    assert RefinedBackend(be, 1).error_pct == pytest.approx(inner_error_pct(be))
    assert RefinedBackend(be, 1, error_pct=3.0).error_pct == 3.0


# ------------------------------------------------------------------------------------------------ the board
def test_board_rounds_keep_the_digipot_codes(fig5_qps):
    """analog-circuit: each extra round is a real board step with the same codes (no rheostat written), and the
    refined answer is closer to the exact one than the board's one-shot answer on these QPs."""
    ex = ExactBackend()
    one = BoardCircuitBackend(board_seed=1)
    ref = RefinedBackend(BoardCircuitBackend(board_seed=1), 1)
    assert ref.error_pct == inner_error_pct(one)
    e1, e2 = [], []
    for q in _active_qps(fig5_qps):
        r1, r2 = one.solve(q), ref.solve(q)
        assert ("rounds" in r2.info) == (r2.info["status"] == "optimal")   # a refused round 0 gets no rounds
        if r1.info["status"] != "optimal" or r2.info["status"] != "optimal":
            continue
        assert r2.info["rounds"][0]["pots_written"] == 0
        assert r2.info["rounds"][0]["accepted"], r2.info["rounds"]
        assert r2.latency_s > r1.latency_s
        x = ex.solve(q).x
        e1.append(np.abs(r1.x[:3] - x[:3]).max())
        e2.append(np.abs(r2.x[:3] - x[:3]).max())
        if len(e1) == 2:
            break
    assert len(e1) == 2 and max(e2) < max(e1), (e1, e2)


# ------------------------------------------------------------------------------------------------ timing
def test_each_round_charged_once():
    base = TimingModel().hybrid()
    rp = TimingModel().round_parts()
    rows, _, outs = TimingModel().array_size()
    assert rp["round_dac"] == pytest.approx(base["dac"]) and rp["round_adc"] == pytest.approx(base["adc"])
    assert rp["round_settle"] == pytest.approx(base["settle"])
    assert rp["round_dac"] == pytest.approx(rows * (24 / 21e6 + 50e-9))
    for k in (1, 2, 3):
        b = TimingModel(refine_rounds=k).hybrid()
        assert b["total"] == pytest.approx(base["total"] + k * sum(rp.values()))
        assert "digipot" in b and b["digipot"] == base["digipot"]       # codes written once per step
        assert b["round_settle"] == pytest.approx(k * base["settle"])


def test_flight_with_rounds_charges_the_budget_and_refuses_too_fast_rates():
    with pytest.raises(InputError, match="max rate"):
        fly(1000.0, "analog-model", duration=0.1, rounds=1)
    res = fly(500.0, "analog-model", duration=0.1, rounds=2)
    b = res.summary["budget_breakdown_s"]
    assert b["total"] == pytest.approx(TimingModel(refine_rounds=2).hybrid()["total"])
    assert res.summary["effective_delay_s"] >= b["total"]
    assert res.summary["rounds"]["steps"] == 50
    assert res.summary["rounds"]["rounds_accepted"] + res.summary["rounds"]["rounds_rejected"] == 100
    assert res.summary["backend"]["rounds"]["extra_rounds"] == 2


def test_board_budget_with_rounds():
    ts = np.full(20, 3e-4)
    b0 = board_timing.hybrid_budget(ts)
    b2 = board_timing.hybrid_budget(ts, rounds=2)
    assert b2["round_dac"] == pytest.approx(2 * b0["dac"]) and b2["round_settle"] == pytest.approx(2 * b0["settle"])
    assert b2["total"] > b0["total"] + 2 * (b0["dac"] + b0["settle"] + b0["adc"])
    assert timing.table_i_from_board(ts, rounds=2)["time_ms"] == pytest.approx(b2["total"] * 1e3)


def test_timing_does_not_import_board_timing():
    """The control.timing <-> control.board_timing cycle is gone: timing imports nothing from board_timing, and
    board_timing's names are timing's objects (one implementation)."""
    tree = ast.parse(inspect.getsource(timing))
    mods = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    mods |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any(m and m.endswith("board_timing") for m in mods), mods
    for name in ("interface_times", "hybrid_budget", "table_i_board", "highest_safe_rate", "InterfaceTimes"):
        assert getattr(board_timing, name) is getattr(timing, name)


# ------------------------------------------------------------------------------------------------ bad K
@pytest.mark.parametrize("k", [-1, 1.5, "2", True, None])
def test_bad_rounds_raise_named_error(k):
    with pytest.raises(InputError, match="rounds"):
        check_rounds(k)
    with pytest.raises(InputError, match="rounds"):
        RefinedBackend(ExactBackend(), k, ranges=RANGES)
    with pytest.raises(InputError, match="rounds"):
        TimingModel(refine_rounds=k)


def test_rounds_refused_for_other_backends():
    with pytest.raises(InputError, match="--rounds applies"):
        fly(100.0, "digital", duration=0.1, rounds=1)


def test_rounds_need_ranges():
    with pytest.raises(InputError, match="ranges"):
        RefinedBackend(ExactBackend(), 1)
