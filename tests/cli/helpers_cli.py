"""Shared inputs of the CLI tests (imported by name from tests/cli; not a conftest)."""
import json
import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MAV = os.path.join(ROOT, "netlists", "mav_clf_cbf_qp.json")

GOOD = {"H": [[2.0, 0.5], [0.5, 1.0]], "f": [1.0, -1.0], "A_ineq": [[1.0, 1.0]], "b_ineq": [0.5],
        "lb": [-1.0, -1.0], "ub": [1.0, 1.0]}

RC = """rc step
V1 in 0 PULSE(0 1 0 1n 1n 10u 20u)
R1 in out 1k
C1 out 0 1n
.tran 10n 5u
.end
"""

#: circuit-input faults: deck -> the node/branch names the message must carry
FAULTS = {
    "floating_node": ("float\nV1 in 0 DC 1\nR1 in out 1k\nR2 out 0 1k\nC1 x y 1n\n.tran 10n 1u\n.end\n", ["y"]),
    "source_loop": ("vloop\nV1 a 0 DC 1\nV2 a 0 DC 2\nR1 a 0 1k\n.tran 10n 1u\n.end\n", ["V1", "V2"]),
    "no_dc_path": ("nodc\nV1 in 0 DC 1\nR1 in a 1k\nC1 a b 1n\nR2 b c 1k\nC2 c 0 1n\n.tran 10n 1u\n.end\n",
                   ["b", "c"]),
}


def write(tmp_path, name, data) -> str:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(p)


def tree(path) -> dict:
    """{relative path: bytes or 'dir'} of everything under ``path`` (to assert nothing changed)."""
    out = {}
    for root, dirs, files in os.walk(path):
        for d in dirs:
            out[os.path.relpath(os.path.join(root, d), path)] = "dir"
        for f in files:
            p = os.path.join(root, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, path)] = fh.read()
    return out
