"""``circuitqp report``: files, summary keys and computed settling / stability fields on a small in-process run;
the dynamic evaluation switched off says so; bad options and output targets exit 2 before any work."""
import json

import numpy as np
import pytest

from circuitqp.cli import main

from helpers_cli import MAV, tree

SMALL = ["--scheduler", "inline", "--no-progress", "--tolerances", "0.5,1,2", "--digipot-bits", "6,8,10",
         "--coupling-pf", "1,10", "--parts", "TLV9062,OPA2365", "--step", "0.1", "--no-error-budget"]


def _cheapest_part(rows, order, budget):
    """The report's rule, recomputed from its own table: the first part in ``order`` stable on every sample
    within the error budget."""
    ok = [r["part"] for r in rows if r["stable_fraction"] == 1.0 and r["rms_error_pct_range"] is not None
          and r["rms_error_pct_range"] <= budget]
    return next((p for p in order if p in ok), None)


def test_report_writes_summary_model_and_plots(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["report", MAV, "--samples", "24", "--settling-samples", "2", "--out", str(out)] + SMALL) == 0
    printed = json.loads(capsys.readouterr().out.splitlines()[-1])
    s = json.loads((out / "summary.json").read_text())
    assert printed == {k: s[k] for k in printed}
    for k in ("rms_error", "rms_error_pct_range", "settling_time_s", "stable_fraction", "samples", "error_model"):
        assert k in s
    assert s["samples"] == 24 and s["rms_error"] > 0 and not s["dynamic_off"]
    # settling and stability are computed from the first 2 samples' records
    recs = [json.loads(line) for line in (out / "samples.jsonl").read_text().splitlines()[1:]]
    dyn = sorted((r for r in recs if r.get("dynamic")), key=lambda r: r["index"])
    assert [r["index"] for r in dyn] == [0, 1]
    st = [r["settling_time_s"] for r in dyn if r["settling_time_s"] is not None]
    assert s["stable_fraction"] == sum(bool(r["stable"]) for r in dyn) / 2
    assert s["settling"]["count"] == len(st) and s["settling"]["evaluated"] == 2
    assert s["settling"]["median"] == (float(np.median(st)) if st else None)
    assert s["settling"]["max"] == (max(st) if st else None)
    assert s["settling"]["p95"] == (pytest.approx(float(np.quantile(st, 0.95))) if st else None)
    assert s["settling_time_s"] == {k: s["settling"][k] for k in ("median", "p95", "max")}
    assert all(v > 0 for v in st)
    # the certificate counts are the samples' own flags (circuitqp.certificate per Monte Carlo sample)
    c = s["certificates"]
    assert c["certified"] == sum(r.get("certified") is True for r in recs)
    assert c["failed_certificate"] == sum(r.get("certified") is False for r in recs)
    assert c["certified"] + c["failed_certificate"] + c["uncertified"] == s["samples"]
    assert [r["c_pf"] for r in s["coupling_sweep"]] == [1.0, 10.0] and len(s["opamp_sweep"]) == 2
    assert [r["part"] for r in s["opamp_sweep"]] == ["TLV9062", "OPA2365"]
    for r in s["opamp_sweep"]:
        assert 0 <= r["stable_fraction"] <= 1
    assert s["cheapest_opamp"] == _cheapest_part(s["opamp_sweep"], s["part_order"], s["budget_pct_range"])
    md = (out / "report.md").read_text()
    assert md.startswith("# Accuracy report") and "cheapest resistor tolerance" in md
    assert f"{c['certified']} certified, {c['failed_certificate']} failed" in md
    for f in ("report.html", "error_hist.png", "settling_waveforms.png", "error_vs_tolerance.png",
              "error_vs_digipot_bits.png", "error_vs_coupling.png", "stability_fraction.png"):
        assert (out / f).read_bytes()[:4] == b"\x89PNG" or f.endswith(".html"), f
    assert not [p.name for p in out.iterdir() if p.name.startswith(".tmp-")]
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


@pytest.mark.parametrize("argv, needle", [
    (["--samples", "2"], "--samples"),
    (["--scheduler", "nowhere at all"], "scheduler"),
    (["--parts", "LM358"], "LM358"),
    (["--gbw-spread", "-3"], "--gbw-spread"),
    (["--coupling-pf", "-1"], "--coupling-pf"),
    (["--workers", "0"], "--workers"),
    (["--budget", "0"], "--budget"),
    (["--tolerance", "nan"], "--tolerance"),
    (["--sample-phase", "1"], "--sample-phase"),
    (["--settling-samples", "30"], "--settling-samples"),
    (["--step", "soon"], "--step"),
    (["--design", "missing.cir"], "--design"),
    (["--budget-digipot-bits", "0"], "--budget-digipot-bits"),
    (["--budget-crosstalk-pf", "-1"], "--budget-crosstalk-pf"),
    (["--budget-sources", "flux capacitor"], "budget-sources"),
    (["--nic-design", "newest"], "--nic-design"),
])
def test_report_bad_options_exit_2_before_work(tmp_path, capsys, argv, needle):
    out = tmp_path / "r"
    assert main(["report", MAV, "--out", str(out), "--scheduler", "inline", "--samples", "8"] + argv) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_report_out_is_a_file_exit_2_unchanged(tmp_path, capsys):
    """issue 10 item 6: ``report --out FILE`` used to exit 1 with a raw OSError."""
    f = tmp_path / "r.txt"
    f.write_text("keep")
    before = tree(tmp_path)
    assert main(["report", MAV, "--out", str(f), "--scheduler", "inline"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "is a file" in err
    assert tree(tmp_path) == before


def test_report_error_budget_from_the_cli_is_the_library_table(tmp_path, capsys):
    """--budget-sources picks the rows; summary.json and report.md carry the same table."""
    out = tmp_path / "b"
    small = [a for a in SMALL if a != "--no-error-budget"]
    assert main(["report", MAV, "--samples", "8", "--settling-samples", "0", "--out", str(out),
                 "--budget-sources", "resistor tolerance,ADC quantization"] + small) == 0
    s = json.loads((out / "summary.json").read_text())
    rows = s["error_budget"]["rows"]
    assert [r["source"] for r in rows] == ["resistor tolerance", "ADC quantization", "all (dc)"]
    md = (out / "report.md").read_text()
    for r in rows:
        assert f"| {r['source']} | dc | {r['evaluated']}/{r['samples']} |" in md
    recs = [json.loads(line) for line in (out / "samples_budget_resistor_tolerance.jsonl").read_text()
            .splitlines()[1:]]
    E = np.array([r["err"] for r in recs if r["ok"]])
    assert rows[0]["rms_error"] == pytest.approx(float(np.sqrt(np.mean((E ** 2).mean(axis=0)))))


def test_nic_design_sets_part_margin_and_dynamic_config():
    """``--nic-design`` picks the op-amp, the DC sweep's NIC margin and the dynamic samples' NIC compensation and
    margins from :data:`NIC_DESIGNS`; explicit ``--part`` / ``--nic-margin`` still win (e.g. the old -0.01)."""
    from circuitqp.analysis.dynamic import DynamicConfig
    from circuitqp.analysis.report import NIC_DESIGNS, ReportConfig, _dyn
    from circuitqp.realize import PREVIOUS_REFERENCE, REFERENCE
    assert NIC_DESIGNS["reference"]["part"] == REFERENCE["part"]
    assert NIC_DESIGNS["reference"]["nic_comp"] == REFERENCE["nic_comp"]
    assert NIC_DESIGNS["previous"]["nic_comp"] == PREVIOUS_REFERENCE["nic_comp"]
    for name, d in NIC_DESIGNS.items():
        c = ReportConfig(problem=MAV, out="unused", nic_design=name)
        assert (c.part, c.nic_margin) == (d["part"], d["dc_margin"])
        cfg = DynamicConfig.from_json(_dyn(c, 2))
        assert (cfg.part, cfg.nic_comp, cfg.nic_margin) == (d["part"], d["nic_comp"], d["nic_margin"])
    c = ReportConfig(problem=MAV, out="unused", nic_design="reference", nic_margin=-0.01, part="OPA2365")
    assert (c.part, c.nic_margin) == ("OPA2365", -0.01)
    assert DynamicConfig.from_json(_dyn(c, 2)).nic_comp == "auto"
