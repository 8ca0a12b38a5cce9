"""Monte Carlo on dask.distributed: 1,000 MAV samples on a 2-worker LocalCluster, kill-and-resume, scheduler errors."""
import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from circuitqp.analysis.montecarlo import (ResumeMismatchError, SchedulerError, SweepError, evaluate_sample,
                                           read_results, run_sweep)

from analysis_common import MAV, MAV_VARS, ROOT


def _same(a, b):
    assert a["index"] == b["index"] and a["seed"] == b["seed"] and a["spawn_key"] == b["spawn_key"]
    assert a["ok"] == b["ok"] and a["active"] == b["active"]
    if a["ok"]:
        np.testing.assert_allclose(a["x"], b["x"], rtol=1e-12, atol=1e-15)


def test_mav_1000_samples_local_cluster(mav_problem, tmp_path):
    out = tmp_path / "mav.jsonl"
    res = run_sweep(mav_problem, MAV_VARS, 1000, str(out), seed=1, n_workers=2, progress=False)
    header, recs = read_results(str(out))
    assert sorted(recs) == list(range(1000)) and res.new == 1000
    with open(out) as fh:
        assert sum(1 for _ in fh) == 1001            # header + each sample exactly once
    assert header["config"]["variations"][0]["name"] == "resistor_tol"
    for i in (0, 517, 999):                           # every sample re-runs alone from its recorded seed
        _same(recs[i], evaluate_sample(mav_problem, MAV_VARS, recs[i]["seed"], i))
    E = res.errors()
    assert E.shape == (1000, mav_problem.x_ref.size)
    # the errors are real: nonzero spread, far below the output range
    assert np.all(E[:, :3].std(axis=0) > 0)
    assert np.all(np.abs(E[:, :3]).max(axis=0) < 0.1 * mav_problem.out_range[:3])
    # running again resumes: nothing new
    assert run_sweep(mav_problem, MAV_VARS, 1000, str(out), seed=1, n_workers=2, progress=False).new == 0


def test_kill_midway_and_resume(mav_problem, tmp_path):
    n = 1500
    out = tmp_path / "killed.jsonl"
    cmd = [sys.executable, "-m", "circuitqp.cli", "montecarlo", MAV, "--samples", str(n), "--out", str(out),
           "--workers", "1", "--chunk", "5", "--seed", "3", "--no-progress"] + \
          sum((["--var", json.dumps(v)] for v in MAV_VARS), [])
    proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        lines = 0
        while time.monotonic() < deadline and proc.poll() is None:
            if out.exists():
                lines = out.read_bytes().count(b"\n")
                if lines > 100:
                    break
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)   # the sweep and its dask workers (own session)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the sweep finished before it could be killed"
    _, partial = read_results(str(out))
    assert 0 < len(partial) < n
    res = run_sweep(mav_problem, MAV_VARS, n, str(out), seed=3, scheduler="inline", progress=False)
    assert res.new == n - len(partial)
    idx = [json.loads(line)["index"] for line in out.read_text().splitlines()[1:]]
    assert sorted(idx) == list(range(n))              # every sample exactly once
    ref = run_sweep(mav_problem, MAV_VARS, n, str(tmp_path / "whole.jsonl"), seed=3, scheduler="inline",
                    progress=False)
    for a, b in zip(res.records, ref.records):
        _same(a, b)


def test_torn_last_line_is_repaired(mav_problem, tmp_path):
    out = tmp_path / "torn.jsonl"
    run_sweep(mav_problem, MAV_VARS, 10, str(out), scheduler="inline", progress=False)
    text = out.read_text().splitlines(keepends=True)
    out.write_text("".join(text[:-3]) + text[-3][:25])       # lose two samples, tear a third
    res = run_sweep(mav_problem, MAV_VARS, 10, str(out), scheduler="inline", progress=False)
    assert res.new == 3
    assert sorted(json.loads(s)["index"] for s in out.read_text().splitlines()[1:]) == list(range(10))


def test_resume_with_other_config_refused(mav_problem, tmp_path):
    out = tmp_path / "a.jsonl"
    run_sweep(mav_problem, MAV_VARS, 5, str(out), scheduler="inline", progress=False)
    with pytest.raises(ResumeMismatchError, match="another configuration"):
        run_sweep(mav_problem, MAV_VARS, 5, str(out), seed=9, scheduler="inline", progress=False)


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_unreachable_scheduler_fails_before_work(mav_problem, tmp_path):
    out = tmp_path / "x.jsonl"
    with pytest.raises(SchedulerError, match="cannot reach the dask scheduler"):
        run_sweep(mav_problem, MAV_VARS, 10, str(out), scheduler=f"tcp://127.0.0.1:{_free_port()}", timeout=1.0,
                  progress=False)
    assert not out.exists()


@pytest.mark.parametrize("kw, exc, words", [
    ({"scheduler": "not an address"}, SchedulerError, "not an address"),
    ({"samples": 0}, SweepError, "samples 0"),
    ({"seed": -1}, SweepError, "seed -1"),
    ({"chunk": 0}, SweepError, "chunk 0"),
])
def test_bad_sweep_input(mav_problem, tmp_path, kw, exc, words):
    args = {"samples": 10, "scheduler": "inline", **kw}
    out = tmp_path / "y.jsonl"
    with pytest.raises(exc, match=words):
        run_sweep(mav_problem, MAV_VARS, out=str(out), progress=False, **args)
    assert not out.exists()
