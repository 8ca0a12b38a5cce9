"""The resistor array (paper eqs. 8–11, 16) as data, its natural Hessian, and its netlist.

Nodes of the sign-split array: ``z<j>`` carries +z_j, ``zn<j>`` carries -z_j (j = 0..n-1); ground is the
paper's variable gamma (eq. 14). Each constraint row i is a *star*: resistors of conductance ``W[i, k]`` (S)
from a centre node ``c<i>`` to node k, and a negative resistor of conductance ``-sum_k W[i, k]`` from the centre
to the row input ``V_in,i = b_i / sum_k W[i, k]`` (eq. 9, 10). Inequality rows put an ideal diode (anode at the
centre) in series with the negative resistor. Two-terminal resistors (``branches``) shape the Hessian: a floating
two-terminal star of weights (w, w) is electrically one resistor of conductance w/2, so it is written as one.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from circuitqp.netlist.ir import GROUND, Component, Netlist, Readout

EQ, INEQ = 0, 1


@dataclass(frozen=True)
class RowRoles:
    """The declared names of the array's circuit elements (the one place they are made; callers look them up here
    instead of rebuilding or parsing names). Per row i (lists of length ``rows``): ``centre`` node (the star centre,
    whose voltage carries the row multiplier), ``tail`` node (where the negative resistor starts: the diode's cathode
    on an inequality row, else the centre), ``diode`` name (None on equality rows), ``negres`` name (the
    self-controlled G), ``source`` name and ``source_node`` (None / ``"0"`` for an equality row with input 0 V,
    tied to ground), ``stars`` (the star resistor names of each row; None unless asked for). ``variables``: the
    2n array node names (``z<j>`` then ``zn<j>``); ``branches``: the shaping resistor names."""

    centre: list
    tail: list
    diode: list
    negres: list
    source: list
    source_node: list
    stars: list | None
    variables: list
    branches: list

    def net_class(self) -> dict:
        """{net: "variable" | "row" | "source"} of the array's nets (``Netlist.meta["net_class"]``, which
        :func:`circuitqp.realize.net_class` reads before it falls back to matching names): the 2n variable nodes,
        each row's centre and tail, each row's source node."""
        out = dict.fromkeys(self.variables, "variable")
        out.update(dict.fromkeys(self.centre, "row"))
        out.update(dict.fromkeys(self.tail, "row"))
        out.update((n, "source") for n in self.source_node if n != GROUND)
        return out

    def row_of(self) -> dict:
        """{element or node name: row index} for every per-row name (centre, tail, diode, negres, source)."""
        out = {}
        for field_ in (self.centre, self.tail, self.diode, self.negres, self.source):
            for i, name in enumerate(field_):
                if name is not None:
                    out.setdefault(name, i)
        return out


@dataclass
class Branches:
    """Two-terminal resistors between array nodes: a (k,), b (k,) node indices (-1 = ground), g (k,) in S."""

    a: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    b: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    g: np.ndarray = field(default_factory=lambda: np.zeros(0))
    role: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))

    def extend(self, a, b, g, role):
        self.a = np.concatenate([self.a, np.asarray(a, int)])
        self.b = np.concatenate([self.b, np.asarray(b, int)])
        self.g = np.concatenate([self.g, np.asarray(g, float)])
        self.role = np.concatenate([self.role, np.full(len(np.atleast_1d(a)), role, dtype=object)])

    def __len__(self):
        return self.g.size


@dataclass
class ArrayProblem:
    """Circuit-form problem on 2n array nodes (see module docstring).

    W (r, 2n) sparse, non-negative star weights; b (r,) row right-hand sides (sum_k W_ik v_k <= or = b_i);
    kind (r,) EQ or INEQ; Ht (n, n) target Hessian in z; branches: shaping resistors; kappa: realized Hessian is
    kappa*Ht; volts_per_unit: node voltage = volts_per_unit * value; row_origin: label per row for messages."""

    n: int
    W: sp.csr_matrix
    b: np.ndarray
    kind: np.ndarray
    Ht: sp.csr_matrix
    branches: Branches = field(default_factory=Branches)
    kappa: float = 1.0
    volts_per_unit: float = 1.0
    row_origin: list = field(default_factory=list)
    in_siemens: bool = False
    info: dict = field(default_factory=dict)

    @property
    def rows(self) -> int:
        return self.W.shape[0]

    def row_sums(self) -> np.ndarray:
        return np.asarray(self.W.sum(axis=1)).reshape(-1)

    def node_name(self, k: int) -> str:
        if k < 0:
            return GROUND
        return f"z{k}" if k < self.n else f"zn{k - self.n}"

    def v_in(self) -> np.ndarray:
        """Row input voltages b_i / sum_k W_ik (eq. 10), times volts_per_unit (V)."""
        return self.volts_per_unit * self.b / self.row_sums()

    # -------------------------------------------------------------- Hessians
    def natural_hessian_nodes(self) -> sp.csr_matrix:
        """Natural Hessian (eq. 11) of the stars plus the Laplacian of the branches, on the 2n nodes (S)."""
        N = 2 * self.n
        S = self.row_sums()
        W = self.W
        Hs = sp.diags(np.asarray(W.sum(axis=0)).reshape(-1)) - W.T @ sp.diags(1.0 / S) @ W
        br = self.branches
        if len(br):
            both = br.b >= 0
            a, b, g = br.a, br.b, br.g
            rows = np.concatenate([a, b[both], a[both], b[both]])
            cols = np.concatenate([a, b[both], b[both], a[both]])
            vals = np.concatenate([g, g[both], -g[both], -g[both]])
            Hs = Hs + sp.csr_matrix((vals, (rows, cols)), shape=(N, N))
        return sp.csr_matrix(Hs)

    def realized_hessian(self, include_branches: bool = True) -> sp.csr_matrix:
        """Hessian the circuit realizes in z (n, n): T' H_nodes T with T = [I; -I] (z' = -z by the [I I] rows)."""
        if include_branches:
            Hn = self.natural_hessian_nodes()
        else:
            Hn = ArrayProblem(self.n, self.W, self.b, self.kind, self.Ht).natural_hessian_nodes()
        n = self.n
        Hn = sp.csr_matrix(Hn)
        A, B = Hn[:n, :n], Hn[:n, n:]
        C, D = Hn[n:, :n], Hn[n:, n:]
        return sp.csr_matrix(A - B - C + D)

    def hessian_error(self) -> float:
        """Relative Frobenius error ||H_real - kappa Ht|| / ||kappa Ht||."""
        Hr = self.realized_hessian()
        T = self.kappa * self.Ht
        return float(sp.linalg.norm(Hr - T) / sp.linalg.norm(T))

    # -------------------------------------------------------------- roles and netlist
    def roles(self, vin: np.ndarray | None = None, stars: bool = False) -> RowRoles:
        """:class:`RowRoles` of the array's netlist with row inputs ``vin`` (V, (rows,); default :meth:`v_in`):
        the names :meth:`to_netlist` gives its nodes and elements (``stars``: also the star resistor names,
        O(nnz) strings; else ``stars`` is None)."""
        vin = self.v_in() if vin is None else np.asarray(vin, dtype=float)
        W = sp.csr_matrix(self.W)
        rows = range(self.rows)
        centre = [f"c{i}" for i in rows]
        ineq = [self.kind[i] == INEQ for i in rows]
        grounded = [bool(vin[i] == 0.0 and self.kind[i] == EQ) for i in rows]
        return RowRoles(
            centre=centre,
            tail=[f"m{i}" if ineq[i] else centre[i] for i in rows],
            diode=[f"DR{i}" if ineq[i] else None for i in rows],
            negres=[f"GN{i}" for i in rows],
            source=[None if grounded[i] else f"VIN{i}" for i in rows],
            source_node=[GROUND if grounded[i] else f"s{i}" for i in rows],
            stars=[[f"RS{i}_{self.node_name(k)}" for k in W.indices[W.indptr[i]:W.indptr[i + 1]]] for i in rows]
            if stars else None,
            variables=[self.node_name(k) for k in range(2 * self.n)],
            branches=[f"RB{k}" for k in range(len(self.branches))])

    def to_netlist(self, readout: Readout | None, diode_model: tuple, title: str = "circuitqp array",
                   vin_override: np.ndarray | None = None) -> Netlist:
        """Netlist IR of the physical array (requires conductances in S), named by :meth:`roles`.

        ``diode_model`` = (name, {params}); ``vin_override`` replaces row input voltages (V)."""
        nl = Netlist(title=title)
        nl.models[diode_model[0]] = ("D", dict(diode_model[1]))
        W = sp.csr_matrix(self.W)
        S = self.row_sums()
        vin = self.v_in() if vin_override is None else vin_override
        r = self.roles(vin, stars=True)
        for i in range(self.rows):
            c = r.centre[i]
            lo, hi = W.indptr[i], W.indptr[i + 1]
            for name, k, g in zip(r.stars[i], W.indices[lo:hi], W.data[lo:hi]):
                nl.add(Component("R", name, (c, self.node_name(k)), 1.0 / g, role="star",
                                 meta={"row": i, "node": self.node_name(k)}))
            tail = r.tail[i]
            if r.diode[i] is not None:
                nl.add(Component("D", r.diode[i], (c, tail), model=diode_model[0], role="diode", meta={"row": i}))
            src = r.source_node[i]
            nl.add(Component("G", r.negres[i], (tail, src, tail, src), -S[i], role="negres", meta={"row": i}))
            if r.source[i] is not None:
                nl.add(Component("V", r.source[i], (src, GROUND), float(vin[i]), role="rowsrc", meta={"row": i}))
        br = self.branches
        for k in range(len(br)):
            a, b = self.node_name(int(br.a[k])), self.node_name(int(br.b[k]))
            nl.add(Component("R", r.branches[k], (a, b), 1.0 / br.g[k], role=str(br.role[k]), meta={"branch": k}))
        nl.readout = readout
        nl.meta["net_class"] = r.net_class()
        return nl
