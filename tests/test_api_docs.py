"""docs/api.md is executable: its ```python blocks run in order, in one namespace, in a temporary folder."""
import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```", DOC.read_text(encoding="utf-8"), re.S | re.M)


def test_api_doc_has_examples():
    assert len(BLOCKS) >= 5


def test_api_doc_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ns = {"__name__": "api_doc"}
    for k, code in enumerate(BLOCKS):
        try:
            exec(compile(code, f"{DOC.name} block {k + 1}", "exec"), ns)
        except Exception as exc:  # noqa: BLE001 - name the failing block
            pytest.fail(f"{DOC.name} block {k + 1} failed: {type(exc).__name__}: {exc}\n{code}")


def test_public_api_entry_points_have_docstrings():
    import circuitqp
    for name in circuitqp._API:
        obj = getattr(circuitqp, name)
        assert callable(obj), name
        assert (obj.__doc__ or "").strip(), name
