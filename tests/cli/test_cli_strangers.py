"""Strangers' problems (tests/data/problems) through every command, in-process through ``circuitqp.cli.main``:
``solve`` (one shot), ``solve --rounds K`` (refinement), ``synth``, ``transient`` (of the synthesized deck and of
the QP), ``solve --engine ngspice``. For every input the printed answer is certified and agrees with casadi daqp
and qpoases (x for a unique optimum, the objective otherwise), or the command exits with the code and the named
error the corpus MANIFEST says, never 1, and writes nothing. Plus the CLI contract on these inputs: options
validated before any work (engineering suffixes accepted), outputs all-or-nothing, hostile names inert."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from circuitqp.certificate import certify
from circuitqp.cli import main
from circuitqp.io import load_problem
from circuitqp.names import safe_text
from circuitqp.netlist.ir import Readout
from circuitqp.reference import solve_reference
from helpers_cli import tree

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CORPUS = os.path.join(ROOT, "tests", "data", "problems")
with open(os.path.join(CORPUS, "MANIFEST.json")) as _fh:
    MANIFEST = json.load(_fh)


def path(name):
    return os.path.join(CORPUS, name)


def cli(capsys, *args):
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def cases(mode):
    out = []
    for name, spec in sorted(MANIFEST.items()):
        known = spec.get("known", {}).get(mode)
        marks = [pytest.mark.xfail(strict=True, reason=known)] if known else []
        out.append(pytest.param(name, id=name, marks=marks))
    return out


def check_answer(name, x, tol):
    """x (n,) answers the problem in ``name``: an independent KKT certificate (estimated multipliers) at ``tol``
    and agreement with daqp and qpoases (x when the optimum is unique, the objective otherwise)."""
    qp = load_problem(path(name))
    x = np.asarray(x, float)
    cert = certify(qp, x, tol=tol)
    assert cert.ok, cert.message()
    for solver in ("daqp", "qpoases"):
        ref = solve_reference(qp, solver)
        if MANIFEST[name]["unique"]:
            err = float(np.max(np.abs(x - ref.x))) / max(1.0, float(np.max(np.abs(ref.x))))
            assert err <= tol, (solver, err)
        else:
            gap = abs(qp.objective(x) - ref.objective) / max(1.0, abs(ref.objective))
            assert gap <= tol, (solver, gap)


def check_refusal(want, rc, err, name):
    assert rc == want[0], err
    assert want[1] in err and "Traceback" not in err
    assert err.count("\n") == 1            # one line: what and where
    # where: the file, or for a property of the whole problem (infeasible, unbounded, nonconvex) the problem's name
    assert os.path.basename(name) in err or any(e in err for e in ("InfeasibleError", "UnboundedError",
                                                                   "NotPositiveDefiniteError"))


@pytest.mark.parametrize("name", cases("solve"))
def test_solve_certified_or_named_error(capsys, name):
    rc, out, err = cli(capsys, "solve", path(name), "--json")
    want = MANIFEST[name]["solve"]
    if want == "ok":
        assert rc == 0, err
        res = json.loads(out)
        assert res["certificate"]["ok"]
        check_answer(name, res["x"], 1e-6)
    else:
        check_refusal(want, rc, err, name)


@pytest.mark.parametrize("name", cases("rounds"))
def test_refinement_certified_or_named_error(capsys, name):
    rc, out, err = cli(capsys, "solve", path(name), "--rounds", "5", "--json")
    want = MANIFEST[name]["rounds"]
    if want == "ok":
        assert rc == 0, err
        res = json.loads(out)
        assert res["rounds"][-1]["certificate"]["ok"]
        check_answer(name, res["x"], 1e-6)
    else:
        check_refusal(want, rc, err, name)


@pytest.mark.parametrize("name", cases("solve"))
def test_synth_writes_the_deck_or_nothing(capsys, tmp_path, name):
    out = tmp_path / "out.cir"
    rc, _, err = cli(capsys, "synth", path(name), "-o", out)
    want = MANIFEST[name]["solve"]
    if want == "ok":
        assert rc == 0, err
        assert out.exists() and (tmp_path / "out.readout.json").exists()
    else:
        check_refusal(want, rc, err, name)
        assert tree(tmp_path) == {}


@pytest.mark.parametrize("name", ["ranged.qps", "bound_only.json", "osqp_keys.json", "quadprog_struct.mat"])
def test_synth_readout_carries_the_problem_it_answers(capsys, tmp_path, name):
    """OUT.readout.json holds the QP (sparse triplets, infinities, c0): a simulation of the deck can be certified
    against the problem, not only read out."""
    from circuitqp.io.json_io import problem_from_json
    assert cli(capsys, "synth", path(name), "-o", tmp_path / "o.cir")[0] == 0
    ro = json.loads((tmp_path / "o.readout.json").read_text())
    back, qp = problem_from_json(ro["problem"], "readout"), load_problem(path(name))
    for k in ("H", "A_ineq", "A_eq"):
        assert (getattr(back, k) != getattr(qp, k)).nnz == 0
    for k in ("f", "b_ineq", "b_eq", "lb", "ub"):
        assert np.array_equal(getattr(back, k), getattr(qp, k))
    assert back.c0 == qp.c0


TRANSIENT = ["quadprog_sparse.mat", "neg_lower.json", "ranged_fixed_spaces.mps"]


@pytest.mark.parametrize("name", TRANSIENT)
def test_transient_of_the_qp_is_certified(capsys, name):
    rc, out, err = cli(capsys, "transient", path(name), "--realization", "ideal", "--json", "--max-points", "2")
    assert rc == 0, err
    res = json.loads(out)
    assert res["stable"] and res["certificate"]["ok"]
    check_answer(name, res["x"], 1e-6)


@pytest.mark.parametrize("name, engine", [
    ("quadprog_sparse.mat", "native"),
    # the deck's row sources carry the Shockley drop trim for ngspice; the reader takes it off again (the readout
    # map's "diode_trim"), so the native engine's ideal diodes answer the QP (was 5e-5..3e-4 off, exit 0)
    ("neg_lower.json", "native"),
    ("ranged.qps", "native"),
    ("ranged.qps", "ngspice"),
])
def test_transient_of_the_synthesized_deck_reaches_the_optimum(capsys, tmp_path, name, engine):
    deck = tmp_path / "d.cir"
    assert cli(capsys, "synth", path(name), "-o", deck, "--tran", "10n", "20u")[0] == 0
    rc, out, err = cli(capsys, "transient", deck, "--engine", engine, "--json", "--max-points", "2")
    assert rc == 0, err
    res = json.loads(out)
    assert res["stable"] and res["certificate"]["ok"]
    assert res["check"]["ok"] is True
    assert res["check"]["checked_with"] == ("ngspice" if engine == "native" else "native")
    readout = Readout.from_json(json.loads((tmp_path / "d.readout.json").read_text()))
    x = readout.apply({k: v[-1] for k, v in res["nodes"].items() if v})
    check_answer(name, x, 1e-6)


@pytest.mark.parametrize("engine", ["native", "ngspice"])
def test_deck_answer_certified_against_the_stored_problem_flags_exactly_the_wrong_ones(capsys, tmp_path, engine):
    """circuitqp.cli._answer.certified_deck_answer (for `transient DECK`): the certificate from the problem synth
    stored in the readout passes exactly when the deck's final x is right (within the transient tolerance)."""
    from circuitqp.cli._answer import certified_deck_answer
    name = "ranged.qps"
    deck = tmp_path / "d.cir"
    assert cli(capsys, "synth", path(name), "-o", deck, "--tran", "10n", "20u")[0] == 0
    rc, out, err = cli(capsys, "transient", deck, "--engine", engine, "--json", "--max-points", "2")
    assert rc == 0, err
    volts = {k: v[-1] for k, v in json.loads(out)["nodes"].items() if v}
    x, cert = certified_deck_answer(str(tmp_path / "d.readout.json"), volts)
    ref = solve_reference(load_problem(path(name)), "qpoases").x
    err = float(np.max(np.abs(x - ref))) / max(1.0, float(np.max(np.abs(ref))))
    assert cert.ok == (err <= cert.tol["rel_error"]), (cert.message(), err)
    # a readout without the problem (an older deck): x, and no certificate claimed
    ro = json.loads((tmp_path / "d.readout.json").read_text())
    del ro["problem"]
    (tmp_path / "old.readout.json").write_text(json.dumps(ro))
    x_old, none = certified_deck_answer(str(tmp_path / "old.readout.json"), volts)
    assert none is None and np.array_equal(x_old, x)


@pytest.mark.parametrize("name", ["ranged_messy_crlf.mps", "osqp_coo.json", "quadprog_struct.mat"])
def test_ngspice_answer_is_certified(capsys, name):
    rc, out, err = cli(capsys, "solve", path(name), "--engine", "ngspice", "--json", "--timeout", "60")
    assert rc == 0, err
    res = json.loads(out)
    assert res["certificate"]["ok"]
    check_answer(name, res["x"], 1e-5)


@pytest.mark.parametrize("engine", ["ideal", "native"])
@pytest.mark.parametrize("name", ["lp_unique.json", "psd_singular.json"])
def test_one_shot_refuses_a_singular_h_on_every_engine_and_points_to_rounds(capsys, engine, name):
    rc, out, err = cli(capsys, "solve", path(name), "--engine", engine)
    assert rc == 2 and out == "" and "NotPositiveDefiniteError" in err and "--rounds K" in err


def test_exit_codes_through_the_script():
    """The exit-code path of a real process: 2 for a nonconvex problem, 4 for an answer that fails its
    certificate (the paper Hessian method's O(1/d) error), one stderr line, no traceback."""
    def run(*args):
        return subprocess.run([sys.executable, "-m", "circuitqp.cli", *args], capture_output=True, text=True,
                              timeout=300, cwd=ROOT)
    r = run("solve", path("nonconvex.qps"), "--rounds", "3")
    assert r.returncode == 2 and "NotPositiveDefiniteError: H is not convex" in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    r = run("solve", path("dense_h.json"), "--hessian", "paper")
    assert r.returncode == 4 and "CertificateError" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------------------------------- CLI contract
GOOD = path("ranged.qps")


@pytest.mark.parametrize("args, words", [
    (["synth", GOOD, "-o", "{d}/o.cir", "--rail", "0"], ["--rail", "> 0"]),
    (["synth", GOOD, "-o", "{d}/o.cir", "--r-min", "1meg", "--r-max", "10k"], ["--r-min", "--r-max"]),
    (["synth", GOOD, "-o", "{d}/o.cir", "--tran", "1u", "1n"], ["--tran", "STEP < STOP"]),
    (["synth", GOOD, "-o", "{d}/o.cir", "--regularize", "-1"], ["--regularize"]),
    (["synth", GOOD, "-o", "{d}/o.cir", "--kappa", "nan"], ["--kappa", "finite"]),
    (["synth", GOOD, "-o", "{d}/o.cir", "--r-min", "1x"], ["--r-min", "1x"]),
    (["solve", GOOD, "--rounds", "-1"], ["--rounds"]),
    (["solve", GOOD, "--rounds", "2", "--tolerance", "60"], ["--tolerance", "50"]),
    (["solve", GOOD, "--rounds", "2", "--rho", "inf"], ["--rho", "finite"]),
    (["solve", GOOD, "--rho", "1"], ["--rho", "--rounds"]),
    (["solve", GOOD, "--rounds", "2", "--regularize", "1e-3"], ["--regularize", "--rho"]),
    (["solve", GOOD, "--engine", "ngspice", "--timeout", "0"], ["--timeout", "> 0"]),
    (["solve", GOOD, "--engine", "spectre"], ["--engine", "spectre"]),
    (["solve", path("nope.qps")], ["nope.qps", "no such file"]),
    (["transient", GOOD, "--step", "2u", "--stop", "1u"], ["--step", "--stop"]),
])
def test_bad_options_refused_before_any_work(capsys, tmp_path, args, words):
    rc, out, err = cli(capsys, *[a.format(d=tmp_path) for a in args])
    assert rc == 2 and out == ""
    for w in words:
        assert w in err, (w, err)
    assert tree(tmp_path) == {}


def test_engineering_suffixes_where_values_are_read(capsys, tmp_path):
    out = tmp_path / "o.cir"
    rc, _, err = cli(capsys, "synth", GOOD, "-o", out, "--r-min", "1k", "--r-max", "1meg", "--rail", "2.5",
                     "--tran", "10n", "20u")
    assert rc == 0, err
    from circuitqp.netlist.spice_reader import read_spice
    r = [c.value for c in read_spice(str(out)).components if c.kind == "R"]
    assert r and min(r) >= 1e3 * (1 - 1e-9) and max(r) <= 1e6 * (1 + 1e-9)
    assert ".tran 1e-08 2e-05" in out.read_text().lower().replace("  ", " ")
    rc, res, err = cli(capsys, "solve", GOOD, "--rounds", "8", "--rho", "10m", "--json", "--timeout", "1.5k")
    assert rc == 0, err
    assert json.loads(res)["rho"] == pytest.approx(0.01, rel=1e-12)


def test_outputs_all_or_nothing(capsys, tmp_path):
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    (tmp_path / "o.readout.json").mkdir()
    before = tree(tmp_path)
    for target, words in ((tmp_path / "missing" / "o.cir", "does not exist"), (tmp_path / "adir", "is a directory"),
                          (tmp_path / "afile" / "o.cir", "is a file"), (tmp_path / "o.cir", "readout map")):
        rc, _, err = cli(capsys, "synth", GOOD, "-o", target)
        assert rc == 2 and "OutputPathError" in err and words in err, err
        assert tree(tmp_path) == before
    # a bad problem with a good output: nothing written either
    rc, _, err = cli(capsys, "synth", path("dup_entry.qps"), "-o", tmp_path / "ok.cir")
    assert rc == 2 and tree(tmp_path) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders: the check cannot be seen")
def test_read_only_output_folder_refused_before_work(capsys, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        rc, _, err = cli(capsys, "synth", GOOD, "-o", ro / "o.cir")
        assert rc == 2 and "not writable" in err
        assert tree(ro) == {}
    finally:
        ro.chmod(0o755)


HOSTILE_NAME = "x\"; .control $(touch PWNED) `id` 'q' \u202eevil\u00e9"


def test_hostile_names_inside_a_stranger_file_stay_inert(capsys, tmp_path, monkeypatch):
    """A QPS whose NAME record and row/column names hold quotes, shell syntax, a right-to-left override and
    non-ASCII letters, in a file whose name holds a newline and a .control card: the deck, readout, KiCad netlist
    and BOM carry only the sanitized name."""
    monkeypatch.chdir(tmp_path)
    with open(GOOD) as fh:
        text = fh.read()
    text = (text.replace("NAME          RANGED", "NAME " + HOSTILE_NAME)
            .replace("x1", "a$(id)").replace("c1", "`id`"))
    src = tmp_path / "p\n.control\nshell touch PWNED\n.endc\n.qps"
    src.write_text(text)
    qp = load_problem(src)
    assert qp.name == safe_text(HOSTILE_NAME, limit=120)
    assert cli(capsys, "synth", src, "-o", "o.cir")[0] == 0
    rc, _, err = cli(capsys, "kicad", src, "-o", "b.net", "--bom", "b.csv", "--no-solve")
    assert rc == 0, err
    for out in ("o.cir", "o.readout.json", "b.net", "b.csv"):
        body = (tmp_path / out).read_text()
        assert "\u202e" not in body and "`" not in body and "$(" not in body, out
        lines = [ln.strip().lower() for ln in body.splitlines()]
        assert not any(ln.startswith((".control", "shell", ".endc")) for ln in lines), out
    assert safe_text(HOSTILE_NAME, limit=120) in (tmp_path / "o.cir").read_text()
    assert not (tmp_path / "PWNED").exists()
