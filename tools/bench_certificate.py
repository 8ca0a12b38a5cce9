#!/usr/bin/env python3
"""Certificate figures of circuit answers on the seeded random-QP set (issue 2's 200 QPs, seed 20261213).

    .venv/bin/python tools/bench_certificate.py [--count 200] [--engine ideal|ngspice] [--timeout 60]

For each realizable QP: the answer through the ideal piecewise-linear DC (or ngspice's .op in the killable
worker), its multipliers from the dual readout map, and its certificate against the QP with the casadi/daqp
reference (circuitqp.certificate). Prints the distribution (median, 90 %, max) of every figure, the pass count
at the engine's default tolerance, and the largest gap between the circuit's and the reference's multipliers.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from circuitqp.certificate import CONDITIONS  # noqa: E402
from circuitqp.errors import CircuitQPError, RangeError  # noqa: E402
from circuitqp.reference import solve_reference  # noqa: E402
from circuitqp.synth import synthesize  # noqa: E402
from circuitqp.testing import random_qp  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--engine", choices=("ideal", "ngspice"), default="ideal")
    ap.add_argument("--timeout", type=float, default=60.0)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(20261213)
    figs = {k: [] for k in CONDITIONS}
    gaps, passed, failed, skipped, errors = [], 0, [], 0, 0
    t0 = time.perf_counter()
    for k in range(a.count):
        qp = random_qp(rng, name=f"rand{k}")
        ref = solve_reference(qp)
        try:
            design = synthesize(qp)
        except RangeError:
            skipped += 1
            continue
        try:
            if a.engine == "ideal":
                from circuitqp.sim.dc import solve_dc
                v = solve_dc(design.netlist, check=False, initial_on=design.dc_on).voltages
            else:
                from circuitqp.sim.ngspice_proc import run_op_isolated
                v = run_op_isolated(design.netlist, timeout=a.timeout)
        except CircuitQPError:
            errors += 1
            continue
        ans = design.answer(v, reference_x=ref.x, engine=a.engine)
        c = ans.certificate
        for key in CONDITIONS:
            figs[key].append(float(getattr(c, key)))
        p = qp.p
        rd = {"ineq": ref.lam_a[:p], "eq": ref.lam_a[p:], "lb": np.maximum(-ref.lam_x, 0.0),
              "ub": np.maximum(ref.lam_x, 0.0)}
        scale = max(1.0, max(float(np.abs(x).max(initial=0.0)) for x in rd.values()))
        gaps.append(max(float(np.abs(ans.duals[g] - rd[g]).max(initial=0.0)) for g in rd) / scale)
        if c.ok:
            passed += 1
        else:
            failed.append({"qp": qp.name, "conditions": "+".join(f["condition"] for f in c.failures),
                           "first": f"{c.failures[0]['where']} = {c.failures[0]['value']:.3g}",
                           "rel_error": c.rel_error})
    out = {"engine": a.engine, "qps": a.count, "unrealizable": skipped, "simulation_errors": errors,
           "certified": passed, "failed": len(failed), "tol": ans.certificate.tol["rel_error"] if gaps else None,
           "elapsed_s": round(time.perf_counter() - t0, 1)}
    for key, vals in list(figs.items()) + [("dual_gap_vs_reference", gaps)]:
        if vals:
            v = np.array(vals)
            out[key] = {"median": float(np.median(v)), "p90": float(np.quantile(v, 0.9)), "max": float(v.max())}
    kinds = {}
    for f in failed:
        kinds[f["conditions"]] = kinds.get(f["conditions"], 0) + 1
    out["failed_by_conditions"] = kinds
    out["failures"] = sorted(failed, key=lambda f: -f["rel_error"])[:10]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
