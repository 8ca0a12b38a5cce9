#!/usr/bin/env python
"""Reproduce Fig. 6 / Section V: the input-saturation-only filter flown through position steps with the analog
solver (fixed synthesized circuit + physical crosstalk model) in the loop, against the digital (casadi/daqp)
solution, for the "prototype" (CALIBRATED) and "improved" crosstalk presets.

    .venv/bin/python tools/reproduce_fig6.py [--duration 12] [--seed 0] [--rate 1000] [--out docs/fig6.png] [--json]
    .venv/bin/python tools/reproduce_fig6.py --validate 3       # + evaluator vs native transient on flight steps
    .venv/bin/python tools/reproduce_fig6.py --calibrate [--target 4.5]     # refit the prototype's c_agg
    .venv/bin/python tools/reproduce_fig6.py --rounds 0,1,2 --presets prototype --out '' --json
                                        # RMS error with 0, 1, 2 extra refinement rounds vs the budget they cost

A thin wrapper of :func:`circuitqp.fig6.reproduce` / :func:`~circuitqp.fig6.figure_png`.
With --json the LAST stdout line is one JSON object:
    {"rms_error_pct_range": {"prototype": ..., "improved": ...}, "rms_error_mps2": {...}, ...}
"""
from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from circuitqp import fig6  # noqa: E402
from circuitqp.errors import InputError  # noqa: E402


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
    ap.add_argument("--rounds", default="", metavar="K,K,...",
                    help="also fly each preset with these numbers of extra refinement rounds per step, each at the "
                         "rate its budget allows (summary['rounds'])")
    ap.add_argument("--error-pct", type=float, default=4.5,
                    help="prior one-shot error of the rounds, %% of the output range (default 4.5)")
    ap.add_argument("--json", action="store_true", help="print the JSON summary as the last stdout line")
    a = ap.parse_args(argv)
    try:
        try:
            rounds = tuple(int(v) for v in a.rounds.split(",") if v.strip()) if a.rounds else ()
        except ValueError:
            raise InputError(f"--rounds {a.rounds!r}: need comma-separated integers >= 0") from None
        if any(k < 0 for k in rounds):
            raise InputError(f"--rounds {a.rounds!r}: need integers >= 0")
        cfg = fig6.Fig6Config(duration=a.duration, seed=a.seed, rate_hz=a.rate,
                              budget_s=min(0.6e-3, 1.0 / a.rate), error_pct=a.error_pct).validate()
        if a.calibrate:
            c, hist = fig6.calibrate(a.target, cfg, log=lambda s: print(s, file=sys.stderr))
            out = {"calibrated_c_agg_F": c, "target_pct_range": a.target,
                   "history": [{"c_agg_F": ci, "rms_error_pct_range": p} for ci, p in hist]}
            print(json.dumps(out))
            return 0
        names = [s.strip() for s in a.presets.split(",") if s.strip()]
        if a.out:
            from circuitqp.fileio import check_output_file
            check_output_file(a.out, "--out", create_parent=True)
        summary, results = fig6.reproduce(cfg, names, check=not a.no_flip_check, validate=a.validate,
                                          log=lambda s: print(s, file=sys.stderr), rounds=rounds)
        summary["figure"] = a.out or None
        if a.out:
            from circuitqp.fileio import atomic_write_many
            atomic_write_many({a.out: fig6.figure_png(results)})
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
