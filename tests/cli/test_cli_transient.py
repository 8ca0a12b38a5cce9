"""``circuitqp transient`` end to end (in process): both engines, exit 3 on an unstable circuit, exit 2 on bad
options, bad output targets and circuit-input faults (named), certificates of QP runs."""
import json
import os

import numpy as np
import pytest

from circuitqp.cli import main
from circuitqp.sim.metrics import settling_time

from helpers_cli import FAULTS, RC, tree, write

UNSTABLE = """negative resistor on a capacitor
V1 in 0 PULSE(0 1m 0 1n 1n 10u 20u)
R1 in a 1k
G1 a 0 a 0 -2m
C1 a 0 1n
.tran 1n 2u
.end
"""


def run(capsys, *argv):
    code = main(["transient", *argv])
    return code, capsys.readouterr()


@pytest.mark.parametrize("engine", ["native", "ngspice"])
def test_json_for_a_netlist(tmp_path, capsys, engine):
    p = write(tmp_path, "rc.cir", RC)
    code, out = run(capsys, p, "--engine", engine, "--json")
    assert code == 0
    d = json.loads(out.out)
    assert set(d) >= {"engine", "time", "nodes", "stable", "settling_time", "modes"}
    assert set(d["nodes"]) == {"in", "out"} and len(d["time"]) == len(d["nodes"]["out"]) == 501
    # the same settling metric on the exact RC response (tau = 1 us, 1 ns ramp), within two 10 ns grid steps
    t = np.array(d["time"])
    exact = settling_time(t, 1.0 - np.exp(-np.clip(t - 0.5e-9, 0.0, None) / 1e-6))
    assert d["stable"] is True and d["settling_time"] == pytest.approx(exact, abs=2e-8)
    assert d["engine"].startswith(engine)
    assert d["counters"].get("isolated") is (True if engine == "ngspice" else None)   # the killable worker


def test_unstable_netlist_exits_3_with_modes(tmp_path, capsys):
    p = write(tmp_path, "bad.cir", UNSTABLE)
    code, out = run(capsys, p, "--json")
    assert code == 3
    d = json.loads(out.out)
    assert d["stable"] is False and d["settling_time"] is None
    assert d["modes"] and d["modes"][0]["nets"] == ["a"] and d["modes"][0]["re"] > 0
    assert all(v is None or abs(v) < 1e4 for v in d["nodes"]["a"])


def test_qp_problem_input_plot_and_certificate(tmp_path, capsys):
    from circuitqp.control.qp_builder import saturation_qp_example
    from circuitqp.io import save_json
    prob = tmp_path / "sat.json"
    save_json(saturation_qp_example(), str(prob))
    png = tmp_path / "w.png"
    code, out = run(capsys, str(prob), "--realization", "ideal", "--plot", str(png), "--json", "--max-points", "50")
    d = json.loads(out.out)
    assert d["stable"] is True and len(d["time"]) <= 50
    cert = d["certificate"]
    assert code == (0 if cert["ok"] else 4)
    assert len(d["x"]) == 3 and cert["meta"]["engine"] == "transient"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, out = run(capsys, str(prob), "--realization", "ideal")
    assert "final x" in out.out


def test_bad_tran_card_exits_2(tmp_path, capsys):
    p = write(tmp_path, "bad.cir", RC.replace(".tran 10n 5u", ".tran 0 5u"))
    code, out = run(capsys, p)
    assert code == 2 and "step" in out.err


@pytest.mark.parametrize("argv, needle", [
    (["--timeout", "0"], "--timeout"), (["--timeout", "nan"], "--timeout"), (["--timeout", "-3"], "--timeout"),
    (["--max-points", "-3"], "--max-points"), (["--max-points", "1.5"], "--max-points"),
    (["--step=-1n"], "--step: must be > 0 s"), (["--stop", "nan"], "--stop"),
    (["--step", "2u", "--stop", "1u"], "--step"), (["--c-row=-1p"], "--c-row: must be >= 0 F"), (["--part", "LM358"], "--part"), (["--engine", "hspice"], "--engine"),
])
def test_bad_options_exit_2_naming_the_option(tmp_path, capsys, argv, needle):
    p = write(tmp_path, "rc.cir", RC)
    code, out = run(capsys, p, "--engine", "ngspice", *argv) if argv[0] != "--engine" else run(capsys, p, *argv)
    assert code == 2 and needle in out.err and out.out == "", out.err


def test_missing_input_exit_2(tmp_path, capsys):
    code, out = run(capsys, str(tmp_path / "nope.cir"))
    assert code == 2 and "nope.cir" in out.err and "no such file" in out.err


def test_plot_into_a_directory_exit_2_nothing_written(tmp_path, capsys):
    """issue 10 item 6: ``--plot DIR`` used to write DIR.png."""
    p = write(tmp_path, "rc.cir", RC)
    (tmp_path / "plots").mkdir()
    before = tree(tmp_path)
    code, out = run(capsys, p, "--plot", str(tmp_path / "plots"))
    assert code == 2 and "--plot" in out.err and "is a directory" in out.err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("engine", ["native", "ngspice"])
@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_circuit_input_faults_exit_2_naming_the_nodes(tmp_path, capsys, fault, engine):
    deck, names = FAULTS[fault]
    p = write(tmp_path, f"{fault}.cir", deck)
    code, out = run(capsys, p, "--engine", engine)
    assert code == 2, out.err
    assert "SingularCircuitError" in out.err
    for n in names:
        assert n.lower() in out.err.lower(), (n, out.err)
    assert sorted(os.listdir(tmp_path)) == [f"{fault}.cir"]


def test_ngspice_over_its_timeout_is_killed_and_the_caller_survives(tmp_path, capsys):
    """issue 10 item 7: ngspice runs in the killable worker: over ``--timeout`` it is killed (exit 1, said so),
    this process goes on, and the next run gets a fresh worker."""
    long = write(tmp_path, "long.cir", RC.replace(".tran 10n 5u", ".tran 10n 40m"))
    code, out = run(capsys, long, "--engine", "ngspice", "--timeout", "0.5", "--json")
    assert code == 1 and "did not finish within 0.5 s" in out.err and out.out == ""
    code, out = run(capsys, write(tmp_path, "rc.cir", RC), "--engine", "ngspice", "--json")
    assert code == 0 and json.loads(out.out)["stable"] is True


def _mav_design():
    from circuitqp.control.qp_builder import mav_qp_example
    from circuitqp.synth import synthesize
    return synthesize(mav_qp_example())


def test_automatic_stop_covers_the_slowest_mode_and_settles():
    """step_circuit without a stop: at least the 2 ms default and AUTO_STOP_TIME_CONSTANTS time constants of the
    slowest mode of the settled circuit (its own eigen-analysis); the run settles inside it."""
    from circuitqp import simulate as S
    from circuitqp.sim.stability import analyze_netlist
    design = _mav_design()
    nl, step, stop = S.step_circuit(design, realization="opamp")
    meta = nl.meta["auto_stop"]
    # the settled circuit: every stepped row source held at the last value of its PWL ramp
    from circuitqp.realize import copy_netlist
    settled = copy_netlist(nl)
    for c in settled.by_role("rowsrc"):
        c.value, c.wave = c.wave[1][-1][1], None
    re = analyze_netlist(settled).modes[0]["re"]
    assert re < 0 and meta["slowest_mode"] == pytest.approx(re, rel=1e-6)
    assert stop == pytest.approx(max(S.DEFAULT_STOP["opamp"], S.AUTO_STOP_TIME_CONSTANTS / abs(re)), rel=1e-12)
    assert step == pytest.approx(stop / 1000)
    res = S.simulate(nl, step, stop)
    assert res.stable and res.settling_time is not None and res.settling_time < stop
    assert "auto_stop_extended_to_s" not in res.counters and res.counters["auto_stop_s"] == stop


def test_automatic_stop_is_extended_until_settled(monkeypatch):
    """An automatic stop that is too short (here: half a time constant of the slowest mode, 100 ns floor) is
    doubled until the run settles; the extended stop is stop * 2**k and the waveform reaches it."""
    from circuitqp import simulate as S
    monkeypatch.setattr(S, "AUTO_STOP_TIME_CONSTANTS", 0.5)
    monkeypatch.setitem(S.DEFAULT_STOP, "opamp", 1e-7)
    monkeypatch.setattr(S, "AUTO_STOP_EXTENSIONS", 6)
    nl, step, stop = S.step_circuit(_mav_design(), realization="opamp")
    tau = 1.0 / abs(nl.meta["auto_stop"]["slowest_mode"])
    assert stop == pytest.approx(max(1e-7, 0.5 * tau), rel=1e-12)
    res = S.simulate(nl, step, stop)
    ext = res.counters["auto_stop_extended_to_s"]
    k = np.log2(ext / stop)
    assert k >= 1 and abs(k - round(k)) < 1e-9
    assert res.stable and res.settling_time is not None and res.settling_time < ext
    assert res.time[-1] == pytest.approx(ext) and len(res.time) == 1001
