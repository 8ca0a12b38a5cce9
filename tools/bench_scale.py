#!/usr/bin/env python3
"""Benchmark: QP -> circuit synthesis and the ideal-circuit DC solve at MPC scale (sparse path).

Problems: ``circuitqp.testing.mpc_qp(6, 4, N, seed)`` (6 states = 3 double integrators, 4 inputs, horizon N;
n = 10 N variables, diagonal Q/R, 6 N dynamics equalities, 2 n bound rows -> 2 n diodes). For each size:

* ``synth_s``: ``synthesize(qp)`` wall time (checks, reductions, balancing loop with ideal DC solves, netlist);
* ``ideal_s``: ``Design.solve_ideal()`` wall time (sparse active-set DC of the final netlist, warm-started from
  the diode states synthesis found); ``ideal_cold_s``: the same DC without a warm start (``solve_dc(netlist)``:
  interior-point classification, then guided block pivoting), with ``cold_solves`` sparse LUs/solves in all;
  with ``--off-start`` also ``ideal_off_s`` / ``off_solves``: the cold DC from all diodes off (the pre-interior-point
  method, ``cold_start="off"``);
* ``synth_cpu_s``, ``cold_cpu_s``, ``off_cpu_s``: the process CPU time of the same steps (wall time on a
  shared, oversubscribed machine mostly measures waiting; ``load_avg`` is the 1-minute load after the size);
* ``mna_nnz``: nonzeros of the ideal circuit's MNA matrix (the size measure of the growth exponents);
* ``ref_s``: ``solve_reference(qp)`` (daqp up to 2000 variables, piqp + active-set KKT polish above);
* ``write_s``: ``netlist.write`` of OUT.cir + OUT.readout.json (sparse CSR readout above 200k entries);
* ``peak_mib``: tracemalloc peak of synthesize + solve_ideal (a separate run: tracemalloc slows Python code;
  ``--no-tracemalloc`` skips it); ``maxrss_mib``: the process's peak resident set (ru_maxrss) after the size (a
  running maximum over the sizes of one invocation: run one size per process for its own figure);
* ``rel_err``: max |x_ideal - x_ref| / max(1, max |x_ref|).

``--cli N``: additionally writes mpc_qp(6, 4, N) as a Maros-Meszaros ``.mat`` file (A = [A_eq; I], bounds as
single-entry rows) and times ``circuitqp synth FILE.mat -o OUT.cir`` end to end in a subprocess (``cli_s``).

Times are the median of ``--runs`` runs (sizes with n > ``--single-above`` run once). ``--json`` prints one JSON
object per size and a final ``{"sizes": [...], "growth_exponent": {...}}`` line: least-squares slopes of
log(time) against log(mna_nnz) over the sizes for ``synth_s`` and ``ideal_cold_s`` (and ``ideal_off_s``).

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
import resource
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from circuitqp.reference import solve_reference  # noqa: E402
from circuitqp.sim.dc import _MNA, solve_dc  # noqa: E402
from circuitqp.synth import synthesize  # noqa: E402
from circuitqp.testing import mpc_qp  # noqa: E402


def one_size(N: int, runs: int, seed: int, outdir: str, off_start: bool = False, trace: bool = True,
             reference: bool = True) -> dict:
    qp = mpc_qp(6, 4, N, seed=seed)
    ts, ti, tw, tc, cs, cc = [], [], [], [], [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        design = synthesize(qp)
        t1, c1 = time.perf_counter(), time.process_time()
        x = design.solve_ideal()
        t2 = time.perf_counter()
        path = os.path.join(outdir, f"mpc{N}.cir")
        design.netlist.write(path)
        t3, c3 = time.perf_counter(), time.process_time()
        cold = solve_dc(design.netlist, check=False)
        t4, c4 = time.perf_counter(), time.process_time()
        ts.append(t1 - t0), ti.append(t2 - t1), tw.append(t3 - t2), tc.append(t4 - t3)
        cs.append(c1 - c0), cc.append(c4 - c3)
    extra = {}
    if off_start:
        t0, c0 = time.perf_counter(), time.process_time()
        off = solve_dc(design.netlist, check=False, cold_start="off")
        extra = {"ideal_off_s": time.perf_counter() - t0, "off_cpu_s": time.process_time() - c0,
                 "off_solves": off.pivots,
                 "off_same_states": off.diode_on == cold.diode_on,
                 "off_vs_cold_diff": float(np.abs(off.readout(design.netlist) - cold.readout(design.netlist)).max())}
    nnz = _MNA(design.netlist).Y.nnz
    if reference:
        t0 = time.perf_counter()
        ref = solve_reference(qp)
        t_ref = time.perf_counter() - t0
        extra.update({"ref_s": t_ref, "ref_solver": ref.solver, "ref_polished": bool(ref.polished),
                      "rel_err": float(np.abs(x - ref.x).max() / max(1.0, float(np.abs(ref.x).max())))})
    if trace:
        tracemalloc.start()
        d2 = synthesize(qp)
        d2.solve_ideal()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        extra["peak_mib"] = peak / 2 ** 20
    s = design.summary()
    return {"n": qp.n, "horizon": N, "equalities": qp.q, "diodes": s["diodes"], "nodes": s["nodes"],
            "resistors": s["resistors"], "mna_nnz": int(nnz), "runs": runs,
            "synth_s": statistics.median(ts), "ideal_s": statistics.median(ti),
            "ideal_cold_s": statistics.median(tc), "cold_solves": cold.pivots,
            "synth_cpu_s": statistics.median(cs), "cold_cpu_s": statistics.median(cc),
            "load_avg": os.getloadavg()[0],
            "cold_vs_ideal_diff": float(np.abs(cold.readout(design.netlist) - x).max()),
            "write_s": statistics.median(tw),
            "readout_json_mib": os.path.getsize(os.path.join(outdir, f"mpc{N}.readout.json")) / 2 ** 20,
            "maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "hessian_error": s["hessian_error"], **extra}


def growth(sizes: list, key: str):
    """Least-squares slope of log(sizes[key]) against log(mna_nnz); None with fewer than two sizes."""
    pts = [(r["mna_nnz"], r[key]) for r in sizes if r.get(key)]
    if len(pts) < 2:
        return None
    a = np.log([p[0] for p in pts])
    b = np.log([p[1] for p in pts])
    return float(np.polyfit(a, b, 1)[0])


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
    ap.add_argument("--off-start", action="store_true",
                    help="also time the cold DC from all diodes off (the old start; slow at 10,000 variables)")
    ap.add_argument("--no-tracemalloc", action="store_true", help="skip the tracemalloc run (peak_mib)")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference solve (ref_s, rel_err)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = []
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        for N in a.horizons:
            runs = 1 if 10 * N > a.single_above else a.runs
            r = one_size(N, runs, a.seed, tmp, off_start=a.off_start, trace=not a.no_tracemalloc,
                         reference=not a.no_reference)
            out.append(r)
            if a.json:
                print(json.dumps(r), flush=True)
            else:
                off = (f", off-start {r['ideal_off_s']:.2f} s / {r['off_solves']}" if "ideal_off_s" in r else "")
                ref = (f"ref {r['ref_s']:.2f} s ({r['ref_solver']})  rel err {r['rel_err']:.2g}  "
                       if "ref_s" in r else "")
                peak = f"peak {r['peak_mib']:.0f} MiB  " if "peak_mib" in r else ""
                print(f"n={r['n']:6d} diodes={r['diodes']:6d} nnz={r['mna_nnz']} synth {r['synth_s']:.2f} s "
                      f"(cpu {r['synth_cpu_s']:.2f} s, cold DC cpu {r['cold_cpu_s']:.2f} s, load "
                      f"{r['load_avg']:.1f})  ideal "
                      f"{r['ideal_s']:.2f} s (cold {r['ideal_cold_s']:.2f} s, {r['cold_solves']} solves{off})  "
                      f"write {r['write_s']:.2f} s  {ref}{peak}maxrss {r['maxrss_mib']:.0f} MiB  "
                      f"(median of {runs})", flush=True)
        cli = cli_run(a.cli, a.seed, tmp) if a.cli else None
    if cli:
        print(json.dumps(cli) if a.json else f"circuitqp synth (n={cli['cli_n']}): {cli['cli_s']:.1f} s, "
              f"ok={cli['cli_ok']}: {cli['cli_line']}", flush=True)
    expo = {k: growth(out, k) for k in ("synth_s", "ideal_cold_s", "ideal_off_s", "synth_cpu_s", "cold_cpu_s",
                                        "off_cpu_s")}
    if a.json:
        print(json.dumps({"sizes": out, "cli": cli, "growth_exponent": expo}))
    else:
        print("growth exponents vs MNA nnz: " + ", ".join(f"{k} {v:.2f}" for k, v in expo.items() if v is not None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
