"""``circuitqp kicad PROBLEM -o BOARD.net [--series E96] [--bom BOM.csv] [--summary S.json]``: PCB netlist, BOM
and snapping error.

PROBLEM is a QP file (``.json``, ``.mat``, ``.qps``, ``.mps``; synthesized with the synthesis options) or a SPICE
netlist written by ``circuitqp synth`` (``.cir``, ``.sp``, ``.spice``, ``.ckt``; read by
:mod:`circuitqp.netlist.spice_reader`, its ``NAME.readout.json`` used when present). Prints the BOM summary
(``--json`` for JSON) with the QP error the real values cause, certified against the QP for a problem file (the
unsnapped circuit's answer must pass its KKT certificate; the snapped board's error is measured against the
reference optimum). A problem file is synthesized for the board's analog window (``--rail`` defaults to
:func:`circuitqp.board.bom.board_rail`). All files are written together or not at all: nothing on bad input
(exit 2, every option checked before the problem is read) nor for a board that would not work (exit 4: the
snapped circuit has no DC point or saturates an op-amp; ``--no-solve`` writes it unchecked).
"""
from __future__ import annotations

import json
import os

from circuitqp.cli import options as O
from circuitqp.cli.base import Command
from circuitqp.errors import InputError, ProblemFileError

SPICE_SUFFIXES = (".cir", ".sp", ".spice", ".ckt")


def parse_footprints(items) -> dict:
    """``--footprint CLASS=LIB:NAME`` items -> {CLASS: "LIB:NAME" or None}."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise ProblemFileError(f"--footprint {it!r}: use CLASS=Library:Footprint (or role:ROLE=..., name:NAME=...)")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip() or None
    return out


def _kkt(c: dict) -> float:
    """Largest KKT residual of a certificate dict (primal, stationarity, dual, complementarity)."""
    vals = [c.get(k) for k in ("primal_infeasibility", "stationarity", "dual_infeasibility", "complementarity")]
    return max(float(v) for v in vals if v is not None)


class Kicad(Command):
    name = "kicad"
    help = "KiCad PCB netlist + BOM with E-series values and the QP error they cause"
    description = __doc__

    def add_arguments(self, p):
        p.add_argument("problem", help="QP file (.json .mat .qps .mps) or SPICE netlist (.cir .sp .spice)")
        p.add_argument("-o", "--output", required=True, help="KiCad netlist to write (BOARD.net)")
        p.add_argument("--series", default="E96", help="resistor E-series: E24, E96, E192 (also E3..E48)")
        p.add_argument("--bom", default=None, help="also write the BOM CSV here (a file)")
        p.add_argument("--summary", default=None, help="also write the BOM summary JSON here (a file)")
        p.add_argument("--max-snap-error", type=O.positive, default=None,
                       help="largest allowed relative error of a snapped resistor (default: the series' worst case)")
        p.add_argument("--tolerance", type=O.positive, default=None,
                       help="resistor tolerance listed in the BOM (relative)")
        p.add_argument("--nic", choices=["pair", "single"], default="pair",
                       help="NIC set resistor from two series resistors (default) or one")
        p.add_argument("--nic-ratio", type=O.positive, default=0.1,
                       help="NIC R1/R2 (default 0.1: R1 = 1k, R2 = 10k)")
        p.add_argument("--nic-port", choices=["ocs", "scs"], default="ocs",
                       help="NIC port on the op-amp's inverting (ocs, default) or non-inverting (scs) input")
        p.add_argument("--footprint", action="append", metavar="CLASS=LIB:NAME",
                       help="override a footprint (classes: resistor capacitor opamp diode digipot dac connector ...)")
        p.add_argument("--no-solve", action="store_true", help="skip the snapped-circuit DC solve")
        p.add_argument("--json", action="store_true", help="print the summary as JSON")
        O.add_synth_options(p)

    def check(self, args):
        from circuitqp.fileio import check_output_file
        O.check_synth_options(args)
        O.check_input_file(args.problem, "PROBLEM")
        targets = {}
        for opt, path in (("-o", args.output), ("--bom", args.bom), ("--summary", args.summary)):
            if path is None:
                continue
            check_output_file(path, opt)
            key = os.path.abspath(path)
            if key in targets:
                raise InputError(f"{opt} {path!r}: the same file as {targets[key]}")
            targets[key] = opt
        args.footprints = parse_footprints(args.footprint)
        # every option checked before any work (the netlist-dependent ones, name:/role: footprint keys and the
        # values themselves, are checked by build_board before anything is written)
        from circuitqp.board import eseries
        from circuitqp.board.bom import check_nic_ratio
        from circuitqp.board.footprints import merged_footprints
        args.series = eseries.normalize(args.series)
        merged_footprints(args.footprints)
        try:
            check_nic_ratio(args.nic_ratio, args.series)
        except InputError as exc:
            raise InputError(f"--nic-ratio {args.nic_ratio:g}: {str(exc).split(': ', 1)[1]}") from None
        for opt, v in (("--tolerance", args.tolerance), ("--max-snap-error", args.max_snap_error)):
            if v is not None and not v < 1:
                raise InputError(f"{opt} {v:g}: a relative figure below 1 (0.01 = 1 %)")

    def run(self, args):
        from circuitqp.board.kicad import export
        design = None
        if os.path.splitext(args.problem)[1].lower() in SPICE_SUFFIXES:
            from circuitqp.netlist.spice_reader import read_spice
            nl = read_spice(args.problem)
        else:
            from circuitqp.board.bom import board_rail
            from circuitqp.io import load_problem
            from circuitqp.synth import synthesize
            if args.rail is None:      # the board's own window (5 V supply, NIC output swing), not synth's 2.5 V
                args.rail = board_rail(args.nic_ratio)
            design = synthesize(load_problem(args.problem), **O.synth_kwargs(args))
            nl = design.netlist
        summ = export(nl, args.output, series=args.series, bom_path=args.bom, summary_path=args.summary,
                      footprints=args.footprints, solve=not args.no_solve, max_rel_error=args.max_snap_error,
                      tolerance=args.tolerance, nic=args.nic, nic_ratio=args.nic_ratio, nic_port=args.nic_port,
                      design=design)
        if args.json:
            print(json.dumps(summ, sort_keys=True))
            return 0
        kinds = ", ".join(f"{v} {k}" for k, v in summ["by_kind"].items())
        print(f"{args.output}: {summ['parts']} parts ({kinds}), {summ['bom_lines']} BOM lines, series {summ['series']}")
        print(f"  resistors: max snap error {summ['resistors']['max_rel_snap_error']:.3g}; NICs: "
              f"{summ['negative_resistors']['count']}; DAC channels {summ['dac']['channels']} on "
              f"{summ['dac']['ics']} IC(s); ADC channels {summ['adc']['channels']}; digipot channels "
              f"{summ['digipots']['channels']}")
        e = summ.get("qp_error")
        if e and e.get("status") == "ok":
            print(f"  QP error of the snapped circuit: max abs {e['max_abs']:.3g}, relative {e['max_rel']:.3g}"
                  " (against the unsnapped circuit)")
            src = e.get("by_source") or {}
            if src:
                print("    alone: " + "; ".join(f"{k.replace('_', ' ')} {v:.3g}" if isinstance(v, float) else
                                              f"{k.replace('_', ' ')}: {v}" for k, v in src.items()))
            if e.get("certified"):
                v, c0, c1 = e["vs_reference"], e["ideal_certificate"], e["snapped_certificate"]
                print(f"  against the QP optimum ({e['reference']['solver']}): max abs {v['max_abs']:.3g}, "
                      f"relative {v['max_rel']:.3g}; unsnapped circuit certified "
                      f"{'ok' if c0['ok'] else 'FAILED'} (KKT residual {_kkt(c0):.3g}); snapped board's KKT "
                      f"residual {_kkt(c1):.3g} (the snapping error, not enforced)")
            else:
                print("  not certified: a SPICE netlist carries no QP (give the problem file to certify the error)")
        elif e:
            print(f"  QP error: {e['error']}")
        for w in summ["warnings"]:
            print(f"  warning: {w}")
        return 0


COMMAND = Kicad()
