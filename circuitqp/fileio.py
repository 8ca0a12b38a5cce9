"""All-or-nothing file output.

``atomic_write_many({path: text_or_bytes})`` writes every file of one command to a temporary beside its target
first and renames them only when all temporaries are complete; if anything fails (a target is a directory, a
parent folder cannot be made, the disk is full, a rename fails half-way) no target is created or changed: the
renames done so far are rolled back from hard-link backups of the previous contents.

``atomic_replace_dir(DIR, {name: data})`` makes a folder hold exactly those files, swapped in as a whole.
``check_output_file(path, option)`` / ``check_output_dir(path, option)`` check a target before any work starts and
raise :class:`~circuitqp.errors.OutputPathError` naming the option.
"""
from __future__ import annotations

import os
import shutil
import tempfile

from circuitqp.errors import OutputPathError

__all__ = ["OutputPathError", "atomic_write_many", "atomic_replace_dir", "check_output_file", "check_output_dir",
           "figure_png"]


def _label(option: str | None, path) -> str:
    return f"{option} {str(path)!r}" if option else repr(str(path))


def check_output_file(path, option: str | None = None, create_parent: bool = False) -> str:
    """Check that ``path`` can be written as a file: not an existing directory, its parent an existing folder
    (or creatable when ``create_parent``), nothing in the parent chain a regular file. Returns the path as str.
    Raises OutputPathError naming ``option`` (e.g. ``"-o"``)."""
    p = os.fspath(path)
    if not p or p.endswith(os.sep):
        raise OutputPathError(f"{_label(option, p)}: a file name is required, not a folder")
    if os.path.isdir(p):
        raise OutputPathError(f"{_label(option, p)}: is a directory; a file is expected")
    parent = os.path.dirname(os.path.abspath(p))
    _check_parent(parent, option, p, create_parent)
    if os.path.exists(p) and not os.access(p, os.W_OK):
        raise OutputPathError(f"{_label(option, p)}: exists and is not writable")
    return p


def check_output_dir(path, option: str | None = None, create_parent: bool = True) -> str:
    """Check that ``path`` can be used as an output folder: an existing directory, or absent with a parent
    folder that exists (or, when ``create_parent``, can be created: no regular file in the chain). Returns the
    path as str. Raises OutputPathError naming ``option`` (e.g. ``"--out"``)."""
    p = os.fspath(path)
    if not p:
        raise OutputPathError(f"{_label(option, p)}: a folder name is required")
    if os.path.exists(p) and not os.path.isdir(p):
        raise OutputPathError(f"{_label(option, p)}: is a file; a folder is expected")
    if os.path.isdir(p):
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputPathError(f"{_label(option, p)}: folder is not writable")
        return p
    _check_parent(os.path.dirname(os.path.abspath(p)), option, p, create_parent)
    return p


def _check_parent(parent: str, option, p, create_parent: bool) -> None:
    if os.path.isdir(parent):
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputPathError(f"{_label(option, p)}: folder {parent!r} is not writable")
        return
    # walk up to the first existing ancestor: it must be a directory
    anc = parent
    while anc and not os.path.exists(anc):
        nxt = os.path.dirname(anc)
        if nxt == anc:
            break
        anc = nxt
    if anc and os.path.exists(anc) and not os.path.isdir(anc):
        raise OutputPathError(f"{_label(option, p)}: {anc!r} is a file, not a folder")
    if not create_parent:
        raise OutputPathError(f"{_label(option, p)}: folder {parent!r} does not exist")


def atomic_write_many(files: dict) -> None:
    """Write ``{path: str | bytes}`` all-or-nothing (see the module docstring). Missing parent folders are
    created (and removed again on failure). Raises OutputPathError before writing when a target is a directory;
    other failures re-raise the original OSError after the rollback."""
    items = [(os.path.abspath(os.fspath(p)), data) for p, data in files.items()]
    if len({p for p, _ in items}) != len(items):
        raise OutputPathError("atomic_write_many: the same target appears twice")
    for p, data in items:
        if os.path.isdir(p):
            raise OutputPathError(f"{p!r}: is a directory; a file is expected")
        if not isinstance(data, (str, bytes, bytearray)):
            raise TypeError(f"atomic_write_many: {p!r}: content must be str or bytes, not {type(data).__name__}")
    made_dirs, tmps, backups, renamed = [], {}, {}, []
    ok = False
    try:
        for p, _ in items:
            d = os.path.dirname(p)
            if not os.path.isdir(d):
                missing = []
                a = d
                while a and not os.path.exists(a):
                    missing.append(a)
                    a = os.path.dirname(a)
                os.makedirs(d, exist_ok=True)
                made_dirs.extend(missing)           # deepest first
        for p, data in items:
            fd, tmp = tempfile.mkstemp(dir=os.path.dirname(p), prefix=".tmp-", suffix="-" + os.path.basename(p))
            tmps[p] = tmp
            with os.fdopen(fd, "wb" if isinstance(data, (bytes, bytearray)) else "w",
                           **({} if isinstance(data, (bytes, bytearray)) else {"encoding": "utf-8"})) as fh:
                fh.write(data)
            if os.path.exists(p):
                try:
                    os.chmod(tmp, os.stat(p).st_mode & 0o7777)
                except OSError:
                    pass
            else:
                os.chmod(tmp, 0o666 & ~_umask())
        for p, _ in items:                       # backups of existing targets, so renames can be undone
            if os.path.lexists(p):
                bak = tmps[p] + ".bak"
                try:
                    os.link(p, bak)
                except OSError:
                    shutil.copy2(p, bak)
                backups[p] = bak
        for p, _ in items:
            os.replace(tmps[p], p)
            renamed.append(p)
        ok = True
    finally:
        if not ok:
            for p in reversed(renamed):
                try:
                    if p in backups:
                        os.replace(backups.pop(p), p)
                    else:
                        os.unlink(p)
                except OSError:
                    pass
        for path in list(tmps.values()) + list(backups.values()):
            if os.path.lexists(path):
                try:
                    os.unlink(path)
                except OSError:
                    pass
        if not ok:
            for d in made_dirs:
                try:
                    os.rmdir(d)
                except OSError:
                    pass


def _read_umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


_UMASK = _read_umask()      # read once at import (os.umask is process-wide)


def _umask() -> int:
    return _UMASK


def figure_png(fig, dpi: int = 110, close: bool = True) -> bytes:
    """PNG bytes of a matplotlib figure (to include in an :func:`atomic_write_many` set); closes it."""
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    if close:
        import matplotlib.pyplot as plt
        plt.close(fig)
    return buf.getvalue()


def atomic_replace_dir(outdir, files: dict) -> list:
    """Make folder ``outdir`` hold exactly ``files`` ({relative name: str | bytes}): everything is written into a
    temporary folder beside it, which then replaces ``outdir`` as a whole (the old folder is removed only after the
    swap). On any failure ``outdir`` is left as it was. Raises OutputPathError when ``outdir`` is a file.
    Returns the sorted file names."""
    outdir = os.path.abspath(os.fspath(outdir))
    check_output_dir(outdir, None, create_parent=True)
    parent = os.path.dirname(outdir)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".tmp-" + os.path.basename(outdir) + "-", dir=parent)
    try:
        for name, data in files.items():
            p = os.path.join(tmp, name)
            if not os.path.abspath(p).startswith(tmp + os.sep):
                raise OutputPathError(f"{name!r}: must be a name inside the output folder")
            os.makedirs(os.path.dirname(p), exist_ok=True)
            binary = isinstance(data, (bytes, bytearray))
            with open(p, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as fh:
                fh.write(data)
        names = sorted(files)
        if os.path.isdir(outdir):
            old = outdir + ".old-" + os.path.basename(tmp)
            os.replace(outdir, old)
            try:
                os.replace(tmp, outdir)
            except OSError:
                os.replace(old, outdir)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, outdir)
        tmp = None
        return names
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
