"""Maros–Meszaros problems that the rounds' safeguards used to stop (session 5: PRIMALC1 "stopped: round 5:
rejected twice in a row", QPCBOEI2 "no consistent diode state (ray termination)" at synthesis although feasible)."""
from __future__ import annotations

import numpy as np

from circuitqp.certificate import certify
from circuitqp.io import load_problem
from circuitqp.reference import solve_reference
from circuitqp.refine import refine


def _solved(rr):
    return rr.obj_error <= 1e-6 and rr.certificate.primal_infeasibility <= 1e-6


def test_proximal_plain_step_after_a_rejection_is_taken_and_primalc1_is_solved(mm_dir):
    """A proximal run's plain step right after a rejected candidate is a proximal-point step (it cannot move away
    from the solution set on the exact board although its KKT figure may grow > 10x): it is taken instead of
    stopping the run. PRIMALC1 (n = 230, an LP-like singular H) then reaches 1e-6 within 50 rounds."""
    qp = load_problem(mm_dir / "PRIMALC1.mat")
    r = refine(qp, engine="ideal", rounds=50, stop_kkt=1e-12, stop_when=_solved)
    modes = [rr.mode for rr in r.rounds]
    assert r.rho > 0 and not r.stopped
    k = modes.index("rejected")                   # the rule was exercised: a rejection, then a taken round
    assert modes[k + 1] != "rejected"
    # the taken proximal step grew the KKT figure past the rule's 10x (the old rule rejected it and stopped)
    assert r.rounds[k + 1].kkt > 10.0 * r.rounds[k].kkt
    last = r.rounds[-1]
    m = last.multipliers
    cert = certify(qp, last.x, m["ineq"], m["eq"], m["lb"], m["ub"], tol=1e-6)
    f_ref = solve_reference(qp).objective
    assert cert.primal_infeasibility <= 1e-6
    assert abs(qp.objective(last.x) - f_ref) / max(1.0, abs(f_ref)) <= 1e-6
    assert np.isfinite(r.analog_time_s) and last.k <= 50


def test_positive_definite_h_with_a_large_ladder_rho_uses_anderson_and_dual1_is_solved(mm_dir):
    """DUAL1's H is positive definite but not realizable; the ladder's rho = 8 is far above lambda_min(H) = 0.087,
    so the rounds are proximal in effect: `auto` takes the Anderson step (the Krylov step stopped in round 4,
    session 5) and the run reaches 1e-6 within 50 rounds."""
    qp = load_problem(mm_dir / "DUAL1.mat")
    r = refine(qp, engine="ideal", rounds=50, stop_kkt=1e-12, stop_when=_solved)
    assert "positive definite but not realizable" in r.rho_rule and r.rho > 0
    assert r.accelerate == "anderson" and not r.stopped
    last = r.rounds[-1]
    f_ref = solve_reference(qp).objective
    assert last.certificate.primal_infeasibility <= 1e-6
    assert abs(qp.objective(last.x) - f_ref) / max(1.0, abs(f_ref)) <= 1e-6
    assert last.k <= 50
