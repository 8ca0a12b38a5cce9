"""``circuitqp synth --realization opamp``: the board's own SPICE deck (issue 13).

The deck runs in stock ``ngspice -b``, reads back natively to the very waveforms of the in-memory realization,
agrees with ngspice within the cross-validation tolerance, carries the KiCad reference designators, and draws
its part tolerances once per ``--board-seed``."""
import json
import os
import re
import subprocess

import numpy as np
import pytest

from circuitqp.cli import main
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.board.deck import board_deck, board_netlist
from circuitqp.sim.ngspice_proc import run_transient_isolated
from circuitqp.sim.transient import transient
from circuitqp.synth import synthesize
from circuitqp.testing import random_qp

from helpers_cli import GOOD, tree, write

STEP, STOP = 2e-7, 1e-4
TOL_NGSPICE = 1e-3     # V, as tests/sim/test_crossval_ngspice.py (opamp arrays)


def _problem():
    qp = random_qp(np.random.default_rng(1), 3, 2, 1)
    dense = {"H": qp.H.toarray().tolist(), "f": qp.f.tolist(), "A_ineq": qp.A_ineq.toarray().tolist(),
             "b_ineq": qp.b_ineq.tolist(), "A_eq": qp.A_eq.toarray().tolist(), "b_eq": qp.b_eq.tolist()}
    return qp, dense


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """(design, deck path, deck text) of the from-rest board deck written by the CLI."""
    d = tmp_path_factory.mktemp("board")
    qp, dense = _problem()
    prob = str(d / "p.json")
    with open(prob, "w") as fh:
        json.dump(dense, fh)
    out = str(d / "board.cir")
    assert main(["synth", prob, "-o", out, "--realization", "opamp", "--tran", str(STEP), str(STOP),
                 "--from-rest"]) == 0
    from circuitqp.io import load_problem
    design = synthesize(load_problem(prob))
    return design, out, open(out).read()


def test_deck_structure(board):
    design, out, text = board
    lines = text.splitlines()
    xs = [ln for ln in lines if ln[:1] in "Xx"]
    n_neg = sum(1 for c in design.netlist.components if c.role == "negres")
    assert len(xs) == n_neg                                   # one op-amp per NIC (diodes kept)
    assert sum(ln.startswith(".subckt ") for ln in lines) == 1 and ".ends" in text
    assert all(ln.split()[-1] == "CQP_OPA2365" for ln in xs)
    assert os.path.exists(os.path.join(os.path.dirname(out), "board.readout.json"))


def test_read_back_equals_in_memory_realization(board):
    design, out, _ = board
    mem = board_netlist(design.netlist, from_rest=True)
    back = read_spice(out)
    a = transient(mem, STEP, STOP)
    b = transient(back, STEP, STOP)
    common = [n for n in a.nodes if n in b.nodes]
    assert len(common) >= len(design.netlist.nodes())        # every array net, NIC output and divider
    worst = max(float(np.abs(a.nodes[n] - b.nodes[n]).max()) for n in common)
    assert worst <= 1e-9
    xa, xb = a.readout(mem.readout)[:, -1], b.readout(back.readout)[:, -1]
    assert np.abs(xa - xb).max() <= 1e-9


def test_deck_against_ngspice(board):
    design, out, text = board
    nat = transient(read_spice(out), STEP, STOP)
    ng = run_transient_isolated(text, STEP, STOP, timeout=120)
    err = {k: float(np.abs(nat.nodes[k] - ng.nodes[k]).max()) for k in nat.nodes if k in ng.nodes}
    assert len(err) >= len(design.netlist.nodes())
    worst = max(err, key=err.get)
    assert err[worst] < TOL_NGSPICE, f"{worst} differs by {err[worst]:.3g} V"


def test_stock_ngspice_batch_finishes(board, tmp_path):
    _, out, text = board
    deck = tmp_path / "board.cir"
    deck.write_text(text)
    r = subprocess.run(["ngspice", "-b", "-r", "board.raw", "board.cir"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert not re.search(r"(?i)\berror\b|singular|timestep too small", r.stdout + r.stderr)
    assert (tmp_path / "board.raw").stat().st_size > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["board.cir", "board.raw"]


def test_kicad_reference_designators(board):
    from circuitqp.board.kicad import build_board, kicad_net
    design, out, text = board
    kb = build_board(design.netlist)
    parts = {p.ref: p for p in kb.parts}
    cards = {ln.split()[0]: ln.split() for ln in text.splitlines() if ln and ln[0] not in "*.+"}
    array = [c for c in design.netlist.components if c.kind == "R"]
    for c in array:   # every array resistor carries its KiCad ref and sits on the same nets
        ref = next(p.ref for p in kb.parts if p.key == c.name)
        assert ref in cards, f"{c.name} ({ref}) not renamed"
        assert sorted(kicad_net(n) for n in cards[ref][1:3]) == sorted(parts[ref].pins.values())
        assert float(cards[ref][3]) == c.value
    for g in (c for c in design.netlist.components if c.role == "negres"):
        u = next(p.ref for p in kb.parts if p.key == f"{g.name}/U")
        assert f"X{u}" in cards and parts[u].spec.cls == "opamp"
        for fb in ("RF1", "RF2"):
            ref = next(p.ref for p in kb.parts if p.key == f"{g.name}/{fb}")
            assert ref in cards
    for v, (ref, ch) in kb.dac_channels.items():   # DAC channels: a comment before the source card
        i = text.index(f"\n{v} ")
        assert text[:i].rsplit("\n", 1)[-1] == f"* KiCad: DAC {ref} channel {ch}"


def test_board_seed_draws_tolerances_once(tmp_path):
    _, dense = _problem()
    prob = write(tmp_path, "p.json", dense)
    paths = {}
    # (seed 1 draws a board whose row-5 NIC would leave its linear range: realize refuses it, exit 2)
    for tag, extra in (("nom", []), ("s1", ["--board-seed", "2"]), ("s1b", ["--board-seed", "2"]),
                       ("s2", ["--board-seed", "3", "--board-tol", "0.5"])):
        paths[tag] = str(tmp_path / f"{tag}.cir")
        assert main(["synth", prob, "-o", paths[tag], "--realization", "opamp", *extra]) == 0
    txt = {k: open(p).read() for k, p in paths.items()}
    assert txt["s1"] == txt["s1b"]                       # seeded: reproducible

    def values(t):
        return {ln.split()[0]: float(ln.split()[3]) for ln in t.splitlines()
                if re.match(r"^R\d+ ", ln) and "KiCad" not in ln}
    nom, s1, s2 = values(txt["nom"]), values(txt["s1"]), values(txt["s2"])
    from circuitqp.board.kicad import build_board
    from circuitqp.io import load_problem
    kb = build_board(synthesize(load_problem(prob)).netlist)
    array = [p.ref for p in kb.parts if p.key in {c.name for c in synthesize(load_problem(prob)).netlist.components}
             and p.ref.startswith("R")]
    e1 = np.array([s1[r] / nom[r] - 1 for r in array])
    e2 = np.array([s2[r] / nom[r] - 1 for r in array])
    assert np.abs(e1).max() <= 0.01 + 1e-12 and np.abs(e2).max() <= 0.005 + 1e-12
    assert np.abs(e1).min() > 0 and not np.allclose(e1, e2)


VENDOR = """* a vendor-style op-amp model: the same single-pole macro-model, clamps referred to its supply pins
.subckt OPA365V inp inn vcc vee out
GA 0 w inp inn 0.001
RW w 0 1000.0
DWH w sh DV
DWL sl w DV
VSH sh 0 DC 0.07957747154594767
VSL sl 0 DC -0.07957747154594767
GB 0 y w 0 0.001
RY y 0 1000000000.0
CY y 0 3.183098861837907e-12
DH y oh DV
DL ol y DV
VOH vcc oh DC 0.01
VOL ol vee DC 0.01
EO e 0 y 0 1.0
RO e out 30.0
.model DV D(IS=1e-12 N=0.0001)
.ends OPA365V
"""


def test_opamp_include_vendor_model(tmp_path, board):
    design, out_builtin, _ = board
    _, dense = _problem()
    prob = write(tmp_path, "p.json", dense)
    (tmp_path / "opa365v.lib").write_text(VENDOR)
    out = str(tmp_path / "v.cir")
    assert main(["synth", prob, "-o", out, "--realization", "opamp", "--tran", str(STEP), str(STOP),
                 "--from-rest", "--opamp-include", "opa365v.lib", "--opamp-subckt", "OPA365V"]) == 0
    text = open(out).read()
    assert ".include opa365v.lib" in text.splitlines() and ".subckt" not in text
    assert all(ln.split()[-1] == "OPA365V" for ln in text.splitlines() if ln[:1] == "X")
    r = subprocess.run(["ngspice", "-b", "-r", "v.raw", "v.cir"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and not re.search(r"(?i)\berror\b", r.stdout + r.stderr)
    # the vendor file is this same macro-model: the read-back board solves like the built-in one
    back = read_spice(out)
    a = transient(back, STEP, STOP)
    b = transient(read_spice(out_builtin), STEP, STOP)
    xa, xb = a.readout(back.readout)[:, -1], b.readout(back.readout)[:, -1]
    assert np.abs(xa - xb).max() < 1e-6 * max(1.0, np.abs(xb).max())


@pytest.mark.parametrize("args,needle", [
    (["--realization", "opamp", "--part", "NOPE"], "--part 'NOPE'"),
    (["--part", "OPA2365"], "--part applies to --realization opamp"),
    (["--board-seed", "3"], "--board-seed applies to --realization opamp"),
    (["--realization", "opamp", "--from-rest"], "--from-rest needs --tran"),
    (["--realization", "opamp", "--board-tol", "2"], "--board-tol applies with --board-seed"),
    (["--realization", "opamp", "--opamp-include", 'm"odel.lib'], "--opamp-include"),
    (["--realization", "opamp", "--opamp-include", "a\n.control\nshell touch PWNED\n.endc"], "--opamp-include"),
    (["--realization", "opamp", "--opamp-include", "my model.lib"], "--opamp-include"),
    (["--realization", "opamp", "--opamp-subckt", "X"], "--opamp-subckt applies with --opamp-include"),
    (["--realization", "opamp", "--opamp-include", "m.lib", "--opamp-subckt", "a;b"], "--opamp-subckt"),
    (["--realization", "opamp", "--board-seed", "3", "--board-tol", "100"], "--board-tol"),
])
def test_bad_board_options_exit_2_and_write_nothing(tmp_path, capsys, args, needle):
    prob = write(tmp_path, "p.json", GOOD)
    before = tree(tmp_path)
    assert main(["synth", prob, "-o", str(tmp_path / "b.cir"), *args]) == 2
    assert needle in capsys.readouterr().err
    assert tree(tmp_path) == before


def test_ideal_default_unchanged_by_board_options(tmp_path):
    """The ideal deck is exactly what the netlist writer gives for the design (the board options are inert)."""
    prob = write(tmp_path, "p.json", GOOD)
    out = tmp_path / "i.cir"
    assert main(["synth", prob, "-o", str(out)]) == 0
    from circuitqp.io import load_problem
    from circuitqp.netlist.spice import write_spice
    assert out.read_text() == write_spice(synthesize(load_problem(prob)).netlist)


def test_board_deck_refuses_an_ideal_netlist():
    from circuitqp.errors import NetlistError
    qp, _ = _problem()
    with pytest.raises(NetlistError, match="not an op-amp realization"):
        board_deck(synthesize(qp).netlist)


def test_superdiode_board_reads_back_exactly():
    """``--diodes superdiode``: two op-amps per inequality row, the KiCad superdiode refs, same waveforms."""
    from circuitqp.board.kicad import build_board
    qp, _ = _problem()
    design = synthesize(qp)
    stop = 1e-5
    mem = board_netlist(design.netlist, diodes="superdiode", from_rest=True)
    text = board_deck(mem, design.netlist, tran={"step": STEP, "stop": stop})
    kb = build_board(design.netlist)
    for dname in (c.name for c in design.netlist.components if c.role == "diode"):
        u = next(p.ref for p in kb.parts if p.key == f"{dname}/U")
        assert re.search(rf"(?m)^X{u} ", text)
    a = transient(mem, STEP, stop, method="bdf")            # (the exact PL engine: same result, 2x the time)
    b = transient(read_spice(text, readout=False), STEP, stop, method="bdf")
    common = [n for n in a.nodes if n in b.nodes]
    assert len(common) >= len(design.netlist.nodes())
    assert max(float(np.abs(a.nodes[n] - b.nodes[n]).max()) for n in common) <= 1e-9


def test_board_is_the_circuit_transient_simulates():
    """board_netlist(from_rest) = sim.run.step_circuit (what `circuitqp transient` runs) + the VCC/VEE supply."""
    try:
        from circuitqp.simulate import step_circuit
    except ImportError:   # before the layering move
        from circuitqp.sim.run import step_circuit
    qp, _ = _problem()
    design = synthesize(qp)
    ref, _, _ = step_circuit(design, realization="opamp")
    mine = board_netlist(design.netlist, from_rest=True)

    def cards(nl):
        return [(c.kind, c.name, tuple(c.nodes), c.value, c.model, c.wave) for c in nl.components]
    assert cards(mine)[:-2] == cards(ref)
    assert [(c.name, c.value) for c in mine.components[-2:]] == [("VCC", 2.5), ("VEE", -2.5)]
