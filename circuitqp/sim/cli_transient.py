"""``circuitqp transient INPUT --engine native|ngspice [--realization ideal|opamp] [--json] [--plot OUT.png]``.

INPUT is a SPICE netlist with a ``.tran`` card (read by circuitqp.netlist.spice_reader; a ``NAME.readout.json``
beside it gives the QP variables) or a QP problem file (.json, .mat, .qps, .mps), which is synthesized, realized
(``--realization``, op-amp ``--part``, NIC ``--nic-port``), given parasitic capacitances (``--c-variable``,
``--c-row``, ``--c-nic``, farad) and simulated from rest with its row inputs switched on at t = 0 (a DAC update).

Exit codes: 0 stable (and settled or not: see "settling_time"), 3 unstable (``"stable": false`` with the modes),
2 bad input, 1 simulation failure. ``--json`` prints {"engine", "time", "nodes", "stable", "settling_time",
"modes", "message"}; a settling time is never printed for waveforms that did not settle.
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

from circuitqp.errors import InputError

QP_SUFFIXES = (".json", ".mat", ".qps", ".mps")


def add_parser(subparsers):
    p = subparsers.add_parser("transient", help="transient simulation with settling time and stability verdict")
    p.add_argument("input", help="SPICE netlist with a .tran card, or a QP problem file")
    p.add_argument("--engine", choices=["native", "ngspice"], default="native")
    p.add_argument("--method", choices=["auto", "exact", "bdf"], default="auto", help="native integrator")
    p.add_argument("--realization", choices=["ideal", "opamp"], default=None,
                   help="QP input: ideal or op-amp NIC circuit (default opamp); netlist input: apply to it")
    p.add_argument("--part", default="OPA2365", help="op-amp part (OPA2365, TLV9062, ADA4807)")
    p.add_argument("--nic-port", choices=["ocs", "scs"], default="ocs")
    p.add_argument("--nic-comp", type=float, default=None, help="NIC compensation capacitor (F)")
    p.add_argument("--c-variable", type=float, default=None, help="parasitic C on variable nets (F)")
    p.add_argument("--c-row", type=float, default=None, help="parasitic C on row nets (F)")
    p.add_argument("--c-nic", type=float, default=None, help="parasitic C on NIC nets (F)")
    p.add_argument("--step", type=float, default=None, help="output step (s); netlist: overrides .tran")
    p.add_argument("--stop", type=float, default=None, help="stop time (s); netlist: overrides .tran")
    p.add_argument("--timeout", type=float, default=120.0, help="ngspice wall-clock limit (s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--max-points", type=int, default=None, help="decimate the JSON waveforms to this many points")
    p.add_argument("--plot", default=None, help="write a waveform plot (PNG)")
    p.set_defaults(func=run)
    return p


def _defaults_for(realization):
    from circuitqp.realize import REFERENCE
    return REFERENCE if realization == "opamp" else {}


def build_from_qp(path: str, args):
    """(netlist with input step, step, stop) from a QP problem file."""
    from circuitqp.io import load_problem
    from circuitqp.realize import Parasitics, input_step, realize
    from circuitqp.synth import synthesize
    qp = load_problem(path)
    design = synthesize(qp)
    real = args.realization or "opamp"
    ref = _defaults_for(real)
    kw = {}
    if real == "opamp":
        kw = dict(part=args.part, nic_port=args.nic_port,
                  nic_comp=ref.get("nic_comp", 0.0) if args.nic_comp is None else args.nic_comp,
                  nic_ratio=ref.get("nic_ratio", 0.1), nic_r2=ref.get("nic_r2", 10e3),
                  nic_margin=ref.get("nic_margin", 0.0), nic_min_headroom=ref.get("nic_min_headroom", 0.05))
    par = Parasitics(c_variable=_pick(args.c_variable, ref.get("c_variable", 0.0)),
                     c_row=_pick(args.c_row, ref.get("c_row", 0.0)),
                     c_nic=_pick(args.c_nic, ref.get("c_nic", 0.0)))
    nl = realize(design.netlist, real, parasitics=par, **kw)
    srcs = {c.name: c.value for c in nl.by_role("rowsrc")}
    for name in srcs:
        nl[name].value = 0.0
    nl = input_step(nl, srcs, t_rise=1e-9)
    stop = args.stop or ref.get("stop", 1e-5 if real == "ideal" else 2e-3)
    step = args.step or stop / 1000.0
    return nl, step, stop


def _pick(a, b):
    return b if a is None else a


def build_from_netlist(path: str, args):
    from circuitqp.netlist.spice_reader import read_spice
    from circuitqp.realize import Parasitics, add_parasitics, realize
    nl = read_spice(path)
    if args.realization:
        kw = {}
        if args.realization == "opamp":
            kw = dict(part=args.part, nic_port=args.nic_port, nic_comp=args.nic_comp or 0.0)
        nl = realize(nl, args.realization, **kw)
    if any(v is not None for v in (args.c_variable, args.c_row, args.c_nic)):
        nl = add_parasitics(nl, Parasitics(c_variable=args.c_variable or 0.0, c_row=args.c_row or 0.0,
                                           c_nic=args.c_nic or 0.0))
    tr = [a for a in nl.analyses if a.get("type") == "tran"]
    if not tr and (args.step is None or args.stop is None):
        raise InputError(f"{path}: no .tran card; add one or give --step and --stop")
    step = args.step if args.step is not None else tr[-1]["step"]
    stop = args.stop if args.stop is not None else tr[-1]["stop"]
    return nl, step, stop


def simulate(nl, step, stop, engine="native", method="auto", timeout=120.0):
    """TransientResult for either engine; ngspice results get the native stability verdict and settling."""
    from circuitqp.sim.transient import transient
    if engine == "native":
        return transient(nl, step, stop, method=method)
    from circuitqp.sim import ngspice
    from circuitqp.sim.metrics import settling_time
    from circuitqp.sim.stability import analyze_netlist
    res = ngspice.run_transient(nl, step, stop, timeout=timeout)
    keep = set(nl.nodes())
    res.nodes = {k: v for k, v in res.nodes.items() if k in keep}
    has_nl = False
    try:
        verdict = analyze_netlist(nl)
        res.modes = verdict.unstable_modes()
        res.stable = verdict.stable
        if not verdict.stable:
            res.message = verdict.summary()
    except Exception as exc:  # pragma: no cover - verdict is advisory for ngspice runs
        has_nl = True
        res.message = f"no eigen-analysis: {exc}"
    finite = all(np.all(np.isfinite(v)) and np.abs(v).max(initial=0) < 1e4 for v in res.nodes.values())
    if not finite:
        res.stable = False
    if res.stable is None and not has_nl:
        res.stable = finite
    if res.stable:
        if nl.readout is not None:
            res.settling_time = settling_time(res.time, res.readout(nl.readout))
        else:
            res.settling_time = settling_time(res.time, np.vstack(list(res.nodes.values())))
    return res


def run(args) -> int:
    path = args.input
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if os.path.splitext(path)[1].lower() in QP_SUFFIXES:
        nl, step, stop = build_from_qp(path, args)
    else:
        nl, step, stop = build_from_netlist(path, args)
    res = simulate(nl, step, stop, args.engine, args.method, args.timeout)
    if args.plot:
        plot(res, nl, args.plot)
    if args.json:
        print(json.dumps(res.to_json(args.max_points)))
    else:
        st = "stable" if res.stable else ("UNSTABLE" if res.stable is False else "stability unknown")
        ts = f"{res.settling_time:.4g} s" if res.settling_time is not None else "not settled"
        print(f"{res.engine}: {st}, settling time {ts}; {res.message}")
        if nl.readout is not None:
            x = res.readout(nl.readout)[:, -1]
            if res.stable and np.all(np.isfinite(x)):
                print("final x = " + np.array2string(x, precision=6))
            else:
                print("final x: not reached (the circuit does not settle)")
    return 3 if res.stable is False else 0


def plot(res, nl, path: str) -> None:
    """Readout variables (or up to 12 nets) versus time, PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4.5))
    t = res.time
    if nl.readout is not None:
        X = res.readout(nl.readout)
        for k, row in enumerate(X):
            ax.plot(t * 1e6, row, label=f"x{k}")
        ax.set_ylabel("QP variable")
    else:
        for k, (name, v) in enumerate(res.nodes.items()):
            if k >= 12:
                break
            ax.plot(t * 1e6, v, label=name)
        ax.set_ylabel("V")
    if res.settling_time is not None:
        ax.axvline(res.settling_time * 1e6, color="k", ls="--", lw=0.8, label="settled")
    ax.set_xlabel("time (us)")
    ax.set_title(f"{res.engine}: {'stable' if res.stable else 'unstable'}")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    if not os.path.exists(path):  # pragma: no cover
        print(f"could not write {path}", file=sys.stderr)
