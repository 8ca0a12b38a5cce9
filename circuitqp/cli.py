"""Command line: ``circuitqp synth | solve | demo | transient | mav | kicad ...``.

Exit codes: 0 success, 2 bad input (nothing written), 3 unstable circuit, 1 other failures.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from circuitqp.errors import CircuitQPError


def _load(path: str):
    from circuitqp.io import load_problem
    qp = load_problem(path)
    return qp


def _config(args):
    from circuitqp.synth import ArrayConfig
    kw = {}
    if getattr(args, "r_min", None) is not None:
        kw["r_min"] = args.r_min
    if getattr(args, "r_max", None) is not None:
        kw["r_max"] = args.r_max
    if getattr(args, "rail", None) is not None:
        kw["v_rail"] = args.rail
    return ArrayConfig(**kw)


def _add_synth_options(p):
    p.add_argument("--hessian", choices=["exact", "paper"], default="exact", help="Hessian shaping method")
    p.add_argument("--kappa", type=float, default=None, help="fixed Hessian scale (exact method)")
    p.add_argument("--d", type=float, default=None, help="paper method: shaping scale d (default: largest that fits)")
    p.add_argument("--regularize", type=float, default=0.0, help="add EPS*I to H (for singular H)")
    p.add_argument("--r-min", type=float, default=None, help="smallest resistor (ohm), default 100")
    p.add_argument("--r-max", type=float, default=None, help="largest resistor (ohm), default 10e6")
    p.add_argument("--rail", type=float, default=None, help="supply rail (V), symmetric, default 2.5")


def _synth(args, qp):
    from circuitqp.synth import synthesize
    return synthesize(qp, hessian=args.hessian, kappa=args.kappa, d=args.d, config=_config(args),
                      regularize=args.regularize)


def cmd_synth(args) -> int:
    qp = _load(args.problem)
    design = _synth(args, qp)
    tran = None
    if args.tran:
        step, stop = args.tran
        tran = {"step": step, "stop": stop}
    design.netlist.write(args.output, tran=tran)
    print(design.summary_line())
    return 0


def cmd_solve(args) -> int:
    from circuitqp.reference import solve_reference
    qp = _load(args.problem)
    design = _synth(args, qp)
    if args.engine == "ideal":
        x = design.solve_ideal()
    else:
        from circuitqp.sim.ngspice_proc import run_op_isolated as run_op   # hard timeout: never hangs
        x = design.netlist.readout.apply(run_op(design.netlist, timeout=args.timeout))
    ref = solve_reference(design.qp)
    err = float(np.max(np.abs(x - ref.x)))
    out = {"x": x.tolist(), "objective": design.qp.objective(x),
           "reference": {"x": ref.x.tolist(), "objective": ref.objective, "solver": ref.solver},
           "max_abs_error": err, "engine": args.engine, "hessian_error": design.hessian_error}
    if args.json:
        print(json.dumps(out))
    else:
        print(design.summary_line())
        print(f"x = {np.array2string(x, precision=6)}  objective {out['objective']:.8g}")
        print(f"reference ({ref.solver}) objective {ref.objective:.8g}; max |x - x_ref| = {err:.3g}")
    return 0


def cmd_demo(args) -> int:
    from circuitqp.demo import run_demo
    return run_demo(out_dir=args.out, quick=args.quick)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="circuitqp", description="Analog QP solver circuits")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("synth", help="synthesize the array and write OUT.cir + OUT.readout.json")
    p.add_argument("problem", help="QP file (.json, .mat, .qps, .mps)")
    p.add_argument("-o", "--output", required=True, help="output SPICE file")
    p.add_argument("--tran", nargs=2, type=float, metavar=("STEP", "STOP"), help="also add a .tran card (s)")
    _add_synth_options(p)
    p.set_defaults(func=cmd_synth)
    p = sub.add_parser("solve", help="solve the QP with the circuit and compare with the casadi reference")
    p.add_argument("problem")
    p.add_argument("--engine", choices=["ideal", "ngspice"], default="ideal")
    p.add_argument("--json", action="store_true")
    p.add_argument("--timeout", type=float, default=60.0, help="ngspice wall-clock limit (s)")
    _add_synth_options(p)
    p.set_defaults(func=cmd_solve)
    p = sub.add_parser("demo", help="the main job: synthesize and verify the MAV QP circuits, and more")
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--quick", action="store_true", help="shorter runs")
    p.set_defaults(func=cmd_demo)
    for mod in ("circuitqp.sim.cli_transient", "circuitqp.control.cli_mav", "circuitqp.netlist.cli_kicad",
                "circuitqp.analysis.cli_report"):
        try:
            m = __import__(mod, fromlist=["add_parser"])
        except ImportError:
            continue
        sp_ = m.add_parser(sub)
        if sp_ is not None and sp_.get_default("func") is None:
            sp_.set_defaults(func=m.run)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) if exc.code in (0, None) else 2
    try:
        return int(args.func(args) or 0)
    except CircuitQPError as exc:
        print(f"circuitqp: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return exc.exit_code
    except (ValueError, OSError) as exc:
        print(f"circuitqp: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) or isinstance(exc, FileNotFoundError) else 1


if __name__ == "__main__":
    sys.exit(main())
