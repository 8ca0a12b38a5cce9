"""``circuitqp mav --backend analog-circuit --boards N``: several fixed boards in the loop, one flight per task."""
import json

from circuitqp.control.fleet import fly_boards
from circuitqp.cli import main


def test_boards_bad_combinations_exit_2_and_write_nothing(tmp_path):
    out = tmp_path / "m"
    assert main(["mav", "--rate", "100", "--backend", "digital", "--boards", "2", "--out", str(out)]) == 2
    assert main(["mav", "--rate", "1000", "--backend", "analog-circuit", "--boards", "0", "--out", str(out)]) == 2
    assert not out.exists()


def test_boards_fly_and_match_the_library(tmp_path, capsys):
    out = tmp_path / "fleet"
    rc = main(["mav", "--rate", "1000", "--backend", "analog-circuit", "--boards", "2", "--seed", "5",
               "--duration", "0.05", "--out", str(out)])
    assert rc == 0
    rows = json.loads((out / "boards.json").read_text())["boards"]
    ref = fly_boards(2, seed=5, duration=0.05, rate_hz=1000.0, scheduler=None)
    assert [r["board_seed"] for r in rows] == [f["board_seed"] for f in ref]
    assert [r["min_barrier"] for r in rows] == [f["min_barrier"] for f in ref]
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["boards"] == 2 and printed["min_barrier"] == min(f["min_barrier"] for f in ref)
