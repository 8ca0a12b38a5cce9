"""circuitqp.data: the Maros–Meszaros subset is vendored (a fresh clone needs no ../shared);
$CIRCUITQP_SHARED still wins when it holds the set."""
import glob
import os

from circuitqp.data import REPO, VENDORED_MM, maros_meszaros_dir


def test_vendored_set_is_found_without_shared(monkeypatch, tmp_path):
    monkeypatch.delenv("CIRCUITQP_SHARED", raising=False)
    assert maros_meszaros_dir() == VENDORED_MM
    assert VENDORED_MM.is_relative_to(REPO)
    files = sorted(os.path.basename(p) for p in glob.glob(str(VENDORED_MM / "*.mat")))
    assert "TAME.mat" in files and "QPCBLEND.mat" in files
    # the set's Apache-2.0 licence travels with it
    assert "Apache License" in (VENDORED_MM / "LICENSE").read_text(encoding="utf-8")
    assert (VENDORED_MM / "README.md").is_file()
    # an environment folder without the set does not hide the vendored copy
    monkeypatch.setenv("CIRCUITQP_SHARED", str(tmp_path))
    assert maros_meszaros_dir() == VENDORED_MM


def test_environment_folder_with_the_set_takes_precedence(monkeypatch, tmp_path):
    (tmp_path / "maros_meszaros").mkdir()
    monkeypatch.setenv("CIRCUITQP_SHARED", str(tmp_path))
    assert maros_meszaros_dir() == tmp_path / "maros_meszaros"
