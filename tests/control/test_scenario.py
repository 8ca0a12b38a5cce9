"""Closed-loop flights: the Fig. 5 outcome (100 Hz digital vs 1000 Hz analog-model). The ``circuitqp mav`` command
is tested in tests/cli/test_mav.py."""
import math

import numpy as np
import pytest

from circuitqp.control.backends import make_backend
from circuitqp.control.crazyflie import accel_bounds
from circuitqp.control.scenario import fig5_scenario, simulate
from circuitqp.control.timing import TimingModel


def _fly(rate, backend, duration=None, seed=0):
    sc = fig5_scenario()
    bnd = accel_bounds(sc.params)
    be = make_backend(backend, ranges=bnd.mu_max - bnd.mu_min, seed=seed)
    return simulate(sc, rate, be, TimingModel().check_rate(rate, backend)["total"], duration=duration)


def test_hover_tracks_without_obstacles_nearby():
    res = _fly(1000.0, "analog-model", duration=0.8)   # hover at 0.3 m before the ascent
    assert res.summary["collisions"] == 0
    assert res.summary["max_tracking_error_m"] < 0.01


def test_delay_is_applied():
    """The loop waits the timing model's budget, rounded up to whole attitude ticks (n_per ticks per position
    period, n_per = ceil(attitude rate / loop rate))."""
    rate = 100.0
    res = _fly(rate, "digital", duration=0.5)
    budget = TimingModel().check_rate(rate, "digital")["total"]
    n_per = math.ceil(fig5_scenario().attitude_hz / rate - 1e-9)
    dt = 1.0 / (rate * n_per)
    assert res.summary["attitude_hz"] == pytest.approx(rate * n_per)
    assert res.summary["effective_delay_s"] == pytest.approx(math.ceil(budget / dt - 1e-9) * dt)
    assert budget <= res.summary["effective_delay_s"] < budget + dt


def test_fig5_1khz_is_collision_free_for_several_seeds():
    """Full 10 s flights (about 0.4 s of wall time each): 1 kHz analog-model is collision-free for five noise
    seeds, and so is a noise-free (casadi) solve with the hybrid budget."""
    for seed in range(5):
        fast = _fly(1000.0, "analog-model", seed=seed).summary
        assert fast["collisions"] == 0 and fast["min_barrier"] >= 0, (seed, fast["min_barrier"])
        assert fast["max_tracking_error_m"] < 1.0
    sc = fig5_scenario()
    exact = simulate(sc, 1000.0, make_backend("digital"), TimingModel().check_rate(1000.0, "analog-model")["total"])
    assert exact.summary["collisions"] == 0 and exact.summary["min_barrier"] >= 0


def test_fig5_outcome_digital_100hz_collides_on_ascent_and_descent():
    """100 Hz with the 8.9 ms CVXGEN delay: the closing window catches the vehicle in both phases, with the
    digital solver and with the analog-model error at the same timing (the noise does not matter)."""
    slow = _fly(100.0, "digital").summary
    assert slow["min_barrier"] < 0
    assert {"ascent", "descent"} <= set(slow["collision_phases"])
    assert slow["min_barrier_by_phase"]["ascent"] < 0 and slow["min_barrier_by_phase"]["descent"] < 0
    sc = fig5_scenario()
    bnd = accel_bounds(sc.params)
    noisy = simulate(sc, 100.0, make_backend("analog-model", ranges=bnd.mu_max - bnd.mu_min, seed=1),
                     TimingModel().check_rate(100.0, "digital")["total"]).summary
    assert {"ascent", "descent"} <= set(noisy["collision_phases"])


def test_fallback_normalized_rows_do_not_buy_sideways_action():
    """Infeasible CBF rows (braking demand beyond the box) with a tiny lateral gradient: the fallback brakes
    vertically at the bound and uses (almost) no lateral acceleration."""
    from circuitqp.control.scenario import _relaxed_solve
    A = np.array([[-0.0067, -0.0061, 60.689, 0.0], [0.0, 0.0, -1.0, 0.0], [0.01, 0.0178, 0.0571, -1.0]])
    b = np.array([-232.09, 1e3, 0.0002])
    lb = np.array([-8.42, -8.42, -3.78, 0.0])
    ub = np.array([8.43, 8.44, 7.21, np.inf])
    z, smax = _relaxed_solve(np.array([10.0, 10.0, 1.0, 0.01]), A, b, lb, ub, 2, 1e4)
    assert smax > 0
    assert z[2] == pytest.approx(lb[2], abs=1e-6)
    assert np.all(np.abs(z[:2]) < 1e-2)
    assert np.all(z[:4] >= lb - 1e-9) and np.all(z[:3] <= ub[:3] + 1e-9)
