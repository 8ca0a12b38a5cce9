"""Error model: fit on Monte Carlo samples, predicted vs measured RMS on held-out samples, JSON round trip."""
import json

import numpy as np
import pytest

from circuitqp.analysis.errormodel import (ErrorModel, ErrorModelError, fit_error_model, measured_rms, split,
                                           validate)
from circuitqp.analysis.montecarlo import run_sweep

from analysis_common import MAV_VARS


@pytest.fixture(scope="module")
def sweep(mav_problem, tmp_path_factory):
    out = tmp_path_factory.mktemp("em") / "em.jsonl"
    return run_sweep(mav_problem, MAV_VARS, 500, str(out), seed=5, scheduler="inline", input_spread=0.2,
                     progress=False)


def test_heldout_rms_within_20pct(sweep):
    train, test = split(sweep.records, holdout=0.3, seed=0)
    assert len(test) == 150 and not {r["index"] for r in train} & {r["index"] for r in test}
    model = fit_error_model(train, provenance=sweep.header)
    v = validate(model, test)
    assert v["measured_rms"] > 0
    assert v["rel_diff"] <= 0.2
    per_p, per_m = np.array(v["per_output"]["predicted"]), np.array(v["per_output"]["measured"])
    big = per_m > 1e-3 * per_m.max()
    assert np.all(np.abs(per_p[big] - per_m[big]) <= 0.2 * per_m[big])
    # the operating point spread makes the gain identifiable where x_ref moves
    xs = np.array([r["x_ref"] for r in train])
    assert list(model.gain_identifiable) == list(xs.std(axis=0) > 1e-9 * (1 + np.abs(xs.mean(axis=0))))


def test_fit_recovers_known_linear_error():
    rng = np.random.default_rng(0)
    bias, gain = np.array([0.01, -0.02]), np.array([0.05, 0.0])
    L = np.array([[1e-3, 0], [5e-4, 2e-3]])
    recs = []
    for i in range(4000):
        x = rng.uniform(-1, 1, 2)
        e = bias + gain * x + L @ rng.normal(size=2)
        recs.append({"type": "sample", "index": i, "ok": True, "x_ref": x.tolist(), "err": e.tolist()})
    m = fit_error_model(recs)
    np.testing.assert_allclose(m.bias, bias, atol=2e-4)
    np.testing.assert_allclose(m.gain, gain, atol=4e-4)
    np.testing.assert_allclose(m.cov, L @ L.T, rtol=0.1, atol=2e-7)
    # the model's own samples reproduce the measured RMS
    X = np.array([r["x_ref"] for r in recs])
    sim = np.array([m.sample(x, rng) - x for x in X[:2000]])
    assert np.sqrt((sim ** 2).mean()) == pytest.approx(measured_rms(recs)["overall"], rel=0.05)


def test_save_load_roundtrip_with_provenance(sweep, tmp_path):
    model = fit_error_model(sweep.records, provenance=sweep.header)
    p = tmp_path / "model.json"
    model.save(str(p))
    back = ErrorModel.load(str(p))
    np.testing.assert_array_equal(back.bias, model.bias)
    np.testing.assert_array_equal(back.cov, model.cov)
    assert back.provenance["config_hash"] == sweep.header["config_hash"]
    assert back.provenance["config"]["variations"] == sweep.header["config"]["variations"]
    assert back.samples == model.samples and back.valid_fraction == model.valid_fraction
    assert np.isnan(back.out_range[3]) and back.out_range[0] == pytest.approx(model.out_range[0])


def test_bad_error_model_input(tmp_path):
    with pytest.raises(ErrorModelError, match="no successful samples"):
        fit_error_model([{"type": "sample", "index": 0, "ok": False}])
    p = tmp_path / "m.json"
    p.write_text(json.dumps({"format": "other"}))
    with pytest.raises(ErrorModelError, match="format"):
        ErrorModel.load(str(p))
    with pytest.raises(ErrorModelError, match="does not exist"):
        ErrorModel.load(str(tmp_path / "none.json"))
    with pytest.raises(ErrorModelError, match="holdout"):
        split([], holdout=1.5)


# ------------------------------------------------------------------------------------------ design-parameter laws
def test_law_recovers_known_quadrature_sum():
    from circuitqp.analysis.errormodel import fit_law, law_rms, validate_law
    a, b = np.array([1e-4, 4e-4]), np.array([2e-3, 0.0])
    p = np.array([0.1, 0.5, 1.0, 2.0, 4.0])
    R = np.sqrt(a + np.outer(p ** 2, b))
    law = fit_law("tol_pct", p, R, "square")
    np.testing.assert_allclose(law["a"], a, rtol=1e-8)
    np.testing.assert_allclose(law["b"], b, rtol=1e-8, atol=1e-12)
    assert law_rms(law, 3.0) == pytest.approx(np.sqrt(np.mean(a + b * 9.0)), rel=1e-8)
    assert validate_law("tol_pct", p, R)["max_rel_diff"] < 1e-6
    bits = np.array([4, 6, 8, 10])
    Rb = np.sqrt(a[:1] + 5.0 * 4.0 ** -bits)[:, None]
    lb = fit_law("digipot_bits", bits, Rb, "lsb")
    assert lb["b"][0] == pytest.approx(5.0, rel=1e-6)
    with pytest.raises(ErrorModelError, match="feature"):
        fit_law("x", p, R, "cubic")
    with pytest.raises(ErrorModelError, match=">= 2 finite points"):
        fit_law("x", p[:1], R[:1])


TOL_VARS = lambda t: [{"name": "resistor_tol", "tol_pct": t},
                      {"name": "nic_mismatch", "tol_pct": 0.1, "matched": True, "margin": 0.01}]


def test_tolerance_law_predicts_heldout_points(mav_problem, tmp_path):
    """Noise law std^2 = a + b tol^2 (plus the interpolated bias) fitted on tolerances 0.25, 0.5, 2, 4 % predicts
    the measured noise and total RMS at the held-out 1 and 3 % within 20 % (200 DC samples per point,
    independent seeds)."""
    from circuitqp.analysis.errormodel import error_stats, fit_law, law_rms
    fit_t, held_t = [0.25, 0.5, 2.0, 4.0], [1.0, 3.0]
    st = {}
    for k, t in enumerate(fit_t + held_t):
        res = run_sweep(mav_problem, TOL_VARS(t), 200, str(tmp_path / f"t{t}.jsonl"), seed=10 + k,
                        scheduler="inline", progress=False)
        assert sum(r["ok"] for r in res.records) == 200
        st[t] = error_stats(res.records)
    law = fit_law("tol_pct", fit_t, [st[t]["std"] for t in fit_t], "square", main_value=1.0,
                  bias=[st[t]["mean"] for t in fit_t])
    noise = lambda t: float(np.sqrt(np.mean(st[t]["std"] ** 2)))
    assert noise(4.0) > 5 * noise(0.25)           # the noise really scales with the tolerance
    for t in held_t:
        assert abs(law_rms(law, t, noise_only=True) - noise(t)) <= 0.2 * noise(t)
        total = float(np.sqrt(np.mean(st[t]["rms"] ** 2)))
        assert abs(law_rms(law, t) - total) <= 0.2 * total
    # the law makes the full model a function of the tolerance
    res = run_sweep(mav_problem, TOL_VARS(1.0), 200, str(tmp_path / "m.jsonl"), seed=99, scheduler="inline",
                    progress=False)
    model = fit_error_model(res.records, provenance=res.header)
    model.laws = {"tol_pct": law}
    m3 = model.at("tol_pct", 3.0)
    s = np.sqrt(np.diag(m3.cov) / np.diag(model.cov))
    big = np.diag(model.cov) > 1e-12 * np.diag(model.cov).max()
    a, b = np.array(law["a"]), np.array(law["b"])
    np.testing.assert_allclose(s[big], np.sqrt((a + b * 9) / (a + b))[big], rtol=1e-9)
    assert model.predict_rms_at("tol_pct", 3.0)["overall"] == pytest.approx(law_rms(law, 3.0))
    p = tmp_path / "law.json"
    model.save(str(p))
    back = ErrorModel.load(str(p))
    assert back.laws["tol_pct"]["b"] == law["b"]
    with pytest.raises(ErrorModelError, match="no law"):
        back.at("c_couple_pf", 1.0)


def test_backend_params_drive_the_control_backend(sweep):
    from circuitqp.control.backends import AnalogModelBackend
    model = fit_error_model(sweep.records, provenance=sweep.header)
    kw = model.backend_params()
    assert kw["sigma_pct"] > 0 and len(kw["bias_pct"]) == 3
    be = AnalogModelBackend(**kw)
    assert be.describe()["sigma_pct"] == kw["sigma_pct"]
    r = np.asarray(kw["ranges"])
    np.testing.assert_allclose(r, model.out_range[:3])
    sd = np.sqrt(np.diag(model.cov)[:3])
    assert kw["sigma_pct"] == pytest.approx(np.sqrt(np.mean((sd / r * 100) ** 2)))
