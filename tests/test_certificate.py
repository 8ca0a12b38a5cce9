"""KKT answer certificates (circuitqp.certificate) and the multipliers read back from the circuit (Readout.duals,
Design.answer): the ideal circuit's multipliers are casadi/daqp's, the certificate passes on right answers and
fails, naming condition and row, on wrong ones."""
import json

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from circuitqp.certificate import (CONDITIONS, Certificate, certify, certify_transient, certify_voltages,
                                   default_tol, estimate_duals)
from circuitqp.errors import CertificateError, CircuitQPError, InputError, RangeError, ShapeError
from circuitqp.netlist.ir import Readout
from circuitqp.qp import QP
from circuitqp.reference import solve_reference
from circuitqp.sim.dc import solve_dc
from circuitqp.synth import Answer, synthesize
from circuitqp.testing import random_qp

# multipliers of two solvers (daqp, the circuit's exact DC) agree to this, relative to the largest multiplier
DUAL_RTOL = 1e-6


def ref_duals(qp, ref):
    """casadi's (lam_a, lam_x) in the certificate's convention."""
    p = qp.p
    return {"ineq": ref.lam_a[:p], "eq": ref.lam_a[p:], "lb": np.maximum(-ref.lam_x, 0.0),
            "ub": np.maximum(ref.lam_x, 0.0)}


def ideal_answer(design, reference_x=None, tol=None):
    op = solve_dc(design.netlist, check=False, initial_on=design.dc_on)
    return design.answer(op.voltages, reference_x=reference_x, tol=tol), op


def dual_gap(a: dict, b: dict) -> float:
    scale = max(1.0, max(float(np.abs(v).max(initial=0.0)) for v in b.values()))
    return max(float(np.abs(a[k] - b[k]).max(initial=0.0)) for k in b) / scale


# ------------------------------------------------------------------------------------------------ circuit duals
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 8), p=st.integers(0, 10), q=st.integers(0, 3))
def test_ideal_circuit_multipliers_equal_reference_and_certify(seed, n, p, q):
    rng = np.random.default_rng(seed)
    qp = random_qp(rng, n=n, p=p, q=min(q, n - 1))
    ref = solve_reference(qp)
    try:
        design = synthesize(qp)
    except RangeError:
        assume(False)
    ans, _ = ideal_answer(design, reference_x=ref.x)
    cert = ans.certificate
    assert cert.ok, cert.failures
    assert cert.duals_source.startswith("circuit")
    assert cert.rel_error <= 1e-8
    assert dual_gap(ans.duals, ref_duals(qp, ref)) <= DUAL_RTOL
    # a wrong answer fails: move x by 1e-4 of its size along a seeded random direction (multipliers kept)
    d = rng.normal(size=qp.n)
    x_bad = ans.x + 1e-4 * max(1.0, float(np.abs(ans.x).max())) * d / np.abs(d).max()
    bad = certify(qp, x_bad, **{f"y_{k}": v for k, v in ans.duals.items()}, reference_x=ref.x)
    assert not bad.ok
    assert {f["condition"] for f in bad.failures} & {"primal_infeasibility", "stationarity", "rel_error"}


def test_fixed_variables_dependent_rows_and_vacuous_rows_map_back():
    """lb = ub (a 'fixed' row), a duplicated equality row (dropped by OneSidedRows), b_ineq = +inf rows and
    infinite bounds: the circuit's multipliers still certify against the original QP and match daqp's force."""
    rng = np.random.default_rng(7)
    n = 5
    M = rng.normal(size=(n, n))
    H = M @ M.T / n + np.eye(n)
    A = rng.normal(size=(4, n))
    x0 = rng.normal(size=n)
    b = A @ x0 + np.array([0.1, np.inf, 0.3, np.inf])
    E = rng.normal(size=(1, n))
    E2 = np.vstack([E, 2 * E])                                  # dependent: OneSidedRows keeps one
    lb = np.array([-np.inf, x0[1], -3.0, -np.inf, x0[4] - 1])
    ub = np.array([np.inf, x0[1], 3.0, x0[3] + 0.05, np.inf])  # x1 fixed
    qp = QP(H, rng.normal(size=n) * 3, A, b, E2, E2 @ x0, lb=lb, ub=ub, name="mixed")
    ref = solve_reference(qp)
    design = synthesize(qp)
    ans, _ = ideal_answer(design, reference_x=ref.x)
    assert ans.certificate.ok, ans.certificate.failures
    assert ans.duals["ineq"][[1, 3]].tolist() == [0.0, 0.0]     # vacuous rows carry nothing
    # the fixed variable's multiplier is split by sign into lb/ub, never both
    assert min(ans.duals["lb"][1], ans.duals["ub"][1]) == 0.0
    # dependent equality rows: multipliers are not unique, their force is
    rd = ref_duals(qp, ref)
    force = lambda y: qp.A_eq.T @ y["eq"] + qp.A_ineq.T @ y["ineq"] + y["ub"] - y["lb"]   # noqa: E731
    assert np.abs(force(ans.duals) - force(rd)).max() <= DUAL_RTOL * max(1.0, np.abs(force(rd)).max())


def test_issue_example_wrong_answer_fails_naming_row():
    """Issue 10 item 1's QP: the ideal circuit certifies; a point 3 % off (as ngspice once returned) does not."""
    qp = QP(np.array([[4.0, 2.0], [2.0, 4.0]]), [-6.0, -8.0], A_eq=[[1.0, -1.0]], b_eq=[0.0])
    design = synthesize(qp)
    ans, op = ideal_answer(design, reference_x=[7 / 6, 7 / 6])
    assert ans.certificate.ok
    assert np.allclose(ans.x, 7 / 6, rtol=1e-12)
    # the wrong point x = (1.2043, 1.2043) with the circuit's multiplier: stationarity fails at a named variable
    bad = certify(qp, [1.2043, 1.2043], y_eq=ans.duals["eq"], reference_x=[7 / 6, 7 / 6], tol=default_tol("ngspice"))
    assert [f["condition"] for f in bad.failures] == ["stationarity", "rel_error"]
    with pytest.raises(CertificateError) as ei:
        bad.raise_if_failed()
    assert ei.value.exit_code == 4 and ei.value.certificate is bad
    assert str(ei.value).startswith("answer failed its certificate: stationarity at x")
    assert "> 1e-05" in str(ei.value)
    # voltages of a wrong operating point (one variable node moved) fail through Design.answer as well
    v = dict(op.voltages)
    v["z0"] += 0.01
    assert not design.answer(v).certificate.ok


def test_paper_hessian_falls_back_to_least_squares_and_says_so():
    """Few active rows (p = 2, q = 0): the paper method's stated O(1/d) Hessian error moves the answer, and the
    certificate, made with no allowance for it, fails stationarity (x is not the QP's optimum)."""
    qp = random_qp(np.random.default_rng(0), n=4, p=2, q=0)
    design = synthesize(qp, hessian="paper")
    ans, _ = ideal_answer(design, reference_x=solve_reference(qp).x)
    cert = ans.certificate
    assert cert.duals_source.startswith("least-squares") and "paper Hessian" in cert.duals_source
    assert design.hessian_error > 1e-3
    assert not cert.ok and "stationarity" in [f["condition"] for f in cert.failures]
    assert cert.rel_error > 1e-3


# ------------------------------------------------------------------------------------------------ certify() laws
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), c=st.floats(1e-3, 1e3), logr=st.lists(st.floats(-3, 3), min_size=30,
                                                                                 max_size=30))
def test_figures_are_invariant_to_objective_and_row_scaling(seed, c, logr):
    """Scaling the objective by c > 0 and each row by r_i > 0 (multipliers by c / r_i) leaves every figure
    unchanged: they are dimensionless."""
    rng = np.random.default_rng(seed)
    qp = random_qp(rng, n=5, p=6, q=2)
    ref = solve_reference(qp)
    x = ref.x + 1e-6 * rng.normal(size=qp.n)                    # slightly wrong: figures well above rounding
    y = ref_duals(qp, ref)
    r_in, r_eq = 10.0 ** np.array(logr[:qp.p]), 10.0 ** np.array(logr[10:10 + qp.q])
    qp2 = QP(c * qp.H, c * qp.f, sp.diags(r_in) @ qp.A_ineq, r_in * qp.b_ineq, sp.diags(r_eq) @ qp.A_eq,
             r_eq * qp.b_eq, lb=qp.lb, ub=qp.ub)
    a = certify(qp, x, y["ineq"], y["eq"], y["lb"], y["ub"], reference_x=ref.x)
    b = certify(qp2, x, c * y["ineq"] / r_in, c * y["eq"] / r_eq, c * y["lb"], c * y["ub"], reference_x=ref.x)
    for k in CONDITIONS:
        assert getattr(b, k) == pytest.approx(getattr(a, k), rel=1e-6, abs=1e-14), k


def test_estimated_duals_certify_the_optimum_and_reject_a_moved_point():
    rng = np.random.default_rng(3)
    for _ in range(5):
        qp = random_qp(rng)
        ref = solve_reference(qp)
        cert = certify(qp, ref.x)
        assert cert.ok, cert.failures
        assert cert.duals_source.startswith("least-squares")
        y = estimate_duals(qp, ref.x)
        assert dual_gap(dict(zip(("ineq", "eq", "lb", "ub"), y)), ref_duals(qp, ref)) <= DUAL_RTOL
        assert not certify(qp, ref.x * (1 + 1e-5) + 1e-5).ok


def test_wrong_sign_multiplier_and_complementarity_are_named():
    qp = QP(np.eye(2), [-1.0, -1.0], A_ineq=[[1.0, 0.0], [0.0, 1.0]], b_ineq=[0.5, 2.0])   # x = (0.5, 1)
    x = np.array([0.5, 1.0])
    good = certify(qp, x, y_ineq=[0.5, 0.0])
    assert good.ok and good.stationarity == 0.0
    # row 1 is inactive (slack 1): a multiplier there breaks complementarity (and stationarity)
    c = certify(qp, x - [0.0, 0.1], y_ineq=[0.5, 0.1])
    assert {f["condition"]: f["where"] for f in c.failures}["complementarity"] == "A_ineq row 1"
    # a negative multiplier on an active row is dual infeasible
    qp2 = QP(np.eye(1), [1.0], A_ineq=[[1.0]], b_ineq=[0.0])    # unconstrained optimum -1: row inactive
    d = certify(qp2, [0.0], y_ineq=[-1.0])
    assert d.failures[0]["condition"] == "dual_infeasibility" and d.failures[0]["where"] == "A_ineq row 0"
    assert d.dual_infeasibility == pytest.approx(1.0)


def test_non_finite_answer_fails_every_condition():
    qp = QP(np.eye(2), [1.0, 0.0], lb=[-1, -1], ub=[1, 1])
    c = certify(qp, [np.nan, 0.0], reference_x=[0.0, 0.0])
    assert not c.ok and {f["condition"] for f in c.failures} == set(CONDITIONS)
    assert json.loads(json.dumps(c.as_dict()))["stationarity"] == "inf"


def test_as_dict_is_json_and_tolerances_validated():
    qp = random_qp(np.random.default_rng(1), n=3, p=2, q=1)
    ref = solve_reference(qp)
    c = certify(qp, ref.x, reference_x=ref.x, tol={"rel_error": 1e-3})
    d = json.loads(json.dumps(c.as_dict()))
    assert d["ok"] is True and d["tol"]["rel_error"] == 1e-3 and d["tol"]["stationarity"] == 1e-8
    assert set(CONDITIONS) <= set(d)
    assert isinstance(c, Certificate) and c.raise_if_failed() is c
    for bad in (0.0, -1.0, float("nan"), {"nonsense": 1e-3}, "abc", True, {"stationarity": None}):
        with pytest.raises(InputError):
            certify(qp, ref.x, tol=bad)
    with pytest.raises(ShapeError, match="y_ineq"):
        certify(qp, ref.x, y_ineq=[1.0])
    with pytest.raises(InputError, match="engine"):
        default_tol("warp")
    assert issubclass(CertificateError, CircuitQPError) and not issubclass(CertificateError, InputError)


# ------------------------------------------------------------------------------------------------ readout JSON
def test_dual_readout_round_trips_and_old_json_still_loads(tmp_path):
    qp = random_qp(np.random.default_rng(5), n=4, p=5, q=1)
    design = synthesize(qp)
    ro = design.netlist.readout
    assert set(ro.duals) <= {"ineq", "eq", "lb", "ub", "fixed"} and "ineq" in ro.duals
    back = Readout.from_json(json.loads(json.dumps(ro.to_json())))
    op = solve_dc(design.netlist, check=False, initial_on=design.dc_on)
    for k, v in ro.apply_duals(op.voltages).items():
        assert np.array_equal(back.apply_duals(op.voltages)[k], v)
    old = ro.to_json()
    del old["duals"]
    legacy = Readout.from_json(old)
    assert legacy.duals is None and legacy.apply_duals(op.voltages) == {}
    x, duals, cert = certify_voltages(design.qp, legacy, op.voltages)
    assert cert.ok and "no dual map" in cert.duals_source
    assert np.array_equal(x, ro.apply(op.voltages))
    # a voltage set without the row centres (e.g. only the readout nodes): least squares, said so
    only = {k: op.voltages[k] for k in ro.nodes}
    a = design.answer(only)
    assert isinstance(a, Answer) and a.certificate.ok and "lack node" in a.certificate.duals_source
    assert json.loads(json.dumps(a.as_dict()))["certificate"]["ok"] is True


def test_ngspice_voltages_carry_the_multipliers():
    """Through the killable ngspice worker: KCL at the row centres makes the read-back multipliers satisfy
    stationarity to rounding whatever the operating point's accuracy; the figures are those of ngspice's answer."""
    from circuitqp.sim.ngspice_proc import run_op_isolated
    qp = random_qp(np.random.default_rng(3), n=5, p=6, q=1)
    ref = solve_reference(qp)
    design = synthesize(qp)
    v = run_op_isolated(design.netlist, timeout=60)
    ans = design.answer(v, reference_x=ref.x, engine="ngspice")
    cert = ans.certificate
    assert cert.duals_source.startswith("circuit")
    assert cert.stationarity <= 1e-9
    assert cert.ok == all(getattr(cert, k) <= cert.tol[k] for k in CONDITIONS)
    assert cert.meta["engine"] == "ngspice" and cert.tol["stationarity"] == 1e-5


def test_certify_transient_final_value():
    from circuitqp.realize import input_step, realize
    from circuitqp.sim.transient import transient
    qp = random_qp(np.random.default_rng(3), n=4, p=3, q=1)
    ref = solve_reference(qp)
    design = synthesize(qp)
    nl = realize(design.netlist, "ideal")
    srcs = {c.name: c.value for c in nl.by_role("rowsrc")}
    for name in srcs:
        nl[name].value = 0.0
    nl = input_step(nl, srcs, t_rise=1e-9)
    res = transient(nl, 1e-8, 1e-5)
    ans = certify_transient(design, res, reference_x=ref.x, netlist=nl)
    assert ans.certificate.ok, ans.certificate.failures
    assert ans.certificate.tol["rel_error"] == default_tol("transient")["rel_error"]
    # stopped before the inputs rose: the final value is the zero state, not the answer
    early = transient(nl, 1e-12, 1e-10)
    assert not certify_transient(design, early, reference_x=ref.x, netlist=nl).certificate.ok


# ------------------------------------------------------------------------------------------------ Monte Carlo
def test_monte_carlo_samples_carry_certificates_and_failures_are_counted(tmp_path):
    from circuitqp.analysis.montecarlo import run_sweep
    qp = random_qp(np.random.default_rng(3), n=5, p=6, q=1)
    tiny = run_sweep(qp, [{"name": "resistor_tol", "tol_pct": 1e-4}], samples=6, out=str(tmp_path / "a.jsonl"),
                     scheduler="inline", progress=False)
    s = tiny.summary()
    assert s["samples"] == 6 and s["certified"] == 6 and s["failed_certificate"] == 0
    assert s["max_rel_error"] < 1e-2 and s["max_stationarity"] < 1e-2
    for r in tiny.records:
        assert r["certificate"]["duals_source"].startswith("circuit")
        assert r["certificate"]["tol"]["rel_error"] == default_tol("montecarlo")["rel_error"]
    # 1 % resistors against a 1e-6 certificate: samples fail, are flagged, counted, and left out on request
    wide = run_sweep(qp, [{"name": "resistor_tol", "tol_pct": 1.0}], samples=6, out=str(tmp_path / "b.jsonl"),
                     scheduler="inline", progress=False, cert_tol=1e-6)
    s = wide.summary()
    flagged = [r for r in wide.records if r["certified"] is False]
    assert s["failed_certificate"] == len(flagged) > 0
    assert s["failed_indices"] == [r["index"] for r in flagged]
    for r in flagged:
        assert r["ok"] is False or r["certificate"]["failures"][0]["condition"] in CONDITIONS
    assert len(wide.errors(certified_only=True)) == s["certified"]
    assert s["certified"] + s["failed_certificate"] == 6 and s["uncertified"] == 0
    with pytest.raises(InputError):
        run_sweep(qp, [{"name": "resistor_tol"}], samples=2, out=str(tmp_path / "c.jsonl"), scheduler="inline",
                  progress=False, cert_tol=-1.0)
