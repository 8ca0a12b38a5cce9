"""Issue 10 item 3: a constraint matrix without its right-hand side (or the reverse) is a named error, never a
silently dropped row; the same through every loader. Also complex and oversized values."""
import json

import numpy as np
import pytest
import scipy.io as sio
import scipy.sparse as sp

from circuitqp.errors import InputError, ProblemFileError, ShapeError
from circuitqp.io import load_problem
from circuitqp.qp import QP

H = [[2.0, 0.0], [0.0, 2.0]]


@pytest.mark.parametrize("kw,match", [
    (dict(A_ineq=[[1.0, 1.0]]), "b_ineq: missing, A_ineq has 1 rows"),
    (dict(A_eq=[[1.0, -1.0]]), "b_eq: missing, A_eq has 1 rows"),
    (dict(b_ineq=[1.0]), "b_ineq: has 1 entries but A_ineq is missing"),
    (dict(b_eq=[0.0, 1.0]), "b_eq: has 2 entries but A_eq is missing"),
    (dict(A_ineq=[[1.0, 1.0]], b_ineq=[1.0, 2.0]), "b_ineq: expected length 1, got 2"),
    (dict(A_eq=np.zeros((0, 2)), b_eq=[1.0]), "b_eq: has 1 entries but A_eq is empty"),
    (dict(lb=[0.0]), "lb: expected length 2"), (dict(ub=[1.0, 2.0, 3.0]), "ub: expected length 2"),
    (dict(f=[1j, 0]), "complex"), (dict(A_ineq=sp.csr_matrix(np.array([[1j, 0]])), b_ineq=[1]), "complex"),
    (dict(f=[np.complex128(1), 0]), "complex"), (dict(f=[10 ** 400, 0]), "numeric vector"),
    (dict(c0="x"), "c0"),
])
def test_unpaired_or_bad_constraint_data_is_a_shape_error(kw, match):
    with pytest.raises(ShapeError, match=match):
        QP(H, **kw)


def test_a_ineq_without_b_ineq_used_to_drop_the_rows():
    """Before: QP(H, A_ineq=A) filled b_ineq = +inf and the rows vanished (x = the unconstrained optimum)."""
    with pytest.raises(ShapeError):
        QP(H, f=[-4.0, -4.0], A_ineq=[[1.0, 1.0]])
    qp = QP(H, f=[-4.0, -4.0], A_ineq=[[1.0, 1.0]], b_ineq=[1.0])
    assert qp.p == 1 and qp.b_ineq[0] == 1.0


@pytest.mark.parametrize("data,match", [
    ({"H": H, "A_ineq": [[1, 1]]}, "b_ineq: missing"), ({"H": H, "A_eq": [[1, 1]]}, "b_eq: missing"),
    ({"H": H, "b_ineq": [1]}, "A_ineq is missing"), ({"H": H, "b_eq": [1]}, "A_eq is missing"),
    ({"H": H, "A_ineq": [], "b_ineq": [1]}, "A_ineq is empty"),
])
def test_json_loader_names_the_file_and_the_missing_half(tmp_path, data, match):
    p = tmp_path / "p.json"
    p.write_text(json.dumps(data))
    with pytest.raises(ShapeError, match=rf"{p}: .*{match}"):
        load_problem(p)


def test_mat_loader_refuses_complex_text_and_bad_sizes(tmp_path):
    base = {"P": sp.csc_matrix(np.eye(2)), "q": np.ones(2), "A": sp.csc_matrix(np.ones((1, 2))),
            "l": np.zeros(1), "u": np.ones(1)}
    for change, cls, match in (({"q": np.ones(2) * 1j}, ProblemFileError, "complex"),
                               ({"P": sp.csc_matrix(np.eye(2) * (1 + 1j))}, ProblemFileError, "complex"),
                               ({"q": np.array(["a", "b"])}, ProblemFileError, "not numeric"),
                               ({"u": np.ones((2, 2))}, ShapeError, "vector"),
                               ({"n": np.array([np.nan])}, ShapeError, "disagrees")):
        p = tmp_path / "p.mat"
        sio.savemat(p, {**base, **change})
        with pytest.raises(cls, match=match):
            load_problem(p)
    p.write_bytes(b"MATLAB 5.0 MAT-file" + bytes(range(256)) * 4)
    with pytest.raises(InputError, match="MAT file"):
        load_problem(p)


CRASH_HEX = (
    "4d41544c414220352e30204d41542d66696c6520506c6174666f726d3a20706f7369782c2043726561746564206f6e3a2046"
    "7269204465632031382030383a35373a32302032303236000000000000000000000000000000000000000000000000000000"
    "0000000000000000000000000000000000000000000000000001494d0e000000800000000600000008000000050000000400"
    "0000050000000800000002000000020000000100010050000000050000001000000000000000010000000000000001000000"
    "050000000c00000000000000020000000400000000000000090000002000000022dd862f1e561140e0cae5907abfdb3fe0ca"
    "e5907abfdb3f6a1fe11286b7f83f0e0000004000000006000000080000000600000000000000050000000800000001000000"
    "02000000010001007100000009000000100000002f0c5c2b73a2c8bf96a5715e10f7cabf0e00000050000000060000000800"
    "000005000000010000000500000008000000000000000200000001000100410000000500000000000000050000000c000000"
    "000000000000000009000000000000000e000000300000000600000008000000060000000000000005000000080000000000"
    "000000000000010001006c00000009000000000000000e000000300000000600000008000000060000000000000005000000"
    "080000000000000000000000010001007500000009000000000000000e000000380000000600000008000000060000000000"
    "0000050000000800000001000000010000000100010072000000090000000800000000000000000000000e00000038000000"
    "0600000008000000060000000000000005000000080000000100000001000000010001006e00000009000000080000000000"
    "0000000000400e00000038000000060000000800000006000000000000000500000008000000010000000100000001000100"
    "6d00000009000000080000000000000000000000"
)


def _crashing_mat(tmp_path):
    """A MAT file (720 bytes, found by tools/fuzz.py: a fuzzed Maros–Meszaros-style file) on which scipy 1.17's
    loadmat dereferences NULL in _mio5_utils."""
    p = tmp_path / "crash.mat"
    p.write_bytes(bytes.fromhex(CRASH_HEX))
    return p


def test_a_mat_file_that_crashes_scipys_reader_is_a_problem_file_error(tmp_path):
    p = _crashing_mat(tmp_path)
    # (scipy 1.17.1 dies with SIGSEGV on this file in-process; here the worker dies and the caller gets the error)
    with pytest.raises(ProblemFileError, match="not a readable MAT file"):
        load_problem(p)
    # the worker was restarted: the next file loads
    good = tmp_path / "good.mat"
    sio.savemat(good, {"P": sp.csc_matrix(np.eye(2)), "q": np.ones(2), "A": sp.csc_matrix((0, 2)),
                       "l": np.zeros(0), "u": np.zeros(0)})
    assert load_problem(good).n == 2


def test_user_text_in_names_is_reduced_to_one_safe_line(tmp_path):
    """File stems and QPS NAME cards reach titles, plots and reports: the QP keeps only safe_text of them."""
    from circuitqp.names import safe_text
    odd = tmp_path / "q\n.control\nshell touch PWNED\n.endc\n.json"
    odd.write_text(json.dumps({"H": H}))
    qp = load_problem(odd)
    assert "\n" not in qp.name and qp.name == safe_text(qp.name) and qp.name.startswith("q ")
    qps = tmp_path / "p.qps"
    qps.write_text("NAME \x1b[31mred\x07 $(rm -rf x)\nROWS\n N OBJ\nCOLUMNS\n    X1 OBJ 1\nQUADOBJ\n    X1 X1 2\nENDATA\n")
    name = load_problem(qps).name
    assert name == safe_text(name) and "\x1b" not in name and "$" not in name and "(" not in name
    assert QP(H, name="").name == "qp"


def _any_value():
    from hypothesis import strategies as st
    leaf = st.one_of(st.none(), st.booleans(), st.integers(-(10 ** 400), 10 ** 400), st.floats(), st.text(max_size=3),
                     st.complex_numbers(max_magnitude=10))
    return st.one_of(leaf, st.recursive(leaf, lambda c: st.lists(c, max_size=3), max_leaves=8),
                     st.integers(0, 3).map(lambda n: np.eye(n) if n else np.zeros((0, 2))),
                     st.integers(1, 3).map(lambda n: sp.random(n, 2, density=0.5, random_state=n, format="csr")))


def test_qp_constructor_gives_a_qp_or_a_named_input_error():
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st
    keys = ["f", "A_ineq", "b_ineq", "A_eq", "b_eq", "lb", "ub", "c0", "name"]

    @settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    @given(H=st.one_of(_any_value(), st.just(H)), extra=st.dictionaries(st.sampled_from(keys), _any_value(), max_size=4))
    def run(H, extra):
        try:
            qp = QP(H, **extra)
        except InputError:
            return
        assert qp.name and "\n" not in qp.name
        assert np.all(np.isfinite(qp.H.data)) and qp.A_ineq.shape[0] == qp.b_ineq.size
        assert qp.A_eq.shape[0] == qp.b_eq.size and qp.lb.size == qp.ub.size == qp.n
    run()
