"""Transient runs as the CLI and scripts use them: either engine behind one call, the ngspice run in the killable
worker process, and the same stability verdict and settling time for both engines.

    from circuitqp.simulate import simulate, step_circuit
    nl, step, stop = step_circuit(synthesize(qp), realization="opamp")
    res = simulate(nl, step, stop, engine="ngspice", timeout=120)     # never hangs, never crashes the caller
"""
from __future__ import annotations

import numpy as np

from circuitqp.errors import InputError, SingularCircuitError

ENGINES = ("native", "ngspice")


def _pick(a, b):
    return b if a is None else a


DEFAULT_STOP = {"opamp": 2e-3, "ideal": 1e-5}   # s: shortest automatic stop per realization (REFERENCE: 2 ms)
AUTO_STOP_TIME_CONSTANTS = 10.0   # automatic stop: this many time constants of the slowest mode (1 % needs 4.6)
AUTO_STOP_MAX = 10.0               # s: longest automatic stop
AUTO_STOP_EXTENSIONS = 2           # reruns with a doubled stop when an automatic-stop run has not settled


def settle_stop(nl, default: float, time_constants: float | None = None, cap: float | None = None) -> tuple:
    """(stop s, slowest mode 1/s or None): ``time_constants`` time constants 1/|Re s| of the slowest mode of
    ``nl`` at its DC operating point (the settled circuit), at least ``default`` s and at most ``cap`` s; the
    default when the circuit is unstable, has no dynamic modes or cannot be analyzed. ``time_constants``/``cap``
    default to AUTO_STOP_TIME_CONSTANTS / AUTO_STOP_MAX."""
    from circuitqp.sim.stability import analyze_netlist
    time_constants = AUTO_STOP_TIME_CONSTANTS if time_constants is None else float(time_constants)
    cap = AUTO_STOP_MAX if cap is None else float(cap)
    try:
        verdict = analyze_netlist(nl)
    except Exception:  # noqa: BLE001 - the stop is advisory: the run itself reports what is wrong
        return default, None
    if not verdict.stable or not verdict.modes:
        return default, None
    re = float(verdict.modes[0]["re"])
    if not (re < 0 and np.isfinite(re)):
        return default, None
    return float(min(max(default, time_constants / abs(re)), max(cap, default))), re


def step_circuit(design, realization: str = "opamp", part: str = "OPA2365", nic_port: str = "ocs",
                 nic_comp: float | None = None, c_variable: float | None = None, c_row: float | None = None,
                 c_nic: float | None = None, step: float | None = None, stop: float | None = None):
    """(netlist, step s, stop s): the array of ``design`` (circuitqp.synth.Design) realized (``"ideal"``, or
    ``"opamp"`` NICs with ``part``/``nic_port``/``nic_comp`` F), given parasitic capacitances (F; default: the
    REFERENCE board for the op-amp realization, none for the ideal one) and its row inputs switched on at t = 0
    (a DAC update from rest).

    Default stop (automatic): ``AUTO_STOP_TIME_CONSTANTS`` = 10 time constants of the slowest mode of the settled
    circuit (eigen-analysis at its final operating point, :func:`settle_stop`), at least 2 ms (op-amp) / 10 us
    (ideal) and at most ``AUTO_STOP_MAX`` = 10 s; ``netlist.meta["auto_stop"]`` records it, and :func:`simulate`
    then reruns with a doubled stop (up to ``AUTO_STOP_EXTENSIONS`` times) while the run is stable but not settled.
    Default step: stop / 1000."""
    from circuitqp.realize import REFERENCE, Parasitics, input_step, realize
    ref = REFERENCE if realization == "opamp" else {}
    kw = {}
    if realization == "opamp":
        kw = dict(part=part, nic_port=nic_port, nic_comp=ref.get("nic_comp", 0.0) if nic_comp is None else nic_comp,
                  nic_ratio=ref.get("nic_ratio", 0.1), nic_r2=ref.get("nic_r2", 10e3),
                  nic_margin=ref.get("nic_margin", 0.0), nic_min_headroom=ref.get("nic_min_headroom", 0.05))
    par = Parasitics(c_variable=_pick(c_variable, ref.get("c_variable", 0.0)), c_row=_pick(c_row, ref.get("c_row", 0.0)),
                     c_nic=_pick(c_nic, ref.get("c_nic", 0.0)))
    nl = realize(design.netlist, realization, parasitics=par, **kw)
    auto = None
    if stop is None:
        default = DEFAULT_STOP["ideal" if realization == "ideal" else "opamp"]
        stop, slowest = settle_stop(nl, default)      # nl has its row inputs at their final values here
        auto = {"default_s": default, "stop_s": stop, "slowest_mode": slowest,
                "time_constants": float(AUTO_STOP_TIME_CONSTANTS), "step_given": step is not None}
    srcs = {c.name: c.value for c in nl.by_role("rowsrc")}
    for name in srcs:
        nl[name].value = 0.0
    nl = input_step(nl, srcs, t_rise=1e-9)
    if auto is not None:
        nl.meta["auto_stop"] = auto
    step = step or stop / 1000.0
    return nl, step, stop


def prepare_netlist(nl, realization: str | None = None, part: str = "OPA2365", nic_port: str = "ocs",
                    nic_comp: float | None = None, c_variable: float | None = None, c_row: float | None = None,
                    c_nic: float | None = None, step: float | None = None, stop: float | None = None,
                    where: str = "netlist"):
    """(netlist, step s, stop s) for a netlist read from SPICE: optionally realized, parasitics (F) added;
    step/stop override its ``.tran`` card. Raises InputError naming ``where`` when neither gives them."""
    from circuitqp.realize import Parasitics, add_parasitics, realize
    if realization:
        kw = {}
        if realization == "opamp":
            kw = dict(part=part, nic_port=nic_port, nic_comp=nic_comp or 0.0)
        nl = realize(nl, realization, **kw)
    if any(v is not None for v in (c_variable, c_row, c_nic)):
        nl = add_parasitics(nl, Parasitics(c_variable=c_variable or 0.0, c_row=c_row or 0.0, c_nic=c_nic or 0.0))
    tr = [a for a in nl.analyses if a.get("type") == "tran"]
    if not tr and (step is None or stop is None):
        raise InputError(f"{where}: no .tran card; add one or give --step and --stop")
    step = step if step is not None else tr[-1]["step"]
    stop = stop if stop is not None else tr[-1]["stop"]
    return nl, step, stop


def _isolated_transient(nl, step, stop, timeout, tmax=None):
    """ngspice transient in the killable worker (circuitqp.sim.ngspice_proc); ``tmax`` caps its step (default
    ``step``)."""
    from circuitqp.sim.ngspice_proc import run_transient_isolated
    return run_transient_isolated(nl, step, stop, tmax=tmax, timeout=timeout)


def ngspice_verdict(res, nl, verdict=None):
    """Give an ngspice TransientResult the native stability verdict (eigen-analysis of ``nl`` at its operating
    point), ``stable = False`` for divergent waveforms (non-finite or > 10 kV), and the settling time (s) on the
    readout variables (every net without a readout). ``verdict``: a precomputed
    :func:`circuitqp.sim.stability.analyze_netlist` result, or an exception text when it could not be computed."""
    from circuitqp.sim.metrics import settling_time
    keep = set(nl.nodes())
    res.nodes = {k: v for k, v in res.nodes.items() if k in keep}
    analyzed = verdict is not None and not isinstance(verdict, str)
    if analyzed:
        res.modes = verdict.unstable_modes()
        res.stable = verdict.stable
        if not verdict.stable:
            res.message = verdict.summary()
    elif isinstance(verdict, str):
        res.message = f"no eigen-analysis: {verdict}"
    finite = all(np.all(np.isfinite(v)) and np.abs(v).max(initial=0) < 1e4 for v in res.nodes.values())
    if not finite:
        res.stable = False
    if res.stable is None and not isinstance(verdict, str):
        res.stable = finite
    if res.stable:
        if nl.readout is not None:
            res.settling_time = settling_time(res.time, res.readout(nl.readout))
        else:
            res.settling_time = settling_time(res.time, np.vstack(list(res.nodes.values())))
    return res


def simulate(nl, step: float, stop: float, engine: str = "native", method: str = "auto", timeout: float = 120.0):
    """TransientResult of ``nl`` over [0, stop] s on the grid ``step`` s. ``engine="native"`` uses
    :func:`circuitqp.sim.transient.transient` (``method`` auto|exact|bdf); ``"ngspice"`` runs in the killable
    worker with a ``timeout`` s wall-clock limit and gets the native stability verdict. Circuit-input faults
    (floating node, source loop, no DC path) raise SingularCircuitError before ngspice starts. A netlist from
    :func:`step_circuit` with an automatic stop (``meta["auto_stop"]``) that is stable but not settled is run
    again over twice the time (step doubled too), at most ``AUTO_STOP_EXTENSIONS`` times
    (``counters["auto_stop_extended_to_s"]``)."""
    if engine not in ENGINES:
        raise InputError(f"engine {engine!r}: use one of {', '.join(ENGINES)}")
    auto = (getattr(nl, "meta", None) or {}).get("auto_stop")
    res = _simulate(nl, step, stop, engine, method, timeout)
    for _ in range(AUTO_STOP_EXTENSIONS if auto else 0):
        if not (res.stable and res.settling_time is None):
            break
        # an automatic stop (step_circuit) that was too short: run again over twice the time
        stop *= 2.0
        if not auto.get("step_given"):
            step *= 2.0
        res = _simulate(nl, step, stop, engine, method, timeout)
        res.counters["auto_stop_extended_to_s"] = stop
    if auto:
        res.counters["auto_stop_s"] = auto["stop_s"]
        res.counters["auto_stop_slowest_mode"] = auto["slowest_mode"]
    return res


def _simulate(nl, step, stop, engine, method, timeout):
    from circuitqp.sim.transient import check_tran
    if engine == "native":
        from circuitqp.sim.transient import transient
        return transient(nl, step, stop, method=method)
    if not (timeout > 0 and np.isfinite(timeout)):
        raise InputError(f"timeout {timeout!r}: must be a positive number of seconds")
    check_tran(step, stop, 0.0)
    from circuitqp.sim.stability import analyze_netlist
    try:
        verdict = analyze_netlist(nl)      # first: a singular circuit is bad input, found before ngspice runs
    except (InputError, SingularCircuitError):
        raise
    except Exception as exc:  # noqa: BLE001 - the verdict is advisory for ngspice runs; say why it is missing
        verdict = f"{type(exc).__name__}: {exc}"
    res = _isolated_transient(nl, step, stop, timeout)
    return ngspice_verdict(res, nl, verdict)


def cross_check(nl, res, step: float, stop: float, timeout: float = 120.0, method: str = "auto",
                abs_tol: float | None = None, rel_tol: float | None = None, tmax_div: float = 10.0) -> dict:
    """The waveform's certificate: run ``nl`` on the engine ``res`` did not use (native <-> ngspice in the killable
    worker, ``timeout`` s) over the same grid (``step``, ``stop`` s) and compare every net both hold
    (:func:`circuitqp.sim.agreement.waveform_agreement`, default 1 mV + 0.1 % of each net's swing). Returns
    {"checked_with", "ok" (True/False, or None when the other engine could not run), "max_diff_V", "node", "time_s",
    "tolerance_V", "compared", "reason"}; the other engine's failure is reported, never raised (the first result
    stands, unchecked). ngspice caps its internal step at ``step / tmax_div`` (it interpolates between its own
    points, so a step at the output grid's spacing is 1-10 mV off its converged waveform at a diode knee)."""
    from circuitqp.errors import CircuitQPError
    from circuitqp.sim.agreement import ABS_TOL_V, REL_TOL, waveform_agreement
    other = "ngspice" if res.engine != "ngspice" else "native"
    stop_run = float(res.time[-1]) if len(res.time) else stop
    try:
        if other == "ngspice":
            other_res = _isolated_transient(nl, step, stop_run, timeout, tmax=step / tmax_div)
        else:
            from circuitqp.sim.transient import transient
            other_res = transient(nl, step, stop_run, method=method, stability=False)
    except (CircuitQPError, ValueError) as exc:
        return {"checked_with": other, "ok": None, "max_diff_V": None, "node": None, "time_s": None,
                "tolerance_V": None, "compared": 0,
                "reason": f"unchecked: the {other} run failed ({type(exc).__name__}: {str(exc)[:200]})"}
    keep = [k for k in res.nodes if k in set(nl.nodes())] or list(res.nodes)
    try:
        ag = waveform_agreement(res, other_res, ABS_TOL_V if abs_tol is None else abs_tol,
                                REL_TOL if rel_tol is None else rel_tol, nodes=keep)
    except ValueError as exc:
        return {"checked_with": other, "ok": None, "max_diff_V": None, "node": None, "time_s": None,
                "tolerance_V": None, "compared": 0, "reason": f"unchecked: {exc}"}
    return {"checked_with": other, "ok": ag.ok, "max_diff_V": ag.max_diff_v, "node": ag.node, "time_s": ag.time_s,
            "tolerance_V": ag.tolerance_v, "compared": ag.compared, "reason": ag.reason}


def waveform_png(res, nl, dpi: int = 120) -> bytes:
    """PNG bytes: the readout variables (or up to 12 nets, V) of ``res`` versus time (us), with the settling
    instant marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from circuitqp.fileio import figure_png
    fig, ax = plt.subplots(figsize=(8, 4.5))
    t = res.time
    if nl.readout is not None:
        for k, row in enumerate(res.readout(nl.readout)):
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
    return figure_png(fig, dpi=dpi)
