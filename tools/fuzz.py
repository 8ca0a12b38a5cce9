"""Long fuzzing run of the problem-file loaders and the SPICE reader (issue 10 "Fuzzing").

    .venv/bin/python tools/fuzz.py --examples 20000 [--target json,qps,mat,spice] [--seed 1] [--per-input 10]

Uses the hypothesis strategies of tests/io/io_fuzz_strategies.py and tests/netlist/spice_fuzz_strategies.py.
Each input runs under a per-input wall-clock limit (SIGALRM); outcomes are counted: ``ok`` (a QP / Netlist that
also survived the downstream use), ``input_error`` by InputError class, ``hang`` and ``crash`` (any other
exception; the first few inputs of each crash kind are printed and saved under ``--save``). Prints one table per target and a final JSON line
``{"target": {"examples": N, "ok": .., "input_error": .., "hang": .., "crash": .., "by_class": {...}}, ...}``.
Exit code 1 when any hang or crash was seen.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [os.path.join(REPO, "tests", "io"), os.path.join(REPO, "tests", "netlist")]


def run_target(target: str, examples: int, seed: int, per_input: float, folder: str,
               args_save: str = "fuzz-finds") -> dict:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import seed as hseed
    from io_fuzz_strategies import classify, json_problem, mat_problem, problem_case, qps_problem
    from spice_fuzz_strategies import read_and_use, spice_deck

    counts = collections.Counter()
    by_class = collections.Counter()
    crashes = collections.defaultdict(list)
    strategy = {"json": json_problem(), "qps": qps_problem(), "mat": mat_problem(), "spice": spice_deck()}[target]

    @hseed(seed)
    @settings(max_examples=examples, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck))
    @given(case=strategy)
    def body(case):
        if target == "spice":
            outcome, detail = classify(lambda: read_and_use(case, folder), per_input)
            shown = case[:300]
        else:
            suffix, data = case
            outcome, detail = problem_case(folder, suffix, data, per_input)
            shown = (suffix, data[:300])
        counts[outcome] += 1
        if outcome == "input_error":
            by_class[detail] += 1
        elif outcome in ("crash", "hang"):
            key = detail.split(":")[0] or outcome
            by_class[f"{outcome}:{key}"] += 1
            if len(crashes[key]) < 3:
                crashes[key].append((detail, shown))
                os.makedirs(args_save, exist_ok=True)
                name = os.path.join(args_save, f"{target}-{outcome}-{sum(counts.values())}"
                                    + (".cir" if target == "spice" else case[0]))
                with open(name, "wb") as fh:
                    fh.write(case.encode("utf-8", "surrogatepass") if target == "spice" else case[1])

    t0 = time.perf_counter()
    body()
    wall = time.perf_counter() - t0
    for key, items in crashes.items():
        for detail, shown in items:
            print(f"  [{target}] {detail}\n      input: {shown!r}", file=sys.stderr)
    return {"examples": sum(counts.values()), **{k: counts.get(k, 0) for k in ("ok", "input_error", "hang", "crash")},
            "by_class": dict(by_class.most_common()), "wall_s": round(wall, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=20000, help="examples per target")
    ap.add_argument("--target", default="json,qps,mat,spice", help="comma-separated: json, qps, mat, spice")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--per-input", type=float, default=10.0, help="wall-clock limit per input (s)")
    ap.add_argument("--save", default=os.path.join(tempfile.gettempdir(), "circuitqp-fuzz-finds"),
                    help="folder for the inputs that crashed or hung (first 3 of each kind)")
    args = ap.parse_args(argv)
    if args.examples < 1 or args.per_input <= 0:
        ap.error("--examples must be >= 1 and --per-input > 0")
    out = {}
    with tempfile.TemporaryDirectory(prefix="circuitqp-fuzz-") as folder:
        for target in [t.strip() for t in args.target.split(",") if t.strip()]:
            if target not in ("json", "qps", "mat", "spice"):
                ap.error(f"unknown target {target!r}")
            res = run_target(target, args.examples, args.seed, args.per_input, folder, args.save)
            out[target] = res
            print(f"{target:6s} {res['examples']:7d} examples in {res['wall_s']:8.1f} s: ok {res['ok']}, "
                  f"input_error {res['input_error']}, hang {res['hang']}, crash {res['crash']}")
            for k, v in res["by_class"].items():
                print(f"         {v:7d}  {k}")
    print(json.dumps(out))
    return 1 if any(r["hang"] or r["crash"] for r in out.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
