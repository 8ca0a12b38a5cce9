"""``circuitqp synth PROBLEM -o OUT.cir [--tran STEP STOP]``: write the SPICE deck and OUT.readout.json."""
from __future__ import annotations

from circuitqp.cli import options as O
from circuitqp.cli.base import Command


class Synth(Command):
    name = "synth"
    help = "synthesize the array and write OUT.cir + OUT.readout.json"

    def add_arguments(self, p):
        p.add_argument("problem", help="QP file (.json, .mat, .qps, .mps)")
        p.add_argument("-o", "--output", required=True, help="output SPICE file (OUT.readout.json beside it)")
        p.add_argument("--tran", action=O.TranAction, default=None,
                       help="also add a .tran STEP STOP card (s, 0 < STEP < STOP)")
        O.add_synth_options(p)

    def check(self, args):
        from circuitqp.fileio import check_output_file
        from circuitqp.netlist.ir import readout_path
        O.check_synth_options(args)
        check_output_file(args.output, "-o")
        check_output_file(readout_path(args.output), "-o (its readout map)")

    def run(self, args):
        from circuitqp.io import load_problem
        from circuitqp.synth import synthesize
        design = synthesize(load_problem(args.problem), **O.synth_kwargs(args))
        tran = None if args.tran is None else {"step": args.tran[0], "stop": args.tran[1]}
        design.netlist.write(args.output, tran=tran)        # deck + readout map, all-or-nothing
        print(design.summary_line())
        return 0


COMMAND = Synth()
