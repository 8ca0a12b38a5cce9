"""The convex QP model.

    minimize    1/2 x' H x + f' x + c0
    subject to  A_ineq x <= b_ineq,   A_eq x = b_eq,   lb <= x <= ub

Matrices are stored as ``scipy.sparse.csr_matrix`` (float64) whatever the caller passed; vectors as 1-D float64
arrays. ``b_ineq`` may hold ``+inf`` (a vacuous row), ``lb``/``ub`` may hold ``-inf``/``+inf``. Construction checks
shapes, finiteness and symmetry (cheap); :meth:`QP.check_convex` and :meth:`QP.check_feasible` do the costlier checks.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from circuitqp.names import safe_text
from circuitqp.errors import (BoundsError, InfeasibleError, NonFiniteError, NotPositiveDefiniteError, UnboundedError,
                              NotSymmetricError, ShapeError)

SYM_TOL = 1e-10


def _as_csr(M, name: str, shape=None) -> sp.csr_matrix:
    if M is None:
        if shape is None:
            raise ShapeError(f"{name}: missing")
        return sp.csr_matrix(shape, dtype=float)
    if sp.issparse(M):
        if M.dtype.kind not in "biuf":
            raise ShapeError(f"{name}: not a real numeric matrix (dtype {M.dtype}); complex values are not a QP")
        out = sp.csr_matrix(M, dtype=float)
    else:
        try:
            arr = _float_array(M, name)
        except ShapeError:
            raise
        except (TypeError, ValueError, OverflowError) as exc:
            raise ShapeError(f"{name}: not a numeric matrix ({exc})") from None
        if arr.ndim == 1 and arr.size == 0:
            arr = arr.reshape(0, shape[1] if shape else 0)
        if arr.ndim != 2:
            raise ShapeError(f"{name}: expected a 2-D matrix, got {arr.ndim}-D with shape {arr.shape}")
        out = sp.csr_matrix(arr)
    out.sum_duplicates()
    out.sort_indices()
    if not np.all(np.isfinite(out.data)):
        bad = np.flatnonzero(~np.isfinite(out.data))[0]
        row = np.searchsorted(out.indptr, bad, side="right") - 1
        raise NonFiniteError(f"{name}[{row},{out.indices[bad]}] = {out.data[bad]!r}: matrices must be finite")
    out.eliminate_zeros()
    return out


def _check_real(v, name: str) -> None:
    """ShapeError for complex input (numpy would silently drop the imaginary part)."""
    if sp.issparse(v):
        v = v.data
    if isinstance(v, (complex, np.complexfloating)) or (isinstance(v, np.ndarray) and np.iscomplexobj(v)):
        raise ShapeError(f"{name}: complex values; a QP needs real numbers")


def _float_array(v, name: str) -> np.ndarray:
    """``np.asarray(v, float)``; complex entries (even numpy scalars inside lists) raise ShapeError."""
    import warnings
    _check_real(v, name)
    with warnings.catch_warnings():
        warnings.simplefilter("error", np.exceptions.ComplexWarning)
        try:
            return np.asarray(v, dtype=float)
        except np.exceptions.ComplexWarning:
            raise ShapeError(f"{name}: complex values; a QP needs real numbers") from None


def _as_vec(v, name: str, n: int, default: float, allow_pos_inf=False, allow_neg_inf=False) -> np.ndarray:
    if v is None:
        return np.full(n, default, dtype=float)
    try:
        arr = _float_array(v, name).reshape(-1)
    except ShapeError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        raise ShapeError(f"{name}: not a numeric vector ({exc})") from None
    if arr.size != n:
        raise ShapeError(f"{name}: expected length {n}, got {arr.size}")
    nan = np.flatnonzero(np.isnan(arr))
    if nan.size:
        raise NonFiniteError(f"{name}[{nan[0]}] is NaN")
    bad = (np.isposinf(arr) & (not allow_pos_inf)) | (np.isneginf(arr) & (not allow_neg_inf))
    if np.any(bad):
        i = np.flatnonzero(bad)[0]
        raise NonFiniteError(f"{name}[{i}] = {arr[i]}: must be finite here")
    return arr


@dataclass
class QP:
    """Convex QP; see the module docstring. Shapes: H (n, n), f (n,), A_ineq (p, n), b_ineq (p,),
    A_eq (q, n), b_eq (q,), lb/ub (n,). ``c0`` is a constant objective offset; ``name`` is for reports only and
    is stored as :func:`circuitqp.names.safe_text` of what was given (one line, safe characters: it reaches netlist
    titles, plots and reports)."""

    H: object
    f: object = None
    A_ineq: object = None
    b_ineq: object = None
    A_eq: object = None
    b_eq: object = None
    lb: object = None
    ub: object = None
    c0: float = 0.0
    name: str = "qp"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.name = safe_text(self.name, limit=120)
        self_raw = {"A_ineq": self.A_ineq, "A_eq": self.A_eq}
        H = _as_csr(self.H, "H")
        if H.shape[0] != H.shape[1]:
            raise ShapeError(f"H: must be square, got shape {H.shape}")
        n = H.shape[0]
        if n == 0:
            raise ShapeError("H: the problem has no variables")
        asym = abs(H - H.T)
        scale = max(abs(H).max() if H.nnz else 0.0, 1.0)
        if asym.nnz and asym.max() > SYM_TOL * scale:
            d = asym.tocoo()
            k = int(np.argmax(d.data))
            raise NotSymmetricError(f"H: not symmetric, H[{d.row[k]},{d.col[k]}] - H[{d.col[k]},{d.row[k]}] = "
                                    f"{(H[d.row[k], d.col[k]] - H[d.col[k], d.row[k]]):.3g}")
        self.H = ((H + H.T) * 0.5).tocsr()
        self.f = _as_vec(self.f, "f", n, 0.0)
        self.A_ineq = _as_csr(self.A_ineq, "A_ineq", (0, n))
        self.A_eq = _as_csr(self.A_eq, "A_eq", (0, n))
        for nm, M in (("A_ineq", self.A_ineq), ("A_eq", self.A_eq)):
            if M.shape[1] != n:
                raise ShapeError(f"{nm}: has {M.shape[1]} columns, H has {n} variables")
        # a matrix needs its right-hand side and a right-hand side its matrix (checked before any default is filled)
        for A_nm, b_nm, M, b in (("A_ineq", "b_ineq", self.A_ineq, self.b_ineq), ("A_eq", "b_eq", self.A_eq, self.b_eq)):
            if M.shape[0] and b is None:
                raise ShapeError(f"{b_nm}: missing, {A_nm} has {M.shape[0]} rows (give {b_nm} with {M.shape[0]} "
                                 f"entries)")
            if b is not None and not M.shape[0]:
                try:
                    size = b.shape[0] * b.shape[1] if sp.issparse(b) else np.asarray(b, dtype=object).size
                except (TypeError, ValueError, OverflowError) as exc:
                    raise ShapeError(f"{b_nm}: not a numeric vector ({exc})") from None
                if size:
                    raise ShapeError(f"{b_nm}: has {size} entries but {A_nm} is "
                                     f"{'missing' if self_raw[A_nm] is None else 'empty'} (0 rows)")
        self.b_ineq = _as_vec(self.b_ineq, "b_ineq", self.A_ineq.shape[0], np.inf, allow_pos_inf=True)
        if self.b_ineq.size and np.any(np.isneginf(self.b_ineq)):
            i = int(np.flatnonzero(np.isneginf(self.b_ineq))[0])
            raise InfeasibleError(f"b_ineq[{i}] = -inf: row {i} of A_ineq x <= b_ineq can never hold")
        self.b_eq = _as_vec(self.b_eq, "b_eq", self.A_eq.shape[0], 0.0)
        self.lb = _as_vec(self.lb, "lb", n, -np.inf, allow_neg_inf=True)
        self.ub = _as_vec(self.ub, "ub", n, np.inf, allow_pos_inf=True)
        if np.isposinf(self.lb).any() or np.isneginf(self.ub).any():
            j = int(np.flatnonzero(np.isposinf(self.lb) | np.isneginf(self.ub))[0])
            raise BoundsError(f"variable {j}: lb = {self.lb[j]}, ub = {self.ub[j]} leave no value")
        bad = np.flatnonzero(self.lb > self.ub)
        if bad.size:
            j = int(bad[0])
            raise BoundsError(f"variable {j}: lb = {self.lb[j]:.6g} > ub = {self.ub[j]:.6g}")
        try:
            self.c0 = float(self.c0)
        except (TypeError, ValueError, OverflowError):
            raise ShapeError(f"c0 = {self.c0!r}: must be a number") from None
        if not np.isfinite(self.c0):
            raise NonFiniteError(f"c0 = {self.c0}: must be finite")
        self._check_zero_rows()

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        """Number of variables."""
        return self.H.shape[0]

    @property
    def p(self) -> int:
        """Number of inequality rows."""
        return self.A_ineq.shape[0]

    @property
    def q(self) -> int:
        """Number of equality rows."""
        return self.A_eq.shape[0]

    def objective(self, x) -> float:
        """Objective value 1/2 x'Hx + f'x + c0 at ``x`` (n,)."""
        x = np.asarray(x, dtype=float)
        return float(0.5 * x @ (self.H @ x) + self.f @ x + self.c0)

    def max_violation(self, x) -> float:
        """Largest constraint violation (absolute) at ``x``."""
        x = np.asarray(x, dtype=float)
        v = 0.0
        if self.p:
            v = max(v, float(np.max(self.A_ineq @ x - self.b_ineq, initial=0.0)))
        if self.q:
            v = max(v, float(np.max(np.abs(self.A_eq @ x - self.b_eq))))
        v = max(v, float(np.max(self.lb - x, initial=0.0)), float(np.max(x - self.ub, initial=0.0)))
        return v

    # ------------------------------------------------------------------ checks
    def _check_zero_rows(self):
        for nm, M, b, eq in (("A_ineq", self.A_ineq, self.b_ineq, False), ("A_eq", self.A_eq, self.b_eq, True)):
            if not M.shape[0]:
                continue
            empty = np.flatnonzero(np.diff(M.indptr) == 0)
            for i in empty:
                if (eq and b[i] != 0.0) or (not eq and b[i] < 0.0):
                    rel = "=" if eq else "<="
                    raise BoundsError(f"{nm} row {i} is all zero but requires 0 {rel} {b[i]:.6g}")
            if not eq and empty.size:
                # 0 <= b (b >= 0) always holds: stored as the vacuous row 0 <= +inf, the same problem (a zero row
                # with a finite side would be a star without conductances in the array)
                self.b_ineq = b = b.copy()     # never write into the caller's array
                b[empty] = np.inf

    def min_eigenvalue(self) -> float:
        """Smallest eigenvalue of H (dense for n <= 2000, Lanczos otherwise)."""
        if self.n <= 2000:
            return float(np.linalg.eigvalsh(self.H.toarray())[0])
        import scipy.sparse.linalg as spla
        return float(spla.eigsh(self.H, k=1, which="SA", return_eigenvectors=False)[0])

    def check_convex(self, regularize: float = 0.0, tol: float = 1e-12) -> "QP":
        """Return this QP (or H + regularize*I) after checking H is positive definite.

        Raises NotPositiveDefiniteError naming the smallest eigenvalue."""
        if regularize < 0 or not np.isfinite(regularize):
            raise NotPositiveDefiniteError(f"--regularize {regularize}: must be a finite number >= 0")
        qp = self if regularize == 0 else self.replace(H=self.H + regularize * sp.identity(self.n, format="csr"))
        scale = max(float(abs(qp.H).max()), 1e-300)
        diagonal = qp.H.nnz == np.count_nonzero(qp.H.diagonal())
        # diagonal H: its smallest entry is the eigenvalue (any n); large n: sparse proof, eigenvalue on failure
        lam = _sparse_pd_certificate(qp.H, tol * scale) if (qp.n > 2000 or diagonal) else None
        if lam is None:
            lam = qp.min_eigenvalue()
        if lam <= tol * scale:
            hint = "" if regularize else (" (pass --regularize EPS to add EPS*I explicitly)" if lam >= -_psd_floor(qp.H)
                                          else " (H has a negative eigenvalue: the QP is not convex)")
            raise NotPositiveDefiniteError(
                f"H is not positive definite: smallest eigenvalue {lam:.6g}{hint}", min_eigenvalue=lam)
        return qp

    def check_semidefinite(self, tol: float = 1e-9) -> None:
        """Raise NotPositiveDefiniteError when H is not positive semidefinite, i.e. the QP is not convex (smallest
        eigenvalue below ``-tol * |H|_inf``, the rounding floor of the eigenvalue; a singular PSD H passes)."""
        try:
            self.check_convex()
            return
        except NotPositiveDefiniteError as exc:
            lam = exc.min_eigenvalue
        if lam is not None and lam < -_psd_floor(self.H, tol):
            raise NotPositiveDefiniteError(
                f"H is not convex: smallest eigenvalue {lam:.6g} < 0 (H must be positive semidefinite; circuitqp "
                f"solves convex QPs only)", min_eigenvalue=lam)

    def check_bounded(self, tol: float = 1e-7) -> None:
        """Raise UnboundedError (an InfeasibleError: dual infeasible) when the objective of this convex QP is unbounded below on a
        feasible set: a recession direction d (A_ineq d <= 0 on finite rows, A_eq d = 0, d >= 0 / <= 0 at finite
        lb / ub) with H d = 0 and f'd < 0 (LP with HiGHS, |d|_inf <= 1; the constraints are assumed feasible)."""
        from scipy.optimize import linprog
        fscale = float(np.max(np.abs(self.f), initial=0.0))
        if fscale == 0.0:
            return
        rows = np.isfinite(self.b_ineq)
        A_ub = self.A_ineq[rows] if self.p and rows.any() else None
        A_eq = sp.vstack([self.H, self.A_eq]).tocsr()
        bounds = [(0.0 if np.isfinite(lo) else -1.0, 0.0 if np.isfinite(hi) else 1.0)
                  for lo, hi in zip(self.lb, self.ub)]
        res = linprog(self.f, A_ub=A_ub, b_ub=None if A_ub is None else np.zeros(A_ub.shape[0]), A_eq=A_eq,
                      b_eq=np.zeros(A_eq.shape[0]), bounds=bounds, method="highs")
        if res.status == 0 and res.fun < -tol * fscale:
            d = res.x
            j = int(np.argmax(np.abs(d)))
            raise UnboundedError(f"{self.name}: the QP is unbounded below (dual infeasible): along d with H d = 0 "
                                  f"and f'd = {res.fun:.3g} < 0 every feasible point can be improved without end "
                                  f"(largest entry d[{j}] = {d[j]:.3g})")

    def check_feasible(self, tol: float = 1e-9) -> None:
        """Raise InfeasibleError when no x satisfies the constraints (LP phase-1 with HiGHS' simplex)."""
        from scipy.optimize import linprog
        rows = np.isfinite(self.b_ineq)
        A_ub = self.A_ineq[rows] if self.p else None
        b_ub = self.b_ineq[rows] if self.p else None
        if A_ub is not None and A_ub.shape[0] == 0:
            A_ub = b_ub = None
        res = linprog(np.zeros(self.n), A_ub=A_ub, b_ub=b_ub,
                      A_eq=self.A_eq if self.q else None, b_eq=self.b_eq if self.q else None,
                      bounds=list(zip(np.where(np.isfinite(self.lb), self.lb, None),
                                      np.where(np.isfinite(self.ub), self.ub, None))),
                      method="highs")
        if res.status == 2:
            raise InfeasibleError(f"{self.name}: the constraints are infeasible ({res.message.strip()})")
        if res.status not in (0, 3):
            raise InfeasibleError(f"{self.name}: feasibility check failed: {res.message.strip()}")

    def replace(self, **kw) -> "QP":
        """Copy with some fields replaced (re-validated)."""
        d = dict(H=self.H, f=self.f, A_ineq=self.A_ineq, b_ineq=self.b_ineq, A_eq=self.A_eq, b_eq=self.b_eq,
                 lb=self.lb, ub=self.ub, c0=self.c0, name=self.name, meta=dict(self.meta))
        d.update(kw)
        return QP(**d)

    def to_dict(self) -> dict:
        """JSON-ready dict with the loader's keys (dense lists; infinities as strings "inf"/"-inf")."""
        def vec(v):
            return [x if np.isfinite(x) else ("inf" if x > 0 else "-inf") for x in np.asarray(v).tolist()]
        d = {"H": self.H.toarray().tolist(), "f": vec(self.f)}
        if self.p:
            d["A_ineq"] = self.A_ineq.toarray().tolist()
            d["b_ineq"] = vec(self.b_ineq)
        if self.q:
            d["A_eq"] = self.A_eq.toarray().tolist()
            d["b_eq"] = vec(self.b_eq)
        if np.isfinite(self.lb).any():
            d["lb"] = vec(self.lb)
        if np.isfinite(self.ub).any():
            d["ub"] = vec(self.ub)
        return d


def _psd_floor(H: sp.csr_matrix, tol: float = 1e-9) -> float:
    """``tol * |H|_inf`` (largest absolute row sum, a bound on the spectral radius): a smallest eigenvalue above
    minus this is a positive semidefinite H's rounding, below it H is not convex."""
    return tol * float(np.max(np.asarray(abs(H).sum(axis=1)).reshape(-1), initial=0.0))


def _sparse_pd_certificate(H: sp.csr_matrix, thresh: float):
    """Cheap positive-definiteness proof for a large sparse symmetric H (O(nnz) or one sparse LDL'):
    diagonal H -> its smallest entry (the exact smallest eigenvalue); strictly diagonally dominant with a
    positive diagonal -> the Gershgorin lower bound; otherwise a symmetric-pivoting sparse LU (LDL') whose
    pivots are all > thresh proves H positive definite (Sylvester); then a number above ``thresh`` is returned
    (a lower bound when the Gershgorin bound is positive, else just the proof; no eigenvalue is computed).
    Returns None when nothing is proved (the caller then computes the smallest eigenvalue, e.g. for the message)."""
    import scipy.sparse.linalg as spla
    d = H.diagonal()
    off = np.asarray(abs(H).sum(axis=1)).reshape(-1) - np.abs(d)
    if not np.any(off):
        return float(d.min())
    gersh = float(np.min(d - off))
    if gersh > thresh:
        return gersh
    if np.any(d <= thresh):
        return None
    try:
        lu = spla.splu(sp.csc_matrix(H), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError:
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None                     # a row interchange happened: not an LDL' of H
    piv = lu.U.diagonal()
    if piv.size and np.all(piv > thresh):
        return float(max(gersh, thresh * (1 + 1e-12)))   # PD proved; the value only has to pass the test
    return None
