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

The per-active-set model (:data:`SET_TERMS`, :class:`SetSampler`, ``structure["kind"] == "sets"``) is fitted by
:func:`fit_set_error_model` from calibration boards' answers to a QP sequence (not from flights): per active set of
the exact answer (:func:`active_key`) an affine map from the exact answer and its multipliers to the error of all
four variables (mu_qp and delta), each calibration board's own map kept so a flight draws a board with their
covariance, the board's ADC readout grid, and an AR(1) residual.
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
        for the unstructured model (bias + gain x_ref + N(0, cov) iid per step, the version-1 behaviour). A
        per-active-set model (``structure["kind"] == "sets"``) gives a :class:`SetSampler` (terms: "set" plus a
        subset of :data:`SET_TERMS`, default all)."""
        if (self.structure or {}).get("kind") == "sets" and terms not in ("iid", ()):
            return SetSampler(self, rng, terms)
        return ErrorSampler(self, rng, terms)


def _check_structure(st, n: int):
    """Validate a ``structure`` block read from JSON (None passes); raises ValueError on a bad shape."""
    if st is None:
        return None
    if not isinstance(st, dict):
        raise ValueError("structure must be an object")
    if st.get("kind") == "sets":
        return _check_sets(st)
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


def _check_sets(st):
    """Validate a per-active-set ``structure`` (:func:`fit_set_error_model`); raises ValueError on a bad shape."""
    sets = st.get("sets")
    if not isinstance(sets, dict) or not sets:
        raise ValueError("structure.sets must be a non-empty object")
    nf = int(st.get("n_features", 0))
    for k, v in sets.items():
        for f, shape in (("J", (SET_VARS, SET_VARS + nf + 1)), ("J_std", (SET_VARS, SET_VARS + nf + 1)),
                         ("res_std", (SET_VARS,))):
            a = np.asarray(v[f], float)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"structure.sets[{k!r}].{f} must be a finite array of shape {shape}")
    phi = np.asarray(st["phi"], float)
    if phi.shape != (SET_VARS,) or np.any(~np.isfinite(phi)) or np.any(np.abs(phi) >= 1):
        raise ValueError(f"structure.phi must be {SET_VARS} numbers in (-1, 1)")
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
        if st is not None and st.get("kind") == "sets":
            st = None                                   # the per-active-set maps are SetSampler's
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


# ------------------------------------------------------------------------------------------------ per active set
#: Terms of the per-active-set model (:func:`fit_set_error_model`, fitted from boards' DC answers to a QP sequence,
#: not from closed-loop flights): "set" = the error of all 4 QP variables (mu_qp and delta) is an affine map of the
#: exact answer, one map per active set of the exact QP (:func:`active_key`); with "board" the map's coefficients
#: are the board's own (drawn once per flight from their spread over the calibration boards), with "ar1" an
#: AR(1) residual with each set's residual spread is added, with "adc" the answer is rounded to the board's ADC
#: readout grid (``structure["adc_step"]``: the board reads every output as a difference of two ADC nets, so its
#: answers are multiples of lsb / (2 k_j); an error below half a step vanishes, as on the board).
SET_TERMS = ("set", "board", "adc", "ar1")
#: Variables of the per-active-set map: mu_qp (3) and delta.
SET_VARS = 4
#: Active-set key of a step with no active row and no active bound: the board's answer is exactly 0 there.
INACTIVE_KEY = "-----"
#: Key of the pooled map used for an active set the calibration data did not contain.
POOLED_KEY = "*"


def active_key(A, b, lb, ub, x, tol: float = 1e-6) -> str:
    """Active set of the exact answer x (4,) of the MAV QP (rows A (K+1, 4) x <= b: K CBF rows then the CLF row;
    bounds lb/ub (4,)) as a 5-character key: "B" if any CBF row is active, "L" if the CLF row is, then per mu_qp
    output j = 0..2 "u"/"l" at its upper/lower bound, "-" otherwise (e.g. "BL--l"). Activity: within ``tol``
    * (1 + |rhs|)."""
    A = np.asarray(A, float)
    b = np.asarray(b, float)
    x = np.asarray(x, float)
    s = A @ x - b
    sc = tol * (1.0 + np.abs(b))
    K = A.shape[0] - 1
    cbf = bool(np.any(s[:K] > -sc[:K])) if K > 0 else False
    clf = bool(s[K] > -sc[K])
    box = ""
    for j in range(3):
        if np.isfinite(ub[j]) and x[j] >= ub[j] - tol * (1 + abs(ub[j])):
            box += "u"
        elif np.isfinite(lb[j]) and x[j] <= lb[j] + tol * (1 + abs(lb[j])):
            box += "l"
        else:
            box += "-"
    return ("B" if cbf else "-") + ("L" if clf else "-") + box


def _set_fit_one(E, X, min_steps):
    """Least-squares affine map E (M, 4) ~ [X (M, F), 1] @ J.T per board: J (4, F + 1); regressors without spread
    in this board's steps are left out (coefficient 0); fewer than ``min_steps`` steps: the mean error only."""
    m = E.shape[0]
    J = np.zeros((SET_VARS, X.shape[1] + 1))
    if m == 0:
        return J
    if m < min_steps:
        J[:, -1] = E.mean(axis=0)
        return J
    use = [l for l in range(X.shape[1]) if X[:, l].std() > 1e-9 * (1.0 + np.abs(X[:, l]).mean())]
    D = np.column_stack([X[:, use], np.ones(m)])
    coef, *_ = np.linalg.lstsq(D, E, rcond=None)          # (len(use) + 1, 4)
    for i, l in enumerate(use):
        J[:, l] = coef[i]
    J[:, -1] = coef[-1]
    return J


def fit_set_error_model(replays, out_range=None, provenance: dict | None = None, min_steps: int = 8,
                        min_boards: int = 2, adc_step=None) -> ErrorModel:
    """Per-active-set error model (``structure["sets"]``, terms :data:`SET_TERMS`) from boards' answers to a QP
    sequence: each replay a dict with ``seed`` (the board), ``err`` (M, 4) = board answer - exact answer of all 4
    variables (NaN rows = exact QP infeasible), ``x_exact`` (M, 4), optional ``features`` (M, F) (the exact
    answer's multipliers; NaN read as 0) and ``keys`` (M,) the exact answer's :func:`active_key`
    (:func:`circuitqp.control.validate.replay_board`). Per active set (key) and board: the affine map
    e = J [x_exact; features; 1] (J: 4 x (4 + F + 1)) by least squares (:func:`_set_fit_one`); ``sets[key]``: ``J`` (4 x 5, mean over
    the boards that visited the set), ``J_std`` (their spread, ddof 1), ``res_std`` (4,) the residual spread
    after each board's own map, ``steps``, ``boards``; a set seen on fewer than ``min_boards`` boards gets no
    spread. ``phi`` (4,): lag-1 autocorrelation of the residuals over consecutive active steps (clipped to
    [0, 0.999]). ``adc_step`` (4,): the board's readout grid per variable (units of the variable; the "adc"
    term), None = no grid. A pooled map over all active steps (key :data:`POOLED_KEY`) serves sets not seen. The top-level
    bias / cov are the iid fit of the 3 mu_qp errors (the version-1 view of the same data)."""
    fl = list(replays)
    if not fl:
        raise ErrorModelError("fit_set_error_model: no replays to fit")
    per_key = {}                     # key -> list of (seed, E, X)
    res_key = {}
    allE = []
    nf = None
    for f in fl:
        E, X = np.asarray(f["err"], float), _regressors(f)
        if nf is None:
            nf = X.shape[1] - SET_VARS
        elif X.shape[1] - SET_VARS != nf:
            raise ErrorModelError("fit_set_error_model: replays with different feature counts")
        keys = np.asarray(f["keys"]).astype(str)
        if E.shape[1] != SET_VARS or X.shape[0] != E.shape[0] or keys.shape != (E.shape[0],):
            raise ErrorModelError(f"fit_set_error_model: replay of board {f.get('seed')}: err and x_exact must be "
                                  f"(M, {SET_VARS}) and keys (M,)")
        v = np.all(np.isfinite(E), axis=1)
        allE.append(E[v, :3])
        for k in np.unique(keys[v]):
            m = v & (keys == k)
            per_key.setdefault(str(k), []).append((int(f["seed"]), E[m], X[m]))
        act = v & (keys != INACTIVE_KEY) & np.any(np.abs(X[:, :SET_VARS]) > 0, axis=1)
        if act.any():
            per_key.setdefault(POOLED_KEY, []).append((int(f["seed"]), E[act], X[act]))
    allE = np.vstack(allE) if allE else np.zeros((0, 3))
    if allE.shape[0] < 3:
        raise ErrorModelError(f"fit_set_error_model: {allE.shape[0]} valid steps, need >= 3")
    sets = {}
    fits = {}                        # (seed, key) -> J
    seeds_all = [int(f["seed"]) for f in fl]
    for k, items in per_key.items():
        Js, R = [], []
        for seed, E, X in items:
            J = _set_fit_one(E, X, min_steps)
            fits[(seed, k)] = J
            Js.append(J)
            R.append(E - np.column_stack([X, np.ones(E.shape[0])]) @ J.T)
        Js = np.array(Js)
        R = np.vstack(R)
        steps = int(R.shape[0])
        spread = len(Js) >= min_boards
        mean = Js.mean(axis=0)
        # each board's deviation from the mean map, by board (zeros for a board that never visited the set): the
        # per-board draw combines them, so the coefficients keep their correlations within and across sets
        dev = {str(sd_): ((J - mean) if spread else np.zeros_like(J)).tolist()
               for (sd_, _, _), J in zip(items, Js)}
        sets[k] = {"J": mean.tolist(),
                   "J_std": (Js.std(axis=0, ddof=1) if spread else np.zeros_like(Js[0])).tolist(),
                   "J_dev": dev, "res_std": np.sqrt(np.mean(R ** 2, axis=0)).tolist(), "steps": steps,
                   "boards": len(Js)}
    # AR(1) of the residual (after each board's own map) over consecutive active steps of one replay
    num = np.zeros(SET_VARS)
    da = np.zeros(SET_VARS)
    db = np.zeros(SET_VARS)
    for f in fl:
        E, X = np.asarray(f["err"], float), _regressors(f)
        keys = np.asarray(f["keys"]).astype(str)
        R = np.full(E.shape, np.nan)
        for i in range(E.shape[0]):
            if keys[i] == INACTIVE_KEY or not np.all(np.isfinite(E[i])):
                continue
            J = fits.get((int(f["seed"]), str(keys[i])))
            if J is None:
                continue
            sd = np.asarray(sets[str(keys[i])]["res_std"])
            R[i] = np.where(sd > 0, (E[i] - J @ np.r_[X[i], 1.0]) / np.where(sd > 0, sd, 1.0), np.nan)
        a_, b_ = R[:-1], R[1:]
        m = np.isfinite(a_) & np.isfinite(b_)
        num += np.where(m, a_ * b_, 0).sum(axis=0)
        da += np.where(m, a_ ** 2, 0).sum(axis=0)
        db += np.where(m, b_ ** 2, 0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = np.where((da > 0) & (db > 0), num / np.sqrt(da * db), 0.0)
    phi = np.clip(np.nan_to_num(phi), 0.0, 0.999)
    if adc_step is not None:
        adc_step = np.asarray(adc_step, float).reshape(-1)
        if adc_step.shape != (SET_VARS,) or not np.all(np.isfinite(adc_step)) or np.any(adc_step < 0):
            raise ErrorModelError(f"fit_set_error_model: adc_step must be {SET_VARS} numbers >= 0")
    structure = {"kind": "sets", "sets": sets, "phi": phi.tolist(), "n_features": int(nf),
                 "adc_step": None if adc_step is None else adc_step.tolist(), "dev_boards": [str(s_) for s_ in seeds_all], "vars": ["mu_qp_x", "mu_qp_y", "mu_qp_z", "delta"],
                 "board_seeds": [int(f["seed"]) for f in fl], "flights": len(fl), "min_steps": int(min_steps),
                 "terms": "set: per-active-set affine map of the exact answer (4 variables); board: the board's "
                          "own map drawn once per flight; ar1: AR(1) residual of each set's spread"}
    n = 3
    prov = dict(provenance or {})
    prov.setdefault("source", "boards' answers to the reference QP sequence (circuitqp.control.validate."
                              "replay_board)")
    cov_all = np.cov(allE.T, ddof=1).reshape(n, n)
    rng = None if out_range is None else np.asarray(out_range, float)
    return ErrorModel(allE.mean(axis=0), np.zeros(n), cov_all, np.zeros(n, bool), int(allE.shape[0]), 1.0, rng,
                      None, prov, {}, None, structure)


def _regressors(f) -> np.ndarray:
    """[x_exact (M, 4), features (M, F)] of a replay (features: the exact answer's multipliers, optional)."""
    X = np.asarray(f["x_exact"], float)
    F = f.get("features")
    if F is None:
        return X
    F = np.nan_to_num(np.asarray(F, float))
    return np.column_stack([X, F])


class SetSampler:
    """Per-flight error of the per-active-set model (``model.structure["kind"] == "sets"``): ``draw4(x (4,),
    key)`` -> e (4,) for the exact answer x of this step's QP and its :func:`active_key`:

        e = J_key x_ext + s_key * u,   x_ext = [x; 1]

    J_key = mean_key + sum_b w_b (J_b,key - mean_key) over the calibration boards b (their own maps; a board that
    never visited the set adds 0), w ~ N(0, I / (B - 1)) drawn once per flight with "board" (every step without):
    a Gaussian board with the boards' covariance of all coefficients of all sets; u: AR(1) with ``phi`` (iid without "ar1"), unit variance,
    only with "ar1" (s = 0 without). The inactive set gives exactly 0 (both nets of each output read the same
    ADC code); an unseen set uses the pooled map."""

    def __init__(self, model: ErrorModel, rng: np.random.Generator, terms=None):
        st = model.structure or {}
        if st.get("kind") != "sets":
            raise ErrorModelError("error-model terms 'set': the model has no per-active-set maps (fit it with "
                                  "circuitqp.errormodel.fit_set_error_model)")
        terms = tuple(SET_TERMS if terms is None else terms)
        bad = [t for t in terms if t not in SET_TERMS]
        if bad or "set" not in terms:
            raise ErrorModelError(f"error-model terms {list(terms)}: a per-active-set model takes 'set' plus a "
                                  f"subset of {SET_TERMS[1:]}")
        self.model, self.rng, self.terms = model, rng, terms
        self._boards = list(st.get("dev_boards") or [])
        nb = len(self._boards)
        self._sets = {}
        for k, v in st["sets"].items():
            D = np.zeros((nb,) + np.asarray(v["J"]).shape)
            for i, bd in enumerate(self._boards):
                if bd in (v.get("J_dev") or {}):
                    D[i] = np.asarray(v["J_dev"][bd], float)
            self._sets[k] = (np.asarray(v["J"], float), D, np.asarray(v["res_std"], float))
        self.phi = np.asarray(st["phi"], float) if "ar1" in terms else np.zeros(SET_VARS)
        self._w = self._weights() if "board" in terms else None
        step = st.get("adc_step") if "adc" in terms else None
        self._step = None if step is None else np.asarray(step, float)
        self._u = rng.standard_normal(SET_VARS)

    def _weights(self):
        """w (B,) ~ N(0, I / (B - 1)): the board's map = mean + sum_b w_b (J_b - mean), a Gaussian draw with the
        calibration boards' covariance of all map coefficients (within and across sets)."""
        nb = len(self._boards)
        return self.rng.standard_normal(nb) / np.sqrt(max(nb - 1, 1)) if nb else np.zeros(0)

    def _map(self, key):
        if key not in self._sets:
            key = POOLED_KEY if POOLED_KEY in self._sets else None
        if key is None:
            return None, None
        J, D, sd = self._sets[key]
        w = self._w if self._w is not None else self._weights()
        return (J + np.tensordot(w, D, axes=1)) if w.size else J, sd

    def draw4(self, x, key: str, features=None) -> np.ndarray:
        """Error (4,) of [mu_qp, delta] for the exact answer x (4,), its active-set ``key`` and ``features`` (F,):
        the exact answer's multipliers when the model was fitted with them (``structure["n_features"]``)."""
        x = np.asarray(x, float).reshape(-1)[:SET_VARS]
        nf = int(self.model.structure.get("n_features", 0))
        if nf:
            fe = np.zeros(nf) if features is None else np.nan_to_num(np.asarray(features, float).reshape(-1))
            if fe.size != nf:
                raise ErrorModelError(f"per-active-set model: {fe.size} features given, the model has {nf}")
            x = np.r_[x, fe]
        z = self.rng.standard_normal(SET_VARS)
        self._u = self.phi * self._u + np.sqrt(1.0 - self.phi ** 2) * z
        if key == INACTIVE_KEY:
            return np.zeros(SET_VARS)
        J, sd = self._map(key)
        if J is None:
            return np.zeros(SET_VARS)
        e = J @ np.r_[x, 1.0]
        if "ar1" in self.terms:
            e = e + sd * self._u
        if self._step is not None:
            x4 = x[:SET_VARS]
            q = np.where(self._step > 0, np.round((x4 + e) / np.where(self._step > 0, self._step, 1.0)) * self._step,
                         x4 + e)
            e = q - x4
        return e
