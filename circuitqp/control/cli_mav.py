"""``circuitqp mav``: fly the Fig. 5 scenario with a chosen loop rate and QP backend.

    circuitqp mav --rate HZ --backend NAME --out DIR [--duration S] [--seed N] [--sigma-pct P] [--bias-pct P]
                  [--budget-ms MS] [--compare]

Writes DIR/trajectory.csv, DIR/obstacles.csv, DIR/summary.json, DIR/path3d.png, DIR/distance.png (atomically).
Exit 0 on success (also when the flight collides: that is a result, reported in summary.json), 2 on bad input.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from circuitqp.errors import CircuitQPError, InputError


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``mav`` subcommand on an argparse subparsers object."""
    p = subparsers.add_parser("mav", help="closed-loop MAV flight with the CLF-CBF-QP filter (Fig. 5)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``mav`` options."""
    p.add_argument("--rate", type=float, required=True, help="position-control loop rate [Hz]")
    p.add_argument("--backend", required=True,
                   help="QP backend: digital, analog-model, analog-ideal, analog-circuit")
    p.add_argument("--out", required=True, help="output folder (replaced atomically)")
    p.add_argument("--duration", type=float, default=None, help="flight duration [s] (default: the scenario's 10 s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the analog error model")
    p.add_argument("--sigma-pct", type=float, default=1.0,
                   help="analog-model Gaussian error, %% of each output's range (default 1)")
    p.add_argument("--bias-pct", type=float, default=0.0, help="analog-model constant bias, %% of range")
    p.add_argument("--error-model", default=None,
                   help="analog-model: draw bias, noise covariance and latency from a fitted error model "
                        "(error_model.json written by `circuitqp report`) instead of --sigma-pct/--bias-pct")
    p.add_argument("--budget-ms", type=float, default=None,
                   help="override the timing model's computation budget [ms] (delay applied in the loop)")
    p.add_argument("--log-every", type=int, default=1, help="write every N-th attitude tick to the CSVs")
    p.add_argument("--compare", action="store_true",
                   help="also fly 100 Hz digital and 1000 Hz analog-model and draw them in distance.png")


def _fly(rate, backend_name, duration, seed, sigma_pct, bias_pct, budget_ms, error_model=None):
    from circuitqp.control.backends import make_backend, BACKENDS
    from circuitqp.control.crazyflie import accel_bounds
    from circuitqp.control.scenario import fig5_scenario, simulate
    from circuitqp.control.timing import TimingModel, format_budget
    if backend_name not in BACKENDS:
        raise InputError(f"--backend {backend_name!r}: unknown; use one of {', '.join(BACKENDS)}")
    if duration is not None and not (duration > 0 and duration < 1e5):
        raise InputError(f"--duration {duration!r}: must be a positive number of seconds")
    sc = fig5_scenario(duration=duration or 10.0)
    bnd = accel_bounds(sc.params)
    if error_model is not None:
        if backend_name != "analog-model":
            raise InputError(f"--error-model applies to --backend analog-model, not {backend_name!r}")
        if not os.path.isfile(error_model):
            raise InputError(f"--error-model {error_model!r}: no such file")
        from circuitqp.control.backends import AnalogModelBackend
        be = AnalogModelBackend.from_error_model(error_model, seed=seed)
    else:
        be = make_backend(backend_name, ranges=bnd.mu_max - bnd.mu_min, sigma_pct=sigma_pct, bias_pct=bias_pct,
                          seed=seed, n_obstacles=sc.obstacles.shape[0])
    tm = TimingModel(n_obstacles=sc.obstacles.shape[0], extra_latency_s=getattr(be, "latency_s", 0.0)
                     if backend_name != "digital" else 0.0)
    if budget_ms is not None:
        if not (budget_ms >= 0):
            raise InputError(f"--budget-ms {budget_ms!r}: must be >= 0")
        b = {"override": budget_ms * 1e-3, "total": budget_ms * 1e-3}
        if b["total"] > 1.0 / rate:
            raise InputError(f"--rate {rate:g} Hz: period {1e3 / rate:.3f} ms is shorter than the budget "
                             f"{format_budget(b)}")
    else:
        b = tm.check_rate(rate, backend_name)
    res = simulate(sc, rate, be, b["total"])
    res.summary["budget_breakdown_s"] = b
    res.summary["backend"] = be.describe()
    res.summary["seed"] = seed
    return res


def run(args) -> int:
    """Run the subcommand; returns the exit code (2 on bad input)."""
    from circuitqp.control.outputs import write_outputs
    try:
        if not (args.rate > 0):
            raise InputError(f"--rate {args.rate!r}: must be > 0 Hz")
        if args.log_every < 1:
            raise InputError(f"--log-every {args.log_every}: must be >= 1")
        t0 = time.perf_counter()
        res = _fly(args.rate, args.backend, args.duration, args.seed, args.sigma_pct, args.bias_pct, args.budget_ms,
                   args.error_model)
        compare = []
        if args.compare:
            for rate, bk in ((100.0, "digital"), (1000.0, "analog-model")):
                if (rate, bk) != (args.rate, args.backend):
                    r2 = _fly(rate, bk, args.duration, args.seed, args.sigma_pct, args.bias_pct, None)
                    compare.append((r2, f"{rate:g} Hz {bk}"))
        s = res.summary
        title = f"{args.rate:g} Hz, {args.backend}: collisions {s['collisions']}, min B {s['min_barrier']:.3g}"
        s["total_wall_time_s"] = time.perf_counter() - t0
        write_outputs(res, args.out, s, title=title, every=args.log_every, compare=compare)
    except InputError as exc:
        print(f"circuitqp mav: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except CircuitQPError as exc:
        print(f"circuitqp mav: {type(exc).__name__}: {exc}", file=sys.stderr)
        return exc.exit_code
    short = {k: s[k] for k in ("collisions", "collision_phases", "min_barrier", "tracking_rms_m", "real_time_factor")}
    print(json.dumps(short))
    return 0


def main(argv=None) -> int:
    """Stand-alone entry point (python -m circuitqp.control.cli_mav ...)."""
    p = argparse.ArgumentParser(prog="circuitqp mav", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    try:
        args = p.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
