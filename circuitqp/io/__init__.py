"""Problem-file loaders: :func:`load_problem` picks the reader from the file suffix (case-insensitive).

``.json`` -> :func:`load_json` (circuitqp, OSQP or qpsolvers keys), ``.mat`` (Maros–Meszaros / OSQP or quadprog
fields) -> :func:`load_mat`, ``.qps``/``.mps`` (free or fixed format) -> :func:`load_qps`. What strangers' files
each reader takes and refuses: docs/netlists.md, "Problem files"; the corpus tests/data/problems/.
Writers: :func:`save_json`, :func:`write_qps`.
"""
from __future__ import annotations

import os

from circuitqp.errors import ProblemFileError
from circuitqp.io._common import check_file
from circuitqp.io.json_io import load_json, save_json
from circuitqp.io.mat_io import load_mat
from circuitqp.io.qps_io import load_qps, write_qps
from circuitqp.qp import QP

LOADERS = {".json": load_json, ".mat": load_mat, ".qps": load_qps, ".mps": load_qps}
SUPPORTED = tuple(LOADERS)

__all__ = ["load_problem", "load_json", "save_json", "load_mat", "load_qps", "write_qps", "SUPPORTED"]


def load_problem(path, **kw) -> QP:
    """Load a problem file into a :class:`QP`, choosing the reader by suffix (``.json``, ``.mat``, ``.qps``,
    ``.mps``; any case). ``kw`` go to the reader (``name=``; ``fmt="auto"|"free"|"fixed"`` for QPS/MPS).

    Raises ProblemFileError for an unknown suffix or a missing file, and the reader's errors otherwise."""
    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    loader = LOADERS.get(ext)
    if loader is None:
        raise ProblemFileError(f"{p}: unknown problem-file suffix {ext or '(none)'!r}; supported: "
                               f"{', '.join(SUPPORTED)}")
    check_file(p)
    return loader(p, **kw)
