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


def test_mat_sparse_with_out_of_range_indices_is_a_named_error_not_heap_corruption(tmp_path):
    """Found by ``tools/fuzz.py --examples 20000`` (the MAT target ended in "double free or corruption"): a sparse
    field whose row indices exceed its shape went unchecked into scipy's C routines in this process."""
    import io

    import numpy as np
    import pytest
    import scipy.io as sio
    import scipy.sparse as sp

    from circuitqp.errors import ProblemFileError
    from circuitqp.io import load_problem
    P = sp.csc_matrix(np.eye(2))
    P.indices[1] = 7                      # row 7 of a 2 x 2 matrix
    buf = io.BytesIO()
    sio.savemat(buf, {"P": P, "q": np.ones(2), "A": sp.csc_matrix((0, 2)), "l": np.zeros(0), "u": np.zeros(0),
                      "r": 0.0, "n": 2.0, "m": 0.0})
    path = tmp_path / "badidx.mat"
    path.write_bytes(buf.getvalue())
    with pytest.raises(ProblemFileError, match="indices"):
        load_problem(str(path))
