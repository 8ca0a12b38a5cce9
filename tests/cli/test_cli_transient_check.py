"""`circuitqp transient DECK --check`: a deck's waveforms are certified by the other engine (native <-> ngspice)."""
import json
import os

import pytest

from circuitqp.cli import main
from helpers_cli import RC, ROOT, write

DECKS = os.path.join(ROOT, "tests", "data", "decks")


def cli(capsys, *args):
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("engine, other", [("native", "ngspice"), ("ngspice", "native")])
def test_a_deck_is_checked_by_the_other_engine_by_default(capsys, tmp_path, engine, other):
    rc, out, err = cli(capsys, "transient", write(tmp_path, "rc.cir", RC), "--engine", engine, "--json")
    assert rc == 0, err
    check = json.loads(out)["check"]
    assert check["checked_with"] == other and check["ok"] is True and check["compared"] == 2
    assert check["max_diff_V"] <= check["tolerance_V"]


def test_none_skips_the_check_and_a_qp_input_is_left_to_its_certificate(capsys, tmp_path):
    rc, out, err = cli(capsys, "transient", write(tmp_path, "rc.cir", RC), "--check", "none", "--json")
    assert rc == 0 and json.loads(out)["check"] is None
    qp = {"H": [[2.0, 0.5], [0.5, 1.0]], "f": [1.0, -1.0], "A_ineq": [[1.0, 1.0]], "b_ineq": [0.5],
          "lb": [-1.0, -1.0], "ub": [1.0, 1.0]}
    rc, out, err = cli(capsys, "transient", write(tmp_path, "p.json", qp), "--realization", "ideal", "--json")
    res = json.loads(out)
    assert rc == 0 and res["check"] is None and res["certificate"]["ok"]


def test_waveforms_that_disagree_exit_4_naming_the_net():
    """pspice_style.cir: the native stiff integrator at the deck's 10 ns output step under-resolves the diode's
    turn-off (tests/sim/test_crossval_strangers.py tracks it as a strict xfail): the number is wrong, so exit 4."""
    import subprocess
    import sys
    p = subprocess.run([sys.executable, "-m", "circuitqp.cli", "transient", os.path.join(DECKS, "pspice_style.cir")],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 4, p.stderr
    assert "CertificateError" in p.stderr and "disagree with ngspice" in p.stderr and "differs by" in p.stderr


def test_an_other_engine_that_cannot_run_leaves_the_result_unchecked_not_failed(capsys, tmp_path):
    # ngspice gets 1 ms of wall clock: it is killed, the native waveform stands, said to be unchecked
    long = RC.replace(".tran 10n 5u", ".tran 100n 20m")
    rc, out, err = cli(capsys, "transient", write(tmp_path, "long.cir", long), "--timeout", "0.001", "--json",
                       "--max-points", "2")
    check = json.loads(out)["check"]
    assert rc == 0 and check["ok"] is None and check["reason"].startswith("unchecked: the ngspice run failed")
