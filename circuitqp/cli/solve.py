"""``circuitqp solve PROBLEM [--engine ideal|ngspice] [--json]``: the circuit's answer, its certificate and the
reference. Exit 4 when the answer fails its certificate (condition and row on stderr)."""
from __future__ import annotations

import json

import numpy as np

from circuitqp.cli import options as O
from circuitqp.cli._answer import certificate_json, certified_answer, enforce
from circuitqp.cli.base import Command


class Solve(Command):
    name = "solve"
    help = "solve the QP with the circuit, certify it and compare with the casadi reference"

    def add_arguments(self, p):
        p.add_argument("problem", help="QP file (.json, .mat, .qps, .mps)")
        p.add_argument("--engine", choices=["ideal", "ngspice"], default="ideal",
                       help="ideal: exact piecewise-linear DC; ngspice: .op in the killable ngspice worker")
        p.add_argument("--json", action="store_true", help="print the result (with its certificate) as JSON")
        O.add_timeout(p, 60.0)
        O.add_synth_options(p)

    def check(self, args):
        O.check_synth_options(args)

    def run(self, args):
        from circuitqp.io import load_problem
        from circuitqp.reference import solve_reference
        from circuitqp.synth import synthesize
        design = synthesize(load_problem(args.problem), **O.synth_kwargs(args))
        ref = solve_reference(design.qp)
        if args.engine == "ideal":
            from circuitqp.sim.dc import solve_dc
            volts = solve_dc(design.netlist, check=False, initial_on=design.dc_on).voltages
        else:
            from circuitqp.sim.ngspice_proc import run_op_isolated   # hard timeout: never hangs the caller
            volts = run_op_isolated(design.netlist, timeout=args.timeout)
        x, cert = certified_answer(design, volts, ref.x, engine=args.engine)
        err = float(np.max(np.abs(x - ref.x))) if x.size else 0.0
        out = {"x": x.tolist(), "objective": float(design.qp.objective(x)),
               "reference": {"x": ref.x.tolist(), "objective": float(ref.objective), "solver": ref.solver},
               "max_abs_error": err, "engine": args.engine, "hessian_error": design.hessian_error,
               "certificate": certificate_json(cert)}
        if args.json:
            print(json.dumps(out))
        else:
            print(design.summary_line())
            print(f"x = {np.array2string(x, precision=6)}  objective {out['objective']:.8g}")
            print(f"reference ({ref.solver}) objective {ref.objective:.8g}; max |x - x_ref| = {err:.3g}")
            if cert is not None:
                print(f"certificate: {'ok' if cert.ok else 'FAILED'}; primal infeasibility "
                      f"{cert.primal_infeasibility:.3g}, stationarity {cert.stationarity:.3g}, complementarity "
                      f"{cert.complementarity:.3g}")
        enforce(cert)
        return 0


COMMAND = Solve()
