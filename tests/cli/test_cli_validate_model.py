"""``circuitqp validate-model``: bad options exit 2 before any work and write nothing; a small run equals the
library call (circuitqp.control.validate.validate_model) and writes its folder all at once."""
import json

import pytest

from circuitqp.cli import main
from circuitqp.control.validate import validate_model

from helpers_cli import tree


def _same(a, b) -> bool:
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


@pytest.mark.parametrize("argv", [
    ["--boards", "1"],                                   # need >= 2 (leave-one-out)
    ["--boards", "x"],
    ["--boards", "2", "--duration", "0.1"],             # too few steps for the lag-100 autocorrelation
    ["--boards", "2", "--duration", "nan"],
    ["--boards", "2", "--rate", "0"],
    ["--boards", "2", "--seed", "-3"],
    ["--boards", "2", "--scheduler", "cluster"],
    ["--boards", "2", "--workers", "0"],
])
def test_bad_options_exit_2_and_write_nothing(tmp_path, capsys, argv):
    out = tmp_path / "v"
    before = tree(tmp_path)
    assert main(["validate-model", "--out", str(out)] + argv) == 2
    assert "error" in capsys.readouterr().err
    assert tree(tmp_path) == before


def test_bad_error_model_and_output_targets_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "nope"}))
    f = tmp_path / "file"
    f.write_text("x")
    before = tree(tmp_path)
    base = ["validate-model", "--boards", "2", "--duration", "0.25"]
    assert main(base + ["--out", str(tmp_path / "o"), "--error-model", str(tmp_path / "missing.json")]) == 2
    assert main(base + ["--out", str(tmp_path / "o"), "--error-model", str(bad)]) == 2
    assert "format" in capsys.readouterr().err
    assert main(base + ["--out", str(f)]) == 2
    assert main(base + ["--out", str(tmp_path / "o"), "--cache", str(f)]) == 2
    assert tree(tmp_path) == before


def test_cli_equals_the_library(tmp_path, capsys):
    out = tmp_path / "val"
    rc = main(["validate-model", "--boards", "2", "--seed", "1", "--duration", "0.25", "--scheduler", "inline",
               "--out", str(out)])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    s = json.loads((out / "summary.json").read_text())
    ref = validate_model(2, seed=1, duration=0.25, scheduler="inline")
    assert printed == {"boards": 2, "needed": ref["needed"], "ok": {k: v["ok"] for k, v in ref["comparison"].items()}}
    assert _same(s["comparison"], ref["comparison"])
    assert _same(s["per_board"], ref["per_board"])
    assert s["command"].startswith("circuitqp validate-model --boards 2 --seed 1 --duration 0.25")
    assert sorted(p.name for p in out.iterdir()) == ["barrier_margin.png", "error_model.json", "report.md",
                                                   "summary.json"]
    assert (out / "barrier_margin.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
