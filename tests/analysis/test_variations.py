"""Variation sources: analytic propagation through a one-row array, quantization bounds, no mutation, bad input."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.board import variations as V
from circuitqp.analysis.montecarlo import SweepProblem, evaluate_sample, run_sweep, sample_rngs
from circuitqp.errors import InputError, RangeError
from circuitqp.board import eseries

from analysis_common import MAV_VARS, one_row_netlist


def _problem(nl):
    from circuitqp.sim.dc import solve_dc
    x = solve_dc(nl).readout(nl)
    return SweepProblem(nl, x, None, "one-row", x)


def test_one_row_tolerance_matches_analytic(tmp_path):
    rs, rg, vs, tol = 10e3, 20e3, 0.5, 5.0
    k, t = rs / rg, tol / 100
    prob = _problem(one_row_netlist(rs, rg, vs))
    assert prob.x_ref[0] == pytest.approx(vs, rel=1e-12)     # nominal: the row enforces x = V_s exactly
    spec = [{"name": "resistor_tol", "tol_pct": tol, "names": ["RS0_z0"]}]
    res = run_sweep(prob, spec, 4000, str(tmp_path / "one.jsonl"), seed=7, scheduler="inline", progress=False)
    x = np.array([r["x"][0] for r in res.records])
    # per sample: the recorded seed reproduces the draw, and the circuit obeys x = V_s / (1 + e k)
    for r in res.records[:50]:
        e = sample_rngs(r["seed"], r["index"])[1].uniform(-t, t, 1)[0]
        assert r["x"][0] == pytest.approx(vs / (1 + e * k), rel=1e-9)
    # statistics: e ~ U(-t, t) -> E[x] = V_s ln((1+kt)/(1-kt)) / (2kt), E[x^2] = V_s^2 / (1 - k^2 t^2)
    mean = vs * math.log((1 + k * t) / (1 - k * t)) / (2 * k * t)
    var = vs ** 2 / (1 - (k * t) ** 2) - mean ** 2
    n = x.size
    assert abs(x.mean() - mean) < 4 * math.sqrt(var / n)
    assert abs(x.var(ddof=1) - var) < 4 * var * math.sqrt(2 / (n - 1))


def test_gaussian_is_three_sigma():
    rng = np.random.default_rng(3)
    nl = one_row_netlist()
    vals = [V.apply_variations(nl, [V.ResistorTolerance(3.0, "gaussian", names=["RS0_z0"])], rng)["RS0_z0"].value
            for _ in range(3000)]
    rel = np.array(vals) / 10e3 - 1
    assert rel.std() == pytest.approx(0.01, rel=0.08)


def test_original_netlist_untouched(mav_problem):
    nl = mav_problem.netlist
    before = [(c.name, c.value) for c in nl.components]
    out = V.apply_variations(nl, [V.make_variation(**s) for s in MAV_VARS] + [V.ESeriesQuantization("E24"),
                                                                             V.DACQuantization()],
                             np.random.default_rng(0))
    assert [(c.name, c.value) for c in nl.components] == before
    assert any(c.value != v for c, (_, v) in zip(out.components, before))


@settings(max_examples=200, deadline=None)
@given(bits=st.integers(1, 16), lo=st.floats(-5, 0), span=st.floats(0.1, 10), u=st.floats(0, 1))
def test_quantize_within_half_lsb(bits, lo, span, u):
    hi = lo + span
    lsb = span / 2 ** bits
    v = lo + u * (span - lsb)              # inside the code range [lo, hi - LSB]
    q = float(V.quantize(v, bits, lo, hi))
    assert abs(q - v) <= lsb / 2 * (1 + 1e-9)
    k = (q - lo) / lsb
    assert abs(k - round(k)) < 1e-6 and 0 <= round(k) < 2 ** bits


def test_dac_adc_digipot_eseries_bounds(mav_problem):
    nl = mav_problem.netlist
    rng = np.random.default_rng(0)
    dac = V.DACQuantization(bits=10, preset="MAX5725")
    bits, lo, hi = dac.params()
    out = V.apply_variations(nl, [dac], rng)
    lsb = (hi - lo) / 2 ** bits
    for c in nl.by_role("rowsrc"):
        assert abs(out[c.name].value - c.value) <= lsb / 2 * (1 + 1e-9)
    pot = V.Digipot(bits=6, r_full=1e6, r_wiper=75.0, rows=[0, 1, 2, 3, 4])
    pot.validate(nl)
    out = V.apply_variations(nl, [pot], rng)
    stars = pot.targets(nl)
    assert stars
    for c in stars:
        assert abs(out[c.name].value - c.value) <= pot.r_full / 2 ** pot.bits / 2 * (1 + 1e-9)
    out = V.apply_variations(nl, [V.ESeriesQuantization("E96")], rng)
    worst = eseries.worst_case_error("E96")
    for c in nl.by_kind("R"):
        assert abs(out[c.name].value - c.value) / c.value <= worst * (1 + 1e-9)
    for c in nl.by_role("negres"):
        assert abs(out[c.name].value - c.value) / abs(c.value) <= worst / (1 - worst) * (1 + 1e-9)
    # ADC: every measured node within LSB/2 -> readout error bounded by |matrix| row sums * LSB/2
    adc = V.ADCQuantization()
    ab, alo, ahi = adc.params()
    from circuitqp.sim.dc import solve_dc
    dc = solve_dc(nl, check=False)
    x0 = nl.readout.apply(dc.voltages)
    xq = V.measure(dc.voltages, nl, [adc])
    bound = np.abs(nl.readout.matrix).sum(axis=1) * (ahi - alo) / 2 ** ab / 2
    assert np.all(np.abs(xq - x0) <= bound * (1 + 1e-9))


def test_presets_documented():
    assert V.CONVERTER_PRESETS["MAX5725"]["bits"] == 12 and V.CONVERTER_PRESETS["STM32F405"]["bits"] == 12
    assert "MAX5725" in V.__doc__ or "MAX5725" in (V.DACQuantization.__doc__ or "")


@pytest.mark.parametrize("spec, exc, words", [
    ({"name": "resistor_tolerance"}, V.UnknownVariationError, "unknown variation 'resistor_tolerance'"),
    ({"name": "resistor_tol", "tol_pct": -1}, V.ToleranceError, "-1"),
    ({"name": "nic_mismatch", "tol_pct": -0.5}, V.ToleranceError, "-0.5"),
    ({"name": "resistor_tol", "tol_pct": 1, "dist": "cauchy"}, V.VariationError, "cauchy"),
    ({"name": "dac", "bits": 0}, V.BitsError, "bits 0"),
    ({"name": "adc", "bits": -3}, V.BitsError, "bits -3"),
    ({"name": "digipot", "bits": 0, "rows": [0]}, V.BitsError, "bits 0"),
    ({"name": "dac", "preset": "AD5686"}, V.VariationError, "AD5686"),
    ({"name": "digipot", "rows": [0], "r_full": 1e3}, RangeError, "outside the digipot range"),
    ({"name": "resistor_tol", "tolerance": 1}, V.VariationError, "tolerance"),
])
def test_bad_variation_input(mav_problem, tmp_path, spec, exc, words):
    out = tmp_path / "bad.jsonl"
    with pytest.raises(exc) as ei:
        run_sweep(mav_problem, [spec], 10, str(out), scheduler="inline", progress=False)
    assert isinstance(ei.value, InputError) and words in str(ei.value)
    assert not out.exists()                 # checked before any work


def test_rerun_sample_alone(mav_problem, tmp_path):
    res = run_sweep(mav_problem, MAV_VARS, 20, str(tmp_path / "a.jsonl"), seed=11, scheduler="inline",
                    progress=False)
    r = res.records[13]
    assert evaluate_sample(mav_problem, res.header["config"]["variations"], r["seed"], r["index"]) == r
