"""``circuitqp report`` defaults to ``--nic-design reference`` on the board array (op-amp swing, NIC headroom);
``previous`` keeps the default synthesis; the summary says which array was used."""
import json

import numpy as np

from circuitqp.cli import main

from helpers_cli import MAV


def test_default_is_the_reference_design_on_the_board_array():
    from circuitqp.analysis.report import MIN_NIC_HEADROOM, ReportConfig, check_config
    from circuitqp.cli.report import COMMAND
    import argparse
    p = argparse.ArgumentParser()
    COMMAND.add_arguments(p)
    args = p.parse_args([MAV, "--out", "unused"])
    assert args.nic_design == "reference" == ReportConfig(problem=MAV, out="unused").nic_design
    prob, _, _ = check_config(ReportConfig(problem=MAV, out="unused", settling_samples=0))
    arr = prob.meta["array"]
    assert arr["kind"] == "board" and arr["headroom_met"]
    assert min(arr["nic_headroom"].values()) >= MIN_NIC_HEADROOM
    # the DC-sweep reference is the board array's own operating point: the QP optimum
    assert np.allclose(prob.x_nominal, prob.x_ref, atol=1e-6)


def test_previous_design_keeps_the_default_synthesis():
    from circuitqp.analysis.report import ReportConfig, check_config
    from circuitqp.io import load_problem
    from circuitqp.synth import synthesize
    prob, _, _ = check_config(ReportConfig(problem=MAV, out="unused", nic_design="previous", settling_samples=0))
    assert prob.meta["array"] == {"kind": "default"}
    nl = synthesize(load_problem(MAV)).netlist
    assert [(c.name, c.value) for c in prob.netlist.components] == [(c.name, c.value) for c in nl.components]


def test_summary_names_the_design_and_array(tmp_path):
    out = tmp_path / "r"
    assert main(["report", MAV, "--samples", "8", "--settling-samples", "0", "--scheduler", "inline",
                 "--no-progress", "--no-error-budget", "--tolerances", "1,2", "--digipot-bits", "8,10",
                 "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["nic_design"] == "reference" and s["array"]["kind"] == "board"
    assert s["dc_valid_fraction"] == 1.0
    assert "--nic-design reference" in s["command"]
    assert f"NIC design {s['nic_design']}" in (out / "report.md").read_text()
