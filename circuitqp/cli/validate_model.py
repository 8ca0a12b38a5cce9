"""``circuitqp validate-model --boards N --seed S --out DIR [--duration T]``: the error model proven in closed loop.

N fixed boards (part seeds S .. S+N-1) fly the Fig. 5 scenario with ``analog-circuit``; for every model variant
(the unstructured iid model, then + state-dependent gain, + per-board terms, + AR(1) residuals) the error model
fitted on the other boards' flights flies the same scenario as ``analog-model``; with ``--error-model FILE`` (e.g.
the ``error_model.json`` of ``circuitqp report``) that model flies too, as given. Both kinds of flight compare per
board and in distribution: collisions, min barrier, min distance, tracking RMS, fallback steps, mu_qp error RMS
and the error's autocorrelation over steps (:mod:`circuitqp.control.validate`).

Writes DIR/report.md (tables + plot), DIR/summary.json, DIR/error_model.json (the structured model fitted on all
N boards; usable as ``circuitqp mav --backend analog-model --error-model``) and DIR/barrier_margin.png — the
folder is replaced as a whole, or not at all. Exit 0 (also when the model fails its comparison: that is the
result, in report.md and summary.json), 2 on bad input.
"""
from __future__ import annotations

import json

from circuitqp.cli import options as O
from circuitqp.cli.base import Command


class ValidateModel(Command):
    name = "validate-model"
    help = "fly boards (analog-circuit) against the fitted error model (analog-model) and compare"
    description = __doc__

    def add_arguments(self, p):
        from circuitqp.control.validate import SCHEDULERS
        p.add_argument("--boards", type=O.number(2, integer=True), required=True,
                       help="number of boards (>= 2; >= 20 for the documented result)")
        p.add_argument("--seed", type=O.seed, default=0, help="part seed of the first board (board i: S + i)")
        p.add_argument("--out", required=True, help="output folder (replaced atomically)")
        p.add_argument("--duration", type=O.number(0.0, 1e4, lo_open=True, unit="s"), default=20.0,
                       help="flight duration [s] (default 20, the Fig. 5 flight)")
        p.add_argument("--rate", type=O.number(0.0, lo_open=True, unit="Hz"), default=1000.0,
                       help="position-loop rate [Hz] (default 1000)")
        p.add_argument("--error-model", default=None,
                       help="also fly this error-model file as given (e.g. error_model.json of `circuitqp report`)")
        p.add_argument("--scheduler", default="processes", choices=None,
                       help=f"dask local scheduler: {', '.join(SCHEDULERS)} (default processes)")
        p.add_argument("--workers", type=O.count, default=2, help="dask workers (default 2)")
        p.add_argument("--cache", default=None,
                       help="folder recording each circuit flight as it finishes; a re-run resumes from it")

    def check(self, args):
        from circuitqp.control.validate import SCHEDULERS, ValidateError, check_args
        from circuitqp.fileio import check_output_dir
        check_args(args.boards, args.seed, args.duration, args.rate, min_boards=2)
        if args.scheduler not in SCHEDULERS:
            raise ValidateError(f"--scheduler {args.scheduler!r}: use one of {', '.join(SCHEDULERS)}")
        if args.error_model is not None:
            O.check_input_file(args.error_model, "--error-model")
            from circuitqp.errormodel import ErrorModel
            ErrorModel.load(args.error_model)        # unreadable / wrong format: ErrorModelError, exit 2
        check_output_dir(args.out, "--out")
        if args.cache is not None:
            check_output_dir(args.cache, "--cache")

    def run(self, args):
        from circuitqp.control.validate import validate_model
        cmd = " ".join(["circuitqp validate-model", "--boards", str(args.boards), "--seed", str(args.seed),
                        "--duration", f"{args.duration:g}", "--rate", f"{args.rate:g}", "--out", str(args.out)]
                       + ([] if args.error_model is None else ["--error-model", str(args.error_model)])
                       + ([] if args.cache is None else ["--cache", str(args.cache)]))
        s = validate_model(args.boards, args.seed, args.duration, out=args.out, rate_hz=args.rate,
                           error_model=args.error_model, scheduler=args.scheduler, workers=args.workers,
                           command=cmd, cache=args.cache)
        print(json.dumps({"boards": s["boards"], "needed": s["needed"],
                          "ok": {k: v["ok"] for k, v in s["comparison"].items()}}))
        return 0


COMMAND = ValidateModel()
