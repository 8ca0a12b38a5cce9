"""Hybrid iterative refinement (circuitqp.refine): fixed circuit with new row inputs, one-round convergence on the
exact circuit, a few rounds on a 1 % board, proximal rounds for an LP, and the per-round KKT bound."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.qp import QP
from circuitqp.reference import solve_reference
from circuitqp.refine import FixedCircuit, PartTimings, RefineError, board_variations, refine
from circuitqp.synth import synthesize
from circuitqp.testing import random_qp

TRIMMED_1PCT = [{"name": "resistor_tol", "tol_pct": 1.0},
                {"name": "nic_mismatch", "tol_pct": 0.0, "matched": True, "margin": 0.0}]


def _lp(seed: int, n: int = 8, m: int = 12) -> QP:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, n))
    x0 = rng.normal(size=n)
    return QP(np.zeros((n, n)), rng.normal(size=n), A, A @ x0 + rng.uniform(0.0, 1.0, m), lb=x0 - 2, ub=x0 + 2,
              name=f"lp{seed}")


def test_fixed_circuit_new_inputs_solve_the_changed_qp():
    """Only the row sources change: the same circuit answers a QP with another linear term and right-hand side."""
    qp = random_qp(np.random.default_rng(3))
    fc = FixedCircuit(synthesize(qp))
    sig0 = fc.signature.copy()
    qp2 = qp.replace(f=0.5 * qp.f, b_ineq=qp.b_ineq + 0.1)
    v, x0 = fc.inputs(qp2.f, fc.rhs(qp2))
    target = fc.design.config.v_rail * (1 - fc.design.config.headroom)
    c = min(1.0, target / float(np.abs(v).max()))      # positively homogeneous: scale into the rails, undo after
    res = fc.solve(c * v)
    d, lam, vmax = fc.read(res, c * x0)
    ref = solve_reference(qp2)
    assert np.abs(d / c - ref.x).max() <= 1e-8 * max(1.0, np.abs(ref.x).max())
    assert np.array_equal(fc.signature, sig0)
    assert vmax <= fc.design.config.v_rail


def test_exact_circuit_converges_in_one_round():
    qp = random_qp(np.random.default_rng(8))
    r = refine(qp, rounds=1, stop_kkt=0.0)
    assert len(r.rounds) == 2
    assert r.rounds[0].rel_error <= 1e-9 and r.rounds[1].rel_error <= 1e-9
    assert r.rounds[1].kkt <= 1e-9
    assert all(rr.conductances_fixed for rr in r.rounds)
    import json
    d = json.loads(json.dumps(r.as_dict()))
    assert len(d["rounds"]) == 2 and d["rounds"][1]["rel_error"] == r.rounds[1].rel_error
    assert d["rounds"][1]["time_s"]["total"] > 0


# seeds whose active set the 1 % board identifies in round 0 (tools/bench_refine.py random lists the others)
@pytest.mark.parametrize("seed", [2, 3])
def test_one_percent_board_reaches_1e6_in_three_rounds(seed):
    qp = random_qp(np.random.default_rng(seed))
    r = refine(qp, rounds=3, board=TRIMMED_1PCT, board_seed=seed, stop_kkt=0.0)
    assert r.rounds[0].rel_error > 1e-3          # the board's one-shot answer is wrong by the parts
    assert r.rounds[3].rel_error <= 1e-6
    assert all(rr.conductances_fixed for rr in r.rounds)
    assert [rr.mode for rr in r.rounds[1:]] == ["superposition"] * 3
    assert r.analog_time_s == pytest.approx(sum(rr.time["total"] for rr in r.rounds))


def test_ngspice_board_three_rounds():
    qp = random_qp(np.random.default_rng(3))
    r = refine(qp, engine="ngspice", rounds=3, board=TRIMMED_1PCT, board_seed=3, timeout=20)
    assert r.rounds[0].rel_error > 1e-3
    assert r.rounds[-1].rel_error <= 1e-5


def test_singular_lp_by_proximal_rounds_matches_reference():
    lp = _lp(2)
    with pytest.raises(Exception):
        synthesize(lp)                               # H = 0: the one-shot array refuses it
    r = refine(lp, rounds=3)
    assert r.rho > 0 and "LP" in r.rho_rule
    ref = solve_reference(lp)
    best = min(r.rounds, key=lambda rr: rr.kkt)
    assert best.obj_error <= 1e-9
    assert np.abs(best.x - ref.x).max() <= 1e-7 * max(1.0, np.abs(ref.x).max())
    assert best.certificate.primal_infeasibility <= 1e-9


def test_board_variations_and_timings():
    specs = board_variations(1.0)
    assert specs[0] == {"name": "resistor_tol", "tol_pct": 1.0}
    t = PartTimings()
    a, b = t.round_time(4, 10), t.round_time(8, 10)
    assert b["dac"] == pytest.approx(2 * a["dac"])
    assert a["total"] == pytest.approx(a["dac"] + a["dac_settle"] + a["settle"] + a["adc"])


@pytest.mark.parametrize("kw", [{"rounds": -1}, {"engine": "spice3"}, {"tolerance": -1.0}, {"rho": -0.5},
                                {"rounds": 1.5}, {"eps_prior": 0.0}])
def test_bad_input_raises_named_error(kw):
    qp = random_qp(np.random.default_rng(1), n=3, p=2, q=0)
    with pytest.raises(RefineError):
        refine(qp, reference=None, **kw)


def test_bad_timing_raises():
    with pytest.raises(RefineError):
        PartTimings(settle_s=-1e-6)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
def test_round_never_increases_kkt_beyond_bound(seed):
    """Stated bound (docs/refinement.md): on the exact circuit a round never raises the KKT figure above
    max(KKT_before, 1e-9); on a 0.1 % board, above max(KKT_before * 4, 1e-9) (a round whose active set changed may
    lose up to that factor; every identified round contracts)."""
    from circuitqp.errors import RangeError
    qp = random_qp(np.random.default_rng(seed), n=int(np.random.default_rng(seed).integers(2, 7)))
    try:
        exact = refine(qp, rounds=2, stop_kkt=0.0, reference=None)
        board = refine(qp, rounds=3, stop_kkt=0.0, reference=None, board_seed=seed,
                       board=[{"name": "resistor_tol", "tol_pct": 0.1},
                              {"name": "nic_mismatch", "tol_pct": 0.0, "matched": True, "margin": 0.0}])
    except RangeError:
        return   # not realizable by the array at all (dynamic range): nothing to refine
    k = [rr.kkt for rr in exact.rounds]
    assert all(b <= max(a, 1e-9) for a, b in zip(k, k[1:]))
    k = [rr.kkt for rr in board.rounds]
    assert all(b <= max(4 * a, 1e-9) for a, b in zip(k, k[1:]))
