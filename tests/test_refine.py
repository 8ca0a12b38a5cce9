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
from linear_board import rank_r_board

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
                                {"rounds": 1.5}, {"eps_prior": 0.0}, {"accelerate": "gmres"}, {"window": 0},
                                {"scale_variables": "yes"}, {"reject_growth": 0.5}])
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
    lose up to that factor; every identified round contracts); on a 1 % board above max(10 KKT_before, 1e-9)
    (reject_growth: the MCU does not take a candidate round beyond that)."""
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
    # any board: a candidate round that raises the KKT figure more than reject_growth (10) x is not taken
    rough = refine(qp, rounds=3, stop_kkt=0.0, reference=None, board_seed=seed, board=TRIMMED_1PCT)
    k = [rr.kkt for rr in rough.rounds]
    assert all(b <= max(10 * a, 1e-9) for a, b in zip(k, k[1:]))
    assert all(rr.mode != "rejected" or rr.kkt == prev.kkt for prev, rr in zip(rough.rounds, rough.rounds[1:]))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 7), r=st.integers(1, 4))
def test_krylov_combiner_is_exact_after_rank_plus_one_rounds(seed, n, r):
    """GMRES law of the Anderson combiner (refine._anderson): on a fixed linear board M = (I - E) K^-1 whose error E
    has rank r, the minimized predicted residual never grows and the iterate is exact after r + 1 rounds."""
    from circuitqp.refine import _anderson
    r = min(r, n)
    K, M, b, xs = rank_r_board(seed, n, r)
    hist = [(np.zeros(n), M @ b)]          # round 0: the board's answer from u = 0
    u, zp = _anderson(hist, n, None)
    norms = [np.linalg.norm(zp)]
    for _ in range(r + 1):
        hist.append((u, M @ (b - K @ u)))
        u, zp = _anderson(hist, n, None)
        norms.append(np.linalg.norm(zp))
    assert all(b2 <= b1 * (1 + 1e-9) + 1e-14 for b1, b2 in zip(norms, norms[1:]))
    assert np.linalg.norm(u - xs) <= 1e-8 * np.linalg.norm(xs)


@pytest.mark.parametrize("seed", [1, 7])
def test_one_percent_board_is_exact_after_active_rows_plus_two_rounds(seed):
    """Identified active set: the board's error has rank <= |S| (only the S row inputs pass through the
    analog part), so the Krylov rounds are exact after at most |S| + 2 rounds (docs/refinement.md)."""
    qp = random_qp(np.random.default_rng(seed), n=4, p=3, q=1)
    first = refine(qp, rounds=0, board=TRIMMED_1PCT, board_seed=seed)
    S = first.rounds[0].active + qp.q
    r = refine(qp, rounds=S + 2, board=TRIMMED_1PCT, board_seed=seed, stop_kkt=0.0)
    assert r.rounds[0].rel_error > 1e-4
    assert r.rounds[S + 2].rel_error <= 1e-12
    assert set(rr.mode for rr in r.rounds[1:S + 3]) == {"superposition"}
    plain = refine(qp, rounds=S + 2, board=TRIMMED_1PCT, board_seed=seed, stop_kkt=0.0, accelerate="none")
    assert r.rounds[S + 2].rel_error < plain.rounds[S + 2].rel_error


def test_fixed_state_fast_path_matches_the_piecewise_linear_solver():
    """The ideal engine's cached-LU solve of the fixed board equals circuitqp.sim.dc.solve_dc on the same sources,
    also when the diode states change (the fast path then pivots or hands over)."""
    from circuitqp.sim.dc import solve_dc
    qp = random_qp(np.random.default_rng(5))
    fc = FixedCircuit(synthesize(qp), board=TRIMMED_1PCT, board_seed=5)
    target = fc.design.config.v_rail * (1 - fc.design.config.headroom)
    others = []
    for k, qp2 in enumerate([qp.replace(f=0.5 * qp.f, b_ineq=qp.b_ineq + 0.1), qp.replace(f=-qp.f)]):
        u, _ = fc.inputs(qp2.f, fc.rhs(qp2))
        others.append(min(1.0, target / float(np.abs(u).max())) * u)   # another QP's inputs, inside the rails
    for v in [fc.v_design, 0.5 * fc.v_design] + others:
        res = fc.solve(v)
        ref = solve_dc(fc.board, check=False)
        worst = max(abs(res["volts"][nm] - ref.voltages[nm]) for nm in ref.voltages)
        assert worst <= 1e-9 * max(1.0, max(abs(val) for val in ref.voltages.values()))
    assert fc._port_system() is not None


def test_badly_scaled_variables_are_solved_through_column_scaling():
    """A QP whose unscaled array is out of the resistor range (a row spanning ~1e9) is re-synthesized with the
    variable scaling x = d * y of column_scaling; the rounds are reported for the original x and certified."""
    from circuitqp.errors import RangeError
    from circuitqp.refine import _scaled_qp, column_scaling
    qp = _scaled_qp(random_qp(np.random.default_rng(3), n=4, p=3, q=0), np.array([2.0 ** -14, 1, 2.0 ** 14, 1]))
    with pytest.raises(RangeError):
        refine(qp, rounds=1, scale_variables="none")
    d = column_scaling(qp)
    assert d.max() / d.min() > 1e6 and np.all(np.log2(d) == np.round(np.log2(d)))
    r = refine(qp, rounds=2, board=TRIMMED_1PCT, board_seed=3, stop_kkt=0.0)
    assert "variables scaled" in r.rho_rule
    ref = solve_reference(qp)
    assert r.rounds[0].rel_error > 1e-5          # the 1 % board's one-shot error, in the original variables
    assert np.abs(r.x - ref.x).max() <= 1e-6 * max(1.0, np.abs(ref.x).max())
    assert r.rounds[-1].certificate.primal_infeasibility <= 1e-6
