#!/usr/bin/env python3
"""Measure how close ngspice's .op on exported netlists comes to the casadi optimum.

    .venv/bin/python tools/ngspice_accuracy.py [--family acceptance|property] [--count 200] [--seed 20261213]
        [--engine stock|worker|inprocess] [--diode-n N] [--reltol R] [--gmin G] [--nodeset diode|all|none]
        [--no-trim] [--json]

Families: ``acceptance`` — the 200 seeded QPs of the test suite (``circuitqp.testing.random_qp``, seed 20261213:
2–20 variables, 0–30 inequalities, 0–5 equalities, off-diagonal H, bounds); ``property`` — small QPs with
off-diagonal H, equality-only and mixed (:func:`offdiag_qp`, the family of tests/sim/test_export_accuracy.py).
Engines: ``stock`` runs ``ngspice -b -r RAW deck.cir`` (the Debian binary on the deck exactly as ``circuitqp synth``
writes it; node voltages read from the binary rawfile at full precision), ``worker`` the killable worker
(``circuitqp.sim.ngspice_proc``), ``inprocess`` PySpice's shared library in this process.
Prints the distribution of max|x - x_ref| / max(1, max|x_ref|): median, p90, p99, max, counts within 1e-5 / 1e-6.
``--nodeset all`` / ``--no-trim`` reproduce the earlier deck styles for the option table in docs/netlists.md.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from circuitqp.errors import CircuitQPError, NgspiceError  # noqa: E402
from circuitqp.qp import QP  # noqa: E402

ACCEPTANCE_SEED = 20261213


def read_rawfile(path: str) -> dict:
    """Node voltages {node: V} (ground "0" included) of the single-point binary rawfile ngspice writes for
    ``-r path`` (an ``.op``). Raises NgspiceError when the file holds no data."""
    with open(path, "rb") as fh:
        data = fh.read()
    at = data.find(b"Binary:\n")
    if at < 0:
        raise NgspiceError(f"ngspice rawfile {os.path.basename(path)} holds no data (the .op failed)")
    head = data[:at].decode("ascii", "replace").splitlines()
    nvar = int(next(ln for ln in head if ln.startswith("No. Variables:")).split(":")[1])
    npts = int(next(ln for ln in head if ln.startswith("No. Points:")).split(":")[1])
    k = head.index("Variables:")
    names = [ln.split()[1] for ln in head[k + 1:k + 1 + nvar]]
    if npts < 1 or len(data) < at + 8 + 8 * nvar:
        raise NgspiceError("ngspice rawfile is truncated")
    vals = np.frombuffer(data[at + 8:at + 8 + 8 * nvar], dtype="<f8")
    out = {"0": 0.0}
    for name, val in zip(names, vals):
        low = name.lower()
        if low.startswith("v(") and low.endswith(")"):
            out[low[2:-1]] = float(val)
    return out


_ROW = re.compile(r"^\s*(\S+)\s+([-+0-9.eE]+)\s*$")


def parse_op_table(stdout: str) -> dict:
    """{node: V} from the "Node / Voltage" table ``ngspice -b`` prints after an ``.op`` (6–7 significant digits).
    Only that table is read: the device tables after it list parameters whose names can collide with nodes."""
    out, inside = {}, False
    for line in stdout.splitlines():
        s = line.strip()
        if not inside:
            inside = s.split() == ["Node", "Voltage"]
            continue
        if not s or set(s) <= set("-\t "):
            if out:
                break
            continue
        m = _ROW.match(line)
        if m is None:
            break
        out[m.group(1).lower()] = float(m.group(2))
    return out


def stock_op(deck: str, timeout: float = 20.0, table: bool = False) -> tuple:
    """Run stock ``ngspice -b -r RAW deck.cir`` on deck text in a temporary directory (the child is killed after
    ``timeout`` s). Returns ({node: V} from the rawfile, stdout + stderr). Raises NgspiceError on failure.
    ``table=True`` runs plain ``ngspice -b deck.cir`` as well and returns its printed output instead (with ``-r``
    ngspice writes the rawfile and prints no node table)."""
    volts, text = _stock(deck, timeout)
    if table:
        with tempfile.TemporaryDirectory(prefix="cqp_ng_") as td:
            cir = os.path.join(td, "deck.cir")
            with open(cir, "w") as fh:
                fh.write(deck)
            try:
                cp = subprocess.run(["ngspice", "-b", cir], capture_output=True, text=True, timeout=timeout, cwd=td,
                                    stdin=subprocess.DEVNULL)
            except subprocess.TimeoutExpired:
                raise NgspiceError(f"ngspice -b did not finish within {timeout:g} s (killed)") from None
            text = cp.stdout + cp.stderr
    return volts, text


def _stock(deck: str, timeout: float) -> tuple:
    with tempfile.TemporaryDirectory(prefix="cqp_ng_") as td:
        cir, raw = os.path.join(td, "deck.cir"), os.path.join(td, "deck.raw")
        with open(cir, "w") as fh:
            fh.write(deck)
        try:
            cp = subprocess.run(["ngspice", "-b", "-r", raw, cir], capture_output=True, text=True, timeout=timeout,
                                cwd=td, stdin=subprocess.DEVNULL)
        except FileNotFoundError:
            raise NgspiceError("the ngspice program is not installed (apt-get install -y ngspice)") from None
        except subprocess.TimeoutExpired:
            raise NgspiceError(f"ngspice -b did not finish within {timeout:g} s (killed)") from None
        text = cp.stdout + cp.stderr
        if not os.path.exists(raw):
            raise NgspiceError(f"ngspice -b wrote no rawfile: {text.strip()[-200:]}")
        return read_rawfile(raw), text


def offdiag_qp(seed: int, n: int, q: int, p: int, name: str | None = None) -> QP:
    """Seeded strictly convex QP with a dense, off-diagonal H (n variables), q equality rows (1 <= q < n, random
    dense coefficients) and p inequality rows (0 = equality-only), feasible by construction around a point x0:
    the inequality right-hand sides are b = A x0 + u, u uniform in [0, 0.5], so x0 is feasible and rows are often
    active at the optimum."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T / n + 0.3 * np.eye(n)
    x0 = rng.normal(size=n)
    E = rng.normal(size=(q, n))
    A = rng.normal(size=(p, n)) if p else None
    b = A @ x0 + rng.uniform(0.0, 0.5, p) if p else None
    return QP(H, rng.normal(size=n) * 2, A, b, E, E @ x0, name=name or f"offdiag{seed}")


def rel_error(x, ref) -> float:
    """max|x - ref| / max(1, max|ref|)."""
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    return float(np.max(np.abs(x - ref)) / max(1.0, float(np.max(np.abs(ref)))))


def distribution(errs) -> dict:
    """median, p90, p99, max and the counts within 1e-5 / 1e-6 of a list of relative errors."""
    e = np.asarray(errs, float)
    if e.size == 0:
        return {"solved": 0}
    return {"solved": int(e.size), "median": float(np.median(e)), "p90": float(np.quantile(e, 0.9)),
            "p99": float(np.quantile(e, 0.99)), "max": float(e.max()), "within_1e-5": int((e <= 1e-5).sum()),
            "within_1e-6": int((e <= 1e-6).sum())}


def restyle(netlist, nodeset: str = "diode", trim: bool = True):
    """A copy of a synthesized netlist with an earlier deck style (for the option table): ``nodeset="all"``
    writes every node of the exact operating point (with the diode drop, as before 2026-12-18), ``"none"`` none;
    ``trim=False`` drops the diode-drop trim of the row sources."""
    import copy
    nl = copy.copy(netlist)
    nl.meta = dict(netlist.meta)
    if nodeset == "all":
        from circuitqp.sim.dc import solve_dc
        op = solve_dc(netlist, check=False)
        ns = {k: v for k, v in op.voltages.items() if k != "0"}
        ns.update(netlist.meta.get("nodeset", {}))
        trimv = netlist.meta.get("diode_trim", {}) if trim else {}
        for name, val in trimv.items():      # the source node moves with its trim
            src = netlist[name]
            node = src.nodes[0] if src.nodes[1] == "0" else src.nodes[1]
            ns[node] = ns[node] + (val if src.nodes[1] == "0" else -val)
        nl.meta["nodeset"] = ns
    elif nodeset == "none":
        nl.meta.pop("nodeset", None)
    if not trim:
        nl.meta.pop("diode_trim", None)
    return nl


def solve_deck(netlist, engine: str = "stock", timeout: float = 20.0) -> dict:
    """Node voltages {node: V} of ngspice's .op on the deck written for ``netlist``."""
    from circuitqp.sim.ngspice import _deck
    if engine == "stock":
        return stock_op(_deck(netlist), timeout)[0]
    if engine == "worker":
        from circuitqp.sim.ngspice_proc import run_op_isolated
        return run_op_isolated(netlist, timeout=timeout)
    if engine == "inprocess":
        from circuitqp.sim.ngspice import run_op
        return run_op(netlist, timeout=timeout)
    raise ValueError(f"engine {engine!r}: use stock, worker or inprocess")


def problems(family: str, count: int, seed: int):
    """(QP, ...) of a family, seeded."""
    if family == "acceptance":
        from circuitqp.testing import random_qp
        rng = np.random.default_rng(seed)
        return [random_qp(rng, name=f"rand{k}") for k in range(count)]
    if family == "property":
        rng = np.random.default_rng(seed)
        out = []
        for k in range(count):
            n = int(rng.integers(2, 7))
            q = int(rng.integers(1, n))
            p = 0 if k % 2 == 0 else int(rng.integers(1, 5))
            out.append(offdiag_qp(int(rng.integers(0, 2**31)), n, q, p, name=f"prop{k}"))
        return out
    raise ValueError(f"family {family!r}: use acceptance or property")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--family", choices=["acceptance", "property"], default="acceptance")
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--seed", type=int, default=ACCEPTANCE_SEED)
    ap.add_argument("--engine", choices=["stock", "worker", "inprocess"], default="stock")
    ap.add_argument("--json", action="store_true", help="print one JSON line only")
    ap.add_argument("--diode-n", type=float, default=None, help="diode emission coefficient (default: ArrayConfig)")
    ap.add_argument("--reltol", type=float, default=None, help="ngspice .op reltol (default: ArrayConfig)")
    ap.add_argument("--gmin", type=float, default=None, help="ngspice .op gmin (default: ngspice's 1e-12)")
    ap.add_argument("--nodeset", choices=["diode", "all", "none"], default="diode",
                    help="diode: the default (diode nodes only); all: every node (the style before 2026-12-18)")
    ap.add_argument("--no-trim", action="store_true", help="leave the diode forward drop in the row sources")
    ap.add_argument("--timeout", type=float, default=20.0, help="per-deck ngspice limit (s)")
    ap.add_argument("--jobs", type=int, default=2, help="parallel ngspice runs (stock engine)")
    a = ap.parse_args(argv)
    from circuitqp.reference import solve_reference
    from circuitqp.synth import ArrayConfig, synthesize
    cfg = ArrayConfig()
    if a.diode_n is not None:
        cfg.diode_model = (cfg.diode_model[0], {**cfg.diode_model[1], "N": a.diode_n})
    if a.reltol is not None:
        cfg.spice_options = {**cfg.spice_options, "reltol": a.reltol}
    if a.gmin is not None:
        cfg.spice_options = {**cfg.spice_options, "gmin": a.gmin}
    cases, unreal = [], 0
    for qp in problems(a.family, a.count, a.seed):
        try:
            ref = solve_reference(qp)
            d = synthesize(qp, config=cfg)
        except CircuitQPError:
            unreal += 1
            continue
        cases.append((qp.name, restyle(d.netlist, a.nodeset, not a.no_trim), ref.x))

    def one(case):
        name, nl, xref = case
        try:
            return name, rel_error(nl.readout.apply(solve_deck(nl, a.engine, a.timeout)), xref), None
        except CircuitQPError as exc:
            return name, None, str(exc)[:100]

    jobs = a.jobs if a.engine == "stock" else 1
    with ThreadPoolExecutor(max(1, jobs)) as ex:
        res = list(ex.map(one, cases))
    errs = [e for _, e, _ in res if e is not None]
    fails = [(n, m) for n, e, m in res if e is None]
    out = {"family": a.family, "problems": a.count, "seed": a.seed, "engine": a.engine,
           "diode_N": cfg.diode_model[1]["N"], "options": cfg.spice_options, "nodeset": a.nodeset,
           "trim": not a.no_trim, "unrealizable": unreal, "ngspice_failed": len(fails), **distribution(errs)}
    if errs:
        worst = max((r for r in res if r[1] is not None), key=lambda r: r[1])
        out["worst"] = worst[0]
    if not a.json:
        for n, m in fails[:10]:
            print(f"ngspice failure: {n}: {m}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
