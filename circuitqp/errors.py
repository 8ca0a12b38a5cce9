"""Named exceptions. Every bad input raises a subclass of :class:`InputError` (CLI exit code 2); an unstable
circuit raises :class:`UnstableCircuitError` (CLI exit code 3)."""


class CircuitQPError(Exception):
    """Base class of all circuitqp errors."""

    exit_code = 1


class InputError(CircuitQPError, ValueError):
    """Bad user input: the message says what is wrong and where."""

    exit_code = 2


class ShapeError(InputError):
    """Array shapes do not agree."""


class NonFiniteError(InputError):
    """NaN or Inf where a finite number is required."""


class NotSymmetricError(InputError):
    """The Hessian is not symmetric."""


class NotPositiveDefiniteError(InputError):
    """The Hessian is not positive definite (the analog array always realizes a PD Hessian)."""

    def __init__(self, message, min_eigenvalue=None):
        super().__init__(message)
        self.min_eigenvalue = min_eigenvalue


class BoundsError(InputError):
    """Inconsistent bounds (lb > ub) or a constraint row that can never hold (0 <= b violated)."""


class InfeasibleError(InputError):
    """The constraints admit no point."""


class UnboundedError(InfeasibleError):
    """The objective is unbounded below on the feasible set (the dual is infeasible)."""


class ProblemFileError(InputError):
    """A problem file cannot be read (unknown keys, bad syntax, unsupported format)."""


class RangeError(InputError):
    """The QP cannot be realized within the configured resistor range or voltage rails."""


class OutputPathError(InputError):
    """An output target cannot be written: a directory where a file is expected, a file where a directory is
    expected, or a missing parent folder. The message names the option (``-o``, ``--out``, ...)."""


class NetlistError(InputError):
    """A netlist is malformed: floating nets, no DC path to ground, unknown cards, duplicate names."""


class SimulationError(CircuitQPError):
    """A simulation failed (non-convergence, singular matrix, timeout)."""

    exit_code = 1


class SingularCircuitError(SimulationError):
    """The MNA matrix is singular; the message names the node(s) involved."""


class NgspiceError(SimulationError):
    """ngspice failed, timed out or is missing."""


class UnstableCircuitError(CircuitQPError):
    """The circuit has an unstable mode at its operating point."""

    exit_code = 3

    def __init__(self, message, modes=None):
        super().__init__(message)
        self.modes = modes or []


class CertificateError(CircuitQPError):
    """An answer failed its KKT certificate against the original QP (CLI exit code 4). ``.certificate`` holds the
    :class:`circuitqp.certificate.Certificate`; the message names the first failed condition and its row."""

    exit_code = 4

    def __init__(self, message, certificate=None):
        super().__init__(message)
        self.certificate = certificate
