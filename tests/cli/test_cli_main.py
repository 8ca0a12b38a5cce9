"""The command registry and the one error -> exit-code map."""
import subprocess
import sys

import pytest

from circuitqp import cli
from circuitqp.cli import errors
from circuitqp.cli.base import Command
from circuitqp.errors import (BoundsError, CircuitQPError, InputError, NetlistError, NgspiceError, OutputPathError,
                              SimulationError, SingularCircuitError, UnstableCircuitError)


def test_every_registered_command_loads_and_is_named_after_its_key():
    for name in cli.COMMANDS:
        cmd = cli.load_command(name)
        assert isinstance(cmd, Command) and cmd.name == name
    sub = cli.build_parser()._subparsers._group_actions[0].choices
    assert set(sub) == set(cli.COMMANDS)


def test_import_error_propagates(monkeypatch):
    """A command whose module cannot be imported is an error, never a silently missing subcommand."""
    monkeypatch.setitem(cli.COMMANDS, "broken", cli._Entry("circuitqp.cli.no_such_module", "broken"))
    with pytest.raises(ImportError):
        cli.main(["broken"])


def test_help_unknown_and_missing_command(capsys):
    assert cli.main(["--help"]) == 0
    assert "exit codes" in capsys.readouterr().out
    assert cli.main([]) == 2
    assert cli.main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err
    assert cli.main(["synth", "--help"]) == 0
    assert "--tran" in capsys.readouterr().out


def test_console_script_entry_point(tmp_path):
    p = subprocess.run([sys.executable, "-m", "circuitqp.cli", "synth", "--tran", "1", "0.5"], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and "--tran" in p.stderr


@pytest.mark.parametrize("exc, code", [
    (BoundsError("b"), 2), (NetlistError("n"), 2), (OutputPathError("o"), 2),
    (SingularCircuitError("singular DC matrix; involved: y"), 2), (FileNotFoundError(2, "No such file", "x"), 2),
    (UnstableCircuitError("u"), 3), (SimulationError("s"), 1), (NgspiceError("n"), 1), (RuntimeError("bug"), 1),
    (ValueError("numpy said so"), 1), (CircuitQPError("c"), 1),
])
def test_exit_code_map(exc, code):
    assert errors.exit_code(exc) == code


def test_certificate_error_exits_4():
    from circuitqp.errors import CertificateError
    assert CertificateError("answer failed its certificate: x").exit_code == 4
    assert errors.exit_code(CertificateError("answer failed its certificate: x")) == 4


class _Raises(Command):
    name = "raises"
    help = "test command"

    def __init__(self, exc):
        self.exc = exc

    def add_arguments(self, p):
        p.add_argument("--n", type=cli.options.count, default=1)

    def run(self, args):
        raise self.exc


def test_command_maps_exceptions_and_names_them(capsys):
    assert _Raises(InputError("row 3 is bad")).main([]) == 2
    err = capsys.readouterr().err
    assert "circuitqp raises: error: InputError: row 3 is bad" in err
    assert _Raises(KeyError("k")).main([]) == 1
    assert "internal error: KeyError" in capsys.readouterr().err
    assert _Raises(InputError("x")).main(["--n", "0"]) == 2
    assert "argument --n: must be >= 1" in capsys.readouterr().err


def test_a_failing_certificate_through_a_command_exits_4(capsys):
    """A real certificate of a wrong answer (x off the optimum) raises through enforce -> exit 4 naming the
    condition."""
    import numpy as np

    from circuitqp.certificate import certify
    from circuitqp.cli._answer import enforce
    from circuitqp.qp import QP
    qp = QP(np.eye(2), np.array([-1.0, -1.0]), ub=np.array([0.5, 2.0]))
    cert = certify(qp, np.array([0.9, 1.0]))          # violates x0 <= 0.5
    assert not cert.ok

    class Cert(Command):
        name = "cert"

        def add_arguments(self, p):
            pass

        def run(self, args):
            enforce(cert)
            return 0
    assert Cert().main([]) == 4
    err = capsys.readouterr().err
    assert "answer failed its certificate" in err and cert.failures[0]["condition"] in err
