"""``circuitqp demo``: the main job. Synthesizes the MAV CLF-CBF-QP and the Section V saturation QP circuits,
verifies them (exact piecewise-linear DC and stock ngspice in the killable worker) against the casadi reference,
simulates the MAV array's op-amp circuit from rest natively and checks the waveforms against ngspice (every net,
1 mV + 0.1 % of its swing) and the settled answer against its KKT certificate, writes the netlists, flies the closed-loop MAV scenario, runs the accuracy report and reproduces Fig. 6 — all
through library calls (no subcommand strings, no subprocess besides the ngspice worker).

    from circuitqp.demo import run_demo
    run_demo("out/demo", quick=True)

Files in OUT: the netlists + readout maps, fig6.png and demo_summary.json (written together at the end), the
folders mav_<backend>_<rate>hz/ and report_mav/ (each replaced as a whole by its stage), mav_clf_cbf_qp.json.
A stage that fails is reported (``failed: ...``) and the demo exits 1 after writing what succeeded (4 when an
answer failed its KKT certificate: never a wrong number with exit 0).
"""
from __future__ import annotations

import json
import os
import time

import numpy as np

from circuitqp.errors import CircuitQPError


def _verify(out_dir: str, report: dict, files: dict) -> None:
    from circuitqp.control.qp_builder import mav_qp_example, saturation_qp_example
    from circuitqp.netlist.ir import readout_path
    from circuitqp.netlist.spice import write_spice
    from circuitqp.reference import solve_reference
    from circuitqp.sim.ngspice_proc import run_op_isolated
    from circuitqp.synth import synthesize
    bad = []
    for name, make in (("mav_clf_cbf_qp", mav_qp_example), ("mav_saturation_qp", saturation_qp_example)):
        qp = make()
        ref = solve_reference(qp)
        for method in ("exact", "paper"):
            t0 = time.perf_counter()
            design = synthesize(qp, hessian=method)
            t_syn = time.perf_counter() - t0
            from circuitqp.sim.dc import solve_dc
            ans_i = design.answer(solve_dc(design.netlist, check=False, initial_on=design.dc_on).voltages,
                                  reference_x=ref.x, engine="ideal")
            ans_n = design.answer(run_op_isolated(design.netlist, timeout=30), reference_x=ref.x, engine="ngspice")
            x_ideal, x_ng = np.asarray(ans_i.x), np.asarray(ans_n.x)
            scale = max(1.0, float(np.abs(ref.x).max()))
            e_i = float(np.abs(x_ideal - ref.x).max() / scale)
            e_n = float(np.abs(x_ng - ref.x).max() / scale)
            certs = {k: ("ok" if a.certificate.ok else "FAILED " + a.certificate.failures[0]["condition"])
                     for k, a in (("ideal", ans_i), ("ngspice", ans_n))}
            if method == "exact":
                path = os.path.join(out_dir, f"{name}.cir")
                files[path] = write_spice(design.netlist)
                files[readout_path(path)] = design.netlist.readout_json()
            print(f"  {design.summary_line()}")
            print(f"    synth {t_syn * 1e3:.1f} ms | ideal-circuit rel. error {e_i:.2e} | ngspice .op rel. error "
                  f"{e_n:.2e} | x_ref = {np.array2string(ref.x, precision=4)}")
            failed_any = not (ans_i.certificate.ok and ans_n.certificate.ok)
            note = " (expected: the paper method's Hessian error is O(1/d))" if method == "paper" and failed_any else ""
            print(f"    KKT certificate: ideal {certs['ideal']}, ngspice {certs['ngspice']}{note}")
            report[f"{name}/{method}"] = {**design.summary(), "ideal_rel_error": e_i, "ngspice_rel_error": e_n,
                                          "certificate": certs}
            if method == "exact" and failed_any:
                bad.append(f"{name} ({method}): " + ", ".join(f"{k} {v}" for k, v in certs.items() if v != "ok"))
    if bad:
        from circuitqp.errors import CertificateError
        raise CertificateError("answers failed their KKT certificate: " + "; ".join(bad))


def _transient(report: dict) -> None:
    from circuitqp.control.qp_builder import mav_qp_example
    from circuitqp.errors import CertificateError
    from circuitqp.reference import solve_reference
    from circuitqp.simulate import cross_check, simulate, step_circuit
    from circuitqp.synth import synthesize
    design = synthesize(mav_qp_example())
    nl, step, stop = step_circuit(design, realization="opamp")
    t0 = time.process_time()
    res = simulate(nl, step, stop, "native")
    cpu = time.process_time() - t0
    ts = f"{res.settling_time * 1e6:.3g} us" if res.settling_time is not None else "not settled"
    verdict = "stable" if res.stable else ("UNSTABLE" if res.stable is False else "stability unknown")
    print(f"  transient: MAV array, op-amp NIC realization, row inputs switched on at t = 0 (from rest), "
          f"{stop * 1e3:.3g} ms on a {step * 1e6:.3g} us grid")
    print(f"    native ({res.engine}): {verdict}, settling {ts}, {res.counters.get('events', 0)} switching events, "
          f"{cpu * 1e3:.0f} ms CPU")
    cc = cross_check(nl, res, step, stop, timeout=300)
    print(f"    checked with {cc['checked_with']} (killable worker): {cc['reason']}")
    x_final = res.readout(nl.readout)[:, -1] if (res.stable and nl.readout is not None) else None
    entry = {"engine": res.engine, "stable": res.stable, "settling_time_s": res.settling_time,
             "events": res.counters.get("events"), "native_cpu_s": cpu, "cross_check": cc}
    if x_final is not None:
        from circuitqp.certificate import certify_transient
        cert = certify_transient(design, res, reference_x=solve_reference(design.qp).x, netlist=nl).certificate
        entry["certificate"] = "ok" if cert.ok else "FAILED"
        print(f"    final answer's KKT certificate: {entry['certificate']}")
    report["transient/mav_opamp"] = entry
    if cc["ok"] is False:
        raise CertificateError(f"transient: the native waveform disagrees with ngspice ({cc['reason']})")
    if x_final is not None and entry["certificate"] != "ok":
        raise CertificateError("transient: the settled answer failed its KKT certificate", cert)


def _refine(quick: bool, report: dict) -> None:
    from circuitqp.control.qp_builder import mav_qp_example
    from circuitqp.refine import board_variations, refine
    rounds = 3
    print(f"  hybrid refinement: MAV CLF-CBF-QP on a drawn 1 % board (seed 0), {rounds} DAC rounds on one circuit")
    res = refine(mav_qp_example(), rounds=rounds, board=board_variations(1.0), board_seed=0)
    errs = [r.rel_error for r in res.rounds]
    print("    rel. error per round " + " -> ".join(f"{e:.2e}" for e in errs) +
          f"; modelled analog time {res.analog_time_s * 1e3:.3g} ms; final certificate "
          f"{'ok' if res.rounds[-1].certificate.ok else 'FAILED'}")
    report["refine/mav_1pct"] = {"rel_error": errs, "analog_time_s": res.analog_time_s,
                                 "certified": bool(res.rounds[-1].certificate.ok), "stopped": res.stopped}
    if not res.rounds[-1].certificate.ok:
        from circuitqp.errors import CertificateError
        c = res.rounds[-1].certificate
        raise CertificateError(f"refinement: the final answer failed its KKT certificate "
                               f"({c.failures[0]['condition'] if c.failures else '?'})", c)


def settling_moved(settling_s) -> dict:
    """Per-step settling of a board flight (``settling_s`` (M,) s, NaN = not settled by the ADC sample, 0 = no ADC
    net moved by one LSB: the step changed nothing the ADC can see): {"steps", "moved" (steps with settling > 0
    or not settled), "not_settled", "median_s", "p95_s" (over the moved steps, not settled = +inf; None when
    none moved or the p95 step did not settle), "max_s" (over the settled moved steps)}."""
    st = np.asarray(settling_s, float)
    moved = st[~(st == 0)]
    inf = np.where(np.isnan(moved), np.inf, moved)
    fin = moved[np.isfinite(moved)]
    q = lambda p: None if not moved.size or not np.isfinite(np.quantile(inf, p, method="higher")) else \
        float(np.quantile(inf, p, method="higher"))
    return {"steps": int(st.size), "moved": int(moved.size), "not_settled": int(np.isnan(st).sum()),
            "median_s": q(0.5), "p95_s": q(0.95), "max_s": float(fin.max()) if fin.size else None}


def _board(out_dir: str, quick: bool, report: dict) -> None:
    from circuitqp.control.fleet import fly_board
    from circuitqp.control.flight import board_config
    dur = 3.0 if quick else 6.0
    _, cfg = board_config(None)
    comp = f"{cfg.nic_comp * 1e9:g} nF across R2" if isinstance(cfg.nic_comp, (int, float)) else "C_Z auto"
    print(f"  board in the loop: Fig. 5 at 1 kHz with fixed board 0 (analog-circuit, BoardConfig() = the "
          f"{board_config(cfg)[0]} design: {cfg.part}, {comp}), {dur:g} s (hover, ascent from 1 s, first contact "
          "with the ceiling at 2.5 s)")
    f = fly_board(0, duration=dur, config=cfg)
    s = f["summary"]
    n = len(f["status"])
    stat = {k: int(np.count_nonzero(f["status"] == k)) for k in ("optimal", "infeasible", "unstable")}
    other = n - sum(stat.values())
    print(f"    collisions {s.get('collisions')}, min barrier {f['min_barrier']:.4g}; {dur:g} s of flight in "
          f"{f['cpu_s']:.3g} s CPU = {dur / f['cpu_s']:.3g}x real time on one core (board build included; wall "
          f"{f['wall_s'] + f['build_s']:.3g} s on a shared machine)")
    print(f"    answers: {stat['optimal']} of {n} steps passed the MCU's row check (violation <= 0.5 m/s^2, "
          f"BoardCircuitBackend.check_tol) and were used; {stat['infeasible']} failed it and "
          f"{stat['unstable']} were reported not stable by the board's transient (a diverging waveform, an "
          f"unstable mode at the step's end state or a window no engine finished): "
          f"the loop took its relaxed fallback there" + (f"; {other} other" if other else ""))
    sm = settling_moved(f["settling_s"])
    ms = lambda v: "n/a (not settled)" if v is None else f"{v * 1e3:.3g} ms"
    if sm["moved"] == 0:
        print(f"    settling: no step moved an ADC net by one LSB (the QP did not change), so no settling time "
              f"was measured")
    else:
        p95 = ms(sm["p95_s"]) if sm["p95_s"] is not None else (
            f"none (more than 5 % of them did not settle by the {f['sample_s'] * 1e3:g} ms ADC sample)")
        print(f"    settling of the {sm['moved']} of {n} steps that moved an ADC net by >= 1 LSB: median "
              f"{ms(sm['median_s'])}, p95 {p95}, max of the settled {ms(sm['max_s'])}; {sm['not_settled']} not "
              f"settled by the {f['sample_s'] * 1e3:g} ms ADC sample")
    report["board/0"] = {"collisions": s.get("collisions"), "min_barrier": f["min_barrier"],
                         "real_time_factor_cpu": dur / f["cpu_s"], "cpu_s": f["cpu_s"], "answers": stat,
                         "settling": sm, "counters": f["counters"]}
    row, line = table_i_line(f["settling_s"], pots_written=f["pots_written"])
    print(f"    {line}")
    report["board/0"]["table_i"] = row


def table_i_line(settling_s, quantile: float = 0.95, pots_written=None) -> tuple:
    """(row, text) of Table I's hybrid row from a board's simulated per-step settling times ``settling_s`` (s,
    NaN = not settled; :func:`circuitqp.control.timing.table_i_from_board`: interface times from the parts'
    datasheets + the settling, counted once) against the paper's 0.6 ms. ``pots_written`` (one count per step):
    each step's SPI time counts the rheostats it wrote and the row is the ``quantile`` of the per-step times."""
    from circuitqp.control.timing import table_i_from_board
    r = table_i_from_board(settling_s, quantile=quantile, pots_written=pots_written)
    b = r["breakdown_ms"]
    over = "per-step times" if pots_written is not None else "settling times"
    if r["time_ms"] is None:
        return r, (f"Table I from the simulation: no hybrid step time — the p{quantile * 100:g} of the {over} is a "
                   f"step that did not settle by the ADC sample (paper: {r['paper_ms']:g} ms)")
    iface = r["time_ms"] - b["settle"]
    pots = "" if pots_written is None else f", {r['pots_written']} digipot writes"
    return r, (f"Table I from the simulation (p{quantile * 100:g} of the {over} over all {np.size(settling_s)} "
               f"steps): hybrid {r['time_ms']:.3f} ms = interface {iface:.3f} ms{pots} + settling "
               f"{b['settle']:.3f} ms (paper: {r['paper_ms']:g} ms) -> highest loop rate {r['loop_hz']:g} Hz "
               f"(max {r['max_hz']:.0f} Hz)")


def _fitted_model_flight(out_dir: str, quick: bool, report: dict) -> None:
    from circuitqp.control.flight import fly
    model = os.path.join(out_dir, "report_mav", "error_model.json")
    if not os.path.exists(model):
        raise CircuitQPError(f"{model}: the report stage wrote no error model")
    dur = 4.0 if quick else 20.0
    from circuitqp.errors import InputError
    rate = 1000.0
    print(f"  closed loop with the fitted error model: analog-model --error-model {model}, {dur:g} s")
    try:
        res = fly(rate, "analog-model", duration=dur, error_model=model)
    except InputError as exc:        # the fitted latency (settling p95) does not fit a 1 kHz period: say so, slow down
        print(f"    1000 Hz refused by the timing budget: {str(exc).split(':')[0]} ({str(exc).split('total ')[-1][:9]})")
        rate = 500.0
        res = fly(rate, "analog-model", duration=dur, error_model=model)
    s = json.loads(json.dumps(res.summary, default=_jsonable))
    report[f"mav/analog-model-fitted/{rate:g}"] = s
    b = s.get("budget_breakdown_s") or {}
    lat = float((s.get("backend") or {}).get("latency_s") or 0.0)
    src = "the model's settling p95" if lat > 0 and b.get("settle") == lat else "the calibrated settle term"
    print(f"    {rate:g} Hz: collisions {s.get('collisions')}, min barrier {s.get('min_barrier'):.4g}; computation "
          f"delay {b.get('total', float('nan')) * 1e3:.3g} ms (settling counted once: {src} "
          f"{b.get('settle', float('nan')) * 1e6:.3g} us)")


def _mav(out_dir: str, quick: bool, report: dict) -> None:
    from circuitqp.control.flight import fly_with_comparison
    from circuitqp.control.outputs import write_outputs
    dur = 4.0 if quick else 20.0
    for rate, backend in ((100.0, "digital"), (1000.0, "analog-model")):
        sub = os.path.join(out_dir, f"mav_{backend}_{rate:g}hz")
        what = " (iid Gaussian error, 1 % of each output's range: the backend's default)" \
            if backend == "analog-model" else ""
        print(f"  closed loop: {rate:g} Hz, backend {backend}{what}, {dur:g} s -> {sub}")
        res, compare = fly_with_comparison(rate, backend, duration=dur)
        s = res.summary
        title = f"{rate:g} Hz, {backend}: collisions {s['collisions']}, min B {s['min_barrier']:.3g}"
        write_outputs(res, sub, s, title=title, compare=compare)
        s = json.loads(json.dumps(s, default=_jsonable))
        report[f"mav/{backend}/{rate:g}"] = s
        print(f"    collisions {s.get('collisions')}, min barrier {s.get('min_barrier'):.4g}, "
              f"real-time factor {s.get('real_time_factor', float('nan')):.3g}")


def _report(out_dir: str, quick: bool, report: dict) -> None:
    import shutil

    from circuitqp.analysis.montecarlo import ResumeMismatchError
    from circuitqp.analysis.report import report as run_report
    from circuitqp.control.qp_builder import mav_qp_example
    from circuitqp.io.json_io import save_json
    sub = os.path.join(out_dir, "report_mav")
    n = 200 if quick else 1000
    prob = os.path.join(out_dir, "mav_clf_cbf_qp.json")
    save_json(mav_qp_example(), prob)
    print(f"  accuracy report: {prob}, {n} samples -> {sub}")
    try:
        s = run_report(prob, sub, samples=n, no_progress=True)
    except ResumeMismatchError as exc:
        # the demo's own folder holds samples of another configuration (an earlier version or design): the demo
        # owns out/demo/report_mav, so it starts that report anew rather than failing or mixing configurations
        print(f"    {sub} held another configuration's samples ({exc}); starting the report anew")
        shutil.rmtree(sub)
        s = run_report(prob, sub, samples=n, no_progress=True)
    report["report/mav"] = s
    st = s.get("settling_time_s") or {}
    def g(v, unit=""):
        return "n/a" if v is None else f"{v:.3g}{unit}"
    sett = s.get("settling") or {}
    us = lambda v: "n/a" if v is None else f"{v * 1e6:.3g} us"
    n_ok = round(s["dc_valid_fraction"] * s["samples"])
    print(f"    NIC design {s.get('nic_design')}: DC RMS error {g(s.get('rms_error'))}, "
          f"{g(s.get('rms_error_pct_range'))} % of range over the {n_ok} of {s.get('samples')} samples with an "
          f"operating point; op-amp realization, {s.get('settling_samples')} samples, DAC update from rest: settling "
          f"median {us(st.get('median'))}, p95 {us(st.get('p95'))} ({sett.get('not_settled', 'n/a')} not "
          f"settled); stable fraction {g(s.get('stable_fraction'))}")


def _fig6(out_dir: str, quick: bool, report: dict, files: dict) -> None:
    from circuitqp import fig6
    dur = 4.0 if quick else 12.0
    png = os.path.join(out_dir, "fig6.png")
    print(f"  Section V / Fig. 6: circuitqp.fig6.reproduce, {dur:g} s -> {png}")
    cfg = fig6.Fig6Config(duration=dur, seed=0, rate_hz=1000.0, budget_s=min(0.6e-3, 1.0 / 1000.0))
    f6, results = fig6.reproduce(cfg)
    f6["figure"] = png
    files[png] = fig6.figure_png(results)
    report["fig6"] = f6
    print(f"    RMS error of mu_qp, % of range: prototype (calibrated crosstalk) "
          f"{f6['rms_error_pct_range']['prototype']:.3g}, improved layout "
          f"{f6['rms_error_pct_range']['improved']:.3g}")


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return float(o)


def run_demo(out_dir: str = "out/demo", quick: bool = False) -> int:
    """Run the demo into ``out_dir`` (``quick``: 4 s flights, 200 report samples, a 3 s board flight, 4 s Fig. 6
    flight); returns the exit code: 0, 4 when an answer failed its KKT certificate (the exact-Hessian circuits
    against casadi, the refinement's final round), else 1 when a stage failed (the failures are in
    demo_summary.json)."""
    from circuitqp.fileio import atomic_write_many, check_output_dir
    check_output_dir(out_dir, "--out")
    os.makedirs(out_dir, exist_ok=True)
    report, files, failed = {}, {}, {}
    print("circuitqp demo — QP -> analog resistor array -> SPICE, verified against casadi (daqp)")
    for stage, fn in (("verify", lambda: _verify(out_dir, report, files)),
                      ("transient", lambda: _transient(report)),
                      ("refine", lambda: _refine(quick, report)),
                      ("mav", lambda: _mav(out_dir, quick, report)),
                      ("report", lambda: _report(out_dir, quick, report)),
                      ("fitted-model flight", lambda: _fitted_model_flight(out_dir, quick, report)),
                      ("board", lambda: _board(out_dir, quick, report)),
                      ("fig6", lambda: _fig6(out_dir, quick, report, files))):
        try:
            fn()
        except CircuitQPError as exc:
            failed[stage] = f"{type(exc).__name__}: {exc}"
            print(f"    failed: {failed[stage]}")
    if failed:
        report["failed"] = failed
    files[os.path.join(out_dir, "demo_summary.json")] = json.dumps(report, indent=1, default=_jsonable)
    atomic_write_many(files)
    print(f"  wrote {out_dir}/ (netlists, readout maps, demo_summary.json)")
    if any(v.startswith("CertificateError") for v in failed.values()):
        return 4            # an answer failed its certificate (the CLI's exit code for that)
    return 1 if failed else 0
