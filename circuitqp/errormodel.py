"""The error model of an analog QP solver as data: :class:`ErrorModel` (bias, gain, noise covariance, design-
parameter laws, settling-time quantiles) with its JSON file format (``save``/``load``).

Fitting it from Monte Carlo records is analysis (:mod:`circuitqp.analysis.errormodel`, which re-exports these
names); using it is control (``circuitqp.control.backends.AnalogModelBackend``). Keeping the data class here, in a
layer below both, lets control load a model without importing analysis (docs/architecture.md).

The closed-loop (structured) model of a board in the loop — error only where the exact output is active, a gain
there, a per-board gain/bias drawn once per flight, AR(1) residuals (:data:`TERMS`, :class:`ErrorSampler`) — is
fitted from closed-loop flight logs by :func:`fit_flight_error_model` (here, below control, so
``circuitqp.control.validate`` can fit it; re-exported by :mod:`circuitqp.analysis.errormodel`). Its terms live in
``ErrorModel.structure`` (file format version 2; version-1 files, without it, still load). docs/error_model.md.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from circuitqp.errors import InputError

FORMAT = "circuitqp.errormodel/2"
#: Older file formats :meth:`ErrorModel.from_json` still reads (version 1 has no ``structure``).
READABLE = ("circuitqp.errormodel/1", FORMAT)
#: Terms of the structured (closed-loop) model, in the order they were found to be needed
#: (docs/error_model.md): "state" = error only where the exact output is active, bias + gain * x_ref there;
#: "board" = per-board bias and gain drawn once per flight; "ar1" = AR(1) temporally correlated residual;
#: "sat" = the board's answer saturates at a per-board level (drawn once per flight with "board").
TERMS = ("state", "board", "ar1", "sat")
#: Band (output units) within which a board answer counts as "at" its saturation level when fitting.
SAT_BAND = 0.3


class ErrorModelError(InputError):
    """Too few samples to fit, mismatched outputs, or an unreadable error-model file."""


@dataclass
class ErrorModel:
    """bias (n,), gain (n,), cov (n, n) of the errors in output units; out_range (n,) (NaN where unbounded)."""

    bias: np.ndarray
    gain: np.ndarray
    cov: np.ndarray
    gain_identifiable: np.ndarray
    samples: int
    valid_fraction: float
    out_range: np.ndarray | None = None
    settling_time_s: dict | None = None
    provenance: dict = field(default_factory=dict)
    laws: dict = field(default_factory=dict)
    dynamic: dict | None = None
    structure: dict | None = None

    @property
    def n(self) -> int:
        return self.bias.size

    def mean_error(self, x_ref) -> np.ndarray:
        """Systematic error bias + gain * x_ref for x_ref (n,) or (m, n)."""
        return self.bias + self.gain * np.asarray(x_ref, float)

    def predict_rms(self, x_ref) -> dict:
        """Predicted RMS error over the operating points x_ref (m, n): per output (n,) and overall (scalar)."""
        X = np.atleast_2d(np.asarray(x_ref, float))
        if X.shape[1] != self.n:
            raise ErrorModelError(f"x_ref has {X.shape[1]} outputs, the model {self.n}")
        ms = (self.mean_error(X) ** 2).mean(axis=0) + np.diag(self.cov)
        return {"per_output": np.sqrt(ms), "overall": float(np.sqrt(ms.mean()))}

    def sample(self, x_ref, rng: np.random.Generator) -> np.ndarray:
        """A solver output for the exact solution x_ref (n,): x_ref + systematic error + correlated noise."""
        x_ref = np.asarray(x_ref, float)
        w = rng.multivariate_normal(np.zeros(self.n), self.cov, method="eigh")
        return x_ref + self.mean_error(x_ref) + w

    # -------------------------------------------------------------- design-parameter laws
    def predict_rms_at(self, param: str, value: float) -> dict:
        """Predicted RMS error at design parameter ``param`` = ``value`` (others as in the main sweep) from the fitted
        law (:func:`fit_law`): sqrt(bias_j(value)^2 + noise ms_j(value)) per output (n,) and overall (output
        units); ``noise`` is the noise standard deviation per output."""
        law = self._law(param)
        ms = _law_eval(law, value)
        b = law_bias(law, value)
        tot = b ** 2 + ms
        return {"per_output": np.sqrt(tot), "overall": float(np.sqrt(tot.mean())), "noise": np.sqrt(ms),
                "bias": b}

    def at(self, param: str, value: float) -> "ErrorModel":
        """The error model at ``param`` = ``value``: noise covariance scaled by s_j = sqrt(ms_j(value) /
        ms_j(main)) per output (same correlations), bias moved by the law's bias change bias_j(value) -
        bias_j(main) (interpolated between sweep points), gain unchanged."""
        law = self._law(param)
        ref = law.get("main_value")
        if ref is None:
            raise ErrorModelError(f"law {param!r} has no main-sweep value to scale from")
        with np.errstate(divide="ignore", invalid="ignore"):
            sc = np.sqrt(_law_eval(law, value) / _law_eval(law, ref))
        sc = np.where(np.isfinite(sc), sc, 1.0)
        D = np.diag(sc)
        bias = self.bias + law_bias(law, value) - law_bias(law, ref)
        return ErrorModel(bias, self.gain.copy(), D @ self.cov @ D, self.gain_identifiable, self.samples,
                          self.valid_fraction, self.out_range, self.settling_time_s,
                          {**self.provenance, "scaled_by": {param: value}}, self.laws, self.dynamic,
                          self.structure)

    def _law(self, param):
        if param not in self.laws:
            raise ErrorModelError(f"no law for design parameter {param!r}; fitted: {sorted(self.laws) or 'none'}")
        return self.laws[param]

    def backend_params(self, outputs=(0, 1, 2)) -> dict:
        """Arguments for ``circuitqp.control.backends.AnalogModelBackend`` from this model: ``ranges`` (output
        ranges), ``sigma_pct`` (RMS over ``outputs`` of the noise standard deviation in % of the range; the backend
        takes one number), ``bias_pct`` per output (% of range) and ``latency_s`` (settling-time p95, 0 if
        unknown)."""
        idx = list(outputs)
        if self.out_range is None or not np.all(np.isfinite(self.out_range[idx])):
            raise ErrorModelError(f"outputs {idx}: the model has no finite output range for them")
        r = self.out_range[idx]
        sd = np.sqrt(np.diag(self.cov)[idx])
        lat = (self.settling_time_s or {}).get("p95")
        return {"ranges": r.tolist(), "sigma_pct": float(np.sqrt(np.mean((sd / r * 100) ** 2))),
                "bias_pct": (self.bias[idx] / r * 100).tolist(), "latency_s": float(lat) if lat else 0.0}

    # -------------------------------------------------------------- JSON
    def to_json(self) -> dict:
        f = lambda a: None if a is None else [None if not np.isfinite(v) else float(v) for v in np.ravel(a)]
        return {"format": FORMAT, "outputs": self.n, "bias": f(self.bias), "gain": f(self.gain),
                "cov": np.asarray(self.cov, float).tolist(), "gain_identifiable": [bool(b) for b in
                                                                                   self.gain_identifiable],
                "samples": int(self.samples), "valid_fraction": float(self.valid_fraction),
                "out_range": f(self.out_range), "settling_time_s": self.settling_time_s,
                "laws": self.laws, "dynamic": self.dynamic, "analog_model_backend": self._backend_or_none(),
                "structure": self.structure, "provenance": self.provenance}

    def _backend_or_none(self):
        try:
            return self.backend_params(tuple(range(min(3, self.n))))
        except ErrorModelError:
            return None

    @classmethod
    def from_json(cls, d: dict) -> "ErrorModel":
        if d.get("format") not in READABLE:
            raise ErrorModelError(f"error-model file format {d.get('format')!r}: expected one of {READABLE}")
        try:
            nan = lambda a: None if a is None else np.array([np.nan if v is None else v for v in a], float)
            return cls(np.array(d["bias"], float), np.array(d["gain"], float), np.array(d["cov"], float),
                       np.array(d["gain_identifiable"], bool), int(d["samples"]), float(d["valid_fraction"]),
                       nan(d.get("out_range")), d.get("settling_time_s"), d.get("provenance", {}),
                       d.get("laws") or {}, d.get("dynamic"), _check_structure(d.get("structure"), int(d["outputs"])
                                                                              if "outputs" in d else len(d["bias"])))
        except (KeyError, TypeError, ValueError) as e:
            raise ErrorModelError(f"error-model file: bad or missing field ({e})") from None

    def save(self, path: str) -> None:
        """Write JSON atomically."""
        from circuitqp.fileio import atomic_write_many
        atomic_write_many({path: json.dumps(self.to_json(), indent=1) + "\n"})

    @classmethod
    def load(cls, path: str) -> "ErrorModel":
        if not os.path.exists(path):
            raise ErrorModelError(f"error-model file {path} does not exist")
        try:
            with open(path, encoding="utf-8") as fh:
                d = json.load(fh)
        except json.JSONDecodeError as e:
            raise ErrorModelError(f"error-model file {path}: not JSON ({e})") from None
        return cls.from_json(d)


    # -------------------------------------------------------------- structured (closed-loop) sampling
    def sampler(self, rng: np.random.Generator, terms=None) -> "ErrorSampler":
        """Per-flight error generator (:class:`ErrorSampler`) drawing from ``rng``. ``terms``: the structured terms
        switched on (subset of :data:`TERMS`; default all when the model has a ``structure``), or ``()`` / "iid"
        for the unstructured model (bias + gain x_ref + N(0, cov) iid per step, the version-1 behaviour)."""
        return ErrorSampler(self, rng, terms)


def _check_structure(st, n: int):
    """Validate a ``structure`` block read from JSON (None passes); raises ValueError on a bad shape."""
    if st is None:
        return None
    if not isinstance(st, dict):
        raise ValueError("structure must be an object")
    for k in ("bias", "gain", "board_bias_std", "board_gain_std", "board_corr", "phi", "inactive_bias",
              "inactive_std"):
        v = np.asarray(st[k], float)
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            raise ValueError(f"structure.{k} must be {n} finite numbers")
    C = np.asarray(st["cov"], float)
    if C.shape != (n, n) or not np.all(np.isfinite(C)):
        raise ValueError(f"structure.cov must be a finite {n}x{n} matrix")
    if np.any(np.abs(np.asarray(st["phi"], float)) >= 1):
        raise ValueError("structure.phi must be in (-1, 1)")
    return st


def _factor(C) -> np.ndarray:
    """F with F F^T = C for a symmetric positive semidefinite C (eigh; works for singular C)."""
    w, V = np.linalg.eigh(np.asarray(C, float))
    if w.size and w.min() < -1e-9 * max(w.max(), 1e-300):
        raise ErrorModelError(f"error model: covariance not positive semidefinite (eigenvalue {w.min():.3g})")
    return V * np.sqrt(np.clip(w, 0.0, None))


class ErrorSampler:
    """The error of one flight, step by step: ``draw(x_ref)`` -> e (n,) [output units] for the exact solution
    x_ref (n,) of this step's QP.

    Unstructured (``terms`` empty, or a model without ``structure``): e = bias + gain x_ref + F z, z ~ N(0, I)
    iid per step (F F^T = cov). Structured (``model.structure``, the closed-loop board model), per output j:

        active_j (|x_ref_j| > active_tol):  e_j = (bias_j + beta_j) + (gain_j + gamma_j) x_ref_j + r_j
        inactive:                           e_j = inactive_bias_j + inactive_std_j z_j

    beta, gamma: the board's bias and gain offsets, N(0, board_*_std^2) with correlation board_corr_j, drawn ONCE
    per flight with "board" (redrawn every step without it: same marginal, no persistence); r: residual with
    stationary covariance ``structure.cov``, AR(1) r_k = phi r_{k-1} + sqrt(1 - phi^2) F z_k with "ar1" (iid,
    phi = 0, without it); "state" off = the active formula on every step (no inactive branch); "sat": the answer
    x_ref + e is clipped to [lo_j, hi_j], the board's saturation levels (``structure.saturation``: mean and
    spread over boards; drawn once per flight with "board", every step without; +-inf where none was seen)."""

    def __init__(self, model: ErrorModel, rng: np.random.Generator, terms=None):
        st = model.structure
        if terms == "iid":
            terms = ()
        if terms is None:
            terms = TERMS if st is not None else ()
        terms = tuple(terms)
        bad = [t for t in terms if t not in TERMS]
        if bad:
            raise ErrorModelError(f"error-model terms {bad}: use a subset of {TERMS} (or 'iid')")
        if terms and st is None:
            raise ErrorModelError(f"error-model terms {list(terms)}: the model has no structured terms (fit it "
                                  "with circuitqp.analysis.errormodel.fit_flight_error_model)")
        self.model, self.rng, self.terms = model, rng, terms
        n = model.n
        if not terms:
            self._F = _factor(model.cov)
            return
        a = lambda k: np.asarray(st[k], float)
        self.bias, self.gain, self.phi = a("bias"), a("gain"), (a("phi") if "ar1" in terms else np.zeros(n))
        self.sb, self.sg, self.rho = a("board_bias_std"), a("board_gain_std"), a("board_corr")
        self.ib, self.isd = a("inactive_bias"), a("inactive_std")
        self.tol = float(st.get("active_tol", 1e-6))
        sat = st.get("saturation") if "sat" in terms else None
        self._sat = None
        if sat is not None:
            b = lambda k: np.array([np.nan if v is None else v for v in sat[k]], float)
            self._sat = (b("lo_mean"), b("lo_std"), b("hi_mean"), b("hi_std"))
        self._lohi = self._levels() if (self._sat is not None and "board" in terms) else None
        self._F = _factor(st["cov"])
        self._r = self._F @ rng.standard_normal(n)          # stationary start
        self._bg = self._board() if "board" in terms else None

    def _levels(self):
        lm, ls, hm, hs = self._sat
        n = self.model.n
        lo = lm + np.nan_to_num(ls) * self.rng.standard_normal(n)
        hi = hm + np.nan_to_num(hs) * self.rng.standard_normal(n)
        return np.where(np.isfinite(lo), lo, -np.inf), np.where(np.isfinite(hi), hi, np.inf)

    def _board(self):
        z1, z2 = self.rng.standard_normal(self.model.n), self.rng.standard_normal(self.model.n)
        return self.sb * z1, self.sg * (self.rho * z1 + np.sqrt(np.clip(1 - self.rho ** 2, 0, 1)) * z2)

    def draw(self, x_ref) -> np.ndarray:
        x = np.asarray(x_ref, float).reshape(-1)
        if not self.terms:
            return self.model.bias + self.model.gain * x + self._F @ self.rng.standard_normal(self.model.n)
        beta, gamma = self._bg if self._bg is not None else self._board()
        z = self.rng.standard_normal(self.model.n)
        self._r = self.phi * self._r + np.sqrt(1.0 - self.phi ** 2) * (self._F @ z)
        e = self.bias + beta + (self.gain + gamma) * x + self._r
        if "state" in self.terms:
            act = np.abs(x) > self.tol
            e = np.where(act, e, self.ib + self.isd * self.rng.standard_normal(self.model.n))
        if self._sat is not None:
            lo, hi = self._lohi if self._lohi is not None else self._levels()
            e = np.minimum(np.maximum(x + e, lo), hi) - x
        return e


# ------------------------------------------------------------------------------------------------ laws
#: Feature of a design parameter: the noise (centred error) mean square is modelled as ms_j = a_j + b_j * f(p)
#: (a_j: the noise the parameter does not cause, b_j: its sensitivity; both >= 0); the bias (mean error) per
#: output is interpolated linearly between the sweep points (held at the end values outside).
FEATURES = {
    "square": ("p**2", lambda p: np.asarray(p, float) ** 2),            # noise ~ tolerance, coupling C, ...
    "lsb": ("4**-p", lambda p: 4.0 ** (-np.asarray(p, float))),         # noise ~ LSB = 2**-bits
}


def _law_eval(law: dict, value) -> np.ndarray:
    f = FEATURES[law["feature"]][1]
    return np.asarray(law["a"], float) + np.asarray(law["b"], float) * f(value)


def law_bias(law: dict, value) -> np.ndarray:
    """Bias (n,) of a law at ``value``: linear interpolation of the per-point biases (zeros if none stored)."""
    if not law.get("bias"):
        return np.zeros(len(law["a"]))
    p = np.asarray(law["values"], float)
    B = np.asarray(law["bias"], float)
    o = np.argsort(p)
    return np.array([np.interp(value, p[o], B[o, j]) for j in range(B.shape[1])])


# ------------------------------------------------------------------------------------------------ closed loop
def _fit_saturation(fl, n, active_tol, band, min_steps) -> dict:
    """Per output j and side: a board saturates at lo (hi) when at least ``min_steps`` active steps ask for less
    (more) than lo - band (hi + band) while its answer is within ``band`` of lo (hi); lo/hi = its extreme answer.
    Returns {"lo_mean", "lo_std", "hi_mean", "hi_std" (n,) (None = not seen), "boards_lo", "boards_hi",
    "per_board": {seed: {j: (lo, hi)}}}."""
    lo_v = [[] for _ in range(n)]
    hi_v = [[] for _ in range(n)]
    per = {}
    for f in fl:
        E, X = np.asarray(f["err"], float), np.asarray(f["x_exact"], float)
        v = np.all(np.isfinite(E), axis=1)
        for j in range(n):
            act = v & (np.abs(X[:, j]) > active_tol)
            if not act.any():
                continue
            y, x = (X + E)[act, j], X[act, j]
            lo, hi = float(y.min()), float(y.max())
            at_lo = int(np.sum((np.abs(y - lo) <= band) & (x < lo - band)))
            at_hi = int(np.sum((np.abs(y - hi) <= band) & (x > hi + band)))
            got = [-np.inf, np.inf]
            if at_lo >= min_steps:
                lo_v[j].append(lo)
                got[0] = lo
            if at_hi >= min_steps:
                hi_v[j].append(hi)
                got[1] = hi
            if np.isfinite(got).any():
                per.setdefault(int(f["seed"]), {})[j] = tuple(got)
    m = lambda L: [float(np.mean(a)) if a else None for a in L]
    sd = lambda L: [float(np.std(a, ddof=1)) if len(a) > 1 else (0.0 if a else None) for a in L]
    return {"lo_mean": m(lo_v), "lo_std": sd(lo_v), "hi_mean": m(hi_v), "hi_std": sd(hi_v),
            "boards_lo": [len(a) for a in lo_v], "boards_hi": [len(a) for a in hi_v], "band": band,
            "min_steps": min_steps, "per_board": per}


def fit_flight_error_model(flights, out_range=None, active_tol: float = 1e-6, provenance: dict | None = None,
                           exclude=(), intercept: bool = False, sat_band: float = SAT_BAND,
                           sat_min_steps: int = 10) -> ErrorModel:
    """Structured error model of a board in the loop (:attr:`ErrorModel.structure`, sampled by
    :class:`circuitqp.errormodel.ErrorSampler`) from closed-loop flights: each flight a dict with ``seed`` (the
    board), ``err`` (M, n) = board answer - exact answer of the same QP per control step (NaN = step not used)
    and ``x_exact`` (M, n) (:func:`circuitqp.control.validate.fly_circuit`); flights whose seed is in ``exclude``
    are left out (leave-one-out validation). Per output j, on the steps where x_exact_j is active (|x| >
    ``active_tol``):

    * per board i the least-squares gain through the origin e = g_i x (default; the board's error vanishes with
      its answer), or with ``intercept`` the line e = b_i + g_i x (b_i = the mean error with < 3 steps or no
      spread in x); ``bias``/``gain`` = their means over boards, ``board_bias_std``/``board_gain_std``/
      ``board_corr`` their spread (ddof = 1; 0 with one board);
    * residuals of the per-board fits: stationary covariance ``cov`` (n x n: mean square per output on the
      diagonal, cross terms over the steps where two outputs are active together) and the lag-1 autocorrelation
      ``phi`` over consecutive residuals (clipped to [0, 0.999]);
    * inactive steps: ``inactive_bias``/``inactive_std``;
    * ``saturation`` (:func:`_fit_saturation`): per output the level at which boards' answers stop following
      x_exact (mean and spread over the boards that showed it); the steps it explains (x_exact beyond the level
      - ``sat_band``) are left out of the gain and residual fits.

    The top-level bias / gain (0) / cov of the returned model are the unstructured (iid) fit of ALL valid steps,
    so a version-1 reader or ``terms="iid"`` gets the plain per-step model of the same data."""
    fl = [f for f in flights if f["seed"] not in set(exclude)]
    if not fl:
        raise ErrorModelError("fit_flight_error_model: no flights left to fit")
    n = np.asarray(fl[0]["err"]).shape[1]
    sat = _fit_saturation(fl, n, active_tol, sat_band, sat_min_steps)
    ident = np.zeros(n, bool)
    allE = np.vstack([np.asarray(f["err"], float) for f in fl])
    ok = np.all(np.isfinite(allE), axis=1)
    if ok.sum() < 3:
        raise ErrorModelError(f"fit_flight_error_model: {int(ok.sum())} valid steps, need >= 3")
    bias_all = allE[ok].mean(axis=0)
    cov_all = np.cov(allE[ok].T, ddof=1).reshape(n, n)
    B = [[] for _ in range(n)]
    G = [[] for _ in range(n)]
    res_series = []            # per flight (M, n) residual, NaN where not active/valid
    ina = [[] for _ in range(n)]
    for f in fl:
        E, X = np.asarray(f["err"], float), np.asarray(f["x_exact"], float)
        v = np.all(np.isfinite(E), axis=1)
        R = np.full(E.shape, np.nan)
        for j in range(n):
            act = v & (np.abs(X[:, j]) > active_tol)
            ina[j].append(E[v & ~act, j])
            lv = sat["per_board"].get(int(f["seed"]), {}).get(j)
            if lv is not None:           # steps the saturation explains are left to it, not to the line
                lo, hi = lv
                act = act & (X[:, j] > lo + sat_band) & (X[:, j] < hi - sat_band)
            e, x = E[act, j], X[act, j]
            if e.size == 0:
                continue
            if intercept and e.size >= 3 and x.std() > 1e-9 * (1 + abs(x.mean())):
                A = np.column_stack([np.ones(e.size), x])
                (b, g), *_ = np.linalg.lstsq(A, e, rcond=None)
                ident[j] = True
            elif not intercept and np.sum(x ** 2) > 0:
                b, g = 0.0, float(np.sum(e * x) / np.sum(x ** 2))
                ident[j] = True
            else:
                b, g = float(e.mean()), 0.0
            B[j].append(b)
            G[j].append(g)
            R[act, j] = e - b - g * x
        res_series.append(R)
    st = {k: np.zeros(n) for k in ("bias", "gain", "board_bias_std", "board_gain_std", "board_corr", "phi",
                                   "inactive_bias", "inactive_std")}
    cov = np.zeros((n, n))
    boards = np.zeros(n, int)
    steps = np.zeros(n, int)
    for j in range(n):
        b, g = np.array(B[j]), np.array(G[j])
        boards[j] = b.size
        if b.size:
            st["bias"][j], st["gain"][j] = b.mean(), g.mean()
        if b.size > 1:
            st["board_bias_std"][j], st["board_gain_std"][j] = b.std(ddof=1), g.std(ddof=1)
            if b.std() > 0 and g.std() > 0:
                st["board_corr"][j] = float(np.corrcoef(b, g)[0, 1])
        e = np.concatenate(ina[j]) if ina[j] else np.zeros(0)
        if e.size:
            st["inactive_bias"][j] = e.mean()
            st["inactive_std"][j] = e.std(ddof=1) if e.size > 1 else 0.0
        r = np.concatenate([R[:, j] for R in res_series])
        r = r[np.isfinite(r)]
        steps[j] = r.size
        if r.size > 1:
            cov[j, j] = float(np.mean(r ** 2))
        num = den_a = den_b = 0.0
        for R in res_series:
            a_, b_ = R[:-1, j], R[1:, j]
            m = np.isfinite(a_) & np.isfinite(b_)
            num += float(np.sum(a_[m] * b_[m]))
            den_a += float(np.sum(a_[m] ** 2))
            den_b += float(np.sum(b_[m] ** 2))
        if den_a > 0 and den_b > 0:
            st["phi"][j] = float(np.clip(num / np.sqrt(den_a * den_b), 0.0, 0.999))
    for j in range(n):                      # residual correlations where two outputs are active together
        for l in range(j + 1, n):
            rj = np.concatenate([R[:, j] for R in res_series])
            rl = np.concatenate([R[:, l] for R in res_series])
            m = np.isfinite(rj) & np.isfinite(rl)
            if m.sum() > 2 and cov[j, j] > 0 and cov[l, l] > 0:
                c = float(np.mean(rj[m] * rl[m]))
                lim = np.sqrt(cov[j, j] * cov[l, l])
                cov[j, l] = cov[l, j] = float(np.clip(c, -lim, lim))
    w, V = np.linalg.eigh(cov)                # keep it positive semidefinite
    cov = (V * np.clip(w, 0, None)) @ V.T
    structure = {k: v.tolist() for k, v in st.items()}
    structure["saturation"] = {k: v for k, v in sat.items() if k != "per_board"}
    structure.update(cov=cov.tolist(), active_tol=float(active_tol), intercept=bool(intercept),
                     boards_per_output=boards.tolist(),
                     active_steps_per_output=steps.tolist(), flights=len(fl),
                     board_seeds=[int(f["seed"]) for f in fl],
                     terms="state: active-only bias + gain x; board: per-flight bias/gain; ar1: residual AR(1)")
    prov = dict(provenance or {})
    prov.setdefault("source", "closed-loop flights (circuitqp.control.validate.fly_circuit)")
    rng = None if out_range is None else np.asarray(out_range, float)
    return ErrorModel(bias_all, np.zeros(n), cov_all, ident, int(ok.sum()), float(ok.mean()), rng, None, prov,
                      {}, None, structure)
