"""``circuitqp demo``: output target checked up front; the Fig. 6 stage is a package function (no subprocess,
no tools/ folder needed)."""
import json

import numpy as np
import pytest

from circuitqp.cli import main

from helpers_cli import tree


def test_demo_out_is_a_file_exit_2_unchanged(tmp_path, capsys):
    f = tmp_path / "demo"
    f.write_text("x")
    before = tree(tmp_path)
    assert main(["demo", "--out", str(f), "--quick"]) == 2
    assert "--out" in capsys.readouterr().err
    assert tree(tmp_path) == before


def test_fig6_reproduction_is_a_library_call():
    from circuitqp import fig6
    s, results = fig6.reproduce(fig6.Fig6Config(duration=0.3, seed=2), check=False)
    assert set(results) == {"prototype", "improved"} == set(s["rms_error_mps2"])
    for k, r in results.items():
        assert s["rms_error_mps2"][k] == pytest.approx(r.metrics["rms_error_mps2"])
        assert s["rms_error_pct_range"][k] == pytest.approx(100 * s["rms_error_mps2"][k] / s["output_range_mps2"])
        assert np.isfinite(s["rms_error_mps2"][k]) and s["rms_error_mps2"][k] > 0
    assert s["rms_error_mps2"]["improved"] < s["rms_error_mps2"]["prototype"]
    assert s["steps"] == round(0.3 * s["rate_hz"])
    assert json.loads(json.dumps(s))["steps"] == s["steps"]       # JSON-ready as the demo stores it
    png = fig6.figure_png(results)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000


def test_demo_table_i_line_is_the_board_simulation():
    """The demo's Table I line is computed from the board flight's own per-step settling (no calibrated term)."""
    from circuitqp.control.fleet import fly_board
    from circuitqp.control.timing import table_i_from_board
    from circuitqp.demo import table_i_line
    f = fly_board(0, duration=0.05)
    row, line = table_i_line(f["settling_s"])
    ref = table_i_from_board(f["settling_s"], quantile=0.95)
    assert row == ref
    assert f"hybrid {ref['time_ms']:.3f} ms" in line and f"{ref['loop_hz']:g} Hz" in line
    assert f"paper: {ref['paper_ms']:g} ms" in line
    # settling counted once: the step time is the interface time plus the settling quantile, nothing else
    b = ref["breakdown_ms"]
    assert ref["time_ms"] == pytest.approx(sum(v for k, v in b.items() if k != "total"))
    st = np.where(np.isnan(f["settling_s"]), np.inf, f["settling_s"])
    assert b["settle"] == pytest.approx(1e3 * float(np.quantile(st, 0.95, method="higher")))


def test_demo_settling_is_over_the_steps_that_moved():
    """A hover moves nothing: the demo says so instead of printing a zero settling time; otherwise the figures are
    over the steps that moved an ADC net (NaN = not settled counts as moved and as +inf)."""
    from circuitqp.demo import settling_moved
    hover = settling_moved(np.zeros(50))
    assert hover["moved"] == 0 and hover["median_s"] is None and hover["p95_s"] is None
    st = np.array([0.0] * 30 + [1e-5, 2e-5, 4e-5, np.nan])
    s = settling_moved(st)
    moved = np.array([1e-5, 2e-5, 4e-5, np.inf])
    assert (s["steps"], s["moved"], s["not_settled"]) == (34, 4, 1)
    assert s["median_s"] == float(np.quantile(moved, 0.5, method="higher"))
    assert s["p95_s"] is None and s["max_s"] == 4e-5            # the p95 step did not settle: no number


def test_demo_table_i_line_counts_each_steps_digipot_writes():
    from circuitqp.control.timing import interface_times, table_i_from_board
    from circuitqp.demo import table_i_line
    st = np.array([0.0] * 18 + [1e-4, 2e-4])
    pots = np.array([77] + [0] * 17 + [3, 5])
    row, line = table_i_line(st, pots_written=pots)
    assert row == table_i_from_board(st, pots_written=pots)
    it = interface_times()
    assert row["time_ms"] == pytest.approx(1e3 * (it.step_s(5) + 2e-4))          # the p95 step: index 19
    assert f"{row['pots_written']} digipot writes" in line and "over all 20 steps" in line
