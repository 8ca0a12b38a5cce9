"""Helpers shared by the problem-file loaders: file access and QP construction with the file named in errors."""
from __future__ import annotations

import os

from circuitqp.errors import InputError, ProblemFileError
from circuitqp.qp import QP


def check_file(path) -> str:
    """Return ``path`` as a string; ProblemFileError when it is missing or not a regular file."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise ProblemFileError(f"{p}: no such file")
    if not os.path.isfile(p):
        raise ProblemFileError(f"{p}: not a regular file")
    return p


def read_text(path) -> str:
    """Whole file as text (UTF-8, a leading byte-order mark dropped); ProblemFileError when missing, unreadable or
    not text."""
    p = check_file(path)
    try:
        with open(p, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise ProblemFileError(f"{p}: cannot read ({exc.strerror})") from None
    try:
        return raw.decode("utf-8-sig")     # a leading UTF-8 byte-order mark (Windows editors) is dropped
    except UnicodeDecodeError as exc:
        raise ProblemFileError(f"{p}: not a UTF-8 text file (bad byte at offset {exc.start})") from None


def stem(path) -> str:
    """File name without folder and last suffix."""
    return os.path.splitext(os.path.basename(os.fspath(path)))[0]


def build_qp(where: str, **fields) -> QP:
    """``QP(**fields)``; an InputError from the QP checks is re-raised as the same class with ``where: `` in front."""
    try:
        return QP(**fields)
    except InputError as exc:
        raise type(exc)(f"{where}: {exc}") from None
