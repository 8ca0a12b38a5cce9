#!/usr/bin/env python3
"""Benchmark: QP -> circuit synthesis and the ideal-circuit DC solve at MPC scale (sparse path).

Problems: ``circuitqp.testing.mpc_qp(6, 4, N, seed)`` (6 states = 3 double integrators, 4 inputs, horizon N;
n = 10 N variables, diagonal Q/R, 6 N dynamics equalities, 2 n bound rows -> 2 n diodes). For each size:

* ``synth_s``: ``synthesize(qp)`` wall time (checks, reductions, balancing loop with ideal DC solves, netlist);
* ``ideal_s``: ``Design.solve_ideal()`` wall time (sparse active-set DC of the final netlist, warm-started from
  the diode states synthesis found); ``ideal_cold_s``: the same DC from all diodes off (``solve_dc(netlist)``),
  with ``cold_solves`` sparse LUs;
* ``ref_s``: ``solve_reference(qp)`` (daqp up to 2000 variables, piqp + active-set KKT polish above);
* ``write_s``: ``netlist.write`` of OUT.cir + OUT.readout.json (sparse CSR readout above 200k entries);
* ``peak_mib``: tracemalloc peak of synthesize + solve_ideal (a separate run: tracemalloc slows Python code);
* ``rel_err``: max |x_ideal - x_ref| / max(1, max |x_ref|).

``--cli N``: additionally writes mpc_qp(6, 4, N) as a Maros-Meszaros ``.mat`` file (A = [A_eq; I], bounds as
single-entry rows) and times ``circuitqp synth FILE.mat -o OUT.cir`` end to end in a subprocess (``cli_s``).

Times are the median of ``--runs`` runs (sizes with n > ``--single-above`` run once). ``--json`` prints one JSON
object per size and a final ``{"sizes": [...]}`` line.

    .venv/bin/python tools/bench_scale.py --horizons 100 300 1000 --runs 3 --json
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from circuitqp.reference import solve_reference  # noqa: E402
from circuitqp.sim.dc import solve_dc  # noqa: E402
from circuitqp.synth import synthesize  # noqa: E402
from circuitqp.testing import mpc_qp  # noqa: E402


def one_size(N: int, runs: int, seed: int, outdir: str) -> dict:
    qp = mpc_qp(6, 4, N, seed=seed)
    ts, ti, tw, tc = [], [], [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        design = synthesize(qp)
        t1 = time.perf_counter()
        x = design.solve_ideal()
        t2 = time.perf_counter()
        path = os.path.join(outdir, f"mpc{N}.cir")
        design.netlist.write(path)
        t3 = time.perf_counter()
        cold = solve_dc(design.netlist, check=False)
        t4 = time.perf_counter()
        ts.append(t1 - t0), ti.append(t2 - t1), tw.append(t3 - t2), tc.append(t4 - t3)
    t0 = time.perf_counter()
    ref = solve_reference(qp)
    t_ref = time.perf_counter() - t0
    tracemalloc.start()
    d2 = synthesize(qp)
    d2.solve_ideal()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    s = design.summary()
    return {"n": qp.n, "horizon": N, "equalities": qp.q, "diodes": s["diodes"], "nodes": s["nodes"],
            "resistors": s["resistors"], "runs": runs,
            "synth_s": statistics.median(ts), "ideal_s": statistics.median(ti),
            "ideal_cold_s": statistics.median(tc), "cold_solves": cold.pivots, "write_s": statistics.median(tw),
            "ref_s": t_ref, "ref_solver": ref.solver, "ref_polished": bool(ref.polished),
            "peak_mib": peak / 2 ** 20,
            "readout_json_mib": os.path.getsize(os.path.join(outdir, f"mpc{N}.readout.json")) / 2 ** 20,
            "rel_err": float(np.abs(x - ref.x).max() / max(1.0, float(np.abs(ref.x).max()))),
            "hessian_error": s["hessian_error"]}


def write_mat(qp, path: str) -> None:
    """``qp`` (equalities and bounds only) as a Maros-Meszaros .mat file (P, q, A, l, u, r, n, m)."""
    import scipy.io as sio
    import scipy.sparse as sp
    A = sp.vstack([qp.A_eq, sp.identity(qp.n, format="csr")]).tocsc()
    big = 1e20
    lo = np.concatenate([qp.b_eq, np.where(np.isfinite(qp.lb), qp.lb, -big)])
    up = np.concatenate([qp.b_eq, np.where(np.isfinite(qp.ub), qp.ub, big)])
    sio.savemat(path, {"P": sp.csc_matrix(qp.H), "q": qp.f.reshape(-1, 1), "A": A, "l": lo.reshape(-1, 1),
                       "u": up.reshape(-1, 1), "r": np.array([[qp.c0]]), "n": np.array([[qp.n]]),
                       "m": np.array([[A.shape[0]]])})


def cli_run(N: int, seed: int, outdir: str) -> dict:
    import subprocess
    qp = mpc_qp(6, 4, N, seed=seed)
    mat = os.path.join(outdir, f"mpc{N}.mat")
    write_mat(qp, mat)
    out = os.path.join(outdir, f"cli{N}.cir")
    exe = os.path.join(os.path.dirname(sys.executable), "circuitqp")
    t0 = time.perf_counter()
    res = subprocess.run([exe, "synth", mat, "-o", out], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    ok = res.returncode == 0 and os.path.exists(out)
    return {"cli_n": qp.n, "cli_s": dt, "cli_ok": ok, "cli_line": (res.stdout or res.stderr).strip()[-300:],
            "cli_cir_mib": os.path.getsize(out) / 2 ** 20 if ok else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[100, 300, 1000],
                    help="MPC horizons N (n = 10 N variables)")
    ap.add_argument("--runs", type=int, default=3, help="timed runs per size (median)")
    ap.add_argument("--single-above", type=int, default=5000, help="sizes with more variables run once")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cli", type=int, default=None, metavar="N", help="also time `circuitqp synth` at horizon N")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = []
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        for N in a.horizons:
            runs = 1 if 10 * N > a.single_above else a.runs
            r = one_size(N, runs, a.seed, tmp)
            out.append(r)
            if a.json:
                print(json.dumps(r), flush=True)
            else:
                print(f"n={r['n']:6d} diodes={r['diodes']:6d} synth {r['synth_s']:.2f} s  ideal "
                      f"{r['ideal_s']:.2f} s (cold {r['ideal_cold_s']:.2f} s, {r['cold_solves']} state solves)  "
                      f"write {r['write_s']:.2f} s  ref {r['ref_s']:.2f} s ({r['ref_solver']})  peak "
                      f"{r['peak_mib']:.0f} MiB  rel err {r['rel_err']:.2g}  (median of {runs})", flush=True)
        cli = cli_run(a.cli, a.seed, tmp) if a.cli else None
    if cli:
        print(json.dumps(cli) if a.json else f"circuitqp synth (n={cli['cli_n']}): {cli['cli_s']:.1f} s, "
              f"ok={cli['cli_ok']}: {cli['cli_line']}", flush=True)
    if a.json:
        print(json.dumps({"sizes": out, "cli": cli}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
