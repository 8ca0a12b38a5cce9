"""Extra refinement rounds per control step for any QP backend (scaled iterative refinement in the loop).

    from circuitqp.control.rounds import RefinedBackend
    be = RefinedBackend(AnalogModelBackend(ranges, sigma_pct=1.0), rounds=2)   # be.solve(data) as any backend

Round 0 is ``inner.solve(qp)``, unchanged (``rounds=0`` returns exactly the inner backend's result). Each extra
round forms the residual problem of the current iterate x_k on the SAME array (same Hessian diagonal h and the same
row coefficients A: on the board the same digipot codes; only the row sources, i.e. the DAC values, change),
solves it with the same inner backend and corrects the iterate. With all constraints written as rows G x <= c
(the QP's rows, then the finite upper bounds e_j' x <= ub_j, then the finite lower bounds -e_j' x <= -lb_j):

1. multipliers: the rows whose slack c_i - G_i x_k is below 3 x their estimated error are taken as active and
   lambda_k >= 0 is the non-negative least-squares fit of stationarity h x_k + f + G' lambda = 0 (H^-1/2 metric);
2. margin: lam_hat = max(lambda_k - beta, 0), beta_i = ``margin`` x the row's multiplier error implied by the
   iterate's error estimate eps_k (n,) (beta_i = margin |G_i| (h eps_k) / |G_i|^2). The residual problem is exact
   only for lam_hat <= lambda* (an active row's correction nu = lambda* - lam_hat must be >= 0: the array's row
   diodes only conduct one way); the margin makes that hold when the error estimate is right;
3. residual problem: min 1/2 d' H d + g' d s.t. G d <= c - G x_k with g = h x_k + f + G' lam_hat; with the shift
   d = e - u, u = g / h (digital, exact) it is min 1/2 e' H e s.t. G e <= r, r = c - G x_k + G u: the form every
   backend takes (f = 0, rows and bounds). Its exact solution is e* = x* - x_k + u, small when x_k and lam_hat are
   close to the answer;
4. scaling: sigma = ``fill`` / s, s = max_j (|e_pred,j| + eps_j) / R_j, where e_pred = H^-1 G' (lam_hat - lambda_k)
   is the digital prediction of e* = H^-1 G' (lam_hat - lambda*) and R_j the half-range of variable j (``ranges``/2; the
   variables after the three mu_qp outputs get the energy-equivalent range sqrt(min_j h_j R_j^2 / h_i)), clipped to
   [``sigma_min``, ``sigma_max``] (default [1, 1e4]: a round never scales the problem down, which would make its
   error larger than the one-shot error): the residual problem is scaled up to use the full output range. Rows whose
   scaled right-hand side is beyond the range are clamped to C_i = sum_j |G_ij| R_j (R_j for a bound: inside the
   box |e_j| <= R_j such a row cannot be active, so the clamp is a tightening that keeps it inactive);
5. solve: e_hat = inner.solve(residual).x; the round is ACCEPTED when the status is optimal (a backend that
   checks its own answer against an absolute ``check_tol``, the board's MCU check, is judged at the residual's
   scale: violation <= check_tol x sigma), e_hat is inside the
   range box (|e_hat_j| <= R_j) and no clamped row has a slack below ``guard`` x its clamp value (else the clamp
   may have cut the answer); then x_{k+1} = x_k + e_hat / sigma - u and eps_{k+1} = p x ranges / sigma. A rejected
   round leaves x_k as it is (the time is spent all the same).

Error model of the inner backend (the MODELLING ASSUMPTION of ``analog-model`` rounds): its error is a fixed
fraction ``p`` of the output RANGE, whatever the problem (``error_pct``, default from the inner backend: 3 sigma +
|bias| for :class:`~circuitqp.control.backends.AnalogModelBackend`, :data:`BOARD_ERROR_PCT` = 2 % (measured) for
the board, 5 % otherwise). The residual problem is scaled
to that range, so its absolute error is again about p x range and the correction's error is p x range / sigma: the
rounds contract by about 2 p (1 + margin) / fill per round for errors of the size the estimate assumes. For the
fixed board (``analog-circuit``) each round is a real board step: DAC update, transient from the previous state,
ADC read (through its public ``solve``; the codes do not change, ``pots_written`` = 0 in each round's info).

Timing: every extra round is charged by :class:`circuitqp.control.timing.TimingModel` (``refine_rounds``): DAC
write, settling window and ADC read once each, plus the residual arithmetic. See docs/mav_scenario.md.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.optimize import nnls

from circuitqp.control.backends import BackendResult, QPBackend, _dense
from circuitqp.control.qp_builder import FilterData
from circuitqp.refine import RefineError

DEFAULT_ERROR_PCT = 5.0
#: Prior one-shot error of the fixed board (analog-circuit), % of range: MEASURED, the largest mu_qp error of the
#: default board (seed 1) on the Fig. 5 ascent QPs of tests/control/test_rounds.py was 0.37 m/s^2 = 1.7 % of the
#: 22 m/s^2 z range (docs/mav_scenario.md).
BOARD_ERROR_PCT = 2.0


def check_rounds(rounds, option: str = "--rounds") -> int:
    """``rounds`` as an int >= 0; RefineError (an InputError, exit 2) naming ``option`` otherwise."""
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or int(rounds) < 0:
        raise RefineError(f"{option} {rounds!r}: must be an integer >= 0 (extra refinement rounds per step)")
    return int(rounds)


def inner_error_pct(inner) -> float:
    """Prior error of a backend's one-shot answer, % of its output range: 3 sigma + |bias| for an analog-model
    backend (from its covariance when it has one), :data:`BOARD_ERROR_PCT` for the board backend (it has a
    ``board``), :data:`DEFAULT_ERROR_PCT` otherwise."""
    sig = getattr(inner, "sigma_pct", None)
    if sig is None:
        return BOARD_ERROR_PCT if getattr(inner, "board", None) is not None else DEFAULT_ERROR_PCT
    bias = float(np.max(np.abs(getattr(inner, "bias_pct", 0.0)), initial=0.0))
    cov = getattr(inner, "cov", None)
    if cov is not None:
        rng = np.asarray(inner.ranges, float)
        sig = 100.0 * float(np.max(np.sqrt(np.clip(np.diag(cov), 0.0, None)) / rng))
    return 3.0 * float(sig) + bias


class RefinedBackend(QPBackend):
    """``inner`` backend + ``rounds`` extra refinement rounds per solve (module docstring).

    ranges (3,) or (n,) [units of the variables]: full output range of each variable (default ``inner.ranges``,
    or the board's ``cfg.ranges``); error_pct: prior one-shot error, % of range (default :func:`inner_error_pct`);
    margin: dual margin factor; fill: fraction of the half-range the predicted residual answer is scaled to;
    sigma_min/sigma_max: limits of the scale factor; guard: smallest slack of a clamped row, fraction of its clamp.
    ``info["rounds"]`` lists every extra round (sigma, accepted, status, latency_s, pots_written when the inner
    backend reports it); ``info["x_round0"]`` is the one-shot answer; the inner backend's other info entries are
    round 0's."""

    def __init__(self, inner: QPBackend, rounds: int = 0, ranges=None, error_pct: float | None = None,
                 margin: float = 2.0, fill: float = 0.7, sigma_min: float = 1.0, sigma_max: float = 1e4,
                 guard: float = 0.1):
        self.inner = inner
        self.rounds = check_rounds(rounds)
        self.name = inner.name
        self.latency_s = getattr(inner, "latency_s", 0.0)
        if ranges is None:
            ranges = getattr(inner, "ranges", None)
            if ranges is None and getattr(inner, "cfg", None) is not None:
                ranges = inner.cfg.ranges
        if ranges is None:
            raise RefineError(f"rounds: backend {inner.name!r} has no output ranges; pass ranges=")
        self.ranges = np.asarray(ranges, float).reshape(-1)
        if self.ranges.size < 1 or not np.all(np.isfinite(self.ranges)) or np.any(self.ranges <= 0):
            raise RefineError(f"rounds: ranges must be positive finite numbers, got {self.ranges.tolist()}")
        self.error_pct = inner_error_pct(inner) if error_pct is None else float(error_pct)
        for nm, v, lo, hi in (("error_pct", self.error_pct, 0.0, 100.0), ("margin", margin, 0.0, 1e3),
                              ("fill", fill, 0.0, 1.0), ("guard", guard, 0.0, 1.0)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise RefineError(f"rounds: {nm} = {v!r} must be in [{lo:g}, {hi:g}]")
        if not (0 < fill and 0 < sigma_min <= sigma_max and math.isfinite(sigma_max)):
            raise RefineError(f"rounds: need fill > 0 and 0 < sigma_min <= sigma_max < inf, got {fill}, "
                              f"{sigma_min}, {sigma_max}")
        self.margin, self.fill, self.sigma_min, self.sigma_max, self.guard = (float(margin), float(fill),
                                                                                float(sigma_min), float(sigma_max),
                                                                                float(guard))

    def describe(self) -> dict:
        d = dict(self.inner.describe())
        d["rounds"] = {"extra_rounds": self.rounds, "error_pct": self.error_pct, "margin": self.margin,
                       "fill": self.fill, "sigma_min": self.sigma_min, "sigma_max": self.sigma_max,
                       "ranges": self.ranges.tolist()}
        return d

    # ------------------------------------------------------------------------------------------------ helpers
    def _var_ranges(self, h: np.ndarray) -> np.ndarray:
        """Full range (n,) of every variable: the given ones, then energy-equivalent ranges from h."""
        n = h.size
        rg = np.empty(n)
        k = min(n, self.ranges.size)
        rg[:k] = self.ranges[:k]
        if k < n:
            e = float(np.min(h[:k] * rg[:k] ** 2))
            rg[k:] = np.sqrt(e / h[k:])
        return rg

    @staticmethod
    def _rows(A, b, lb, ub):
        """G (m, n), c (m,) and the index maps of the dynamic rows / upper / lower bounds with finite values."""
        n = lb.size
        ia = np.flatnonzero(np.isfinite(b))
        iu = np.flatnonzero(np.isfinite(ub))
        il = np.flatnonzero(np.isfinite(lb))
        I = np.eye(n)
        G = np.vstack([A[ia], I[iu], -I[il]]) if (ia.size + iu.size + il.size) else np.zeros((0, n))
        c = np.concatenate([b[ia], ub[iu], -lb[il]])
        return G, c, ia, iu, il

    def _multipliers(self, h, f, G, slack, x, eps):
        """lambda (m,) >= 0: NNLS fit of stationarity on the rows whose slack is within 3 x their error."""
        m = G.shape[0]
        lam = np.zeros(m)
        tau = 3.0 * (np.abs(G) @ eps)
        S = np.flatnonzero(slack <= tau)
        if S.size:
            sh = np.sqrt(h)
            M = G[S].T / sh[:, None]
            lam[S] = nnls(M, -(sh * x + f / sh))[0]
        return lam, S

    def _check_passes(self, info: dict, sigma: float) -> bool:
        """A backend that checks its answer itself (the board's MCU check: largest row violation ``violation``
        against ``check_tol``, absolute units) says "infeasible" for a residual round whose violation is below
        check_tol x sigma: at the residual's scale the same answer error is sigma times larger. Such a round
        passes (its violation in the original units is below check_tol)."""
        tol = getattr(self.inner, "check_tol", None)
        v = info.get("violation")
        return tol is not None and v is not None and math.isfinite(v) and v <= tol * sigma

    # ------------------------------------------------------------------------------------------------ solve
    def solve(self, qp) -> BackendResult:
        """Round 0 (the inner backend) + the extra rounds; see the module docstring. x (n,), latency_s = the sum
        of the inner solves' latencies [s]."""
        if self.rounds == 0:
            return self.inner.solve(qp)
        t0 = time.perf_counter()
        r0 = self.inner.solve(qp)
        if r0.info.get("status") != "optimal":
            return r0
        h, f, A, b, lb, ub = _dense(qp)
        h = np.asarray(h, float)
        f = np.zeros(h.size) if f is None else np.asarray(f, float)
        lb = np.asarray(lb, float)
        ub = np.asarray(ub, float)
        A = np.asarray(A, float).reshape(-1, h.size)
        b = np.asarray(b, float).reshape(-1)
        G, c, ia, iu, il = self._rows(A, b, lb, ub)
        na, nu = ia.size, iu.size
        rg = self._var_ranges(h)
        R = 0.5 * rg
        C = np.concatenate([np.abs(G[:na]) @ R, R[iu], R[il]])
        p = max(self.error_pct / 100.0, 1e-6)
        eps = p * rg
        x = np.asarray(r0.x, float).copy()
        hinv = 1.0 / h
        rown2 = np.maximum(np.sum(G * G, axis=1), 1e-300)
        log = []
        latency = float(r0.latency_s)
        for _ in range(self.rounds):
            slack = c - G @ x
            lam, S = self._multipliers(h, f, G, slack, x, eps)
            beta = self.margin * (np.abs(G) @ (h * eps)) / rown2
            lam_hat = np.maximum(lam - beta, 0.0)
            u = (h * x + f + G.T @ lam_hat) * hinv
            r = slack + G @ u
            # e* = H^-1 G' (lam_hat - lam*): predicted with lam* ~ lam, plus the iterate's error estimate
            e_pred = -hinv * (G.T @ (lam - lam_hat))
            s = float(np.max((np.abs(e_pred) + eps) / R))
            sigma = self.sigma_max if s <= self.fill / self.sigma_max else self.fill / s
            sigma = float(min(max(sigma, self.sigma_min), self.sigma_max))
            rs = sigma * r
            clamped = rs > C
            rs = np.where(clamped, C, rs)
            b2 = np.full(b.size, np.inf)
            b2[ia] = rs[:na]
            ub2 = np.full(h.size, np.inf)
            ub2[iu] = rs[na:na + nu]
            lb2 = np.full(h.size, -np.inf)
            lb2[il] = -rs[na + nu:]
            fd = FilterData(h=h.copy(), A=A.copy(), b=b2, lb=lb2, ub=ub2, mu_d=np.zeros(min(3, h.size)))
            rk = self.inner.solve(fd)
            latency += float(rk.latency_s)
            e_hat = np.asarray(rk.x, float)
            st = rk.info.get("status")
            if st == "infeasible" and self._check_passes(rk.info, sigma):
                st = "optimal (answer check at the residual's scale)"
            ok = st.startswith("optimal") if st else False
            ok = ok and e_hat.shape == x.shape and bool(np.all(np.isfinite(e_hat)))
            why = None if ok else f"status {st}"
            if ok and np.any(np.abs(e_hat) > R * (1 + 1e-9)):
                ok, why = False, "answer outside the output range"
            if ok and clamped.any():
                sl = C[clamped] - G[clamped] @ e_hat
                if np.any(sl < self.guard * C[clamped]):
                    ok, why = False, "a clamped row came within the guard"
            entry = {"sigma": sigma, "accepted": bool(ok), "status": st, "latency_s": float(rk.latency_s),
                     "clamped_rows": int(clamped.sum())}
            if why:
                entry["rejected"] = why
            if "pots_written" in rk.info:
                entry["pots_written"] = int(rk.info["pots_written"])
            log.append(entry)
            if ok:
                x = x + e_hat / sigma - u
                eps = p * rg / sigma
        info = dict(r0.info, rounds=log, rounds_accepted=sum(e["accepted"] for e in log), x_round0=np.asarray(r0.x),
                    wall_s=time.perf_counter() - t0)
        return BackendResult(x=x, latency_s=latency, info=info)


def with_rounds(backend: QPBackend, rounds: int, **kw) -> QPBackend:
    """``backend`` itself for ``rounds`` = 0 (today's behaviour, bit for bit), else :class:`RefinedBackend`."""
    k = check_rounds(rounds)
    return backend if k == 0 else RefinedBackend(backend, k, **kw)


__all__ = ["RefinedBackend", "with_rounds", "check_rounds", "inner_error_pct", "DEFAULT_ERROR_PCT", "BOARD_ERROR_PCT"]
