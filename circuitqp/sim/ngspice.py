"""ngspice backend through PySpice's shared-library interface (stock Debian ngspice 39).

One ngspice instance per process. Each run loads the deck, runs it in ngspice's background thread with a
wall-clock timeout (``bg_halt`` on expiry), reads the vectors of the new plot as numpy arrays, then removes the
circuit (``remcirc``) and destroys the plot — PySpice never does, and leaks ~125 KB per run otherwise.
ngspice's own messages are collected; PySpice's habit of raising for any stderr line that does not start with
"Warning:" is bypassed (commands go straight to ``ngSpice_Command``), and real failures are recognised by text.
"""
from __future__ import annotations

import ctypes.util
import logging
import os
import threading
import time

import numpy as np

from circuitqp.errors import NgspiceError, NetlistError

INSTALL_HINT = "install it with: apt-get install -y ngspice libngspice0 libngspice0-dev"
_FAIL_MARKERS = ("singular matrix", "timestep too small", "simulation(s) aborted", "no such vector",
                 "doanalyses:", "error on line", "unknown device", "too few parameters", "could not find",
                 "fatal", "iteration limit reached")
_lock = threading.Lock()
_done = threading.Event()
_shared = None


def _find_library() -> str:
    env = os.environ.get("NGSPICE_LIBRARY_PATH")
    if env:
        if not os.path.exists(env):
            raise NgspiceError(f"NGSPICE_LIBRARY_PATH={env} does not exist; {INSTALL_HINT}")
        return env
    for cand in ("/usr/lib/x86_64-linux-gnu/libngspice.so", "/usr/lib/aarch64-linux-gnu/libngspice.so",
                 "/usr/lib/libngspice.so", "/usr/local/lib/libngspice.so"):
        if os.path.exists(cand):
            return cand
    for cand in ("/usr/lib/x86_64-linux-gnu/libngspice.so.0", "/usr/lib/aarch64-linux-gnu/libngspice.so.0"):
        if os.path.exists(cand):
            return cand
    found = ctypes.util.find_library("ngspice")
    if found:
        return found
    raise NgspiceError(f"the ngspice shared library (libngspice.so) was not found; {INSTALL_HINT}")


def available() -> bool:
    """True when the ngspice shared library can be found."""
    try:
        _find_library()
        return True
    except NgspiceError:
        return False


def shared():
    """The process-wide PySpice NgSpiceShared instance (created on first use)."""
    global _shared
    if _shared is None:
        lib = _find_library()
        os.environ["NGSPICE_LIBRARY_PATH"] = lib
        logging.getLogger("PySpice").setLevel(logging.CRITICAL)
        from PySpice.Spice.NgSpice.Shared import NgSpiceShared, ffi

        def _bg_running(not_running, ngspice_id, user_data):
            # ngspice calls this with False when its background thread starts and True when it ends.
            # (PySpice's own callback returns None, which cffi reports on every run.)
            ffi.from_handle(user_data)._is_running = not not_running
            if not_running:
                _done.set()
            return 0

        NgSpiceShared._background_thread_running = staticmethod(_bg_running)
        NgSpiceShared.LIBRARY_PATH = lib
        try:
            _shared = NgSpiceShared.new_instance()
        except OSError as exc:  # pragma: no cover - depends on the machine
            raise NgspiceError(f"cannot load {lib}: {exc}; {INSTALL_HINT}") from None
    return _shared


def _cmd(ng, command: str) -> None:
    ng.clear_output()
    ng._ngspice_shared.ngSpice_Command(command.encode("ascii"))


def run_deck(text: str, timeout: float = 30.0) -> dict:
    """Run a complete SPICE deck; return ``{"plot": name, "vectors": {name: ndarray}, "stdout", "stderr"}``.

    Vector names are ngspice's, lower case (``v(z0)`` appears as ``z0``; branch currents as ``vin0#branch``).
    Raises NgspiceError on failure or timeout (seconds), NetlistError when ngspice rejects the deck."""
    from PySpice.Spice.NgSpice.Shared import ffi
    with _lock:
        ng = shared()
        before = set(ng.plot_names)
        ng.clear_output()
        lines = [ln for ln in text.splitlines() if ln.strip()]
        keep = [ffi.new("char[]", ln.encode("utf8")) for ln in lines] + [ffi.NULL]
        rc = ng._ngspice_shared.ngSpice_Circ(ffi.new("char *[]", keep))
        out, err = ng.stdout, ng.stderr
        low = (out + "\n" + err).lower()
        if rc or "error" in low and ("circuit not parsed" in low or "error on line" in low
                                     or "unknown" in low or "fatal" in low):
            _cleanup(ng, before)
            raise NetlistError(f"ngspice rejected the netlist: {_first_error(out, err)}")
        ng.clear_output()
        _done.clear()
        _cmd(ng, "bg_run")
        if not _done.wait(timeout):
            _cmd(ng, "bg_halt")
            _done.wait(5.0)
            deadline = time.monotonic() + 5.0
            while ng._ngspice_shared.ngSpice_running():
                if time.monotonic() > deadline:   # ngspice ignores bg_halt inside some loops (gmin stepping)
                    raise NgspiceError(f"ngspice did not finish within {timeout:g} s and did not stop on "
                                       "bg_halt; the ngspice instance of this process is unusable")
                time.sleep(0.001)
            _cleanup(ng, before)
            raise NgspiceError(f"ngspice did not finish within {timeout:g} s (halted)")
        while ng._ngspice_shared.ngSpice_running():
            time.sleep(0.0001)
        out, err = ng.stdout, ng.stderr
        low = (out + "\n" + err).lower()
        new = [p for p in ng.plot_names if p not in before and p != "const"]
        if any(m in low for m in _FAIL_MARKERS) or not new:
            _cleanup(ng, before)
            raise NgspiceError(f"ngspice run failed: {_first_error(out, err)}")
        plot = new[0]
        vectors = _read_plot(ng, plot)
        _cleanup(ng, before)
        return {"plot": plot, "vectors": vectors, "stdout": out, "stderr": err}


def _first_error(out: str, err: str) -> str:
    for line in (err + "\n" + out).splitlines():
        lo = line.lower()
        if any(m in lo for m in _FAIL_MARKERS) or "error" in lo:
            return line.strip()
    return (err or out).strip().splitlines()[-1] if (err or out).strip() else "no output"


def _read_plot(ng, plot: str) -> dict:
    from PySpice.Spice.NgSpice.Shared import FFI, ffi
    lib = ng._ngspice_shared
    vecs = lib.ngSpice_AllVecs(plot.encode("utf8"))
    out = {}
    i = 0
    while vecs[i] != FFI.NULL:
        name = ffi.string(vecs[i]).decode("utf8")
        info = lib.ngGet_Vec_Info(f"{plot}.{name}".encode("utf8"))
        n = info.v_length
        if info.v_realdata != FFI.NULL:
            arr = np.frombuffer(ffi.buffer(info.v_realdata, n * 8), dtype=np.float64).copy()
        else:
            raw = np.frombuffer(ffi.buffer(info.v_compdata, n * 16), dtype=np.complex128).copy()
            arr = raw
        out[name.lower()] = arr
        i += 1
    return out


def _cleanup(ng, before: set) -> None:
    _cmd(ng, "remcirc")
    for p in ng.plot_names:
        if p not in before and p != "const":
            _cmd(ng, f"destroy {p}")


def _deck(netlist, tran: dict | None = None) -> str:
    """Deck text for a Netlist (its own analyses replaced by .op, or by ``tran``) or pass text through."""
    if isinstance(netlist, str):
        return netlist
    import copy
    from circuitqp.netlist.spice import write_spice
    nl = copy.copy(netlist)
    nl.analyses = []
    return write_spice(nl, tran=tran, op=tran is None)


def _split_vectors(vectors: dict) -> tuple:
    """ngspice vectors -> ({node: array}, {branch: array}) with node names as in the netlist and branch currents
    under circuitqp's one naming ``i(<name>)`` (ngspice's ``v1#branch`` -> ``i(v1)``; circuitqp.sim.result)."""
    from circuitqp.sim.result import branch_key
    nodes, branches = {}, {}
    for name, arr in vectors.items():
        if name == "time" or name.startswith("@"):
            continue
        if name.endswith("#branch"):
            branches[branch_key(name)] = np.real(arr)
        elif "#" in name:
            branches[name] = np.real(arr)
        else:
            nm = name[2:-1] if name.startswith("v(") and name.endswith(")") else name
            nodes[nm] = np.real(arr)
    return nodes, branches


def run_op(netlist, timeout: float = 30.0) -> dict:
    """DC operating point (``.op``) of a Netlist (or deck text); returns node -> V (ground included)."""
    nodes, _ = _split_vectors(run_deck(_deck(netlist), timeout)["vectors"])
    return {"0": 0.0, **{k: float(v[0]) for k, v in nodes.items()}}


def tran_deck(netlist, step: float, stop: float, start: float = 0.0, tmax: float | None = None,
              uic: bool = False) -> str:
    """Deck text with ``.tran step stop start [tmax] [uic]`` replacing the netlist's own analyses."""
    tr = {"step": step, "stop": stop, "start": start, "uic": uic}
    if tmax:
        tr["tmax"] = tmax
    return _deck(netlist, tran=tr)


def run_transient(netlist, step: float, stop: float, start: float = 0.0, tmax: float | None = None,
                  uic: bool = False, timeout: float = 120.0, grid: bool = True):
    """ngspice transient as a circuitqp.sim.result.TransientResult (nodes under their netlist names, lower case).

    ``grid``: interpolate onto the native engine's grid start, start+step, ..., stop (linear); ``tmax`` (s) caps
    ngspice's internal step (default: step)."""
    import time as _t
    from circuitqp.sim.transient import check_tran
    step, stop, start = check_tran(step, stop, start)
    t0 = _t.perf_counter()
    res = run_deck(tran_deck(netlist, step, stop, start, tmax or step, uic), timeout)
    return transient_result(res["vectors"], step, stop, start, grid, _t.perf_counter() - t0)


def transient_result(vectors: dict, step: float, stop: float, start: float, grid: bool, wall: float, **counters):
    """TransientResult from ngspice's vectors ({name: array}) of a transient; ``grid`` interpolates onto the native
    engine's grid start, start+step, ..., stop (s). Shared by the in-process and the worker paths."""
    from circuitqp.sim.result import TransientResult
    from circuitqp.sim.transient import output_grid
    if "time" not in vectors:
        raise NgspiceError("ngspice transient produced no time vector (does the deck hold a .tran card?)")
    tt = np.real(vectors["time"])
    nodes, branches = _split_vectors(vectors)
    points = int(tt.size)
    if grid:
        tg = output_grid(step, stop, start)
        nodes = {k: np.interp(tg, tt, a) for k, a in nodes.items()}
        branches = {k: np.interp(tg, tt, a) for k, a in branches.items()}
        tt = tg
    return TransientResult(engine="ngspice", time=tt, nodes=nodes, branches=branches, stable=None,
                           message="ok", counters={"points": points, "wall_s": wall, **counters})
