"""``circuitqp solve --rounds K``: hybrid refinement on one fixed circuit, wired to circuitqp.refine."""
import json

import numpy as np

from circuitqp.cli import main
from circuitqp.io import load_problem
from circuitqp.refine import board_variations, refine
from circuitqp.reference import solve_reference

QP = {"H": [[4, 2], [2, 4]], "f": [-6, -8], "A_ineq": [[1, 1]], "b_ineq": [1.5], "lb": [-5, -5], "ub": [5, 5]}


def _write(tmp_path, obj, name="p.json"):
    p = tmp_path / name
    p.write_text(json.dumps(obj))
    return str(p)


def test_rounds_json_is_the_library_result_and_improves_a_1pct_board(tmp_path, capsys):
    p = _write(tmp_path, QP)
    assert main(["solve", p, "--rounds", "3", "--board-seed", "1", "--tolerance", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    lib = refine(load_problem(p), rounds=3, board=board_variations(1.0), board_seed=1).as_dict()
    assert [r["rel_error"] for r in out["rounds"]] == [r["rel_error"] for r in lib["rounds"]]
    # 3 rounds, or fewer when the KKT figure reached the default stop (1e-13: the Krylov combiner is exact after
    # n + active rounds on a fixed diode state)
    assert 2 <= len(out["rounds"]) <= 4
    assert len(out["rounds"]) == 4 or out["rounds"][-1]["kkt"] <= 1e-13
    assert out["rounds"][-1]["rel_error"] < 1e-3 * out["rounds"][0]["rel_error"]   # the parts' error is refined away
    assert out["rounds"][-1]["certificate"]["ok"]
    assert all(r["conductances_fixed"] for r in out["rounds"])


def test_singular_lp_is_solved_by_proximal_rounds(tmp_path, capsys):
    lp = {"H": [[0, 0], [0, 0]], "f": [-1, -2], "A_ineq": [[1, 1]], "b_ineq": [1.0], "lb": [0, 0], "ub": [2, 2]}
    p = _write(tmp_path, lp, "lp.json")
    assert main(["solve", p, "--rounds", "30", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["rho"] > 0
    ref = solve_reference(load_problem(p))
    assert np.allclose(out["x"], ref.x, atol=1e-6)


def test_refinement_options_without_rounds_exit_2(tmp_path):
    p = _write(tmp_path, QP)
    assert main(["solve", p, "--rho", "1"]) == 2
    assert main(["solve", p, "--board-seed", "3"]) == 2
    assert main(["solve", p, "--rounds", "2", "--regularize", "1e-3"]) == 2
    assert main(["solve", p, "--rounds", "-1"]) == 2


def test_accelerate_option_selects_the_stationary_rounds(tmp_path, capsys):
    """--accelerate none gives the library's stationary rounds; the default Krylov rounds are at least as good."""
    p = _write(tmp_path, QP)
    assert main(["solve", p, "--rounds", "2", "--board-seed", "4", "--tolerance", "1", "--accelerate", "none",
                 "--json"]) == 0
    plain = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    lib = refine(load_problem(p), rounds=2, board=board_variations(1.0), board_seed=4, accelerate="none").as_dict()
    assert [r["rel_error"] for r in plain["rounds"]] == [r["rel_error"] for r in lib["rounds"]]
    assert main(["solve", p, "--rounds", "2", "--board-seed", "4", "--tolerance", "1", "--json"]) == 0
    krylov = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert krylov["rounds"][-1]["rel_error"] <= plain["rounds"][-1]["rel_error"]
    assert main(["solve", p, "--accelerate", "none"]) == 2        # a refinement option without --rounds
