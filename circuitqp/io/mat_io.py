"""Maros–Meszaros problems in the qpbenchmark MAT form.

Fields ``P`` (n, n) sparse, ``q`` (n,), ``r`` (scalar), ``A`` (m, n) sparse, ``l``/``u`` (m,), optional ``n``/``m``:

    minimize 0.5 x'Px + q'x + r   subject to   l <= A x <= u.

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
in a worker process (:mod:`circuitqp.io.mat_worker`): it crashes (SIGSEGV) on some corrupt files. Complex, text,
cell and struct fields are refused (numpy would silently drop an imaginary part).
"""
from __future__ import annotations

import numpy as np
import scipy.io as sio
import scipy.sparse as sp

from circuitqp.errors import BoundsError, NonFiniteError, ProblemFileError, ShapeError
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


def load_mat(path, name: str | None = None, isolate: bool = True) -> QP:
    """Read a Maros–Meszaros ``.mat`` file (see module docstring) into a :class:`QP` named ``name``
    (default: file stem). ``isolate`` (default) runs scipy's MAT reader in a worker process
    (:mod:`circuitqp.io.mat_worker`): a corrupt file that crashes the reader gives ProblemFileError here."""
    p = check_file(path)
    if isolate:
        from circuitqp.io.mat_worker import loadmat_isolated
        d = loadmat_isolated(p)         # scipy's reader can SIGSEGV on a corrupt file: never in this process
    else:
        try:
            d = sio.loadmat(p)
        except NotImplementedError:
            raise ProblemFileError(f"{p}: MATLAB v7.3 (HDF5) files are not supported; save with -v7") from None
        except Exception as exc:    # noqa: BLE001 - scipy's reader on a corrupt file (zlib, struct, memory, ...)
            raise ProblemFileError(f"{p}: not a readable MAT file ({type(exc).__name__}: {exc})") from None
    missing = [k for k in REQUIRED if k not in d]
    if missing:
        raise ProblemFileError(f"{p}: missing field(s) {', '.join(missing)}; a Maros–Meszaros file holds "
                               f"P, q, A, l, u (and r, n, m)")
    P = _sparse(d, "P", p)
    A = _sparse(d, "A", p)
    n, m = P.shape[0], A.shape[0]
    if P.shape != (n, n):
        raise ShapeError(f"{p}: P must be square, has shape {P.shape}")
    if A.shape[1] != n:
        raise ShapeError(f"{p}: A has {A.shape[1]} columns, P has {n}")
    for key, want in (("n", n), ("m", m)):
        if key in d:
            got = _numeric(d[key], key, p).reshape(-1)
            if got.size != 1 or not np.isfinite(got[0]) or got[0] != want:
                raise ShapeError(f"{p}: field {key} = {got.tolist()} disagrees with the matrices ({want})")
    q = _vec(d, "q", n, p)
    l = _inf(_vec(d, "l", m, p))
    u = _inf(_vec(d, "u", m, p))
    r = float(_vec(d, "r", 1, p)[0]) if "r" in d else 0.0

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
    meta = {"source": p, "format": "maros-meszaros-mat", "ineq_rows": rows, "ineq_sign": sign.astype(int),
            "eq_rows": eq_rows, "bound_rows": srows, "dropped_rows": np.flatnonzero(empty | (free & ~single))}
    return build_qp(p, H=P, f=q, A_ineq=A_ineq, b_ineq=b_ineq, A_eq=A_eq, b_eq=u[eq_rows], lb=lb, ub=ub,
                    c0=r, name=name or stem(p), meta=meta)
