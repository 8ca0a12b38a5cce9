"""``circuitqp mav``: the run's files, bad options and output targets -> exit 2 with nothing written."""
import csv
import json
import os

import numpy as np
import pytest

from circuitqp.cli import main

from helpers_cli import tree


def test_mav_writes_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["mav", "--rate", "1000", "--backend", "analog-model", "--out", str(out), "--duration", "1.0",
               "--log-every", "5"])
    assert rc == 0
    short = json.loads(capsys.readouterr().out)
    names = set(os.listdir(out))
    assert {"trajectory.csv", "obstacles.csv", "summary.json", "path3d.png", "distance.png"} <= names
    with open(out / "trajectory.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {"t", "x", "y", "z", "vx", "vy", "vz"} <= set(rows[0])
    with open(out / "obstacles.csv") as fh:
        orows = list(csv.DictReader(fh))
    n_obst = len({o["k"] for o in orows})
    assert n_obst > 0 and len(orows) == n_obst * len(rows)
    # B column is eq. (18) at the logged position
    r0, o0 = rows[-1], [o for o in orows if float(o["t"]) == float(rows[-1]["t"])]
    p = np.array([float(r0[k]) for k in "xyz"])
    for o in o0:
        c = np.array([float(o[k]) for k in ("cx", "cy", "cz")])
        ax = np.array([float(o[k]) for k in "abc"])
        assert float(o["B"]) == pytest.approx(np.sum(((p - c) / ax) ** 2) - float(o["D"]) ** 2, rel=1e-6, abs=1e-6)
    s = json.loads((out / "summary.json").read_text())
    for k in ("collisions", "min_barrier", "tracking_rms_m", "qp", "wall_time_s", "real_time_factor",
              "total_wall_time_s"):
        assert k in s
    assert short["collisions"] == s["collisions"] and short["min_barrier"] == pytest.approx(s["min_barrier"])
    assert s["min_barrier"] == pytest.approx(min(float(o["B"]) for o in orows), abs=0.05)


@pytest.mark.parametrize("argv, needle", [
    (["--rate", "1000", "--backend", "digital"], "qp_cvxgen"),   # the digital budget (8.9 ms) cannot run at 1 kHz
    (["--rate", "-5", "--backend", "digital"], "--rate"),
    (["--rate", "nan", "--backend", "digital"], "--rate"),
    (["--rate", "100", "--backend", "nope"], "--backend"),
    (["--rate", "100", "--backend", "digital", "--duration", "-1"], "--duration"),
    (["--rate", "100", "--backend", "digital", "--log-every", "0"], "--log-every"),
    (["--rate", "100", "--backend", "digital", "--budget-ms", "-1"], "--budget-ms"),
    (["--rate", "100", "--backend", "analog-model", "--sigma-pct", "inf"], "--sigma-pct"),
    (["--rate", "100", "--backend", "digital", "--error-model", "nope.json"], "--error-model"),
    (["--rate", "100", "--backend", "analog-model", "--error-model", "nope.json"], "--error-model"),
    (["--rate", "100", "--backend", "analog-model", "--rounds", "-1"], "--rounds"),
    (["--rate", "100", "--backend", "analog-model", "--rounds", "1.5"], "--rounds"),
    (["--rate", "100", "--backend", "analog-model", "--rounds", "two"], "--rounds"),
    (["--rate", "100", "--backend", "digital", "--rounds", "1"], "--rounds"),
    (["--rate", "100", "--backend", "analog-ideal", "--rounds", "1"], "--rounds"),
    (["--rate", "100", "--backend", "analog-circuit", "--rounds", "1", "--boards", "2"], "--rounds"),
    (["--rate", "100", "--backend", "analog-model", "--rounds", "1", "--budget-ms", "1"], "--rounds"),
    # one round costs a DAC write + a settling window + an ADC read: 1.17 ms > the 1 ms period of 1 kHz
    (["--rate", "1000", "--backend", "analog-model", "--rounds", "1"], "round_settle"),
])
def test_bad_input_exit_2_nothing_written(tmp_path, argv, needle, capsys):
    rc = main(["mav"] + argv + ["--out", str(tmp_path / "x")])
    assert rc == 2
    assert not (tmp_path / "x").exists()
    err = capsys.readouterr().err
    assert "error" in err and needle in err, err


def test_out_is_a_file_exit_2_unchanged(tmp_path, capsys):
    """issue 10 item 6: ``mav --out FILE`` used to exit 1 with a raw OSError after flying."""
    f = tmp_path / "summary.txt"
    f.write_text("keep me")
    before = tree(tmp_path)
    assert main(["mav", "--rate", "100", "--backend", "digital", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "is a file" in err
    assert tree(tmp_path) == before


def test_mav_rounds_charged_and_reported(tmp_path, capsys):
    """``--rounds K``: the flight runs at a rate whose period holds the budget with K rounds, the summary states
    the budget (K x DAC + settling + ADC) and how many rounds were run and accepted."""
    from circuitqp.control.timing import TimingModel
    out = tmp_path / "run"
    rc = main(["mav", "--rate", "500", "--backend", "analog-model", "--rounds", "2", "--out", str(out),
               "--duration", "0.2", "--log-every", "10"])
    assert rc == 0
    short = json.loads(capsys.readouterr().out)
    s = json.loads((out / "summary.json").read_text())
    tm = TimingModel(n_obstacles=4, refine_rounds=2).hybrid()
    assert s["budget_breakdown_s"]["total"] == pytest.approx(tm["total"])
    assert s["budget_breakdown_s"]["round_settle"] == pytest.approx(2 * TimingModel().hybrid()["settle"])
    assert short["budget_ms"] == pytest.approx(tm["total"] * 1e3)
    r = s["rounds"]
    assert r["extra_rounds"] == 2 and r["steps"] == 100
    assert r["rounds_accepted"] + r["rounds_rejected"] == 2 * r["steps"]
    assert s["backend"]["rounds"]["extra_rounds"] == 2
