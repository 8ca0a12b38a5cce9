"""The error model proven in closed loop (circuitqp.control.validate): the structured error model's sampler obeys
its laws, its fit recovers the parameters it was sampled with, its JSON round trip keeps the new terms (and
version-1 files still load), the comparison and the small end-to-end run are computed from the flights."""
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from circuitqp.control import validate as V
from circuitqp.errormodel import TERMS, ErrorModel, ErrorModelError, fit_flight_error_model

RANGES = [17.0, 17.0, 22.0]


def _same(a, b) -> bool:
    """Equal as JSON (NaN == NaN: an autocorrelation undefined in both)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _structured(gain=-0.1, sg=0.03, phi=0.9, sd=0.05, bias=0.0, sb=0.0, n=3):
    z = [0.0] * n
    st_ = {"bias": [0.0, 0.0, bias], "gain": [0.0, 0.0, gain], "board_bias_std": [0.0, 0.0, sb],
           "board_gain_std": [0.0, 0.0, sg], "board_corr": z, "phi": [0.0, 0.0, phi], "inactive_bias": z,
           "inactive_std": z, "cov": np.diag([0.0, 0.0, sd ** 2]).tolist(), "active_tol": 1e-6}
    return ErrorModel(np.zeros(n), np.zeros(n), np.diag([0, 0, sd ** 2]), np.zeros(n, bool), 100, 1.0,
                      np.array(RANGES), None, {}, {}, None, st_)


def _synthetic_flights(model, boards, steps, seed):
    """Flights whose error is drawn by the model's own sampler along an x_exact path that is active on output 2
    for a stretch (as in the Fig. 5 ascent) and inactive elsewhere."""
    out = []
    for b in range(boards):
        rng = np.random.default_rng([seed, b])
        smp = model.sampler(rng)
        X = np.zeros((steps, 3))
        X[steps // 4:, 2] = -1.0 - 3.0 * np.abs(np.sin(np.arange(steps - steps // 4) / 50.0))
        E = np.array([smp.draw(x) for x in X])
        out.append({"seed": b, "err": E, "x_exact": X})
    return out


@given(st.floats(0.0, 0.95))
@settings(max_examples=8, deadline=None)
def test_ar1_sampler_has_the_autocorrelation_phi(phi):
    m = _structured(sg=0.0, phi=phi, gain=0.0)
    smp = m.sampler(np.random.default_rng(1))
    e = np.array([smp.draw([0.0, 0.0, -2.0])[2] for _ in range(6000)])
    r1 = V.autocorr(e[:, None], lags=(1,))[0, 0]
    se = 4 * np.sqrt((1 - phi ** 2) / 6000) / (1 - phi + 0.05)      # generous: AR(1) estimator spread
    assert abs(r1 - phi) <= max(se, 0.03)
    assert e.std() == pytest.approx(0.05, rel=0.15 + 0.3 * phi)


def test_board_terms_are_drawn_once_per_flight_and_state_zeroes_inactive_outputs():
    m = _structured(sg=0.05, phi=0.0, sd=0.0, gain=-0.1)
    x = np.array([0.0, 0.0, -2.0])
    per_flight = []
    for s in range(40):
        smp = m.sampler(np.random.default_rng(s))
        g = [smp.draw(x)[2] / x[2] for _ in range(5)]
        assert np.ptp(g) < 1e-12                       # the board's gain is fixed within one flight
        per_flight.append(g[0])
        assert np.all(smp.draw(x)[:2] == 0.0)          # outputs 0, 1 inactive: exactly the inactive error (0)
        assert smp.draw([0.0, 0.0, 0.0])[2] == 0.0     # output 2 inactive at x = 0
    assert np.std(per_flight, ddof=1) == pytest.approx(0.05, rel=0.35)
    assert np.mean(per_flight) == pytest.approx(-0.1, abs=3 * 0.05 / np.sqrt(40))
    # without "board" the gain is redrawn every step: varies within a flight, same spread
    smp = m.sampler(np.random.default_rng(0), terms=("state",))
    g = np.array([smp.draw(x)[2] / x[2] for _ in range(400)])
    assert np.std(g, ddof=1) == pytest.approx(0.05, rel=0.2)
    with pytest.raises(ErrorModelError, match="terms"):
        m.sampler(np.random.default_rng(0), terms=("state", "flux"))


def test_fit_recovers_the_parameters_it_was_sampled_with():
    true = _structured(gain=-0.1, sg=0.03, phi=0.8, sd=0.05)
    fl = _synthetic_flights(true, boards=30, steps=1200, seed=4)
    m = fit_flight_error_model(fl, out_range=RANGES)
    s = m.structure
    assert s["gain"][2] == pytest.approx(-0.1, abs=3 * 0.03 / np.sqrt(30) + 0.005)
    assert s["board_gain_std"][2] == pytest.approx(0.03, rel=0.35)
    assert s["phi"][2] == pytest.approx(0.8, abs=0.05)
    assert np.sqrt(s["cov"][2][2]) == pytest.approx(0.05, rel=0.15)
    assert s["gain"][:2] == [0.0, 0.0] and s["boards_per_output"] == [0, 0, 30]
    # leave-one-out drops exactly that board
    assert fit_flight_error_model(fl, RANGES, exclude=(3,)).structure["board_seeds"] == \
        [f["seed"] for f in fl if f["seed"] != 3]
    # the unstructured (top-level) fit is the mean and covariance of all the steps' errors
    E = np.vstack([f["err"] for f in fl])
    np.testing.assert_allclose(m.bias, E.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(m.cov, np.cov(E.T), rtol=1e-9, atol=1e-15)


def test_json_round_trip_keeps_the_new_terms_and_version_1_files_load(tmp_path):
    m = fit_flight_error_model(_synthetic_flights(_structured(), 3, 400, 0), out_range=RANGES)
    p = tmp_path / "m.json"
    m.save(str(p))
    back = ErrorModel.load(str(p))
    assert back.structure == json.loads(json.dumps(m.structure))
    a = [back.sampler(np.random.default_rng(7)).draw([0, 0, -1.5]) for _ in range(3)]
    b = [m.sampler(np.random.default_rng(7)).draw([0, 0, -1.5]) for _ in range(3)]
    np.testing.assert_array_equal(a, b)
    v1 = m.to_json()
    v1["format"] = "circuitqp.errormodel/1"
    del v1["structure"]
    p1 = tmp_path / "v1.json"
    p1.write_text(json.dumps(v1))
    old = ErrorModel.load(str(p1))
    assert old.structure is None
    smp = old.sampler(np.random.default_rng(0))
    assert smp.terms == ()
    with pytest.raises(ErrorModelError, match="no structured terms"):
        old.sampler(np.random.default_rng(0), terms=TERMS)
    bad = m.to_json()
    bad["structure"]["phi"] = [0.0, 0.0, 1.0]
    p2 = tmp_path / "bad.json"
    p2.write_text(json.dumps(bad))
    with pytest.raises(ErrorModelError, match="phi"):
        ErrorModel.load(str(p2))


def test_backend_samples_through_the_model_and_checks_like_the_mcu():
    from circuitqp.control.backends import AnalogModelBackend
    from circuitqp.control.qp_builder import saturation_qp_example
    m = _structured(sg=0.0, phi=0.0, sd=0.0, gain=-0.1)
    be = AnalogModelBackend.from_model(m, seed=2)
    qp = saturation_qp_example()
    ex = AnalogModelBackend(ranges=RANGES, sigma_pct=0.0).solve(qp).x
    r = be.solve(qp)
    act = np.abs(ex[:3]) > 1e-6
    np.testing.assert_allclose(r.x[:3], np.where(act, ex[:3] * (1 - 0.1 * np.array([0, 0, 1])), ex[:3]),
                               rtol=1e-12, atol=1e-12)
    assert be.describe()["terms"] == list(TERMS)
    big = _structured(sg=0.0, phi=0.0, sd=0.0, gain=-0.9)
    chk = AnalogModelBackend.from_model(big, seed=2, check_tol=1e-3).solve(qp)
    assert chk.info["violation"] > 1e-3 and chk.info["status"] == "infeasible" or not act[2]


def test_compare_is_computed_from_the_flights():
    rng = np.random.default_rng(0)

    def flight(seed, coll, mb):
        e = np.cumsum(rng.normal(size=(400, 3)), axis=0) * 1e-3
        return {"kind": "x", "seed": seed, "collisions": coll, "min_barrier": mb, "min_distance_m": 0.1 + mb,
                "tracking_rms_m": 0.09, "fallbacks": 10, "err": e}
    c = [flight(i, 0, 0.2 + 0.01 * i) for i in range(5)]
    same = V.compare(c, c, RANGES)
    assert same["ok"] and all(v["ok"] for v in same["distribution"].values())
    m = [dict(f, collisions=1) if i == 0 else f for i, f in enumerate(c)]
    r = V.compare(c, m, RANGES)
    assert not r["ok"] and not r["distribution"]["colliding_flights"]["ok"]
    assert r["distribution"]["colliding_flights"]["model"] == 1
    far = [dict(f, min_barrier=f["min_barrier"] - 1.0) for f in c]
    d = V.compare(c, far, RANGES)["distribution"]["min_barrier"]
    sd = np.std([f["min_barrier"] for f in c], ddof=1)
    assert d["diff"] == pytest.approx(-1.0) and d["limit"] == pytest.approx(sd) and not d["ok"]
    iid = [dict(f, err=rng.normal(size=(400, 3)) * 1e-3) for f in c]
    a = V.compare(c, iid, RANGES)["distribution"]["autocorr_lag1"]
    assert a["circuit"]["mean"] > 0.9 and abs(a["model"]["mean"]) < 0.2 and not a["ok"]


def test_small_run_end_to_end_and_resume_from_the_cache(tmp_path):
    out, cache = tmp_path / "val", tmp_path / "cache"
    s = V.validate_model(2, seed=3, duration=0.25, out=str(out), scheduler="inline", cache=str(cache),
                         calibration_boards=2)
    assert sorted(p.name for p in out.iterdir()) == ["barrier_margin.png", "error_model.json", "report.md",
                                                   "summary.json"]
    assert s["board_seeds"] == [3, 4] and s["cached_flights"] == 0
    assert s["calibration_seeds"] == [V.CAL_SEED, V.CAL_SEED + 1] and s["set_variants"] == \
        [V.variant_name(v) for v in V.SET_VARIANTS] and set(s["set_variants"]) <= set(s["variants"])
    assert s["needed"] in s["set_variants"] + [None] and s["design"] in ("previous", "reference", "custom")
    circ = s["_flights"]["circuit"]
    for i, f in enumerate(circ):
        assert f["seed"] == 3 + i and f["err"].shape == (250, 3)
        st_ = V.flight_stats(f, s["ranges"])
        assert _same(s["per_board"][i]["circuit"], st_)
    for k in s["variants"]:
        c = V.compare(circ, s["_flights"]["models"][k], s["ranges"])
        assert _same(s["comparison"][k], {"ok": c["ok"], "distribution": c["distribution"]})
    again = V.validate_model(2, seed=3, duration=0.25, scheduler="inline", cache=str(cache),
                             calibration_boards=2)
    assert again["cached_replays"] == 2
    assert again["cached_flights"] == 2
    for a, b in zip(again["_flights"]["circuit"], circ):
        np.testing.assert_array_equal(a["err"], b["err"])
        np.testing.assert_array_equal(a["barrier_min"], b["barrier_min"])
    assert _same(again["comparison"], s["comparison"])
    written = json.loads((out / "summary.json").read_text())
    assert written["needed"] == s["needed"] and "_flights" not in written
    assert "| min_barrier |" in (out / "report.md").read_text()
    ti = written["table_i"]
    from circuitqp.control.timing import table_i_from_board
    assert ti["per_board"][0]["p95"]["time_ms"] == pytest.approx(table_i_from_board(circ[0]["settling_s"])["time_ms"])


def test_bad_arguments_are_refused_before_work(tmp_path):
    for kw, match in ((dict(boards=1), "boards"), (dict(boards=2, duration=0.1), "duration"),
                      (dict(boards=2, duration=-1.0), "duration"), (dict(boards=2, seed=-1), "seed"),
                      (dict(boards=2, scheduler="cluster"), "scheduler"), (dict(boards=2, workers=0), "workers"),
                      (dict(boards=2, error_model=str(tmp_path / "none.json")), "error-model"),
                      (dict(boards=2, calibration_seed=1), "calibration-seed"),
                      (dict(boards=2, calibration_boards=1), "calibration-boards")):
        with pytest.raises(V.ValidateError, match=match):
            V.validate_model(out=str(tmp_path / "o"), **kw)
    assert not (tmp_path / "o").exists()


def test_saturation_is_found_fitted_and_reproduced():
    """Boards whose answer stops at a level (the DAC clamp): the fit finds the level per board, leaves the clipped
    steps out of the gain, and the sampler clips at a level drawn per flight."""
    true = _structured(gain=-0.05, sg=0.0, phi=0.0, sd=0.01)
    fl = _synthetic_flights(true, boards=6, steps=800, seed=9)
    levels = [-2.5 - 0.1 * i for i in range(6)]
    for f, lo in zip(fl, levels):
        y = np.maximum(f["x_exact"] + f["err"], lo)
        f["err"] = y - f["x_exact"]
    m = fit_flight_error_model(fl, out_range=RANGES)
    sat = m.structure["saturation"]
    assert sat["boards_lo"] == [0, 0, 6] and sat["lo_mean"][:2] == [None, None] and sat["hi_mean"][2] is None
    assert sat["lo_mean"][2] == pytest.approx(np.mean(levels), abs=0.05)
    assert sat["lo_std"][2] == pytest.approx(np.std(levels, ddof=1), rel=0.3)
    assert m.structure["gain"][2] == pytest.approx(-0.05, abs=0.01)      # the clipped steps do not bias it
    back = ErrorModel.from_json(json.loads(json.dumps(m.to_json())))
    smp = back.sampler(np.random.default_rng(0))
    ys = [-4.0 + smp.draw([0, 0, -4.0])[2] for _ in range(50)]
    assert np.ptp(ys) < 1e-12 and min(levels) - 0.5 < ys[0] < max(levels) + 0.5   # one level per flight
    free = back.sampler(np.random.default_rng(0), terms=("state", "board", "ar1"))
    assert -4.0 + free.draw([0, 0, -4.0])[2] < -3.5                       # without "sat": no clip
