"""MAT problem files: the Maros–Meszaros / OSQP benchmark field set and MATLAB quadprog's.

**Maros–Meszaros / OSQP** (qpbenchmark, OSQP benchmark files; values with ``|v| >= 1e20`` infinite, see below):
``P`` (n, n), ``q`` (n,), ``r`` (scalar, optional),
``A`` (m, n), ``l``/``u`` (m,), optional ``n``/``m`` (checked against the matrices)::

    minimize 0.5 x'Px + q'x + r   subject to   l <= A x <= u.

A ``P`` holding one triangle only (OSQP's solver input) is refused (NotSymmetricError): the triangle of a symmetric
matrix and the quadratic form x'Px read it differently.

**quadprog** (``quadprog(H, f, A, b, Aeq, beq, lb, ub, x0)``): ``H, f, A, b, Aeq, beq, lb, ub`` (``[]`` = not
given; ``H = []`` with ``f``: an LP; ``x0`` is read and ignored)::

    minimize 0.5 x'Hx + f'x   subject to   A x <= b,  Aeq x = beq,  lb <= x <= ub.

Either set may sit at the top level or in the file's one struct variable (``save('p.mat', 'prob')``). Text fields
(a name, a note) are skipped and listed in ``meta["skipped_fields"]``; any other unknown field, or fields of both
sets, is a ProblemFileError (a field the reader ignored could hold a constraint the answer then violates).
MATLAB v4, v6 and v7 files are read; v7.3 (HDF5) is refused with "save with -v7".

Values with ``|v| >= 1e20`` are infinite (to 1e-9 relative: some files store 1e20 as 9.999999999999998e19).
Conversion to the QP model, row by row of ``A``:

* a row holding a single entry exactly 1.0 in column j becomes the bounds ``l_i <= x_j <= u_i`` (intersected when
  several rows bound the same variable; the files put the identity in the last n rows);
* an empty row is dropped (BoundsError if ``l_i <= 0 <= u_i`` fails), as is a row with both sides infinite;
* ``l_i == u_i`` (finite) gives an ``A_eq`` row;
* otherwise finite ``u_i`` gives the ``A_ineq`` row ``a_i x <= u_i`` and finite ``l_i`` the row ``-a_i x <= -l_i``
  (in row order, upper before lower).

``meta`` records the origin: ``ineq_rows``/``ineq_sign`` (source row and sign of each A_ineq row), ``eq_rows``,
``bound_rows``, ``dropped_rows``. Convexity is not checked (several files have a singular P). scipy's reader runs
in a worker process (:mod:`circuitqp.io.mat_worker`): it crashes (SIGSEGV) on some corrupt files. Complex fields,
and text, cell or nested struct fields where a matrix is expected, are refused (numpy would silently drop an
imaginary part). The two-sided conversion above is :func:`two_sided_qp` (also used by the JSON OSQP key set).
"""
from __future__ import annotations

import numpy as np
import scipy.io as sio
import scipy.sparse as sp

from circuitqp.errors import BoundsError, NonFiniteError, NotSymmetricError, ProblemFileError, ShapeError
from circuitqp.io._common import build_qp, check_file, stem
from circuitqp.qp import QP

MM_INF = 1e20
_INF_RTOL = 1e-9
REQUIRED = ("P", "q", "A", "l", "u")


def _inf(v: np.ndarray) -> np.ndarray:
    """Map |v| >= 1e20 (to 1e-9 relative) to +-inf."""
    v = np.array(v, dtype=float)
    big = np.abs(v) >= MM_INF * (1.0 - _INF_RTOL)
    v[big] = np.copysign(np.inf, v[big])
    return v


def _numeric(x, key, where) -> np.ndarray:
    """``x`` as a real float array; ProblemFileError for text, cells, structs or complex values."""
    from circuitqp.io.mat_worker import NonNumeric
    if isinstance(x, NonNumeric):
        raise ProblemFileError(f"{where}: {key} is not numeric (MATLAB class {x.kind!r}: text, cell or struct)")
    if sp.issparse(x):
        x = x.toarray()
    arr = np.asarray(x)
    if np.iscomplexobj(arr):
        raise ProblemFileError(f"{where}: {key} holds complex numbers; a QP needs real data")
    if arr.dtype.kind not in "biuf":
        raise ProblemFileError(f"{where}: {key} is not numeric (MATLAB class {arr.dtype.kind!r}: text, cell or "
                               f"struct)")
    return arr.astype(float)


def _vec(d, key, size, where) -> np.ndarray:
    v = _numeric(d[key], key, where)
    if v.ndim > 2 or (v.ndim == 2 and min(v.shape) > 1):
        raise ShapeError(f"{where}: {key} must be a vector, has shape {v.shape}")
    v = v.reshape(-1)
    if size is not None and v.size != size:
        raise ShapeError(f"{where}: {key} has {v.size} entries, expected {size}")
    nan = np.flatnonzero(np.isnan(v))
    if nan.size:
        raise NonFiniteError(f"{where}: {key}[{nan[0]}] is NaN")
    return v


def _sparse(d, key, where) -> sp.csr_matrix:
    from circuitqp.io.mat_worker import NonNumeric
    M = d[key]
    if isinstance(M, NonNumeric):
        raise ProblemFileError(f"{where}: {key} is not a numeric matrix (MATLAB class {M.kind!r})")
    if sp.issparse(M):
        if np.iscomplexobj(M.data):
            raise ProblemFileError(f"{where}: {key} holds complex numbers; a QP needs real data")
        if M.dtype.kind not in "biuf":
            raise ProblemFileError(f"{where}: {key} is not a numeric matrix")
    else:
        M = _numeric(M, key, where)
        if M.ndim != 2:
            raise ShapeError(f"{where}: {key} must be a 2-D matrix, has shape {M.shape}")
    try:
        M = sp.csr_matrix(M, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProblemFileError(f"{where}: {key} is not a numeric matrix ({exc})") from None
    M.sum_duplicates()
    M.eliminate_zeros()
    M.sort_indices()
    if not np.all(np.isfinite(M.data)):
        k = int(np.flatnonzero(~np.isfinite(M.data))[0])
        row = int(np.searchsorted(M.indptr, k, side="right") - 1)
        raise NonFiniteError(f"{where}: {key}[{row},{M.indices[k]}] = {M.data[k]!r}: must be finite")
    return M


MM_FIELDS = ("P", "q", "r", "A", "l", "u", "n", "m")
QUADPROG_FIELDS = ("H", "f", "A", "b", "Aeq", "beq", "lb", "ub", "x0")
_TEXT_KINDS = ("U", "S")


def _fields(d: dict, p: str) -> tuple:
    """(style, fields) of a loaded MAT file: "maros-meszaros" (P, q, A, l, u, r, n, m: Maros–Meszaros and OSQP
    benchmark files) or "quadprog" (H, f, A, b, Aeq, beq, lb, ub [, x0]: MATLAB's quadprog arguments), at the top
    level or inside the file's one struct variable. Text fields that are not problem data (a name, a note) are
    skipped and listed in the second element of the returned fields' ``__skipped__``; any other field is refused
    (a field the reader would ignore could hold a constraint the answer then violates)."""
    from circuitqp.io.mat_worker import MatStruct, NonNumeric
    if not any(k in d for k in MM_FIELDS + QUADPROG_FIELDS):
        structs = [k for k, v in d.items() if isinstance(v, MatStruct)]
        if len(structs) == 1 and len(d) == 1:
            d = dict(d[structs[0]])
            p = f"{p}: struct {structs[0]!r}"
    def text(v):
        return (isinstance(v, NonNumeric) and v.kind in _TEXT_KINDS) or (
            isinstance(v, np.ndarray) and v.dtype.kind in _TEXT_KINDS)
    skipped = sorted(k for k, v in d.items() if k not in MM_FIELDS + QUADPROG_FIELDS and text(v))
    d = {k: v for k, v in d.items() if k not in skipped}
    mm = [k for k in d if k in ("P", "q", "l", "u", "r", "n", "m")]
    qd = [k for k in d if k in ("H", "f", "b", "Aeq", "beq", "lb", "ub", "x0")]
    if mm and qd:
        raise ProblemFileError(f"{p}: fields of two formats mixed ({', '.join(sorted(mm))} are Maros–Meszaros / "
                               f"OSQP names, {', '.join(sorted(qd))} quadprog names); use one: P, q, A, l, u "
                               f"[, r] or H, f, A, b, Aeq, beq, lb, ub")
    style = "quadprog" if qd else "maros-meszaros"
    known = QUADPROG_FIELDS if qd else MM_FIELDS
    unknown = sorted(k for k in d if k not in known)
    if unknown:
        raise ProblemFileError(f"{p}: unknown field(s) {', '.join(unknown)}; a problem file holds P, q, A, l, u "
                               f"[, r, n, m] (Maros–Meszaros / OSQP) or H, f, A, b, Aeq, beq, lb, ub (quadprog)")
    if not d or (style == "maros-meszaros" and "P" not in d):
        missing = [k for k in REQUIRED if k not in d]
        raise ProblemFileError(f"{p}: missing field(s) {', '.join(missing)}; a Maros–Meszaros file holds "
                               f"P, q, A, l, u (and r, n, m); a quadprog file H, f, A, b, Aeq, beq, lb, ub")
    return style, p, d, skipped


def _empty(v) -> bool:
    """A MATLAB ``[]`` (any zero-size numeric field): quadprog's "argument not given"."""
    return (sp.issparse(v) and 0 in v.shape) or (isinstance(v, np.ndarray) and v.size == 0)


def load_mat(path, name: str | None = None, isolate: bool = True) -> QP:
    """Read a ``.mat`` problem file into a :class:`QP` named ``name`` (default: file stem). Two field sets are
    read (see the module docstring): Maros–Meszaros / OSQP ``P, q, A, l, u [, r, n, m]`` and MATLAB quadprog
    ``H, f, A, b, Aeq, beq, lb, ub [, x0]`` (``[]`` = not given), at the top level or in the file's one struct;
    any other numeric field is refused. ``isolate`` (default) runs scipy's MAT reader in a worker process
    (:mod:`circuitqp.io.mat_worker`): a corrupt file that crashes the reader gives ProblemFileError here."""
    p = check_file(path)
    if isolate:
        from circuitqp.io.mat_worker import loadmat_isolated
        d = loadmat_isolated(p)         # scipy's reader can SIGSEGV on a corrupt file: never in this process
    else:
        from circuitqp.io.mat_worker import _pack, _unpack
        try:
            raw = sio.loadmat(p)
        except NotImplementedError:
            raise ProblemFileError(f"{p}: MATLAB v7.3 (HDF5) files are not supported; save with -v7") from None
        except Exception as exc:    # noqa: BLE001 - scipy's reader on a corrupt file (zlib, struct, memory, ...)
            raise ProblemFileError(f"{p}: not a readable MAT file ({type(exc).__name__}: {exc})") from None
        d = {k: _unpack(_pack(v)) for k, v in raw.items() if not k.startswith("__")}
    style, where, d, skipped = _fields(d, p)
    if style == "quadprog":
        return _load_quadprog(p, where, d, skipped, name)
    return _load_mm(p, where, d, skipped, name)


def _load_quadprog(p, where, d, skipped, name) -> QP:
    """quadprog fields -> QP: min 1/2 x'Hx + f'x s.t. A x <= b, Aeq x = beq, lb <= x <= ub (H = [] with f: LP)."""
    d = {k: v for k, v in d.items() if not _empty(v)}
    if "H" not in d and "f" not in d:
        raise ProblemFileError(f"{where}: quadprog fields need H (or f for an LP with H = [])")
    if "H" in d:
        H = _sparse(d, "H", where)
        n = H.shape[0]
        if H.shape != (n, n):
            raise ShapeError(f"{where}: H must be square, has shape {H.shape}")
    else:
        n = _vec(d, "f", None, where).size
        H = sp.csr_matrix((n, n))
    f = _vec(d, "f", n, where) if "f" in d else np.zeros(n)
    fields = {"H": H, "f": f}
    for M, b, qk, qb in (("A", "b", "A_ineq", "b_ineq"), ("Aeq", "beq", "A_eq", "b_eq")):
        if (M in d) != (b in d):
            have, miss = (M, b) if M in d else (b, M)
            raise ShapeError(f"{where}: {have} is given but {miss} is not (quadprog needs both or neither)")
        if M in d:
            A = _sparse(d, M, where)
            if A.shape[1] != n:
                raise ShapeError(f"{where}: {M} has {A.shape[1]} columns, H has {n}")
            fields[qk] = A
            fields[qb] = _vec(d, b, A.shape[0], where)
    for k in ("lb", "ub"):
        if k in d:
            fields[k] = _vec(d, k, n, where)
    meta = {"source": p, "format": "quadprog-mat", "skipped_fields": skipped,
            "ignored": ["x0"] if "x0" in d else []}
    return build_qp(where, **fields, name=name or stem(p), meta=meta)


def _load_mm(p, where, d, skipped, name) -> QP:
    """Maros–Meszaros / OSQP fields -> QP (module docstring: bound rows, dropped rows, two-sided rows)."""
    P = _sparse(d, "P", where)
    n = P.shape[0]
    if P.shape != (n, n):
        raise ShapeError(f"{where}: P must be square, has shape {P.shape}")
    if "A" in d:
        A = _sparse(d, "A", where)
    elif "l" in d or "u" in d:
        raise ProblemFileError(f"{where}: missing field(s) A; l and u bound the rows of A")
    else:
        A = sp.csr_matrix((0, n))
    m = A.shape[0]
    if A.shape[1] != n:
        raise ShapeError(f"{where}: A has {A.shape[1]} columns, P has {n}")
    if m and "l" not in d and "u" not in d:
        raise ProblemFileError(f"{where}: missing field(s) l, u; A has {m} rows (give l <= A x <= u)")
    for key, want in (("n", n), ("m", m)):
        if key in d:
            got = _numeric(d[key], key, where).reshape(-1)
            if got.size != 1 or not np.isfinite(got[0]) or got[0] != want:
                raise ShapeError(f"{where}: field {key} = {got.tolist()} disagrees with the matrices ({want})")
    q = _vec(d, "q", n, where) if "q" in d else np.zeros(n)
    l = _inf(_vec(d, "l", m, where)) if "l" in d else np.full(m, -np.inf)
    u = _inf(_vec(d, "u", m, where)) if "u" in d else np.full(m, np.inf)
    r = float(_vec(d, "r", 1, where)[0]) if "r" in d else 0.0
    return two_sided_qp(where, P, q, A, l, u, r, name=name or stem(p),
                        meta={"source": p, "format": "maros-meszaros-mat", "skipped_fields": skipped})


def two_sided_qp(where: str, P, q, A, l, u, r: float = 0.0, name: str = "qp", meta: dict | None = None) -> QP:
    """``min 1/2 x'Px + q'x + r  s.t.  l <= A x <= u`` (P (n, n), A (m, n) CSR; q (n,), l/u (m,) with +-inf) as a
    :class:`QP`, row by row as the module docstring says (single-1.0 rows -> bounds, empty rows dropped, l == u ->
    A_eq, else one A_ineq row per finite side). ``meta`` gets the row origins; errors name ``where``."""
    p = where
    n, m = P.shape[0], A.shape[0]
    if (abs(P - P.T) > 1e-10 * max(float(abs(P).max()) if P.nnz else 0.0, 1.0)).nnz and (
            sp.triu(P, 1).nnz == 0 or sp.tril(P, -1).nnz == 0):
        raise NotSymmetricError(f"{p}: P holds one triangle only (OSQP's solver input keeps the upper triangle): "
                                f"write the full symmetric P (P + P' - diag(P) if the triangle is of a symmetric "
                                f"matrix); a triangle is not read as either, the two readings differ")
    bad = np.flatnonzero((l > u) | np.isposinf(l) | np.isneginf(u))
    if bad.size:
        i = int(bad[0])
        raise BoundsError(f"{p}: row {i} of A: l = {l[i]:.6g}, u = {u[i]:.6g} can never hold")
    nnz = np.diff(A.indptr)
    empty = nnz == 0
    bad = np.flatnonzero(empty & ((l > 0) | (u < 0)))
    if bad.size:
        i = int(bad[0])
        raise BoundsError(f"{p}: row {i} of A is empty but requires {l[i]:.6g} <= 0 <= {u[i]:.6g}")
    first = A.indptr[:-1]
    single = np.zeros(m, dtype=bool)
    one = nnz == 1
    single[one] = A.data[first[one]] == 1.0
    free = np.isneginf(l) & np.isposinf(u)
    general = ~single & ~empty & ~free
    eq = general & (l == u)
    up = general & ~eq & np.isfinite(u)
    lo = general & ~eq & np.isfinite(l)

    lb = np.full(n, -np.inf)
    ub = np.full(n, np.inf)
    srows = np.flatnonzero(single)
    scols = A.indices[first[srows]]
    np.maximum.at(lb, scols, l[srows])
    np.minimum.at(ub, scols, u[srows])

    rows = np.concatenate([np.flatnonzero(up), np.flatnonzero(lo)])
    sign = np.concatenate([np.ones(up.sum()), -np.ones(lo.sum())])
    order = np.lexsort((-sign, rows))  # row order, upper (+1) before lower (-1)
    rows, sign = rows[order], sign[order]
    S = sp.csr_matrix((sign, (np.arange(rows.size), rows)), shape=(rows.size, m))
    A_ineq = (S @ A).tocsr()
    b_ineq = sign * np.where(sign > 0, u[rows], l[rows])
    eq_rows = np.flatnonzero(eq)
    A_eq = A[eq_rows]
    for M in (A_ineq, A_eq):
        M.sort_indices()
    meta = {**(meta or {}), "ineq_rows": rows, "ineq_sign": sign.astype(int), "eq_rows": eq_rows,
            "bound_rows": srows, "dropped_rows": np.flatnonzero(empty | (free & ~single))}
    return build_qp(p, H=P, f=q, A_ineq=A_ineq, b_ineq=b_ineq, A_eq=A_eq, b_eq=u[eq_rows], lb=lb, ub=ub,
                    c0=r, name=name, meta=meta)
