"""``circuitqp kicad``: board netlist + BOM + summary written together; bad targets and options -> exit 2, no
file written."""
import json

import pytest
import sexpdata

from circuitqp.cli import main

from helpers_cli import GOOD, tree, write


def _components(text: str) -> int:
    t = sexpdata.loads(text)
    comps = next(x for x in t if isinstance(x, list) and x and str(x[0]) == "components")
    return sum(1 for c in comps[1:] if isinstance(c, list) and str(c[0]) == "comp")


def test_kicad_from_a_problem_writes_all_three(tmp_path, capsys):
    prob = write(tmp_path, "p.json", GOOD)
    net, bomf, sj = tmp_path / "b.net", tmp_path / "b.csv", tmp_path / "s.json"
    rc = main(["kicad", prob, "-o", str(net), "--series", "E192", "--bom", str(bomf), "--summary", str(sj)])
    assert rc == 0
    summ = json.loads(sj.read_text())
    assert summ["series"] == "E192" and summ["qp_error"]["status"] == "ok"
    assert "QP error of the snapped circuit" in capsys.readouterr().out
    assert _components(net.read_text()) == summ["parts"]
    assert len(bomf.read_text().strip().splitlines()) == summ["bom_lines"] + 1     # header + one per line


def test_kicad_from_a_synth_deck_uses_the_one_spice_reader(tmp_path, capsys):
    """A deck written by ``synth`` (with its readout map) gives the same board as the problem file."""
    prob = write(tmp_path, "p.json", GOOD)
    assert main(["synth", prob, "-o", str(tmp_path / "d.cir")]) == 0
    assert main(["kicad", prob, "-o", str(tmp_path / "a.net"), "--json", "--no-solve"]) == 0
    a = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert main(["kicad", str(tmp_path / "d.cir"), "-o", str(tmp_path / "b.net"), "--json", "--no-solve"]) == 0
    b = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert a["parts"] == b["parts"] and a["by_kind"] == b["by_kind"] and a["bom_lines"] == b["bom_lines"]
    assert a["adc"]["channels"] == b["adc"]["channels"] > 0


def test_bom_into_a_directory_exit_2_no_net(tmp_path, capsys):
    """issue 10 item 5: ``kicad --bom DIR`` used to exit 1 and leave the .net behind."""
    prob = write(tmp_path, "p.json", GOOD)
    (tmp_path / "bomdir").mkdir()
    before = tree(tmp_path)
    assert main(["kicad", prob, "-o", str(tmp_path / "b.net"), "--bom", str(tmp_path / "bomdir")]) == 2
    err = capsys.readouterr().err
    assert "--bom" in err and "is a directory" in err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("argv, needle", [
    (["--summary", "SAME"], "the same file as -o"),
    (["--footprint", "diode="], "MissingFootprintError"),
    (["--footprint", "nonsense"], "--footprint"),
    (["--nic-ratio", "0"], "--nic-ratio"),
    (["--max-snap-error", "nan"], "--max-snap-error"),
    (["--tolerance", "-0.01"], "--tolerance"),
    (["--series", "E13"], "E13"),
    (["--r-min", "-5"], "--r-min"),
])
def test_bad_options_exit_2_nothing_written(tmp_path, capsys, argv, needle):
    prob = write(tmp_path, "p.json", GOOD)
    net = str(tmp_path / "c.net")
    argv = [net if a == "SAME" else a for a in argv]
    before = tree(tmp_path)
    assert main(["kicad", prob, "-o", net] + argv) == 2
    assert needle in capsys.readouterr().err
    assert tree(tmp_path) == before


def test_missing_problem_exit_2(tmp_path, capsys):
    assert main(["kicad", str(tmp_path / "nope.cir"), "-o", str(tmp_path / "c.net")]) == 2
    assert "nope.cir" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
