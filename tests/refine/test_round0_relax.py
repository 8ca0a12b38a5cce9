"""Round 0 on a board without an operating point for the design's inputs (circuitqp.refine, session 6): the
inequality rows are relaxed for round 0 only, every try is charged, and the rounds, whose residuals use the exact
rows, converge to the QP itself."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.errors import InfeasibleError, RangeError
from circuitqp.refine import ROUND0_RELAX, FixedCircuit, PartTimings, refine
from circuitqp.synth import synthesize
from circuitqp.testing import random_qp

TRIMMED_1PCT = [{"name": "resistor_tol", "tol_pct": 1.0},
                {"name": "nic_mismatch", "tol_pct": 0.0, "matched": True, "margin": 0.0}]


def _no_operating_point(qp, seed: int) -> bool:
    """True when the 1 % board of ``seed`` has no consistent diode state for the design's own inputs."""
    fc = FixedCircuit(synthesize(qp), board=TRIMMED_1PCT, board_seed=seed)
    try:
        fc.solve(fc.v_design)
    except InfeasibleError:
        return True
    return False


# the boards of tools/bench_refine.py random whose round 0 had no operating point in session 5 (seeds 101, 107)
@pytest.mark.parametrize("seed", [101, 107])
def test_relaxed_round_0_converges_to_the_exact_qp(seed):
    qp = random_qp(np.random.default_rng(seed))
    assert _no_operating_point(qp, seed)                    # the premise: the one-shot solve has no answer
    r = refine(qp, rounds=3, board=TRIMMED_1PCT, board_seed=seed, stop_kkt=0.0)
    first = r.rounds[0]
    assert first.mode == "relaxed" and r.round0_relaxation > 0
    assert r.as_dict()["round0_relaxation"] == r.round0_relaxation
    # round 0 answered the relaxed rows: its certificate sees the violation; the rounds remove it
    assert first.certificate.primal_infeasibility > 1e-4
    assert r.rounds[3].certificate.primal_infeasibility <= 1e-8
    assert r.rounds[3].rel_error <= 1e-6
    assert [rr.mode for rr in r.rounds[1:]] == ["superposition"] * 3
    # every try of round 0 is an analog solve and is charged (the failed one included)
    fc = FixedCircuit(synthesize(qp), board=TRIMMED_1PCT, board_seed=seed)
    one = PartTimings().round_time(fc.m, 2 * fc.n + fc.m)["total"]
    assert first.retries >= 1
    assert first.time["total"] == pytest.approx((first.retries + 1) * one)
    assert all(rr.conductances_fixed for rr in r.rounds)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
def test_round_0_is_relaxed_exactly_when_the_board_has_no_operating_point(seed):
    """Law: round 0 is the design's own one-shot solve (mode "one-shot", no extra solve, no relaxation) whenever
    the board has an operating point for it, and relaxed (by one of the ladder's amounts) only when it has none."""
    qp = random_qp(np.random.default_rng(seed), n=int(np.random.default_rng(seed).integers(2, 8)))
    try:
        missing = _no_operating_point(qp, seed)
    except RangeError:
        return      # not realizable by the array at all: nothing to refine
    r = refine(qp, rounds=0, board=TRIMMED_1PCT, board_seed=seed, reference=None)
    scale = max(1.0, float(np.abs(FixedCircuit(synthesize(qp)).rhs(qp)).max()))
    assert (r.rounds[0].mode == "relaxed") == missing
    assert (r.round0_relaxation > 0) == missing
    assert (r.rounds[0].retries > 0) == missing
    assert (r.round0_relaxation == 0 or
            any(np.isclose(r.round0_relaxation, t * scale, rtol=1e-12) for t in ROUND0_RELAX))


@pytest.mark.parametrize("engine", ["native", "ngspice"])
def test_relaxed_round_0_on_the_other_engines(engine):
    """The native operating point and ngspice (its Newton start is the piecewise-linear point of the same board)
    meet the same missing operating point of seed 107's board; the relaxed round 0 and the exact rounds work there
    too (ngspice to its 1e-5 goal)."""
    qp = random_qp(np.random.default_rng(107))
    r = refine(qp, engine=engine, rounds=3, board=TRIMMED_1PCT, board_seed=107, timeout=20)
    assert r.rounds[0].mode == "relaxed" and r.round0_relaxation > 0
    assert r.rounds[3].rel_error <= (1e-6 if engine == "native" else 1e-5)
    assert r.rounds[3].certificate.primal_infeasibility <= 1e-6
