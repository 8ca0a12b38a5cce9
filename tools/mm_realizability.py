#!/usr/bin/env python3
"""Which shared Maros–Meszaros problems the resistor array can realize, and how accurately.

    .venv/bin/python tools/mm_realizability.py [--timeout 60] [--ngspice-timeout 20] [--regularize 1e-4 1e-2]
                                               [--only NAME ...] [--jobs 1] [--json OUT.json] [--markdown OUT.md]
    .venv/bin/python tools/mm_realizability.py --profile DUALC1      # cProfile of one problem, in-process

Each problem runs in its own subprocess with a wall-clock timeout (s). Stages, each timed: load, ``synthesize``
(the exception type and message when it fails), casadi reference (daqp, qpoases fallback; when the daqp point
violates the constraints, qpoases is tried too and the more feasible point is used), the ideal circuit
(``Design.solve_ideal``) and ngspice ``.op`` on the exported netlist. Errors are max|x - x_ref| / max(1, max|x_ref|).
A timed-out problem keeps the stages it finished (the child prints its record after every stage).
For a problem whose H is singular (NotPositiveDefiniteError) the tool also tries ``synthesize(qp, regularize=EPS)``
with EPS = f * max|H_ij| for each factor f given (the first that synthesizes wins) and reports what EPS*I costs: the
change of the reference optimum (x and objective) against the unregularized one.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

STAGES = ("load", "synth", "reference", "ideal", "ngspice")


def _rel(x, ref) -> float:
    import numpy as np
    return float(np.abs(x - ref).max(initial=0.0) / max(1.0, float(np.abs(ref).max(initial=0.0))))


def _err(exc) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300]


def _emit(rec: dict) -> None:
    """Progress line (the parent keeps the last one when the problem times out)."""
    rec["stage_done"] = max((st for st in STAGES if rec.get(st + "_s") is not None or rec.get("reg_" + st + "_s")
                             is not None), key=STAGES.index, default="")
    print(json.dumps(rec), flush=True)


def _circuit(qp, get_ref, rec: dict, ngspice_timeout: float, regularize: float = 0.0, prefix: str = "") -> bool:
    """synth -> (reference: ``get_ref()``) -> ideal -> ngspice for one (possibly regularized) QP; fills rec; True
    when synthesis succeeded."""
    from circuitqp.sim.ngspice_proc import run_op_isolated as run_op
    from circuitqp.synth import synthesize
    t = time.perf_counter()
    try:
        d = synthesize(qp, regularize=regularize)
    except Exception as exc:  # noqa: BLE001 - the report records every failure
        rec[prefix + "synth_s"] = time.perf_counter() - t
        rec[prefix + "synth_error"] = _err(exc)
        rec[prefix + "synth_error_type"] = type(exc).__name__
        return False
    rec[prefix + "synth_s"] = time.perf_counter() - t
    _emit(rec)
    ref = get_ref()
    if ref is None:
        return True
    s = d.summary()
    rec[prefix + "summary"] = {k: s[k] for k in ("nodes", "resistors", "negative_resistors", "diodes",
                                                 "r_min_ohm", "r_max_ohm", "hessian_error", "kappa",
                                                 "volts_per_unit", "clamped_rows")}
    rec[prefix + "signal_V"] = float(d.volts_per_unit * max(abs(ref.x).max(initial=0.0), 0.0))
    t = time.perf_counter()
    try:
        rec[prefix + "ideal_error"] = _rel(d.solve_ideal(), ref.x)
    except Exception as exc:  # noqa: BLE001
        rec[prefix + "ideal_fail"] = _err(exc)
    rec[prefix + "ideal_s"] = time.perf_counter() - t
    _emit(rec)
    t = time.perf_counter()
    try:
        rec[prefix + "ngspice_error"] = _rel(d.netlist.readout.apply(run_op(d.netlist, timeout=ngspice_timeout)),
                                             ref.x)
    except Exception as exc:  # noqa: BLE001
        rec[prefix + "ngspice_fail"] = _err(exc)
    rec[prefix + "ngspice_s"] = time.perf_counter() - t
    return True


def _reference(qp, rec: dict):
    """casadi reference (daqp; qpoases when daqp's point is infeasible or daqp fails); None on failure."""
    import numpy as np
    from circuitqp.reference import solve_reference
    t = time.perf_counter()
    try:
        ref = solve_reference(qp)
        viol = float(qp.max_violation(ref.x))
        rec["reference_violation"] = viol
        if viol > 1e-9 * max(1.0, float(np.abs(ref.x).max(initial=0.0))):
            # daqp sometimes reports success at an infeasible point (QPCBLEND: 6e-6): cross-check with qpoases
            try:
                alt = solve_reference(qp, "qpoases")
                va = float(qp.max_violation(alt.x))
                rec["reference_note"] = (f"{ref.solver} point violates constraints by {viol:.2g}; qpoases: {va:.2g}, "
                                         f"points differ by {_rel(alt.x, ref.x):.2g}")
                if va < viol:
                    ref, rec["reference_violation"] = alt, va
            except Exception as exc:  # noqa: BLE001
                rec["reference_note"] = f"{ref.solver} violation {viol:.2g}; qpoases failed: {_err(exc)}"
        rec["reference_solver"] = ref.solver
        rec["reference_objective"] = float(ref.objective)
    except Exception as exc:  # noqa: BLE001
        ref = None
        rec["reference_fail"] = _err(exc)
    rec["reference_s"] = time.perf_counter() - t
    return ref


def run_one(path: str, ngspice_timeout: float, regularize: float) -> dict:
    """All stages for one .mat file (in this process); returns the record."""
    import numpy as np
    from circuitqp.io import load_problem
    from circuitqp.reference import solve_reference
    rec = {"problem": os.path.splitext(os.path.basename(path))[0]}
    t = time.perf_counter()
    qp = load_problem(path)
    rec["load_s"] = time.perf_counter() - t
    rec.update(n=qp.n, rows=int(qp.p + qp.q), ineq=int(qp.p), eq=int(qp.q),
               bounds=int(np.isfinite(qp.lb).sum() + np.isfinite(qp.ub).sum()), nnz_H=int(qp.H.nnz))
    _emit(rec)
    state = {}

    def get_ref():
        if "ref" in state:
            return state["ref"]
        state["ref"] = ref = _reference(qp, rec)
        _emit(rec)
        return ref

    ok = _circuit(qp, get_ref, rec, ngspice_timeout)
    if not ok and rec.get("synth_error_type") == "NotPositiveDefiniteError":
        # what does EPS*I cost? EPS = factor * max|H_ij|; first factor that synthesizes wins
        import scipy.sparse as sp
        hmax = max(float(abs(qp.H).max()), 1.0) if qp.H.nnz else 1.0
        ref = get_ref()
        for fac in regularize if ref is not None else []:
            eps = fac * hmax
            reg = {"reg_factor": fac, "reg_eps": eps}
            qr = qp.replace(H=qp.H + eps * sp.identity(qp.n, format="csr"))
            t = time.perf_counter()
            try:
                rref = solve_reference(qr)
            except Exception as exc:  # noqa: BLE001
                reg["reg_fail"] = _err(exc)
                rec.update(reg)
                continue
            reg["reg_x_change"] = _rel(rref.x, ref.x)
            reg["reg_obj_change"] = float(abs(qp.objective(rref.x) - ref.objective) / max(1.0, abs(ref.objective)))
            reg["reg_reference_s"] = time.perf_counter() - t
            for k in [k for k in rec if k.startswith("reg_")]:
                del rec[k]
            rec.update(reg)
            if _circuit(qp, lambda: rref, rec, ngspice_timeout, regularize=eps, prefix="reg_"):
                break
    return rec


def _subprocess(path: str, a) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--one", path, "--ngspice-timeout", str(a.ngspice_timeout),
           "--regularize", *map(str, a.regularize)]
    t = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout)
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        part = [ln for ln in out.splitlines() if ln.startswith("{")]
        rec = json.loads(part[-1]) if part else {"problem": os.path.splitext(os.path.basename(path))[0]}
        rec.update(timeout=a.timeout, wall_s=time.perf_counter() - t)
        return rec
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode or not lines:
        return {"problem": os.path.splitext(os.path.basename(path))[0], "crash": (p.stderr or p.stdout)[-300:],
                "wall_s": time.perf_counter() - t}
    rec = json.loads(lines[-1])
    rec["wall_s"] = time.perf_counter() - t
    return rec


def _g(v) -> str:
    return "–" if v is None else f"{v:.2g}"


def reason(r: dict) -> str:
    if "timeout" in r:
        nxt = {"": "load", "load": "synthesize", "synth": "reference", "reference": "ideal DC",
               "ideal": "ngspice", "ngspice": "regularized retry"}[r.get("stage_done", "")]
        if "synth_error" in r:
            nxt = "reference / regularized retry"
        return f"timeout (> {r['timeout']:g} s) in {nxt}" + (f" ({r['synth_error']})" if "synth_error" in r else "")
    if "crash" in r:
        return "crash: " + r["crash"].strip().splitlines()[-1][:120]
    if "reference_fail" in r:
        return "reference failed: " + r["reference_fail"]
    if "synth_error" in r:
        return r["synth_error"].replace(" (pass --regularize EPS to add EPS*I explicitly)", "").replace("|", "/")
    return ""


def markdown(recs: list, cmd: str) -> str:
    out = [f"Produced by `{cmd}`.", "",
           "| problem | n | rows | realizable? | reason / note | ideal error | ngspice error | synth s | ngspice s |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        ok = "synth_error" not in r and "summary" in r
        note = reason(r)
        if "reference_note" in r:
            note = (note + "; " if note else "") + "reference: " + r["reference_note"] + f" (used {r['reference_solver']})"
        if ok and "ideal_fail" in r:
            note = "ideal DC failed: " + r["ideal_fail"]
        if ok and "ngspice_fail" in r:
            note = (note + "; " if note else "") + "ngspice: " + r["ngspice_fail"][:120]
        if "reg_eps" in r:
            if "reg_summary" in r:
                note += (f"; with regularize={r['reg_eps']:.3g}: realizable, optimum moves {_g(r['reg_x_change'])} "
                         f"(x), {_g(r['reg_obj_change'])} (objective); ideal {_g(r.get('reg_ideal_error'))}, "
                         f"ngspice {_g(r.get('reg_ngspice_error'))} vs the regularized optimum")
            elif "reg_synth_error" in r:
                note += f"; with regularize={r['reg_eps']:.3g}: {r['reg_synth_error'][:160]}"
            elif "reg_fail" in r:
                note += f"; regularized reference failed: {r['reg_fail'][:100]}"
        out.append(f"| {r['problem']} | {r.get('n', '?')} | {r.get('rows', '?')} | {'yes' if ok else 'no'} | "
                   f"{note.replace('|', '/')} | {_g(r.get('ideal_error'))} | {_g(r.get('ngspice_error'))} | "
                   f"{_g(r.get('synth_s'))} | {_g(r.get('ngspice_s'))} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--timeout", type=float, default=60.0, help="wall-clock limit per problem (s)")
    ap.add_argument("--ngspice-timeout", type=float, default=20.0, help="ngspice .op limit (s)")
    ap.add_argument("--regularize", type=float, nargs="*", default=[1e-4, 1e-2],
                    help="factors f tried in turn when H is singular: EPS = f * max|H_ij| (none: skip)")
    ap.add_argument("--only", nargs="*", help="problem names (default: every .mat file)")
    ap.add_argument("--json", help="write the records as JSON to this path")
    ap.add_argument("--markdown", help="write the markdown table to this path (default: stdout)")
    ap.add_argument("--jobs", type=int, default=1, help="problems run in parallel (subprocesses)")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--profile", help="cProfile one problem (name) in-process and print the top functions")
    a = ap.parse_args(argv)
    if a.one:
        print(json.dumps(run_one(a.one, a.ngspice_timeout, a.regularize)))
        return 0
    from circuitqp.data import maros_meszaros_dir
    root = maros_meszaros_dir()
    if a.profile:
        import cProfile
        import pstats
        pr = cProfile.Profile()
        pr.enable()
        rec = run_one(str(root / f"{a.profile}.mat"), a.ngspice_timeout, a.regularize)
        pr.disable()
        print(json.dumps(rec, indent=1))
        pstats.Stats(pr).sort_stats("cumulative").print_stats(30)
        return 0
    paths = sorted(root.glob("*.mat"))
    if a.only:
        want = {s.upper() for s in a.only}
        paths = [p for p in paths if p.stem.upper() in want]
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(max(1, a.jobs)) as ex:
        recs = list(ex.map(lambda p: _subprocess(str(p), a), paths))
    for r in recs:
        print(f"{r['problem']}: {reason(r) or 'ok'} ideal={_g(r.get('ideal_error'))} "
              f"ngspice={_g(r.get('ngspice_error'))} wall={r['wall_s']:.1f}s", file=sys.stderr, flush=True)
    cmd = "python tools/mm_realizability.py " + " ".join(argv if argv is not None else sys.argv[1:])
    md = markdown(recs, cmd.strip())
    if a.markdown:
        with open(a.markdown, "w") as fh:
            fh.write(md)
    else:
        print(md)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(recs, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
