"""Error budget by source in ``circuitqp report``: every source alone (all others off), then all together; the
"all" row is consistent with the single sources where they are independent, and a zeroed source contributes
nothing."""
import json

import numpy as np
import pytest

from circuitqp.analysis.report import ReportError, budget_sources, report, ReportConfig

from analysis_common import MAV as MAV_QP_FILE

FAST = dict(scheduler="inline", no_progress=True, settling_samples=0, tolerances="1,2", digipot_bits="6,8")
#: Independent sources (the NIC source is left out: its set resistors are trimmed to the realized stars, so it
#: compensates part of the resistor error and the two do not add).
INDEPENDENT = "resistor tolerance,DAC quantization,ADC quantization"
#: Stated factor: for independent sources the noise mean squares add, all^2 / sum within [1/F, F].
F = 1.5


def _rows(s):
    return {r["source"]: r for r in s["error_budget"]["rows"]}


def test_all_row_adds_up_for_independent_sources(tmp_path):
    s = report(MAV_QP_FILE, str(tmp_path / "rep"), samples=24, budget_sources=INDEPENDENT, **FAST)
    rows = _rows(s)
    assert set(rows) == {*INDEPENDENT.split(","), "all (dc)"}
    rng = np.asarray(json.loads((tmp_path / "rep" / "error_model.json").read_text())["out_range"], float)
    fin = np.isfinite(rng) & (rng > 0)
    noise = lambda r: np.asarray(r["noise_per_output"])[fin] / rng[fin]
    bias = lambda r: np.asarray(r["bias_per_output"])[fin] / rng[fin]
    singles = [rows[k] for k in INDEPENDENT.split(",")]
    sum_ms = np.mean(sum(noise(r) ** 2 for r in singles))
    all_ms = np.mean(noise(rows["all (dc)"]) ** 2)
    c = s["error_budget"]["consistency"]["dc"]
    assert c["noise_ratio"] == pytest.approx(all_ms / sum_ms, rel=1e-9)
    assert 1 / F <= c["noise_ratio"] <= F
    # biases add per output: the residual is small against the total bias and noise of the "all" row
    resid = np.sqrt(np.mean((bias(rows["all (dc)"]) - sum(bias(r) for r in singles)) ** 2)) * 100
    assert c["bias_residual_pct"] == pytest.approx(resid, rel=1e-9)
    assert c["bias_residual_pct"] <= 0.2 * rows["all (dc)"]["rms_error_pct_range"]
    # and the markdown carries the table
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "## Error budget by source" in md and "| resistor tolerance | dc |" in md


def test_zeroed_source_gives_zero_and_every_source_is_run(tmp_path):
    s = report(MAV_QP_FILE, str(tmp_path / "rep0"), samples=8, tolerance=0.0, **FAST)
    rows = _rows(s)
    a = ReportConfig(problem=MAV_QP_FILE, out="x", settling_samples=0)
    from circuitqp.analysis.montecarlo import prepare
    from circuitqp.analysis.report import digipot_rows
    from circuitqp.io import load_problem
    nl = prepare(load_problem(MAV_QP_FILE)).netlist
    assert set(rows) == {n for n, _, _ in budget_sources(a, nl, digipot_rows(nl))}
    r0 = rows["resistor tolerance"]
    assert r0["evaluated"] == r0["samples"] > 0
    assert r0["rms_error_pct_range"] < 1e-9
    # the other sources are not zero: the budget tells them apart
    assert rows["NIC mismatch and margin"]["rms_error_pct_range"] > 1e3 * max(r0["rms_error_pct_range"], 1e-15)
    assert s["error_budget"]["rows"] == json.loads((tmp_path / "rep0" / "summary.json").read_text())[
        "error_budget"]["rows"]


def test_unknown_budget_source_is_refused_before_work(tmp_path):
    out = tmp_path / "bad"
    with pytest.raises(ReportError, match="budget-sources"):
        report(MAV_QP_FILE, str(out), samples=8, budget_sources="resistor tolerance,flux capacitor", **FAST)
    assert not out.exists()
    with pytest.raises(ReportError, match="budget-digipot-bits"):
        report(MAV_QP_FILE, str(out), samples=8, budget_digipot_bits=0, **FAST)
