#!/usr/bin/env python3
"""Measure how close stock ngspice's .op on exported netlists comes to the casadi optimum.

    .venv/bin/python tools/ngspice_accuracy.py [--count 60] [--seed 20261213] [--json]

Random strictly convex QPs as in the test suite (2–20 variables, 0–30 inequalities, 0–min(5, n-1) equalities,
non-diagonal H, linear term, bounds). Prints the distribution of max|x - x_ref| / max(1, max|x_ref|).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from circuitqp.testing import random_qp  # noqa: E402
from circuitqp.errors import CircuitQPError  # noqa: E402
from circuitqp.reference import solve_reference  # noqa: E402
from circuitqp.sim.ngspice_proc import run_op_isolated as run_op  # noqa: E402
from circuitqp.synth import ArrayConfig, synthesize  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--count", type=int, default=60)
    ap.add_argument("--seed", type=int, default=20261213)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--diode-n", type=float, default=None, help="diode emission coefficient (default: ArrayConfig)")
    ap.add_argument("--tight", action="store_true",
                    help="ngspice .op tolerances reltol=1e-9 abstol=1e-15 vntol=1e-12 gmin=1e-15")
    ap.add_argument("--reltol", type=float, default=None, help="ngspice .op reltol (default: ArrayConfig)")
    a = ap.parse_args(argv)
    cfg = ArrayConfig()
    if a.diode_n is not None:
        cfg.diode_model = (cfg.diode_model[0], {**cfg.diode_model[1], "N": a.diode_n})
    if a.tight:
        cfg.spice_options = {"reltol": 1e-9, "abstol": 1e-15, "vntol": 1e-12, "gmin": 1e-15, "itl1": 1000}
    if a.reltol is not None:
        cfg.spice_options = {**cfg.spice_options, "reltol": a.reltol}
    rng = np.random.default_rng(a.seed)
    errs, fails, unreal, signal = [], [], 0, []
    for k in range(a.count):
        qp = random_qp(rng, name=f"rand{k}")
        ref = solve_reference(qp)
        try:
            d = synthesize(qp, config=cfg)
        except CircuitQPError:
            unreal += 1
            continue
        signal.append(d.volts_per_unit * float(np.abs(ref.x).max()))
        try:
            x = d.netlist.readout.apply(run_op(d.netlist, timeout=20))
        except CircuitQPError as exc:
            fails.append(str(exc)[:80])
            continue
        errs.append(float(np.abs(x - ref.x).max() / max(1.0, np.abs(ref.x).max())))
    e = np.array(errs)
    out = {"problems": a.count, "unrealizable": unreal, "ngspice_failed": len(fails), "solved": int(e.size),
           "within_1e-3": int((e < 1e-3).sum()), "median_rel_error": float(np.median(e)),
           "p90_rel_error": float(np.quantile(e, 0.9)), "median_signal_V": float(np.median(signal))}
    if not a.json:
        for f in sorted(set(fails)):
            print("ngspice failure:", f)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
