"""``circuitqp mav``: fly the Fig. 5 scenario with a chosen loop rate and QP backend.

    circuitqp mav --rate HZ --backend NAME --out DIR [--duration S] [--seed N] [--sigma-pct P] [--bias-pct P]
                  [--error-model FILE] [--budget-ms MS] [--log-every N] [--compare] [--rounds K]
    circuitqp mav --rate HZ --backend analog-circuit --boards N [--seed S] --out DIR [--duration S]

With ``--backend analog-circuit`` the fixed board (circuitqp.board) is in the loop and ``--seed`` draws its parts.
``--rounds K`` (analog-model, analog-circuit; default 0) adds K refinement rounds per control step
(circuitqp.control.rounds: residual problem on the same array, scaled to the full range), each charged to the
timing budget as one DAC write + one settling window + one ADC read; a --rate the budget does not fit is refused.
``--boards N`` flies N boards (seeds from ``--seed``), one flight per dask task, and writes DIR/boards.json (one
summary per board) instead of the single-flight files.

Writes DIR/trajectory.csv, DIR/obstacles.csv, DIR/summary.json, DIR/path3d.png, DIR/distance.png (the folder is
replaced as a whole, or not at all). Exit 0 on success (also when the flight collides: that is a result, reported
in summary.json), 2 on bad input.
"""
from __future__ import annotations

import json

from circuitqp.cli import options as O
from circuitqp.cli.base import Command
from circuitqp.errors import InputError


class Mav(Command):
    name = "mav"
    help = "closed-loop MAV flight with the CLF-CBF-QP filter (Fig. 5)"
    description = __doc__

    def add_arguments(self, p):
        p.add_argument("--rate", type=O.number(0.0, lo_open=True, unit="Hz"), required=True,
                       help="position-control loop rate [Hz]")
        p.add_argument("--backend", required=True,
                       help="QP backend: digital, analog-model, analog-ideal, analog-circuit")
        p.add_argument("--out", required=True, help="output folder (replaced atomically)")
        p.add_argument("--duration", type=O.number(0.0, 1e5, lo_open=True, hi_open=True, unit="s"), default=None,
                       help="flight duration [s] (default: the scenario's 10 s)")
        p.add_argument("--seed", type=O.seed, default=0, help="seed of the analog error model")
        p.add_argument("--sigma-pct", type=O.nonnegative, default=1.0,
                       help="analog-model Gaussian error, %% of each output's range (default 1)")
        p.add_argument("--bias-pct", type=O.finite, default=0.0, help="analog-model constant bias, %% of range")
        p.add_argument("--error-model", default=None,
                       help="analog-model: draw bias, noise covariance and latency from a fitted error model "
                            "(error_model.json written by `circuitqp report`) instead of --sigma-pct/--bias-pct")
        p.add_argument("--budget-ms", type=O.nonnegative, default=None,
                       help="override the timing model's computation budget [ms] (delay applied in the loop)")
        p.add_argument("--log-every", type=O.count, default=1, help="write every N-th attitude tick to the CSVs")
        p.add_argument("--boards", type=O.count, default=None,
                       help="analog-circuit: fly N boards (seeds derived from --seed), one flight per dask task")
        p.add_argument("--rounds", type=O.nonneg_int, default=0,
                       help="extra refinement rounds per control step (analog-model, analog-circuit; default 0), "
                            "each charged to the budget as DAC write + settling + ADC read")
        p.add_argument("--compare", action="store_true",
                       help="also fly 100 Hz digital and 1000 Hz analog-model and draw them in distance.png")

    def check(self, args):
        from circuitqp.control.backends import BACKENDS
        from circuitqp.fileio import check_output_dir
        if args.backend not in BACKENDS:
            raise InputError(f"--backend {args.backend!r}: unknown; use one of {', '.join(BACKENDS)}")
        if args.error_model is not None:
            if args.backend != "analog-model":
                raise InputError(f"--error-model applies to --backend analog-model, not {args.backend!r}")
            O.check_input_file(args.error_model, "--error-model")
        if args.boards is not None and args.backend != "analog-circuit":
            raise InputError(f"--boards applies to --backend analog-circuit, not {args.backend!r}")
        if args.boards is not None and args.compare:
            raise InputError("--boards and --compare cannot be combined")
        if args.rounds:
            from circuitqp.control.flight import ROUND_BACKENDS
            if args.backend not in ROUND_BACKENDS:
                raise InputError(f"--rounds applies to --backend {' or '.join(ROUND_BACKENDS)}, "
                                 f"not {args.backend!r}")
            if args.boards is not None:
                raise InputError("--rounds and --boards cannot be combined (fleet flights fly one-shot boards)")
            if args.budget_ms is not None:
                raise InputError("--rounds and --budget-ms cannot be combined (--budget-ms replaces the budget "
                                 "the rounds are charged to)")
        check_output_dir(args.out, "--out")

    def run(self, args):
        if args.boards is not None:
            return self._fleet(args)
        from circuitqp.control.flight import fly_with_comparison
        from circuitqp.control.outputs import write_outputs
        res, compare = fly_with_comparison(args.rate, args.backend, compare=args.compare, duration=args.duration,
                                           seed=args.seed, sigma_pct=args.sigma_pct, bias_pct=args.bias_pct,
                                           budget_ms=args.budget_ms, error_model=args.error_model,
                                           rounds=args.rounds)
        s = res.summary
        rtxt = f" + {args.rounds} rounds" if args.rounds else ""
        title = (f"{args.rate:g} Hz, {args.backend}{rtxt}: collisions {s['collisions']}, "
                 f"min B {s['min_barrier']:.3g}")
        write_outputs(res, args.out, s, title=title, every=args.log_every, compare=compare)
        short = {k: s[k] for k in ("collisions", "collision_phases", "min_barrier", "tracking_rms_m",
                                   "real_time_factor")}
        if args.rounds:
            short["rounds"] = s["rounds"]
            short["budget_ms"] = s["budget_breakdown_s"]["total"] * 1e3
        print(json.dumps(short))
        return 0

    def _fleet(self, args):
        from circuitqp.control.fleet import fly_boards
        from circuitqp.fileio import atomic_replace_dir
        flights = fly_boards(args.boards, seed=args.seed, duration=args.duration or 10.0, rate_hz=args.rate)
        rows = [{"board_seed": int(f["board_seed"]), "min_barrier": float(f["min_barrier"]),
                 "collisions": f["summary"].get("collisions"), "tracking_rms_m": f["summary"].get("tracking_rms_m"),
                 "wall_s": float(f["wall_s"])} for f in flights]
        atomic_replace_dir(args.out, {"boards.json": json.dumps({"rate_hz": args.rate, "boards": rows}, indent=1)})
        print(json.dumps({"boards": len(rows), "collisions": sum(int(r["collisions"] or 0) for r in rows),
                          "min_barrier": min(r["min_barrier"] for r in rows)}))
        return 0


COMMAND = Mav()
