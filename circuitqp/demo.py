"""``circuitqp demo``: the main job. Synthesizes the MAV CLF-CBF-QP and the Section V saturation QP circuits,
verifies them (exact piecewise-linear DC and stock ngspice) against the casadi reference, writes the netlists,
and runs the closed-loop MAV scenario when the control package is present."""
from __future__ import annotations

import json
import os
import time

import numpy as np


def run_demo(out_dir: str = "out/demo", quick: bool = False) -> int:
    from circuitqp.control.qp_builder import mav_qp_example, saturation_qp_example
    from circuitqp.netlist.ir import atomic_write_many
    from circuitqp.reference import solve_reference
    from circuitqp.sim.ngspice_proc import run_op_isolated
    from circuitqp.synth import synthesize

    os.makedirs(out_dir, exist_ok=True)
    report = {}
    print("circuitqp demo — QP -> analog resistor array -> SPICE, verified against casadi (daqp)")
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
                design.netlist.write(os.path.join(out_dir, f"{name}.cir"))
            print(f"  {design.summary_line()}")
            print(f"    synth {t_syn * 1e3:.1f} ms | ideal-circuit rel. error {e_i:.2e} | ngspice .op rel. error "
                  f"{e_n:.2e} | x_ref = {np.array2string(ref.x, precision=4)}")
            report[f"{name}/{method}"] = {**design.summary(), "ideal_rel_error": e_i, "ngspice_rel_error": e_n}
    try:
        from circuitqp.control import cli_mav  # noqa: F401
        have_mav = True
    except ImportError:
        have_mav = False
    if have_mav:
        from circuitqp.cli import main as cli_main
        dur = "4" if quick else "20"
        for rate, backend in (("100", "digital"), ("1000", "analog-model")):
            sub = os.path.join(out_dir, f"mav_{backend}_{rate}hz")
            print(f"  closed loop: circuitqp mav --rate {rate} --backend {backend} --duration {dur} --out {sub}")
            rc = cli_main(["mav", "--rate", rate, "--backend", backend, "--out", sub, "--duration", dur])
            summ = os.path.join(sub, "summary.json")
            if rc == 0 and os.path.exists(summ):
                s = json.load(open(summ))
                report[f"mav/{backend}/{rate}"] = s
                print(f"    collisions {s.get('collisions')}, min barrier {s.get('min_barrier'):.4g}, "
                      f"real-time factor {s.get('real_time_factor', float('nan')):.3g}")
    try:
        from circuitqp.analysis import cli_report  # noqa: F401
        have_report = True
    except ImportError:
        have_report = False
    if have_report:
        from circuitqp.cli import main as cli_main
        sub = os.path.join(out_dir, "report_mav")
        n = "200" if quick else "1000"
        prob = os.path.join(out_dir, "mav_clf_cbf_qp.json")
        from circuitqp.io.json_io import save_json
        save_json(mav_qp_example(), prob)
        print(f"  accuracy report: circuitqp report {prob} --samples {n} --out {sub} --no-progress")
        rc = cli_main(["report", prob, "--samples", n, "--out", sub, "--no-progress"])
        summ = os.path.join(sub, "summary.json")
        if rc == 0 and os.path.exists(summ):
            s = json.load(open(summ))
            report["report/mav"] = s
            st = s.get("settling_time_s") or {}
            print(f"    RMS error {s.get('rms_error')}, {s.get('rms_error_pct_range')} % of range, "
                  f"{s.get('samples')} samples; settling median {st.get('median')} s, p95 {st.get('p95')} s; "
                  f"stable fraction {s.get('stable_fraction')}")
    tool = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools", "reproduce_fig6.py")
    if os.path.exists(tool):
        import subprocess
        import sys
        dur = "4" if quick else "12"
        png = os.path.join(out_dir, "fig6.png")
        print(f"  Section V / Fig. 6: tools/reproduce_fig6.py --duration {dur} --out {png} --json")
        pr = subprocess.run([sys.executable, tool, "--duration", dur, "--out", png, "--json"], capture_output=True,
                            text=True, timeout=1800)
        lines = [ln for ln in pr.stdout.splitlines() if ln.startswith("{")]
        if pr.returncode == 0 and lines:
            f6 = json.loads(lines[-1])
            report["fig6"] = f6
            print(f"    RMS error of mu_qp, % of range: prototype (calibrated crosstalk) "
                  f"{f6['rms_error_pct_range']['prototype']:.3g}, improved layout "
                  f"{f6['rms_error_pct_range']['improved']:.3g}")
        else:
            print(f"    failed (exit {pr.returncode}): {pr.stderr.strip().splitlines()[-1:] }")
    atomic_write_many({os.path.join(out_dir, "demo_summary.json"): json.dumps(report, indent=1, default=float)})
    print(f"  wrote {out_dir}/ (netlists, readout maps, demo_summary.json)")
    return 0
