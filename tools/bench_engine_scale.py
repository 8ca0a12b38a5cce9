#!/usr/bin/env python3
"""Benchmark: native transient engine vs ngspice on MPC-QP arrays of growing size (issue 11).

For each size n (variables; ``testing.mpc_qp(6, 4, n // 10)``): synthesize, realize with op-amp NICs
(``realize``'s default part OPA2365, ``ocs`` NICs with ``circuitqp.realize.REFERENCE``'s compensation, margins and
parasitics), and simulate a DAC update
(row inputs from 99 % to 100 % of their values, 10 ns ramp) for ``--stop`` seconds on ``--points`` output points,
natively (``transient(method="auto")``: the stiff integrator above 800 unknowns) and through ngspice 39 in the
killable worker (``run_transient_isolated``; ngspice's own settings: the deck's ``.options`` from the synthesis,
TMAX = the output step, default trapezoidal integration; ``--ng-timeout`` wall-clock limit). Each size runs in its own
child process so that the peak resident memory (ru_maxrss) is per size.

Reported per size: CPU time of the synthesis, the realization and the circuit set-up (``synth_cpu_s``,
``realize_cpu_s``, ``circuit_cpu_s``), MNA unknowns, nnz(G + C), native transient wall and CPU time (``time.process_time``; the
machine is shared, so CPU time is the figure to compare), ngspice wall time (or "timeout"), peak memory
(ru_maxrss of the size's process), the load average, the native readout's distance to the QP optimum at the end,
and whether it settled; ``counters`` holds the stages of the transient (``op_cpu_s``, ``integrate_cpu_s``,
``verdict_cpu_s``: operating point, integration, stability verdict). The native run records only the readout nets (``transient(nodes=readout.nodes)``: the
waveform storage is O(readout nets x points), not O(nets x points) - 3.2 GB at 10,000 variables otherwise).
``--json``: last line ``{"sizes", "native_s", "native_cpu_s", "ngspice_s", "growth_exponent",
"growth_exponent_wall"}`` (``growth_exponent``: slope of log native CPU time vs log nnz, least squares over the
sizes that finished; ``_wall`` the same for wall time; ngspice_s null where it did not finish). ``--ng-max-size``
skips ngspice above that many variables.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def one(n: int, stop: float, points: int, ng_timeout: float, ngspice: bool) -> dict:
    import resource

    from circuitqp import testing
    from circuitqp.realize import REFERENCE, Parasitics, input_step, realize
    from circuitqp.reference import solve_reference
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.transient import transient
    from circuitqp.synth import synthesize
    out = {"n": n}
    t0 = time.perf_counter()
    c0 = time.process_time()
    qp = testing.mpc_qp(6, 4, max(1, n // 10))
    design = synthesize(qp)
    out["synth_cpu_s"] = time.process_time() - c0
    c0 = time.process_time()
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    nl = realize(design.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_margin=REFERENCE["nic_margin"],
                 nic_min_headroom=REFERENCE["nic_min_headroom"], parasitics=par)
    out["realize_cpu_s"] = time.process_time() - c0
    vals = {c.name: c.value for c in nl.by_role("rowsrc")}
    for k, v in vals.items():
        nl[k].value = 0.99 * v
    nl = input_step(nl, vals, t_rise=1e-8)
    out["build_s"] = time.perf_counter() - t0
    c0 = time.process_time()
    ckt = Circuit(nl)
    out["circuit_cpu_s"] = time.process_time() - c0
    out["unknowns"] = ckt.N
    out["nnz"] = int((ckt.G + ckt.C).nnz)
    out["diodes"] = len(ckt.pl)
    step = stop / points
    out["load_before"] = os.getloadavg()
    t1 = time.perf_counter()
    c1 = time.process_time()
    try:
        res = transient(nl, step, stop, circuit=ckt, nodes=nl.readout.nodes)
        out["native_s"] = time.perf_counter() - t1
        out["native_cpu_s"] = time.process_time() - c1
        out["load_after"] = os.getloadavg()
        out["engine"] = res.engine
        out["stable"] = res.stable
        out["settling_time_s"] = res.settling_time
        out["counters"] = {k: v for k, v in res.counters.items() if isinstance(v, (int, float))}
        x = res.readout(nl.readout)[:, -1]
        out["error_vs_optimum"] = float(np.abs(x - solve_reference(qp).x).max())
    except Exception as exc:  # noqa: BLE001 - a benchmark reports failures, it does not stop on them
        out["native_s"] = None
        out["native_error"] = f"{type(exc).__name__}: {str(exc)[:200]}"
    if ngspice:
        from circuitqp.sim.ngspice_proc import run_transient_isolated
        t2 = time.perf_counter()
        try:
            run_transient_isolated(nl, step, stop, tmax=step, timeout=ng_timeout)
            out["ngspice_s"] = time.perf_counter() - t2
        except Exception as exc:  # noqa: BLE001
            out["ngspice_s"] = None
            out["ngspice_error"] = f"{type(exc).__name__}: {str(exc)[:160]}"
    out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="100,1000,10000", help="comma-separated numbers of QP variables")
    ap.add_argument("--stop", type=float, default=2e-3, help="simulated time (s)")
    ap.add_argument("--points", type=int, default=1000, help="output points")
    ap.add_argument("--ng-timeout", type=float, default=300.0, help="ngspice wall-clock limit per size (s)")
    ap.add_argument("--no-ngspice", action="store_true")
    ap.add_argument("--ng-max-size", type=int, default=None, help="no ngspice run above this many variables")
    ap.add_argument("--timeout", type=float, default=1800.0, help="wall-clock limit per size, both engines (s)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one is not None:
        print(json.dumps(one(a.one, a.stop, a.points, a.ng_timeout, not a.no_ngspice)))
        return 0
    rows = []
    for n in [int(s) for s in a.sizes.split(",") if s.strip()]:
        cmd = [sys.executable, os.path.abspath(__file__), "--one", str(n), "--stop", str(a.stop), "--points",
               str(a.points), "--ng-timeout", str(a.ng_timeout)] + \
            (["--no-ngspice"] if a.no_ngspice or (a.ng_max_size is not None and n > a.ng_max_size) else [])
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout)
            last = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
            row = json.loads(last[-1]) if last else {"n": n, "native_s": None,
                                                      "native_error": (p.stderr or "no output")[-300:]}
        except subprocess.TimeoutExpired:
            row = {"n": n, "native_s": None, "native_error": f"size timed out after {a.timeout:g} s"}
        rows.append(row)
        print(f"n={n}: unknowns {row.get('unknowns')}, nnz {row.get('nnz')}, native {row.get('native_s')} s wall "
              f"{row.get('native_cpu_s')} s CPU (load {row.get('load_before')} -> {row.get('load_after')}) "
              f"({row.get('engine', row.get('native_error', ''))}), ngspice {row.get('ngspice_s')} s "
              f"{row.get('ngspice_error', '')}, peak {row.get('peak_rss_mib', 0):.0f} MiB, error vs optimum "
              f"{row.get('error_vs_optimum')}, settled {row.get('settling_time_s')}", flush=True)
    ok = [r for r in rows if r.get("native_s")]
    expo = expo_wall = None
    if len(ok) >= 2:
        lnnz = np.log([r["nnz"] for r in ok])
        expo = float(np.polyfit(lnnz, np.log([r["native_cpu_s"] for r in ok]), 1)[0])
        expo_wall = float(np.polyfit(lnnz, np.log([r["native_s"] for r in ok]), 1)[0])
    if a.json:
        print(json.dumps({"rows": rows}, default=float))
        print(json.dumps({"sizes": [r["n"] for r in rows], "native_s": [r.get("native_s") for r in rows],
                          "native_cpu_s": [r.get("native_cpu_s") for r in rows],
                          "ngspice_s": [r.get("ngspice_s") for r in rows], "growth_exponent": expo,
                          "growth_exponent_wall": expo_wall}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
