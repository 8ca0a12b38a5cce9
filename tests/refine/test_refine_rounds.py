"""Refinement rounds, session 5 (circuitqp.refine): the flexible Krylov combination on the exact residual
(accelerate="krylov", the default "auto" for rho = 0) and the smallest realizable proximal weight for a positive
definite H the array cannot realize."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.errors import RangeError
from circuitqp.qp import QP
from circuitqp.refine import RefineError, _krylov, choose_rho, refine
from circuitqp.synth import synthesize
from circuitqp.testing import random_qp
from linear_board import rank_r_board

TRIMMED_1PCT = [{"name": "resistor_tol", "tol_pct": 1.0},
                {"name": "nic_mismatch", "tol_pct": 0.0, "matched": True, "margin": 0.0}]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 7), r=st.integers(1, 4))
def test_flexible_krylov_on_the_exact_residual_never_grows_and_is_exact(seed, n, r):
    """FGMRES law of refine._krylov: candidates p_j = u_j + M F(u_j) of a linear inner solver M = (I - E) K^-1
    with rank-r error E, each with its exact residual F(p_j) = b - K p_j; the combined iterate's exact residual
    never grows, and it is exact after r + 1 inner answers."""
    r = min(r, n)
    K, M, b, xs = rank_r_board(seed, n, r)
    pts, res, zs = [], [], []
    u = np.zeros(n)
    norms = [np.linalg.norm(b)]
    for _ in range(r + 1):
        z = M @ (b - K @ u)
        pts.append(u + z)
        res.append(b - K @ (u + z))
        zs.append(z)
        u, _ = _krylov(pts, res, zs)
        norms.append(np.linalg.norm(b - K @ u))
    assert all(b2 <= b1 * (1 + 1e-9) + 1e-13 for b1, b2 in zip(norms[1:], norms[2:]))
    assert np.linalg.norm(u - xs) <= 1e-8 * np.linalg.norm(xs)


def _forced_pd(seed: int):
    """A positive definite random QP that the array cannot realize as given (RangeError at rho = 0)."""
    qp = random_qp(np.random.default_rng(seed))
    np.linalg.cholesky(qp.H.toarray())              # positive definite
    with pytest.raises(RangeError):
        synthesize(qp)
    return qp


def test_positive_definite_but_unrealizable_gets_the_smallest_ladder_rho():
    """A small proximal weight already makes such a QP realizable: rho from the ladder rho_r 10^(j/2), far below
    the dominance rule, and the rounds then reach 1e-6 in three rounds on a 1 % board (they did not with the
    dominance rule's rho ~ 1.3: the proximal rate rho / (h + rho) ~ 0.7 per round)."""
    qp = _forced_pd(6)
    dominance, _ = choose_rho(qp, force=True)
    r = refine(qp, rounds=3, board=TRIMMED_1PCT, board_seed=6, stop_kkt=0.0)
    assert 0 < r.rho < 0.1 * dominance
    assert "ladder" in r.rho_rule
    assert r.accelerate == "krylov"                 # H itself is positive definite: the Krylov step's model holds
    synthesize(qp, regularize=r.rho)                # the stated rho is realizable
    assert r.rounds[0].rel_error > 1e-3             # the board's one-shot answer is wrong by the parts
    assert r.rounds[3].rel_error <= 1e-6
    assert all(rr.conductances_fixed for rr in r.rounds)


@pytest.mark.parametrize("seed", [28, 46])
def test_krylov_rounds_beat_anderson_on_slow_identified_runs(seed):
    """Runs whose active set the board identifies but whose 3 Anderson rounds end just above 1e-6 (|S| ~ 10-20):
    the exact-residual Krylov combination reaches 1e-6 (tools/bench_refine.py random lists the population)."""
    qp = random_qp(np.random.default_rng(seed))
    kw = dict(rounds=3, board=TRIMMED_1PCT, board_seed=seed, stop_kkt=0.0)
    a = refine(qp, accelerate="anderson", **kw)
    k = refine(qp, accelerate="krylov", **kw)
    assert [rr.mode for rr in k.rounds[1:]] == ["superposition"] * 3
    assert k.rounds[3].rel_error <= 1e-6 < a.rounds[3].rel_error
    assert k.rounds[0].rel_error == a.rounds[0].rel_error         # round 0 is the same one-shot solve


def test_exact_circuit_converges_in_one_round_with_every_combiner():
    qp = random_qp(np.random.default_rng(8))
    design = synthesize(qp)
    used = set()
    for acc in ("auto", "krylov", "anderson", "none"):
        r = refine(qp, rounds=2, stop_kkt=0.0, accelerate=acc, design=design)
        assert r.rounds[1].rel_error <= 1e-9 and r.rounds[1].kkt <= 1e-9
        used.add(r.accelerate)
    assert used == {"krylov", "anderson", "none"}       # "auto" resolved to one of them (krylov: rho = 0)


def test_auto_keeps_anderson_for_proximal_rounds_and_ngspice():
    """The Krylov step's error model (board error only in the working set's row inputs, a linear measured map) needs
    a positive definite H and a piecewise-linear engine; a proximal run (singular H) and ngspice keep Anderson."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(12, 8))
    x0 = rng.normal(size=8)
    lp = QP(np.zeros((8, 8)), rng.normal(size=8), A, A @ x0 + rng.uniform(0.0, 1.0, 12), lb=x0 - 2, ub=x0 + 2)
    r = refine(lp, rounds=1)
    assert r.rho > 0 and r.accelerate == "anderson"
    qp = random_qp(np.random.default_rng(8))
    assert refine(qp, rounds=1).accelerate == "krylov"
    assert refine(qp, rounds=1, engine="ngspice", timeout=20).accelerate == "anderson"   # not piecewise linear


@pytest.mark.parametrize("kw", [{"accelerate": "fgmres"}, {"accelerate": None}])
def test_bad_round_options_raise(kw):
    qp = random_qp(np.random.default_rng(1), n=3, p=2, q=0)
    with pytest.raises(RefineError):
        refine(qp, reference=None, **kw)
