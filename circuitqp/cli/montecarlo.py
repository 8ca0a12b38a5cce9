"""``circuitqp montecarlo PROBLEM --samples N --out FILE.jsonl [--var JSON ...]``: one Monte Carlo sweep
(:func:`circuitqp.analysis.montecarlo.run_sweep`; the JSONL file grows sample by sample and a re-run resumes it)."""
from __future__ import annotations

import json

from circuitqp.cli import options as O
from circuitqp.cli.base import Command
from circuitqp.errors import InputError


class MonteCarlo(Command):
    name = "montecarlo"
    help = "one Monte Carlo sweep of circuit variations (JSONL, resumable)"
    description = __doc__

    def add_arguments(self, p):
        p.add_argument("problem", help="QP file (.json .mat .qps .mps)")
        p.add_argument("--samples", type=O.count, default=1000, help="samples (>= 1)")
        p.add_argument("--out", required=True, help="JSONL file (resumed when it exists)")
        p.add_argument("--var", action="append", default=[], help='variation spec JSON, e.g. {"name":"resistor_tol"}')
        p.add_argument("--seed", type=O.seed, default=0)
        p.add_argument("--scheduler", default=None, help="dask scheduler address (default: local cluster; 'inline')")
        p.add_argument("--workers", type=O.count, default=None, help="local workers (>= 1)")
        p.add_argument("--chunk", type=O.count, default=None, help="samples per task (>= 1)")
        p.add_argument("--input-spread", type=O.nonnegative, default=0.0, help="relative spread of the row inputs")
        p.add_argument("--no-progress", action="store_true")

    def check(self, args):
        from circuitqp.fileio import check_output_file
        specs = []
        for s in args.var:
            try:
                specs.append(json.loads(s))
            except json.JSONDecodeError as exc:
                raise InputError(f"--var {s!r}: not JSON ({exc})") from None
        args.specs = specs or [{"name": "resistor_tol", "tol_pct": 1.0}]
        check_output_file(args.out, "--out")

    def run(self, args):
        from circuitqp.analysis.montecarlo import run_sweep
        from circuitqp.io import load_problem
        res = run_sweep(load_problem(args.problem), args.specs, args.samples, args.out, seed=args.seed,
                        scheduler=args.scheduler, n_workers=args.workers, chunk=args.chunk,
                        input_spread=args.input_spread, progress=not args.no_progress)
        print(json.dumps({"samples": len(res.records), "new": res.new, "elapsed_s": round(res.elapsed_s, 3),
                          "out": res.path}))
        return 0


COMMAND = MonteCarlo()
