"""`circuitqp report`: files, summary keys and computed settling / stability fields on a small in-process run;
the dynamic evaluation switched off says so; bad input exits 2 before work."""
import json

import numpy as np

from circuitqp.cli import main

from analysis_common import MAV

SMALL = ["--scheduler", "inline", "--no-progress", "--tolerances", "0.5,1,2", "--digipot-bits", "6,8,10",
         "--coupling-pf", "1,5,10", "--parts", "TLV9062,OPA2365", "--step", "0.1"]


def test_report_writes_summary_model_and_plots(tmp_path):
    out = tmp_path / "rep"
    assert main(["report", MAV, "--samples", "24", "--settling-samples", "2", "--out", str(out)] + SMALL) == 0
    s = json.loads((out / "summary.json").read_text())
    for k in ("rms_error", "rms_error_pct_range", "settling_time_s", "stable_fraction", "samples", "error_model"):
        assert k in s
    assert s["samples"] == 24 and s["rms_error"] > 0 and not s["dynamic_off"]
    # settling and stability are computed from the first 2 samples' records
    recs = [json.loads(line) for line in (out / "samples.jsonl").read_text().splitlines()[1:]]
    dyn = sorted((r for r in recs if r.get("dynamic")), key=lambda r: r["index"])
    assert [r["index"] for r in dyn] == [0, 1]
    st = [r["settling_time_s"] for r in dyn if r["settling_time_s"] is not None]
    assert s["stable_fraction"] == sum(bool(r["stable"]) for r in dyn) / 2
    if st:
        assert s["settling_time_s"]["median"] == np.median(st) and s["settling_time_s"]["max"] == max(st)
        assert 0 < s["settling_time_s"]["median"] <= s["settling_time_s"]["p95"] <= s["settling_time_s"]["max"]
    assert len(s["coupling_sweep"]) == 3 and len(s["opamp_sweep"]) == 2
    for r in s["opamp_sweep"]:
        assert 0 <= r["stable_fraction"] <= 1
    assert s["cheapest_opamp"] in (None, "TLV9062", "OPA2365")
    assert (out / "report.md").read_text().startswith("# Accuracy report")
    assert "cheapest resistor tolerance" in (out / "report.md").read_text()
    for f in ("report.html", "error_hist.png", "settling_waveforms.png", "error_vs_tolerance.png",
              "error_vs_digipot_bits.png", "error_vs_coupling.png", "stability_fraction.png"):
        assert (out / f).exists(), f
    from circuitqp.analysis.errormodel import ErrorModel
    m = ErrorModel.load(s["error_model"])
    assert m.samples > 0 and set(m.laws) == {"tol_pct", "digipot_bits", "c_couple_pf"}
    assert m.settling_time_s == s["settling"]
    assert m.provenance["sweeps"]["main"]["config_hash"]


def test_report_dynamic_off_says_so(tmp_path):
    out = tmp_path / "off"
    assert main(["report", MAV, "--samples", "8", "--settling-samples", "0", "--out", str(out)] + SMALL) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["settling_time_s"] is None and s["stable_fraction"] is None and s["dynamic_off"]
    assert "switched off" in s["notes"] and s["coupling_sweep"] == [] and s["opamp_sweep"] == []


def test_report_bad_input(tmp_path, capsys):
    assert main(["report", MAV, "--samples", "2", "--out", str(tmp_path / "r"), "--scheduler", "inline"]) == 2
    assert main(["report", MAV, "--out", str(tmp_path / "r2"), "--scheduler", "nowhere at all"]) == 2
    assert main(["report", MAV, "--out", str(tmp_path / "r3"), "--parts", "LM358", "--scheduler", "inline"]) == 2
    assert main(["report", MAV, "--out", str(tmp_path / "r4"), "--gbw-spread", "-3", "--scheduler", "inline"]) == 2
    assert main(["report", MAV, "--out", str(tmp_path / "r5"), "--coupling-pf", "-1", "--scheduler", "inline"]) == 2
    for d in ("r2", "r3", "r4", "r5"):
        assert not (tmp_path / d / "summary.json").exists()
