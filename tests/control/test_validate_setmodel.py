"""The per-active-set error model (circuitqp.errormodel.fit_set_error_model / SetSampler) and its calibration data
(circuitqp.control.validate.reference_qps / replay_board): the active-set key reads the exact answer, the fit
recovers the maps it was sampled with, the sampler obeys its terms, the JSON round trip keeps the maps, the
backend perturbs delta too and checks like the MCU, and the replay's skipping of idle steps changes nothing."""
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from circuitqp.control import validate as V
from circuitqp.errormodel import (INACTIVE_KEY, POOLED_KEY, SET_VARS, ErrorModel, ErrorModelError, SetSampler,
                                  active_key, fit_set_error_model)

RANGES = [17.0, 17.0, 22.0]
KEYS = ("BL---", "-L--l")


def _qp_rows(K=2):
    """A MAV-shaped QP: K CBF rows on mu_z, then the CLF row (mu_z, -delta); box +-5 on mu, delta >= 0."""
    A = np.zeros((K + 1, 4))
    A[:K, 2] = -1.0
    A[K, 2], A[K, 3] = 1.0, -1.0
    lb = np.array([-5.0, -5.0, -5.0, 0.0])
    ub = np.array([5.0, 5.0, 5.0, np.inf])
    return A, lb, ub


def test_active_key_reads_rows_and_bounds_of_the_exact_answer():
    A, lb, ub = _qp_rows()
    b = np.array([1.0, 3.0, 10.0])
    x = np.zeros(4)
    assert active_key(A, b, lb, ub, x) == INACTIVE_KEY
    x = np.array([0.0, 0.0, -1.0, 0.0])                     # CBF row 0: -mu_z <= 1 holds with equality
    assert active_key(A, b, lb, ub, x) == "B----"
    b2 = np.array([1.0, 3.0, -1.0])                          # CLF row: mu_z - delta <= -1 at mu_z = -1, delta = 0
    assert active_key(A, b2, lb, ub, x) == "BL---"
    x = np.array([5.0, 0.0, -5.0, 0.0])                      # mu_x at its upper, mu_z at its lower bound
    assert active_key(A, np.array([9.0, 9.0, 9.0]), lb, ub, x) == "--u-l"


def _true_maps(rng):
    """Per key: a mean map J (4 x 5) acting on mu_z and delta, and its board spread."""
    out = {}
    for k in KEYS:
        J = np.zeros((SET_VARS, SET_VARS + 1))
        J[2, 2], J[2, 3], J[2, 4] = rng.uniform(-0.3, -0.1), rng.uniform(-0.02, 0.02), rng.uniform(-0.2, 0.2)
        J[3, 2], J[3, 3], J[3, 4] = rng.uniform(-1, 1), rng.uniform(-0.8, -0.4), rng.uniform(-1, 1)
        S = np.abs(J) * 0.1
        out[k] = (J, S)
    return out


def _replays(maps, boards, steps, seed, sd=1e-3):
    """Replays whose error is each board's own map (mean + spread * Z) of a varying exact answer, plus noise."""
    out, per_board = [], []
    for bd in range(boards):
        rng = np.random.default_rng([seed, bd])
        own = {k: J + S * rng.standard_normal(J.shape) for k, (J, S) in maps.items()}
        per_board.append(own)
        X = np.zeros((steps, 4))
        t = np.arange(steps)
        X[:, 2] = -2.0 - np.sin(t / 17.0) - 0.5 * rng.standard_normal(steps)
        X[:, 3] = 10.0 + 8.0 * np.cos(t / 23.0) + rng.standard_normal(steps)
        keys = np.array([KEYS[(i // 40) % 2] for i in range(steps)])
        keys[: steps // 10] = INACTIVE_KEY
        X[keys == INACTIVE_KEY] = 0.0
        E = np.zeros((steps, 4))
        for i in range(steps):
            if keys[i] != INACTIVE_KEY:
                E[i] = own[keys[i]] @ np.r_[X[i], 1.0] + sd * rng.standard_normal(4) * np.array([0, 0, 1, 1])
        out.append({"seed": 100 + bd, "err": E, "x_exact": X, "keys": keys})
    return out, per_board


def test_fit_recovers_the_maps_and_their_board_spread():
    maps = _true_maps(np.random.default_rng(5))
    rep, own = _replays(maps, boards=6, steps=1200, seed=1)
    m = fit_set_error_model(rep, out_range=RANGES)
    sets = m.structure["sets"]
    assert set(sets) == set(KEYS) | {INACTIVE_KEY, POOLED_KEY}
    assert np.all(np.asarray(sets[INACTIVE_KEY]["J"]) == 0) and sets[INACTIVE_KEY]["res_std"] == [0.0] * 4
    for k in KEYS:
        per = np.array([o[k] for o in own])               # the boards' own maps the data were made with
        np.testing.assert_allclose(sets[k]["J"], per.mean(axis=0), atol=2e-3)
        np.testing.assert_allclose(sets[k]["J_std"], per.std(axis=0, ddof=1), atol=2e-3)
        assert sets[k]["boards"] == 6 and max(sets[k]["res_std"]) < 3e-3
    assert m.structure["board_seeds"] == [100 + i for i in range(6)]
    with pytest.raises(ErrorModelError, match="no replays"):
        fit_set_error_model([])


def test_sampler_terms_board_once_per_flight_inactive_zero_ar1_residual():
    maps = _true_maps(np.random.default_rng(6))
    rep, _ = _replays(maps, boards=4, steps=800, seed=2, sd=0.05)
    m = fit_set_error_model(rep, out_range=RANGES)
    x = np.array([0.0, 0.0, -2.5, 12.0])
    fixed = m.sampler(np.random.default_rng(0), terms=("set", "board"))
    assert isinstance(fixed, SetSampler)
    e = [fixed.draw4(x, "BL---") for _ in range(20)]
    assert np.ptp(np.array(e), axis=0).max() == 0.0                          # one map per flight
    J = np.asarray(m.structure["sets"]["BL---"]["J"])
    mean_only = m.sampler(np.random.default_rng(0), terms=("set",))
    draws = np.array([mean_only.draw4(x, "BL---") for _ in range(400)])
    assert np.ptp(draws[:, 2]) > 0                                          # redrawn every step without "board"
    np.testing.assert_allclose(draws.mean(axis=0), J @ np.r_[x, 1.0], atol=4 * draws.std(axis=0).max() / 20 + 1e-12)
    assert np.all(fixed.draw4(x, INACTIVE_KEY) == 0.0)
    pooled = np.asarray(m.structure["sets"][POOLED_KEY]["J"])
    np.testing.assert_allclose(m.sampler(np.random.default_rng(1), terms=("set",)).draw4(x, "B-u--").shape, (4,))
    assert pooled.shape == (4, 5)
    ar = m.sampler(np.random.default_rng(3), terms=("set", "board", "ar1"))
    r = np.array([ar.draw4(x, "BL---")[2] for _ in range(3000)])
    d = r - r.mean()
    lag1 = float(np.sum(d[1:] * d[:-1]) / np.sum(d * d))
    assert lag1 == pytest.approx(m.structure["phi"][2], abs=0.08)
    with pytest.raises(ErrorModelError, match="set"):
        m.sampler(np.random.default_rng(0), terms=("board",))


@given(st.integers(0, 2 ** 16))
@settings(max_examples=5, deadline=None)
def test_json_round_trip_keeps_the_maps(seed):
    maps = _true_maps(np.random.default_rng(seed))
    rep, _ = _replays(maps, boards=3, steps=300, seed=seed)
    m = fit_set_error_model(rep, out_range=RANGES)
    back = ErrorModel.from_json(json.loads(json.dumps(m.to_json())))
    assert back.structure["sets"] == m.structure["sets"] and back.structure["phi"] == m.structure["phi"]
    x = np.array([0.0, 0.0, -2.0, 5.0])
    a = m.sampler(np.random.default_rng(seed)).draw4(x, "-L--l")
    b = back.sampler(np.random.default_rng(seed)).draw4(x, "-L--l")
    np.testing.assert_array_equal(a, b)


def test_bad_set_structure_is_refused(tmp_path):
    maps = _true_maps(np.random.default_rng(1))
    rep, _ = _replays(maps, boards=2, steps=200, seed=1)
    d = fit_set_error_model(rep, out_range=RANGES).to_json()
    d["structure"]["sets"]["BL---"]["J"] = [[0.0] * 5] * 3
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ErrorModelError, match="J"):
        ErrorModel.load(str(p))


@pytest.fixture(scope="module")
def window():
    """The exact-solver Fig. 5 flight's QPs around the first contact (2.40-2.60 s): idle steps, then active."""
    return V.reference_qps(duration=2.6)[2400:2600]


def test_replay_skipping_idle_steps_changes_nothing(window):
    a = V.replay_board(1000, window, skip_inactive=True)
    b = V.replay_board(1000, window, skip_inactive=False)
    np.testing.assert_array_equal(a["err"], b["err"])
    np.testing.assert_array_equal(a["keys"], b["keys"])
    assert a["board_steps"] < b["board_steps"] == len(window)
    act = np.array([k not in (INACTIVE_KEY, "infeasible") for k in a["keys"]])
    assert act.any() and np.all(a["err"][~act & np.isfinite(a["err"][:, 0])] == 0.0)


def test_backend_moves_delta_by_the_map_and_checks_like_the_mcu(window):
    from circuitqp.control.backends import AnalogModelBackend, ExactBackend
    rep = V.replay_board(1001, window)
    m = fit_set_error_model([rep, dict(rep, seed=1002)], out_range=RANGES)
    ex = ExactBackend()
    be = AnalogModelBackend.from_model(m, seed=0, terms=("set",), check_tol=0.5)
    seen = 0
    for q in window:
        e = ex.solve(q)
        r = be.solve(q)
        if e.info["status"] != "optimal":
            continue
        k = active_key(q.A, q.b, q.lb, q.ub, e.x)
        J = np.asarray(m.structure["sets"].get(k, m.structure["sets"][POOLED_KEY])["J"])
        assert J.shape == (4, 4 + e.info["lam"].size + 1)                   # x, the multipliers, 1
        want = np.zeros(4) if k == INACTIVE_KEY else J @ np.r_[e.x[:4], e.info["lam"], 1.0]
        np.testing.assert_allclose(r.x[:4] - e.x[:4], want, atol=1e-12)
        nrm = np.linalg.norm(q.A[:, :3], axis=1)
        viol = max(np.max((q.A @ r.x - q.b) / np.where(nrm > 0, nrm, 1)), np.max(r.x - q.ub), np.max(q.lb - r.x))
        assert (r.info["status"] == "infeasible") == (viol > 0.5)
        seen += k != INACTIVE_KEY
    assert seen > 0


def test_adc_term_puts_the_answer_on_the_readout_grid():
    maps = _true_maps(np.random.default_rng(8))
    rep, _ = _replays(maps, boards=3, steps=400, seed=8)
    step = V.adc_step()
    from circuitqp.board.model import BoardConfig
    cfg = BoardConfig()
    np.testing.assert_allclose(step, cfg.adc.lsb / (2 * cfg.k))
    m = fit_set_error_model(rep, out_range=RANGES, adc_step=step)
    smp = m.sampler(np.random.default_rng(0), terms=("set", "board", "adc"))
    raw = m.sampler(np.random.default_rng(0), terms=("set", "board"))
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = np.array([0.0, 0.0, -rng.uniform(1, 5), rng.uniform(0, 40)])
        e, e0 = smp.draw4(x, "BL---"), raw.draw4(x, "BL---")
        q = (x + e) / step
        np.testing.assert_allclose(q, np.round(q), atol=1e-9)                # on the grid
        assert np.all(np.abs(e - e0) <= step / 2 + 1e-12)                  # the nearest grid point
    assert np.all(smp.draw4(np.zeros(4), INACTIVE_KEY) == 0.0)
    with pytest.raises(ErrorModelError, match="adc_step"):
        fit_set_error_model(rep, adc_step=[1.0, 2.0])
    with pytest.raises(ErrorModelError, match="features"):
        m2 = fit_set_error_model([dict(r, features=np.ones((r["err"].shape[0], 2))) for r in rep])
        m2.sampler(np.random.default_rng(0), terms=("set",)).draw4(np.zeros(4) + 1, "BL---", np.ones(3))
