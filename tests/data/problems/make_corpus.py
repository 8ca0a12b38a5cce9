"""Writes the stranger-problem corpus of this folder (run: .venv/bin/python tests/data/problems/make_corpus.py).

Small problems a user brings from other tools, each a file as that tool writes it: circuitqp JSON and the OSQP key
set, QPS/MPS (free and fixed format, every section and bound type, comments, tabs, CRLF, BOM), MAT files with the
field names of quadprog and of Maros–Meszaros / OSQP benchmarks (sparse, dense, in a struct; v7.3 refused).
``MANIFEST.json`` says what the tool must do with each (the specification, not computed figures):
``solve`` / ``rounds``: "ok" (a certified answer that agrees with daqp and qpoases) or the exit code and the
named error class; ``unique``: whether the optimum is unique (else answers are compared by objective);
``same_as``: files that encode the same QP; ``known``: a mode the tool does not yet get right (the tests mark it
as a strict xfail with this reason). Seeded; re-running rewrites the same contents (MAT headers carry a date).
"""
import json
import os

import numpy as np
import scipy.io as sio
import scipy.sparse as sp

HERE = os.path.dirname(os.path.abspath(__file__))
MANIFEST = {}


def put(name, data, solve="ok", rounds="ok", unique=True, same_as=None, binary=False, newline=None, known=None):
    path = os.path.join(HERE, name)
    if binary:
        with open(path, "wb") as fh:
            fh.write(data)
    elif isinstance(data, str):
        with open(path, "w", newline=newline or "\n", encoding="utf-8") as fh:
            fh.write(data)
    else:
        with open(path, "w") as fh:
            json.dump(data, fh, indent=1)
            fh.write("\n")
    MANIFEST[name] = {"solve": solve, "rounds": rounds, "unique": unique, **({"same_as": same_as} if same_as else {}),
                      **({"known": known} if known else {})}


NOTPD = [2, "NotPositiveDefiniteError"]
INFEAS = [2, "InfeasibleError"]
UNBOUNDED = [2, "UnboundedError"]     # an InfeasibleError subclass: the dual is infeasible
BADFILE = [2, "ProblemFileError"]

# ------------------------------------------------------------------------------------------------ JSON
put("lp_unique.json", {"H": [[0, 0], [0, 0]], "f": [-1, -2], "A_ineq": [[1, 1]], "b_ineq": [1], "lb": [0, 0],
                       "ub": [1, 1]}, solve=NOTPD)
put("lp_degenerate.json", {"H": [[0, 0], [0, 0]], "f": [-1, -1], "A_ineq": [[1, 1]], "b_ineq": [1],
                           "lb": [0, 0], "ub": [1, 1]}, solve=NOTPD, unique=False)
put("feasibility_only.json", {"H": [[0, 0], [0, 0]], "A_ineq": [[1, 1]], "b_ineq": [1], "A_eq": [[1, -1]],
                              "b_eq": [0.25], "lb": [-2, -2], "ub": [2, 2]}, solve=NOTPD, unique=False,
    known={"rounds": "refine: f = 0 gives the LP rule rho = 0.01 max|f| / ... = 5e-15; the rounds' multipliers are "
                     "noise: exit 4, stationarity 1 (x itself is feasible, hence optimal)"})
put("free_vars.json", {"H": [[3, 1, 0], [1, 2, 0.5], [0, 0.5, 1]], "f": [1, -2, 0.5]})
put("fixed_vars.json", {"H": [[2, 0, 0], [0, 2, 0], [0, 0, 2]], "f": [-2, 4, 1], "lb": [1, -5, 0.25],
                        "ub": [1, 5, 0.25]})
put("neg_lower.json", {"H": [[2, 0], [0, 2]], "f": [10, 10], "lb": [-3, -2], "ub": [5, 5]})
put("eq_only.json", {"H": [[2, 1], [1, 2]], "f": [1, 1], "A_eq": [[1, 1]], "b_eq": [3]})
put("bound_only.json", {"H": [[1, 0, 0], [0, 4, 0], [0, 0, 9]], "f": [-5, 8, -1],
                        "lb": ["-inf", -1, "-Infinity"], "ub": [2, "inf", 0.05]})
put("single_var.json", {"H": [[4]], "f": [10], "lb": [-1]})
put("infeasible_rows.json", {"H": [[2, 0], [0, 2]], "A_ineq": [[1, 1], [-1, -1]], "b_ineq": [-1, -1]},
    solve=INFEAS, rounds=INFEAS)
put("infeasible_eq_box.json", {"H": [[2, 0], [0, 2]], "A_eq": [[1, 1]], "b_eq": [10], "ub": [1, 1]},
    solve=INFEAS, rounds=INFEAS)
put("unbounded_lp.json", {"H": [[0, 0], [0, 0]], "f": [-1, 0], "A_ineq": [[0, 1]], "b_ineq": [1],
                          "lb": [0, 0]}, solve=NOTPD, rounds=UNBOUNDED)
put("unbounded_psd.json", {"H": [[1, -1], [-1, 1]], "f": [-1, -1]}, solve=NOTPD, rounds=UNBOUNDED)
put("dup_rows.json", {"H": [[2, 0], [0, 2]], "f": [-2, -2], "A_ineq": [[1, 1], [1, 1]], "b_ineq": [1, 1],
                      "A_eq": [[1, -1], [1, -1], [2, -2]], "b_eq": [0, 0, 0]})
put("zero_rows.json", {"H": [[2, 0], [0, 2]], "f": [-2, -2], "A_ineq": [[1, 1], [0, 0]], "b_ineq": [1, 5],
                       "A_eq": [[0, 0], [1, -1]], "b_eq": [0, 0.5]})
put("zero_row_violated.json", {"H": [[2, 0], [0, 2]], "A_ineq": [[0, 0]], "b_ineq": [-1]},
    solve=[2, "BoundsError"], rounds=[2, "BoundsError"])
put("scaled_1e6.json", {"H": [[2e6, 0], [0, 2e6]], "f": [-1e6, -3e6], "A_ineq": [[1e6, 1e6]], "b_ineq": [1e6]})
put("scaled_1e-6.json", {"H": [[2e-6, 0], [0, 4e-6]], "f": [-1e-6, -3e-6], "A_ineq": [[1e-6, 1e-6]],
                         "b_ineq": [1e-6], "lb": [-1e3, -1e3]})
put("huge_tiny.json", {"H": [[2e9, 0], [0, 2e-9]], "f": [-1e9, -1e-9], "A_ineq": [[1e9, 1e-9]], "b_ineq": [1e8]},
    solve=NOTPD, known={"rounds": "refine: exit 4, rel_error 1 at x1 (curvature 2e-9 next to 2e9; no variable "
                                  "scaling unless the unscaled array raises)"})
rng = np.random.default_rng(20261218)
M = rng.normal(size=(5, 5))
put("dense_h.json", {"H": (M @ M.T + 0.5 * np.eye(5)).round(6).tolist(), "f": rng.normal(size=5).round(6).tolist(),
                     "A_ineq": [rng.normal(size=5).round(6).tolist()], "b_ineq": [0.1],
                     "lb": [-1] * 5, "ub": [1] * 5})
put("psd_singular.json", {"H": [[1, 1], [1, 1]], "f": [-1, -1], "A_ineq": [[1, 0]], "b_ineq": [0.2],
                          "lb": [-1, -1], "ub": [1, 1]}, solve=NOTPD, unique=False)
put("nonconvex.json", {"H": [[1, 0], [0, -1]], "lb": [-1, -1], "ub": [1, 1]}, solve=NOTPD, rounds=NOTPD)
put("osqp_keys.json", {"P": [[4, 1], [1, 2]], "q": [1, 1], "r": 2.5,
                       "A": [[1, 1], [1, 0], [0, 1], [1, -1]], "l": [1, 0, 0, "-inf"], "u": [1, 0.7, 0.7, 0.5]})
put("osqp_coo.json", {"P": {"shape": [2, 2], "row": [0, 0, 1, 1], "col": [0, 1, 0, 1], "data": [4, 1, 1, 2]},
                      "q": [1, 1], "r": 2.5,
                      "A": {"shape": [4, 2], "row": [0, 0, 1, 2, 3, 3], "col": [0, 1, 0, 1, 0, 1],
                            "data": [1, 1, 1, 1, 1, -1]}, "l": [1, 0, 0, "-inf"], "u": [1, 0.7, 0.7, 0.5]},
    same_as="osqp_keys.json")
put("c0_coo.json", {"H": {"shape": [2, 2], "row": [0, 1, 1], "col": [0, 1, 1], "data": [2, 1, 1]}, "f": [-2, 1],
                    "c0": -7.5, "A_ineq": {"shape": [1, 2], "row": [0, 0], "col": [0, 1], "data": [1, 1]},
                    "b_ineq": [0.5]})
put("bom_crlf.json", "\ufeff" + json.dumps({"H": [[2, 0], [0, 2]], "f": [10, 10], "lb": [-3, -2], "ub": [5, 5]},
                                          indent=1), newline="\r\n", same_as="neg_lower.json")
put("parallel_active_rows.json", {"H": [[2, 0], [0, 2]], "f": [-4, -4], "A_ineq": [[1, 1], [2, 2]],
                                  "b_ineq": [1, 2]})    # OneSidedRows keeps the tightest of parallel rows
put("mixed_keys.json", {"H": [[1]], "q": [1]}, solve=BADFILE, rounds=BADFILE)

# ------------------------------------------------------------------------------------------------ QPS / MPS
QPS = """* a stranger's QP: every row type, RANGES on L/G/E rows, negative UP, MI, FR, a constant
NAME          RANGED
ROWS
 N  obj
 L  c1
 G  c2
 E  c3
COLUMNS
    x1        obj       1.0          c1        1.0
    x1        c2        1.0
    x2        obj       -2.0         c1        1.0
    x2        c3        1.0
    x3        c2        1.0          c3        -1.0
RHS
    rhs       obj       -3.5
    rhs       c1        4.0          c2        -1.0
    rhs       c3        0.5
RANGES
    rng       c3        -2.0         c1        6.0
BOUNDS
 UP bnd       x1        -1.0
 MI bnd       x2
 UP bnd       x2        3.0
 FR bnd       x3
QUADOBJ
    x1        x1        2.0
    x2        x1        0.5
    x2        x2        1.0
    x3        x3        4.0
ENDATA
"""
put("ranged.qps", QPS)
put("ranged_qmatrix.qps", QPS.replace("QUADOBJ\n", "QMATRIX\n").replace(
    "    x2        x1        0.5\n", "    x2        x1        0.5\n    x1        x2        0.5\n"),
    same_as="ranged.qps")
put("ranged_qsection.qps", QPS.replace("QUADOBJ\n", "QSECTION      obj\n"), same_as="ranged.qps")
mx = QPS.replace("ROWS\n", "OBJSENSE\n    MAX\nROWS\n", 1)
for a, b in (("obj       1.0", "obj       -1.0"), ("obj       -2.0", "obj       2.0"), ("obj       -3.5", "obj       3.5"),
             ("x1        x1        2.0", "x1        x1        -2.0"), ("x2        x1        0.5", "x2        x1        -0.5"),
             ("x2        x2        1.0", "x2        x2        -1.0"), ("x3        x3        4.0", "x3        x3        -4.0")):
    mx = mx.replace(a, b)
put("ranged_max.qps", mx, same_as="ranged.qps")
put("ranged_max_inline.mps", mx.replace("OBJSENSE\n    MAX\n", "OBJSENSE MAXIMIZE\n"), same_as="ranged.qps")
messy = ("\ufeff" + QPS.replace("COLUMNS\n", "COLUMNS\n   * an indented comment\n\n")
         .replace("    x1        c2        1.0\n", "\tx1\tc2\t1.0\t$ MPS inline comment\n")
         .replace("RHS\n", "RHS\n    rhs       c3        0.5 \t\n".replace("    rhs       c3        0.5 \t\n", ""))
         .replace("  ", " \t "))
put("ranged_messy_crlf.mps", messy, newline="\r\n", same_as="ranged.qps")


def fixed(*fields):
    cols = (1, 4, 14, 24, 39, 49)
    s = ""
    for c, f in zip(cols, fields):
        s = s.ljust(c) + f
    return s


FIX = ["NAME          RANGED FIXED", "ROWS", fixed("N", "obj"), fixed("L", "row 1"), fixed("G", "row 2"),
       fixed("E", "row 3"), "COLUMNS",
       fixed("", "x 1", "obj", "1.0", "row 1", "1.0"), fixed("", "x 1", "row 2", "1.0"),
       fixed("", "x 2", "obj", "-2.0", "row 1", "1.0"), fixed("", "x 2", "row 3", "1.0"),
       fixed("", "x 3", "row 2", "1.0", "row 3", "-1.0"),
       "RHS", fixed("", "rhs", "obj", "-3.5"), fixed("", "rhs", "row 1", "4.0", "row 2", "-1.0"),
       fixed("", "", "row 3", "0.5"),
       "RANGES", fixed("", "rng", "row 3", "-2.0", "row 1", "6.0"),
       "BOUNDS", fixed("UP", "bnd", "x 1", "-1.0"), fixed("MI", "bnd", "x 2"), fixed("UP", "bnd", "x 2", "3.0"),
       fixed("FR", "bnd", "x 3"),
       "QUADOBJ", fixed("", "x 1", "x 1", "2.0"), fixed("", "x 2", "x 1", "0.5"), fixed("", "x 2", "x 2", "1.0"),
       fixed("", "x 3", "x 3", "4.0"), "ENDATA"]
put("ranged_fixed_spaces.mps", "\n".join(FIX) + "\n", same_as="ranged.qps")

LP = """NAME LPFREE
ROWS
 N cost
 L lim
 G floor
COLUMNS
 a cost -1 lim 1
 b cost -2 lim 1
 b floor 1
RHS
 RHS lim 4 floor 1
BOUNDS
 UP BND a 3
 UP BND b 2.5
 PL BND a
ENDATA
"""
put("lp_free.mps", LP, solve=NOTPD)
put("bound_bv.mps", LP.replace(" UP BND b 2.5\n", " BV BND b\n"), solve=BADFILE, rounds=BADFILE)
put("bound_li.mps", LP.replace(" UP BND b 2.5\n", " LI BND b 1\n"), solve=BADFILE, rounds=BADFILE)
put("bound_ui.mps", LP.replace(" UP BND b 2.5\n", " UI BND b 4\n"), solve=BADFILE, rounds=BADFILE)
put("marker_int.mps", LP.replace(" a cost -1 lim 1\n", " M1 'MARKER' 'INTORG'\n a cost -1 lim 1\n M2 'MARKER' "
                                 "'INTEND'\n"), solve=BADFILE, rounds=BADFILE)
put("dup_entry.qps", QPS.replace("    x2        c3        1.0\n", "    x2        c3        1.0\n    x2        c3  "
                                 "      2.0\n"), solve=BADFILE, rounds=BADFILE)
put("no_endata.qps", QPS.replace("ENDATA\n", ""), solve=BADFILE, rounds=BADFILE)
put("nonconvex.qps", QPS.replace("x3        x3        4.0", "x3        x3        -4.0"), solve=NOTPD, rounds=NOTPD)
NEGUP = """NAME NEGUP
ROWS
 N obj
 L r1
COLUMNS
 x obj 1 r1 1
 y obj 1 r1 1
 z obj -1
RHS
 RHS r1 -1
BOUNDS
 LO BND x -4
 UP BND x -2
 UP BND y -0.5
 MI BND z
 UP BND z 0
QUADOBJ
 x x 1
 y y 1
 z z 1
ENDATA
"""
put("negative_up.mps", NEGUP)
put("ranges_zero.mps", """NAME RZERO
ROWS
 N obj
 E e1
 L l1
 G g1
COLUMNS
 x obj -1 e1 1
 x l1 1 g1 1
 y obj -1 e1 -1
 y l1 1
RHS
 RHS e1 0.25 l1 1.5 g1 0.1
RANGES
 RNG e1 0 l1 0
BOUNDS
 FR BND x
 FR BND y
QUADOBJ
 x x 1
 y y 1
ENDATA
""")

# ------------------------------------------------------------------------------------------------ MAT
H = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.25], [0.0, 0.25, 3.0]])
f = np.array([1.0, -1.0, 0.5])
Ai = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, 0.0]])
bi = np.array([0.5, np.inf])
Ae = np.array([[0.0, 1.0, -1.0]])
be = np.array([0.2])
lb = np.array([-1.0, -np.inf, -1.0])
ub = np.array([1.0, 1.0, np.inf])


def savemat(name, d, **kw):
    sio.savemat(os.path.join(HERE, name), d, **kw)


QD = dict(H=H, f=f, A=Ai, b=bi, Aeq=Ae, beq=be, lb=lb, ub=ub)
savemat("quadprog_dense.mat", {**QD, "name": "written by MATLAB's quadprog user"})
MANIFEST["quadprog_dense.mat"] = {"solve": "ok", "rounds": "ok", "unique": True}
savemat("quadprog_sparse.mat", {k: (sp.csc_matrix(v) if v.ndim == 2 else v.reshape(-1, 1)) for k, v in QD.items()})
MANIFEST["quadprog_sparse.mat"] = {"solve": "ok", "rounds": "ok", "unique": True, "same_as": "quadprog_dense.mat"}
savemat("quadprog_struct.mat", {"prob": QD})
MANIFEST["quadprog_struct.mat"] = {"solve": "ok", "rounds": "ok", "unique": True, "same_as": "quadprog_dense.mat"}
savemat("quadprog_v4.mat", {k: (v if v.ndim == 2 else v.reshape(-1, 1)) for k, v in QD.items()}, format="4")
MANIFEST["quadprog_v4.mat"] = {"solve": "ok", "rounds": "ok", "unique": True, "same_as": "quadprog_dense.mat"}
savemat("quadprog_lp.mat", dict(H=np.zeros((0, 0)), f=np.array([-1.0, -2.0]), A=np.array([[1.0, 1.0]]),
                                b=np.array([1.0]), Aeq=np.zeros((0, 0)), beq=np.zeros((0, 0)),
                                lb=np.zeros(2), ub=np.ones(2)))
MANIFEST["quadprog_lp.mat"] = {"solve": NOTPD, "rounds": "ok", "unique": True, "same_as": "lp_unique.json"}
savemat("quadprog_a_without_b.mat", dict(H=H, f=f, A=Ai))
MANIFEST["quadprog_a_without_b.mat"] = {"solve": [2, "ShapeError"], "rounds": [2, "ShapeError"], "unique": True}
A_mm = sp.csc_matrix(np.vstack([Ai[:1], Ae, np.eye(3)]))
savemat("osqp_benchmark.mat", dict(P=sp.csc_matrix(H), q=f, A=A_mm, l=np.array([-np.inf, 0.2, -1.0, -np.inf, -1.0]),
                                   u=np.array([0.5, 0.2, 1.0, 1.0, np.inf])))
MANIFEST["osqp_benchmark.mat"] = {"solve": "ok", "rounds": "ok", "unique": True}
savemat("maros_style.mat", dict(P=sp.csc_matrix(H), q=f.reshape(-1, 1), r=np.array([[1.25]]), A=A_mm,
                                l=np.array([[-1e20], [0.2], [-1.0], [-1e20], [-1.0]]),
                                u=np.array([[0.5], [0.2], [1.0], [1.0], [1e20]]), n=np.array([[3]]),
                                m=np.array([[5]])))
MANIFEST["maros_style.mat"] = {"solve": "ok", "rounds": "ok", "unique": True}
savemat("osqp_upper_triangle.mat", dict(P=sp.csc_matrix(np.triu(H)), q=f, A=A_mm,
                                        l=np.array([-np.inf, 0.2, -1.0, -np.inf, -1.0]),
                                        u=np.array([0.5, 0.2, 1.0, 1.0, np.inf])))
MANIFEST["osqp_upper_triangle.mat"] = {"solve": [2, "NotSymmetricError"], "rounds": [2, "NotSymmetricError"],
                                       "unique": True}
savemat("mixed_fields.mat", dict(P=H, q=f, lb=lb))
MANIFEST["mixed_fields.mat"] = {"solve": BADFILE, "rounds": BADFILE, "unique": True}
savemat("unknown_field.mat", dict(H=H, f=f, Q=H))
MANIFEST["unknown_field.mat"] = {"solve": BADFILE, "rounds": BADFILE, "unique": True}
savemat("complex_f.mat", dict(H=H, f=f * 1j))
MANIFEST["complex_f.mat"] = {"solve": BADFILE, "rounds": BADFILE, "unique": True}
def js(v):
    return [x if np.isfinite(x) else ("inf" if x > 0 else "-inf") for x in np.asarray(v, float).tolist()]


put("qpsolvers_keys.json", {"P": H.tolist(), "q": f.tolist(), "G": Ai.tolist(), "h": js(bi), "A": Ae.tolist(),
                            "b": js(be), "lb": js(lb), "ub": js(ub)}, same_as="quadprog_dense.mat")
# MATLAB -v7.3: an HDF5 file behind MATLAB's 128-byte text header in a 512-byte user block
import h5py  # noqa: E402

p73 = os.path.join(HERE, "matlab_v73.mat")
with h5py.File(p73, "w", userblock_size=512) as h5:
    h5["H"] = H
with open(p73, "r+b") as fh:
    fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Fri Dec 18 12:00:00 2026 HDF5 schema 1.00 ."
             .ljust(116) + b"\0" * 8 + b"\x00\x02IM")
MANIFEST["matlab_v73.mat"] = {"solve": BADFILE, "rounds": BADFILE, "unique": True}

with open(os.path.join(HERE, "MANIFEST.json"), "w") as fh:
    json.dump(MANIFEST, fh, indent=1, sort_keys=True)
    fh.write("\n")
print(f"{len(MANIFEST)} files")
