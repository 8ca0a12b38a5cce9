#!/usr/bin/env python
"""Benchmark: a 20 s Fig. 5 flight at 1 kHz with the analog-model backend; median wall time of >= 3 runs and the
real-time factor (flight seconds per wall second). Measures, never asserts.

    .venv/bin/python tools/bench_mav.py [--runs 3] [--duration 20] [--rate 1000] [--backend analog-model] [--json]

``--backend analog-circuit`` flies one fixed board per run (board seed = run index, ``circuitqp.board``) of the
design ``--board`` (``default`` = ``BoardConfig()``, ``previous``, ``reference``:
``circuitqp.control.flight.BOARD_PRESETS``); the JSON then also has the board's name, its counters of the last
run (closed-form steps, model cache hits/misses, engine windows), the last run's settling (steps that moved an ADC
net by an LSB, not settled by the ADC sample) and its Table I row (``table_i_from_board`` with each step's own
digipot writes). Every JSON has the CPU time of the last timed run (``cpu_s_last_run``, getrusage user + system) and the
load average, because the machine is shared, ``real_time_factor_cpu`` (flight seconds per CPU second of the last
run: the one-core factor on a shared machine), and the last run's collisions and min barrier. With --json the last output line is one JSON
object.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--backend", default="analog-model")
    ap.add_argument("--board", default="default", choices=("default", "previous", "reference"),
                    help="analog-circuit board design: default (BoardConfig()), previous or reference")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--warmup", type=int, default=1, help="untimed warm-up runs before the timed ones (default 1)")
    a = ap.parse_args(argv)
    from circuitqp.jit import HAVE_NUMBA
    from circuitqp.control.backends import make_backend
    from circuitqp.control.crazyflie import accel_bounds
    from circuitqp.control.scenario import fig5_scenario, simulate
    from circuitqp.control.timing import TimingModel
    sc = fig5_scenario(duration=a.duration)
    bnd = accel_bounds(sc.params)
    budget = TimingModel().check_rate(a.rate, a.backend)["total"]
    from circuitqp.control.flight import board_config
    board_name, board_cfg = board_config(a.board)

    last = {}

    class _Log:                      # the board's settling and digipot writes per step (analog-circuit only)
        def __init__(self, be):
            self.be, self.name, self.settle, self.pots = be, be.name, [], []

        def solve(self, qp):
            r = self.be.solve(qp)
            ts = r.info.get("settling_time_s")
            self.settle.append(float("nan") if ts is None else ts)
            self.pots.append(int(r.info.get("pots_written", 0)))
            return r

        def describe(self):
            return self.be.describe()

    def once(seed):
        import resource

        import numpy as np
        if a.backend == "analog-circuit":
            from circuitqp.control.backends import BoardCircuitBackend
            be = _Log(BoardCircuitBackend(board_seed=seed, config=board_cfg))
        else:
            be = make_backend(a.backend, ranges=bnd.mu_max - bnd.mu_min, seed=seed)
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.perf_counter()
        res = simulate(sc, a.rate, be, budget)
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        last["cpu_s"] = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        last["min_barrier"] = float(np.min(res.barrier))
        last["collisions"] = res.summary.get("collisions")
        if isinstance(be, _Log):
            from circuitqp.control.timing import table_i_from_board
            st = np.asarray(be.settle, float)
            moved = st[~(st == 0)]
            last["board"] = board_name
            last["board_counters"] = dict(be.be.board.counters)
            p95 = float(np.quantile(np.where(np.isnan(moved), np.inf, moved), 0.95, method="higher")) \
                if moved.size else None
            last["settling"] = {"steps": int(st.size), "moved": int(moved.size),
                                "not_settled": int(np.isnan(st).sum()),
                                # None: no step moved, or the p95 step did not settle by the ADC sample
                                "p95_moved_s": p95 if p95 is not None and np.isfinite(p95) else None}
            last["table_i"] = table_i_from_board(st, board_cfg, pots_written=np.asarray(be.pots))
        return wall, res.summary

    t_warm = once(0)[0] if a.warmup > 0 else None    # JIT compile / cache load, casadi setup
    walls, loops, solves = [], [], []
    for i in range(max(1, a.runs)):
        w, s = once(i)
        walls.append(w)
        loops.append(s["wall_time_s"])
        solves.append(s["qp"]["mean_solve_wall_s"])
    med = statistics.median(walls)
    out = {"benchmark": "mav_flight", "backend": a.backend, "rate_hz": a.rate, "duration_s": a.duration,
           "runs": len(walls), "wall_s": walls, "cpu_s_last_run": last.get("cpu_s"), "cpu_s": last.pop("cpu_s", None), "median_wall_s": med, "median_loop_wall_s": statistics.median(loops),
           "real_time_factor": a.duration / med, "mean_qp_solve_us": 1e6 * statistics.median(solves),
           "control_steps": int(round(a.duration * a.rate)), "first_run_wall_s": t_warm, "numba": HAVE_NUMBA,
           "python": platform.python_version(), "machine": platform.machine(), **last}
    if out.get("cpu_s"):
        # flight seconds per CPU second of the last run: the one-core real-time factor, meaningful when the
        # machine is shared (the wall-clock factor then also counts other processes' time slices)
        out["real_time_factor_cpu"] = a.duration / out["cpu_s"]
    try:
        import os
        out["load_average"] = list(os.getloadavg())
        out["load_1min"] = out["load_average"][0]
    except OSError:  # pragma: no cover
        pass
    print(f"{a.duration:g} s flight, {a.rate:g} Hz, {a.backend}: median {med:.3f} s over {len(walls)} runs "
          f"-> {out['real_time_factor']:.1f}x real time (QP solve {out['mean_qp_solve_us']:.1f} us/step)")
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
