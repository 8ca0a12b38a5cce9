#!/usr/bin/env python
"""Settling of the fixed board over tolerance draws: for each of --draws boards (part seeds from --seed), the
board is put at the DC operating point of a MAV-shaped QP, then one control step moves the QP (an active CBF row's
offset and the box bounds shift: DAC codes only, or --codes: new coefficients too) and the step is integrated from
the previous state until every ADC net is within one 12-bit LSB of its final value
(``circuitqp.board.design.evaluate``). Reports stable draws (the transient's verdict and the eigen-analysis before
and after the step, every draw), p50/p95/max settling, the slowest eigenvalue, the supply power (op-amp quiescent
+ output + DAC), the DC error against the QP optimum (% of range) and the hybrid step budget (Table I) at p95.
The board is the ``circuitqp.realize.REFERENCE`` design (``--design previous``: the design before the search).
``--search`` runs the compensation / op-amp / impedance / row-capacitance search
(``circuitqp.board.design.search_design``) and prints its table. Measures, never asserts.

    .venv/bin/python tools/board_settling.py [--draws 200] [--seed 0] [--codes] [--design reference|previous]
        [--nic-comp F|auto] [--part P] [--json]
    .venv/bin/python tools/board_settling.py --search [--draws 20] [--power-budget 0.5] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace

import numpy as np


def mav_like_qp(rng, h, K=4):
    """See ``circuitqp.board.design.mav_like_qp`` (kept here for existing callers)."""
    from circuitqp.board.design import mav_like_qp as f
    return f(rng, h, K)


def static_power(board) -> float:
    """Power [W] in the array's resistors at the present state (``board_power(board)["resistors_w"]``)."""
    from circuitqp.board.design import board_power
    return board_power(board)["resistors_w"]


def _comp(text):
    if text == "auto":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--nic-comp {text!r}: a capacitance in F or 'auto'") from None
    if not (np.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"--nic-comp {text!r}: must be >= 0 F")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--draws", type=int, default=None, help="boards (default 200; 20 with --search)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sample", type=float, default=1e-3, help="ADC sample instant after the update [s]")
    ap.add_argument("--codes", action="store_true", help="the step changes the coefficients too")
    ap.add_argument("--design", choices=("reference", "previous"), default="reference")
    ap.add_argument("--nic-comp", type=_comp, default=None, help="NIC compensation: F across R2, or 'auto'")
    ap.add_argument("--part", default=None, help="op-amp part (circuitqp.devices.opamp.PARTS)")
    ap.add_argument("--search", action="store_true", help="run the design search (circuitqp.board.design)")
    ap.add_argument("--power-budget", type=float, default=None, help="search: board power budget [W]")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    from circuitqp.board import design as D
    from circuitqp.realize import PREVIOUS_REFERENCE
    if a.search:
        res = D.search_design(draws=a.draws or 20, seed=a.seed, codes=a.codes,
                              power_budget_w=a.power_budget or D.POWER_BUDGET_W,
                              progress=lambda r: print(f"  {r['candidate']['name']}: stable {r['stable']}/"
                                                       f"{r['draws']}, p95 {r['settle_p95_s']}, "
                                                       f"cpu {r['cpu_s']:.1f} s", flush=True))
        print(res.table())
        ch = res.chosen
        print("chosen:", None if ch is None else ch["candidate"]["name"],
              "" if ch is None else f"(p95 {ch['settle_p95_s'] * 1e6:.3g} us, power {ch['power_w_max']:.3g} W)")
        if a.json:
            out = res.as_dict()
            for r in out["rows"]:
                r.pop("settling_s", None)
            out["load_average"] = list(os.getloadavg())
            print(json.dumps(out))
        return 0
    from circuitqp.control.board_timing import table_i_board
    cfg = D.board_config(PREVIOUS_REFERENCE if a.design == "previous" else None)
    kw = {}
    if a.nic_comp == "auto":
        from circuitqp.realize import AutoComp
        kw["nic_comp"] = AutoComp(digipot_ratio=cfg.nic_ratio_dyn)
    elif a.nic_comp is not None:
        kw["nic_comp"] = a.nic_comp
    if a.part is not None:
        kw["part"] = a.part
    cfg = replace(cfg, **kw)
    r = D.evaluate(cfg, a.draws or 200, a.seed, a.sample, a.codes)
    out = {"benchmark": "board_settling", "draws": r["draws"], "design": a.design,
           "config": {k: str(v) for k, v in kw.items()}, "part": cfg.part, "nic_comp": str(cfg.nic_comp),
           "r_box": cfg.r_box, "r_mirror": cfg.r_mirror, "nic_margin_mirror": cfg.nic_margin_mirror,
           "seed": a.seed, "codes_change": a.codes, "sample_s": a.sample,
           **{k: r[k] for k in ("stable", "settled", "settle_p50_s", "settle_p95_s", "settle_max_s",
                                "worst_slowest_eig", "power_w_median", "power_w_max", "dc_rms_pct", "dc_max_pct",
                                "messages", "cpu_s", "wall_s")},
           "table_i": table_i_board(r["settling_s"], cfg), "load_average": list(os.getloadavg())}
    p95 = out["settle_p95_s"]
    print(f"{r['draws']} boards ({a.design}: {cfg.part}, NIC comp {cfg.nic_comp}): stable {r['stable']}, settled "
          f"{r['settled']}, settling p50 {out['settle_p50_s']} s, p95 {p95} s, max {out['settle_max_s']} s; "
          f"slowest eigenvalue {r['worst_slowest_eig']:.4g} 1/s; power max {r['power_w_max']} W; DC RMS error "
          f"{r['dc_rms_pct']} % of range; hybrid step {out['table_i']['time_ms']} ms")
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
