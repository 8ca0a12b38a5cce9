"""Switching functions of the piecewise-linear devices and the scales their tolerances use, shared by the
operating point (circuitqp.sim.op), the exact engine and the stiff integrator (one definition, no cycle)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp.errors import SingularCircuitError
from circuitqp.sim.mna import Circuit


def _scales(ckt: Circuit, x: np.ndarray):
    v = np.abs(x[ckt.is_node]).max(initial=0.0)
    i = np.abs(x[~ckt.is_node]).max(initial=0.0)
    return max(v, 1e-3), max(i, 1e-9)


def _event_rows(ckt: Circuit) -> sp.csr_matrix:
    """Switching functions of the piecewise-linear devices in their present states, (n_pl, N) CSR; cached per
    state tuple on the circuit (a device's switching function depends on its state only). Built from the
    circuit's ``switching_table`` (one pattern for both states, made once): a new state tuple costs one
    ``np.where`` over the table's entries instead of a Python pass over the devices and a COO conversion."""
    cache = ckt.__dict__.setdefault("_event_rows_cache", {})
    key = ckt.states()
    hit = cache.get(key)
    if hit is not None:
        return hit
    tab = ckt.__dict__.get("_event_table")
    if tab is None:
        rows, cols, v0, v1, _ = switching_table(ckt)
        n = len(ckt.pl)
        order = np.lexsort((cols, rows))
        rows, cols, v0, v1 = rows[order], cols[order], v0[order], v1[order]
        indptr = np.zeros(n + 1, np.int64)
        np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
        tab = ckt._event_table = (rows, cols.astype(np.int32 if ckt.N < 2**31 else np.int64), v0, v1, indptr)
    rows, cols, v0, v1, indptr = tab
    st = np.asarray(key, dtype=bool)
    data = np.where(st[rows], v1, v0) if rows.size else np.zeros(0)
    out = sp.csr_matrix((data, cols, indptr), shape=(len(ckt.pl), ckt.N))
    if len(cache) > 4096:
        cache.clear()
    cache[key] = out
    return out


def _event_rows_plain(ckt: Circuit) -> sp.csr_matrix:
    """``_event_rows`` by the per-device pass (each device's ``event()`` in its present state, summed in a COO
    conversion): the plain computation the table-based rows are checked against
    (tests/sim/test_engine_fast_paths_s6.py)."""
    idxs, coefs = [], []
    for d in ckt.pl:
        ic = d.event()
        idxs.append(ic[0])
        coefs.append(ic[1])
    lens = np.fromiter(map(len, idxs), dtype=np.int64, count=len(idxs))
    rows = np.repeat(np.arange(len(idxs)), lens)
    cols = np.fromiter((i for idx in idxs for i in idx), dtype=np.int64, count=int(lens.sum()))
    vals = np.fromiter((c for coef in coefs for c in coef), dtype=float, count=int(lens.sum()))
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(ckt.pl), ckt.N))


def _event_tols(ckt: Circuit, vs: float, is_: float) -> np.ndarray:
    tol = np.empty(len(ckt.pl))
    for k, d in enumerate(ckt.pl):
        idx, _ = d.event()
        cur = any(not ckt.is_node[i] for i in idx)
        tol[k] = 1e-9 * is_ + 1e-15 if cur else 1e-9 * vs + 1e-12
    return tol


def _factor(ckt: Circuit, M: sp.spmatrix, what: str = "DC"):
    try:
        lu = spla.splu(sp.csc_matrix(M))
    except RuntimeError:
        raise SingularCircuitError(f"singular {what} matrix (floating node or source loop); involved: "
                                   + ", ".join(ckt.null_names(M))) from None
    d = np.abs(lu.U.diagonal())
    if d.size and d.min() <= 1e-14 * max(d.max(), 1e-300):
        raise SingularCircuitError(f"singular {what} matrix (floating node or source loop); involved: "
                                   + ", ".join(ckt.null_names(M)))
    return lu


def switching_table(ckt: Circuit) -> tuple:
    """The switching functions of every piecewise-linear device of ``ckt.pl`` in both states on one pattern:
    (rows (nnz,) int64 device index, cols (nnz,) int64 unknown, v0, v1 (nnz,) coefficients in state 0 / 1, cur
    (2, n_pl) bool: whether the function in state 0 / 1 measures a current (tolerance class)). One Python pass
    over the devices; the devices' states are left as they were."""
    pl = ckt.pl
    n = len(pl)
    rows, cols, v0, v1 = [], [], [], []
    cur = np.zeros((2, n), bool)
    is_node = ckt.is_node
    for k, d in enumerate(pl):
        s0 = d.state
        ents = {}
        for s in (0, 1):
            d.state = s
            idx, coef = d.event()
            for i, c in zip(idx, coef):
                ents.setdefault(int(i), [0.0, 0.0])[s] += float(c)
            cur[s, k] = any(not is_node[i] for i in idx)
        d.state = s0
        for i, (a, b) in ents.items():
            rows.append(k)
            cols.append(i)
            v0.append(a)
            v1.append(b)
    return (np.array(rows, np.int64), np.array(cols, np.int64), np.array(v0, float), np.array(v1, float), cur)
