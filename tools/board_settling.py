#!/usr/bin/env python
"""Settling of the fixed board over tolerance draws: for each of --draws boards (part seeds from --seed), the
board is put at the DC operating point of a MAV-shaped QP, then one control step moves the QP (an active CBF row's
offset and the box bounds shift: DAC codes only, or --codes: new coefficients too) and the step is integrated from
the previous state until every ADC net is within one 12-bit LSB of its final value. Reports p50/p95/max settling,
stable draws, the static power of the array's resistors, and the hybrid step budget (Table I) at p95. Measures,
never asserts.

    .venv/bin/python tools/board_settling.py [--draws 200] [--seed 0] [--codes] [--nic-comp F] [--part P] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def mav_like_qp(rng, h, K=4):
    from circuitqp.board.model import BOX_ROWS
    A = np.zeros((K + 1 + 7, 4))
    A[:K, :3] = rng.uniform(-30, 30, (K, 3))
    A[K, :3] = rng.uniform(-5, 5, 3)
    A[K, 3] = -1.0
    b = np.empty(K + 1 + 7)
    b[:K + 1] = rng.uniform(5, 40, K + 1)
    b[0] = -8.0
    box = rng.uniform(4, 8, 3)
    for r, (j, sg) in enumerate(BOX_ROWS):
        A[K + 1 + r, j] = sg
        b[K + 1 + r] = 0.0 if j == 3 else box[j]
    return np.asarray(h, float), A, b


def static_power(board) -> float:
    """Power [W] in the array's own resistors (stars, cross, ground, NIC networks) at the present state."""
    x = board.x
    idx = {n: i for i, n in enumerate(board.ckt.names)}
    p = 0.0
    for c in board.netlist.components:
        if c.kind != "R" or c.role not in ("star", "cross", "ground", "nic", "superdiode"):
            continue
        r = board.ckt.device(c.name).value
        va = x[idx[c.nodes[0]]] if c.nodes[0] != "0" else 0.0
        vb = x[idx[c.nodes[1]]] if c.nodes[1] != "0" else 0.0
        p += (va - vb) ** 2 / r
    return p


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sample", type=float, default=1e-3, help="ADC sample instant after the update [s]")
    ap.add_argument("--codes", action="store_true", help="the step changes the coefficients too")
    ap.add_argument("--nic-comp", type=float, default=None, help="NIC compensation capacitor [F]")
    ap.add_argument("--part", default=None, help="op-amp part (circuitqp.devices.opamp.PARTS)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    from circuitqp.control.fleet import board_seeds
    from circuitqp.board.model import Board, BoardConfig
    from circuitqp.control.board_timing import table_i_board
    kw = {}
    if a.nic_comp is not None:
        kw["nic_comp"] = a.nic_comp
    if a.part is not None:
        kw["part"] = a.part
    cfg = BoardConfig(**kw)
    ts, stable, power, errs = [], 0, [], []
    t0 = time.perf_counter()
    for s in board_seeds(a.draws, a.seed):
        rng = np.random.default_rng(12345)                    # the same QP pair on every board
        h, A, b = mav_like_qp(rng, cfg.h_design)
        bd = Board(cfg, seed=s)
        bd.reset(bd.program(h, A, b))
        b2 = b.copy()
        b2[0] += 6.0
        b2[-7:-1] += 0.8
        A2 = A.copy()
        if a.codes:
            A2[:4, :3] *= rng.uniform(0.9, 1.1, (4, 3))
        r = bd.step(bd.program(h, A2, b2), a.sample)
        ts.append(r["settling_time_s"])
        stable += bool(r["stable"])
        power.append(static_power(bd))
        errs.append(r.get("message", ""))
    wall = time.perf_counter() - t0
    arr = np.array([np.nan if v is None else v for v in ts])
    fin = arr[np.isfinite(arr)]
    out = {"benchmark": "board_settling", "draws": a.draws, "config": kw, "seed": a.seed, "codes_change": a.codes,
           "sample_s": a.sample, "stable": stable, "settled": int(fin.size),
           "settle_p50_s": float(np.median(fin)) if fin.size else None,
           "settle_p95_s": float(np.quantile(arr, 0.95, method="higher")) if fin.size == arr.size else None,
           "settle_max_s": float(fin.max()) if fin.size else None,
           "power_w_median": float(np.median(power)), "power_w_max": float(np.max(power)),
           "table_i": table_i_board(ts, cfg), "wall_s": wall, "load_average": list(os.getloadavg())}
    print(f"{a.draws} boards: stable {stable}, settled {fin.size}, settling p50 {out['settle_p50_s']} s, "
          f"p95 {out['settle_p95_s']} s, max {out['settle_max_s']} s; resistor power median "
          f"{out['power_w_median'] * 1e3:.3f} mW; hybrid step {out['table_i']['time_ms']} ms")
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
