"""``circuitqp synth``: outputs, bad input -> exit 2 naming what and where, nothing written (all-or-nothing)."""
import json
import os

import pytest

from circuitqp.cli import main
from circuitqp.netlist.spice_reader import read_spice

from helpers_cli import GOOD, tree, write


def test_synth_writes_netlist_and_readout(tmp_path, capsys):
    prob = write(tmp_path, "p.json", GOOD)
    out = str(tmp_path / "out.cir")
    assert main(["synth", prob, "-o", out]) == 0
    line = capsys.readouterr().out.strip()
    assert "nodes" in line and "resistors" in line and "Hessian error" in line
    text = open(out).read()
    assert ".op" in text and text.rstrip().endswith(".end")
    ro = json.load(open(tmp_path / "out.readout.json"))
    assert {"nodes", "matrix", "offset"} <= set(ro)
    assert len(ro["matrix"]) == 2 and len(ro["matrix"][0]) == len(ro["nodes"])


def test_tran_card_with_engineering_suffixes(tmp_path):
    prob = write(tmp_path, "p.json", GOOD)
    out = tmp_path / "t.cir"
    assert main(["synth", prob, "-o", str(out), "--tran", "1u", "2m"]) == 0
    tr = [a for a in read_spice(str(out)).analyses if a.get("type") == "tran"]
    assert tr and tr[0]["step"] == pytest.approx(1e-6) and tr[0]["stop"] == pytest.approx(2e-3)


BAD = {
    "nonsquare": ({**GOOD, "H": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]}, "square"),
    "nonsymmetric": ({**GOOD, "H": [[2.0, 1.0], [0.0, 1.0]]}, "symmetric"),
    "not_pd": ({**GOOD, "H": [[1.0, 0.0], [0.0, -1.0]]}, "smallest eigenvalue -1"),
    "nan": ({**GOOD, "f": [float("nan"), 0.0]}, "NaN"),
    "inf_in_H": ({**GOOD, "H": [[float("inf"), 0.0], [0.0, 1.0]]}, "H[0,0]"),
    "inf_in_A": ({**GOOD, "A_ineq": [[1.0, float("inf")]]}, "A_ineq[0,1]"),
    "shape": ({**GOOD, "b_ineq": [0.5, 1.0]}, "b_ineq"),
    "infeasible": ({**GOOD, "A_ineq": [[1.0, 0.0], [-1.0, 0.0]], "b_ineq": [-0.5, -0.5]}, "infeasible"),
    "lb_gt_ub": ({**GOOD, "lb": [2.0, -1.0]}, "variable 0"),
    "zero_row": ({**GOOD, "A_ineq": [[0.0, 0.0]], "b_ineq": [-1.0]}, "row 0 is all zero"),
    "unknown_key": ({**GOOD, "Q": [1]}, "Q"),
    "range": ({**GOOD, "A_ineq": [[1.0, 1e-6]], "b_ineq": [0.5]}, "dynamic range"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_problem_exit_2_and_nothing_written(tmp_path, capsys, case):
    data, needle = BAD[case]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(data))
    assert main(["synth", str(p), "-o", str(tmp_path / "o.cir")]) == 2
    err = capsys.readouterr().err
    assert needle in err, err
    assert sorted(os.listdir(tmp_path)) == ["bad.json"]


#: bad options: argv after the problem -> text the message must contain (the option's name)
BAD_OPTIONS = {
    "tran_negative_step": (["--tran", "-1", "1"], "--tran"),
    "tran_step_above_stop": (["--tran", "1e-3", "1e-6"], "--tran"),
    "tran_nan": (["--tran", "nan", "1"], "--tran"),
    "tran_not_a_number": (["--tran", "fast", "1"], "--tran"),
    "r_min_zero": (["--r-min", "0"], "--r-min"),
    "r_max_inf": (["--r-max", "inf"], "--r-max"),
    "r_min_above_r_max": (["--r-min", "1meg", "--r-max", "10k"], "--r-min"),
    "rail_negative": (["--rail", "-2.5"], "--rail"),
    "regularize_negative": (["--regularize", "-1e-3"], "--regularize"),
    "kappa_nan": (["--kappa", "nan"], "--kappa"),
    "kappa_with_paper": (["--hessian", "paper", "--kappa", "1"], "--kappa"),
    "d_with_exact": (["--d", "10"], "--d"),
}


@pytest.mark.parametrize("case", sorted(BAD_OPTIONS))
def test_bad_option_exit_2_names_it_and_writes_nothing(tmp_path, capsys, case):
    argv, needle = BAD_OPTIONS[case]
    prob = write(tmp_path, "p.json", GOOD)
    assert main(["synth", prob, "-o", str(tmp_path / "o.cir")] + argv) == 2
    assert needle in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["p.json"]


def test_readout_target_is_a_directory_nothing_written(tmp_path, capsys):
    """issue 10 item 5: ``-o out.cir`` with out.readout.json a directory -> exit 2, no out.cir."""
    prob = write(tmp_path, "p.json", GOOD)
    (tmp_path / "out.readout.json").mkdir()
    before = tree(tmp_path)
    assert main(["synth", prob, "-o", str(tmp_path / "out.cir")]) == 2
    assert "out.readout.json" in capsys.readouterr().err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("target, needle", [("adir", "is a directory"), ("missing/o.cir", "does not exist"),
                                            ("afile/o.cir", "is a file")])
def test_output_targets_checked_up_front(tmp_path, capsys, target, needle):
    prob = write(tmp_path, "p.json", GOOD)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    before = tree(tmp_path)
    assert main(["synth", prob, "-o", str(tmp_path / target)]) == 2
    err = capsys.readouterr().err
    assert "-o" in err and needle in err, err
    assert tree(tmp_path) == before


def test_existing_outputs_are_replaced_together(tmp_path):
    prob = write(tmp_path, "p.json", GOOD)
    (tmp_path / "o.cir").write_text("old deck")
    (tmp_path / "o.readout.json").write_text("old readout")
    assert main(["synth", prob, "-o", str(tmp_path / "o.cir")]) == 0
    assert (tmp_path / "o.cir").read_text().rstrip().endswith(".end")
    assert "nodes" in json.loads((tmp_path / "o.readout.json").read_text())
    assert sorted(os.listdir(tmp_path)) == ["o.cir", "o.readout.json", "p.json"]   # no temporaries left


def test_regularize_allows_singular_hessian(tmp_path, capsys):
    p = write(tmp_path, "s.json", {**GOOD, "H": [[1.0, 0.0], [0.0, 0.0]]})
    assert main(["synth", p, "-o", str(tmp_path / "o.cir")]) == 2
    assert "smallest eigenvalue 0" in capsys.readouterr().err
    assert main(["synth", p, "-o", str(tmp_path / "o.cir"), "--regularize", "0.1"]) == 0


def test_range_limits_from_cli(tmp_path, capsys):
    p = write(tmp_path, "p.json", {**GOOD, "A_ineq": [[1.0, 0.01]]})
    assert main(["synth", p, "-o", str(tmp_path / "o.cir"), "--r-min", "1k", "--r-max", "10k"]) == 2
    assert "row 0 (A_ineq row 0)" in capsys.readouterr().err


def test_missing_file_and_unknown_suffix(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "nope.json"), "-o", str(tmp_path / "o.cir")]) == 2
    assert "nope.json" in capsys.readouterr().err
    (tmp_path / "x.txt").write_text("1")
    assert main(["synth", str(tmp_path / "x.txt"), "-o", str(tmp_path / "o.cir")]) == 2
    assert "x.txt" in capsys.readouterr().err
    assert not (tmp_path / "o.cir").exists()
