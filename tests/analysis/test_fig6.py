"""Section V / Fig. 6 reproduction: the crosstalk evaluator against the native transient engine, its laws, the
flight and the tool's JSON, and bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.analysis import crosstalk as xt
from circuitqp import fig6
from circuitqp.errors import InputError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DUTIES = np.array([0.55, 0.6, 0.5, 0.65])


@pytest.fixture(scope="module")
def circ():
    return xt.saturation_circuit()


@pytest.fixture(scope="module")
def ev_proto(circ):
    return xt.CrosstalkEvaluator(circ, "prototype")


def _ripple_rms(ev, lb, ub, n=16):
    T = 1.0 / ev.preset.pwm_frequency
    r = np.array([ev.solve(lb, ub, DUTIES, t, check=False)[1]["ripple"] for t in np.arange(n) * T / n])
    return float(np.sqrt(np.mean(r ** 2)))


# ------------------------------------------------------------------------------------------------ vs transient
@pytest.mark.parametrize("preset, lb, ub", [
    ("prototype", np.array([-9.0, -6.0, -6.0]), np.array([-4.0, 6.0, 6.0])),     # x upper bound active
    ("improved", np.array([-4.0, 1.5, -4.0]), np.array([-2.0, 4.0, 4.0])),       # x upper, y lower active
])
def test_fast_evaluator_matches_native_transient(circ, preset, lb, ub):
    """Where no diode switches during the PWM cycle, the closed-form periodic steady state + PL DC agrees with the
    exact transient engine run for 120 PWM periods from the DC point, at 8 phases of the last period (tolerance
    1e-5 m/s^2; the rest is the start-up transient, which decays to ~1e-10 by 240 periods)."""
    ev = xt.CrosstalkEvaluator(circ, preset)
    mu, info = ev.solve(lb, ub, DUTIES, 0.0, check=True)
    assert not info["flip_risk"]
    ph, yt, ye = xt.transient_reference(ev, lb, ub, DUTIES, periods_settle=120, samples_per_period=8)
    ripple = ye - info["dc"][:, None]
    assert np.ptp(ripple) > 0.02                       # the case has real crosstalk to compare
    assert np.max(np.abs(yt - ye)) < 1e-5
    np.testing.assert_allclose(info["dc"], np.clip(0.0, lb, ub), atol=1e-3 * circ.full_scale)


def test_flip_risk_flags_where_the_linear_pss_is_not_exact(ev_proto):
    """A box whose inactive row is close enough for the prototype's ripple to switch its diode is flagged, and
    there the transient indeed departs from the linear periodic steady state by more than 100x the tolerance met
    by the unflagged cases at the same settling time (the limitation the flag reports)."""
    lb, ub = np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.5, 4.0])
    assert ev_proto.solve(lb, ub, DUTIES, 0.0, check=True)[1]["flip_risk"]
    ph, yt, ye = xt.transient_reference(ev_proto, lb, ub, DUTIES, periods_settle=120, samples_per_period=8)
    assert np.max(np.abs(yt - ye)) > 1e-3


def test_modal_pss_satisfies_its_ode():
    """xi(t) of modal_pss is periodic and obeys xi' = lam xi + beta w + delta w' (central differences away from
    the PWM edges), for a slow, a fast and an oscillatory mode."""
    lam = np.array([-2e4, -3e7, -1e5 + 4e5j])
    beta = np.array([1e3, 5e6, 2e4 - 1e3j])
    delta = np.array([1e-3, 0.5, 0.1j])
    T, e, A, d = 1 / 328.125e3, 30e-9, 3.7, 0.4
    ts = np.array([0.2, 0.5, 0.9]) * T
    h = 1e-10
    xi = xt.modal_pss(lam, beta, delta, d, T, e, A, ts)
    dxi = (xt.modal_pss(lam, beta, delta, d, T, e, A, ts + h)
           - xt.modal_pss(lam, beta, delta, d, T, e, A, ts - h)) / (2 * h)
    w, wd = xt.wave_at(d, T, e, A, ts)
    rhs = lam[:, None] * xi + beta[:, None] * w[None] + delta[:, None] * wd[None]
    np.testing.assert_allclose(dxi, rhs, rtol=1e-5, atol=1e-6 * np.abs(rhs).max())
    np.testing.assert_allclose(xt.modal_pss(lam, beta, delta, d, T, e, A, [0.0]),
                               xt.modal_pss(lam, beta, delta, d, T, e, A, [T * (1 - 1e-12)]), rtol=1e-6)


# ------------------------------------------------------------------------------------------------ laws
def test_zero_coupling_gives_zero_crosstalk(circ):
    """No aggressor coupling (preset "none", and c_agg = 0 with tether adjacency kept): the ripple is exactly zero
    and the analog answer is the crosstalk-free DC, which matches the exact box solution (static error only)."""
    rng = np.random.default_rng(1)
    for preset in ("none", xt.get_preset("prototype", c_agg=0.0)):
        ev = xt.CrosstalkEvaluator(circ, preset)
        for _ in range(5):
            c = rng.uniform(-4, 4, 3)
            lb, ub = np.minimum(c, 0) - rng.uniform(0, 3, 3), np.maximum(c, 0) + rng.uniform(0, 3, 3)
            lb, ub = np.where(rng.random(3) < 0.5, lb, c), np.where(rng.random(3) < 0.5, ub, np.maximum(c, lb))
            mu, info = ev.solve(lb, ub, DUTIES, rng.uniform(0, 1e-3))
            assert np.all(info["ripple"] == 0.0)
            np.testing.assert_array_equal(mu, info["dc"])
            np.testing.assert_allclose(mu, np.clip(0.0, lb, ub), atol=1e-3 * circ.full_scale)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(c1=st.floats(0.5e-12, 60e-12), ratio=st.floats(1.05, 4.0))
def test_crosstalk_monotone_in_coupling_capacitance(circ, c1, ratio):
    """More aggressor coupling capacitance, more crosstalk: the RMS ripple over the PWM phases grows with c_agg."""
    lb, ub = np.array([-3.0, -2.0, 1.0]), np.array([-1.0, 2.0, 4.0])
    r1 = _ripple_rms(xt.CrosstalkEvaluator(circ, xt.get_preset("prototype", c_agg=c1)), lb, ub)
    r2 = _ripple_rms(xt.CrosstalkEvaluator(circ, xt.get_preset("prototype", c_agg=c1 * ratio)), lb, ub)
    assert 0 < r1 < r2


# ------------------------------------------------------------------------------------------------ flight + tool
def test_short_flight_metrics_are_computed_from_the_logs(circ):
    cfg = fig6.Fig6Config(duration=0.4, seed=3)
    res = fig6.fly("prototype", cfg, circ=circ)
    err = res.mu_qp_analog - res.mu_qp_digital
    m = res.metrics
    assert m["steps"] == 400 == res.t.size
    assert m["rms_error_mps2"] == pytest.approx(np.sqrt(np.mean(err ** 2)))
    assert m["rms_error_pct_range"] == pytest.approx(100 * m["rms_error_mps2"] / circ.output_range)
    assert m["rms_error_mps2"] > 0
    # the digital solution is the box projection of 0 (saturation-only QP), within daqp's tolerance
    from circuitqp.control.crazyflie import accel_bounds
    b = accel_bounds()
    np.testing.assert_allclose(res.mu_qp_digital, np.clip(0.0, b.mu_min - res.mu_d, b.mu_max - res.mu_d),
                               atol=1e-7)
    # the crosstalk is the logged ripple plus the small static error
    assert np.max(np.abs(err - res.ripple)) < 1e-3 * circ.full_scale


def test_tool_json_last_line(tmp_path):
    out = tmp_path / "fig6.png"
    p = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "reproduce_fig6.py"), "--duration", "0.3",
                        "--seed", "2", "--json", "--out", str(out), "--no-flip-check"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    for key in ("rms_error_pct_range", "rms_error_mps2"):
        assert set(d[key]) == {"prototype", "improved"}
        assert all(np.isfinite(v) and v > 0 for v in d[key].values())
    for k in ("prototype", "improved"):
        assert d["rms_error_pct_range"][k] == pytest.approx(100 * d["rms_error_mps2"][k] / d["output_range_mps2"])
    assert d["rms_error_mps2"]["improved"] < d["rms_error_mps2"]["prototype"]
    assert out.stat().st_size > 10000


# ------------------------------------------------------------------------------------------------ bad input
def test_bad_presets_and_capacitances_raise_named_errors(circ):
    with pytest.raises(xt.UnknownPresetError, match="bogus"):
        xt.get_preset("bogus")
    with pytest.raises(xt.CapacitanceError, match="c_agg"):
        xt.get_preset("prototype", c_agg=-1e-12)
    with pytest.raises(xt.CapacitanceError, match="c_adj"):
        xt.get_preset("improved", c_adj=float("nan"))
    with pytest.raises(xt.CrosstalkParameterError, match="pwm_frequency"):
        xt.get_preset("prototype", pwm_frequency=0.0)
    with pytest.raises(xt.CrosstalkParameterError, match="unknown field"):
        xt.get_preset("prototype", c_bogus=1.0)
    with pytest.raises(xt.UnknownPresetError):
        xt.CrosstalkEvaluator(circ, "nope")
    for cls in (xt.UnknownPresetError, xt.CapacitanceError, xt.CrosstalkParameterError):
        assert issubclass(cls, InputError)
    with pytest.raises(InputError, match="duration"):
        fig6.Fig6Config(duration=-1.0).validate()


def test_tool_bad_preset_exit_code():
    p = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "reproduce_fig6.py"), "--presets", "bogus",
                        "--out", "", "--json"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "bogus" in p.stderr


# ------------------------------------------------------------------------------------------------ refinement rounds
def test_rounds_budget_and_rate():
    """Each extra round costs one DAC write of the six row sources, one settling window and three ADC reads; the
    loop runs at the largest standard rate whose period holds the budget."""
    from circuitqp.control.timing import STANDARD_RATES_HZ, TimingModel
    rt = fig6.round_time_s()
    tm = TimingModel()
    assert rt["round_settle"] == pytest.approx(tm.default_settle_s())
    assert rt["round_dac"] == pytest.approx(6 * (24 / 21e6 + 50e-9))
    assert rt["round_adc"] == pytest.approx(3 * 0.5e-6)
    assert rt["total"] == pytest.approx(sum(v for k, v in rt.items() if k != "total"))
    for k in (0, 1, 2, 3):
        b, rate = fig6.rate_for_rounds(k)
        assert b == pytest.approx(0.6e-3 + k * rt["total"])
        assert 1.0 / rate >= b
        faster = [r for r in STANDARD_RATES_HZ if r > rate]
        assert all(1.0 / r < b for r in faster)
    assert fig6.rate_for_rounds(0)[1] == 1000.0 and fig6.rate_for_rounds(1)[1] < 1000.0


def test_rounds_lower_the_crosstalk_error(circ):
    """Same flight, same rate and budget: K = 1 and 2 extra rounds give a smaller RMS mu_qp error than K = 0, and
    K = 0 through the rounds path is the plain flight."""
    b, rate = fig6.rate_for_rounds(2)
    rms = []
    for k in (0, 1, 2):
        cfg = fig6.Fig6Config(duration=0.3, seed=1, rate_hz=rate, budget_s=b, rounds=k)
        m = fig6.fly("prototype", cfg, circ=circ, check=False).metrics
        rms.append(m["rms_error_mps2"])
        assert m["rounds"] == k and m.get("rounds_accepted", 0) <= k * m["steps"]
    assert rms[1] < rms[0] and rms[2] < rms[1], rms
    plain = fig6.fly("prototype", fig6.Fig6Config(duration=0.05, seed=1), circ=circ, check=False)
    zero = fig6.fly("prototype", fig6.Fig6Config(duration=0.05, seed=1, rounds=0), circ=circ, check=False)
    assert np.array_equal(plain.mu_qp_analog, zero.mu_qp_analog)


def test_rounds_table_rows(circ):
    rows = fig6.rounds_table(fig6.Fig6Config(duration=0.05), ("none",), (0, 1), circ=circ, check=False)
    assert [r["rounds"] for r in rows] == [0, 1]
    for r in rows:
        b, rate = fig6.rate_for_rounds(r["rounds"])
        assert r["rate_hz"] == rate and r["budget_ms"] == pytest.approx(b * 1e3)
        assert r["steps"] == int(round(0.05 * rate))
        assert r["rms_error_pct_range"] == pytest.approx(100 * r["rms_error_mps2"] / circ.output_range)


@pytest.mark.parametrize("k", [-1, 1.5, True])
def test_bad_rounds_raise(k):
    with pytest.raises(InputError, match="rounds"):
        fig6.Fig6Config(rounds=k).validate()
    with pytest.raises(InputError, match="rounds"):
        fig6.rate_for_rounds(k)


def test_tool_bad_rounds_exit_code():
    p = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "reproduce_fig6.py"), "--rounds", "0,-1",
                        "--out", "", "--json"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "--rounds" in p.stderr
