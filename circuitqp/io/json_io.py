"""JSON problem files.

One object, in one of two key sets:

* ``H, f, A_ineq, b_ineq, A_eq, b_eq, lb, ub, c0`` (any subset; ``H`` is required by the QP): the QP model
  itself (:class:`circuitqp.qp.QP`), ``c0`` the constant of the objective;
* ``P, q, A, l, u, r`` (OSQP / Maros–Meszaros names: ``min 1/2 x'Px + q'x + r  s.t.  l <= A x <= u``; ``P``
  required, ``A`` with ``l`` and/or ``u``), converted row by row as :func:`circuitqp.io.mat_io.two_sided_qp` does;
* ``P, q, G, h, A, b, lb, ub`` (qpsolvers names: ``G x <= h``, ``A x = b``; ``P`` required).

Matrices are lists of rows, or sparse triplets ``{"shape": [m, n], "row": [...], "col": [...], "data": [...]}``
(0-based indices; repeated (row, col) entries are summed, as in scipy's COO form); vectors flat lists. Infinities
may be written as the strings ``"inf"``, ``"-inf"``, ``"Infinity"``, ``"-Infinity"`` (any case, optional ``+``)
or as numbers too large for a double (``1e309``); NaN (the literal or the string ``"nan"``) is passed on so that the
QP raises NonFiniteError. Unknown keys, and keys of the two sets mixed, are refused (a key the reader ignored
could hold a constraint the answer then violates). The name is the file stem (as
:func:`circuitqp.names.safe_text`: one line of safe characters, it reaches netlist titles and reports).
"""
from __future__ import annotations

import json
import math
import os

import numpy as np
import scipy.sparse as sp

from circuitqp.errors import NonFiniteError, ProblemFileError, ShapeError
from circuitqp.io._common import build_qp, read_text, stem
from circuitqp.qp import QP

KEYS = ("H", "f", "A_ineq", "b_ineq", "A_eq", "b_eq", "lb", "ub", "c0")
OSQP_KEYS = ("P", "q", "A", "l", "u", "r")
QPSOLVERS_KEYS = ("P", "q", "G", "h", "A", "b", "lb", "ub")
MATRIX_KEYS = ("H", "A_ineq", "A_eq", "P", "A")
_COO_KEYS = ("shape", "row", "col", "data")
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


def _index(v, where: str, size: int) -> np.ndarray:
    if not isinstance(v, list):
        raise ProblemFileError(f"{where}: expected a list of integer indices, got {type(v).__name__}")
    out = np.empty(len(v), dtype=np.int64)
    for k, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < size:
            raise ShapeError(f"{where}[{k}]: {json.dumps(x)} is not an index in 0..{size - 1}")
        out[k] = x
    return out


def _coo(v: dict, where: str, ncols: int | None) -> sp.csr_matrix:
    """Sparse triplets {"shape": [m, n], "row", "col", "data"} as CSR (repeated entries summed)."""
    keys = sorted(v)
    if keys != sorted(_COO_KEYS):
        raise ProblemFileError(f"{where}: a sparse matrix object has exactly the keys {', '.join(_COO_KEYS)}; "
                               f"got {', '.join(map(repr, keys)) or 'none'}")
    shape = v["shape"]
    if (not isinstance(shape, list) or len(shape) != 2
            or any(isinstance(t, bool) or not isinstance(t, int) or not 0 <= t <= 10 ** 8 for t in shape)):
        raise ShapeError(f"{where}: shape must be [rows, cols] (two integers >= 0), got {json.dumps(shape)}")
    m, n = shape
    if ncols is not None and n != ncols:
        raise ShapeError(f"{where}: has {n} columns, H has {ncols}")
    data = _vector(v["data"], f"{where}: data")
    row = _index(v["row"], f"{where}: row", m)
    col = _index(v["col"], f"{where}: col", n)
    if not row.size == col.size == data.size:
        raise ShapeError(f"{where}: row, col and data have {row.size}, {col.size}, {data.size} entries; they "
                         f"must have the same length")
    return sp.csr_matrix((data, (row, col)), shape=(m, n))


def _matrix(v, where: str, ncols: int | None):
    if isinstance(v, dict):
        return _coo(v, where, ncols)
    if not isinstance(v, list):
        raise ProblemFileError(f"{where}: expected a list of rows or a sparse {{shape, row, col, data}} object, "
                               f"got {type(v).__name__}")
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
    return problem_from_json(data, p, name=name or stem(p), meta={"source": p, "format": "json"})


def problem_from_json(data, where: str, name: str = "qp", meta: dict | None = None) -> QP:
    """A parsed JSON problem object (any key set of the module docstring) as a :class:`QP` named ``name``; the
    errors name ``where`` (e.g. a file, or ``OUT.readout.json: problem``)."""
    p = where
    if not isinstance(data, dict):
        raise ProblemFileError(f"{p}: top level must be a JSON object with keys {', '.join(KEYS)} (or "
                               f"{', '.join(OSQP_KEYS)}); got {type(data).__name__}")
    style = _style(p, data)
    if style == "osqp":
        return _load_osqp(p, data, name)
    if style == "qpsolvers":
        return _load_qpsolvers(p, data, name)
    if "H" not in data:
        raise ProblemFileError(f"{p}: missing key 'H' (the Hessian is required)")
    fields = {"H": _matrix(data["H"], f"{p}: H", None)}
    ncols = fields["H"].shape[1]
    for k in KEYS[1:]:
        if k == "c0" and k in data:
            fields[k] = _number(data[k], f"{p}: c0")
        elif k in data:
            fields[k] = (_matrix(data[k], f"{p}: {k}", ncols) if k in MATRIX_KEYS
                         else _vector(data[k], f"{p}: {k}"))
    return build_qp(p, **fields, name=name, meta=meta or {"source": p, "format": "json"})


def problem_to_json(qp: QP) -> dict:
    """``qp`` as a JSON-ready problem object with the circuitqp keys, matrices as sparse triplets (so a large
    sparse QP stays small), infinities as "inf"/"-inf", c0 when it is not 0. :func:`problem_from_json` reads it
    back as the same problem."""
    def coo(M):
        C = M.tocoo()
        return {"shape": [int(C.shape[0]), int(C.shape[1])], "row": C.row.tolist(), "col": C.col.tolist(),
                "data": C.data.tolist()}

    def vec(v):
        return [x if math.isfinite(x) else ("inf" if x > 0 else "-inf") for x in np.asarray(v, float).tolist()]
    d = {"H": coo(qp.H), "f": vec(qp.f)}
    if qp.p:
        d["A_ineq"], d["b_ineq"] = coo(qp.A_ineq), vec(qp.b_ineq)
    if qp.q:
        d["A_eq"], d["b_eq"] = coo(qp.A_eq), vec(qp.b_eq)
    d["lb"], d["ub"] = vec(qp.lb), vec(qp.ub)
    if qp.c0 != 0.0:
        d["c0"] = float(qp.c0)
    return d


def _style(p: str, data: dict) -> str:
    """"native", "osqp" or "qpsolvers" from the keys (ProblemFileError for unknown or mixed keys)."""
    allowed = set(KEYS) | set(OSQP_KEYS) | set(QPSOLVERS_KEYS)
    for k in data:
        if k not in allowed:
            raise ProblemFileError(f"{p}: unknown key {k!r}; allowed keys are {', '.join(KEYS)} (or the OSQP "
                                   f"names {', '.join(OSQP_KEYS)}, or the qpsolvers names "
                                   f"{', '.join(QPSOLVERS_KEYS)})")
    native = [k for k in data if k in KEYS and k not in ("lb", "ub")]
    osqp = [k for k in data if k in ("l", "u", "r")]
    qps = [k for k in data if k in ("G", "h", "b")]
    shared = [k for k in data if k in ("P", "q", "A")]
    sets = [(nm, ks) for nm, ks in (("circuitqp", native), ("OSQP", osqp), ("qpsolvers", qps)) if ks]
    if len(sets) > 1 or (native and shared):
        parts = sets + ([("OSQP/qpsolvers", shared)] if native and shared else [])
        raise ProblemFileError(f"{p}: keys of two formats mixed ("
                               + "; ".join(f"{', '.join(ks)}: {nm} names" for nm, ks in parts) + "); use one set")
    if native or not (osqp or qps or shared):
        return "native"
    if osqp:
        bounds = [k for k in ("lb", "ub") if k in data]
        if bounds:
            raise ProblemFileError(f"{p}: {', '.join(bounds)} with the OSQP names: OSQP bounds variables as rows "
                                   f"of A (l <= A x <= u); use the qpsolvers names P, q, G, h, A, b, lb, ub instead")
        return "osqp"
    if qps or "A" not in data:
        return "qpsolvers"
    raise ProblemFileError(f"{p}: key 'A' needs l/u (OSQP: l <= A x <= u) or b (qpsolvers: A x = b)")


def _load_qpsolvers(p: str, data: dict, name) -> QP:
    """The qpsolvers key set: min 1/2 x'Px + q'x  s.t.  G x <= h, A x = b, lb <= x <= ub."""
    if "P" not in data:
        raise ProblemFileError(f"{p}: missing key 'P' (qpsolvers names: P, q, G, h, A, b, lb, ub)")
    fields = {"H": _matrix(data["P"], f"{p}: P", None)}
    n = fields["H"].shape[1]
    for M, b, qk, qb in (("G", "h", "A_ineq", "b_ineq"), ("A", "b", "A_eq", "b_eq")):
        if (M in data) != (b in data):
            have, miss = (M, b) if M in data else (b, M)
            raise ShapeError(f"{p}: {have} is given but {miss} is not (qpsolvers needs both or neither)")
        if M in data:
            fields[qk] = _matrix(data[M], f"{p}: {M}", n)
            fields[qb] = _vector(data[b], f"{p}: {b}")
    if "q" in data:
        fields["f"] = _vector(data["q"], f"{p}: q")
    for k in ("lb", "ub"):
        if k in data:
            fields[k] = _vector(data[k], f"{p}: {k}")
    return build_qp(p, **fields, name=name or stem(p), meta={"source": p, "format": "json-qpsolvers"})


def _load_osqp(p: str, data: dict, name) -> QP:
    """The OSQP key set (module docstring) as a QP."""
    from circuitqp.io.mat_io import two_sided_qp
    if "P" not in data:
        raise ProblemFileError(f"{p}: missing key 'P' (OSQP names: P, q, A, l, u, r)")
    P = sp.csr_matrix(_matrix(data["P"], f"{p}: P", None))
    n = P.shape[0]
    if P.shape != (n, n):
        raise ShapeError(f"{p}: P must be square, has shape {P.shape}")
    if "A" in data:
        A = sp.csr_matrix(_matrix(data["A"], f"{p}: A", n))
        if A.shape[1] != n:
            raise ShapeError(f"{p}: A has {A.shape[1]} columns, P has {n}")
    elif "l" in data or "u" in data:
        raise ProblemFileError(f"{p}: missing key 'A'; l and u bound the rows of A")
    else:
        A = sp.csr_matrix((0, n))
    m = A.shape[0]
    if m and "l" not in data and "u" not in data:
        raise ProblemFileError(f"{p}: missing keys 'l', 'u'; A has {m} rows (give l <= A x <= u)")

    def vec(k, size, default):
        if k not in data:
            return np.full(size, default)
        v = _vector(data[k], f"{p}: {k}")
        if v.size != size:
            raise ShapeError(f"{p}: {k} has {v.size} entries, expected {size}")
        if np.isnan(v).any():
            raise NonFiniteError(f"{p}: {k}[{int(np.flatnonzero(np.isnan(v))[0])}] is NaN")
        return v
    q = vec("q", n, 0.0)
    l, u = vec("l", m, -math.inf), vec("u", m, math.inf)
    r = _number(data["r"], f"{p}: r") if "r" in data else 0.0
    P.sort_indices()
    A.sort_indices()
    return two_sided_qp(p, P, q, A, l, u, r, name=name or stem(p), meta={"source": p, "format": "json-osqp"})


def save_json(qp: QP, path) -> None:
    """Write ``qp`` as a JSON problem file (``QP.to_dict()``, dense lists, plus ``c0`` when it is not 0; atomic).
    The name is not stored (the reader takes the file stem)."""
    from circuitqp.fileio import atomic_write_many
    d = qp.to_dict()
    if qp.c0 != 0.0:
        d["c0"] = float(qp.c0)
    text = json.dumps(d, indent=1, allow_nan=False) + "\n"
    atomic_write_many({os.fspath(path): text})
