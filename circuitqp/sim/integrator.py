"""Variable-step stiff integrator for any circuit (linear, piecewise-linear, smooth nonlinear devices).

Method: variable-step BDF2 (Gear-2; backward Euler for the first step after a source breakpoint or a device
switch) on the full sparse MNA ``C x' + G(s) x + f(x) = U w(t)``, with

* local-truncation-error control on the capacitive/inductive unknowns (Milne estimate against the polynomial
  predictor, ``reltol``/``vntol``/``abstol``), steps capped at the output step (SPICE's TMAX default),
* breakpoints at every source corner (PULSE, PWL, PWM aggressors, DAC steps): a step never crosses one and the
  integrator restarts with backward Euler and a small step after it,
* step sizes on the power-of-two ladder ``hmax * 2**-k`` (plus the one-off steps that land on a breakpoint), so
  that the iteration matrix ``G(s) + (a0/h) C`` takes few distinct values and one sparse LU serves many steps,
* Newton with the devices' analytic Jacobians and SPICE junction limiting (pnjlim) for Shockley diodes,
* nonlinear device charges q(x) (junction depletion and diffusion charge, ``Circuit.charge``): the system is
  d/dt (C x + q(x)) + G(s) x + f(x) = U w, and the step's own BDF2/BE formula is applied to q (the companion
  model alpha q(x_{n+1}) - history/h, Jacobian alpha dq/dx), so charge is conserved; the LTE test covers the
  charges (reltol |q| + CHGTOL) and the nodes they sit on,
* piecewise-linear devices (ideal diodes, op-amp output and slew clamps) whose state ``s`` is held fixed within a
  step and switched at step boundaries by the rule below.

Linear algebra (``FactorCache``): for a given coefficient a0/h the matrix depends on the device states only
through a few rows (an ideal diode changes its own branch row). The cache keeps one LU per coefficient for a
base state set and solves for other state sets by a Woodbury (low-rank) update on the rows that differ; it
refactors when more than ``max_rank`` rows differ. Smooth nonlinear circuits refactor per Newton iteration.

Switching rule (terminates by construction). A step [t, t + h] is solved with the states fixed. Let g_i be the
switching functions (valid while g_i >= 0) of the present states and V the devices with g_i(t + h) < -tol_i.

1. V empty: the step is accepted (after the LTE test).
2. The earliest linearly interpolated crossing lies inside the step, f h > h_ev (f in (0, 1]): the step is
   rejected and retried with h <- h min(f, 1/2) (at least halved, never below h_ev).
3. The crossing is at the start (f h <= h_ev): the devices crossing there are switched and the same step is
   solved again with the new states (backward Euler). At most ``max_flips`` such switches per time point; when
   they are exhausted or a state set repeats (chattering, a sliding mode of the Filippov kind), the step is
   accepted with the state set, among those tried at this time point, whose solution has the smallest
   complementarity violation sum_i max(0, -g_i)/tol_i (``counters["forced"]``).

Every rejection in 2 halves h and h is bounded below by h_ev, so a time point sees at most log2(h/h_ev) cuts,
at most ``max_flips`` switches, and at most log2(h/h_lte) LTE rejections: bounded work per accepted step. An
accepted step advances time by at least h_ev except at breakpoints (finitely many), so the run ends after a
bounded number of steps. No configuration of device states can make the integrator loop or raise a "cycling"
error; what cannot be resolved within a step is accepted with the least violation and counted.
"""
from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.errors import SimulationError, SingularCircuitError
from circuitqp.sim.events import switching_table

V_LIMIT = 1e4
CHGTOL = 1e-14          # C, SPICE's charge tolerance of the LTE test on nonlinear device charges


class _SingularState(SingularCircuitError):
    """Singular iteration matrix met while trying a switched state set (cheap: no null-space names)."""


def _lu(ckt, M, what="transient", explain: bool = True):
    def fail():
        if not explain:
            return _SingularState(f"singular {what} matrix")
        return SingularCircuitError(f"singular {what} matrix (floating node or source loop); involved: "
                                    + ", ".join(ckt.null_names(M)))
    try:
        # COLAMD (measured, docs/transient.md "Engine scale, session 5"): on the 1,000-variable op-amp array
        # G + alpha C at alpha <= 1e6 1/s has L+U nnz 0.25M with COLAMD vs 1.4-1.5M with MMD on A^T+A (0.03 s vs
        # 0.55 s per factorization, 2.6 vs 4.1 ms per solve); equal at 100 variables
        lu = spla.splu(sp.csc_matrix(M), permc_spec="COLAMD")
    except RuntimeError:
        raise fail() from None
    d = np.abs(lu.U.diagonal())
    if d.size and (not np.all(np.isfinite(d)) or d.min() <= 1e-15 * max(d.max(), 1e-300)):
        raise fail()
    return lu


class FactorCache:
    """Solves (G(s) + alpha C) x = b for the circuit's present device states s.

    One sparse LU per alpha (LRU, ``size`` entries) for a base state set; other state sets are solved by a
    Woodbury update on the rows of G that differ from the base (at most ``max_rank``, else refactor).

    Large circuits (N >= ``krylov_min``): a coefficient without its own LU but within a factor 2 of a cached one
    (the steps of a step-size ramp after a breakpoint, each used once or twice) is solved by GMRES on the
    preconditioned system M_near^-1 (G + alpha C) x = M_near^-1 b (its spectrum clusters in [1, 2] up to the
    circuit's modes: ~10 iterations to 1e-11, each one solve with the cached LU and one matvec) instead of a new
    factorization (a factorization costs ~90 solves at 50,000 unknowns); an alpha used ``factor_after`` times, or
    one where GMRES does not converge in ``krylov_iters`` iterations, is factored.

    Per-step work does not grow with the Woodbury rank k: a Woodbury solve costs ~2 N k flops on top of the LU
    solve, so once the same state set has used an entry's update u times with u N k > ``refactor_work`` x nnz(L+U)
    (a factorization costs ~12-20 solves with COLAMD here), that entry is refactored at the present states
    (``counters["woodbury_refactors"]``): rank 48 at 50,000 unknowns refactors after 2-3 steps, rank 1 after
    hundreds."""

    def __init__(self, ckt, max_rank: int = 48, size: int | None = None, counters=None, krylov_min: int = 20000,
                 factor_after: int = 6, krylov_iters: int = 30, krylov_tol: float = 1e-11,
                 refactor_work: float = 20.0):
        self.ckt = ckt
        self.max_rank = int(max_rank)
        self.refactor_work = float(refactor_work)
        self.size = int(size) if size else (64 if ckt.N <= 20000 else 16 if ckt.N <= 200000 else 8)
        self.entries = OrderedDict()
        self.counters = counters if counters is not None else {}
        self.krylov_min, self.factor_after = int(krylov_min), int(factor_after)
        self.krylov_iters, self.krylov_tol = int(krylov_iters), float(krylov_tol)
        self.uses = {}
        for k in ("factorizations", "solves", "woodbury_solves", "krylov_solves", "krylov_iterations",
                  "woodbury_refactors"):
            self.counters.setdefault(k, 0)

    def _entry(self, alpha):
        e = self.entries.get(alpha)
        if e is not None:
            self.entries.move_to_end(alpha)
        return e

    def _factor(self, alpha, explain=True):
        ckt = self.ckt
        M = ckt.G + alpha * ckt.C if alpha else ckt.G
        e = {"lu": _lu(ckt, M, explain=explain), "G0": ckt.G.copy(), "version": ckt.version, "Z": {}, "upd": None}
        self.counters["factorizations"] += 1
        self.entries[alpha] = e
        self.entries.move_to_end(alpha)
        while len(self.entries) > self.size:
            self.entries.popitem(last=False)
        return e

    def _update(self, e):
        """(rows, V, Z, S_lu) of the low-rank correction for the present G, or None when G equals the base."""
        ckt = self.ckt
        if e["upd"] is not None and e["upd"][0] == ckt.version:
            return e["upd"][1]
        D = (ckt.G - e["G0"]).tocsr()
        D.eliminate_zeros()
        rows = np.flatnonzero(np.diff(D.indptr) > 0)
        if rows.size == 0:
            out = None
        elif rows.size > self.max_rank:
            out = "refactor"
        else:
            V = D[rows]                                       # (k, N): G = G0 + E_rows V
            Zc = e["Z"]
            lu = e["lu"]
            miss = [r for r in rows if r not in Zc]
            if miss and len(Zc) + len(miss) > 2 * self.max_rank:
                # bounded memory (N floats per cached column): keep only the columns of the rows that differ now
                keep = set(rows.tolist())
                for r in [r for r in Zc if r not in keep]:
                    del Zc[r]
            if miss:
                Em = np.zeros((ckt.N, len(miss)))
                Em[miss, np.arange(len(miss))] = 1.0
                Zm = lu.solve(Em)
                for j, r in enumerate(miss):
                    Zc[r] = Zm[:, j]
            Z = np.column_stack([Zc[r] for r in rows])        # (N, k) = M0^-1 E_rows
            S = np.eye(rows.size) + V @ Z
            try:
                import scipy.linalg as sla
                S_lu = sla.lu_factor(S, check_finite=True)
                piv = np.abs(np.diag(S_lu[0]))
                if piv.min() <= 1e-12 * max(piv.max(), 1e-300):
                    out = "refactor"
                else:
                    out = (V, Z, S_lu)
            except (ValueError, np.linalg.LinAlgError):
                out = "refactor"
        e["upd"] = (ckt.version, out)
        return out

    def _near(self, alpha):
        """Cached coefficient nearest alpha within a factor 2 (None when there is none)."""
        best, dist = None, math.log(2.0) + 1e-12
        for a in self.entries:
            if a > 0 and alpha > 0:
                d = abs(math.log(alpha / a))
                if d <= dist:
                    best, dist = a, d
        return best

    def _apply(self, e, upd, b):
        """M_e^-1 b for the present states (LU of the entry, Woodbury-corrected when ``upd``)."""
        y = e["lu"].solve(b)
        if upd is None:
            return y
        import scipy.linalg as sla
        V, Z, S_lu = upd
        self.counters["woodbury_solves"] += 1
        return y - Z @ sla.lu_solve(S_lu, V @ y)

    def _krylov(self, alpha, b, e, upd):
        """GMRES on P^-1 (G + alpha C) x = P^-1 b with P = M_e (the cached coefficient's matrix, present states);
        x or None when it does not reach ``krylov_tol`` (relative, preconditioned residual) in ``krylov_iters``."""
        ckt = self.ckt
        G, C = ckt.G, ckt.C

        def op(v):
            return self._apply(e, upd, G @ v + alpha * (C @ v))
        x0 = self._apply(e, upd, b)
        r = self._apply(e, upd, b - (G @ x0 + alpha * (C @ x0)))
        scale = max(float(np.linalg.norm(x0)), 1e-300)
        beta = float(np.linalg.norm(r))
        if not np.isfinite(beta):
            return None
        if beta <= self.krylov_tol * scale:
            return x0
        m = self.krylov_iters
        Vb = np.empty((m + 1, b.size))
        H = np.zeros((m + 1, m))
        Vb[0] = r / beta
        for j in range(m):
            w = op(Vb[j])
            self.counters["krylov_iterations"] += 1
            for i in range(j + 1):                       # modified Gram-Schmidt
                H[i, j] = float(w @ Vb[i])
                w -= H[i, j] * Vb[i]
            H[j + 1, j] = float(np.linalg.norm(w))
            e1 = np.zeros(j + 2)
            e1[0] = beta
            y, *_ = np.linalg.lstsq(H[:j + 2, :j + 1], e1, rcond=None)
            res = float(np.linalg.norm(H[:j + 2, :j + 1] @ y - e1))
            if not np.isfinite(res):
                return None
            if res <= self.krylov_tol * scale or H[j + 1, j] <= 1e-300:
                return x0 + Vb[:j + 1].T @ y
            Vb[j + 1] = w / H[j + 1, j]
        return None

    def solve(self, alpha: float, b: np.ndarray, explain: bool = True) -> np.ndarray:
        """x (N,) for the present states; ``explain=False`` raises a cheap SingularCircuitError (no names)."""
        e = self._entry(alpha)
        if e is None and self.ckt.N >= self.krylov_min and self.uses.get(alpha, 0) < self.factor_after:
            near = self._near(alpha)
            if near is not None:
                en = self.entries[near]
                upd = None if en["version"] == self.ckt.version else self._update(en)
                if not isinstance(upd, str):
                    self.uses[alpha] = self.uses.get(alpha, 0) + 1
                    x = self._krylov(alpha, b, en, upd)
                    if x is not None:
                        self.counters["solves"] += 1
                        self.counters["krylov_solves"] += 1
                        return x
        if e is None:
            e = self._factor(alpha, explain)
        upd = None if e["version"] == self.ckt.version else self._update(e)
        if isinstance(upd, str):
            e = self._factor(alpha, explain)
            upd = None
        elif upd is not None and self._amortized(e, upd):
            try:
                e = self._factor(alpha, explain=False)      # the present (solvable) states become the base
                upd = None
                self.counters["woodbury_refactors"] += 1
            except SingularCircuitError:
                pass                                     # keep the Woodbury solve
        self.counters["solves"] += 1
        return self._apply(e, upd, b)

    def _amortized(self, e, upd) -> bool:
        """True when the Woodbury work spent on the present state set for entry ``e`` exceeds a factorization."""
        ver = self.ckt.version
        if e.get("wb_version") != ver:
            e["wb_version"], e["wb_uses"] = ver, 0
        e["wb_uses"] += 1
        k = upd[1].shape[1]
        return e["wb_uses"] * self.ckt.N * k > self.refactor_work * e["lu"].nnz


class _PLState:
    """Vectorized bookkeeping of the piecewise-linear device states for the integrator: the state vector (int8,
    one entry per device of ``ckt.pl``), the switching-function matrix ``ev`` (n_pl, N) on a fixed pattern whose
    values are taken by state, and which functions measure a current. A switch then costs O(switched devices +
    nnz), not Python loops over every device (164,000 diodes at 10,000 variables). Device objects and the
    circuit's stamps are kept in step (``d.switch()``, ``ckt.restamp(switched)``)."""

    def __init__(self, ckt):
        self.ckt = ckt
        pl = ckt.pl
        n = len(pl)
        self.st = np.fromiter((int(d.state) for d in pl), dtype=np.int8, count=n)
        if n and not np.all((self.st == 0) | (self.st == 1)):
            raise SimulationError("piecewise-linear devices with states other than 0/1 are not supported")
        r, c, v0, v1, cur = switching_table(ckt)
        self.cur0, self.cur1 = cur[0], cur[1]
        order = np.lexsort((c, r))
        self._r, self._c = r[order], c[order]
        self._v0, self._v1 = v0[order], v1[order]
        self._indptr = np.concatenate([[0], np.cumsum(np.bincount(self._r, minlength=n))]).astype(np.int64)
        self.ev = self._build()

    def _build(self):
        data = np.where(self.st[self._r] == 1, self._v1, self._v0)
        return sp.csr_matrix((data, self._c, self._indptr), shape=(self.st.size, self.ckt.N))

    def key(self) -> bytes:
        return self.st.tobytes()

    def key_after(self, ks) -> bytes:
        s = self.st.copy()
        s[np.asarray(ks, int)] ^= 1
        return s.tobytes()

    def flip(self, ks) -> None:
        ks = np.unique(np.asarray(ks, int))
        if not ks.size:
            return
        pl = self.ckt.pl
        devs = [pl[int(k)] for k in ks]
        for d in devs:
            d.switch()
        self.st[ks] ^= 1
        self.ckt.restamp(devs)
        self.ev = self._build()

    def set(self, key: bytes) -> None:
        target = np.frombuffer(key, dtype=np.int8)
        self.flip(np.flatnonzero(target != self.st))

    def cur(self) -> np.ndarray:
        return np.where(self.st == 1, self.cur1, self.cur0)


class StiffEngine:
    """Variable-step BDF2 with breakpoints, LTE control, factor reuse and the terminating switching rule (see the
    module docstring). ``integrate(t_out, x0, rows_out)`` -> (Y (len(rows_out), len(t_out)), x_end, info)."""

    def __init__(self, ckt, reltol: float = 1e-5, vntol: float = 1e-6, abstol: float = 1e-12, maxit: int = 60,
                 hmax: float | None = None, max_flips: int = 12, max_rank: int = 48, ev_floor: float = 1e-7):
        self.ckt = ckt
        self.reltol, self.vntol, self.abstol, self.maxit = float(reltol), float(vntol), float(abstol), int(maxit)
        self.hmax_user = hmax
        self.max_flips = int(max_flips)
        self.ev_floor = float(ev_floor)
        self.counters = {"steps": 0, "rejected": 0, "newton": 0, "events": 0, "forced": 0, "cuts": 0,
                         "lte_rejected": 0}
        self.factors = FactorCache(ckt, max_rank=max_rank, counters=self.counters)
        self._dense = []

    # ------------------------------------------------------------------------------------------ one step
    def _solve(self, alpha, rhs, x_guess, t, explain=True):
        """Solve (G + alpha C) x + f(x) = rhs; returns x or None when Newton fails."""
        ckt = self.ckt
        if not ckt.nl:
            self.counters["newton"] += 1
            return self.factors.solve(alpha, rhs, explain)
        base = ckt.G + alpha * ckt.C
        x = x_guess.copy()
        charged = bool(getattr(ckt, "qd", None))
        for _ in range(self.maxit):
            f, J = ckt.nonlinear(x)
            if charged:          # d/dt q(x) by the step's formula: alpha q(x) - (charge history)/h (in rhs)
                q, Jq = ckt.charge(x)
                f, J = f + alpha * q, J + alpha * Jq
            F = base @ x + f - rhs
            lu = _lu(ckt, base + J, explain=explain)
            self.counters["factorizations"] += 1
            self.counters["newton"] += 1
            xn = x - lu.solve(F)
            for d in ckt.nl:
                d.limit(xn, x)
            dx = np.abs(xn - x)
            x = xn
            if not np.all(np.isfinite(x)):
                return None
            vs = max(np.abs(x[ckt.is_node]).max(initial=0.0), 1e-3)
            is_ = max(np.abs(x[~ckt.is_node]).max(initial=0.0), 1e-9)
            if (np.all(dx[ckt.is_node] <= 1e-3 * (self.reltol * vs + self.vntol)) and
                    np.all(dx[~ckt.is_node] <= 1e-3 * self.reltol * is_ + self.abstol)):
                return x
        return None

    # ------------------------------------------------------------------------------------------ main loop
    def integrate(self, t_out, x0, rows_out, v_limit: float = V_LIMIT, q0=None):
        """q0 (N,): charge/flux vector C x(0-) to start from instead of C x0 (IC= with uic)."""
        ckt = self.ckt
        t_out = np.asarray(t_out, float)
        rows_out = np.asarray(rows_out, int)
        tstop = float(t_out[-1])
        T = t_out.size
        hout = tstop / max(T - 1, 1)
        hmax = min(hout, self.hmax_user or hout)
        h_ev = self.ev_floor * hout                     # event-location floor (s)
        h_lte_min = 1e-9 * hout
        bps = sorted({float(b) for w in ckt.waves for b in w.breakpoints(0.0, tstop) if 0.0 < b < tstop}
                     | {tstop})
        C = ckt.C
        dyn = np.zeros(ckt.N, bool)
        Cc = C.tocsc()
        dyn[np.diff(Cc.indptr) > 0] = True
        dyn[np.diff(C.tocsr().indptr) > 0] = True
        charged = bool(getattr(ckt, "qd", None))
        if charged:              # nonlinear charges: their nodes take part in the LTE test, and so do the charges
            dyn[ckt.charge_rows] = True
            qrows = ckt.charge_rows
        qmemo = {}

        def Q(xv):
            """Nonlinear charges q(xv) (N,), memoized on the (immutable once accepted) state arrays."""
            e = qmemo.get(id(xv))
            if e is None or e[0] is not xv:
                if len(qmemo) > 16:
                    qmemo.clear()
                e = qmemo[id(xv)] = (xv, ckt.charge(xv)[0])
            return e[1]
        has_dyn = bool(dyn.any())
        is_node = ckt.is_node
        pl = bool(ckt.pl)
        pls = _PLState(ckt) if pl else None
        u_of = _source_vector(ckt)
        Y = np.full((rows_out.size, T), np.nan)
        Y[:, 0] = x0[rows_out]
        k_out = 1
        info = {"diverged": False, "t_end": tstop, "message": ""}
        vmax = max(np.abs(x0[is_node]).max(initial=0.0), 1e-3)
        imax = max(np.abs(x0[~is_node]).max(initial=0.0), 1e-9)

        def tols():
            if not pl:
                return None
            return np.where(pls.cur(), 1e-7 * imax + 1e-13, 1e-7 * vmax + 1e-9)

        def level(hh):
            """Largest ladder step hmax*2**-k <= hh."""
            if hh >= hmax:
                return hmax
            k = math.ceil(math.log2(hmax / hh) - 1e-12)
            return hmax * 2.0 ** -k

        def restart_h(t):
            nb = next((b for b in bps if b > t * (1 + 1e-13) + 1e-300), tstop)
            return level(max(min(hmax * 2.0 ** -10, 0.1 * (nb - t)), 4 * h_ev))

        singular_sets = set()
        t = 0.0
        x = x0.copy()
        pts = [(0.0, x0.copy())]               # accepted points since the last discontinuity (<= 3 kept)
        seg_out = [(0.0, x0[rows_out].copy())]  # output interpolation points of the present smooth segment
        h = restart_h(0.0)
        bi = 0
        ev = pls.ev if pl else None
        tol = tols()
        while t < tstop * (1 - 1e-13):
            while bi < len(bps) and bps[bi] <= t * (1 + 1e-13):
                bi += 1
            tb = bps[bi] if bi < len(bps) else tstop
            h = min(h, hmax)
            hit = False
            if t + h >= tb - 1e-3 * h:
                h = tb - t
                hit = True
            x_old = x
            flips = 0
            ncut = 0
            last_flip = ((), [], -1)
            tried = []              # (violation, states, x) at this time point
            seen = set()
            switched = False
            while True:
                order2 = (not switched) and len(pts) >= 2
                if order2:
                    tp = pts[-2][0]
                    om = h / (t - tp)
                    a0 = (1 + 2 * om) / (1 + om)
                    hist = (1 + om) * x_old - (om * om / (1 + om)) * pts[-2][1]
                    xp = x_old + om * (x_old - pts[-2][1])
                else:
                    a0 = 1.0
                    hist = x_old
                    xp = x_old
                alpha = a0 / h
                Ch = q0 if (q0 is not None and t == 0.0 and not order2) else C @ hist
                if charged:      # the same BDF2/BE history on the nonlinear charges (charge-conserving)
                    Ch = Ch + ((1 + om) * Q(x_old) - (om * om / (1 + om)) * Q(pts[-2][1]) if order2 else Q(x_old))
                rhs = u_of(t + h) + Ch * (1.0 / h)
                try:
                    if tried and pls.key() in singular_sets:
                        raise _SingularState("known singular state set")
                    xn = self._solve(alpha, rhs, xp, t + h, explain=not tried)
                except SingularCircuitError:
                    if not tried:
                        raise
                    if len(singular_sets) < 10000:
                        singular_sets.add(pls.key())
                    if len(last_flip[1]) > 1:
                        # a simultaneous switch made the circuit singular (e.g. two parallel ideal diodes both
                        # conducting): switch only the most violated of them instead
                        pls.set(last_flip[0])
                        pls.flip([last_flip[2]])
                        last_flip = (last_flip[0], [last_flip[2]], last_flip[2])
                        ev = pls.ev
                        tol = tols()
                        flips += 1
                        continue
                    # the switched state set makes the circuit singular (e.g. a conducting ideal diode across a
                    # voltage source): inadmissible; take the least-violating state set tried at this time point
                    best = min(tried, key=lambda z: z[0])
                    pls.set(best[1])
                    xn, h, hit = best[2], best[3], best[4]
                    ev = pls.ev
                    tol = tols()
                    self.counters["forced"] += 1
                    self.counters["singular_states"] = self.counters.get("singular_states", 0) + 1
                    break
                if xn is None:
                    self.counters["rejected"] += 1
                    h = h / 4.0
                    hit = False
                    if h < h_lte_min:
                        worst = np.argsort(-np.abs(xp - x_old))[:5]
                        raise SimulationError(f"transient: Newton does not converge at t = {t:.6g} s (step "
                                              f"{h:.3g} s); nets: {', '.join(ckt.names[i] for i in worst)}")
                    continue
                if pl:
                    g = ev @ xn
                    bad = g < -tol
                    if bad.any():
                        g0all = ev @ x_old
                        g0 = np.maximum(g0all, 0.0)
                        gb, g0b = g[bad], g0[bad]
                        fr = np.clip(g0b / np.maximum(g0b - gb, 1e-300), 0.0, 1.0)
                        start = (fr * h <= h_ev) | (g0all[bad] <= tol[bad])
                        if not start.any():
                            f = float(fr.min())
                            ncut += 1
                            # secant landing on the earliest crossing; after 8 cuts at this time point at
                            # least halve (bounded number of cuts, see the module docstring)
                            h = max(h * (f if ncut <= 8 else min(f, 0.5)), h_ev)
                            hit = False
                            self.counters["cuts"] += 1
                            self.counters["rejected"] += 1
                            continue
                        viol = float(np.sum(np.maximum(-g, 0.0) / tol))
                        key = pls.key()
                        tried.append((viol, key, xn, h, hit))
                        seen.add(key)
                        at0 = np.flatnonzero(bad)[start]
                        worst = int(at0[np.argmin(g[at0] / tol[at0])])
                        last_flip = (key, list(at0), worst)
                        newkey = pls.key_after(at0)
                        if flips >= self.max_flips or newkey in seen:
                            best = min(tried, key=lambda z: z[0])
                            pls.set(best[1])
                            xn, h, hit = best[2], best[3], best[4]
                            ev = pls.ev
                            tol = tols()
                            self.counters["forced"] += 1
                        else:
                            pls.flip(at0)
                            ev = pls.ev
                            tol = tols()
                            flips += 1
                            switched = True
                            self.counters["events"] += 1
                            # the dynamics change abruptly at a switch and the backward-Euler step after it has
                            # no error estimate: restart small, as after a breakpoint
                            hr = restart_h(t)
                            if hr < h:
                                h, hit = hr, False
                            continue
                # LTE test (not after a switch at this time point)
                err = 0.0
                if has_dyn and not switched and len(pts) >= 2:
                    if order2 and len(pts) >= 3:
                        (t0_, x0_), (t1_, x1_), (t2_, x2_) = pts[-3], pts[-2], pts[-1]
                        tn = t + h
                        l0 = (tn - t1_) * (tn - t2_) / ((t0_ - t1_) * (t0_ - t2_))
                        l1 = (tn - t0_) * (tn - t2_) / ((t1_ - t0_) * (t1_ - t2_))
                        l2 = (tn - t0_) * (tn - t1_) / ((t2_ - t0_) * (t2_ - t1_))
                        d = (2.0 / 11.0) * np.abs(xn - (l0 * x0_ + l1 * x1_ + l2 * x2_))
                        if charged:
                            dq = (2.0 / 11.0) * np.abs(Q(xn) - (l0 * Q(x0_) + l1 * Q(x1_) + l2 * Q(x2_)))
                        expo = 1.0 / 3.0
                    elif order2:
                        d = (1.0 / 3.0) * np.abs(xn - xp)
                        if charged:
                            dq = (1.0 / 3.0) * np.abs(Q(xn) - ((1 + om) * Q(x_old) - om * Q(pts[-2][1])))
                        expo = 0.5
                    else:
                        d = None
                    if d is not None:
                        sc = np.where(is_node, self.reltol * np.maximum(np.abs(xn), np.abs(x_old)) + self.vntol,
                                      self.reltol * np.maximum(np.abs(xn), np.abs(x_old)) + self.abstol)
                        err = float(np.max(d[dyn] / sc[dyn]))
                        if charged:      # charge LTE: reltol |q| + CHGTOL, SPICE's charge tolerance
                            qs = self.reltol * np.maximum(np.abs(Q(xn)), np.abs(Q(x_old))) + CHGTOL
                            err = max(err, float(np.max(dq[qrows] / qs[qrows])))
                        if err > 1.0 and h > 4 * h_lte_min and not tried:
                            self.counters["lte_rejected"] += 1
                            self.counters["rejected"] += 1
                            h = level(max(h * max(0.25, 0.9 * err ** -expo), h_lte_min))
                            hit = False
                            continue
                break
            # ---- accept
            tn = t + h if not hit else tb
            if not np.all(np.isfinite(xn)) or np.abs(xn[rows_out]).max(initial=0.0) > v_limit:
                info.update(diverged=True, t_end=tn, message=f"diverged at t = {tn:.4g} s (|V| > {v_limit:g} V)")
                x = xn
                break
            self.counters["steps"] += 1
            vmax = max(vmax, float(np.abs(xn[is_node]).max(initial=0.0)))
            imax = max(imax, float(np.abs(xn[~is_node]).max(initial=0.0)))
            if switched or tried:
                # states changed at t: the algebraic unknowns jump there, start a new smooth segment
                seg_out = [(t, x_old[rows_out].copy())]
                pts = [(t, x_old)]
                tol = tols()
            pts.append((tn, xn))
            if len(pts) > 3:
                del pts[0]
            seg_out.append((tn, xn[rows_out].copy()))
            if len(seg_out) > 3:
                del seg_out[0]
            while k_out < T and t_out[k_out] <= tn * (1 + 1e-13):
                Y[:, k_out] = _interp(seg_out, t_out[k_out])
                k_out += 1
            t, x = tn, xn
            if q0 is not None:
                q0 = None
                pts = [(t, x)]           # the IC charge is not C x0: no BDF2 history through t = 0
            if hit:
                pts = [(t, x)]
                seg_out = [(t, x[rows_out].copy())]
                h = restart_h(t)
            elif switched or tried:
                h = level(2.0 * h)     # no LTE estimate across a switch: grow, the next steps test it
            else:
                fac = 2.0 if err <= 0 else min(2.0, max(0.5, 0.9 * err ** (-1.0 / 3.0)))
                h = level(h * fac)
        if info["diverged"]:
            Y[:, k_out:] = np.nan
        return Y, x, info


def _source_vector(ckt):
    """u(t) = U w(t) (N,) as ``ckt.u`` computes it, with the DC sources folded into one constant vector and only
    the time-varying waves evaluated per call (``ckt.u`` costs O(#sources) Python per call, and an array has
    thousands of DC sources); after the last corner of every PWL wave (and no other time-varying wave) u is the
    constant u(t_end)."""
    from circuitqp.netlist.waveforms import PWL, Waveform
    waves = list(ckt.waves)
    var = [k for k, w in enumerate(waves) if type(w) is not Waveform]
    if not var:
        u0 = ckt.u(0.0)
        return lambda t: u0
    w0 = np.array([w.dc if type(w) is Waveform else 0.0 for w in waves])
    U = ckt.U.tocsc()
    u_dc = U @ w0
    Uv = U[:, var].tocsr()
    vw = [waves[k] for k in var]
    t_const = max(float(w.t[-1]) if isinstance(w, PWL) else np.inf for w in vw)
    end = {}

    def u(t):
        if t >= t_const:
            if "u" not in end:
                end["u"] = u_dc + Uv @ np.array([w.value(t_const) for w in vw])
            return end["u"]
        return u_dc + Uv @ np.array([w.value(t) for w in vw])
    return u


def _interp(pts, t):
    """Quadratic (3 points) or linear (2 points) interpolation of the output rows at t."""
    if len(pts) >= 3:
        (t0, y0), (t1, y1), (t2, y2) = pts[-3:]
        if t0 < t1 < t2:
            l0 = (t - t1) * (t - t2) / ((t0 - t1) * (t0 - t2))
            l1 = (t - t0) * (t - t2) / ((t1 - t0) * (t1 - t2))
            l2 = (t - t0) * (t - t1) / ((t2 - t0) * (t2 - t1))
            return l0 * y0 + l1 * y1 + l2 * y2
    (t1, y1), (t2, y2) = pts[-2:]
    if t2 <= t1:
        return y2
    a = (t - t1) / (t2 - t1)
    return (1 - a) * y1 + a * y2
