#!/usr/bin/env python3
"""Regenerate the checked-in netlists in netlists/ (MAV CLF-CBF-QP and the Section V saturation QP).

    .venv/bin/python tools/regenerate_netlists.py [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from circuitqp.control.qp_builder import mav_qp_example, saturation_qp_example  # noqa: E402
from circuitqp.io.json_io import problem_to_json, save_json  # noqa: E402
from circuitqp.netlist.ir import WRITERS, atomic_write_many, readout_path  # noqa: E402
from circuitqp.synth import synthesize  # noqa: E402

PROBLEMS = {"mav_clf_cbf_qp": mav_qp_example, "mav_saturation_qp": saturation_qp_example}


def generate(out_dir: str) -> list:
    written = []
    for name, make in PROBLEMS.items():
        qp = make()
        save_json(qp, os.path.join(out_dir, f"{name}.json"))
        design = synthesize(qp)
        path = os.path.join(out_dir, f"{name}.cir")
        # as `circuitqp synth` writes them: the readout map stores the problem (a read-back deck is certified)
        atomic_write_many({path: WRITERS["spice"](design.netlist),
                           readout_path(path): design.netlist.readout_json({"problem": problem_to_json(qp)}),
                           os.path.join(out_dir, f"{name}.summary.json"):
                           json.dumps(design.summary(), indent=1, sort_keys=True) + "\n"})
        written.append((path, design.summary_line()))
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "netlists"))
    args = ap.parse_args(argv)
    for path, line in generate(args.out):
        print(f"{os.path.relpath(path)}: {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
