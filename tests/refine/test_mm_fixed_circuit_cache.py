"""FixedCircuit (ideal engine): a diode-state change costs ONE sparse factorization of the board (the new state's,
kept for the next rounds), not three (start state, confirmation, next round); a state met before comes from the
cache (one triangular solve); the answers stay those of the full piecewise-linear solver (circuitqp.sim.dc.solve_dc)."""
from __future__ import annotations

import numpy as np

from circuitqp.refine import FixedCircuit
from circuitqp.sim import mna
from circuitqp.sim.dc import solve_dc
from circuitqp.synth import synthesize
from circuitqp.testing import random_qp


class _CountFactor:
    """Counts PortSystem.factor calls (the real method runs: a spy, not a mock)."""

    def __init__(self, monkeypatch):
        self.n = 0
        real = mna.PortSystem.factor

        def counted(ps, Y=None):
            self.n += 1
            return real(ps, Y)
        monkeypatch.setattr(mna.PortSystem, "factor", counted)


def _states(fc, res):
    return tuple(sorted(k for k, v in res["on"].items() if v))


def test_state_change_factors_once_and_matches_the_full_solver(monkeypatch):
    qp = random_qp(np.random.default_rng(1))
    fc = FixedCircuit(synthesize(qp))
    target = fc.design.config.v_rail * (1 - fc.design.config.headroom)
    qp2 = qp.replace(f=1.3 * qp.f)
    u, _ = fc.inputs(qp2.f, fc.rhs(qp2))
    v2 = min(1.0, target / float(np.abs(u).max())) * u          # another QP's inputs: another diode state
    fc.solve(fc.v_design)                                        # state A factored and cached
    count = _CountFactor(monkeypatch)
    seq = [v2, v2, fc.v_design, v2, fc.v_design]
    states, factors = [], []
    for v in seq:
        c0 = count.n
        res = fc.solve(v)
        factors.append(count.n - c0)
        states.append(_states(fc, res))
        ref = solve_dc(fc.board, check=False)
        worst = max(abs(res["volts"][nm] - ref.voltages[nm]) for nm in ref.voltages)
        assert worst <= 1e-9 * max(1.0, max(abs(val) for val in ref.voltages.values()))
    assert states[0] != states[2] and states[0] == states[1] == states[3]   # the sequence changes the state
    assert fc.fallback_solves == 0
    # one factorization for the change to B (its confirmation, then cached); A and B are both cached after it, so
    # the later changes back and forth factor nothing
    assert factors == [1, 0, 0, 0, 0]
