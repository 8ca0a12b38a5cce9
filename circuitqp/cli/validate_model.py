"""``circuitqp validate-model --boards N --seed S --out DIR [--duration T]``: the error model proven in closed loop.

N fixed boards (part seeds S .. S+N-1) fly the Fig. 5 scenario with ``analog-circuit``. The per-active-set error
model (``set``, + per-board maps, + AR(1) residuals) is fitted from ``--calibration-boards`` other boards' answers
to the exact-solver flight's QP sequence (never from a validated flight) and flies the same scenario as
``analog-model``; so does the flight-fitted ladder (the unstructured iid model, then + state-dependent gain, +
per-board terms, + AR(1) residuals, + saturation), each fitted on the other validated boards' flights; with ``--error-model FILE`` (e.g.
the ``error_model.json`` of ``circuitqp report``) that model flies too, as given. Both kinds of flight compare per
board and in distribution: collisions, min barrier, min distance, tracking RMS, fallback steps, mu_qp error RMS
and the error's autocorrelation over steps (:mod:`circuitqp.control.validate`).

Writes DIR/report.md (tables + plot), DIR/summary.json, DIR/error_model.json (the per-active-set model of the
calibration boards; usable as ``circuitqp mav --backend analog-model --error-model``) and DIR/barrier_margin.png — the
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
        from circuitqp.control.validate import CAL_SEED
        p.add_argument("--variants", default=None,
                       help="comma-separated model variants to fly (names as in the report, e.g. "
                            "set,set+board,set+board+ar1,state+board+ar1+sat; default: all)")
        p.add_argument("--calibration-boards", type=O.number(2, integer=True), default=10,
                       help="boards whose answers to the exact flight's QP sequence fit the per-active-set model "
                            "(default 10)")
        p.add_argument("--calibration-seed", type=O.seed, default=CAL_SEED,
                       help=f"part seed of the first calibration board (default {CAL_SEED}; must not overlap the "
                            "validated boards)")

    def check(self, args):
        from circuitqp.control.validate import SCHEDULERS, ValidateError, check_args
        parse_variants(args.variants)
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
        from circuitqp.control.validate import CAL_SEED, validate_model
        cmd = " ".join(["circuitqp validate-model", "--boards", str(args.boards), "--seed", str(args.seed),
                        "--duration", f"{args.duration:g}", "--rate", f"{args.rate:g}", "--out", str(args.out)]
                       + ([] if args.error_model is None else ["--error-model", str(args.error_model)])
                       + ([] if args.cache is None else ["--cache", str(args.cache)])
                       + ([] if args.calibration_boards == 10 else ["--calibration-boards",
                                                                    str(args.calibration_boards)])
                       + ([] if args.calibration_seed == CAL_SEED else ["--calibration-seed",
                                                                        str(args.calibration_seed)])
                       + ([] if args.variants is None else ["--variants", str(args.variants)]))
        fl, sv = parse_variants(args.variants)
        s = validate_model(args.boards, args.seed, args.duration, out=args.out, rate_hz=args.rate,
                           error_model=args.error_model, scheduler=args.scheduler, workers=args.workers,
                           command=cmd, cache=args.cache, calibration_boards=args.calibration_boards,
                           calibration_seed=args.calibration_seed, variants=fl, set_variants=sv)
        print(json.dumps({"boards": s["boards"], "needed": s["needed"],
                          "ok": {k: v["ok"] for k, v in s["comparison"].items()}}))
        return 0


def parse_variants(text):
    """(flight-fitted variants, per-active-set variants) from ``--variants`` (None: all of both); ValidateError
    for an unknown name."""
    from circuitqp.control.validate import SET_VARIANTS, VARIANTS, ValidateError, variant_name
    if text is None:
        return VARIANTS, SET_VARIANTS
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    known = {variant_name(v): v for v in VARIANTS + SET_VARIANTS}
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise ValidateError(f"--variants {text!r}: unknown {bad or 'empty'}; use names from {', '.join(known)}")
    return (tuple(known[n] for n in names if known[n] in VARIANTS),
            tuple(known[n] for n in names if known[n] in SET_VARIANTS))


COMMAND = ValidateModel()
