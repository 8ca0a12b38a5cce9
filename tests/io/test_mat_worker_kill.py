"""The MAT reader's worker on the shared KillableWorker base (circuitqp.worker): a reply later than the limit kills
the child, the caller gets ProblemFileError naming the file and the limit, and the next call starts a fresh child."""
import os

import numpy as np
import pytest
import scipy.io as sio

from circuitqp.errors import ProblemFileError
from circuitqp.io import mat_worker
from circuitqp.worker import KillableWorker


def test_late_reply_kills_the_worker_and_the_next_load_restarts_it(tmp_path):
    p = tmp_path / "ok.mat"
    sio.savemat(p, {"H": np.eye(3)})
    hang = tmp_path / "hang.mat"
    os.mkfifo(hang)          # opening a FIFO with no writer blocks: the child's loadmat never returns
    assert isinstance(mat_worker._WORKER, KillableWorker)
    assert np.array_equal(mat_worker.loadmat_isolated(p)["H"], np.eye(3))
    pid = mat_worker._WORKER._proc.pid
    with pytest.raises(ProblemFileError, match=r"hang\.mat: not a readable MAT file \(the reader did not finish "
                                               r"within 0\.5 s\)"):
        mat_worker.loadmat_isolated(hang, timeout=0.5)
    assert mat_worker._WORKER._proc is None                 # the child was killed, not left running
    assert np.array_equal(mat_worker.loadmat_isolated(p)["H"], np.eye(3))
    assert mat_worker._WORKER._proc.pid != pid              # a fresh child served the next call


def test_close_stops_the_child_and_a_later_call_starts_one(tmp_path):
    p = tmp_path / "ok.mat"
    sio.savemat(p, {"q": np.arange(4.0)})
    mat_worker.loadmat_isolated(p)
    proc = mat_worker._WORKER._proc
    mat_worker._WORKER.close()
    assert proc.poll() is not None and mat_worker._WORKER._proc is None
    assert np.array_equal(mat_worker.loadmat_isolated(p)["q"].ravel(), np.arange(4.0))
