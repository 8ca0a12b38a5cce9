#!/usr/bin/env python
"""Reproduce Fig. 6 / Section V: the input-saturation-only filter flown through position steps with the analog
solver (fixed synthesized circuit + physical crosstalk model) in the loop, against the digital (casadi/daqp)
solution, for the "prototype" (CALIBRATED) and "improved" crosstalk presets.

    .venv/bin/python tools/reproduce_fig6.py [--duration 12] [--seed 0] [--rate 1000] [--out docs/fig6.png] [--json]
    .venv/bin/python tools/reproduce_fig6.py --validate 3       # + evaluator vs native transient on flight steps
    .venv/bin/python tools/reproduce_fig6.py --calibrate [--target 4.5]     # refit the prototype's c_agg

With --json the LAST stdout line is one JSON object:
    {"rms_error_pct_range": {"prototype": ..., "improved": ...}, "rms_error_mps2": {...}, ...}
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from circuitqp.analysis import crosstalk as xt  # noqa: E402
from circuitqp.analysis import fig6  # noqa: E402
from circuitqp.errors import InputError  # noqa: E402


def plot(results: dict, path: str) -> None:
    """Figure: per preset a column with (a) position vs reference, (b) mu_qp analog vs digital, (c) error."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(results)
    fig, axes = plt.subplots(3, len(names), figsize=(6.2 * len(names), 9.0), sharex=True, squeeze=False)
    col = ["tab:red", "tab:green", "tab:blue"]
    lab = "xyz"
    for c, name in enumerate(names):
        r = results[name]
        m = r.metrics
        ax = axes[0, c]
        for j in range(3):
            ax.plot(r.t, r.r[:, j], color=col[j], lw=1.2, label=f"$r_{lab[j]}$")
            ax.plot(r.t, r.r_ref[:, j], color=col[j], lw=0.8, ls="--")
        ax.set_ylabel("position [m]")
        ax.set_title(f"{name}: c_agg = {m['c_agg_F'] * 1e12:.3g} pF, c_adj = {m['c_adj_F'] * 1e12:.3g} pF")
        ax.legend(loc="upper right", fontsize=8, ncol=3)
        ax = axes[1, c]
        for j in range(3):
            ax.plot(r.t, r.mu_qp_analog[:, j], color=col[j], lw=0.4, alpha=0.45, label=f"analog $\\mu_{{qp,{lab[j]}}}$")
        for j in range(3):
            ax.plot(r.t, r.mu_qp_digital[:, j], color=col[j], lw=1.3, ls="-", label=f"digital $\\mu_{{qp,{lab[j]}}}$")
            ax.plot(r.t, r.mu_qp_digital[:, j], color="k", lw=0.5, ls="-")
        ax.set_ylabel(r"$\mu_{qp}$ [m/s$^2$]")
        ax.legend(loc="upper right", fontsize=7, ncol=2)
        ax = axes[2, c]
        err = r.mu_qp_analog - r.mu_qp_digital
        for j in range(3):
            ax.plot(r.t, err[:, j], color=col[j], lw=0.4, alpha=0.7,
                    label=f"{lab[j]}: RMS {m['rms_error_xyz_mps2'][j]:.3f} m/s$^2$")
        ax.set_ylabel(r"analog $-$ digital [m/s$^2$]")
        ax.set_xlabel("t [s]")
        ax.set_title(f"RMS {m['rms_error_mps2']:.3f} m/s$^2$ = {m['rms_error_pct_range']:.2f} % of the "
                     f"{m['output_range_mps2']:.0f} m/s$^2$ output range", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    fig.suptitle("Fig. 6 reproduction: saturation-only filter, analog (crosstalk model) vs digital (daqp)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".part.png"
    fig.savefig(tmp, dpi=110)             # atomic: never a half-written figure
    os.replace(tmp, path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("--duration", type=float, default=12.0, help="flight duration [s] (default 12)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the ADC trigger jitter (default 0)")
    ap.add_argument("--rate", type=float, default=1000.0, help="position loop rate [Hz] (default 1000)")
    ap.add_argument("--presets", default="prototype,improved", help="comma-separated crosstalk presets")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "fig6.png"), help="figure path ('' = none)")
    ap.add_argument("--no-flip-check", action="store_true", help="skip the diode-flip check (faster)")
    ap.add_argument("--calibrate", action="store_true", help="refit the prototype's c_agg to --target %%")
    ap.add_argument("--target", type=float, default=4.5, help="calibration target, %% of the output range")
    ap.add_argument("--validate", type=int, default=0, metavar="N",
                    help="check the fast evaluator against the native transient on N flagged and N unflagged "
                         "steps of each flight (slow: ~5-10 s per step)")
    ap.add_argument("--json", action="store_true", help="print the JSON summary as the last stdout line")
    a = ap.parse_args(argv)
    try:
        cfg = fig6.Fig6Config(duration=a.duration, seed=a.seed, rate_hz=a.rate,
                              budget_s=min(0.6e-3, 1.0 / a.rate)).validate()
        if a.calibrate:
            c, hist = fig6.calibrate(a.target, cfg, log=lambda s: print(s, file=sys.stderr))
            out = {"calibrated_c_agg_F": c, "target_pct_range": a.target,
                   "history": [{"c_agg_F": ci, "rms_error_pct_range": p} for ci, p in hist]}
            print(json.dumps(out))
            return 0
        names = [s.strip() for s in a.presets.split(",") if s.strip()]
        presets = [xt.get_preset(n) for n in names]
        t0 = time.perf_counter()
        circ = xt.saturation_circuit(h=cfg.H_qp, full_scale=cfg.full_scale)
        results = {}
        for p in presets:
            results[p.name] = fig6.fly(p, cfg, circ=circ, check=not a.no_flip_check)
            m = results[p.name].metrics
            print(f"{p.name:10s} RMS {m['rms_error_mps2']:.4f} m/s^2 = {m['rms_error_pct_range']:.3f} % of range "
                  f"(x/y/z {', '.join(f'{v:.3f}' for v in m['rms_error_xyz_mps2'])} m/s^2), flip-risk steps "
                  f"{m['flip_risk_steps']}/{m['steps']}, {m['wall_s']:.1f} s", file=sys.stderr)
        if a.out:
            plot(results, a.out)
        summary = {
            "rms_error_pct_range": {k: r.metrics["rms_error_pct_range"] for k, r in results.items()},
            "rms_error_mps2": {k: r.metrics["rms_error_mps2"] for k, r in results.items()},
            "rms_error_xyz_mps2": {k: r.metrics["rms_error_xyz_mps2"] for k, r in results.items()},
            "flip_risk_steps": {k: r.metrics["flip_risk_steps"] for k, r in results.items()},
            "rms_error_unflagged_mps2": {k: r.metrics["rms_error_unflagged_mps2"] for k, r in results.items()},
            "c_agg_F": {k: r.metrics["c_agg_F"] for k, r in results.items()},
            "output_range_mps2": circ.output_range, "volts_per_unit_alpha": circ.alpha,
            "steps": int(round(cfg.duration * cfg.rate_hz)), "duration_s": cfg.duration, "seed": cfg.seed,
            "rate_hz": cfg.rate_hz, "figure": a.out or None, "wall_s": time.perf_counter() - t0,
            "calibration": "prototype c_agg CALIBRATED to the paper's 4-5 % (target 4.5 %); see docs/fig6.md",
        }
        if a.validate > 0:
            summary["validation"] = {}
            for p in presets:
                v = fig6.validate_steps(results[p.name], p, circ, n_each=a.validate, seed=a.seed,
                                        log=lambda s: print(s, file=sys.stderr))
                summary["validation"][p.name] = v
                print(f"{p.name:10s} evaluator vs native transient: max |diff| flagged "
                      f"{v['flagged_max_abs_diff_mps2']}, unflagged {v['unflagged_max_abs_diff_mps2']} m/s^2",
                      file=sys.stderr)
        if a.json:
            print(json.dumps(summary))
        else:
            print(json.dumps(summary, indent=1))
        return 0
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
