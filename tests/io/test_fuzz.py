"""Fuzzing the problem-file loaders (issue 10 "Fuzzing"): every adversarial JSON/QPS/MPS/MAT file gives a QP or a
named InputError — never another exception, never a hang. Quick CI profile (bounded, derandomized); the long run
is ``tools/fuzz.py --examples 20000``."""
from hypothesis import HealthCheck, given, settings

from io_fuzz_strategies import json_problem, mat_problem, problem_case, qps_problem

QUICK = settings(max_examples=150, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                        HealthCheck.function_scoped_fixture])
PER_INPUT_S = 20.0


def _check(tmp_path, case):
    suffix, data = case
    outcome, detail = problem_case(str(tmp_path), suffix, data, PER_INPUT_S)
    assert outcome in ("ok", "input_error"), f"{outcome} {detail} on {suffix} input {data[:300]!r}"


@QUICK
@given(case=json_problem())
def test_fuzz_json(tmp_path, case):
    _check(tmp_path, case)


@QUICK
@given(case=qps_problem())
def test_fuzz_qps_mps(tmp_path, case):
    _check(tmp_path, case)


@QUICK
@given(case=mat_problem())
def test_fuzz_mat(tmp_path, case):
    _check(tmp_path, case)
