"""Error model of an analog QP solver, fitted from Monte Carlo records (:mod:`circuitqp.analysis.montecarlo`).

Per QP output j (units of x_j) the measured error is modelled as

    e_j = x_j - x_ref_j = bias_j + gain_j * x_ref_j + w_j,      w ~ N(0, cov)   (cov: n x n over the outputs)

fitted by least squares on the successful samples; gain_j is only identifiable when x_ref_j spreads over the
samples (a sweep with ``input_spread`` > 0), otherwise it is 0 and ``gain_identifiable[j]`` is False. Settling-time
quantiles (s, the latency) are stored when records carry a dynamic evaluation (:func:`latency`). Design-parameter
laws (``laws``: noise mean square per output ms_j(p) = a_j + b_j f(p), f(p) = p^2 for a tolerance or a
capacitance, 4^-p for a bit count, plus the bias interpolated between sweep points; :func:`fit_law`, :func:`validate_law`) make the model a function of the
design: ``model.predict_rms_at("tol_pct", 0.5)``, ``model.at("tol_pct", 0.5)`` (bias, gain and noise scaled).
``model.backend_params()`` gives the arguments of ``circuitqp.control.backends.AnalogModelBackend``. ``valid_fraction`` is the share of samples with a
DC operating point. The JSON file carries the provenance (sweep configuration, hash, sample indices, library).

    model = fit_error_model(train_records, provenance=header)
    model.save("errmodel.json");  model = ErrorModel.load("errmodel.json")
    report = validate(model, test_records)    # predicted vs measured RMS on held-out samples
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from circuitqp.errors import InputError

FORMAT = "circuitqp.errormodel/1"


class ErrorModelError(InputError):
    """Too few samples to fit, mismatched outputs, or an unreadable error-model file."""


def _arrays(records) -> tuple:
    ok = [r for r in records if r.get("ok")]
    if not ok:
        raise ErrorModelError("no successful samples to fit or validate an error model")
    E = np.array([r["err"] for r in ok], float)
    X = np.array([r["x_ref"] for r in ok], float)
    return E, X, ok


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
                          {**self.provenance, "scaled_by": {param: value}}, self.laws, self.dynamic)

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
                "provenance": self.provenance}

    def _backend_or_none(self):
        try:
            return self.backend_params(tuple(range(min(3, self.n))))
        except ErrorModelError:
            return None

    @classmethod
    def from_json(cls, d: dict) -> "ErrorModel":
        if d.get("format") != FORMAT:
            raise ErrorModelError(f"error-model file format {d.get('format')!r}: expected {FORMAT!r}")
        try:
            nan = lambda a: None if a is None else np.array([np.nan if v is None else v for v in a], float)
            return cls(np.array(d["bias"], float), np.array(d["gain"], float), np.array(d["cov"], float),
                       np.array(d["gain_identifiable"], bool), int(d["samples"]), float(d["valid_fraction"]),
                       nan(d.get("out_range")), d.get("settling_time_s"), d.get("provenance", {}),
                       d.get("laws") or {}, d.get("dynamic"))
        except (KeyError, TypeError, ValueError) as e:
            raise ErrorModelError(f"error-model file: bad or missing field ({e})") from None

    def save(self, path: str) -> None:
        """Write JSON atomically."""
        from circuitqp.netlist.ir import atomic_write_many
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


def fit_error_model(records, provenance: dict | None = None, out_range=None) -> ErrorModel:
    """Fit bias, gain and noise covariance per output from sample records (successful ones; >= 3 needed)."""
    records = list(records)
    E, X, ok = _arrays(records)
    m, n = E.shape
    if m < 3:
        raise ErrorModelError(f"{m} successful samples: need at least 3 to fit an error model")
    bias, gain = np.zeros(n), np.zeros(n)
    ident = np.zeros(n, bool)
    R = np.empty_like(E)
    for j in range(n):
        xs = X[:, j]
        if xs.std() > 1e-9 * (1.0 + abs(xs.mean())) and m >= 4:
            A = np.column_stack([np.ones(m), xs])
            coef, *_ = np.linalg.lstsq(A, E[:, j], rcond=None)
            bias[j], gain[j] = coef
            ident[j] = True
        else:
            bias[j] = E[:, j].mean()
        R[:, j] = E[:, j] - bias[j] - gain[j] * xs
    dof = max(m - 1 - int(ident.any()), 1)
    cov = R.T @ R / dof
    settle = latency(records)
    prov = dict(provenance or {})
    prov.setdefault("fitted_indices", [int(r["index"]) for r in ok])
    if out_range is None and isinstance(prov.get("config"), dict):
        out_range = prov["config"].get("out_range")
    rng = None if out_range is None else np.array([np.nan if v is None else v for v in out_range], float)
    return ErrorModel(bias, gain, cov, ident, m, m / max(len(records), 1), rng, settle, prov)


def measured_rms(records) -> dict:
    """Measured RMS error of the successful records: per output (n,) and overall."""
    E, _, _ = _arrays(records)
    ms = (E ** 2).mean(axis=0)
    return {"per_output": np.sqrt(ms), "overall": float(np.sqrt(ms.mean()))}


def split(records, holdout: float = 0.3, seed: int = 0) -> tuple:
    """(train, test) by a seeded permutation of the sample indices; ``holdout`` fraction in (0, 1)."""
    if not 0 < holdout < 1:
        raise ErrorModelError(f"holdout {holdout!r} must be a fraction in (0, 1)")
    recs = sorted(records, key=lambda r: r["index"])
    perm = np.random.default_rng(seed).permutation(len(recs))
    k = int(round(holdout * len(recs)))
    test_ix = set(perm[:k].tolist())
    return ([r for i, r in enumerate(recs) if i not in test_ix], [r for i, r in enumerate(recs) if i in test_ix])


def validate(model: ErrorModel, test_records) -> dict:
    """Predicted (at the test samples' x_ref) vs measured RMS error on held-out records: overall and per output,
    ``rel_diff`` = |predicted - measured| / measured, and the same in % of the output range where bounded."""
    E, X, ok = _arrays(list(test_records))
    if E.shape[1] != model.n:
        raise ErrorModelError(f"test records have {E.shape[1]} outputs, the model {model.n}")
    pred = model.predict_rms(X)
    meas = measured_rms(ok)
    out = {"samples": len(ok), "predicted_rms": pred["overall"], "measured_rms": meas["overall"],
           "rel_diff": abs(pred["overall"] - meas["overall"]) / max(meas["overall"], 1e-300),
           "per_output": {"predicted": pred["per_output"].tolist(), "measured": meas["per_output"].tolist()}}
    if model.out_range is not None:
        r = model.out_range
        fin = np.isfinite(r) & (r > 0)
        if fin.any():
            out["measured_rms_pct_range"] = float(np.sqrt(np.mean((meas["per_output"][fin] / r[fin]) ** 2)) * 100)
            out["predicted_rms_pct_range"] = float(np.sqrt(np.mean((pred["per_output"][fin] / r[fin]) ** 2)) * 100)
    return out


# ------------------------------------------------------------------------------------------------ latency
def latency(records) -> dict | None:
    """Settling-time quantiles (s) over the records with a dynamic evaluation (``"dynamic": True``): median,
    p95, max over the settled ones, ``count`` settled, ``not_settled`` (stable but outside the band at the end of
    the run), ``unstable``, ``failed``, ``evaluated``; None when no record has a dynamic evaluation."""
    dyn = [r for r in records if r.get("dynamic")]
    if not dyn:
        return None
    st = np.array([r["settling_time_s"] for r in dyn if r.get("settling_time_s") is not None], float)
    out = {"evaluated": len(dyn), "count": int(st.size),
           "not_settled": sum(1 for r in dyn if r.get("stable") and r.get("settling_time_s") is None),
           "unstable": sum(1 for r in dyn if r.get("stable") is False),
           "failed": sum(1 for r in dyn if r.get("stable") is None),
           "median": None, "p95": None, "max": None}
    if st.size:
        out.update(median=float(np.median(st)), p95=float(np.quantile(st, 0.95)), max=float(st.max()))
    return out


def stable_fraction(records) -> float | None:
    """Share of the dynamically evaluated records that are stable (failed simulations count as not stable)."""
    dyn = [r for r in records if r.get("dynamic")]
    return None if not dyn else sum(1 for r in dyn if r.get("stable")) / len(dyn)


def dynamic_rms(records) -> dict | None:
    """RMS of the ADC-instant errors ``err_dyn`` of the stable dynamic records: per output and overall."""
    E = [r["err_dyn"] for r in records if r.get("dynamic") and r.get("err_dyn") is not None]
    if not E:
        return None
    ms = (np.array(E, float) ** 2).mean(axis=0)
    return {"per_output": np.sqrt(ms), "overall": float(np.sqrt(ms.mean())), "samples": len(E)}


# ------------------------------------------------------------------------------------------------ laws
#: Feature of a design parameter: the noise (centred error) mean square is modelled as ms_j = a_j + b_j * f(p)
#: (a_j: the noise the parameter does not cause, b_j: its sensitivity; both >= 0); the bias (mean error) per
#: output is interpolated linearly between the sweep points (held at the end values outside).
FEATURES = {
    "square": ("p**2", lambda p: np.asarray(p, float) ** 2),            # noise ~ tolerance, coupling C, ...
    "lsb": ("4**-p", lambda p: 4.0 ** (-np.asarray(p, float))),         # noise ~ LSB = 2**-bits
}


def error_stats(records, dynamic: bool = False) -> dict | None:
    """Per-output mean (bias), standard deviation (noise, ddof=1) and RMS of the errors of the successful records
    (``err``; ``err_dyn`` of the dynamic ones when ``dynamic``), and the sample count; None without samples."""
    key = "err_dyn" if dynamic else "err"
    E = [r[key] for r in records if r.get(key) is not None and (r.get("ok") or dynamic)]
    if not E:
        return None
    E = np.array(E, float)
    sd = E.std(axis=0, ddof=1) if len(E) > 1 else np.zeros(E.shape[1])
    return {"mean": E.mean(axis=0), "std": sd, "rms": np.sqrt((E ** 2).mean(axis=0)), "samples": len(E)}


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


def fit_law(param: str, values, per_output_std, feature: str = "square", main_value=None, samples=None,
            bias=None) -> dict:
    """Fit ms_j(p) = a_j + b_j f(p) (non-negative least squares per output j) to the measured noise standard
    deviations ``per_output_std`` (k, n) at the parameter values (k,), k >= 2; ``bias`` (k, n): the mean errors
    there (interpolated by :func:`law_bias`). Returns the JSON-ready law {"param", "feature", "formula", "a", "b",
    "values", "std", "bias", "main_value", "samples"}."""
    from scipy.optimize import nnls
    if feature not in FEATURES:
        raise ErrorModelError(f"law feature {feature!r}: use one of {sorted(FEATURES)}")
    p = np.asarray(values, float).reshape(-1)
    R = np.atleast_2d(np.asarray(per_output_std, float))
    if p.size < 2 or R.shape[0] != p.size or not np.all(np.isfinite(p)) or not np.all(np.isfinite(R)):
        raise ErrorModelError(f"law {param!r}: need >= 2 finite points, got {p.size} values and {R.shape} std")
    F = FEATURES[feature][1](p)
    A = np.column_stack([np.ones(p.size), F])
    sc = np.maximum(np.abs(A).max(axis=0), 1e-300)
    a, b = np.zeros(R.shape[1]), np.zeros(R.shape[1])
    for j in range(R.shape[1]):
        coef, _ = nnls(A / sc, R[:, j] ** 2)
        a[j], b[j] = coef / sc
    B = None if bias is None else np.atleast_2d(np.asarray(bias, float))
    return {"param": param, "feature": feature, "formula": f"std_j^2 = a_j + b_j * {FEATURES[feature][0]}",
            "a": a.tolist(), "b": b.tolist(), "values": p.tolist(), "std": R.tolist(),
            "bias": None if B is None else B.tolist(),
            "main_value": None if main_value is None else float(main_value),
            "samples": None if samples is None else [int(k) for k in samples]}


def law_rms(law: dict, value, noise_only: bool = False) -> float:
    """Overall predicted RMS error (sqrt of the mean over outputs of bias_j^2 + ms_j) of a law at ``value``;
    ``noise_only``: without the bias."""
    ms = _law_eval(law, value)
    if not noise_only:
        ms = ms + law_bias(law, value) ** 2
    return float(np.sqrt(ms.mean()))


def validate_law(param: str, values, per_output_std, feature: str = "square", holdout=None, bias=None) -> dict:
    """Held-out check of a law: fit on all points except ``holdout`` (indices; default every interior point in
    turn, leave-one-out) and compare the predicted overall noise RMS with the measured one there (and the total
    RMS when ``bias`` is given). Returns {"points": [{"value", "predicted", "measured", "rel_diff", ...}],
    "max_rel_diff"} (noise)."""
    p = np.asarray(values, float)
    R = np.atleast_2d(np.asarray(per_output_std, float))
    B = None if bias is None else np.atleast_2d(np.asarray(bias, float))
    idx = list(range(1, p.size - 1)) if holdout is None else list(holdout)
    if not idx:
        raise ErrorModelError(f"law {param!r}: no held-out point (need >= 3 points for leave-one-out)")
    pts = []
    for i in idx:
        keep = [k for k in range(p.size) if k != i]
        law = fit_law(param, p[keep], R[keep], feature, bias=None if B is None else B[keep])
        pred = law_rms(law, p[i], noise_only=True)
        meas = float(np.sqrt((R[i] ** 2).mean()))
        q = {"value": float(p[i]), "predicted": pred, "measured": meas,
             "rel_diff": abs(pred - meas) / max(meas, 1e-300)}
        if B is not None:
            tp, tm = law_rms(law, p[i]), float(np.sqrt((R[i] ** 2 + B[i] ** 2).mean()))
            q.update(predicted_total=tp, measured_total=tm, rel_diff_total=abs(tp - tm) / max(tm, 1e-300))
        pts.append(q)
    return {"points": pts, "max_rel_diff": max(q["rel_diff"] for q in pts)}
