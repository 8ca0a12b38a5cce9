"""``circuitqp sweep --rates 50,100,... --sigmas 0,1,4 --seeds 3 --out DIR``: Fig. 5 flights over loop rate and
analog error level (:mod:`circuitqp.control.sweeps`); writes DIR/sweep.json and DIR/sweep.png together."""
from __future__ import annotations

import json
import math
import os

from circuitqp.cli import options as O
from circuitqp.cli.base import Command
from circuitqp.errors import InputError


def _list(text: str, option: str, lo: float, open_lo: bool) -> list:
    try:
        v = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise InputError(f"{option} {text!r}: give comma-separated numbers") from None
    if not v or any(not math.isfinite(x) or (x <= lo if open_lo else x < lo) for x in v):
        raise InputError(f"{option} {text!r}: need finite numbers {'>' if open_lo else '>='} {lo:g}")
    return v


class Sweep(Command):
    name = "sweep"
    help = "Fig. 5 flights swept over loop rate and analog error level"
    description = __doc__

    def add_arguments(self, p):
        p.add_argument("--rates", default="50,100,200,500,1000,1600", help="loop rates (Hz, comma-separated)")
        p.add_argument("--sigmas", default="0,1,4", help="analog error levels (%% of range, comma-separated)")
        p.add_argument("--seeds", type=O.count, default=3, help="noise seeds per cell (>= 1)")
        p.add_argument("--duration", type=O.seconds, default=None, help="flight duration (s)")
        p.add_argument("--delay", default="hybrid", help="hybrid | digital | seconds")
        p.add_argument("--scheduler", default=None, help="dask scheduler address (default: local cluster; 'inline')")
        p.add_argument("--workers", type=O.count, default=None, help="local workers (>= 1)")
        p.add_argument("--out", required=True, help="output folder")

    def check(self, args):
        from circuitqp.fileio import check_output_dir
        args.rate_list = _list(args.rates, "--rates", 0.0, True)
        args.sigma_list = _list(args.sigmas, "--sigmas", 0.0, False)
        if args.delay not in ("hybrid", "digital"):
            try:
                args.delay = O.seconds(args.delay)
            except Exception as exc:  # noqa: BLE001 - argparse's type error text
                raise InputError(f"--delay {args.delay!r}: use hybrid, digital or a time in s ({exc})") from None
        check_output_dir(args.out, "--out")

    def run(self, args):
        from circuitqp.control.sweeps import grid_png, run_grid
        from circuitqp.fileio import atomic_write_many
        g = run_grid(args.rate_list, args.sigma_list, range(args.seeds), duration=args.duration, delay=args.delay,
                     scheduler=args.scheduler, n_workers=args.workers)
        atomic_write_many({os.path.join(args.out, "sweep.json"): json.dumps(g.to_dict(), indent=1),
                           os.path.join(args.out, "sweep.png"): grid_png(g)})
        print(g.format())
        return 0


COMMAND = Sweep()
