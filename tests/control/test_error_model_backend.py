"""AnalogModelBackend driven by a fitted error model: its error statistics are the model's (law, seeded)."""
import json

import numpy as np
import pytest

from circuitqp.errormodel import ErrorModel
from circuitqp.control.backends import AnalogModelBackend
from circuitqp.control.qp_builder import saturation_qp_example
from circuitqp.errors import InputError


def _model(tmp_path, cov, bias, p95=3e-4):
    n = len(bias)
    m = ErrorModel(bias=np.asarray(bias, float), gain=np.zeros(n), cov=np.asarray(cov, float),
                   gain_identifiable=np.zeros(n, bool), samples=1000, valid_fraction=1.0,
                   out_range=np.full(n, 10.0), settling_time_s={"median": 1e-4, "p95": p95, "max": 5e-4})
    path = tmp_path / "error_model.json"
    m.save(str(path))
    return path


def test_backend_reproduces_the_model_covariance_and_bias(tmp_path):
    rng = np.random.default_rng(3)
    F = rng.normal(size=(4, 4)) * 0.05
    cov = F @ F.T
    bias = [0.02, -0.01, 0.03, 0.0]
    be = AnalogModelBackend.from_error_model(_model(tmp_path, cov, bias), seed=11)
    qp = saturation_qp_example()
    exact = AnalogModelBackend(ranges=[10, 10, 10], sigma_pct=0.0).solve(qp).x
    errs = np.array([be.solve(qp).x[:3] - exact[:3] for _ in range(4000)])
    C = cov[:3, :3]
    sd = np.sqrt(np.diag(C))
    # sample mean within 4 standard errors, sample covariance within 10 % of each variance / correlation
    assert np.all(np.abs(errs.mean(0) - bias[:3]) < 4 * sd / np.sqrt(len(errs)))
    S = np.cov(errs.T)
    assert np.allclose(np.diag(S), np.diag(C), rtol=0.1)
    corr_model = C / np.outer(sd, sd)
    corr_meas = S / np.outer(np.sqrt(np.diag(S)), np.sqrt(np.diag(S)))
    assert np.allclose(corr_meas, corr_model, atol=0.06)
    assert be.latency_s == pytest.approx(3e-4)
    assert be.describe()["error_model"] == str(tmp_path / "error_model.json")


def test_bad_covariance_and_outputs_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="positive semidefinite"):
        AnalogModelBackend(ranges=[1, 1, 1], cov=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(InputError, match="3x3"):
        AnalogModelBackend(ranges=[1, 1, 1], cov=np.eye(2))
    path = _model(tmp_path, np.eye(4) * 1e-4, [0, 0, 0, 0])
    with pytest.raises(InputError, match="outputs"):
        AnalogModelBackend.from_error_model(path, outputs=(0, 1, 7))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "nope"}))
    with pytest.raises(InputError):
        AnalogModelBackend.from_error_model(bad)


def test_mav_cli_flies_with_an_error_model(tmp_path):
    from circuitqp.cli import main
    path = _model(tmp_path, np.eye(4) * 0.01, [0.0, 0.0, 0.05, 0.0], p95=2e-4)
    out = tmp_path / "run"
    rc = main(["mav", "--rate", "1000", "--backend", "analog-model", "--error-model", str(path), "--out", str(out),
               "--duration", "0.5", "--log-every", "10"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["backend"]["error_model"] == str(path) and s["backend"]["latency_s"] == pytest.approx(2e-4)
    rc = main(["mav", "--rate", "100", "--backend", "digital", "--error-model", str(path), "--out",
               str(tmp_path / "y")])
    assert rc == 2 and not (tmp_path / "y").exists()
