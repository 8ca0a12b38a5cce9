"""The report's "board" array (``analysis.report.board_array``): synthesized inside the NIC op-amps' output swing and
with every NIC's DC headroom raised to ``MIN_NIC_HEADROOM``, so the default ``--nic-design reference`` (ADA4807,
auto compensation, no blanket margin) has a DC operating point and is stable on its tolerance draws."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis_common import MAV

from circuitqp.analysis import report as R
from circuitqp.io import load_problem
from circuitqp.realize import RAIL_GUARD, nic_headroom
from circuitqp.reference import solve_reference


@pytest.fixture(scope="module")
def mav():
    qp = load_problem(MAV)
    cfg = R.array_config(["ADA4807"], 5.0, 0.1)
    d, info = R.board_array(qp, cfg)
    return qp, cfg, d, info


def test_array_config_is_the_op_amp_swing_at_the_low_rail():
    from circuitqp.devices.opamp import opamp_model
    for part in ("ADA4807", "OPA2365", "TLV9062"):
        m = opamp_model(part)
        c = R.array_config([part], 5.0, 0.1)
        assert c.v_rail == pytest.approx(min(m.v_pos, -m.v_neg) * 0.95 - m.swing - RAIL_GUARD)
        # the largest synthesized value, moved by the input spread and amplified by (1 + R1/R2), is the swing
        assert c.v_rail * (1 - c.headroom) * 1.1 * (1 + R.REFERENCE["nic_ratio"]) == pytest.approx(c.v_rail)
    # several parts: the tightest one decides
    both = R.array_config(["ADA4807", "OPA2365"], 5.0, 0.1)
    assert both.v_rail == min(R.array_config([p], 5.0, 0.1).v_rail for p in ("ADA4807", "OPA2365"))
    with pytest.raises(R.ReportError, match="rail-tol"):
        R.array_config(["ADA4807"], 100.0, 0.1)


def test_board_array_keeps_the_optimum_the_swing_and_the_headroom(mav):
    qp, cfg, d, info = mav
    x_ref = np.asarray(solve_reference(qp).x, float)
    assert np.allclose(d.solve_ideal(), x_ref, atol=1e-6 * max(1.0, np.abs(x_ref).max()))
    # every node and row input inside the synthesized target (swing / ((1 + spread)(1 + R1/R2)))
    from circuitqp.sim.dc import solve_dc
    v = solve_dc(d.netlist, check=False).voltages
    target = cfg.v_rail * (1 - cfg.headroom)
    assert max(abs(x) for x in v.values()) <= target * (1 + 1e-9)
    assert max(abs(c.value) for c in d.netlist.by_role("rowsrc")) <= target * (1 + 1e-9)
    # headroom recomputed from the netlist: every row, where it is and as if its diode conducted
    h = nic_headroom(d.netlist)
    hc = R.conducting_headroom(d.netlist)
    worst = min(min(h[r], hc.get(r, 1.0)) for r in h)
    assert info["headroom_met"] and worst >= R.MIN_NIC_HEADROOM
    assert worst == pytest.approx(min(info["nic_headroom"].values()))
    assert info["row_factors"] and all(f > 1 for f in info["row_factors"].values())


def test_default_array_has_rows_without_headroom():
    """Why the board array exists: the default synthesis leaves NICs that turn on with ~0 headroom."""
    from circuitqp.synth import synthesize
    d = synthesize(load_problem(MAV))
    hc = R.conducting_headroom(d.netlist)
    assert min(hc.values()) < 0.01 < R.MIN_NIC_HEADROOM


@settings(max_examples=6, deadline=None)
@given(rows=st.lists(st.integers(0, 15), min_size=1, max_size=4, unique=True),
       f=st.floats(1.5, 8.0))
def test_row_factors_keep_the_solution(rows, f):
    """Scaling rows before the Hessian shaping is an exact reduction: the ideal circuit's answer is unchanged."""
    qp = load_problem(MAV).check_convex(0.0)
    cfg = R.array_config(["ADA4807"], 5.0, 0.1)
    base = R._synthesize(qp, cfg, {})
    origin = [tuple(o) for o in base.array.row_origin]
    d = R._synthesize(qp, cfg, {origin[r]: f for r in rows})
    assert np.allclose(d.solve_ideal(), base.solve_ideal(), atol=1e-7)


def test_reference_design_realizes_and_is_stable_on_varied_samples(mav, tmp_path):
    """The report's main sweep (``--nic-design reference``: DC margin 0, ADA4807, auto compensation) on the board
    array: every sample has a DC operating point, realizes within the op-amp swing and is stable."""
    from circuitqp.analysis.montecarlo import run_sweep
    qp, cfg, d, _ = mav
    a = R.ReportConfig(problem=MAV, out=str(tmp_path))
    assert a.nic_design == "reference" and a.nic_margin == 0.0
    vs = R._base(a.tolerance, a.nic_margin) + R._realized(a, 0.0)
    res = run_sweep(qp, vs, 3, str(tmp_path / "s.jsonl"), scheduler="inline", design=d, input_spread=0.1,
                    dynamic=R._dyn(a, 3), progress=False)
    assert all(r["ok"] for r in res.records)
    assert [r.get("dyn_error") for r in res.records] == [None] * 3
    assert all(r["stable"] is True and r["settling_time_s"] is not None for r in res.records)


def test_zero_state_start_equals_the_rest_state(mav):
    """The dynamic evaluation's fallback from rest (``uic`` when the rest state's degenerate operating point fails):
    from the zero state the varied, realized board settles to the same answer as from its rest operating point
    (within one 12-bit LSB of each output's range)."""
    from circuitqp.analysis.dynamic import DynamicConfig, quiet, realize_sample
    from circuitqp.analysis.montecarlo import prepare, sample_rngs
    from circuitqp.board import variations as V
    from circuitqp.realize import copy_netlist, input_step
    from circuitqp.sim.transient import transient
    qp, _, d, _ = mav
    prob = prepare(qp, d)
    a = R.ReportConfig(problem=MAV, out="unused")
    vs = V.parse_variations(R._base(a.tolerance, a.nic_margin) + R._realized(a, 0.0))
    _, rng = sample_rngs(0, 0)
    r = realize_sample(V.apply_variations(prob.netlist, vs, rng), DynamicConfig.from_json(R._dyn(a, 1)), vs, rng)
    q, _ = quiet(r)
    srcs = {c.name: c.value for c in q.by_role("rowsrc")}
    pre = copy_netlist(q)
    for name in srcs:
        pre[name].value = 0.0
    st = input_step(pre, srcs, t_rise=1e-9)
    runs = [transient(st, 2e-6, 4e-4, uic=u) for u in (False, True)]
    assert all(res.stable for res in runs)
    x = [res.readout(q.readout)[:, -1] for res in runs]
    lsb = prob.out_range / 4096
    fin = np.isfinite(lsb)
    assert np.all(np.abs(x[0] - x[1])[fin] <= lsb[fin])
