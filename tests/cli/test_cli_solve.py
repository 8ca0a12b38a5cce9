"""``circuitqp solve``: the answer with its certificate, the reference, exit codes."""
import json

import numpy as np
import pytest

from circuitqp.cli import main
from circuitqp.io import load_problem
from circuitqp.reference import solve_reference

from helpers_cli import GOOD, write


@pytest.mark.parametrize("engine", ["ideal", "ngspice"])
def test_solve_json_carries_the_certificate(tmp_path, capsys, engine):
    prob = write(tmp_path, "p.json", GOOD)
    rc = main(["solve", prob, "--engine", engine, "--json"])
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    ref = solve_reference(load_problem(prob))
    assert np.allclose(out["reference"]["x"], ref.x)
    assert out["max_abs_error"] == pytest.approx(np.max(np.abs(np.array(out["x"]) - ref.x)))
    cert = out["certificate"]
    assert {"ok", "primal_infeasibility", "stationarity", "complementarity", "rel_error", "failures"} <= set(cert)
    # exit code and certificate agree: 0 with a passing one, 4 naming the failed condition otherwise
    assert rc == (0 if cert["ok"] else 4), cap.err
    assert ("answer failed its certificate" in cap.err) == (not cert["ok"])
    assert all(f["condition"] in cap.err for f in cert["failures"][:1])
    assert cert["rel_error"] is not None and cert["rel_error"] >= 0


def test_ideal_engine_is_exact_and_certified(tmp_path, capsys):
    prob = write(tmp_path, "p.json", GOOD)
    assert main(["solve", prob, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["max_abs_error"] < 1e-9 and out["certificate"]["ok"] and out["certificate"]["failures"] == []


def test_text_output_names_the_certificate(tmp_path, capsys):
    prob = write(tmp_path, "p.json", GOOD)
    assert main(["solve", prob]) == 0
    assert "certificate: ok" in capsys.readouterr().out


@pytest.mark.parametrize("value", ["0", "nan", "-1", "inf", "soon"])
def test_bad_timeout_exit_2_before_any_work(tmp_path, capsys, value):
    prob = write(tmp_path, "p.json", GOOD)
    assert main(["solve", prob, "--engine", "ngspice", "--timeout", value]) == 2
    cap = capsys.readouterr()
    assert "--timeout" in cap.err and cap.out == ""


def test_paper_hessian_answer_fails_its_certificate_exit_4(tmp_path, capsys):
    """The paper Hessian's O(1/d) error is not excused: the answer is printed but the command exits 4 and says
    which condition failed where (never a wrong number with exit 0)."""
    prob = write(tmp_path, "p.json", GOOD)
    assert main(["solve", prob, "--hessian", "paper", "--json"]) == 4
    cap = capsys.readouterr()
    cert = json.loads(cap.out)["certificate"]
    assert not cert["ok"] and cert["failures"]
    f = cert["failures"][0]
    assert f"answer failed its certificate: {f['condition']} at {f['where']}" in cap.err
