"""Shared Maros–Meszaros problems through the array: the realizable ones match casadi through the ideal circuit
(1e-6 relative) and through ngspice .op (1e-5 relative, the export goal of issue 10; measured ≤ 7.2e-8 — see docs/reliability.md); the
unrealizable ones fail with the named exception. Lists come from tools/mm_realizability.py."""
from __future__ import annotations

import re

import numpy as np
import pytest

from circuitqp.errors import NotPositiveDefiniteError, RangeError
from circuitqp.io import load_problem
from circuitqp.reference import solve_reference
from circuitqp.sim.ngspice_proc import run_op_isolated as run_op   # killable worker: a stuck .op cannot block
from circuitqp.synth import synthesize

# every realizable problem: ngspice .op on the exported netlist within 1e-5 (measured ≤ 7.2e-8, docs/reliability.md)
REALIZABLE = ("HS268", "S268", "QPTEST", "QPCBLEND", "DUALC1")
# singular-H problems that synthesize with regularize = f * max|H_ij| (ideal circuit vs the regularized optimum)
REGULARIZED = {"TAME": 1e-2, "HS51": 1e-2, "HS52": 1e-4}


def _rel(x, ref) -> float:
    return float(np.abs(x - ref).max() / max(1.0, float(np.abs(ref).max())))


def _reference(qp):
    """daqp, or qpoases when daqp's point is the less feasible (daqp reports success at a point 6e-6 outside
    QPCBLEND's constraints)."""
    ref = solve_reference(qp)
    if qp.max_violation(ref.x) > 1e-9 * max(1.0, float(np.abs(ref.x).max())):
        alt = solve_reference(qp, "qpoases")
        if qp.max_violation(alt.x) < qp.max_violation(ref.x):
            return alt
    return ref


@pytest.mark.parametrize("name", sorted(REALIZABLE))
def test_realizable_problem_matches_reference(mm_dir, name):
    qp = load_problem(mm_dir / f"{name}.mat")
    ref = _reference(qp)
    d = synthesize(qp)
    assert _rel(d.solve_ideal(), ref.x) < 1e-6
    x = d.netlist.readout.apply(run_op(d.netlist, timeout=60))
    assert x.shape == (qp.n,) and np.all(np.isfinite(x))
    err = _rel(x, ref.x)
    assert err < 1e-5, f"{name}: ngspice .op error {err:.2e}"


@pytest.mark.parametrize("name", sorted(REGULARIZED))
def test_regularized_problem_matches_regularized_reference(mm_dir, name):
    qp = load_problem(mm_dir / f"{name}.mat")
    with pytest.raises(NotPositiveDefiniteError):
        synthesize(qp)
    eps = REGULARIZED[name] * float(abs(qp.H).max())
    d = synthesize(qp, regularize=eps)
    ref = _reference(qp.check_convex(eps))
    assert _rel(d.solve_ideal(), ref.x) < 1e-6


def test_singular_hessian_names_smallest_eigenvalue(mm_dir):
    qp = load_problem(mm_dir / "HS51.mat")
    with pytest.raises(NotPositiveDefiniteError) as ei:
        synthesize(qp)
    msg = str(ei.value)
    lam = float(re.search(r"smallest eigenvalue (\S+)", msg).group(1))
    assert abs(lam) <= 1e-12 * float(abs(qp.H).max())          # it is singular, as reported
    assert "--regularize" in msg


@pytest.mark.parametrize("name", ["DUAL1", "DUAL4"])
def test_row_dynamic_range_names_row_and_variable(mm_dir, name):
    qp = load_problem(mm_dir / f"{name}.mat")
    with pytest.raises(RangeError) as ei:
        synthesize(qp)
    m = re.search(r"row (\d+) \((upper|lower) bound of x(\d+)\): coefficients span a dynamic range of (\S+) "
                  r"\(sum/min\), the resistor range \[100, 1e\+07\] ohm allows (\S+)", str(ei.value))
    assert m, str(ei.value)
    assert int(m.group(3)) < qp.n
    assert float(m.group(4)) > float(m.group(5))


def test_shaping_range_names_resistor(mm_dir):
    qp = load_problem(mm_dir / "DUALC5.mat")
    with pytest.raises(RangeError) as ei:
        synthesize(qp)
    m = re.search(r"shaping resistor z(\d+)-0 \(ground\) needs (\S+) ohm, outside \[100, 1e\+07\] ohm",
                  str(ei.value))
    assert m, str(ei.value)
    assert int(m.group(1)) < qp.n and float(m.group(2)) < 100


def test_off_guard_keeps_optimum_and_lifts_degenerate_rows(mm_dir):
    """QPCBLEND's optimum is a degenerate vertex (more active rows than the rank of their matrix); the ideal circuit
    leaves some diodes at 0 V with zero current, which makes ngspice's Newton Jacobian singular. The guard loosens
    exactly those zero-multiplier rows: the ideal solution is unchanged and every non-conducting diode ends up
    reverse-biased by at least the guard (or its input sits at the rail)."""
    from circuitqp.array import INEQ
    from circuitqp.sim.dc import solve_dc
    from circuitqp.synth import ArrayConfig
    qp = load_problem(mm_dir / "QPCBLEND.mat")
    ref = _reference(qp)
    Ai = qp.A_ineq.toarray()
    slack = qp.b_ineq - Ai @ ref.x
    act = np.vstack([qp.A_eq.toarray(), Ai[np.abs(slack) < 1e-9], np.eye(qp.n)[np.abs(ref.x - qp.lb) < 1e-9]])
    assert act.shape[0] > np.linalg.matrix_rank(act)          # degenerate vertex: dependent active rows
    plain = synthesize(qp, config=ArrayConfig(off_guard=0.0))
    guarded = synthesize(qp)
    cfg = guarded.config
    rail = cfg.v_rail * (1 - cfg.headroom)
    for d in (plain, guarded):
        assert _rel(d.solve_ideal(), ref.x) < 1e-6
    def reverse(d):
        op = solve_dc(d.netlist, check=False, initial_on=d.dc_on)
        return {i: op.voltages[f"c{i}"] - op.voltages[f"m{i}"] for i in range(d.array.rows)
                if d.array.kind[i] == INEQ and not op.diode_on[f"DR{i}"]}
    before, after = reverse(plain), reverse(guarded)
    assert min(-v for v in before.values()) < cfg.off_guard     # some rows sat on the edge without the guard
    vin = {c.meta["row"]: c.value for c in guarded.netlist.by_role("rowsrc")}
    for i, v in after.items():
        assert -v >= cfg.off_guard * (1 - 1e-6) or vin[i] >= rail * (1 - 1e-12), (i, v)


# ---------------------------------------------------------------------------------------------- refinement (issue 14)
# Small vendored problems the refinement rounds solve on the ideal engine: HS51 (singular H, one equality block),
# HS52 (singular H, rho from the rule), QAFIRO (an LP with 8 equality and 17 inequality rows). The full 52-problem
# table is tools/bench_refine.py mm (docs/refinement.md, "Maros–Meszaros").
REFINED = ("HS51", "HS52", "QAFIRO")


@pytest.mark.parametrize("name", REFINED)
def test_refinement_solves_small_mm_problem_to_certificate(mm_dir, name, monkeypatch):
    import circuitqp.synth as synth_mod
    from circuitqp.certificate import certify
    from circuitqp.refine import refine

    calls = {"n": 0}
    real = synth_mod.synthesize

    def counting(*a, **kw):          # the real synthesis, counted: the rounds must not re-synthesize
        calls["n"] += 1
        return real(*a, **kw)

    monkeypatch.setattr(synth_mod, "synthesize", counting)
    qp = load_problem(mm_dir / f"{name}.mat")
    daqp, qpoases = solve_reference(qp, "daqp"), solve_reference(qp, "qpoases")
    f_ref = min(daqp.objective, qpoases.objective)
    assert abs(daqp.objective - qpoases.objective) <= 1e-6 * max(1.0, abs(f_ref))   # the two references agree
    seen = []

    def stop(rr):
        seen.append(calls["n"])
        return rr.obj_error <= 1e-6 and rr.certificate.primal_infeasibility <= 1e-6

    r = refine(qp, engine="ideal", rounds=50, stop_kkt=1e-12, stop_when=stop)
    assert r.rho > 0                                     # singular H: proximal rounds
    last = r.rounds[-1]
    # the verdict on the ORIGINAL problem, certified again here from the returned x and multipliers
    m = last.multipliers
    cert = certify(qp, last.x, m["ineq"], m["eq"], m["lb"], m["ub"], tol=1e-6)
    assert cert.primal_infeasibility <= 1e-6
    assert abs(qp.objective(last.x) - f_ref) / max(1.0, abs(f_ref)) <= 1e-6
    assert last.k <= 50
    # every round after round 0 is a DAC update + settling + ADC read on the same circuit: no synthesis, the
    # same conductances, and the modelled time is exactly that breakdown
    assert len(set(seen)) == 1 and seen[0] >= 1
    for rr in r.rounds:
        assert rr.conductances_fixed
        assert set(rr.time) == {"dac", "dac_settle", "settle", "adc", "total"}
        assert rr.time["total"] == pytest.approx(rr.time["dac"] + rr.time["dac_settle"] + rr.time["settle"]
                                                 + rr.time["adc"], rel=1e-12)


def test_span_scaling_fits_rows_column_scaling_leaves_out_of_range(mm_dir):
    """PRIMALC2's widest row spans 2.2e5 (sum/min); the geometric-mean column scaling leaves 1.2e5 > 1e5 (the
    resistor range), the LP scaling brings every row inside, and synthesis then gets past the row scaling."""
    from circuitqp.refine import _scaled_qp, column_scaling, max_row_span, span_scaling
    qp = load_problem(mm_dir / "PRIMALC2.mat")
    limit = 10e6 / 100.0
    assert max_row_span(qp) > limit
    with pytest.raises(RangeError, match="coefficients span"):
        synthesize(qp, regularize=1.0)
    assert max_row_span(_scaled_qp(qp, column_scaling(qp))) > limit
    d = span_scaling(qp)
    qs = _scaled_qp(qp, d)
    assert max_row_span(qs) <= limit
    # exact change of variables: objective and row residuals of x equal those of y = x / d
    x = solve_reference(qp).x
    y = x / d
    assert qs.objective(y) == pytest.approx(qp.objective(x), rel=1e-12, abs=1e-12)
    assert np.allclose(qs.A_ineq @ y, qp.A_ineq @ x, rtol=1e-12, atol=1e-12 * float(np.abs(qp.A_ineq @ x).max()))


def test_rho_ladder_skips_errors_rho_cannot_fix(mm_dir):
    """A row-span RangeError is not retried with a larger rho (rows do not contain rho); a shaping-resistor one
    is."""
    from circuitqp.refine import _rho_can_fix
    qp = load_problem(mm_dir / "PRIMALC2.mat")
    with pytest.raises(RangeError) as row_err:
        synthesize(qp, regularize=1.0)
    assert not _rho_can_fix(row_err.value)
    with pytest.raises(RangeError) as shape_err:
        synthesize(load_problem(mm_dir / "DUALC5.mat"))
    assert "shaping resistor" in str(shape_err.value) and _rho_can_fix(shape_err.value)
