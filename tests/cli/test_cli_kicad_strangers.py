"""``circuitqp kicad`` / ``report`` / ``montecarlo`` pointed at strangers' files: hostile file names (shell
metacharacters, quotes, line breaks, unicode, spreadsheet-formula prefixes) never reach the KiCad file, the
BOM or the report unescaped; every option is checked before the problem is read; the QP error is certified
against the QP; a board that would not work exits 4 with nothing written."""
import csv
import io
import json
import os
import re

import numpy as np
import pytest
import sexpdata

from circuitqp.cli import main
from circuitqp.io import load_problem
from circuitqp.reference import solve_reference
from circuitqp.testing import random_qp

from helpers_cli import GOOD, tree, write

HOSTILE_STEMS = [
    '=HYPERLINK("http:x","y")@SUM(1)',
    "-2+3+cmd|' \\C calc'!A0",          # safe_text keeps a leading '-': the title, never a BOM cell
    "q\n.control\nshell touch PWNED\n.endc\n",
    'ünïcødé $(touch PWNED) `id`; "quoted" <b>',
]
SAFE_TITLE = re.compile(r"circuitqp: [A-Za-z0-9_.+\- ]+")
FORMULA = ("=", "+", "-", "@", "\t", "\r")


def _dense(qp) -> dict:
    d = {"H": qp.H.toarray().tolist(), "f": qp.f.tolist(), "lb": qp.lb.tolist(), "ub": qp.ub.tolist()}
    if qp.p:
        d.update(A_ineq=qp.A_ineq.toarray().tolist(), b_ineq=qp.b_ineq.tolist())
    if qp.q:
        d.update(A_eq=qp.A_eq.toarray().tolist(), b_eq=qp.b_eq.tolist())
    return d


def _source(net_text: str) -> str:
    t = sexpdata.loads(net_text)
    design = next(x for x in t if isinstance(x, list) and str(x[0]) == "design")
    return next(x for x in design if isinstance(x, list) and str(x[0]) == "source")[1]


@pytest.mark.parametrize("stem", HOSTILE_STEMS, ids=range(len(HOSTILE_STEMS)))
def test_hostile_file_names_reach_nothing_unescaped(tmp_path, capsys, stem, monkeypatch):
    monkeypatch.chdir(tmp_path)
    prob = write(tmp_path, stem + ".json", GOOD)
    net, bomf, sj = tmp_path / "b.net", tmp_path / "b.csv", tmp_path / "s.json"
    assert main(["kicad", prob, "-o", str(net), "--bom", str(bomf), "--summary", str(sj)]) == 0
    text = net.read_text()
    assert SAFE_TITLE.fullmatch(_source(text))
    summ = json.loads(sj.read_text())
    assert re.fullmatch(r"[A-Za-z0-9_.+\- ]+", summ["title"]) and not summ["title"].startswith(FORMULA)
    rows = list(csv.reader(io.StringIO(bomf.read_text())))
    assert len(rows) == summ["bom_lines"] + 1
    assert not any(c.startswith(FORMULA) for r in rows for c in r)
    assert not (tmp_path / "PWNED").exists()
    out = capsys.readouterr().out
    assert "\n.control" not in out and "against the QP optimum" in out


def test_json_error_is_certified_and_recomputable(tmp_path, capsys):
    """The printed/JSON QP error against the QP optimum equals |x_snapped - x_ref| with x_ref from the
    reference solver run here; the unsnapped circuit passed its certificate."""
    qp = random_qp(np.random.default_rng(1), 2, 2, 1)
    prob = write(tmp_path, "eq.json", _dense(qp))
    assert main(["kicad", prob, "-o", str(tmp_path / "b.net"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out.splitlines()[-1])
    e = s["qp_error"]
    assert e["certified"] and e["ideal_certificate"]["ok"] and s["window"]["ok"]
    ref = solve_reference(load_problem(prob)).x
    x1 = np.asarray(e["x_snapped"])
    assert e["vs_reference"]["max_abs"] == pytest.approx(float(np.max(np.abs(x1 - ref))), rel=1e-6, abs=1e-9)
    assert e["max_abs"] == pytest.approx(float(np.max(np.abs(x1 - np.asarray(e["x_ideal"])))), rel=1e-9)


def test_deck_input_is_not_certified_and_says_so(tmp_path, capsys):
    prob = write(tmp_path, "p.json", GOOD)
    assert main(["synth", prob, "-o", str(tmp_path / "d.cir")]) == 0
    capsys.readouterr()
    assert main(["kicad", str(tmp_path / "d.cir"), "-o", str(tmp_path / "b.net")]) == 0
    out = capsys.readouterr().out
    assert "not certified" in out and "against the QP optimum" not in out


def test_foreign_readout_map_exit_2_names_the_node(tmp_path, capsys):
    """A deck whose readout map names a node the deck does not have (another circuit's map, or a node the
    reader renamed): exit 2, the node named, nothing written."""
    prob = write(tmp_path, "p.json", GOOD)
    deck = str(tmp_path / "d.cir")
    assert main(["synth", prob, "-o", deck]) == 0
    ro = json.loads((tmp_path / "d.readout.json").read_text())
    ro["nodes"][0] = "=evil"
    (tmp_path / "d.readout.json").write_text(json.dumps(ro))
    before = tree(tmp_path)
    assert main(["kicad", deck, "-o", str(tmp_path / "b.net"), "--bom", str(tmp_path / "b.csv")]) == 2
    assert "'=evil'" in capsys.readouterr().err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("argv, needle", [
    (["--series", "E13"], "E13"),
    (["--footprint", "resistr=Resistor_SMD:R_0805_2012Metric"], "unknown part class"),
    (["--footprint", "resistor=Lib:{n"], "placeholder"),
    (["--footprint", "connector=Lib:{n.__class__}"], "placeholder"),
    (["--footprint", "resistor=+Lib:X"], "Library:Footprint"),
    (["--nic-ratio", "0.47"], "--nic-ratio"),
    (["--tolerance", "1"], "--tolerance"),
    (["--max-snap-error", "2"], "--max-snap-error"),
])
def test_options_are_checked_before_the_problem_is_read(tmp_path, capsys, argv, needle):
    """The problem file is not even JSON: an error naming the option proves the option was checked first."""
    prob = write(tmp_path, "broken.json", "{not json")
    before = tree(tmp_path)
    assert main(["kicad", prob, "-o", str(tmp_path / "b.net")] + argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "broken.json" not in err and "Traceback" not in err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("data, argv, err", [
    (GOOD, ["--series", "E3"], "BoardWindowError"),                   # a conducting row beyond the rails
    (_dense(random_qp(np.random.default_rng(2), 2, 2, 1)), ["--series", "E6"], "SnappedCircuitError"),  # no DC
])
def test_a_board_that_would_not_work_exits_4_and_writes_nothing(tmp_path, capsys, data, argv, err):
    prob = write(tmp_path, "p.json", data)
    before = tree(tmp_path)
    assert main(["kicad", prob, "-o", str(tmp_path / "b.net"), "--bom", str(tmp_path / "b.csv")] + argv) == 4
    assert re.search(err, capsys.readouterr().err)
    assert tree(tmp_path) == before


def test_no_solve_writes_the_unchecked_board(tmp_path):
    prob = write(tmp_path, "p.json", GOOD)
    assert main(["kicad", prob, "-o", str(tmp_path / "b.net"), "--series", "E3", "--no-solve"]) == 0
    assert (tmp_path / "b.net").exists()


@pytest.mark.parametrize("make", [lambda: random_qp(np.random.default_rng(5), 5, 0, 0),
                                  lambda: random_qp(np.random.default_rng(1), 2, 2, 1)],
                         ids=["bound_only", "equality"])
def test_montecarlo_on_strangers_certifies_every_sample(tmp_path, capsys, make):
    prob = write(tmp_path, "q.json", _dense(make()))
    out = tmp_path / "mc.jsonl"
    assert main(["montecarlo", prob, "--samples", "3", "--out", str(out), "--scheduler", "inline",
                 "--no-progress", "--var", '{"name":"resistor_tol","tol_pct":0.1}']) == 0
    recs = [json.loads(ln) for ln in out.read_text().splitlines()]
    samples = [r for r in recs if r["type"] == "sample"]
    assert len(samples) == 3 and all(r["ok"] for r in samples)
    assert all(r["certified"] is True for r in samples)              # 0.1 % parts: within the 1e-2 tolerance
    assert json.loads(capsys.readouterr().out)["samples"] == 3


def _bound_only_5() -> object:
    """The 5-variable bound-only QP on which ``report`` failed with "singular DC matrix ... m4, c4, c14" (the
    board array's "as if conducting" headroom of x4 <= ub while -x4 <= -lb conducts); the sixth draw of one
    seeded stream."""
    rng = np.random.default_rng(1)
    for n, p, q in ((1, 0, 0), (2, 2, 1), (10, 5, 2), (50, 20, 3)):
        random_qp(rng, n, p, q)
    return random_qp(rng, 5, 0, 0)


def test_report_quotes_a_hostile_path_safely(tmp_path, monkeypatch):
    """Also a bound-only stranger: the report used to exit on a singular headroom matrix (see _bound_only_5)."""
    monkeypatch.chdir(tmp_path)
    stem = 'x`<img src=y onerror=alert(1)>$(touch PWNED)\n# heading'
    prob = write(tmp_path, stem + ".json", _dense(_bound_only_5()))
    out = tmp_path / "rep"
    assert main(["report", prob, "--samples", "4", "--settling-samples", "0", "--no-error-budget",
                 "--tolerances", "1", "--digipot-bits", "8", "--scheduler", "inline", "--no-progress",
                 "--out", str(out)]) == 0
    md = (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    cmd = [ln for ln in md.splitlines() if ln.startswith("Command: ")]
    assert len(cmd) == 1 and cmd[0].count("`") == 2 and "<" not in cmd[0]
    assert "\n# heading" not in md and "<img" not in page.replace('<img src="', "")
    assert not (tmp_path / "PWNED").exists() and not os.path.exists("PWNED")
    summ = json.loads((out / "summary.json").read_text())
    assert summ["samples"] == 4 and summ["dc_valid_fraction"] == 1.0


def test_two_runs_in_one_directory_leave_the_users_files_alone(tmp_path):
    """SKiDL opened ``<script>.log`` in the working directory with mode "w" at import and deleted it: a user's
    own ``__init__.log`` was truncated and removed, and two ``circuitqp kicad`` runs in one directory raced on it
    ("FileNotFoundError: __init__.log", seen with two runs in parallel). Two real processes at once, here."""
    import subprocess
    import sys
    exe = os.path.join(os.path.dirname(sys.executable), "circuitqp")
    prob = write(tmp_path, "p.json", GOOD)
    mine = {"__init__.log": "my notes\n", "skidl_REPL.log": "more notes\n", "circuitqp.erc": "x\n"}
    for k, v in mine.items():
        (tmp_path / k).write_text(v)
    procs = [subprocess.Popen([exe, "kicad", prob, "-o", f"b{i}.net", "--no-solve"], cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    res = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [r[1][-300:] for r in res]
    assert {k: (tmp_path / k).read_text() for k in mine} == mine
    assert sorted(os.listdir(tmp_path)) == sorted(list(mine) + ["p.json", "b0.net", "b1.net"])
