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
