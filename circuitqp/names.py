"""Safe spellings of user text for everything circuitqp writes (SPICE decks, KiCad netlists, BOMs, plot titles,
reports).

User text — a problem file's stem, a QPS ``NAME`` card, a title or node name read from a deck — must never become
part of a SPICE card or a control block: a file named ``"q\\n.control\\nshell touch PWNED\\n.endc\\n.json"`` would
otherwise make ``ngspice -b`` run a shell command. Every writer passes such text through :func:`safe_text` (free
text: comments, titles) or :func:`safe_name` (identifiers).

    safe_text("q\\n.control\\nshell rm -rf /\\n.endc")  ->  "q control shell rm -rf endc"
    safe_name("n+1 (out)")                             ->  "n_1_out"
"""
from __future__ import annotations

import re
import unicodedata

TEXT_FALLBACK = "qp"
NAME_FALLBACK = "x"
_TEXT_BAD = re.compile(r"[^A-Za-z0-9_.+\- ]+")
_NAME_BAD = re.compile(r"[^A-Za-z0-9_]+")
_SPACES = re.compile(r" {2,}")
_LEAD = " .+*"     # never at the start: SPICE control cards (.), continuations (+), comments (*)


def _ascii(s) -> str:
    """``s`` as text with accents folded to ASCII where Unicode has a decomposition (``é`` -> ``e``)."""
    if s is None:
        return ""
    if isinstance(s, bytes):
        s = s.decode("utf-8", errors="replace")
    s = str(s)
    return unicodedata.normalize("NFKD", s).encode("ascii", errors="ignore").decode("ascii") if not s.isascii() else s


def _clean_text(s, limit: int) -> str:
    t = _TEXT_BAD.sub(" ", _ascii(s))
    t = _SPACES.sub(" ", t).lstrip(_LEAD).rstrip()
    if len(t) > limit:
        t = t[:limit].rstrip()
    return t


def safe_text(s, limit: int = 80, fallback: str = TEXT_FALLBACK) -> str:
    """One line of at most ``limit`` characters from ``[A-Za-z0-9_.+-]`` and space, never empty.

    Whitespace (newlines included) and any other character become a single space; the result never starts with
    ``.``, ``+`` or a space, so it cannot open a SPICE control card or continue one (``-0.5`` stays ``-0.5``).
    Empty results give ``fallback`` (itself made safe; ``"qp"`` when that is empty too)."""
    limit = max(int(limit), 2)
    return _clean_text(s, limit) or _clean_text(fallback, limit) or TEXT_FALLBACK


def safe_name(s, limit: int = 64, fallback: str = NAME_FALLBACK) -> str:
    """An identifier from ``[A-Za-z0-9_]`` only (runs of other characters become one ``_``), at most ``limit``
    characters, never empty (``fallback``, made safe; ``"x"`` when that is empty too)."""
    limit = max(int(limit), 1)

    def clean(v):
        return _NAME_BAD.sub("_", _ascii(v)).strip("_")[:limit]
    return clean(s) or clean(fallback) or NAME_FALLBACK


_PATH_BAD = re.compile(r"[^A-Za-z0-9_./+\-]")


def safe_path(s, limit: int = 200, fallback: str = "file") -> str:
    """A file path as it may be quoted in a report: ``[A-Za-z0-9_./+-]`` only (every other character, spaces,
    quotes, backticks, ``<``/``>`` and line breaks included, becomes ``_``), at most ``limit`` characters, never
    empty (``fallback``). For display only: it is not the path that was opened."""
    t = _PATH_BAD.sub("_", _ascii(s))[:max(int(limit), 1)]
    return t or _PATH_BAD.sub("_", str(fallback)) or "file"
