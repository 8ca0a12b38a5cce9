"""Locations of data files.

The Maros–Meszaros subset the tests and tools use is vendored in the repository (``tests/data/maros_meszaros/``,
Apache-2.0, LICENSE beside the files), so a fresh clone needs nothing beside it. ``$CIRCUITQP_SHARED`` (a folder
holding ``maros_meszaros/`` and ``paper/``) still takes precedence when it holds the set, and ``<repo>/../shared``
is used for what the repository does not carry (the paper).
"""
from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
VENDORED_MM = REPO / "tests" / "data" / "maros_meszaros"


def shared_dir() -> Path:
    """``$CIRCUITQP_SHARED`` or ``<repo>/../shared`` (may not exist: nothing the tests need lives only there)."""
    env = os.environ.get("CIRCUITQP_SHARED")
    return Path(env) if env else REPO.parent / "shared"


def maros_meszaros_dir() -> Path:
    """Folder of the Maros–Meszaros ``*.mat`` files: ``$CIRCUITQP_SHARED/maros_meszaros`` when that variable is set
    and the folder exists, else the vendored ``tests/data/maros_meszaros``, else ``<repo>/../shared/maros_meszaros``."""
    env = os.environ.get("CIRCUITQP_SHARED")
    if env and (Path(env) / "maros_meszaros").is_dir():
        return Path(env) / "maros_meszaros"
    if VENDORED_MM.is_dir():
        return VENDORED_MM
    return shared_dir() / "maros_meszaros"


def netlists_dir() -> Path:
    return REPO / "netlists"
