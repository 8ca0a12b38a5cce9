"""Board flights of either design (``fly_board(config=)``, ``control.flight.board_config``), Table I counting each
step's own digipot writes (``hybrid_budget(pots_written=per-step)``), and the fitted-model flight counting the
settling once."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.control import timing
from circuitqp.control.flight import BOARD_PRESETS, board_config
from circuitqp.errors import InputError


def test_board_presets_resolve_and_bad_names_are_input_errors():
    from circuitqp.board.model import BoardConfig
    assert board_config(None)[1] == BoardConfig() and board_config("default")[1] == BoardConfig()
    assert board_config("previous") == ("previous", BoardConfig.previous())
    assert board_config("reference") == ("reference", BoardConfig.reference())
    assert board_config(BoardConfig.reference())[0] == "reference"
    assert board_config(BoardConfig.previous(tol=0.02))[0] == "custom"
    assert set(BOARD_PRESETS) == {"default", "previous", "reference"}
    for bad in ("fast", 3):
        with pytest.raises(InputError, match="board"):
            board_config(bad)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0.0, 1e-6, 3e-5, 2e-4, np.nan]), st.integers(0, 77)), min_size=1,
                max_size=40), st.sampled_from([0.5, 0.9, 0.95, 1.0]))
def test_per_step_writes_give_the_quantile_of_the_step_times(steps, q):
    """Law: with per-step counts the row is the step at the quantile of t_k = interface(n_k) + settle_k."""
    ts = np.array([s for s, _ in steps], float)
    n = np.array([k for _, k in steps])
    it = timing.interface_times()
    t_k = np.array([it.step_s(k) for k in n]) + np.where(np.isnan(ts), np.inf, ts)
    b = timing.hybrid_budget(ts, pots_written=n, quantile=q)
    want = float(np.quantile(t_k, q, method="higher"))
    assert b["total"] == pytest.approx(want, rel=1e-12)          # approx(inf) == inf: an unsettled step
    k = b["quantile_step"]
    assert b["pots_written"] == n[k]
    assert b["digipot"] == pytest.approx(n[k] * it.digipot_per_write)
    assert b["settle"] == (np.inf if np.isnan(ts[k]) else ts[k])


def test_writes_counted_only_when_codes_change():
    it = timing.interface_times()
    ts = np.zeros(10)
    none = timing.table_i_from_board(ts, pots_written=np.zeros(10, int))
    every = timing.table_i_from_board(ts)                   # None: all rheostats every step (the worst case)
    assert none["breakdown_ms"]["digipot"] == 0.0
    assert every["breakdown_ms"]["digipot"] == pytest.approx(it.n_pots * it.digipot_per_write * 1e3)
    assert every["time_ms"] - none["time_ms"] == pytest.approx(it.n_pots * it.digipot_per_write * 1e3)
    assert none["time_ms"] == pytest.approx(1e3 * it.step_s(0))
    for bad in (np.zeros(3), np.full(10, -1), np.full(10, 0.5)):
        with pytest.raises(InputError, match="pots_written"):
            timing.hybrid_budget(ts, pots_written=bad)


@pytest.mark.parametrize("design", ["previous", "reference"])
def test_fly_board_flies_either_design(design):
    from circuitqp.board.model import pot_names
    from circuitqp.control.fleet import fly_board
    f = fly_board(0, duration=0.02, config=design)
    _, cfg = board_config(design)
    assert f["board"] == design
    m = len(f["t_ctrl"])
    assert f["settling_s"].shape == f["pots_written"].shape == f["status"].shape == (m,)
    assert f["pots_written"][0] == len(pot_names(cfg))           # the first step writes every rheostat
    assert set(f["status"]) <= {"optimal", "infeasible", "unstable"}
    row = timing.table_i_from_board(f["settling_s"], cfg, pots_written=f["pots_written"])
    assert row["pots_written"] == f["pots_written"][row["quantile_step"]]


def test_fly_boards_refuses_a_bad_design_before_flying():
    from circuitqp.control.fleet import fly_boards
    with pytest.raises(InputError, match="--board"):
        fly_boards(2, duration=0.01, scheduler=None, config="nope")


def test_fitted_model_latency_replaces_the_settle_term(tmp_path):
    """A fitted error model's latency is the simulated settling: counted once, not on top of the calibrated term."""
    from circuitqp.control.flight import fly
    from circuitqp.errormodel import ErrorModel
    n = 4
    m = ErrorModel(bias=np.zeros(n), gain=np.zeros(n), cov=np.eye(n) * 1e-4, gain_identifiable=np.zeros(n, bool),
                   samples=100, valid_fraction=1.0, out_range=np.full(n, 10.0),
                   settling_time_s={"median": 5e-6, "p95": 1e-5, "max": 2e-5})
    path = tmp_path / "error_model.json"
    m.save(str(path))
    res = fly(1000.0, "analog-model", duration=0.05, error_model=str(path))
    b = res.summary["budget_breakdown_s"]
    assert b["settle"] == pytest.approx(res.summary["backend"]["latency_s"])
    assert "extra_latency" not in b
    assert b["total"] == pytest.approx(sum(v for k, v in b.items() if k != "total"))
    assert b["total"] < timing.TimingModel().hybrid()["total"]
