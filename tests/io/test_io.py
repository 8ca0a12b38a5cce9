"""Problem-file loaders: JSON, Maros–Meszaros MAT, QPS/MPS (circuitqp.io)."""
from __future__ import annotations

import glob
import json
import math
import os
import shutil

import numpy as np
import pytest
import scipy.io as sio
import scipy.sparse as sp
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from circuitqp.errors import (BoundsError, InputError, NonFiniteError, NotSymmetricError, ProblemFileError,
                              ShapeError)
from circuitqp.io import SUPPORTED, load_problem, save_json, write_qps
from circuitqp.qp import QP
from circuitqp.reference import solve_reference

from circuitqp.data import maros_meszaros_dir
from qp_asserts import assert_same_qp

MM_DIR = str(maros_meszaros_dir())
MM_FILES = sorted(glob.glob(os.path.join(MM_DIR, "*.mat")))


# ---------------------------------------------------------------------------------------------------- helpers
def random_qp(rng, n, p, q, density=0.4, name="rand") -> QP:
    """Seeded random QP with sparse symmetric H, some infinite b_ineq/bounds, and c0."""
    L = sp.random(n, n, density=density, random_state=rng, data_rvs=rng.standard_normal)
    H = (L + L.T + sp.identity(n) * n).tocsr()
    A_ineq = sp.random(p, n, density=density, random_state=rng, data_rvs=rng.standard_normal).tocsr()
    A_eq = sp.random(q, n, density=density, random_state=rng, data_rvs=rng.standard_normal).tocsr()
    A_eq = A_eq + sp.csr_matrix((np.ones(q), (np.arange(q), np.arange(q) % n)), shape=(q, n))  # no empty row
    b_ineq = rng.standard_normal(p) * 10
    b_ineq[rng.random(p) < 0.2] = np.inf
    b_ineq[np.diff(A_ineq.indptr) == 0] = 1.0
    lb = np.where(rng.random(n) < 0.5, -rng.random(n) * 3, -np.inf)
    ub = np.where(rng.random(n) < 0.5, rng.random(n) * 3, np.inf)
    fx = rng.random(n) < 0.1
    ub[fx] = lb[fx] = np.where(np.isfinite(lb[fx]), lb[fx], 0.5)
    return QP(H=H, f=rng.standard_normal(n), A_ineq=A_ineq, b_ineq=b_ineq, A_eq=A_eq, b_eq=rng.standard_normal(q),
              lb=lb, ub=ub, c0=float(rng.standard_normal()), name=name)


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
entry = st.one_of(st.just(0.0), finite)


@st.composite
def qps(draw):
    """Small QPs with arbitrary (repr-sensitive) floats, zeros, infinite bounds and rows."""
    n = draw(st.integers(1, 4))
    p = draw(st.integers(0, 3))
    q = draw(st.integers(0, 2))
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            H[i, j] = H[j, i] = draw(entry)
    A_ineq = np.array([[draw(entry) for _ in range(n)] for _ in range(p)]).reshape(p, n)
    A_eq = np.array([[draw(entry) for _ in range(n)] for _ in range(q)]).reshape(q, n)
    b_ineq = np.array([draw(st.one_of(finite, st.just(math.inf))) for _ in range(p)])
    b_eq = np.array([draw(finite) for _ in range(q)])
    lb = np.array([draw(st.one_of(finite, st.just(-math.inf))) for _ in range(n)])
    ub = np.array([draw(st.one_of(finite, st.just(math.inf))) for _ in range(n)])
    fix = np.array([draw(st.booleans()) for _ in range(n)]) & np.isfinite(lb)
    ub[fix] = lb[fix]
    f = np.array([draw(entry) for _ in range(n)])
    c0 = draw(finite)
    try:
        return QP(H=H, f=f, A_ineq=A_ineq, b_ineq=b_ineq, A_eq=A_eq, b_eq=b_eq, lb=lb, ub=ub, c0=c0, name="hyp")
    except InputError:
        assume(False)


# ---------------------------------------------------------------------------------------------------- dispatch
def test_load_problem_unknown_suffix(tmp_path):
    p = tmp_path / "prob.txt"
    p.write_text("{}")
    with pytest.raises(ProblemFileError) as ei:
        load_problem(p)
    msg = str(ei.value)
    assert str(p) in msg and all(s in msg for s in SUPPORTED)
    with pytest.raises(ProblemFileError, match="none"):
        load_problem(tmp_path / "noext")


@pytest.mark.parametrize("suffix", [".json", ".mat", ".qps", ".mps", ".QPS"])
def test_load_problem_missing_file(tmp_path, suffix):
    p = tmp_path / f"absent{suffix}"
    with pytest.raises(ProblemFileError, match="no such file") as ei:
        load_problem(p)
    assert str(p) in str(ei.value)


def test_load_problem_directory(tmp_path):
    d = tmp_path / "dir.json"
    d.mkdir()
    with pytest.raises(ProblemFileError, match="not a regular file"):
        load_problem(d)


def test_load_problem_suffix_case_insensitive(tmp_path):
    qp = random_qp(np.random.default_rng(3), 4, 2, 1)
    write_qps(qp, tmp_path / "a.qps")
    shutil.copy(tmp_path / "a.qps", tmp_path / "b.MPS")
    save_json(qp.replace(c0=0.0), tmp_path / "c.JSON")
    shutil.copy(os.path.join(MM_DIR, "TAME.mat"), tmp_path / "TAME.MAT")
    assert_same_qp(load_problem(tmp_path / "a.qps"), load_problem(tmp_path / "b.MPS"))
    assert_same_qp(load_problem(tmp_path / "c.JSON"), qp, c0=False)
    assert_same_qp(load_problem(tmp_path / "TAME.MAT"), load_problem(os.path.join(MM_DIR, "TAME.mat")))
    assert load_problem(tmp_path / "b.MPS", name="given").name == "given"


# ---------------------------------------------------------------------------------------------------- JSON
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.filter_too_much])
@given(qp=qps())
def test_json_round_trip_hypothesis(tmp_path, qp):
    save_json(qp, tmp_path / "p.json")
    back = load_problem(tmp_path / "p.json")
    assert_same_qp(back, qp)            # c0 included: the JSON format stores it
    assert back.name == "p"


def test_json_round_trip_seeded(tmp_path):
    rng = np.random.default_rng(11)
    for k in range(5):
        qp = random_qp(rng, 12, 7, 3)
        save_json(qp, tmp_path / f"r{k}.json")
        assert_same_qp(load_problem(tmp_path / f"r{k}.json"), qp, c0=False)
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp")]


def test_json_infinity_spellings(tmp_path):
    p = tmp_path / "inf.json"
    p.write_text('{"H": [[2, 0, 0], [0, 2, 0], [0, 0, 2]], "lb": ["-inf", "-Infinity", -1e400],\n'
                 ' "ub": ["inf", "Infinity", 1e309], "A_ineq": [[1, 1, 1]], "b_ineq": ["+INF"]}')
    qp = load_problem(p)
    assert np.all(np.isneginf(qp.lb)) and np.all(np.isposinf(qp.ub)) and np.isposinf(qp.b_ineq[0])
    assert qp.H.toarray().tolist() == [[2, 0, 0], [0, 2, 0], [0, 0, 2]]


def _write(tmp_path, text, name="bad.json"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _assert_load_fails(p, exc, words):
    """load_problem(p) raises ``exc`` whose message names the file and contains every one of ``words``."""
    with pytest.raises(exc) as ei:
        load_problem(p)
    msg = str(ei.value)
    assert str(p) in msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("text, exc, words", [
    ('{"H": [[1]], "name": "x"}', ProblemFileError, ["'name'", "H, f, A_ineq, b_ineq, A_eq, b_eq, lb, ub"]),
    ('{"H": [[1]], "c0": "one"}', ProblemFileError, ["c0", "'one'"]),
    ('{"H": [[1]], "c": 1}', ProblemFileError, ["'c'", "allowed keys"]),
    ('[[1]]', ProblemFileError, ["top level", "object"]),
    ('{"H": [[1, 0], [0, 1]], "f": [1, 2, 3]}', ShapeError, ["f", "length 2", "3"]),
    ('{"H": [[1, 0], [0]]}', ShapeError, ["H[1]", "row has 1"]),
    ('{"H": [[1, 0], [0, 1]], "A_eq": [[1, 1, 1]], "b_eq": [0]}', ShapeError, ["A_eq", "columns"]),
    ('{"H": [[1, 0], [0, 1]], "f": [[1], [2]]}', ShapeError, ["f[0]", "flat"]),
    ('{"H": [[1, 0], [0, 1]], "f": 3}', ProblemFileError, ["f", "list"]),
    ('{"H": [[1, 0], [0, 1]], "f": [1, "abc"]}', ProblemFileError, ["f[1]", "'abc'"]),
    ('{"H": [[1, 0], [0, 1]], "f": [true, 1]}', ProblemFileError, ["f[0]", "true"]),
    ('{"H": [[1, 0], [0, 1]], "lb": [0, null]}', ProblemFileError, ["lb[1]", "null"]),
    ('{"H": [[1, 0], [0, 1]], "f": [NaN, 1]}', NonFiniteError, ["f[0]", "NaN"]),
    ('{"H": [[1, 0], [0, "nan"]]}', NonFiniteError, ["H[1,1]"]),
    ('{"H": [[1, 0], [0, 1]], "b_eq": ["nan"], "A_eq": [[1, 1]]}', NonFiniteError, ["b_eq[0]"]),
    ('{"H": [[1, 2], [0, 1]]}', NotSymmetricError, ["symmetric"]),
    ('{"f": [1, 2]}', ProblemFileError, ["missing key 'H'"]),
    ('{"H": []}', ShapeError, ["no variables"]),
    ('{"H": [[1, 0], [0, 1]], "lb": [2, 0], "ub": [1, 1]}', BoundsError, ["variable 0"]),
])
def test_json_bad_input(tmp_path, text, exc, words):
    p = _write(tmp_path, text)
    _assert_load_fails(p, exc, words)


def test_json_malformed_reports_line_and_column(tmp_path):
    text = '{\n  "H": [[1, 0],\n         [0, 1]]\n  "f": [1, 2]\n}'
    p = _write(tmp_path, text)
    err = json.JSONDecodeError  # the position json itself reports for the missing comma
    try:
        json.loads(text)
    except err as e:
        where = f"{e.lineno}:{e.colno}"
    with pytest.raises(ProblemFileError) as ei:
        load_problem(p)
    assert f"{p}:{where}: malformed JSON" in str(ei.value) and where.startswith("4:")


def test_json_binary_file(tmp_path):
    p = tmp_path / "bin.json"
    p.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(ProblemFileError, match="UTF-8"):
        load_problem(p)


# ---------------------------------------------------------------------------------------------------- QPS
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.filter_too_much])
@given(qp=qps())
def test_qps_round_trip_hypothesis(tmp_path, qp):
    write_qps(qp, tmp_path / "p.qps")
    back = load_problem(tmp_path / "p.qps")
    assert_same_qp(back, qp)
    assert back.name == "hyp"


def test_qps_round_trip_seeded(tmp_path):
    rng = np.random.default_rng(7)
    for k in range(5):
        qp = random_qp(rng, 40, 25, 8, density=0.1, name=f"seeded {k}")
        write_qps(qp, tmp_path / f"r{k}.qps")
        back = load_problem(tmp_path / f"r{k}.qps")
        assert_same_qp(back, qp)
        assert back.name == f"seeded_{k}"


def test_write_qps_rejects_huge_finite(tmp_path):
    qp = QP(H=[[1.0]], lb=[-1e25])
    with pytest.raises(ProblemFileError, match=r"lb\[0\]"):
        write_qps(qp, tmp_path / "huge.qps")
    assert not os.listdir(tmp_path)


TINY = """\
* tiny hand-written QP: every row type, ranges, bound types, QUADOBJ, objective constant
NAME          TINY
ROWS
 N  COST
 L  LIM1
 G  LIM2
 E  MYEQN
 E  RNGE
 L  RNGL
 N  FREEROW
COLUMNS
    X1        COST         1.5   LIM1         1.0
    X1        LIM2         2.0   FREEROW      9.0
    X2        COST        -4.0   LIM1         1.0
    X2        MYEQN       -1.0   RNGE         3.0
    X3        COST         9.0   LIM2         1.0
    X3        MYEQN        1.0   RNGL        -2.5
    X4        RNGE         1.0
RHS
    RHS1      COST        -7.25  LIM1         5.0
    RHS1      LIM2        10.0   MYEQN        7.0
    RHS1      RNGE         2.0   RNGL         4.0
    RHS2      LIM1       100.0
RANGES
    RNG       RNGE        -3.0   RNGL         1.5
    RNG       LIM2         6.0
BOUNDS
 UP BND       X1           4.0
 LO BND       X2          -1.0
 UP BND       X2           1.0
 UP BND       X3          -2.0
 FR BND       X4
QUADOBJ
    X1        X1           2.0
    X2        X1          -0.5
    X3        X3           3.0
    X4        X2           0.25
    X4        X4           1.0
ENDATA
"""

# The values below are read off TINY by hand (rows: LIM1 <= 5; 10 <= LIM2 <= 16 (G, range 6);
# -1 <= RNGE <= 2 (E, range -3); 2.5 <= RNGL <= 4 (L, range 1.5); MYEQN = 7).
TINY_H = [[2.0, -0.5, 0, 0], [-0.5, 0, 0, 0.25], [0, 0, 3.0, 0], [0, 0.25, 0, 1.0]]
TINY_F = [1.5, -4.0, 9.0, 0.0]
TINY_A_INEQ = [[1, 1, 0, 0], [2, 0, 1, 0], [-2, 0, -1, 0], [0, 3, 0, 1], [0, -3, 0, -1], [0, 0, -2.5, 0],
               [0, 0, 2.5, 0]]
TINY_B_INEQ = [5.0, 16.0, -10.0, 2.0, 1.0, 4.0, -2.5]
TINY_A_EQ = [[0, -1, 1, 0]]
TINY_B_EQ = [7.0]
TINY_LB = [0.0, -1.0, -np.inf, -np.inf]
TINY_UB = [4.0, 1.0, -2.0, np.inf]


def check_tiny(qp):
    np.testing.assert_array_equal(qp.H.toarray(), TINY_H)
    np.testing.assert_array_equal(qp.f, TINY_F)
    np.testing.assert_array_equal(qp.A_ineq.toarray(), TINY_A_INEQ)
    np.testing.assert_array_equal(qp.b_ineq, TINY_B_INEQ)
    np.testing.assert_array_equal(qp.A_eq.toarray(), TINY_A_EQ)
    np.testing.assert_array_equal(qp.b_eq, TINY_B_EQ)
    np.testing.assert_array_equal(qp.lb, TINY_LB)
    np.testing.assert_array_equal(qp.ub, TINY_UB)
    assert qp.c0 == 7.25


def test_qps_tiny_hand_written(tmp_path):
    p = _write(tmp_path, TINY, "tiny.qps")
    qp = load_problem(p)
    check_tiny(qp)
    assert qp.name == "TINY"
    assert qp.meta["columns"] == ["X1", "X2", "X3", "X4"]
    assert qp.meta["eq_rows"] == ["MYEQN"]
    assert qp.meta["ineq_rows"][:3] == [("LIM1", 1), ("LIM2", 1), ("LIM2", -1)]
    w = " ".join(qp.meta["warnings"])
    assert "RHS2" in w and "'X3'" in w and "-inf" in w
    # the objective at a point equals the formula in the text
    x = np.array([0.5, -0.25, -3.0, 2.0])
    expect = (0.5 * (2 * 0.5 ** 2 + 2 * -0.5 * 0.5 * -0.25 + 3 * 9 + 2 * 0.25 * -0.25 * 2 + 1 * 4)
              + 1.5 * 0.5 - 4 * -0.25 + 9 * -3 + 7.25)
    assert qp.objective(x) == pytest.approx(expect, rel=1e-15)


def test_qps_qmatrix_and_qsection_equal_quadobj(tmp_path):
    full = TINY.replace("QUADOBJ", "QMATRIX").replace("    X4        X2           0.25",
                                                      "    X4        X2           0.25\n    X2 X4 0.25").replace(
        "    X2        X1          -0.5", "    X2        X1          -0.5\n    X1 X2 -0.5")
    check_tiny(load_problem(_write(tmp_path, full, "full.qps")))
    check_tiny(load_problem(_write(tmp_path, TINY.replace("QUADOBJ", "QSECTION COST"), "qs.qps")))


def test_qps_qmatrix_missing_mirror(tmp_path):
    text = TINY.replace("QUADOBJ", "QMATRIX")
    p = _write(tmp_path, text, "half.qps")
    line = text.splitlines().index("    X2        X1          -0.5") + 1
    with pytest.raises(ProblemFileError, match=rf"{p}:{line}: QMATRIX: entry \(X2, X1\).*missing"):
        load_problem(p)


def _fixed(*fields):
    """One fixed-format MPS line: fields start at columns 2, 5, 15, 25, 40, 50."""
    cols = (1, 4, 14, 24, 39, 49)
    s = ""
    for c, f in zip(cols, fields):
        s = s.ljust(c) + f
    return s


def test_qps_fixed_format_names_with_spaces(tmp_path):
    lines = ["NAME          FIXED ONE", "ROWS", _fixed("N", "OBJ ROW"), _fixed("L", "ROW A"), _fixed("G", "ROW B"),
             "COLUMNS",
             _fixed("", "X ONE", "OBJ ROW", "1.5", "ROW A", "2.0"),
             _fixed("", "X TWO", "ROW A", "-1.0", "ROW B", "4.0"),
             "RHS", _fixed("", "", "ROW A", "3.0", "ROW B", "-1.0"),
             "BOUNDS", _fixed("UP", "BND", "X ONE", "8.0"), _fixed("MI", "", "X TWO"),
             "QUADOBJ", _fixed("", "X ONE", "X ONE", "2.0"), _fixed("", "X TWO", "X ONE", "0.5"), "ENDATA"]
    p = _write(tmp_path, "\n".join(lines) + "\n", "fixed.mps")
    qp = load_problem(p, fmt="fixed")
    assert qp.name == "FIXED ONE" and qp.meta["columns"] == ["X ONE", "X TWO"]
    np.testing.assert_array_equal(qp.H.toarray(), [[2.0, 0.5], [0.5, 0.0]])
    np.testing.assert_array_equal(qp.f, [1.5, 0.0])
    np.testing.assert_array_equal(qp.A_ineq.toarray(), [[2.0, -1.0], [0.0, -4.0]])
    np.testing.assert_array_equal(qp.b_ineq, [3.0, 1.0])
    np.testing.assert_array_equal(qp.lb, [0.0, -np.inf])
    np.testing.assert_array_equal(qp.ub, [8.0, np.inf])
    # the free reader splits "X ONE" into two tokens and fails, naming the line
    with pytest.raises(ProblemFileError, match=rf"{p}:3: ROWS"):
        load_problem(p, fmt="free")
    # the default (auto) falls back to the fixed columns and reads the same problem
    auto = load_problem(p)
    assert auto.meta["mps_format"] == "fixed" and qp.meta["mps_format"] == "fixed"
    for key in ("H", "A_ineq"):
        np.testing.assert_array_equal(getattr(auto, key).toarray(), getattr(qp, key).toarray())
    for key in ("f", "b_ineq", "lb", "ub"):
        np.testing.assert_array_equal(getattr(auto, key), getattr(qp, key))


def _as_fixed(text):
    """Re-lay a whitespace-separated MPS text in fixed columns (names hold no spaces)."""
    out, section = [], None
    for ln in text.splitlines():
        if not ln.strip() or ln.startswith("*") or not ln[0].isspace():
            section = ln.split()[0] if ln.strip() and not ln.startswith("*") else section
            out.append(ln)
            continue
        t = ln.split()
        out.append(_fixed(*t) if section in ("ROWS", "BOUNDS") else _fixed("", *t))
    return "\n".join(out) + "\n"


def test_qps_fixed_layout_reads_the_same_both_ways(tmp_path):
    p = _write(tmp_path, _as_fixed(TINY), "tiny.mps")
    assert p.read_text() != TINY
    check_tiny(load_problem(p, fmt="fixed"))
    check_tiny(load_problem(p))  # the free reader handles the fixed layout when names have no spaces


def test_qps_objsense_max(tmp_path):
    text = TINY.replace("ROWS\n", "OBJSENSE\n    MAX\nROWS\n", 1)
    qp = load_problem(_write(tmp_path, text, "max.qps"))
    np.testing.assert_array_equal(qp.H.toarray(), -np.array(TINY_H))
    np.testing.assert_array_equal(qp.f, -np.array(TINY_F))
    assert qp.c0 == -7.25 and qp.meta["objsense"] == "max"


def test_qps_up_negative_after_lo_keeps_lb(tmp_path):
    text = TINY.replace(" UP BND       X3          -2.0", " LO BND X3 -5.0\n UP BND X3 -2.0")
    qp = load_problem(_write(tmp_path, text, "lo.qps"))
    assert qp.lb[2] == -5.0 and qp.ub[2] == -2.0
    assert not any("'X3'" in w for w in qp.meta["warnings"])


def _replace_line(text, old, new):
    lines = text.splitlines()
    k = lines.index(old)
    lines[k:k + 1] = new.split("\n") if new is not None else []
    return "\n".join(lines) + "\n"


BAD_QPS = [
    # (old line, new line(s), marker line that the error must name, exception, words in the message)
    ("RANGES", "RANGEZ", "RANGEZ", ProblemFileError, ["unknown section 'RANGEZ'"]),
    (" UP BND       X1           4.0", " XX BND       X1           4.0", " XX BND       X1           4.0",
     ProblemFileError, ["unknown bound type 'XX'"]),
    (" FR BND       X4", " BV BND       X4", " BV BND       X4", ProblemFileError, ["BV", "binary"]),
    (" UP BND       X1           4.0", " UI BND X1 4", " UI BND X1 4", ProblemFileError, ["UI", "integer"]),
    (" LO BND       X2          -1.0", " LI BND X2 -1", " LI BND X2 -1", ProblemFileError, ["LI", "integer"]),
    ("COLUMNS", "COLUMNS\n    MARKER                 'MARKER'                 'INTORG'", "    MARKER"
     "                 'MARKER'                 'INTORG'", ProblemFileError, ["integer", "MARKER"]),
    ("    X4        RNGE         1.0", "    X4        NOPE         1.0", "    X4        NOPE         1.0",
     ProblemFileError, ["unknown row 'NOPE'"]),
    (" UP BND       X1           4.0", " UP BND       X9           4.0", " UP BND       X9           4.0",
     ProblemFileError, ["unknown column 'X9'"]),
    (" FR BND       X4", " FR BND       X9", " FR BND       X9", ProblemFileError, ["unknown column 'X9'"]),
    ("    X4        RNGE         1.0", "    X4        RNGE         1.0x", "    X4        RNGE         1.0x",
     ProblemFileError, ["expected a number", "'1.0x'"]),
    ("    X4        RNGE         1.0", "    X4        RNGE         NaN", "    X4        RNGE         NaN",
     NonFiniteError, ["NaN"]),
    ("    X4        RNGE         1.0", "    X4        RNGE         inf", "    X4        RNGE         inf",
     NonFiniteError, ["finite"]),
    ("    RHS2      LIM1       100.0", "    RHS1      LIM1       nan", "    RHS1      LIM1       nan",
     NonFiniteError, ["NaN"]),
    (" L  RNGL", " Q  RNGL", " Q  RNGL", ProblemFileError, ["unknown row type 'Q'"]),
    (" L  RNGL", " L  LIM1", " L  LIM1", ProblemFileError, ["duplicate row name 'LIM1'"]),
    ("    X4        RNGE         1.0", "    X4        RNGE         1.0\n    X4 RNGE 2.0", "    X4 RNGE 2.0",
     ProblemFileError, ["duplicate entry", "'X4'", "'RNGE'"]),
    ("NAME          TINY", "    junk line\nNAME          TINY", "    junk line", ProblemFileError,
     ["outside any section"]),
    ("COLUMNS", "ROWS\nCOLUMNS", "ROWS", ProblemFileError, ["ROWS appears twice"]),
    ("ROWS", "QMATRIX\nROWS", "QMATRIX", ProblemFileError, ["QMATRIX before ROWS"]),
    ("QUADOBJ", "ROWS", "ROWS", ProblemFileError, ["ROWS appears twice"]),
    ("    X2        X1          -0.5", "    X2        X1          -0.5\n    X1 X2 -0.5", "    X1 X2 -0.5",
     ProblemFileError, ["duplicate entry", "one triangle"]),
    ("    RNG       LIM2         6.0", "    RNG       COST         6.0", "    RNG       COST         6.0",
     ProblemFileError, ["objective row 'COST' cannot have a range"]),
    ("ENDATA", "QCMATRIX   LIM1\nENDATA", "QCMATRIX   LIM1", ProblemFileError, ["quadratic constraints"]),
    ("QUADOBJ", "QSECTION LIM1", "QSECTION LIM1", ProblemFileError, ["quadratic constraints"]),
    ("NAME          TINY", "NAME          TINY\nOBJSENSE\n    SIDEWAYS", "    SIDEWAYS", ProblemFileError,
     ["expected MIN or MAX"]),
    ("    RHS1      RNGE         2.0   RNGL         4.0", "    RHS1      RNGE         2.0   RNGL         1e30",
     "    RHS1      RNGE         2.0   RNGL         1e30", BoundsError, ["'RNGL'", "never hold"]),
    (" FR BND       X4", " FX BND       X4           1e30", " FX BND       X4           1e30", BoundsError,
     ["FX", "finite"]),
    ("ENDATA", None, "    X4        X4           1.0", ProblemFileError, ["missing ENDATA"]),
]


@pytest.mark.parametrize("old, new, marker, exc, words", BAD_QPS, ids=[w[0] for *_, w in BAD_QPS])
def test_qps_bad_input_names_the_line(tmp_path, old, new, marker, exc, words):
    text = _replace_line(TINY, old, new)
    lines = text.splitlines()
    line = len(lines) - lines[::-1].index(marker)  # last occurrence, 1-based
    p = _write(tmp_path, text, "bad.qps")
    with pytest.raises(exc) as ei:
        load_problem(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}:{line}: "), msg
    for w in words:
        assert w in msg, (w, msg)


def test_qps_qp_errors_name_the_file(tmp_path):
    text = TINY.replace(" UP BND       X1           4.0", " LO BND X1 5.0\n UP BND X1 4.0")
    p = _write(tmp_path, text, "lbub.qps")
    with pytest.raises(BoundsError, match=rf"^{p}: variable 0: lb = 5 > ub = 4"):
        load_problem(p)


def test_qps_bad_fmt(tmp_path):
    with pytest.raises(ProblemFileError, match="fmt"):
        load_problem(_write(tmp_path, TINY, "t.qps"), fmt="columns")


# ---------------------------------------------------------------------------------------------------- MAT
def _mm_inf(v):
    v = np.asarray(v, float).ravel()
    return np.where(np.abs(v) >= 1e20 * (1 - 1e-9), np.copysign(np.inf, v), v)


@pytest.mark.parametrize("path", MM_FILES, ids=[os.path.basename(f) for f in MM_FILES])
def test_mm_file_loads_and_is_equivalent(path):
    raw = sio.loadmat(path)
    n, m = int(raw["n"].item()), int(raw["m"].item())
    P, A = sp.csr_matrix(raw["P"], dtype=float), sp.csr_matrix(raw["A"], dtype=float)
    q, r = raw["q"].astype(float).ravel(), float(raw["r"].item())
    l, u = _mm_inf(raw["l"]), _mm_inf(raw["u"])
    qp = load_problem(path)
    assert qp.name == os.path.splitext(os.path.basename(path))[0]
    assert qp.n == n and qp.H.shape == (n, n) and qp.A_ineq.shape == (qp.p, n) and qp.A_eq.shape == (qp.q, n)
    for M in (qp.H, qp.A_ineq, qp.A_eq):
        assert sp.isspmatrix_csr(M) and M.has_sorted_indices
    # every source row is accounted for exactly once (inequality rows may use a row twice, +/-)
    meta = qp.meta
    used = np.concatenate([meta["ineq_rows"], meta["eq_rows"], meta["bound_rows"], meta["dropped_rows"]])
    assert set(used.tolist()) == set(range(m))
    assert qp.p <= 2 * (m - len(meta["bound_rows"]))
    # no near-1e20 sentinel survives as a finite number
    for v in (qp.lb, qp.ub, qp.b_ineq, qp.b_eq):
        assert np.all(~np.isfinite(v) | (np.abs(v) < 1e19))
    # same objective and same constraint violation as the file's own l <= A x <= u, at random points
    rng = np.random.default_rng(0)
    for _ in range(4):
        x = rng.standard_normal(n) * 3
        assert qp.objective(x) == pytest.approx(0.5 * x @ (P @ x) + q @ x + r, rel=1e-12, abs=1e-12)
        Ax = A @ x
        viol = max(float(np.max(l - Ax, initial=0.0)), float(np.max(Ax - u, initial=0.0)))
        assert qp.max_violation(x) == pytest.approx(viol, rel=1e-12, abs=1e-12)


# Optimal objective values published with the Maros–Meszaros set (Maros & Meszaros 1999, "A repository of convex
# quadratic programming problems"), an oracle independent of this code.
MM_OPT_DAQP = {"HS268": 5.73107049e-07, "S268": 5.73107049e-07, "QPTEST": 4.37187500, "TAME": 0.0,
               "DUALC1": 6.15525083e+03, "DUALC5": 4.27232327e+02, "DUAL1": 3.50129662e-02, "DUAL4": 7.46090842e-01}
# singular P: daqp (no proximal term) fails on these, so qpOASES is the reference here
MM_OPT_QPOASES = {"HS51": 0.0, "HS52": 5.32664756, "HS53": 4.09302326, "GENHS28": 9.27173692e-01,
                  "LOTSCHD": 2.39841589e+03, "QAFIRO": -1.59078179}


@pytest.mark.parametrize("name, solver", [(k, "daqp") for k in MM_OPT_DAQP] + [(k, "qpoases") for k in MM_OPT_QPOASES])
def test_mm_reference_solution_matches_published_optimum(name, solver):
    qp = load_problem(os.path.join(MM_DIR, f"{name}.mat"))
    sol = solve_reference(qp, solver=solver)
    published = {**MM_OPT_DAQP, **MM_OPT_QPOASES}[name]
    assert np.isfinite(sol.objective)
    assert qp.max_violation(sol.x) <= 1e-8 * max(1.0, float(np.abs(sol.x).max()))
    assert sol.objective == pytest.approx(published, rel=1e-7, abs=1e-6)


def _savemat(tmp_path, name="syn.mat", **fields):
    base = dict(P=sp.csc_matrix(np.diag([2.0, 1.0])), q=np.array([[1.0], [-1.0]]), r=np.array([[0.5]]),
                A=sp.csc_matrix(np.array([[1.0, 1.0], [0.0, 2.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])),
                l=np.array([[-1e20], [-3.0], [-9.999999999999998e19], [1.0], [-1.0]]),
                u=np.array([[4.0], [-3.0], [2.0], [1e20], [0.0]]), n=np.array([[2]]), m=np.array([[5]]))
    base.update(fields)
    base = {k: v for k, v in base.items() if v is not None}
    p = tmp_path / name
    sio.savemat(p, base)
    return p


def test_mat_synthetic_conversion(tmp_path):
    qp = load_problem(_savemat(tmp_path))
    # row 0: x0 + x1 <= 4 (upper only); row 1: 2 x1 = -3 (single entry 2.0 is a row, not a bound);
    # rows 2, 3: single 1.0 -> bounds; row 4: empty with -1 <= 0 <= 0 -> dropped
    np.testing.assert_array_equal(qp.A_ineq.toarray(), [[1.0, 1.0]])
    np.testing.assert_array_equal(qp.b_ineq, [4.0])
    np.testing.assert_array_equal(qp.A_eq.toarray(), [[0.0, 2.0]])
    np.testing.assert_array_equal(qp.b_eq, [-3.0])
    np.testing.assert_array_equal(qp.lb, [-np.inf, 1.0])
    np.testing.assert_array_equal(qp.ub, [2.0, np.inf])
    assert qp.c0 == 0.5 and qp.meta["dropped_rows"].tolist() == [4]


def test_mat_two_sided_row_gives_two_rows(tmp_path):
    qp = load_problem(_savemat(tmp_path, l=np.array([[-2.0], [-3.0], [-1e20], [1.0], [-1.0]])))
    np.testing.assert_array_equal(qp.A_ineq.toarray(), [[1.0, 1.0], [-1.0, -1.0]])
    np.testing.assert_array_equal(qp.b_ineq, [4.0, 2.0])
    assert qp.meta["ineq_rows"].tolist() == [0, 0] and qp.meta["ineq_sign"].tolist() == [1, -1]


@pytest.mark.parametrize("fields, exc, words", [
    (dict(P=None), ProblemFileError, ["missing field", "P"]),
    (dict(q=np.array([[1.0], [np.nan]])), NonFiniteError, ["q[1]", "NaN"]),
    (dict(q=np.array([[1.0], [2.0], [3.0]])), ShapeError, ["q has 3", "expected 2"]),
    (dict(A=sp.csc_matrix(np.ones((5, 3)))), ShapeError, ["A has 3 columns"]),
    (dict(m=np.array([[6]])), ShapeError, ["field m"]),
    (dict(u=np.array([[4.0], [-3.0], [2.0], [1e20], [-0.5]])), BoundsError, ["row 4", "empty"]),
    (dict(l=np.array([[5.0], [-3.0], [-1e20], [1.0], [-1.0]])), BoundsError, ["row 0"]),
    (dict(P=sp.csc_matrix(np.array([[2.0, 1.0], [0.0, 1.0]]))), NotSymmetricError, ["symmetric"]),
])
def test_mat_bad_input(tmp_path, fields, exc, words):
    p = _savemat(tmp_path, **fields)
    _assert_load_fails(p, exc, words)


def test_mat_not_a_mat_file(tmp_path):
    p = _write(tmp_path, "this is not a MAT file at all, just some text to fill the header\n" * 3, "junk.mat")
    with pytest.raises(ProblemFileError, match="not a readable MAT file"):
        load_problem(p)


def test_mm_qps_round_trip(tmp_path):
    """MM problems written as QPS read back exactly (real sparsity, c0, fixed and infinite bounds)."""
    for name in ("QAFIRO", "QSC205", "HS268", "QPCBOEI2"):
        qp = load_problem(os.path.join(MM_DIR, f"{name}.mat"))
        write_qps(qp, tmp_path / f"{name}.qps")
        assert_same_qp(load_problem(tmp_path / f"{name}.qps"), qp)
