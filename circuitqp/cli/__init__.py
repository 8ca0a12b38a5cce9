"""Command line: ``circuitqp synth | solve | demo | transient | mav | kicad | report | sweep | montecarlo``.

Each subcommand lives in its own module (``circuitqp/cli/<name>.py``: parse -> call the library -> print) and is
imported only when it runs; an ImportError propagates (a broken command is never silently dropped).
Exit codes (one map, :mod:`circuitqp.cli.errors`): 0 success, 2 bad input (nothing written; includes the
circuit-input faults floating node, voltage-source loop, no DC path), 3 unstable circuit, 4 the answer failed its
certificate, 1 internal failure.
"""
from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class _Entry:
    module: str
    summary: str


#: name -> (module, one-line help). Modules are imported lazily by :func:`load_command`.
COMMANDS = {
    "synth": _Entry("circuitqp.cli.synth", "synthesize the array and write OUT.cir + OUT.readout.json"),
    "solve": _Entry("circuitqp.cli.solve", "solve the QP with the circuit, certify it, compare with the reference"),
    "demo": _Entry("circuitqp.cli.demo", "the main job: synthesize and verify the MAV QP circuits, and more"),
    "transient": _Entry("circuitqp.cli.transient", "transient simulation with settling time and stability verdict"),
    "mav": _Entry("circuitqp.cli.mav", "closed-loop MAV flight with the CLF-CBF-QP filter (Fig. 5)"),
    "kicad": _Entry("circuitqp.cli.kicad", "KiCad PCB netlist + BOM with E-series values and the QP error they cause"),
    "report": _Entry("circuitqp.cli.report", "Monte Carlo accuracy, settling and stability report; error model"),
    "sweep": _Entry("circuitqp.cli.sweep", "Fig. 5 flights swept over loop rate and analog error level"),
    "montecarlo": _Entry("circuitqp.cli.montecarlo", "one Monte Carlo sweep of circuit variations (JSONL)"),
    "validate-model": _Entry("circuitqp.cli.validate_model", "boards in the loop vs the fitted error model"),
}


def load_command(name: str):
    """The Command instance of subcommand ``name`` (imports its module; ImportError propagates)."""
    return importlib.import_module(COMMANDS[name].module).COMMAND


def _usage() -> str:
    w = max(map(len, COMMANDS))
    lines = ["usage: circuitqp COMMAND [options]   (circuitqp COMMAND --help for its options)", "",
             "Analog QP solver circuits.", "", "commands:"]
    lines += [f"  {n:<{w}}  {e.summary}" for n, e in COMMANDS.items()]
    lines += ["", "exit codes: 0 ok, 2 bad input, 3 unstable circuit, 4 answer failed its certificate, "
                  "1 internal failure"]
    return "\n".join(lines)


def main(argv=None) -> int:
    """Entry point of the ``circuitqp`` script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    name = argv[0]
    if name not in COMMANDS:
        print(_usage(), file=sys.stderr)
        print(f"circuitqp: error: unknown command {name!r}; choose from {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    return load_command(name).main(argv[1:])


def build_parser():
    """An argparse parser with every subcommand (imports them all; for documentation and shell completion)."""
    import argparse
    ap = argparse.ArgumentParser(prog="circuitqp", description="Analog QP solver circuits")
    sub = ap.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        load_command(name).parser(sub)
    return ap
