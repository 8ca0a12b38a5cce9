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

The closed-loop (structured) model of a board in the loop is fitted from flight logs by
:func:`fit_flight_error_model`, and the per-active-set model from calibration boards' answers to a QP sequence by
:func:`fit_set_error_model` (both defined in :mod:`circuitqp.errormodel`, below control, re-exported here; the
calibration data come from :func:`circuitqp.control.validate.replay_board`): docs/error_model.md.
"""
from __future__ import annotations

import numpy as np

from circuitqp.errormodel import (FEATURES, FORMAT, SET_TERMS, TERMS, ErrorModel, ErrorModelError,  # noqa: F401
                                  ErrorSampler, SetSampler, _law_eval, active_key, fit_flight_error_model,
                                  fit_set_error_model, law_bias)


def _arrays(records) -> tuple:
    ok = [r for r in records if r.get("ok")]
    if not ok:
        raise ErrorModelError("no successful samples to fit or validate an error model")
    E = np.array([r["err"] for r in ok], float)
    X = np.array([r["x_ref"] for r in ok], float)
    return E, X, ok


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

