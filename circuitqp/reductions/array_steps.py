"""Array-level reductions: sign split with the ground variable (eqs. 12–14), per-row scaling into a resistor
range, Hessian shaping (paper eq. 15, or exact cancellation). They know QPs and star weights, never devices."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from circuitqp.array import EQ, INEQ, ArrayProblem, Branches
from circuitqp.errors import InputError, RangeError
from circuitqp.qp import QP
from circuitqp.reductions.base import AffineMap, Reduction


PRUNE = 1e-9


class SignSplit(Reduction):
    """nu = [z; -z] (eq. 12): A -> [A+, A-] (eq. 13), plus the rows [I I] nu = 0; ground is gamma (eq. 14).

    Input: a QP with f = 0 and no bounds (after the QP-level steps). Output: ArrayProblem with weights in
    problem units. Inverse map: z = (nu_+ - nu_-)/2 (averaging both copies halves the effect of [I I] errors)."""

    name = "sign split"

    def apply(self, qp: QP):
        if np.any(qp.f) or np.isfinite(qp.lb).any() or np.isfinite(qp.ub).any():
            raise InputError("SignSplit needs f = 0 and no bounds (apply OneSidedRows and ShiftLinearTerm first)")
        n = qp.n
        A = sp.vstack([qp.A_ineq, qp.A_eq]).tocsr()
        Ap, Am = A.maximum(0), (-A).maximum(0)
        eye = sp.identity(n, format="csr")
        W = sp.vstack([sp.hstack([Ap, Am]), sp.hstack([eye, eye])]).tocsr()
        # coefficients below PRUNE (1e-9) of their row's largest change the row by < 1e-9 relative (e.g. 1e-17 residue);
        # a resistor for them would need a dynamic range no part has
        rowmax = np.maximum.reduceat(W.data, W.indptr[:-1]) if W.nnz else np.zeros(0)
        rows = np.repeat(np.arange(W.shape[0]), np.diff(W.indptr))
        W.data[W.data < PRUNE * rowmax[rows]] = 0.0
        W.eliminate_zeros()
        b = np.concatenate([qp.b_ineq, qp.b_eq, np.zeros(n)])
        kind = np.concatenate([np.full(qp.p, INEQ), np.full(qp.q + n, EQ)])
        origin = list(qp.meta.get("row_origin", [("A_ineq", i) for i in range(qp.p)])) + \
            list(qp.meta.get("eq_origin", [("A_eq", i) for i in range(qp.q)])) + [("split", j) for j in range(n)]
        arr = ArrayProblem(n=n, W=W, b=b, kind=kind, Ht=sp.csr_matrix(qp.H), row_origin=origin)
        P = sp.hstack([0.5 * eye, -0.5 * eye]).tocsr()
        return arr, AffineMap(P, np.zeros(n))


class RowScaling(Reduction):
    """Per-row factors alpha_i so every star conductance alpha_i*W_ik and the negative resistor alpha_i*sum_k W_ik
    lie in [g_min, g_max] = [1/R_max, 1/R_min] (geometric centre). Weights become siemens. Raises RangeError naming
    the row whose dynamic range does not fit."""

    name = "row scaling"

    def __init__(self, r_min: float = 100.0, r_max: float = 10e6):
        if not (0 < r_min < r_max):
            raise InputError(f"resistor range [{r_min}, {r_max}] ohm: need 0 < R_min < R_max")
        self.r_min, self.r_max = r_min, r_max

    def apply(self, arr: ArrayProblem):
        W = sp.csr_matrix(arr.W)
        gmin, gmax = 1.0 / self.r_max, 1.0 / self.r_min
        S = arr.row_sums()
        wmin = _row_min(W)
        need = S / wmin
        bad = np.flatnonzero(need > gmax / gmin * (1 + 1e-12))
        if bad.size:
            i = int(bad[np.argmax(need[bad])])
            raise RangeError(f"row {i} ({_label(arr, i)}): coefficients span a dynamic range of {need[i]:.3g} "
                             f"(sum/min), the resistor range [{self.r_min:g}, {self.r_max:g}] ohm allows "
                             f"{gmax / gmin:.3g}")
        alpha = np.sqrt(gmin * gmax / (wmin * S))
        D = sp.diags(alpha)
        out = ArrayProblem(n=arr.n, W=sp.csr_matrix(D @ W), b=alpha * arr.b, kind=arr.kind, Ht=arr.Ht,
                           row_origin=arr.row_origin, in_siemens=True,
                           info={**arr.info, "row_scale": alpha, "g_range": (gmin, gmax)})
        return out, AffineMap.identity(2 * arr.n)   # nu (2n node values) unchanged


class RowFactors(Reduction):
    """Rows named by their ``row_origin`` times given factors ({tuple(row_origin): factor}, unlisted rows 1), after
    RowScaling and before the Hessian shaping: a row's constraint and input voltage are unchanged, its
    conductances (so its NIC's DC headroom and its current) grow, clipped to the resistor range
    (:func:`rescale_rows`). Inverse: identity. Used for the board array (``circuitqp.analysis.report``)."""

    name = "row factors"

    def __init__(self, factors: dict):
        self.factors = {tuple(k): float(v) for k, v in dict(factors).items()}
        bad = [k for k, v in self.factors.items() if not (np.isfinite(v) and v > 0)]
        if bad:
            raise InputError(f"row factors: need finite factors > 0, got {self.factors[bad[0]]!r} for row {bad[0]}")

    def apply(self, arr: ArrayProblem):
        f = np.array([self.factors.get(tuple(o), 1.0) for o in arr.row_origin], float)
        return rescale_rows(arr, f), AffineMap.identity(2 * arr.n)


def rescale_rows(arr: ArrayProblem, factor: np.ndarray) -> ArrayProblem:
    """Multiply row i's conductances (and b_i) by factor_i, clipped so the row stays inside the resistor range.
    The constraint and V_in are unchanged; only the row's share of the natural Hessian and its current change."""
    gmin, gmax = arr.info["g_range"]
    W = sp.csr_matrix(arr.W)
    S = arr.row_sums()
    wmin = _row_min(W)
    lo, hi = gmin / wmin, gmax / S
    f = np.clip(factor, lo * (1 + 1e-9), hi * (1 - 1e-9))
    info = dict(arr.info)
    info["row_scale"] = info.get("row_scale", np.ones(arr.rows)) * f
    return ArrayProblem(n=arr.n, W=sp.csr_matrix(sp.diags(f) @ W), b=f * arr.b, kind=arr.kind, Ht=arr.Ht,
                        row_origin=arr.row_origin, in_siemens=True, info=info)


def _row_min(W: sp.csr_matrix) -> np.ndarray:
    """Smallest stored entry of each row of W (r,); NaN for an empty row."""
    out = np.full(W.shape[0], np.nan)
    nz = np.diff(W.indptr) > 0
    if W.nnz:
        out[nz] = np.minimum.reduceat(W.data, W.indptr[:-1][nz])
    return out


def _label(arr: ArrayProblem, i: int) -> str:
    if i < len(arr.row_origin):
        kind, idx = arr.row_origin[i]
        return {"A_ineq": f"A_ineq row {idx}", "A_eq": f"A_eq row {idx}", "ub": f"upper bound of x{idx}",
                "lb": f"lower bound of x{idx}", "fixed": f"fixed x{idx}", "split": f"sign split of z{idx}"}.get(
            kind, f"{kind} {idx}")
    return f"row {i}"


class HessianShaping(Reduction):
    """Make the realized Hessian kappa*Ht.

    ``method="exact"``: natural Hessian M (eq. 11) of the stars, then two-terminal resistors cancel every
    off-diagonal entry (resistor z_p–z_q adds -g, z_p–zn_q adds +g, placed symmetrically on the mirrored nodes),
    and ground resistors set the diagonal so H_real = kappa*Ht exactly, with the smallest kappa (times
    1+margin) that keeps every ground conductance >= 2*g_min. ``kappa`` may be given (must be >= that minimum).

    ``method="paper"``: eq. (15): ground resistors d_k/2 on both copies of every variable, d_k = d * Ht_kk *
    max_p M_pp / max_p Ht_pp; no cancellation, so the realization error is O(1/d). Default d: the largest the
    resistor range allows (at most 1e3)."""

    name = "hessian shaping"

    def __init__(self, method: str = "exact", kappa: float | None = None, d: float | None = None,
                 margin: float = 0.05):
        if method not in ("exact", "paper"):
            raise InputError(f"--hessian {method!r}: use 'exact' or 'paper'")
        if kappa is not None and not (np.isfinite(kappa) and kappa > 0):
            raise InputError(f"--kappa {kappa}: must be a positive number")
        if d is not None and not (np.isfinite(d) and d > 0):
            raise InputError(f"d = {d}: must be a positive number")
        self.method, self.kappa, self.d, self.margin = method, kappa, d, margin

    def apply(self, arr: ArrayProblem):
        gmin, gmax = arr.info.get("g_range", (0.0, np.inf))
        n = arr.n
        M = arr.realized_hessian(include_branches=False).tocsr()
        Ht = sp.csr_matrix(arr.Ht)
        br = Branches()
        if self.method == "paper":
            if Ht.nnz != np.count_nonzero(Ht.diagonal()) or np.any(Ht.diagonal() <= 0):
                raise InputError("paper shaping needs a diagonal positive Ht (use the change of variables)")
            h = Ht.diagonal()
            mmax = M.diagonal().max()
            d = self.d if self.d is not None else min(1e3, 0.999 * 2 * gmax / mmax)   # largest that fits
            dk = d * h * mmax / h.max()
            idx = np.arange(n)
            br.extend(np.concatenate([idx, idx + n]), np.full(2 * n, -1), np.concatenate([dk, dk]) / 2, "ground")
            out = _with(arr, br, 1.0)
            Hr = out.realized_hessian()
            kappa = float((Hr.multiply(Ht)).sum() / Ht.multiply(Ht).sum())   # least-squares fit
            out.kappa = kappa
            out.info["d"] = d
            _check_range(out, gmin, gmax)
            return out, AffineMap.identity(2 * n)   # nu (2n node values) unchanged
        # exact ---------------------------------------------------------------
        Mc = sp.triu(M, 1).tocoo()
        Hco = sp.triu(Ht, 1).tocsr().tocoo()
        # off-diagonal pairs: those of M (in M's order), then those only in Ht (vectorized, O(nnz log nnz))
        lin_m = Mc.row.astype(np.int64) * n + Mc.col
        lin_h = Hco.row.astype(np.int64) * n + Hco.col
        extra = ~np.isin(lin_h, lin_m)
        lin = np.concatenate([lin_m, lin_h[extra]])
        Mpq = np.concatenate([Mc.data.astype(float), np.zeros(int(extra.sum()))])
        order = np.argsort(lin_h, kind="stable")
        pos = np.searchsorted(lin_h[order], lin)
        pos_c = np.minimum(pos, max(lin_h.size - 1, 0))
        hit = (pos < lin_h.size) & (lin_h[order][pos_c] == lin) if lin_h.size else np.zeros(lin.size, bool)
        Hpq = np.where(hit, Hco.data[order][pos_c] if lin_h.size else 0.0, 0.0)
        P = (lin // n).astype(int)
        Q = (lin % n).astype(int)
        h = Ht.diagonal()
        m = M.diagonal()
        tiny = 1e-13 * max(float(np.abs(M.data).max(initial=0)), 1e-300)

        def plan(kappa):
            c = kappa * Hpq - Mpq                     # off-diagonal each added resistor pair must contribute
            c = np.where(np.abs(c) <= tiny, 0.0, c)
            # each side of the mirror carries |c|/2; below g_min use a balanced pair (g1 - g2 = |c|)
            small = (np.abs(c) > 0) & (np.abs(c) / 2 < gmin)
            g_main = np.where(small, np.abs(c) + 2 * gmin, np.abs(c))
            g_anti = np.where(small, 2 * gmin, 0.0)
            diag = m.copy()
            np.add.at(diag, P, g_main + g_anti)
            np.add.at(diag, Q, g_main + g_anti)
            ground = kappa * h - diag
            return c, g_main, g_anti, ground

        floor = 2 * gmin
        if self.kappa is None:
            # smallest kappa with ground >= floor; monotone for kappa beyond the dominance bound: bisect
            marg = h - np.asarray(abs(Ht).sum(axis=1)).reshape(-1) + np.abs(h)
            if np.any(marg <= 0):
                raise RangeError("target Hessian is not strictly diagonally dominant; apply the change of variables")
            hi = 1.0
            while np.any(plan(hi)[3] < floor):
                hi *= 2.0
                if hi > 1e300:
                    raise RangeError("no kappa makes every shaping conductance non-negative")
            lo = 0.0
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if np.any(plan(mid)[3] < floor):
                    lo = mid
                else:
                    hi = mid
                if hi - lo <= 1e-12 * hi:
                    break
            kappa = hi * (1 + self.margin)
            kappa_min = hi
        else:
            kappa = self.kappa
            kappa_min = None
            if np.any(plan(kappa)[3] < floor):
                raise RangeError(f"--kappa {kappa:g} is too small: a ground conductance would be negative")
        c, g_main, g_anti, ground = plan(kappa)
        nz = c != 0
        neg = nz & (c < 0)   # need a negative off-diagonal: resistors z_p–z_q and zn_p–zn_q
        pos = nz & (c > 0)   # positive off-diagonal: z_p–zn_q and zn_p–z_q
        Pn, Qn = P + n, Q + n
        # main resistors
        a_main = np.concatenate([P[neg], Pn[neg], P[pos], Pn[pos]])
        b_main = np.concatenate([Q[neg], Qn[neg], Qn[pos], Q[pos]])
        g_m = np.concatenate([g_main[neg], g_main[neg], g_main[pos], g_main[pos]]) / 2
        br.extend(a_main, b_main, g_m, "cancel")
        anti = nz & (g_anti > 0)
        an, ap = anti & (c < 0), anti & (c > 0)
        # anti resistors of the opposite type
        a_anti = np.concatenate([P[an], Pn[an], P[ap], Pn[ap]])
        b_anti = np.concatenate([Qn[an], Q[an], Q[ap], Qn[ap]])
        g_a = np.concatenate([g_anti[an], g_anti[an], g_anti[ap], g_anti[ap]]) / 2
        br.extend(a_anti, b_anti, g_a, "cancel")
        idx = np.arange(n)
        br.extend(np.concatenate([idx, idx + n]), np.full(2 * n, -1), np.concatenate([ground, ground]) / 2, "ground")
        out = _with(arr, br, kappa)
        out.info["kappa_min"] = kappa_min
        _check_range(out, gmin, gmax)
        return out, AffineMap.identity(2 * n)   # nu (2n node values) unchanged


def _with(arr: ArrayProblem, br: Branches, kappa: float) -> ArrayProblem:
    return ArrayProblem(n=arr.n, W=arr.W, b=arr.b, kind=arr.kind, Ht=arr.Ht, branches=br, kappa=kappa,
                        row_origin=arr.row_origin, in_siemens=arr.in_siemens, info=dict(arr.info))


def _check_range(arr: ArrayProblem, gmin: float, gmax: float) -> None:
    g = arr.branches.g
    if not g.size:
        return
    rel = 1e-9
    lo, hi = int(np.argmin(g)), int(np.argmax(g))
    for k, bad in ((lo, g[lo] < gmin * (1 - rel)), (hi, g[hi] > gmax * (1 + rel))):
        if bad:
            a, b = arr.node_name(int(arr.branches.a[k])), arr.node_name(int(arr.branches.b[k]))
            raise RangeError(f"shaping resistor {a}-{b} ({arr.branches.role[k]}) needs {1 / g[k]:.4g} ohm, outside "
                             f"[{1 / gmax:.4g}, {1 / gmin:.4g}] ohm; the Hessian spans a dynamic range of "
                             f"{g.max() / g.min():.3g}")


def row_multiplier_readout(arr: ArrayProblem, volts_per_unit: float):
    """Multipliers of the array's rows, in the units of the reduced QP (the one SignSplit took: min 1/2 z'Ht z
    s.t. A z <= / = b), as a linear map of node voltages: returns (nodes, M) with y (rows,) = M @ V(nodes) (V),
    M sparse (rows, 2n + rows), nodes = the 2n array nodes then the row centres ``c<i>``.

    Derivation (KCL of the array; paper eqs. 8–11). Row i is a star of conductances W_ik (S) from its centre c_i
    to the array nodes v_k, and a negative conductance -S_i (S_i = sum_k W_ik) from its tail (c_i, or the diode's
    cathode) to V_in,i. The current leaving the centre through the negative resistor (diode) is
    I_i = sum_k W_ik (v_k - c_i) = S_i lambda_i with lambda_i = W_i v / S_i - c_i (V), exactly, whatever the
    diode does. KCL at the array nodes reads H_nodes v + W' lambda = 0 (H_nodes: star natural Hessian, eq. 11,
    plus the shaping branches). With v = s nu (s = volts_per_unit) and nu = T z (T = [I; -I], the split rows),
    T' H_nodes T = kappa Ht and W_i T = alpha_i a_i (alpha_i: the total row scale of RowScaling and rescale_rows;
    a split row has W_i T = 0, so its multiplier drops out), projecting with T' gives
    Ht z + sum_i a_i' (alpha_i lambda_i / (kappa s)) = 0: the reduced QP's stationarity with
    y_i = alpha_i lambda_i / (kappa s). An inequality row's diode conducts forward only, so y_i >= 0, and it
    carries current only when W_i v = S_i V_in,i (row active): complementarity. Exact for the "exact" Hessian
    shaping (kappa Ht realized to rounding); for "paper" shaping the circuit's Hessian differs from kappa Ht by the
    stated O(1/d) error and these are the multipliers of the realized QP."""
    W = sp.csr_matrix(arr.W)
    r, N = W.shape
    S = arr.row_sums()
    alpha = np.asarray(arr.info.get("row_scale", np.ones(r)), dtype=float)
    k = alpha / (arr.kappa * float(volts_per_unit))
    star = sp.diags(k / S) @ W
    centre = sp.diags(-k)
    M = sp.hstack([star, centre]).tocsr()
    roles = arr.roles()
    nodes = roles.variables + roles.centre
    return nodes, M
