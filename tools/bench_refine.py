#!/usr/bin/env python3
"""Hybrid iterative refinement benchmarks (circuitqp.refine; docs/refinement.md).

    .venv/bin/python tools/bench_refine.py random [--n 200] [--rounds 3] [--engine ideal|native|ngspice]
                                                  [--tolerance 1.0] [--seed 0] [--json OUT.json]
    .venv/bin/python tools/bench_refine.py mm [--rounds 50] [--timeout 300] [--only NAME ...] [--json OUT.json]

random: seeded random QPs (circuitqp.testing.random_qp, QP i from default_rng(seed + i); QPs the array cannot
realize (RangeError at synthesis) are skipped and counted, the next seed is drawn until N are realized), each on
its own board (board_seed = i) with ``--tolerance`` % resistors and the NIC set resistors trimmed to the realized
stars (``--nic-tol`` % mismatch, ``--nic-margin``; defaults 0 and 0: an exactly trimmed NIC). Prints the one-shot
median relative error, the fraction at <= 1e-6 (and 1e-5) after ``--rounds`` rounds, the median rate per round and
the modelled analog time. Errors: |x - x_ref|_inf / max(1, |x_ref|_inf), x_ref from casadi daqp (polished).

mm: the shared Maros-Meszaros subset (``$CIRCUITQP_SHARED``/maros_meszaros or /work/shared/maros_meszaros), ideal
engine on the nominal board (singular H: proximal rounds with rho from circuitqp.refine.choose_rho), each problem
in its own subprocess with a wall-clock ``--timeout`` (s). Solved = relative objective error <= 1e-6 and primal
infeasibility (certificate figure) <= 1e-6 within ``--rounds`` rounds; the table gives the rounds needed, the
modelled analog time, and why the rest fail.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def _board(args):
    return [{"name": "resistor_tol", "tol_pct": args.tolerance},
            {"name": "nic_mismatch", "tol_pct": args.nic_tol, "matched": True, "margin": args.nic_margin}]


def cmd_random(args) -> int:
    import numpy as np
    from circuitqp.errors import RangeError
    from circuitqp.refine import refine
    from circuitqp.testing import random_qp
    recs, skipped, failed = [], 0, 0
    i = 0
    t0 = time.perf_counter()
    while len(recs) < args.n:
        qp = random_qp(np.random.default_rng(args.seed + i), name=f"rand{args.seed + i}")
        i += 1
        try:
            r = refine(qp, engine=args.engine, rounds=args.rounds, board=_board(args), board_seed=i - 1,
                       timeout=args.timeout, stop_kkt=0.0 if args.engine != "ngspice" else 1e-13,
                       accelerate=args.accelerate, scale_variables=args.scale_variables)
        except RangeError:
            skipped += 1
            continue
        except Exception as exc:  # noqa: BLE001 - a failed sample is a result
            failed += 1
            recs.append({"seed": args.seed + i - 1, "error": f"{type(exc).__name__}: {exc}"[:200]})
            if args.verbose:
                print(json.dumps({"record": recs[-1]}), flush=True)
            continue
        errs = [rr.rel_error for rr in r.rounds]
        final = errs[min(args.rounds, len(errs) - 1)]
        recs.append({"seed": args.seed + i - 1, "n": qp.n, "p": qp.p, "q": qp.q, "errors": errs, "final": final,
                     "modes": [rr.mode for rr in r.rounds], "solves": [rr.retries + 1 for rr in r.rounds],
                     "analog_time_s": r.analog_time_s, "kkt": [rr.kkt for rr in r.rounds]})
        if args.verbose:
            print(json.dumps({"record": recs[-1]}), flush=True)
    ok = [r for r in recs if "error" not in r]
    one = np.array([r["errors"][0] for r in ok])
    fin = np.array([r["final"] for r in ok])
    rates = np.array([(r["final"] / r["errors"][0]) ** (1.0 / max(len(r["errors"]) - 1, 1)) for r in ok
                      if r["errors"][0] > 0 and r["final"] > 0])
    summary = {"engine": args.engine, "rounds": args.rounds, "tolerance_pct": args.tolerance,
               "accelerate": args.accelerate, "scale_variables": args.scale_variables,
               "load_end": os.getloadavg()[0], "cpu_s": time.process_time(),
               "nic_tol_pct": args.nic_tol, "nic_margin": args.nic_margin, "problems": len(recs),
               "skipped_unrealizable": skipped, "failed": failed,
               "one_shot_median_rel_error": float(np.median(one)) if one.size else None,
               "final_median_rel_error": float(np.median(fin)) if fin.size else None,
               # over every realized problem: a run that failed counts as not reaching the target
               "fraction_le_1e-6": float(np.sum(fin <= 1e-6) / len(recs)) if recs else None,
               "fraction_le_1e-5": float(np.sum(fin <= 1e-5) / len(recs)) if recs else None,
               "median_rate_per_round": float(np.median(rates)) if rates.size else None,
               "median_analog_time_s": float(np.median([r["analog_time_s"] for r in ok])) if ok else None,
               "median_solves": float(np.median([sum(r["solves"]) for r in ok])) if ok else None,
               "wall_s": time.perf_counter() - t0}
    print(json.dumps(summary, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "records": recs}, fh)
    return 0


def _mm_child(path: str, rounds: int) -> None:   # runs in the subprocess; prints one JSON line per stage
    import numpy as np
    from circuitqp.io import load_problem
    from circuitqp.refine import refine
    rec = {"name": os.path.splitext(os.path.basename(path))[0]}
    t = time.perf_counter()
    try:
        qp = load_problem(path)
        rec.update(n=qp.n, p=qp.p, q=qp.q)
        r = refine(qp, engine="ideal", rounds=rounds, stop_kkt=1e-12,
                   stop_when=lambda rr: rr.obj_error is not None and rr.obj_error <= 1e-6
                   and rr.certificate.primal_infeasibility <= 1e-6)
    except Exception as exc:  # noqa: BLE001 - the table records every failure
        rec.update(error=f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:240],
                   wall_s=time.perf_counter() - t)
        print(json.dumps(rec), flush=True)
        return
    solved_at = None
    for rr in r.rounds:
        if rr.obj_error is not None and rr.obj_error <= 1e-6 and rr.certificate.primal_infeasibility <= 1e-6:
            solved_at = rr.k
            break
    t_an = float(np.cumsum([rr.time["total"] for rr in r.rounds])[solved_at if solved_at is not None else -1])
    last = r.rounds[-1]
    rec.update(rho=r.rho, rho_rule=r.rho_rule, solved_at=solved_at, analog_time_s=t_an,
               obj_error=[rr.obj_error for rr in r.rounds], infeas=[rr.certificate.primal_infeasibility
                                                                  for rr in r.rounds],
               final_obj_error=last.obj_error, final_infeas=last.certificate.primal_infeasibility,
               modes="".join(rr.mode[0] for rr in r.rounds), wall_s=time.perf_counter() - t)
    print(json.dumps(rec), flush=True)


def cmd_mm(args) -> int:
    from circuitqp.data import maros_meszaros_dir
    d = maros_meszaros_dir()
    if not d.exists():
        d = type(d)("/work/shared/maros_meszaros")
    files = sorted(p for p in os.listdir(d) if p.endswith(".mat"))
    if args.only:
        files = [f for f in files if os.path.splitext(f)[0] in set(args.only)]
    rows = []
    for f in files:
        t = time.perf_counter()
        try:
            out = subprocess.run([sys.executable, __file__, "_child", str(d / f), str(args.rounds)],
                                 capture_output=True, text=True, timeout=args.timeout)
            lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
            rec = json.loads(lines[-1]) if lines else {"name": f[:-4], "error": "no output: " +
                                                       out.stderr.strip().splitlines()[-1][:200]
                                                       if out.stderr.strip() else "no output"}
        except subprocess.TimeoutExpired:
            rec = {"name": f[:-4], "error": f"timeout after {args.timeout:g} s", "wall_s": time.perf_counter() - t}
        rows.append(rec)
        print(json.dumps({k: v for k, v in rec.items() if k not in ("obj_error", "infeas")}), flush=True)
    solved = [r for r in rows if r.get("solved_at") is not None]
    print(f"solved {len(solved)} of {len(rows)} (<= 1e-6 relative objective and infeasibility within "
          f"{args.rounds} rounds)")
    print("| problem | n | rho | rounds | analog time (ms) | final obj err | final infeas | why not |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        why = r.get("error", "") if r.get("solved_at") is None else ""
        if not why and r.get("solved_at") is None:
            why = f"not within {args.rounds} rounds"
        fmt = (lambda v: f"{v:.2g}" if isinstance(v, (int, float)) else "-")
        print(f"| {r['name']} | {r.get('n', '-')} | {fmt(r.get('rho'))} | {r.get('solved_at', '-')} | "
              f"{fmt(1e3 * r['analog_time_s']) if 'analog_time_s' in r else '-'} | {fmt(r.get('final_obj_error'))} "
              f"| {fmt(r.get('final_infeas'))} | {why} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh)
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_child":
        _mm_child(argv[1], int(argv[2]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("random")
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--engine", choices=["ideal", "native", "ngspice"], default="ideal")
    p.add_argument("--tolerance", type=float, default=1.0, help="resistor tolerance (%%)")
    p.add_argument("--nic-tol", type=float, default=0.0, help="NIC set-resistor mismatch (%%)")
    p.add_argument("--nic-margin", type=float, default=0.0, help="NIC conductance margin (fraction)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=20.0, help="ngspice wall-clock limit per run (s)")
    p.add_argument("--json", default=None)
    p.add_argument("-v", "--verbose", action="store_true")
    p.add_argument("--accelerate", choices=["anderson", "none"], default="anderson",
                   help="Krylov (Anderson) combination of the rounds, or the stationary correction")
    p.add_argument("--scale-variables", choices=["none", "auto", "always"], default="none",
                   help="none (default): QPs the unscaled array cannot realize are skipped and redrawn, as in the "
                        "issue's population; auto: they are solved with circuitqp.refine.column_scaling")
    p.set_defaults(func=cmd_random)
    p = sub.add_parser("mm")
    p.add_argument("--rounds", type=int, default=50)
    p.add_argument("--timeout", type=float, default=300.0)
    p.add_argument("--only", nargs="*", default=None)
    p.add_argument("--json", default=None)
    p.set_defaults(func=cmd_mm)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
