"""``circuitqp sweep`` and ``circuitqp montecarlo`` (formerly ``python -m`` mains inside the domain packages)."""
import json

import pytest

from circuitqp.cli import main

from helpers_cli import GOOD, tree, write


def test_sweep_inline_writes_json_and_png(tmp_path, capsys):
    out = tmp_path / "sw"
    assert main(["sweep", "--rates", "500", "--sigmas", "0", "--seeds", "1", "--duration", "0.2",
                 "--scheduler", "inline", "--out", str(out)]) == 0
    d = json.loads((out / "sweep.json").read_text())
    assert d["rates_hz"] == [500.0] and d["sigmas_pct"] == [0.0] and len(d["records"]) == 1
    assert d["records"][0]["status"] == "ok"       # 500 Hz leaves room for the hybrid budget
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert "collision rate" in capsys.readouterr().out


@pytest.mark.parametrize("argv, needle", [
    (["--rates", "-5"], "--rates"), (["--rates", "fast"], "--rates"), (["--sigmas", "nan"], "--sigmas"),
    (["--seeds", "0"], "--seeds"), (["--workers", "0"], "--workers"), (["--delay", "-1"], "--delay"),
    (["--duration", "0"], "--duration"),
])
def test_sweep_bad_options_exit_2(tmp_path, capsys, argv, needle):
    assert main(["sweep", "--scheduler", "inline", "--out", str(tmp_path / "sw")] + argv) == 2
    assert needle in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_sweep_out_is_a_file_exit_2(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("x")
    assert main(["sweep", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err and f.read_text() == "x"


def test_montecarlo_inline_and_resume(tmp_path, capsys):
    prob = write(tmp_path, "p.json", GOOD)
    out = tmp_path / "mc.jsonl"
    argv = ["montecarlo", prob, "--samples", "4", "--out", str(out), "--scheduler", "inline", "--no-progress",
            "--var", '{"name": "resistor_tol", "tol_pct": 1}']
    assert main(argv) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["samples"] == 4 and first["new"] == 4
    assert len(out.read_text().splitlines()) == 5          # header + 4 samples
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["new"] == 0   # resumed: nothing to do


@pytest.mark.parametrize("argv, needle", [
    (["--var", "{not json"], "--var"), (["--samples", "0"], "--samples"), (["--chunk", "-1"], "--chunk"),
    (["--input-spread", "-0.1"], "--input-spread"), (["--var", '{"name": "nope"}'], "nope"),
])
def test_montecarlo_bad_options_exit_2(tmp_path, capsys, argv, needle):
    prob = write(tmp_path, "p.json", GOOD)
    before = tree(tmp_path)
    assert main(["montecarlo", prob, "--out", str(tmp_path / "mc.jsonl"), "--scheduler", "inline",
                 "--samples", "4"] + argv) == 2
    assert needle in capsys.readouterr().err
    assert tree(tmp_path) == before
