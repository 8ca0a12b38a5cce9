"""Strangers' problem files (tests/data/problems, written by its make_corpus.py): what other tools write loads as
the problem the format means, every encoding of one problem loads as the same QP, bad files raise a named
InputError that names the file (and the line), and two laws: a reader never raises anything but InputError on a
mutated stranger's file, and a written problem read back is the same problem (JSON with c0, QPS, quadprog MAT)."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
import scipy.io as sio
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError
from circuitqp.io import load_problem, save_json, write_qps
from circuitqp.qp import QP
from io_fuzz_strategies import problem_case
from qp_asserts import assert_same_qp

HERE = os.path.dirname(os.path.abspath(__file__))
CORPUS = os.path.join(os.path.dirname(HERE), "data", "problems")
with open(os.path.join(CORPUS, "MANIFEST.json")) as _fh:
    MANIFEST = json.load(_fh)
LOADABLE = sorted(k for k, v in MANIFEST.items() if v["solve"] == "ok" or v["solve"][0] != 2
                  or v["solve"][1] in ("NotPositiveDefiniteError", "InfeasibleError"))
BAD = sorted(k for k, v in MANIFEST.items() if k not in LOADABLE)
INF = np.inf


def path(name):
    return os.path.join(CORPUS, name)


def assert_qp(qp: QP, **want):
    """``qp`` has exactly the given fields (dense arrays; others as QP's defaults)."""
    n = qp.n
    defaults = dict(f=np.zeros(n), A_ineq=np.zeros((0, n)), b_ineq=np.zeros(0), A_eq=np.zeros((0, n)),
                    b_eq=np.zeros(0), lb=np.full(n, -INF), ub=np.full(n, INF), c0=0.0)
    for k, v in {**defaults, **want}.items():
        got = getattr(qp, k)
        got = got.toarray() if sp.issparse(got) else np.asarray(got)
        np.testing.assert_array_equal(got, np.asarray(v, float), err_msg=k)


def test_corpus_is_complete():
    files = sorted(f for f in os.listdir(CORPUS) if f not in ("MANIFEST.json", "make_corpus.py"))
    assert files == sorted(MANIFEST)
    assert len(files) >= 50


@pytest.mark.parametrize("name", sorted(k for k, v in MANIFEST.items() if "same_as" in v))
def test_encodings_of_one_problem_load_the_same(name):
    assert_same_qp(load_problem(path(name)), load_problem(path(MANIFEST[name]["same_as"])))


def test_qps_ranges_bounds_constant_as_the_mps_format_defines_them():
    qp = load_problem(path("ranged.qps"))
    # c1: L, rhs 4, R 6 -> [-2, 4]; c2: G, rhs -1 -> x1 + x3 >= -1; c3: E, rhs 0.5, R -2 -> [-1.5, 0.5]
    assert_qp(qp, H=[[2, 0.5, 0], [0.5, 1, 0], [0, 0, 4]], f=[1, -2, 0], c0=3.5,
              A_ineq=[[1, 1, 0], [-1, -1, 0], [-1, 0, -1], [0, 1, -1], [0, -1, 1]], b_ineq=[4, 2, 1, 0.5, 1.5],
              lb=[-INF, -INF, -INF], ub=[-1, 3, INF])
    assert qp.name == "RANGED" and qp.meta["mps_format"] == "free"
    assert any("UP -1.0 on 'x1'" in w for w in qp.meta["warnings"])
    fixed = load_problem(path("ranged_fixed_spaces.mps"))
    assert fixed.meta["mps_format"] == "fixed" and fixed.meta["columns"] == ["x 1", "x 2", "x 3"]
    assert fixed.name == "RANGED FIXED"
    assert load_problem(path("ranged_max.qps")).meta["objsense"] == "max"


def test_qps_negative_up_and_zero_ranges():
    qp = load_problem(path("negative_up.mps"))
    # x: LO -4 given first, so UP -2 keeps it; y: UP -0.5 with no lower bound -> lb = -inf; z: MI then UP 0
    assert_qp(qp, H=np.eye(3), f=[1, 1, -1], A_ineq=[[1, 1, 0]], b_ineq=[-1], lb=[-4, -INF, -INF], ub=[-2, -0.5, 0])
    rz = load_problem(path("ranges_zero.mps"))
    # R = 0 on an E row and on an L row: both equalities; the G row stays one-sided
    assert_qp(rz, H=np.eye(2), f=[-1, -1], A_ineq=[[-1, 0]], b_ineq=[-0.1], A_eq=[[1, -1], [1, 1]],
              b_eq=[0.25, 1.5])


def test_osqp_key_set_as_two_sided_rows():
    qp = load_problem(path("osqp_keys.json"))
    # row 0: l = u -> equality; rows 1, 2: a single 1.0 -> bounds; row 3: upper side only
    assert_qp(qp, H=[[4, 1], [1, 2]], f=[1, 1], c0=2.5, A_ineq=[[1, -1]], b_ineq=[0.5], A_eq=[[1, 1]], b_eq=[1],
              lb=[0, 0], ub=[0.7, 0.7])
    c = load_problem(path("c0_coo.json"))
    assert_qp(c, H=[[2, 0], [0, 2]], f=[-2, 1], c0=-7.5, A_ineq=[[1, 1]], b_ineq=[0.5])   # COO (1,1) summed


QUADPROG = dict(H=[[2, 0.5, 0], [0.5, 1, 0.25], [0, 0.25, 3]], f=[1, -1, 0.5], A_ineq=[[1, 1, 1], [1, -1, 0]],
                b_ineq=[0.5, INF], A_eq=[[0, 1, -1]], b_eq=[0.2], lb=[-1, -INF, -1], ub=[1, 1, INF])


def test_quadprog_mat_as_quadprog_means_it():
    qp = load_problem(path("quadprog_dense.mat"))
    assert_qp(qp, **QUADPROG)
    assert qp.meta["format"] == "quadprog-mat" and qp.meta["skipped_fields"] == ["name"]
    assert load_problem(path("quadprog_struct.mat")).meta["format"] == "quadprog-mat"
    lp = load_problem(path("quadprog_lp.mat"))        # H = [] with f: an LP
    assert lp.H.nnz == 0 and lp.n == 2


def test_benchmark_mat_field_sets_agree_with_quadprog():
    """The OSQP-benchmark file (no r) and the Maros–Meszaros file (r, n, m, 1e20 infinities) hold the quadprog
    problem as two-sided rows: the same feasible set and objective (row layout differs: bounds first)."""
    qd = load_problem(path("quadprog_dense.mat"))
    for name, c0 in (("osqp_benchmark.mat", 0.0), ("maros_style.mat", 1.25)):
        qp = load_problem(path(name))
        np.testing.assert_array_equal(qp.H.toarray(), qd.H.toarray())
        np.testing.assert_array_equal(qp.f, qd.f)
        np.testing.assert_array_equal(qp.lb, qd.lb)
        np.testing.assert_array_equal(qp.ub, qd.ub)
        np.testing.assert_array_equal(qp.A_eq.toarray(), qd.A_eq.toarray())
        np.testing.assert_array_equal(qp.A_ineq.toarray(), qd.A_ineq.toarray()[:1])   # the +inf row is vacuous
        assert qp.c0 == c0


BAD_WORDS = {
    "bound_bv.mps": ["bound_bv.mps:14:", "BV", "binary"], "bound_li.mps": [":14:", "LI", "integer"],
    "bound_ui.mps": [":14:", "UI"], "marker_int.mps": [":7:", "MARKER INTORG"],
    "dup_entry.qps": [":13:", "duplicate entry", "'x2'", "'c3'"], "no_endata.qps": ["missing ENDATA"],
    "mixed_keys.json": ["two formats mixed", "q"], "mixed_fields.mat": ["two formats mixed", "lb"],
    "unknown_field.mat": ["unknown field(s) Q"], "complex_f.mat": ["f holds complex"],
    "matlab_v73.mat": ["v7.3", "HDF5"], "quadprog_a_without_b.mat": ["A is given but b is not"],
    "zero_row_violated.json": ["A_ineq row 0 is all zero"],
    "osqp_upper_triangle.mat": ["P holds one triangle only", "full symmetric P"],
}


@pytest.mark.parametrize("name", BAD)
def test_bad_strangers_raise_a_named_error_naming_the_file(name):
    want = MANIFEST[name]["solve"]
    with pytest.raises(InputError) as ei:
        load_problem(path(name))
    assert type(ei.value).__name__ == want[1]
    msg = str(ei.value)
    assert path(name) in msg
    for w in BAD_WORDS[name]:
        assert w in msg, (w, msg)


def test_every_bad_file_has_its_words():
    assert sorted(BAD_WORDS) == BAD


@pytest.mark.parametrize("name", LOADABLE)
def test_stranger_written_back_as_qps_and_json_is_the_same_problem(tmp_path, name):
    qp = load_problem(path(name))
    write_qps(qp, tmp_path / "back.qps")
    save_json(qp, tmp_path / "back.json")
    assert_same_qp(load_problem(tmp_path / "back.qps"), qp)
    assert_same_qp(load_problem(tmp_path / "back.json"), qp)


# ---------------------------------------------------------------------------------------------------- laws
TEXT = sorted(k for k in MANIFEST if not k.endswith(".mat"))
MATS = sorted(k for k in MANIFEST if k.endswith(".mat"))
LAW = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@st.composite
def mutated(draw):
    """A corpus file with up to 4 byte-level edits (replace, insert, delete, truncate)."""
    name = draw(st.sampled_from(TEXT + MATS))
    with open(path(name), "rb") as fh:
        data = bytearray(fh.read())
    alphabet = b" \t\r\n*$-+.eE0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ\"[]{},:'\x00\xff"
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.integers(0, 3))
        k = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == 0 and data:
            data[k] = draw(st.sampled_from(alphabet))
        elif op == 1:
            data[k:k] = bytes([draw(st.sampled_from(alphabet))])
        elif op == 2 and data:
            del data[k:k + draw(st.integers(1, 20))]
        else:
            data = data[:k]
    return os.path.splitext(name)[1], bytes(data)


@LAW
@given(case=mutated())
def test_law_reader_raises_only_input_errors_on_mutated_strangers(tmp_path, case):
    outcome, detail = problem_case(str(tmp_path), *case, time_limit=20.0)
    assert outcome in ("ok", "input_error"), (outcome, detail, case[0], case[1][:200])


@st.composite
def qps_with_c0(draw):
    """Random small convex QPs with infinite entries, fixed variables and a constant."""
    n = draw(st.integers(1, 4))
    p, q = draw(st.integers(0, 3)), draw(st.integers(0, 2))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31)))
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    A = rng.normal(size=(p, n)) * (rng.random((p, n)) < 0.7)
    b = rng.normal(size=p)
    b[~A.any(axis=1)] = np.abs(b[~A.any(axis=1)])      # a zero row needs 0 <= b
    b[rng.random(p) < 0.2] = INF
    lb = np.where(rng.random(n) < 0.4, -INF, -rng.random(n))
    ub = np.where(rng.random(n) < 0.4, INF, rng.random(n))
    fixed = rng.random(n) < 0.2
    ub[fixed] = lb[fixed] = np.where(np.isfinite(lb[fixed]), lb[fixed], 0.5)
    return QP(H, rng.normal(size=n), A, b, rng.normal(size=(q, n)), rng.normal(size=q), lb, ub,
              c0=float(rng.normal()) * draw(st.sampled_from([0.0, 1.0, 1e6])))


@LAW
@given(qp=qps_with_c0())
def test_law_written_problem_reads_back_the_same(tmp_path, qp):
    save_json(qp, tmp_path / "p.json")
    write_qps(qp, tmp_path / "p.qps")
    assert_same_qp(load_problem(tmp_path / "p.json"), qp)
    assert_same_qp(load_problem(tmp_path / "p.qps"), qp)


@LAW
@given(qp=qps_with_c0(), sparse=st.booleans(), struct=st.booleans())
def test_law_quadprog_mat_reads_back_the_same(tmp_path, qp, sparse, struct):
    """A QP saved with quadprog's argument names (sparse or dense, top level or in a struct, [] for what is
    absent) reads back as the same problem (c0 is not a quadprog argument: 0)."""
    mat = (lambda M: sp.csc_matrix(M)) if sparse else (lambda M: M.toarray())
    d = {"H": mat(qp.H), "f": qp.f, "A": mat(qp.A_ineq) if qp.p else np.zeros((0, 0)),
         "b": qp.b_ineq if qp.p else np.zeros((0, 0)), "Aeq": mat(qp.A_eq) if qp.q else np.zeros((0, 0)),
         "beq": qp.b_eq if qp.q else np.zeros((0, 0)), "lb": qp.lb, "ub": qp.ub}
    sio.savemat(tmp_path / "p.mat", {"problem": d} if struct else d)
    assert_same_qp(load_problem(tmp_path / "p.mat"), qp.replace(c0=0.0))


@LAW
@given(qp=qps_with_c0())
def test_law_dense_rows_and_coo_triplets_are_the_same_problem(tmp_path, qp):
    def coo(M):
        C = M.tocoo()
        return {"shape": list(C.shape), "row": C.row.tolist(), "col": C.col.tolist(), "data": C.data.tolist()}
    save_json(qp, tmp_path / "dense.json")
    d = json.loads((tmp_path / "dense.json").read_text())
    for k in ("H", "A_ineq", "A_eq"):
        if k in d:
            d[k] = coo(getattr(qp, k))
    (tmp_path / "coo.json").write_text(json.dumps(d))
    assert_same_qp(load_problem(tmp_path / "coo.json"), load_problem(tmp_path / "dense.json"))


@LAW
@given(qp=qps_with_c0())
def test_law_embedded_problem_object_reads_back_the_same(qp):
    """The problem object synth puts in OUT.readout.json (sparse triplets) is the same problem after JSON text."""
    from circuitqp.io.json_io import problem_from_json, problem_to_json
    text = json.dumps(problem_to_json(qp), allow_nan=False)
    assert_same_qp(problem_from_json(json.loads(text), "embedded"), qp)
