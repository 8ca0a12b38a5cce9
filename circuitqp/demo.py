"""``circuitqp demo``: the main job. Synthesizes the MAV CLF-CBF-QP and the Section V saturation QP circuits,
verifies them (exact piecewise-linear DC and stock ngspice in the killable worker) against the casadi reference,
writes the netlists, flies the closed-loop MAV scenario, runs the accuracy report and reproduces Fig. 6 — all
through library calls (no subcommand strings, no subprocess besides the ngspice worker).

    from circuitqp.demo import run_demo
    run_demo("out/demo", quick=True)

Files in OUT: the netlists + readout maps, fig6.png and demo_summary.json (written together at the end), the
folders mav_<backend>_<rate>hz/ and report_mav/ (each replaced as a whole by its stage), mav_clf_cbf_qp.json.
A stage that fails is reported (``failed: ...``) and the demo exits 1 after writing what succeeded.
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
    for name, make in (("mav_clf_cbf_qp", mav_qp_example), ("mav_saturation_qp", saturation_qp_example)):
        qp = make()
        ref = solve_reference(qp)
        for method in ("exact", "paper"):
            t0 = time.perf_counter()
            design = synthesize(qp, hessian=method)
            t_syn = time.perf_counter() - t0
            x_ideal = design.solve_ideal()
            x_ng = design.netlist.readout.apply(run_op_isolated(design.netlist, timeout=30))
            scale = max(1.0, float(np.abs(ref.x).max()))
            e_i = float(np.abs(x_ideal - ref.x).max() / scale)
            e_n = float(np.abs(x_ng - ref.x).max() / scale)
            if method == "exact":
                path = os.path.join(out_dir, f"{name}.cir")
                files[path] = write_spice(design.netlist)
                files[readout_path(path)] = json.dumps(design.netlist.readout.to_json(), indent=1) + "\n"
            print(f"  {design.summary_line()}")
            print(f"    synth {t_syn * 1e3:.1f} ms | ideal-circuit rel. error {e_i:.2e} | ngspice .op rel. error "
                  f"{e_n:.2e} | x_ref = {np.array2string(ref.x, precision=4)}")
            report[f"{name}/{method}"] = {**design.summary(), "ideal_rel_error": e_i, "ngspice_rel_error": e_n}


def _mav(out_dir: str, quick: bool, report: dict) -> None:
    from circuitqp.control.flight import fly_with_comparison
    from circuitqp.control.outputs import write_outputs
    dur = 4.0 if quick else 20.0
    for rate, backend in ((100.0, "digital"), (1000.0, "analog-model")):
        sub = os.path.join(out_dir, f"mav_{backend}_{rate:g}hz")
        print(f"  closed loop: {rate:g} Hz, backend {backend}, {dur:g} s -> {sub}")
        res, compare = fly_with_comparison(rate, backend, duration=dur)
        s = res.summary
        title = f"{rate:g} Hz, {backend}: collisions {s['collisions']}, min B {s['min_barrier']:.3g}"
        write_outputs(res, sub, s, title=title, compare=compare)
        s = json.loads(json.dumps(s, default=_jsonable))
        report[f"mav/{backend}/{rate:g}"] = s
        print(f"    collisions {s.get('collisions')}, min barrier {s.get('min_barrier'):.4g}, "
              f"real-time factor {s.get('real_time_factor', float('nan')):.3g}")


def _report(out_dir: str, quick: bool, report: dict) -> None:
    from circuitqp.analysis.report import report as run_report
    from circuitqp.control.qp_builder import mav_qp_example
    from circuitqp.io.json_io import save_json
    sub = os.path.join(out_dir, "report_mav")
    n = 200 if quick else 1000
    prob = os.path.join(out_dir, "mav_clf_cbf_qp.json")
    save_json(mav_qp_example(), prob)
    print(f"  accuracy report: {prob}, {n} samples -> {sub}")
    s = run_report(prob, sub, samples=n, no_progress=True)
    report["report/mav"] = s
    st = s.get("settling_time_s") or {}
    print(f"    RMS error {s.get('rms_error')}, {s.get('rms_error_pct_range')} % of range, "
          f"{s.get('samples')} samples; settling median {st.get('median')} s, p95 {st.get('p95')} s; "
          f"stable fraction {s.get('stable_fraction')}")


def _fig6(out_dir: str, quick: bool, report: dict, files: dict) -> None:
    from circuitqp.analysis import fig6
    dur = 4.0 if quick else 12.0
    png = os.path.join(out_dir, "fig6.png")
    print(f"  Section V / Fig. 6: circuitqp.analysis.fig6.reproduce, {dur:g} s -> {png}")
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
    """Run the demo into ``out_dir`` (``quick``: 4 s flights, 200 report samples, 4 s Fig. 6 flight); returns the
    exit code (0, or 1 when a stage failed; the failures are in demo_summary.json)."""
    from circuitqp.fileio import atomic_write_many, check_output_dir
    check_output_dir(out_dir, "--out")
    os.makedirs(out_dir, exist_ok=True)
    report, files, failed = {}, {}, {}
    print("circuitqp demo — QP -> analog resistor array -> SPICE, verified against casadi (daqp)")
    _verify(out_dir, report, files)
    for stage, fn in (("mav", lambda: _mav(out_dir, quick, report)),
                      ("report", lambda: _report(out_dir, quick, report)),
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
    return 1 if failed else 0
