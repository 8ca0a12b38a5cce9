"""JSON problem files.

One object with exactly the keys ``H, f, A_ineq, b_ineq, A_eq, b_eq, lb, ub`` (any subset; ``H`` is required by the
QP). Matrices are lists of rows, vectors flat lists. Infinities may be written as the strings ``"inf"``, ``"-inf"``,
``"Infinity"``, ``"-Infinity"`` (any case, optional ``+``) or as numbers too large for a double (``1e309``); NaN (the
literal or the string ``"nan"``) is passed on so that the QP raises NonFiniteError. ``c0`` and ``name`` are not
part of the format: the name is the file stem (as :func:`circuitqp.names.safe_text`: one line of safe characters,
it reaches netlist titles and reports), the constant is 0.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from circuitqp.errors import ProblemFileError, ShapeError
from circuitqp.io._common import build_qp, read_text, stem
from circuitqp.qp import QP

KEYS = ("H", "f", "A_ineq", "b_ineq", "A_eq", "b_eq", "lb", "ub")
MATRIX_KEYS = ("H", "A_ineq", "A_eq")
_INF_WORDS = {"inf": math.inf, "+inf": math.inf, "-inf": -math.inf, "infinity": math.inf,
              "+infinity": math.inf, "-infinity": -math.inf, "nan": math.nan}


def _number(v, where: str) -> float:
    if isinstance(v, bool) or v is None:
        raise ProblemFileError(f"{where}: {json.dumps(v)} is not a number")
    if isinstance(v, (int, float)):
        try:
            return float(v)
        except OverflowError:
            return math.inf if v > 0 else -math.inf
    if isinstance(v, str):
        w = _INF_WORDS.get(v.strip().lower())
        if w is None:
            raise ProblemFileError(f"{where}: string {v!r} is not a number (infinities may be written "
                                   f"\"inf\", \"-inf\", \"Infinity\")")
        return w
    raise ProblemFileError(f"{where}: expected a number, got {type(v).__name__}")


def _vector(v, where: str) -> np.ndarray:
    if not isinstance(v, list):
        raise ProblemFileError(f"{where}: expected a list of numbers, got {type(v).__name__}")
    out = np.empty(len(v))
    for i, x in enumerate(v):
        if isinstance(x, list):
            raise ShapeError(f"{where}[{i}]: a vector must be a flat list, found a nested list")
        out[i] = _number(x, f"{where}[{i}]")
    return out


def _matrix(v, where: str, ncols: int | None) -> np.ndarray:
    if not isinstance(v, list):
        raise ProblemFileError(f"{where}: expected a list of rows, got {type(v).__name__}")
    if not v:
        return np.zeros((0, ncols or 0))
    rows = []
    for i, row in enumerate(v):
        if not isinstance(row, list):
            raise ShapeError(f"{where}[{i}]: a matrix must be a list of rows (lists), found {type(row).__name__}")
        r = _vector(row, f"{where}[{i}]")
        if rows and r.size != rows[0].size:
            raise ShapeError(f"{where}[{i}]: row has {r.size} entries, row 0 has {rows[0].size}")
        rows.append(r)
    return np.vstack(rows)


def load_json(path, name: str | None = None) -> QP:
    """Read a JSON problem file (see module docstring) into a :class:`QP` named ``name`` (default: file stem)."""
    text = read_text(path)
    p = os.fspath(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProblemFileError(f"{p}:{exc.lineno}:{exc.colno}: malformed JSON: {exc.msg}") from None
    except RecursionError:
        raise ProblemFileError(f"{p}: malformed JSON: nesting too deep") from None
    if not isinstance(data, dict):
        raise ProblemFileError(f"{p}: top level must be a JSON object with keys {', '.join(KEYS)}; "
                               f"got {type(data).__name__}")
    for k in data:
        if k not in KEYS:
            raise ProblemFileError(f"{p}: unknown key {k!r}; allowed keys are {', '.join(KEYS)}")
    if "H" not in data:
        raise ProblemFileError(f"{p}: missing key 'H' (the Hessian is required)")
    fields = {"H": _matrix(data["H"], f"{p}: H", None)}
    ncols = fields["H"].shape[1]
    for k in KEYS[1:]:
        if k in data:
            fields[k] = (_matrix(data[k], f"{p}: {k}", ncols) if k in MATRIX_KEYS
                         else _vector(data[k], f"{p}: {k}"))
    return build_qp(p, **fields, name=name or stem(p), meta={"source": p, "format": "json"})


def save_json(qp: QP, path) -> None:
    """Write ``qp`` as a JSON problem file (``QP.to_dict()``, dense lists; atomic). ``c0`` and ``name`` are not
    stored (the format has no keys for them)."""
    from circuitqp.fileio import atomic_write_many
    text = json.dumps(qp.to_dict(), indent=1, allow_nan=False) + "\n"
    atomic_write_many({os.fspath(path): text})
