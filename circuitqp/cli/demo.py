"""``circuitqp demo [--out DIR] [--quick]``: the main job (:func:`circuitqp.demo.run_demo`)."""
from __future__ import annotations

from circuitqp.cli.base import Command


class Demo(Command):
    name = "demo"
    help = "the main job: synthesize and verify the MAV QP circuits, fly, report, Fig. 6"

    def add_arguments(self, p):
        p.add_argument("--out", default="out/demo", help="output folder")
        p.add_argument("--quick", action="store_true", help="shorter runs")

    def check(self, args):
        from circuitqp.fileio import check_output_dir
        check_output_dir(args.out, "--out")

    def run(self, args):
        from circuitqp.demo import run_demo
        return run_demo(out_dir=args.out, quick=args.quick)


COMMAND = Demo()
