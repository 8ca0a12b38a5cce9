"""The checked-in netlists in netlists/ are what tools/regenerate_netlists.py produces now.

Compared numerically, never byte for byte: the last digit of a float can differ between machines (BLAS, libm,
CPU), e.g. ``VIN2 s2 0 DC -0.9030468716279187`` vs ``...186``. Structure (card names, kinds, nodes, models, every
non-numeric token, JSON keys and list lengths) must match exactly; every number must agree to RTOL = 1e-9
relative, or both be below ZERO = 1e-12 in magnitude (rounding residue of an exact zero, e.g. the Hessian error
1.4e-16 or a node-set voltage of 1e-17 V).
"""
import json
import math
import os
import re
import subprocess
import sys

import pytest

from circuitqp.data import REPO, netlists_dir
from circuitqp.netlist.spice_reader import read_spice

RTOL = 1e-9
ZERO = 1e-12
_SPLIT = re.compile(r"[\s=(),]+")


def _num(tok: str):
    try:
        v = float(tok)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def close(a: float, b: float) -> bool:
    """Numbers equal to RTOL relative, or both within ZERO of 0."""
    return a == b or abs(a - b) <= RTOL * max(abs(a), abs(b)) or (abs(a) <= ZERO and abs(b) <= ZERO)


def text_differences(a: str, b: str) -> list:
    """Token-level differences of two text files (numbers compared with :func:`close`), as readable strings."""
    la, lb = a.splitlines(), b.splitlines()
    if len(la) != len(lb):
        return [f"{len(la)} lines vs {len(lb)}"]
    out = []
    for k, (x, y) in enumerate(zip(la, lb), 1):
        ta, tb = [t for t in _SPLIT.split(x) if t], [t for t in _SPLIT.split(y) if t]
        if len(ta) != len(tb):
            out.append(f"line {k}: {x!r} vs {y!r}")
            continue
        for u, v in zip(ta, tb):
            nu, nv = _num(u), _num(v)
            if (u != v) if (nu is None or nv is None) else not close(nu, nv):
                out.append(f"line {k}: {u} vs {v}")
                break
    return out


def json_differences(a, b, path="$") -> list:
    """Structural differences of two JSON values, numbers compared with :func:`close`."""
    if isinstance(a, bool) or isinstance(b, bool) or not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
        if type(a) is not type(b):
            return [f"{path}: {a!r} vs {b!r}"]
    if isinstance(a, dict):
        if sorted(a) != sorted(b):
            return [f"{path}: keys {sorted(a)} vs {sorted(b)}"]
        return [d for k in a for d in json_differences(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} vs {len(b)}"]
        return [d for i, (u, v) in enumerate(zip(a, b)) for d in json_differences(u, v, f"{path}[{i}]")]
    if isinstance(a, (int, float)) and not isinstance(a, bool):
        return [] if close(float(a), float(b)) else [f"{path}: {a!r} vs {b!r}"]
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


def deck_differences(pa, pb) -> list:
    """Both decks parsed by the SPICE reader: same components (kind, name, nodes, model, role) and models in the
    same order, values and model parameters with :func:`close`."""
    na, nb = read_spice(str(pa), readout=False), read_spice(str(pb), readout=False)
    out = []
    ka = [(c.kind, c.name, c.nodes, c.model) for c in na.components]
    kb = [(c.kind, c.name, c.nodes, c.model) for c in nb.components]
    if ka != kb:
        return ["component lists differ"]
    for ca, cb in zip(na.components, nb.components):
        if (ca.value is None) != (cb.value is None) or (ca.value is not None and not close(ca.value, cb.value)):
            out.append(f"{ca.name}: {ca.value!r} vs {cb.value!r}")
    if sorted(na.models) != sorted(nb.models):
        out.append("models differ")
    else:
        for m in na.models:
            (ta, pa_), (tb, pb_) = na.models[m], nb.models[m]
            if ta != tb or sorted(pa_) != sorted(pb_) or not all(close(float(pa_[k]), float(pb_[k])) for k in pa_):
                out.append(f"model {m} differs")
    return out


def test_comparison_tolerates_last_digit_but_not_a_real_change(tmp_path):
    """The rule itself: the issue's two-machine case passes, a change in the 8th digit or a renamed node fails."""
    a = "VIN2 s2 0 DC -0.9030468716279187\nRS0_z0 c0 z0 31622.776601683792\n"
    assert text_differences(a, a.replace("716279187", "716279186")) == []
    assert text_differences(a, a.replace("0.90304687", "0.90304688"))
    assert text_differences(a, a.replace("c0 z0", "c0 z1"))
    assert json_differences({"e": 1.4e-16, "x": [1.0, 2.0]}, {"e": 2.2e-16, "x": [1.0, 2.0 + 1e-14]}) == []
    assert json_differences({"x": [1.0, 2.0]}, {"x": [1.0, 2.001]})
    assert json_differences({"x": [1.0]}, {"x": [1.0, 2.0]})
    pa, pb = tmp_path / "a.cir", tmp_path / "b.cir"
    pa.write_text("* t\n" + a + "RZ z0 0 1k\n.end\n")
    pb.write_text("* t\n" + a.replace("716279187", "716279186") + "RZ z0 0 1k\n.end\n")
    assert deck_differences(pa, pb) == []
    pb.write_text("* t\n" + a.replace("31622.776601683792", "31622.8") + "RZ z0 0 1k\n.end\n")
    assert deck_differences(pa, pb) == ["RS0_z0: 31622.776601683792 vs 31622.8"]


def test_checked_in_netlists_are_fresh(tmp_path):
    subprocess.run([sys.executable, str(REPO / "tools" / "regenerate_netlists.py"), "--out", str(tmp_path)],
                   check=True, capture_output=True)
    produced = sorted(os.listdir(tmp_path))
    assert produced == sorted(f for f in os.listdir(netlists_dir()) if not f.startswith("."))
    stale = {}
    for f in produced:
        new, old = tmp_path / f, netlists_dir() / f
        if f.endswith(".json"):
            with open(new, encoding="utf-8") as fa, open(old, encoding="utf-8") as fb:
                diff = json_differences(json.load(fa), json.load(fb))
        else:
            diff = text_differences(new.read_text(encoding="utf-8"), old.read_text(encoding="utf-8"))
            if f.endswith(".cir"):
                diff += deck_differences(new, old)
        if diff:
            stale[f] = diff[:3]
    assert not stale, f"stale netlists (run tools/regenerate_netlists.py): {stale}"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
