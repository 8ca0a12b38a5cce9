"""``circuitqp synth PROBLEM -o OUT.cir [--tran STEP STOP]``: write the SPICE deck and OUT.readout.json.

``--realization opamp [--part NAME] [--diodes keep|superdiode] [--board-seed S [--board-tol PCT]] [--from-rest]
[--opamp-include FILE [--opamp-subckt NAME]]`` writes the deck of the board instead of the ideal array: op-amp
NICs (and superdiodes), the REFERENCE NIC design and parasitics — the circuit ``circuitqp transient`` simulates —
with the op-amp macro-model as a ``.subckt`` (or the vendor model from ``.include FILE``), reference designators of
the KiCad board (``circuitqp kicad``), and part tolerances drawn once with ``--board-seed`` (see
:mod:`circuitqp.board.deck` and docs/netlists.md, "Board deck"). Runnable by stock ``ngspice -b``.
"""
from __future__ import annotations

from circuitqp.cli import options as O
from circuitqp.cli.base import Command


class Synth(Command):
    name = "synth"
    help = "synthesize the array and write OUT.cir + OUT.readout.json"
    description = __doc__

    def add_arguments(self, p):
        p.add_argument("problem", help="QP file (.json, .mat, .qps, .mps)")
        p.add_argument("-o", "--output", required=True, help="output SPICE file (OUT.readout.json beside it)")
        p.add_argument("--tran", action=O.TranAction, default=None,
                       help="also add a .tran STEP STOP card (s, 0 < STEP < STOP)")
        O.add_synth_options(p)
        O.add_board_options(p)

    def check(self, args):
        from circuitqp.fileio import check_output_file
        from circuitqp.netlist.ir import readout_path
        O.check_synth_options(args)
        O.check_board_options(args)
        check_output_file(args.output, "-o")
        check_output_file(readout_path(args.output), "-o (its readout map)")

    def run(self, args):
        from circuitqp.io import load_problem
        from circuitqp.synth import synthesize
        design = synthesize(load_problem(args.problem), **O.synth_kwargs(args))
        tran = None if args.tran is None else {"step": args.tran[0], "stop": args.tran[1]}
        if args.realization == "opamp":
            return self._board(args, design, tran)
        from circuitqp.fileio import atomic_write_many
        from circuitqp.netlist.ir import WRITERS, readout_path
        files = {args.output: WRITERS["spice"](design.netlist, tran=tran)}
        if design.netlist.readout is not None:
            files[readout_path(args.output)] = _readout_json(design.netlist, design.qp)
        atomic_write_many(files)                             # deck + readout map, all-or-nothing
        print(design.summary_line())
        return 0

    def _board(self, args, design, tran):
        import json

        from circuitqp.fileio import atomic_write_many
        from circuitqp.netlist.ir import readout_path
        from circuitqp.board.deck import board_deck, board_netlist
        nl = board_netlist(design.netlist, part=(args.part or "OPA2365").upper(), diodes=args.diodes or "keep",
                           board_seed=args.board_seed, tolerance_pct=1.0 if args.board_tol is None else args.board_tol,
                           from_rest=args.from_rest)
        text = board_deck(nl, design.netlist, tran=tran, opamp_include=args.opamp_include,
                          opamp_subckt=args.opamp_subckt)
        files = {args.output: text}
        if nl.readout is not None:
            files[readout_path(args.output)] = _readout_json(nl, design.qp)
        atomic_write_many(files)
        print(design.summary_line())
        real = nl.meta["realization"]
        print(f"board deck: op-amp {real['part']}, diodes {real['diodes']}, "
              f"{sum(1 for c in text.splitlines() if c[:1] in 'Xx')} op-amp instances, "
              + ("nominal parts" if args.board_seed is None else f"board seed {args.board_seed}"))
        return 0


def _readout_json(nl, qp) -> str:
    """The readout map's JSON plus ``"problem"``: the QP the deck answers (circuitqp keys, sparse triplets;
    :func:`circuitqp.io.json_io.problem_from_json` reads it), so an answer read from a simulation of the deck can
    be certified against its problem."""
    from circuitqp.io.json_io import problem_to_json
    return nl.readout_json({"problem": problem_to_json(qp)})


COMMAND = Synth()
