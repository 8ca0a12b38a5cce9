"""User text never executes (issue 10 item 2): a problem file whose name holds a ``.control`` block with a shell
command is synthesized and simulated by stock ``ngspice -b`` and by ``circuitqp solve --engine ngspice``; the
command must not run. Also the laws of :mod:`circuitqp.names` and the SPICE writer's own sanitizing."""
import json
import os
import shutil
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.cli import main
from circuitqp.errors import NetlistError
from circuitqp.names import safe_name, safe_text
from circuitqp.netlist.ir import Component, Netlist
from circuitqp.netlist.spice import write_spice
from circuitqp.netlist.spice_reader import read_spice

HOSTILE = "q\n.control\nshell touch PWNED\n.endc\n.json"
HOSTILE_QPS_NAME = "x;.control $(touch PWNED) `touch PWNED` .endc"
QP_DATA = {"H": [[4.0, 1.0], [1.0, 3.0]], "f": [-1.0, -2.0], "A_ineq": [[1.0, 1.0]], "b_ineq": [0.5]}
NGSPICE = shutil.which("ngspice")


def _hostile_problem(folder) -> str:
    path = os.path.join(folder, HOSTILE)
    with open(path, "w") as fh:
        json.dump(QP_DATA, fh)
    return path


def _ngspice_b(deck: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([NGSPICE, "-b", deck], cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(NGSPICE is None, reason="ngspice binary missing")
def test_ngspice_b_on_synth_output_of_a_hostile_file_name_runs_no_shell_command(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    src = _hostile_problem(tmp_path)
    assert main(["synth", src, "-o", "out.cir"]) == 0
    text = (tmp_path / "out.cir").read_text()
    cards = [ln.strip().lower() for ln in text.splitlines()]
    assert not any(c.startswith((".control", "shell", ".endc")) for c in cards)
    res = _ngspice_b("out.cir", tmp_path)
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "PWNED").exists()
    assert not os.path.exists("PWNED")
    # the deck still simulates the design: ngspice printed an operating point
    assert "node" in res.stdout.lower() or "voltage" in res.stdout.lower()


def test_solve_engine_ngspice_on_a_hostile_file_name_runs_no_shell_command(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    src = _hostile_problem(tmp_path)
    rc = main(["solve", src, "--engine", "ngspice", "--json", "--timeout", "60"])
    out = capsys.readouterr().out
    assert rc in (0, 4), out      # 4: the answer failed its certificate (never executes anything either way)
    assert not (tmp_path / "PWNED").exists()
    x = json.loads(out.strip().splitlines()[-1])["x"]
    assert len(x) == 2 and all(np.isfinite(x))


@pytest.mark.skipif(NGSPICE is None, reason="ngspice binary missing")
def test_hostile_qps_name_card_and_deck_title_do_not_execute(tmp_path, monkeypatch):
    """The QPS NAME card (carriage returns) and a deck title read back and rewritten stay inert."""
    monkeypatch.chdir(tmp_path)
    qps = tmp_path / "p.qps"
    qps.write_bytes((f"NAME {HOSTILE_QPS_NAME}\nROWS\n N OBJ\n L R1\nCOLUMNS\n    X1 OBJ -1 R1 1\n"
                     "    X2 OBJ -1 R1 1\nRHS\n    RHS R1 1\nBOUNDS\n FR BND X1\n FR BND X2\nQUADOBJ\n"
                     "    X1 X1 2\n    X2 X2 2\nENDATA\n").encode())
    assert main(["synth", str(qps), "-o", "q.cir"]) == 0
    nl = read_spice(str(tmp_path / "q.cir"))
    nl.title = HOSTILE
    nl.meta["comments"] = {"evil\nkey": "v\n.control\nshell touch PWNED\n.endc", "k": "\u2028.control"}
    (tmp_path / "again.cir").write_text(write_spice(nl))
    for deck in ("q.cir", "again.cir"):
        res = _ngspice_b(deck, tmp_path)
        assert res.returncode == 0, res.stderr
    assert not (tmp_path / "PWNED").exists()


def test_write_spice_refuses_a_control_character_that_reached_a_card():
    nl = Netlist(title="t", components=[Component("V", "V1", ("a", "0"), 1.0), Component("R", "R1", ("a", "0"), 1e3)])
    nl.options["method"] = "gear\n.control\nshell touch PWNED\n.endc"
    with pytest.raises(NetlistError, match="control character"):
        write_spice(nl)


_SAFE_TEXT = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.+- ")
_SAFE_NAME = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_")
_hostile_text = st.one_of(st.text(), st.text(alphabet=st.sampled_from(list("\n\r.+-*$;\t \x00\x0b\u2028\u0085 "
                                                                          "abc.control shell endc"))),
                          st.binary().map(lambda b: b.decode("latin-1")))


@settings(max_examples=300, deadline=None, derandomize=True)
@given(s=_hostile_text, limit=st.integers(1, 120))
def test_safe_text_is_one_safe_nonempty_line(s, limit):
    t = safe_text(s, limit)
    assert t and set(t) <= _SAFE_TEXT
    assert len(t) <= max(limit, 2)
    assert t[0] not in ".+* " and t == t.strip()
    assert safe_text(t, limit) == t            # idempotent


@settings(max_examples=300, deadline=None, derandomize=True)
@given(s=_hostile_text)
def test_safe_name_is_a_nonempty_identifier(s):
    t = safe_name(s)
    assert t and set(t) <= _SAFE_NAME and len(t) <= 64
    assert safe_name(t) == t


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(title=_hostile_text, comments=st.dictionaries(_hostile_text, _hostile_text, max_size=4),
       n=st.integers(1, 6))
def test_write_spice_with_hostile_title_and_comments_reads_back_the_same_circuit(title, comments, n):
    comps = [Component("V", "V1", ("n0", "0"), 1.0)]
    comps += [Component("R", f"R{k}", (f"n{k - 1}", f"n{k}" if k < n else "0"), 1e3 * k) for k in range(1, n + 1)]
    nl = Netlist(title=title, components=comps)
    nl.meta["comments"] = comments
    text = write_spice(nl)
    back = read_spice(text)
    assert back.counts() == nl.counts()
    assert [c.value for c in back.components] == [c.value for c in nl.components]
    lines = text.splitlines()
    assert lines[0].startswith("* ") and all(ln.startswith("* ") for ln in lines[:2 + len(comments)])
    assert not any(ln.lower().lstrip().startswith((".control", ".endc", "shell")) for ln in lines)
