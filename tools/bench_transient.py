#!/usr/bin/env python3
"""Benchmark: native transient engine vs ngspice on the same netlists, in one process.

Cases (MAV CLF-CBF-QP array, op-amp realization = circuitqp.realize.REFERENCE, OPA2365 NICs with parasitics):
  * ``rest``: the array solving from rest (all row inputs 0 -> their values at t = 0, 1 ns ramp);
  * ``dac``:  a DAC update (row inputs from 99 % to 100 % of their values, 10 ns ramp) - the control-loop case
    (consecutive QPs of a 1 kHz loop differ little; at a 2 % step the op-amps of the inactive rows, which sit
    0.24 V below the rail, touch it and the run has switching events).
Each is run ``--runs`` times per engine (median reported) on the same output grid; the largest waveform difference
between the engines is reported too (equal accuracy: ngspice's step is capped at the output step).

Monte Carlo (``--mc N``): N parameter variants of the array (1 % resistors, 20 % parasitic capacitors, 10 %
NIC compensation capacitors, seeded) for the ``dac`` stimulus: natively through ``circuitqp.sim.transient.monte_carlo``
(one pattern, values restamped, event-free stretches batched across variants), and through ngspice one deck after
the other (``--mc-ngspice K`` of them, or as many as fit in ``--mc-ngspice-budget`` seconds; when fewer than N ran,
the time for N is the median run time x N and is marked as extrapolated).

``--equal-accuracy``: both engines' error against a fine-step ngspice reference (gear, reltol 1e-6, TMAX = step/20)
on the ``--cases`` (the native run records the readout nets, ``transient(nodes=netlist.readout.nodes)``; the
all-nets run is timed and reported beside it, ``native_all_nets_median_cpu_s`` / ``ratio_cpu_all_nets``); ngspice
swept over ``NG_SETTINGS`` (trap/gear, reltol 1e-1/3e-2/1e-2/1e-3/1e-4, TMAX = step, 10 or 100 steps or uncapped,
TRTOL 7 (default)/50/1000;
abstol 1e-12, vntol 1 uV, every diode N = 1e-4 instead of the deck's .op-accuracy options); the ratio uses the
fastest ngspice setting at least as accurate as the native run (a lower bound of the native advantage: the
native error includes the ideal-switch vs N = 1e-4 diode model difference).

``--json`` makes the last line ``{"native_median_s", "ngspice_median_s", "speedup", ...}`` for the ``dac`` case.
``--design no-margin`` runs the cases on the previous reference (no NIC margins).

Design tables (no timing): ``--margins`` (dominant eigenvalue vs op-amp GBW and row-node capacitance),
``--robustness N`` (DC headroom per NIC row, predicted and by bisection on the eigen-analysis; stable fraction of N
seeded tolerance variants per NIC design setting), ``--margin-accuracy`` (realization error of x per margin
setting on the MAV QP and perturbed copies).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from circuitqp.control.qp_builder import mav_qp_example  # noqa: E402
from circuitqp.realize import REFERENCE, Parasitics, copy_netlist, input_step, realize  # noqa: E402
from circuitqp.sim import ngspice  # noqa: E402
from circuitqp.sim.transient import monte_carlo, transient  # noqa: E402
from circuitqp.synth import synthesize  # noqa: E402


DAC_STEP = 0.01   # fraction of each row input changed by the DAC update


def reference_array(margin=None):
    """(design, netlist) of the MAV array in the REFERENCE op-amp realization (``margin`` overrides its NIC
    margin, e.g. 0.0 for the previous, unmargined design)."""
    d = synthesize(mav_qp_example())
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    return d, realize(d.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_ratio=REFERENCE["nic_ratio"],
                      nic_r2=REFERENCE["nic_r2"], nic_margin=REFERENCE["nic_margin"] if margin is None else margin,
                      nic_min_headroom=REFERENCE["nic_min_headroom"], parasitics=par)


def stimulus(base, kind: str):
    if kind == "rest":
        nl = copy_netlist(base)
        vals = {c.name: c.value for c in nl.by_role("rowsrc")}
        for k in vals:
            nl[k].value = 0.0
        return input_step(nl, vals, t_rise=1e-9)
    nl = copy_netlist(base)
    vals = {c.name: c.value for c in nl.by_role("rowsrc")}
    for k, v in vals.items():
        nl[k].value = (1.0 - DAC_STEP) * v
    return input_step(nl, vals, t_rise=1e-8)


def timed(fn, runs):
    out, ts = None, []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, float(np.median(ts)), ts


def _worker_cpu() -> float:
    """CPU seconds (user + system) used so far by the ngspice worker process (``/proc``; NaN when unknown)."""
    from circuitqp.sim import ngspice_proc
    proc = getattr(ngspice_proc._WORKER, "_proc", None)
    if proc is None:
        return float("nan")
    try:
        with open(f"/proc/{proc.pid}/stat") as fh:
            f = fh.read().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def timed_cpu(fn, runs, worker: bool = False):
    """(result, median wall s, median CPU s, wall list, CPU list): CPU of this process (``time.process_time``), or
    of the ngspice worker process with ``worker`` (the shared machine's load inflates wall time, not CPU time)."""
    out, ts, cs = None, [], []
    for _ in range(runs):
        c0 = _worker_cpu() if worker else time.process_time()
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
        cs.append((_worker_cpu() if worker else time.process_time()) - c0)
    return out, float(np.median(ts)), float(np.median(cs)), ts, cs


def variants(base, n, seed=0):
    """n dicts {element: value}: resistors x(1 + 1 % N(0,1)), parasitic C x(1 + 20 % U(-1,1)),
    NIC compensation C x(1 + 10 % U(-1,1))."""
    rng = np.random.default_rng(seed)
    res = [c for c in base.components if c.kind == "R" and c.role in ("star", "cancel", "ground", "nic")]
    par = [c for c in base.components if c.kind == "C" and c.role == "parasitic"]
    comp = [c for c in base.components if c.kind == "C" and c.role == "nic"]
    out = []
    for _ in range(n):
        v = {c.name: c.value * (1 + 0.01 * rng.standard_normal()) for c in res}
        v.update({c.name: c.value * (1 + 0.2 * rng.uniform(-1, 1)) for c in par})
        v.update({c.name: c.value * (1 + 0.1 * rng.uniform(-1, 1)) for c in comp})
        out.append(v)
    return out


def with_values(nl, vals):
    out = copy_netlist(nl)
    for k, v in vals.items():
        out[k].value = v
    return out


def margin_tables(n_mc: int = 60, uniform: bool = False) -> None:
    """Markdown table: dominant eigenvalue of the reference design vs op-amp GBW and row-node capacitance; with
    ``uniform`` also the fraction of unstable Monte-Carlo variants vs one NIC conductance margin for all NICs
    (superseded by ``robustness``)."""
    from circuitqp.devices.opamp import PARTS
    from circuitqp.reference import solve_reference
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.stability import analyze, analyze_netlist
    from circuitqp.sim.transient import operating_point
    d = synthesize(mav_qp_example())
    xref = solve_reference(d.qp).x
    gbws = [5e6, 10e6, 25e6, 50e6, 100e6, 200e6]
    crows = [1e-12, 2e-12, 5e-12, 10e-12, 22e-12, 47e-12]
    print("| GBW \\ C_row | " + " | ".join(f"{c * 1e12:g} pF" for c in crows) + " |")
    print("|---" * (len(crows) + 1) + "|")
    for g in gbws:
        part = PARTS["OPA2365"].replace(gbw=g, sr=PARTS["OPA2365"].sr * g / 50e6)
        cells = []
        for c in crows:
            par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=c, c_nic=REFERENCE["c_nic"])
            nl = realize(d.netlist, "opamp", part=part, nic_comp=REFERENCE["nic_comp"],
                         nic_margin=REFERENCE["nic_margin"], nic_min_headroom=REFERENCE["nic_min_headroom"],
                         parasitics=par)
            v = analyze_netlist(nl)
            re = v.dominant()["re"]
            cells.append(f"{'stable' if v.stable else '**unstable**'} ({re:.3g}/s)")
        print(f"| {g / 1e6:g} MHz | " + " | ".join(cells) + " |", flush=True)
    if not uniform:
        return
    print()
    print("| NIC conductance margin | nominal slowest/unstable mode (1/s) | max abs error of x | unstable variants |")
    print("|---|---|---|---|")
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    for margin in (0.01, 0.0, -0.01, -0.03, -0.1):
        base = realize(d.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_margin=margin, parasitics=par)
        ckt = Circuit(base)
        x = operating_point(ckt)
        hint = ckt.states()
        v0 = analyze(ckt)
        err = float(np.abs(base.readout.apply({ckt.names[i]: x[i] for i in range(ckt.n_nets)}) - xref).max())
        bad = 0
        for v in variants(base, n_mc):
            ckt.set_values(v)
            try:
                operating_point(ckt, hint=hint)
                bad += not analyze(ckt).stable
            except Exception:
                bad += 1
        print(f"| {margin:+.0%} | {v0.dominant()['re']:.4g} | {err:.3g} | {bad}/{n_mc} |")


def _row_of_mode(mode) -> str:
    """Row of the NIC (n<row>/un<row> nets) that dominates an unstable mode, or the first net."""
    import re
    for net in mode["nets"]:
        m = re.match(r"^u?n(\d+)_", net)
        if m:
            return f"row {m.group(1)}"
    return mode["nets"][0] if mode["nets"] else "?"


def nic_headroom_bisect(tmax: float = 0.2, iters: int = 10) -> dict:
    """Per NIC row: the smallest weakening t (the NIC realizing (1 - t) of its conductance, all else nominal)
    that makes the MAV op-amp array unstable, by bisection on the eigen-analysis; None when still stable at
    ``tmax``. A row with a small headroom is the one that tolerances tip over."""
    from circuitqp.sim.stability import analyze_netlist
    d = synthesize(mav_qp_example())
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    rows = sorted(c.meta.get("row") for c in d.netlist.components if c.role == "negres")

    def stable(row, t):
        nl = realize(d.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_ratio=REFERENCE["nic_ratio"],
                     nic_r2=REFERENCE["nic_r2"], nic_margin={row: t}, parasitics=par)
        try:
            return analyze_netlist(nl).stable
        except Exception:
            return False
    out = {}
    for row in rows:
        if stable(row, tmax):
            out[row] = None
            continue
        lo, hi = 0.0, tmax
        for _ in range(iters):
            mid = 0.5 * (lo + hi) if hi / max(lo, 1e-6) < 4 else (hi * max(lo, 1e-6)) ** 0.5
            if stable(row, mid):
                lo = mid
            else:
                hi = mid
        out[row] = hi
    from circuitqp.realize import nic_headroom
    pred = nic_headroom(d.netlist)
    print("| row | weakening of its NIC that makes the array unstable (eigen-analysis, bisection) | DC headroom "
          "1 - G_ext/g (`circuitqp.realize.nic_headroom`) |")
    print("|---|---|---|")
    for row, t in out.items():
        print(f"| {row} | {'none up to %.0f %%' % (100 * tmax) if t is None else '%.3g %%' % (100 * t)} | "
              f"{100 * pred[row]:.3g} % |", flush=True)
    return out


def margin_accuracy(n_qp: int = 3, seed: int = 3) -> None:
    """Max abs error of x (DC operating point of the op-amp array vs casadi/daqp) for the MAV QP and ``n_qp``
    seeded perturbations of its linear term (x3 pushed off its bound), per NIC margin setting."""
    from circuitqp.reference import solve_reference
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.transient import operating_point
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    q0 = mav_qp_example()
    rng = np.random.default_rng(seed)
    settings = [("none", 0.0), ("auto (REFERENCE)", "auto"), ("row 15 5 % stronger", {15: -0.05}),
                ("mirror rows 5 % stronger", {"ground": -0.05}), ("all 3 % stronger", -0.03)]
    print("| QP | x (casadi/daqp) | " + " | ".join(f"error, margin {lab}" for lab, _ in settings) + " |")
    print("|---" * (len(settings) + 2) + "|")
    for k in range(n_qp + 1):
        f = np.asarray(q0.f, float).copy()
        if k:
            f = f + rng.normal(0, 2, f.size)
            f[3] = -abs(rng.normal(5, 2))
        q = q0.replace(f=f)
        xr = solve_reference(q).x
        d = synthesize(q)
        cells = []
        for _, mg in settings:
            nl = realize(d.netlist, "opamp", nic_comp=REFERENCE["nic_comp"], nic_margin=mg, parasitics=par)
            ckt = Circuit(nl)
            x = operating_point(ckt)
            xe = nl.readout.apply({ckt.names[i]: x[i] for i in range(ckt.n_nets)})
            cells.append(f"{np.abs(xe - xr).max():.2e}")
        print(f"| {'MAV' if k == 0 else f'perturbed {k}'} | {np.round(xr, 3).tolist()} | " + " | ".join(cells)
              + " |", flush=True)


def robustness(n_var: int = 200, seed: int = 0, settings=None) -> list:
    """Stable fraction of ``n_var`` seeded Monte-Carlo variants (``variants``) of the MAV op-amp array per NIC
    design setting, with the nominal slowest mode and the nominal realization error of x (problem units) against
    casadi/daqp. Prints a markdown table; returns its rows as dicts."""
    from collections import Counter
    from circuitqp.reference import solve_reference
    from circuitqp.sim.mna import Circuit
    from circuitqp.sim.stability import analyze
    from circuitqp.sim.transient import operating_point
    d = synthesize(mav_qp_example())
    xref = solve_reference(d.qp).x
    par = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])
    if settings is None:
        settings = [("no margin (previous REFERENCE)", {"nic_margin": 0.0}),
                    ("all NICs 3 % stronger", {"nic_margin": -0.03}),
                    ("auto: headroom >= 5 % (REFERENCE)", {"nic_margin": "auto", "nic_min_headroom": 0.05}),
                    ("auto: headroom >= 3 %", {"nic_margin": "auto", "nic_min_headroom": 0.03}),
                    ("no margin, compensation 4.7 nF", {"nic_margin": 0.0, "nic_comp": 4.7e-9}),
                    ("no margin, R1/R2 = 0.03", {"nic_margin": 0.0, "nic_ratio": 0.03})]
    out = []
    print(f"| NIC setting ({n_var} variants, seed {seed}) | nominal slowest mode (1/s) | nominal max abs error of x "
          "| stable variants | unstable modes by row |")
    print("|---|---|---|---|---|")
    for label, kw in settings:
        kw2 = {"nic_comp": REFERENCE["nic_comp"], "nic_ratio": REFERENCE["nic_ratio"], "nic_r2": REFERENCE["nic_r2"]}
        kw2.update(kw)
        base = realize(d.netlist, "opamp", parasitics=par, **kw2)
        ckt = Circuit(base)
        x = operating_point(ckt)
        hint = ckt.states()
        v0 = analyze(ckt)
        err = float(np.abs(base.readout.apply({ckt.names[i]: x[i] for i in range(ckt.n_nets)}) - xref).max())
        ok, rows = 0, Counter()
        for v in variants(base, n_var, seed=seed):
            ckt.set_values(v)
            try:
                operating_point(ckt, hint=hint)
                verdict = analyze(ckt)
            except Exception as exc:                 # counted as not stable, with its reason
                rows[type(exc).__name__] += 1
                continue
            if verdict.stable:
                ok += 1
            else:
                rows[_row_of_mode(verdict.dominant())] += 1
        byrow = ", ".join(f"{k}: {c}" for k, c in rows.most_common()) or "-"
        print(f"| {label} | {v0.dominant()['re']:.4g} | {err:.3g} | {ok}/{n_var} | {byrow} |", flush=True)
        out.append({"setting": label, "kw": kw, "nominal_mode": v0.dominant()["re"], "x_error": err,
                    "stable": ok, "variants": n_var, "unstable_by_row": dict(rows)})
    return out


NG_SETTINGS = [  # ngspice transient settings swept by --equal-accuracy: (label, .options, tmax as a multiple of step)
    ("trap reltol=1e-3 tmax=step", {"method": "trap", "reltol": 1e-3}, 1.0),
    ("gear reltol=1e-3 tmax=step", {"method": "gear", "reltol": 1e-3}, 1.0),
    ("trap reltol=1e-4 tmax=step", {"method": "trap", "reltol": 1e-4}, 1.0),
    ("gear reltol=1e-4 tmax=step", {"method": "gear", "reltol": 1e-4}, 1.0),
    ("trap reltol=1e-3 tmax=10 step", {"method": "trap", "reltol": 1e-3}, 10.0),
    ("gear reltol=1e-3 tmax=10 step", {"method": "gear", "reltol": 1e-3}, 10.0),
    ("gear reltol=1e-4 tmax=10 step", {"method": "gear", "reltol": 1e-4}, 10.0),
    # looser than the native run's accuracy may need: ngspice's fastest honest settings
    ("trap reltol=1e-2 tmax=10 step", {"method": "trap", "reltol": 1e-2}, 10.0),
    ("gear reltol=1e-2 tmax=10 step", {"method": "gear", "reltol": 1e-2}, 10.0),
    ("trap reltol=1e-2 tmax=100 step", {"method": "trap", "reltol": 1e-2}, 100.0),
    # session 5: looser still (the native error is the ideal-switch vs N = 1e-4 diode model difference, not solver
    # error, so a looser ngspice run may still reach it); tmax None = no cap (tmax = stop)
    ("gear reltol=1e-2 tmax=100 step", {"method": "gear", "reltol": 1e-2}, 100.0),
    ("trap reltol=1e-2 tmax=stop", {"method": "trap", "reltol": 1e-2}, None),
    ("trap reltol=3e-2 tmax=stop", {"method": "trap", "reltol": 3e-2}, None),
    ("trap reltol=1e-1 tmax=stop", {"method": "trap", "reltol": 1e-1}, None),
    ("gear reltol=1e-1 tmax=stop", {"method": "gear", "reltol": 1e-1}, None),
    # reltol does not bind from rest (the same error and CPU time at 1e-2 ... 1e-1); TRTOL (default 7, the factor
    # on ngspice's local-truncation-error estimate) does. From rest: trap trtol=50 0.65 s CPU (error 8.4e-7),
    # trtol=200 4.1 s (rejected steps; gear trtol=50 7.0 s), trtol=1000 0.52 s (error 5.6e-6, still below the
    # native 2.18e-5); DAC update: trap trtol=50 0.22 s, trtol=1000 0.12 s (errors 2.9e-8 / 2.8e-7)
    ("trap reltol=1e-2 trtol=50 tmax=stop", {"method": "trap", "reltol": 1e-2, "trtol": 50}, None),
    ("trap reltol=1e-2 trtol=1000 tmax=stop", {"method": "trap", "reltol": 1e-2, "trtol": 1000}, None),
]
NG_REFERENCE = ("gear reltol=1e-6 tmax=step/20", {"method": "gear", "reltol": 1e-6}, 0.05)
NG_COMMON = {"abstol": 1e-12, "vntol": 1e-6, "itl4": 100}   # transient tolerances shared by every setting


def _ng_variant(nl, options):
    """Copy of ``nl`` for an ngspice transient with ``options`` (plus NG_COMMON; the netlist's .op-accuracy
    options, reltol 1e-6 / vntol 1e-9, are replaced). Every diode model keeps N = 1e-4 (IS 1e-12), a
    transient-appropriate near-ideal diode (the native engine treats it as an ideal switch)."""
    out = copy_netlist(nl)
    out.options = {**NG_COMMON, **options}
    for name, (kind, par) in out.models.items():
        if kind == "D":
            out.models[name] = ("D", {**par, "N": max(float(par.get("N", 1.0)), 1e-4)})
    return out


def equal_accuracy(cases, step: float, stop: float, runs: int = 3, timeout: float = 120.0) -> dict:
    """Native vs ngspice at equal accuracy on the MAV REFERENCE array: both engines' error against a fine-step
    ngspice reference (NG_REFERENCE), ngspice swept over NG_SETTINGS; the ratio uses the fastest ngspice setting
    whose error (max over readout variables and time, QP units) is at most the native engine's, or, when none is,
    the most accurate one (flagged). Times: median of ``runs``, wall and CPU (native: this process; ngspice: its
    worker process, read from /proc); ``ratio`` on wall time, ``ratio_cpu`` on CPU time (same pick rule)."""
    from circuitqp.sim.ngspice_proc import run_transient_isolated
    _, base = reference_array()
    out = {}
    for case in cases:
        nl = stimulus(base, case)
        lab, opts, k = NG_REFERENCE
        ref = run_transient_isolated(_ng_variant(nl, opts), step, stop, tmax=k * step, timeout=timeout * 5)
        y_ref = ref.readout(nl.readout)
        v_ref = ref.nodes

        def errs(res):
            ey = float(np.abs(res.readout(nl.readout) - y_ref).max())
            ev = max(float(np.abs(res.nodes[n] - v_ref[n]).max()) for n in nl.nodes() if n in res.nodes and n in v_ref)
            return ey, ev

        # the native run records the readout nets (what the answer is read from: transient(nodes=...)); ngspice
        # computes every node whatever it is asked to save. The all-nets run is timed too (reported beside it) and
        # gives the node error over every net; the readout waveforms of the two runs must agree (difference
        # reported as native_readout_vs_all_nets_max_diff, flagged when above 1e-12).
        ro_nodes = list(nl.readout.nodes)
        nat, tn, tn_cpu, _, _ = timed_cpu(lambda: transient(nl, step, stop, nodes=ro_nodes), runs)
        full, tf, tf_cpu, _, _ = timed_cpu(lambda: transient(nl, step, stop), runs)
        ro_same = float(np.abs(nat.readout(nl.readout) - full.readout(nl.readout)).max())
        if not ro_same <= 1e-12:
            print(f"  WARNING {case}: native readout-nets and all-nets runs differ by {ro_same:.3g}", flush=True)
        e_nat = (errs(nat)[0], errs(full)[1])
        rows = []
        for lab, opts, k in NG_SETTINGS:
            deck = _ng_variant(nl, opts)
            tmax = stop if k is None else k * step
            try:
                run_transient_isolated(deck, step, stop, tmax=tmax, timeout=timeout)   # worker started
                r, tg, tg_cpu, _, _ = timed_cpu(
                    lambda: run_transient_isolated(deck, step, stop, tmax=tmax, timeout=timeout), runs, True)
                e = errs(r)
                rows.append({"setting": lab, "median_s": tg, "median_cpu_s": tg_cpu, "readout_err": e[0],
                             "node_err_V": e[1]})
            except Exception as exc:  # noqa: BLE001 - a failed setting is reported, not fatal
                rows.append({"setting": lab, "median_s": None, "error": f"{type(exc).__name__}: {exc}"[:200]})
            print(f"  {case} ngspice {lab}: {rows[-1]}", flush=True)
        ok = [r for r in rows if r.get("median_s") is not None and r["readout_err"] <= e_nat[0]]
        done = [r for r in rows if r.get("median_s") is not None]
        pick = min(ok, key=lambda r: r["median_s"]) if ok else (min(done, key=lambda r: r["readout_err"])
                                                                 if done else None)
        pick_cpu = min(ok, key=lambda r: r["median_cpu_s"]) if ok else pick
        out[case] = {"reference": NG_REFERENCE[0], "native_median_s": tn, "native_median_cpu_s": tn_cpu,
                     "ngspice_pick_cpu": pick_cpu,
                     "ratio_cpu": (pick_cpu["median_cpu_s"] / tn_cpu) if pick_cpu and tn_cpu > 0 else None,
                     "load_average": os.getloadavg(), "native_engine": nat.engine,
                     "native_nodes": "readout nets", "native_all_nets_median_s": tf,
                     "native_all_nets_median_cpu_s": tf_cpu,
                     "ratio_cpu_all_nets": (pick_cpu["median_cpu_s"] / tf_cpu) if pick_cpu and tf_cpu > 0 else None,
                     "native_readout_vs_all_nets_max_diff": ro_same,
                     "native_counters": {k: nat.counters.get(k) for k in ("events", "reductions", "segments",
                                                                          "samples")},
                     "native_readout_err": e_nat[0], "native_node_err_V": e_nat[1], "ngspice": rows,
                     "ngspice_pick": pick, "pick_reaches_native_accuracy": bool(ok),
                     "ratio": (pick["median_s"] / tn) if pick else None}
        print(f"{case}: native {tn * 1e3:.1f} ms (readout err {e_nat[0]:.2e}, node err {e_nat[1] * 1e3:.3f} mV); "
              f"ngspice pick {pick and pick['setting']} {pick and pick['median_s'] * 1e3:.1f} ms (readout err "
              f"{pick and pick['readout_err']:.2e}){'' if ok else ' [does not reach native accuracy]'}: ratio "
              f"{out[case]['ratio']:.2f}x; CPU: native {tn_cpu * 1e3:.1f} ms, ngspice "
              f"{pick_cpu and pick_cpu['median_cpu_s'] * 1e3:.1f} ms, ratio {out[case]['ratio_cpu']:.2f}x "
              f"(load {os.getloadavg()[0]:.1f}); all nets recorded: native {tf_cpu * 1e3:.1f} ms CPU, ratio "
              f"{out[case]['ratio_cpu_all_nets']:.2f}x", flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=20, help="runs per engine and case (median)")
    ap.add_argument("--step", type=float, default=5e-7, help="output step (s)")
    ap.add_argument("--stop", type=float, default=6e-4, help="stop time (s)")
    ap.add_argument("--cases", default="dac,rest")
    ap.add_argument("--mc", type=int, default=1000, help="Monte-Carlo variants (0: skip)")
    ap.add_argument("--mc-ngspice", type=int, default=1000, help="ngspice runs for the Monte-Carlo comparison")
    ap.add_argument("--ng-timeout", type=float, default=20.0, help="wall-clock limit per ngspice run (s)")
    ap.add_argument("--mc-ngspice-budget", type=float, default=None,
                    help="stop the ngspice Monte-Carlo loop after this many seconds (the runs done are reported; "
                         "the time for all variants is then extrapolated from the median run)")
    ap.add_argument("--design", choices=("reference", "no-margin"), default="reference",
                    help="REFERENCE design, or the same without NIC margins (the previous reference)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--equal-accuracy", action="store_true",
                    help="native vs ngspice at equal accuracy: error of both against a fine-step ngspice reference, "
                         "ngspice settings swept (NG_SETTINGS), ratio at the native engine's accuracy")
    ap.add_argument("--margins", action="store_true",
                    help="only print the stability-margin tables (op-amp GBW x row-node C; NIC conductance margin)")
    ap.add_argument("--robustness", type=int, default=0, metavar="N",
                    help="only print the stable fraction of N seeded tolerance variants per NIC design setting")
    ap.add_argument("--seed", type=int, default=0, help="seed of the --robustness variants")
    ap.add_argument("--margin-accuracy", action="store_true",
                    help="only print the realization error of x per NIC margin setting on perturbed MAV QPs")
    args = ap.parse_args(argv)
    if args.equal_accuracy:
        rep = equal_accuracy([c for c in args.cases.split(",") if c], args.step, args.stop, args.runs,
                             args.ng_timeout)
        if args.json:
            print(json.dumps(rep, default=float))
        return 0
    if args.margin_accuracy:
        margin_accuracy()
        return 0
    if args.robustness:
        nic_headroom_bisect()
        print()
        robustness(args.robustness, args.seed)
        return 0
    if args.margins:
        margin_tables()
        return 0
    d, base = reference_array(None if args.design == "reference" else 0.0)
    report = {"design": args.design, "netlist": {"nodes": len(base.nodes()), "components": len(base.components)},
              "step_s": args.step, "stop_s": args.stop, "runs": args.runs}
    for case in [c for c in args.cases.split(",") if c]:
        nl = stimulus(base, case)
        nat, tn, _ = timed(lambda: transient(nl, args.step, args.stop), args.runs)
        ng, tg, _ = timed(lambda: ngspice.run_transient(nl, args.step, args.stop, tmax=args.step), args.runs)
        diff = max(float(np.abs(nat.nodes[k] - ng.nodes[k]).max()) for k in nat.nodes)
        report[case] = {"native_median_s": tn, "ngspice_median_s": tg, "speedup": tg / tn,
                        "max_abs_diff_V": diff, "native_counters": nat.counters,
                        "settling_time_s": nat.settling_time, "stable": nat.stable}
        print(f"{case:5s}: native {tn * 1e3:8.2f} ms  ngspice {tg * 1e3:8.2f} ms  speedup {tg / tn:6.2f}x  "
              f"max |dV| {diff * 1e3:.3f} mV  events {nat.counters.get('events')}", flush=True)
    if args.mc:
        nl = stimulus(base, "dac")
        vs = variants(base, args.mc)
        t0 = time.perf_counter()
        mc = monte_carlo(nl, vs, args.step, args.stop)
        t_nat = time.perf_counter() - t0
        k = min(args.mc_ngspice, args.mc)
        t0 = time.perf_counter()
        ts_ng, xf_ng = [], []
        from circuitqp.sim.metrics import settling_time
        ng_fail = 0
        run_s = []
        for v in vs[:k]:
            if args.mc_ngspice_budget is not None and time.perf_counter() - t0 > args.mc_ngspice_budget:
                break
            t_run = time.perf_counter()
            try:
                r = ngspice.run_transient(with_values(nl, v), args.step, args.stop, tmax=args.step,
                                          timeout=args.ng_timeout)
            except ngspice.NgspiceError:
                ng_fail += 1          # counted in the ngspice time: the loop had to wait for it
                ts_ng.append(None)
                xf_ng.append(np.full(nl.readout.matrix.shape[0], np.nan))
                run_s.append(time.perf_counter() - t_run)
                continue
            y = r.readout(nl.readout)
            ts_ng.append(settling_time(r.time, y))
            xf_ng.append(y[:, -1])
            run_s.append(time.perf_counter() - t_run)
        t_ng = (time.perf_counter() - t0) if k else float("nan")
        k = len(run_s)
        # all variants run: the measured loop time; otherwise the loop's total estimated as the mean run (halted runs
        # count at their timeout, so this is a lower bound) times the number of variants; the median-based figure
        # (robust to the halted tail, it underestimates the total) is reported beside it
        t_ng_n = (t_ng if k == args.mc else float(np.mean(run_s)) * args.mc) if k else float("nan")
        t_ng_med = (t_ng if k == args.mc else float(np.median(run_s)) * args.mc) if k else float("nan")
        fin = np.isfinite(mc["x_final"][:k]).all(axis=1) & np.isfinite(np.array(xf_ng)).all(axis=1)
        agree = float(np.max(np.abs(np.array(xf_ng)[fin] - mc["x_final"][:k][fin]))) if k and fin.any() \
            else float("nan")
        tsd = [abs(a - b) for a, b in zip(ts_ng, mc["settling_time"][:k]) if a is not None and b is not None]
        report["monte_carlo"] = {"variants": args.mc, "native_s": t_nat, "ngspice_runs": k, "ngspice_s": t_ng,
                                 "ngspice_run_median_s": float(np.median(run_s)) if k else None,
                                 "ngspice_run_mean_s": float(np.mean(run_s)) if k else None,
                                 "ngspice_run_max_s": float(np.max(run_s)) if k else None,
                                 "ngspice_s_for_all": t_ng_n, "extrapolated": k < args.mc,
                                 "speedup": t_ng_n / t_nat, "speedup_median_based": t_ng_med / t_nat,
                                 "max_final_x_diff": agree,
                                 "max_settling_time_diff_s": max(tsd) if tsd else None,
                                 "native_batched_variants": mc["batched"], "native_counters": mc["counters"],
                                 "unstable_variants": int(sum(1 for v in mc["stable"] if not v)),
                                 "ngspice_failed_runs": ng_fail, "native_failed": len(mc["errors"]),
                                 "settling_time_median_s": float(np.median([t for t in mc["settling_time"]
                                                                            if t is not None] or [np.nan]))}
        print(f"MC {args.mc}: native {t_nat:.2f} s ({mc['batched']} batched), ngspice {t_ng:.2f} s for {k} runs"
              f" -> {t_ng_n:.1f} s for {args.mc}{' (extrapolated)' if k < args.mc else ''}, speedup "
              f"{t_ng_n / t_nat:.1f}x; final-x agreement {agree:.2e}", flush=True)
    if args.json:
        print(json.dumps(report, default=float))
        head = report.get("dac") or report.get("rest") or {"native_median_s": None, "ngspice_median_s": None,
                                                           "speedup": None}
        print(json.dumps({"native_median_s": head["native_median_s"], "ngspice_median_s": head["ngspice_median_s"],
                          "speedup": head["speedup"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
