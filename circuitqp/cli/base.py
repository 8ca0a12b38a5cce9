"""The base of every subcommand: parse -> check (options, output targets; before any work) -> run -> exit code.

A subcommand module defines one :class:`Command` subclass and exposes an instance as ``COMMAND``. ``run`` calls
the library and prints; it raises on failure and :mod:`circuitqp.cli.errors` turns the exception into the exit
code (the only place that does).
"""
from __future__ import annotations

import argparse
import sys

from circuitqp.cli import errors


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors raise instead of exiting (the exit code comes from one place)."""

    def error(self, message):      # noqa: D401 - argparse API
        raise _ParseError(self.prog, message)


class _ParseError(Exception):
    def __init__(self, prog, message):
        super().__init__(message)
        self.prog = prog


class Command:
    """One ``circuitqp`` subcommand. Subclasses set ``name``, ``help`` (one line), optionally ``description``,
    and implement :meth:`add_arguments`, :meth:`check` (validation needing several options or the file system;
    no work) and :meth:`run` (returns the exit code, normally 0; 3 for an unstable verdict)."""

    name = ""
    help = ""
    description = None

    def add_arguments(self, p: argparse.ArgumentParser) -> None:
        raise NotImplementedError

    def check(self, args) -> None:
        """Cross-option and output-target checks; raise an InputError naming the option."""

    def run(self, args) -> int:
        raise NotImplementedError

    # ------------------------------------------------------------------ machinery
    @property
    def prog(self) -> str:
        return f"circuitqp {self.name}"

    def parser(self, parent=None) -> argparse.ArgumentParser:
        """The argparse parser of this command (a subparser of ``parent`` when given)."""
        kw = dict(help=self.help, description=self.description or self.help,
                  formatter_class=argparse.RawDescriptionHelpFormatter)
        if parent is not None:
            p = parent.add_parser(self.name, **kw)
        else:
            kw.pop("help")
            p = _Parser(prog=self.prog, **kw)
        self.add_arguments(p)
        return p

    def parse(self, argv) -> argparse.Namespace:
        """Parse ``argv``; raises :class:`_ParseError` on a bad option (argparse's message names it)."""
        return self.parser().parse_args(list(argv))

    def main(self, argv) -> int:
        """Parse, check, run; every exception becomes its exit code (:func:`circuitqp.cli.errors.exit_code`)."""
        try:
            args = self.parse(argv)
        except _ParseError as exc:
            print(self.parser().format_usage().rstrip(), file=sys.stderr)
            print(f"{exc.prog}: error: {exc}", file=sys.stderr)
            return errors.BAD_INPUT
        except SystemExit as exc:          # --help / --version
            return 0 if exc.code in (0, None) else errors.BAD_INPUT
        try:
            self.check(args)
            return int(self.run(args) or 0)
        except KeyboardInterrupt:
            print(f"{self.prog}: interrupted", file=sys.stderr)
            return 130
        except Exception as exc:   # noqa: BLE001 - the one place mapping exceptions to exit codes
            return errors.report(exc, self.prog)
