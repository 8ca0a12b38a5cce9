"""The one map from exceptions to ``circuitqp`` exit codes (README "Exit codes").

    0  success
    2  bad input: a named InputError (problem file, option, output target, netlist), and the circuit-input
       faults found while simulating (floating node, voltage-source loop, no DC path: SingularCircuitError names
       the nodes or branches involved)
    3  unstable circuit (UnstableCircuitError, or a transient verdict ``stable: false``)
    4  the answer failed its certificate (CertificateError: condition and row in the message)
    1  anything else: a genuine internal failure (a bug, ngspice crashing, a full disk)
"""
from __future__ import annotations

import os
import sys
import traceback

from circuitqp.errors import CircuitQPError, InputError, SingularCircuitError, UnstableCircuitError

OK, INTERNAL, BAD_INPUT, UNSTABLE, CERTIFICATE = 0, 1, 2, 3, 4

#: OSErrors that mean "the path the user gave is wrong" (the output checks catch these before any work; a late
#: one still is bad input, not an internal failure).
_USER_OS_ERRORS = (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)


def _is_certificate_error(exc: BaseException) -> bool:
    try:
        from circuitqp.errors import CertificateError   # added by the certificate work (H-cert)
    except ImportError:
        return type(exc).__name__ == "CertificateError"
    return isinstance(exc, CertificateError)


def exit_code(exc: BaseException) -> int:
    """Exit code for an exception raised by a subcommand."""
    if _is_certificate_error(exc):
        return CERTIFICATE
    if isinstance(exc, UnstableCircuitError):
        return UNSTABLE
    if isinstance(exc, (InputError, SingularCircuitError)):
        return BAD_INPUT
    if isinstance(exc, _USER_OS_ERRORS):
        return BAD_INPUT
    if isinstance(exc, CircuitQPError):
        code = int(getattr(exc, "exit_code", INTERNAL))
        return code if code in (INTERNAL, BAD_INPUT, UNSTABLE, CERTIFICATE) else INTERNAL
    return INTERNAL


def message(exc: BaseException, prog: str) -> str:
    """One stderr line: ``circuitqp CMD: error: Type: text`` (``internal error`` for exit code 1 outside the
    circuitqp hierarchy)."""
    text = str(exc).strip() or type(exc).__name__
    if isinstance(exc, OSError) and getattr(exc, "filename", None) and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
    kind = "error" if isinstance(exc, (CircuitQPError,) + _USER_OS_ERRORS) else "internal error"
    return f"{prog}: {kind}: {type(exc).__name__}: {text}"


def report(exc: BaseException, prog: str) -> int:
    """Print the message for ``exc`` on stderr and return its exit code. ``CIRCUITQP_DEBUG=1`` adds the
    traceback."""
    code = exit_code(exc)
    print(message(exc, prog), file=sys.stderr)
    if os.environ.get("CIRCUITQP_DEBUG"):
        traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
    return code
