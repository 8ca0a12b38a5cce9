"""circuitqp.fileio: all-or-nothing multi-file writes and up-front output checks."""
import os

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from circuitqp.errors import InputError, OutputPathError
from circuitqp.fileio import atomic_write_many, check_output_dir, check_output_file


def tree(path) -> dict:
    out = {}
    for root, dirs, files in os.walk(path):
        for d in dirs:
            out[os.path.relpath(os.path.join(root, d), path)] = "dir"
        for f in files:
            with open(os.path.join(root, f), "rb") as fh:
                out[os.path.relpath(os.path.join(root, f), path)] = fh.read()
    return out


def test_writes_text_and_bytes_and_replaces(tmp_path):
    (tmp_path / "a.txt").write_text("old")
    atomic_write_many({tmp_path / "a.txt": "new", tmp_path / "sub" / "b.bin": b"\x00\x01"})
    assert (tmp_path / "a.txt").read_text() == "new"
    assert (tmp_path / "sub" / "b.bin").read_bytes() == b"\x00\x01"
    assert sorted(tree(tmp_path)) == ["a.txt", "sub", os.path.join("sub", "b.bin")]


def test_target_directory_refused_before_anything_is_written(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "keep.txt").write_text("keep")
    before = tree(tmp_path)
    with pytest.raises(OutputPathError, match="is a directory"):
        atomic_write_many({tmp_path / "keep.txt": "changed", tmp_path / "new.txt": "x", tmp_path / "d": "x"})
    assert tree(tmp_path) == before


def test_failure_during_the_renames_rolls_everything_back(tmp_path):
    """A real rename-phase failure: "x/y.txt" makes folder x, then the target "x" (a file) cannot replace that
    folder. The renamed x/y.txt and the existing file's new content are undone, the created folder removed."""
    (tmp_path / "keep.txt").write_text("old")
    before = tree(tmp_path)
    with pytest.raises(OSError):
        atomic_write_many({tmp_path / "keep.txt": "new", tmp_path / "x" / "y.txt": "y", tmp_path / "x": "file"})
    assert tree(tmp_path) == before


@settings(max_examples=30, deadline=None)
@given(names=st.lists(st.sampled_from(["a", "b", "c", "d", os.path.join("s", "e")]), min_size=1, max_size=4,
                      unique=True),
       existing=st.sets(st.sampled_from(["a", "b", "c"])), bad=st.sampled_from([None, "b", "d"]))
def test_all_or_nothing_law(tmp_path_factory, names, existing, bad):
    """Either every target holds its new content, or the folder is exactly as before."""
    assume(bad not in existing)
    root = tmp_path_factory.mktemp("law")
    for e in existing:
        (root / e).write_text("old " + e)
    if bad is not None:
        (root / bad).mkdir(exist_ok=True)
    before = tree(root)
    files = {root / n: "new " + n for n in names}
    try:
        atomic_write_many(files)
    except (OutputPathError, OSError):
        assert bad in names and tree(root) == before
    else:
        assert bad not in names
        assert all((root / n).read_text() == "new " + n for n in names)
        assert not [p for p in tree(root) if ".tmp-" in p]


def test_check_output_file_and_dir(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "f").write_text("x")
    assert check_output_file(tmp_path / "new.txt", "-o") == str(tmp_path / "new.txt")
    assert check_output_dir(tmp_path / "d", "--out") == str(tmp_path / "d")
    assert check_output_dir(tmp_path / "a" / "b", "--out")        # parent chain creatable
    for call, match in ((lambda: check_output_file(tmp_path / "d", "-o"), "-o .*is a directory"),
                        (lambda: check_output_file(tmp_path / "no" / "x.cir", "-o"), "does not exist"),
                        (lambda: check_output_file(tmp_path / "f" / "x.cir", "-o"), "is a file"),
                        (lambda: check_output_dir(tmp_path / "f", "--out"), "--out .*is a file"),
                        (lambda: check_output_dir(tmp_path / "f" / "sub", "--out"), "is a file")):
        with pytest.raises(OutputPathError, match=match):
            call()
    assert issubclass(OutputPathError, InputError)
    assert tree(tmp_path) == {"d": "dir", "f": b"x"}


def test_ir_reexport_is_the_same_function():
    from circuitqp import fileio
    from circuitqp.netlist import ir
    assert ir.atomic_write_many is fileio.atomic_write_many


def test_atomic_replace_dir_swaps_the_whole_folder(tmp_path):
    from circuitqp.fileio import atomic_replace_dir
    out = tmp_path / "run"
    assert atomic_replace_dir(out, {"a.csv": "1,2\n", "p.png": b"\x89PNG"}) == ["a.csv", "p.png"]
    (out / "stale.txt").write_text("old run")
    atomic_replace_dir(out, {"a.csv": "3,4\n"})
    assert tree(out) == {"a.csv": b"3,4\n"}                      # exactly the new files
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary or old folder left
    with pytest.raises(OutputPathError, match="inside the output folder"):
        atomic_replace_dir(out, {"../escape.txt": "x"})
    assert tree(out) == {"a.csv": b"3,4\n"} and not (tmp_path / "escape.txt").exists()
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputPathError, match="is a file"):
        atomic_replace_dir(tmp_path / "f", {"a": "b"})
