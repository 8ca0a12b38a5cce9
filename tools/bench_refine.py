#!/usr/bin/env python3
"""Hybrid iterative refinement benchmarks (circuitqp.refine; docs/refinement.md).

    .venv/bin/python tools/bench_refine.py random [--n 200] [--rounds 3] [--engine ideal|native|ngspice]
                                                  [--tolerance 1.0] [--seed 0] [--json OUT.json]
                                                  [--accelerate krylov|anderson|none]   # default: refine's auto
                                                  [--krylov-norm error|residual]        # default: refine's
    .venv/bin/python tools/bench_refine.py mm [--rounds 50] [--cpu-limit 120] [--only NAME ...] [--json OUT.json]

random: seeded random QPs (circuitqp.testing.random_qp, QP i from default_rng(seed + i); QPs the array cannot
realize (RangeError at synthesis) are skipped and counted, the next seed is drawn until N are realized), each on
its own board (board_seed = i) with ``--tolerance`` % resistors and the NIC set resistors trimmed to the realized
stars (``--nic-tol`` % mismatch, ``--nic-margin``; defaults 0 and 0: an exactly trimmed NIC). Prints the one-shot
median relative error, the fraction at <= 1e-6 (and 1e-5) after ``--rounds`` rounds, the median rate per round and
the modelled analog time. Errors: |x - x_ref|_inf / max(1, |x_ref|_inf), x_ref from casadi daqp (polished).

mm: the shared Maros-Meszaros subset (``$CIRCUITQP_SHARED``/maros_meszaros or /work/shared/maros_meszaros), ideal
engine on the nominal board (singular H: proximal rounds with rho from circuitqp.refine.choose_rho), each problem
in its own subprocess limited to ``--cpu-limit`` CPU seconds (RLIMIT_CPU; the wall clock of a shared machine is
not a fair limit; ``--timeout`` is only a wall-clock safety net). Solved = on the original problem, a round's
certificate (circuitqp.certificate) has primal infeasibility <= 1e-6 and relative objective error
|f(x) - f_ref| / max(1, |f_ref|) <= 1e-6 against the better of casadi daqp / qpoases, within ``--rounds`` rounds;
the table gives the rounds needed, the modelled analog time, the CPU seconds and why the rest fail (one class each).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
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
                       scale_variables=args.scale_variables,
                       **({"accelerate": args.accelerate} if args.accelerate else {}),
                       **({"krylov_norm": args.krylov_norm} if args.krylov_norm else {}))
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
                     "analog_time_s": r.analog_time_s, "kkt": [rr.kkt for rr in r.rounds], "rho": r.rho,
                     "stopped": r.stopped, "round0_relaxation": getattr(r, "round0_relaxation", 0.0),
                     "working_rows": r.rounds[0].active + qp.q})
        if args.verbose:
            print(json.dumps({"record": recs[-1]}), flush=True)
    ok = [r for r in recs if "error" not in r]
    one = np.array([r["errors"][0] for r in ok])
    fin = np.array([r["final"] for r in ok])
    rates = np.array([(r["final"] / r["errors"][0]) ** (1.0 / max(len(r["errors"]) - 1, 1)) for r in ok
                      if r["errors"][0] > 0 and r["final"] > 0])
    summary = {"engine": args.engine, "rounds": args.rounds, "tolerance_pct": args.tolerance,
               "accelerate": args.accelerate or "default", "scale_variables": args.scale_variables,
               "krylov_norm": args.krylov_norm or "default",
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
               "wall_s": time.perf_counter() - t0,
               "misses_by_cause": _random_misses(recs)}
    print(json.dumps(summary, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "records": recs}, fh)
    return 0


def _random_why(r: dict, target: float = 1e-6) -> str:
    """Why one random run missed ``target`` after its rounds, one class (docs/refinement.md "Measured"):
    failed (no run: e.g. no board operating point even relaxed), stopped (the rounds ended early), proximal
    (rho > 0), active set not settling (a fallback/rejected/relaxed round), near miss (identified, <= 3 x target),
    slow (identified, one diode state, further); prefixed "round 0 relaxed, then" when round 0 was."""
    if "error" in r:
        return "failed: " + r["error"].split(":")[0]
    pre = "round 0 relaxed, then " if r["modes"][0] == "relaxed" else ""
    if r.get("stopped"):
        return pre + "stopped"
    if r.get("rho", 0.0) > 0:
        return pre + "proximal (rho > 0)"
    if any(m in ("fallback", "rejected", "relaxed") for m in r["modes"][1:]):
        return pre + "active set not settling"
    return pre + ("identified near miss (<= 3x)" if r["final"] <= 3 * target else "identified slow")


def _random_misses(recs: list, target: float = 1e-6) -> dict:
    """{class: [seeds]} of the runs that missed ``target`` (:func:`_random_why`)."""
    out = {}
    for r in recs:
        if "error" in r or not r["final"] <= target:
            out.setdefault(_random_why(r, target), []).append(r["seed"])
    return out


def _mm_reference(qp):
    """Both casadi references (daqp, qpoases) -> (best, info): the best is the more feasible (then the lower
    objective) of the two; info says whether they disagree by more than 1e-6 relative objective."""
    from circuitqp.reference import solve_reference
    refs = {}
    for s in ("daqp", "qpoases"):
        try:
            refs[s] = solve_reference(qp, s)
        except Exception as exc:  # noqa: BLE001 - one reference failing is recorded, the other is used
            refs[s] = f"{type(exc).__name__}: {str(exc)[:100]}"
    ok = {s: r for s, r in refs.items() if not isinstance(r, str)}
    if not ok:
        raise RuntimeError(f"no reference solution: {refs}")
    scale = {s: max(1.0, float(abs(r.x).max(initial=0.0))) for s, r in ok.items()}
    viol = {s: qp.max_violation(r.x) / scale[s] for s, r in ok.items()}
    best = min(ok, key=lambda s: (viol[s] > 1e-9, ok[s].objective if viol[s] <= 1e-9 else viol[s]))
    info = {"ref_solver": best, **{f"ref_{s}": (float(r.objective) if not isinstance(r, str) else r)
                                   for s, r in refs.items()},
            **{f"ref_{s}_infeas": float(v) for s, v in viol.items()}}
    if len(ok) == 2:
        a, b = ok["daqp"].objective, ok["qpoases"].objective
        info["ref_disagree"] = float(abs(a - b) / max(1.0, abs(ok[best].objective)))
    return ok[best], info


def _mm_child(path: str, rounds: int, cpu_limit: float, refine_kw: dict | None = None) -> None:
    """One Maros-Meszaros problem (runs in the subprocess under RLIMIT_CPU = ``cpu_limit`` s; prints one JSON
    line). Solved = on the ORIGINAL problem, a round's certificate (circuitqp.certificate) has primal infeasibility
    <= 1e-6 and |f(x) - f_ref| / max(1, |f_ref|) <= 1e-6 against the better of casadi daqp / qpoases."""
    import resource
    import signal

    import numpy as np
    from circuitqp.io import load_problem
    from circuitqp.refine import refine

    class _CPULimit(Exception):
        pass

    def _on_xcpu(signum, frame):
        # past the soft limit the kernel repeats SIGXCPU every CPU second: raise once, then let the record print
        signal.signal(signal.SIGXCPU, signal.SIG_IGN)
        raise _CPULimit()

    if cpu_limit > 0:
        signal.signal(signal.SIGXCPU, _on_xcpu)
        lim = int(np.ceil(cpu_limit))
        resource.setrlimit(resource.RLIMIT_CPU, (lim, lim + 20))
    rec = {"name": os.path.splitext(os.path.basename(path))[0], "stage": "load"}
    t = time.perf_counter()
    prog = []                       # per round: (k, mode, obj_error, infeas, cpu_s) as the run goes

    def cpu():
        return time.process_time()

    def stop(rr):
        oe, pi = rr.obj_error, rr.certificate.primal_infeasibility
        prog.append((rr.k, rr.mode, oe, pi, cpu()))
        rec["stage"] = f"round {rr.k + 1}"
        return oe is not None and oe <= 1e-6 and pi <= 1e-6

    r = None
    try:
        qp = load_problem(path)
        rec.update(n=qp.n, p=qp.p, q=qp.q, m=qp.p + qp.q)
        rec["stage"] = "reference"
        ref, info = _mm_reference(qp)
        rec.update(info)
        rec["cpu_reference_s"] = cpu()
        rec["stage"] = "synthesis + round 0"
        r = refine(qp, engine="ideal", rounds=rounds, stop_kkt=1e-12, stop_when=stop, **(refine_kw or {}))
    except _CPULimit:
        rec["error"] = f"CPU limit {cpu_limit:g} s reached in {rec['stage']}"
    except Exception as exc:  # noqa: BLE001 - the table records every failure
        rec["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:240]
    if cpu_limit > 0:
        signal.signal(signal.SIGXCPU, signal.SIG_IGN)     # the record below is printed whatever the CPU used
    rec["cpu_s"] = cpu()
    rec["wall_s"] = time.perf_counter() - t
    if prog:
        rec["progress"] = [[k, m, oe, pi, round(c, 2)] for k, m, oe, pi, c in prog]
    if r is None:
        print(json.dumps(rec), flush=True)
        return
    # the verdict on the original problem (a variable-scaled run is certified again on it by refine._unscale)
    fref = float(ref.objective)
    objerr = [float(abs(rr.certificate.objective - fref) / max(1.0, abs(fref))) for rr in r.rounds]
    infeas = [float(rr.certificate.primal_infeasibility) for rr in r.rounds]
    solved_at = next((rr.k for rr, oe, pi in zip(r.rounds, objerr, infeas) if oe <= 1e-6 and pi <= 1e-6), None)
    upto = r.rounds if solved_at is None else r.rounds[:solved_at + 1]
    rec.update(rho=r.rho, rho_rule=r.rho_rule, solved_at=solved_at, rounds_run=r.rounds[-1].k,
               analog_time_s=float(sum(rr.time["total"] for rr in upto)),
               solves=int(sum(rr.retries + 1 for rr in upto)), obj_error=objerr, infeas=infeas,
               final_obj_error=objerr[-1], final_infeas=infeas[-1], stopped=r.stopped,
               modes="".join(rr.mode[0] for rr in r.rounds), scaled="variables scaled" in r.rho_rule)
    print(json.dumps(rec), flush=True)


def _mm_refine_kw(args) -> dict:
    """The refine() keywords the mm options set (only those given: the rest stay refine's defaults)."""
    kw = {}
    if getattr(args, "reject_growth", None) is not None:
        kw["reject_growth"] = float(args.reject_growth)
    if getattr(args, "accelerate", None) is not None:
        kw["accelerate"] = args.accelerate
    return kw


def _mm_why(r: dict, rounds: int) -> str:
    """Why a problem was not solved, as one class (the table's last column)."""
    err = r.get("error", "")
    if r.get("solved_at") is not None:
        return ""
    if err.startswith("CPU limit"):
        return err
    if "_CPULimit" in err:      # the limit hit outside the recorded stages (the child printed nothing)
        return "CPU limit reached (stage not recorded)"
    if err.startswith("wall-clock"):
        return err
    if "RangeError" in err:
        low = err.lower()
        kind = ("resistor range" if ("resistor" in low or "ohm" in low or "dynamic range" in low)
                else "rail range" if ("span" in low or " v " in low or "volt" in low) else "size")
        return f"realization refused ({kind}): {err[12:150]}"
    if "InfeasibleError" in err or "no consistent" in err or "operating point" in err:
        return f"no board operating point: {err[:150]}"
    if err:
        return err[:160]
    if r.get("ref_disagree", 0.0) > 1e-6:
        return f"reference solvers disagree ({r['ref_disagree']:.2g} rel. objective)"
    if r.get("stopped"):
        return f"stopped: {r['stopped'][:120]}"
    oe, pi = r.get("obj_error") or [None], r.get("infeas") or [None]
    if pi[-1] is not None and pi[-1] > 1e-6 and oe[-1] <= 1e-6:
        return f"infeasibility floor ({pi[-1]:.2g})"
    modes = r.get("modes", "")
    bad = sum(c in "fr" for c in modes[1:])
    if bad > len(modes[1:]) / 3:
        return f"active set not settling ({bad} of {len(modes) - 1} rounds fallback/rejected)"
    if len(oe) > 2 and oe[0] and oe[-1] and oe[-1] > 0:
        rate = (oe[-1] / oe[0]) ** (1.0 / (len(oe) - 1))
        return f"proximal rounds contracting too slowly (obj. error x{rate:.3g} per round)"
    return f"not within {rounds} rounds"


def cmd_mm(args) -> int:
    import resource

    from circuitqp.data import maros_meszaros_dir
    d = maros_meszaros_dir()
    if not d.exists():
        d = type(d)("/work/shared/maros_meszaros")
    print(f"problems from {d}", flush=True)
    if args.table_from:         # print the table of saved runs (shards); a later file's row replaces an earlier one
        merged = {}
        for path in args.table_from:
            with open(path) as fh:
                for r in json.load(fh):
                    merged[r["name"]] = {**r, "source": os.path.basename(path)}
        rows = [merged[k] for k in sorted(merged)]
        _mm_table(rows, args, 0.0)
        return 0
    files = sorted(p for p in os.listdir(d) if p.endswith(".mat"))
    if args.only:
        files = [f for f in files if os.path.splitext(f)[0] in set(args.only)]
    rows = []
    t_all = time.perf_counter()
    for f in files:
        t = time.perf_counter()
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        c0 = ru.ru_utime + ru.ru_stime
        try:
            out = subprocess.run([sys.executable, __file__, "_child", str(d / f), str(args.rounds),
                                  str(args.cpu_limit), json.dumps(_mm_refine_kw(args))], capture_output=True,
                                 text=True, timeout=args.timeout)
            lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
            rec = json.loads(lines[-1]) if lines else {"name": f[:-4], "error": "no output: " +
                                                       out.stderr.strip().splitlines()[-1][:200]
                                                       if out.stderr.strip() else "no output"}
            if not lines and args.cpu_limit > 0 and out.returncode in (-signal.SIGKILL, -signal.SIGXCPU):
                # SIGXCPU arrived inside native code (SuperLU): the hard limit (soft + 20 s) killed the child
                rec["error"] = (f"CPU limit {args.cpu_limit:g} s reached (child killed at the hard limit, stage "
                                f"not recorded)")
        except subprocess.TimeoutExpired:
            rec = {"name": f[:-4], "error": f"wall-clock safety limit {args.timeout:g} s"}
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        rec["cpu_children_s"] = ru.ru_utime + ru.ru_stime - c0     # the child and its workers (MAT reader)
        rec["wall_s"] = time.perf_counter() - t
        rec["load"] = os.getloadavg()[0]
        rec["why"] = _mm_why(rec, args.rounds)
        rows.append(rec)
        print(json.dumps({k: v for k, v in rec.items() if k not in ("obj_error", "infeas", "progress")}),
              flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh)
    _mm_table(rows, args, time.perf_counter() - t_all)
    return 0


def _mm_table(rows: list, args, wall: float) -> None:
    """Print the solved count, the causes and the Markdown table of ``rows`` (records of :func:`_mm_child`)."""
    solved = [r for r in rows if r.get("solved_at") is not None]
    how = (f"{args.rounds} rounds; CPU limit {args.cpu_limit:g} s per problem; wall {wall:.0f} s" if not
           args.table_from else f"the rounds and CPU limit the saved runs used; merged from {len(args.table_from)} "
                                f"file(s)")
    print(f"solved {len(solved)} of {len(rows)} (<= 1e-6 relative objective and infeasibility within {how})")
    causes = {}
    for r in rows:
        if r.get("solved_at") is None:
            c = r["why"].split(":")[0].split(" (")[0].split(" reached")[0]
            causes[c] = causes.get(c, 0) + 1
    print("unsolved by cause: " + ", ".join(f"{c} {k}" for c, k in sorted(causes.items(), key=lambda t: -t[1])))
    print("| problem | n | m | rho | rounds | analog time (ms) | CPU (s) | result | why not |")
    print("|---|---|---|---|---|---|---|---|---|")
    fmt = (lambda v: f"{v:.2g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else "-")
    for r in rows:
        at = r.get("solved_at")
        res = (f"solved (obj {fmt(r['obj_error'][at])}, infeas {fmt(r['infeas'][at])})" if at is not None and
               "obj_error" in r else "solved" if at is not None else
               f"obj {fmt(r.get('final_obj_error'))}, infeas {fmt(r.get('final_infeas'))}"
               if "final_obj_error" in r else "-")
        print(f"| {r['name']} | {r.get('n', '-')} | {r.get('m', '-')} | {fmt(r.get('rho'))} | "
              f"{r.get('solved_at', '-') if r.get('solved_at') is not None else '-'} | "
              f"{fmt(1e3 * r['analog_time_s']) if 'analog_time_s' in r else '-'} | "
              f"{r['cpu_children_s']:.1f} | {res} | {r['why']} |")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_child":
        _mm_child(argv[1], int(argv[2]), float(argv[3]) if len(argv) > 3 else 0.0,
                  json.loads(argv[4]) if len(argv) > 4 else None)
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
    p.add_argument("--accelerate", choices=["krylov", "anderson", "none"], default=None,
                   help="combination of the rounds: krylov (flexible GMRES on the exact residual), anderson "
                        "(the board's predicted correction), none (stationary); default: refine's")
    p.add_argument("--krylov-norm", choices=["error", "residual"], default=None,
                   help="refine's krylov_norm (what the Krylov combination minimizes); default: refine's")
    p.add_argument("--scale-variables", choices=["none", "auto", "always"], default="none",
                   help="none (default): QPs the unscaled array cannot realize are skipped and redrawn, as in the "
                        "issue's population; auto: they are solved with circuitqp.refine.column_scaling")
    p.set_defaults(func=cmd_random)
    p = sub.add_parser("mm")
    p.add_argument("--rounds", type=int, default=50)
    p.add_argument("--cpu-limit", type=float, default=120.0,
                   help="CPU seconds per problem (RLIMIT_CPU in its child process; 0 = none)")
    p.add_argument("--timeout", type=float, default=7200.0, help="wall-clock safety limit per problem (s)")
    p.add_argument("--only", nargs="*", default=None)
    p.add_argument("--reject-growth", type=float, default=None,
                   help="refine's reject_growth (0 = off); default: refine's")
    p.add_argument("--accelerate", choices=["auto", "krylov", "anderson", "none"], default=None,
                   help="refine's accelerate; default: refine's")
    p.add_argument("--json", default=None)
    p.add_argument("--table-from", nargs="*", default=None, metavar="JSON",
                   help="print the table of saved --json runs instead of running (later files replace rows)")
    p.set_defaults(func=cmd_mm)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
