#!/usr/bin/env python3
"""Time ``kicad.write_kicad`` (the direct .net writer) at n = 10, 50, 200 QP variables; prints JSON.

    .venv/bin/python tools/bench_kicad.py [--sizes 10,50,200] [--repeat 3] [--skidl 10]

Boards: n = 10 is ``random_qp(default_rng(0), n=10)``, larger n are seeded MPC QPs (``mpc_qp(3, 2, 10, seed=1)``
= 50, ``mpc_qp(6, 4, 20)`` = 200; other n: ``random_qp(default_rng(0), n=n)``), synthesized with synth's defaults
and built with E96 (``build_board``, timed once). Per size: median wall and CPU (``time.process_time``) seconds of
``--repeat`` writes, parts, nets, bytes; ``--skidl`` sizes also time the former SKiDL writer
(``kicad._write_kicad_skidl``, quadratic: 132 s wall at n = 200 under load). ``load`` is ``os.getloadavg()``
before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from circuitqp.board import kicad  # noqa: E402
from circuitqp.synth import synthesize  # noqa: E402
from circuitqp.testing import mpc_qp, random_qp  # noqa: E402


def problem(n: int):
    if n == 50:
        return mpc_qp(3, 2, 10, seed=1)
    if n == 200:
        return mpc_qp(6, 4, 20)
    return random_qp(np.random.default_rng(0), n=n)


def timed(fn, repeat: int) -> tuple:
    wall, cpu, out = [], [], None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu), out


def _sizes(text: str) -> list:
    return [int(x) for x in text.split(",") if x.strip()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10,50,200")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skidl", default="10", help="sizes at which to time the SKiDL writer too ('' for none)")
    a = ap.parse_args(argv)
    try:
        sizes, skidl = _sizes(a.sizes), set(_sizes(a.skidl))
    except ValueError:
        ap.error("--sizes/--skidl: comma-separated integers")
    if a.repeat < 1 or any(n < 1 for n in sizes):
        ap.error("--repeat and sizes must be >= 1")
    res = {"load_before": [round(x, 2) for x in os.getloadavg()], "repeat": a.repeat, "runs": []}
    for n in sizes:
        qp = problem(n)
        nl = synthesize(qp).netlist
        t, c = time.perf_counter(), time.process_time()
        board = kicad.build_board(nl, series="E96")
        row = {"n": qp.n, "parts": len(board.parts), "nets": len(board.nets()),
               "build_board_wall_s": round(time.perf_counter() - t, 3),
               "build_board_cpu_s": round(time.process_time() - c, 3)}
        wall, cpu, text = timed(lambda: kicad.write_kicad(board), a.repeat)
        row.update(bytes=len(text), write_wall_s=round(wall, 4), write_cpu_s=round(cpu, 4))
        if n in skidl:
            wall, cpu, ref = timed(lambda: kicad._write_kicad_skidl(board), a.repeat)
            row.update(skidl_wall_s=round(wall, 3), skidl_cpu_s=round(cpu, 3), skidl_identical=ref == text)
        res["runs"].append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    res["load_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
