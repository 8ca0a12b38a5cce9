"""The error model of an analog QP solver as data: :class:`ErrorModel` (bias, gain, noise covariance, design-
parameter laws, settling-time quantiles) with its JSON file format (``save``/``load``).

Fitting it from Monte Carlo records is analysis (:mod:`circuitqp.analysis.errormodel`, which re-exports these
names); using it is control (``circuitqp.control.backends.AnalogModelBackend``). Keeping the data class here, in a
layer below both, lets control load a model without importing analysis (docs/architecture.md).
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
