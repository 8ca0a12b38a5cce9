"""S-expression helpers of the KiCad-netlist tests (imported by name from tests/board; not a conftest)."""
import sexpdata


def _sym(x) -> str:
    """A symbol's name; any other atom as text."""
    return x.value() if isinstance(x, sexpdata.Symbol) else str(x)


def _kids(node, head) -> list:
    """The sub-expressions ``(head ...)`` of ``node``."""
    return [c for c in node[1:] if isinstance(c, list) and c and _sym(c[0]) == head]


def _one(node, head):
    """The one sub-expression ``(head ...)`` of ``node`` (assertion when there are none or several)."""
    k = _kids(node, head)
    assert len(k) == 1, f"expected one ({head} ...) in {str(node)[:120]}"
    return k[0]
