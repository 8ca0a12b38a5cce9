"""Hypothesis strategies for adversarial problem files (JSON, QPS/MPS, MAT), shared by tests/io/test_fuzz.py and
tools/fuzz.py. Each strategy draws ``(suffix, bytes)``: the file content to write under a name with that suffix.

The generators mix three kinds of input: well-formed problems with hostile values (NaN, 1e400, huge ints, ragged
rows, wrong shapes, strings, nesting), grammar-level garbage (random sections, tokens, indentation), and byte-level
mutations of valid files (deleted, duplicated, swapped lines; flipped bytes; truncation)."""
from __future__ import annotations

import io
import json
import re

import numpy as np
from hypothesis import strategies as st

KEYS = ["H", "f", "A_ineq", "b_ineq", "A_eq", "b_eq", "lb", "ub"]

# ------------------------------------------------------------------------------------------------ scalars
_weird_numbers = st.sampled_from([0, 1, -1, 2, 0.5, 1e-300, -1e-300, 1e300, -1e300, 1e308, 10 ** 400, -(10 ** 400),
                                  "inf", "-inf", "nan", "Infinity", "-Infinity", "NaN", "+inf", "1e5", "",
                                  True, False, None, 2 ** 63, -(2 ** 63) - 1])
_scalar = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.integers(min_value=-(10 ** 30), max_value=10 ** 30), _weird_numbers,
                    st.text(max_size=6), st.floats(-10, 10))


def _nested(depth=3):
    return st.recursive(_scalar, lambda children: st.one_of(st.lists(children, max_size=4),
                                                            st.dictionaries(st.text(max_size=3), children, max_size=2)),
                        max_leaves=12)


@st.composite
def _matrix(draw, n):
    rows = draw(st.integers(0, 4))
    ragged = draw(st.booleans()) and draw(st.booleans())
    out = []
    for _ in range(rows):
        cols = draw(st.integers(0, n + 1)) if ragged else n
        out.append([draw(st.one_of(st.floats(-5, 5), _scalar)) if draw(st.integers(0, 9)) == 0 else
                    draw(st.floats(-5, 5)) for _ in range(cols)])
    return out


@st.composite
def json_problem(draw):
    """A JSON problem file: mostly well-formed objects with hostile values, sometimes raw garbage."""
    kind = draw(st.integers(0, 9))
    if kind == 0:
        return ".json", draw(st.binary(max_size=200))
    if kind == 1:
        return ".json", json.dumps(draw(_nested())).encode()
    if kind == 2:      # deep nesting
        d = draw(st.integers(1, 5000))
        return ".json", ("[" * d + "1" + "]" * d).encode() if draw(st.booleans()) else \
            ('{"H": ' + "[" * d + "1" + "]" * d + "}").encode()
    n = draw(st.integers(1, 4))
    hostile = draw(st.integers(0, 2)) == 0      # one example in three carries hostile values and shapes
    H = np.eye(n) * draw(st.floats(0.1, 10))
    if draw(st.booleans()):
        M = np.asarray(draw(st.lists(st.floats(-3, 3), min_size=n * n, max_size=n * n))).reshape(n, n)
        H = H + M @ M.T
    obj = {"H": H.tolist()}
    rows = {"A_ineq": draw(st.integers(0, 3)), "A_eq": draw(st.integers(0, min(n - 1, 2)))}
    for k in KEYS[1:]:
        if k in ("A_ineq", "A_eq"):
            if hostile and draw(st.booleans()):
                obj[k] = draw(_matrix(n))
            elif rows[k]:
                obj[k] = [[draw(st.floats(-3, 3)) for _ in range(n)] for _ in range(rows[k])]
            continue
        if k in ("b_ineq", "b_eq"):
            size = rows["A_" + k[2:]] if not hostile else draw(st.sampled_from([n, 0, 1, n + 1, 2]))
            if not size and not hostile:
                continue
            lo, hi = (0.5, 5) if k == "b_ineq" else (0, 0)     # b_ineq >= 0: x = 0 is feasible
            obj[k] = [draw(st.floats(lo, hi)) for _ in range(size)]
        elif draw(st.integers(0, 2)) == 0:
            continue
        else:
            size = n if not hostile else draw(st.sampled_from([n, n, 0, 1, n + 1, 2]))
            lo, hi = (-5, -0.5) if k == "lb" else (0.5, 5) if k == "ub" else (-5, 5)
            obj[k] = [draw(st.floats(lo, hi)) for _ in range(size)]
        if hostile and obj.get(k) and draw(st.booleans()):
            obj[k][draw(st.integers(0, len(obj[k]) - 1))] = draw(_scalar)
    if hostile and draw(st.integers(0, 3)) == 0:
        obj[draw(st.sampled_from(["h", "name", "c0", "", "H "]))] = draw(_scalar)
    if hostile and draw(st.integers(0, 3)) == 0:
        obj[draw(st.sampled_from(KEYS))] = draw(_nested())
    if hostile and draw(st.integers(0, 4)) == 0:
        obj.pop("H", None)
    text = json.dumps(obj, allow_nan=True)
    if hostile and draw(st.integers(0, 2)) == 0:
        text = _mutate_text(draw, text)
    return ".json", text.encode("utf-8", errors="surrogatepass")


# ------------------------------------------------------------------------------------------------ QPS / MPS
VALID_QPS = """NAME TESTQP
ROWS
 N OBJ
 L R1
 G R2
 E R3
COLUMNS
    X1 OBJ 1.0 R1 1.0
    X1 R2 1.0 R3 1.0
    X2 OBJ -2.0 R1 1.0
    X2 R3 -1.0
RHS
    RHS R1 4.0 R2 -1.0
    RHS R3 0.5
RANGES
    RNG R1 2.0
BOUNDS
 UP BND X1 4.0
 LO BND X2 -1.0
 FR BND X2
QUADOBJ
    X1 X1 2.0
    X1 X2 0.5
    X2 X2 3.0
ENDATA
"""
_SECTIONS = ["NAME", "OBJSENSE", "OBJSENS", "ROWS", "COLUMNS", "RHS", "RANGES", "BOUNDS", "QUADOBJ", "QSECTION",
             "QMATRIX", "ENDATA", "MARKER", "SOS", "QCMATRIX", "FOO"]
_QPS_TOKENS = ["N", "L", "G", "E", "UP", "LO", "FX", "FR", "MI", "PL", "BV", "UI", "SC", "OBJ", "R1", "R2", "R3",
               "X1", "X2", "X3", "RHS", "RNG", "BND", "MAX", "MIN", "'MARKER'", "'INTORG'", "'INTEND'", "1.0",
               "-1", "0", "1e20", "-1e20", "1e400", "nan", "NaN", "inf", "-Infinity", "1D3", "1.5d-2", "x",
               "1e-320", "+5", "", "\t", "\x00", "é"]


@st.composite
def _qps_line(draw):
    if draw(st.integers(0, 3)) == 0:
        return draw(st.sampled_from(_SECTIONS)) + ("" if draw(st.booleans()) else " " + draw(
            st.sampled_from(_QPS_TOKENS)))
    toks = draw(st.lists(st.sampled_from(_QPS_TOKENS), min_size=1, max_size=6))
    return draw(st.sampled_from([" ", "    ", "\t", ""])) + " ".join(toks)


@st.composite
def qps_problem(draw):
    """A QPS/MPS file: grammar-level garbage or a mutated valid file; free or fixed suffix."""
    suffix = draw(st.sampled_from([".qps", ".mps", ".QPS"]))
    kind = draw(st.integers(0, 5))
    if kind == 0:
        return suffix, draw(st.binary(max_size=300))
    if kind == 1:
        lines = draw(st.lists(_qps_line(), max_size=25))
        return suffix, ("\n".join(lines) + "\n").encode("utf-8", errors="surrogatepass")
    if kind in (2, 3):      # the valid structure with new numbers (mostly ordinary, sometimes hostile)
        num = st.one_of(st.floats(-10, 10).map(repr), st.sampled_from(["0", "1e20", "-1e20", "1e30", "1e-300",
                                                                         "3D2", "nan", "1e400", "-0.0"]))
        text = re.sub(r"-?\d+\.\d+", lambda m: draw(num) if draw(st.integers(0, 2)) == 0 else m.group(), VALID_QPS)
        if draw(st.booleans()):
            text = text.replace("NAME TESTQP", "NAME " + draw(st.text(max_size=20)).replace("\n", " "))
        if draw(st.integers(0, 3)) == 0:
            text = text.replace("ROWS", "OBJSENSE\n    MAX\nROWS")
        return suffix, text.encode("utf-8", errors="surrogatepass")
    text = _mutate_text(draw, VALID_QPS, rounds=draw(st.integers(0 if kind == 2 else 1, 4)))
    return suffix, text.encode("utf-8", errors="surrogatepass")


# ------------------------------------------------------------------------------------------------ MAT
@st.composite
def mat_problem(draw):
    """A Maros–Meszaros style .mat file with hostile fields, or garbage bytes."""
    import scipy.io as sio
    import scipy.sparse as sp
    kind = draw(st.integers(0, 6))
    if kind == 0:
        return ".mat", draw(st.binary(max_size=300))
    n = draw(st.integers(1, 4))
    m = draw(st.integers(0, 4))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    P = rng.normal(size=(n, n))
    P = P @ P.T + np.eye(n)
    A = rng.normal(size=(m, n)) * (rng.random((m, n)) < 0.6)
    d = {"P": sp.csc_matrix(P), "q": rng.normal(size=n), "A": sp.csc_matrix(A), "l": -rng.random(m) - 0.1,
         "u": rng.random(m) + 0.1, "r": 0.0, "n": float(n), "m": float(m)}
    hostile = [
        lambda: {"l": np.full(m, 1e20), "u": np.full(m, -1e20)},
        lambda: {"q": np.full(n, np.nan)}, lambda: {"q": np.ones(n + 1)}, lambda: {"P": np.ones((n, n + 1))},
        lambda: {"A": np.ones((m, n + 2))}, lambda: {"P": "text"}, lambda: {"q": np.array(["a"] * n)},
        lambda: {"n": float(n + 3)}, lambda: {"r": np.array([1.0, 2.0])}, lambda: {"P": np.full((n, n), np.inf)},
        lambda: {"q": np.ones(n) * 1j}, lambda: {"P": np.zeros((n, n, 2))}, lambda: {"l": np.ones(m) * 5.0},
        lambda: {"m": np.array([])}, lambda: {"u": np.array([[1.0, 2.0], [3.0, 4.0]])},
        lambda: {"A": sp.csc_matrix((0, n))}, lambda: {"P": np.array([[1.0, 2.0], [0.0, 1.0]])},
    ]
    for k in draw(st.lists(st.integers(0, len(hostile) - 1), max_size=3)) if kind > 1 else []:
        d.update(hostile[k]())
    for k in draw(st.lists(st.sampled_from(["P", "q", "A", "l", "u"]), max_size=1)) if kind == 6 else []:
        d.pop(k, None)
    buf = io.BytesIO()
    try:
        sio.savemat(buf, d)
    except Exception:            # noqa: BLE001 - scipy cannot store this mix: write garbage instead
        return ".mat", b"MATLAB 5.0 MAT-file" + draw(st.binary(max_size=100))
    data = buf.getvalue()
    if kind == 1 and data:      # flip or cut bytes
        cut = draw(st.integers(0, len(data)))
        data = data[:cut] + bytes(b ^ 0xFF for b in data[cut:cut + draw(st.integers(0, 8))]) + data[cut + 8:]
    return ".mat", data


def any_problem():
    """One of the three file kinds."""
    return st.one_of(json_problem(), qps_problem(), mat_problem())


# ------------------------------------------------------------------------------------------------ mutation
def _mutate_text(draw, text: str, rounds: int = 1) -> str:
    lines = text.splitlines()
    for _ in range(rounds):
        op = draw(st.integers(0, 7))
        if not lines:
            lines = [draw(st.text(max_size=10))]
        i = draw(st.integers(0, len(lines) - 1))
        if op == 0:
            del lines[i]
        elif op == 1:
            lines.insert(i, lines[i])
        elif op == 2:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == 3:
            toks = lines[i].split(" ")
            k = draw(st.integers(0, len(toks) - 1))
            toks[k] = draw(st.sampled_from(_QPS_TOKENS + ["1e400", "nan", "-0", "\u2028", "{", "}"]))
            lines[i] = " ".join(toks)
        elif op == 4:
            lines[i] = lines[i].strip()
        elif op == 5:
            lines = lines[:i]
        elif op == 6:
            lines.insert(i, draw(st.text(max_size=20)))
        else:
            pos = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:pos] + draw(st.text(max_size=3)) + lines[i][pos:]
    return "\n".join(lines) + ("\n" if draw(st.booleans()) else "")


# ------------------------------------------------------------------------------------------------ outcome
class InputTimeout(BaseException):
    """One input ran past its time limit (raised from SIGALRM)."""


def _alarm(signum, frame):
    raise InputTimeout()


def classify(fn, time_limit: float | None = None) -> tuple:
    """Run ``fn()``; ("ok", "") on success, ("input_error", ClassName) for a named InputError, ("hang", "") past
    ``time_limit`` seconds (SIGALRM, main thread only), ("crash", "Class: message") for anything else."""
    import signal

    from circuitqp.errors import InputError
    old = None
    if time_limit:
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, time_limit)
    try:
        fn()
        return "ok", ""
    except InputTimeout:
        return "hang", ""
    except InputError as exc:
        return "input_error", type(exc).__name__
    except Exception as exc:      # noqa: BLE001 - that is what we are looking for
        return "crash", f"{type(exc).__name__}: {str(exc)[:200]}"
    finally:
        if time_limit:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)


def load_and_use(path: str) -> None:
    """What a user does with a problem file: load it, check convexity, write it back and reload it."""
    import os

    from circuitqp.io import load_problem, load_qps, write_qps
    qp = load_problem(path)
    qp.check_convex()
    back = os.path.join(os.path.dirname(path), "roundtrip.qps")
    write_qps(qp, back)
    again = load_qps(back)
    assert again.n == qp.n and again.p <= 2 * qp.p + qp.q and again.q <= qp.q + qp.p, "round trip changed sizes"


def problem_case(folder: str, suffix: str, data: bytes, time_limit: float | None = None) -> tuple:
    """Write ``data`` as ``folder/problem<suffix>`` and classify :func:`load_and_use` on it."""
    import os
    path = os.path.join(folder, "problem" + suffix)
    with open(path, "wb") as fh:
        fh.write(data)
    return classify(lambda: load_and_use(path), time_limit)
