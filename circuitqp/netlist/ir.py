"""Netlist intermediate representation: typed components with values, nets, analyses, and the readout map.

Conventions
-----------
* Ground is the net ``"0"``. Net and component names are generated from indices by the builders
  (``[a-z0-9_]``, lower case nets); user text never becomes a name.
* Component ``kind`` is the SPICE element letter: ``R`` (ohms), ``C`` (farads), ``L`` (henries), ``V``/``I``
  (independent sources; ``value`` is the DC value in V/A, ``wave`` an optional time function), ``G`` (VCCS,
  siemens, nodes ``(n+, n-, nc+, nc-)``: current ``value*(V(nc+)-V(nc-))`` flows from n+ through the element to n-),
  ``E`` (VCVS, gain), ``D`` (diode, ``model`` names a ``.model`` of type D), ``X`` (subcircuit instance),
  ``K`` (mutual inductance: no nodes, ``value`` the coupling k with |k| <= 1, ``meta["refs"]`` the names of the
  two coupled L elements), ``F`` (CCCS, current gain: ``value*I(ctrl)`` from n+ through the element to n-) and
  ``H`` (CCVS, ohm: ``V(n+) - V(n-) = value*I(ctrl)``), ``meta["refs"] = (ctrl,)`` naming the V/L/E/H element
  whose branch current controls them.
  A negative resistor of conductance -g between a and b is the self-controlled VCCS ``G a b a b -g``.
* ``role`` tags the component's purpose in a QP array (``star``, ``negres``, ``rowsrc``, ``diode``, ``cancel``,
  ``ground``, ...) and ``meta`` holds indices (row, variable) for tools such as the BOM writer.
"""
from __future__ import annotations

import copy
import json
import os
import re
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from circuitqp.errors import NetlistError
from circuitqp.fileio import atomic_write_many  # noqa: F401  (re-export; callers move to circuitqp.fileio)

GROUND = "0"
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_NET_RE = re.compile(r"^[A-Za-z0-9_]+$")


@dataclass(frozen=True)
class KindSpec:
    """What circuitqp knows about one component kind (one row of :data:`KIND`), in one place.

    ``letter``: SPICE element letter (= ``Component.kind``); ``pins``: pin names in node order (None: any count,
    subcircuit instances); ``value``: value rule, ``"positive"`` (required, > 0), ``"number"`` (optional, finite;
    None reads as 0 for sources), ``"coupling"`` (required, -1 <= value <= 1) or ``"none"`` (no value); ``unit``: SI unit of the value; ``model``: True when a
    ``.model`` name is required (``"raw"``: the subcircuit name, written as it is); ``ic``: ``Component.meta["ic"]``
    is written as ``IC=``; ``card``: SPICE card fragment (:mod:`circuitqp.netlist.spice`: ``"value"``
    ``NAME nodes value``, ``"source"`` ``NAME nodes DC v [wave]``, ``"model"`` ``NAME nodes model``); ``syntax``:
    how the SPICE reader parses the card; ``pyspice``: (PySpice ``Circuit`` method, keyword of the value or None for
    positional); ``device``: name of the device factory in :data:`circuitqp.devices.FACTORIES` (None: the native
    engine cannot stamp it); ``dc_path``: the element conducts at DC between its first two pins
    (:meth:`Netlist.check`); ``part``: physical part family the board layer builds it from (None: no PCB part);
    ``refs``: how many other elements the component names in ``meta["refs"]`` (K: its two inductors)."""

    letter: str
    pins: tuple | None
    value: str
    unit: str
    card: str
    syntax: str
    device: str | None
    pyspice: tuple | None
    dc_path: bool
    part: str | None
    model: bool | str = False
    ic: bool = False
    refs: int = 0

    @property
    def n_pins(self) -> int | None:
        return None if self.pins is None else len(self.pins)


_TWO = ("p", "n")
_FOUR = ("p", "n", "cp", "cn")
KIND = {k.letter: k for k in (
    #        letter pins   value       unit card      syntax        device             pyspice            dc    part
    KindSpec("R", _TWO, "positive", "ohm", "value", "passive", "resistor", ("R", None), True, "resistor"),
    KindSpec("C", _TWO, "positive", "F", "value", "passive", "capacitor", ("C", None), False, "capacitor", ic=True),
    KindSpec("L", _TWO, "positive", "H", "value", "passive", "inductor", ("L", None), True, "inductor", ic=True),
    KindSpec("V", _TWO, "number", "V", "source", "source", "voltage_source", ("V", None), True, "dac"),
    KindSpec("I", _TWO, "number", "A", "source", "source", "current_source", ("I", None), False, None),
    KindSpec("D", ("anode", "cathode"), "none", "", "model", "diode", "diode", ("D", "model"), True, "diode",
             model=True),
    KindSpec("E", _FOUR, "number", "", "value", "controlled", "vcvs", ("VCVS", "voltage_gain"), True, None),
    KindSpec("G", _FOUR, "number", "S", "value", "controlled", "vccs", ("VCCS", "transconductance"), True,
             "conductance"),
    KindSpec("X", None, "none", "", "model", "instance", None, None, False, None, model="raw"),
    KindSpec("K", (), "coupling", "", "coupling", "coupling", "mutual", None, False, None, refs=2),
    KindSpec("F", _TWO, "number", "", "ccsource", "ccsource", "cccs", ("CCCS", "current_gain"), False, None, refs=1),
    KindSpec("H", _TWO, "number", "ohm", "ccsource", "ccsource", "ccvs", ("CCVS", "transresistance"), True, None,
             refs=1),
)}
KINDS = set(KIND)
NODE_COUNT = {k: s.n_pins for k, s in KIND.items() if s.pins is not None}   # kept for callers: kind -> pin count


def kind_spec(kind: str) -> KindSpec:
    """The :class:`KindSpec` of ``kind`` (NetlistError for an unknown letter)."""
    try:
        return KIND[str(kind).upper()]
    except KeyError:
        raise NetlistError(f"unknown component kind {kind!r} (known: {', '.join(KIND)})") from None


@dataclass
class Component:
    """One circuit element. ``name`` is the full SPICE name (first letter = ``kind``); validated against the
    kind's row of :data:`KIND` (pin count, value rule, model)."""

    kind: str
    name: str
    nodes: tuple
    value: float | None = None
    model: str | None = None
    wave: tuple | None = None
    role: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.kind = self.kind.upper()
        self.nodes = tuple(str(n).lower() for n in self.nodes)
        spec = KIND.get(self.kind)
        if spec is None:
            raise NetlistError(f"component {self.name!r}: unknown kind {self.kind!r}")
        if not _NAME_RE.match(self.name) or self.name[0].upper() != self.kind:
            raise NetlistError(f"component name {self.name!r} must start with {self.kind!r} and be [A-Za-z0-9_]")
        want = spec.n_pins
        if want is not None and len(self.nodes) != want:
            raise NetlistError(f"component {self.name}: {self.kind} needs {want} nodes, got {len(self.nodes)}")
        for n in self.nodes:
            if not _NET_RE.match(n):
                raise NetlistError(f"component {self.name}: bad net name {n!r}")
        if self.value is not None:
            self.value = float(self.value)
            if not np.isfinite(self.value):
                raise NetlistError(f"component {self.name}: value {self.value} is not finite")
        if spec.value == "positive" and (self.value is None or self.value <= 0):
            raise NetlistError(f"component {self.name}: {self.kind} value must be > 0, got {self.value} "
                               "(negative resistors are written as self-controlled G elements)")
        if spec.model is True and not self.model:
            raise NetlistError(f"component {self.name}: {self.kind} element needs a model name")
        if spec.value == "coupling" and (self.value is None or not -1.0 <= self.value <= 1.0):
            raise NetlistError(f"component {self.name}: coupling coefficient must be in [-1, 1], got {self.value}")
        if spec.refs:
            refs = (self.meta or {}).get("refs")
            if (not isinstance(refs, (tuple, list)) or len(refs) != spec.refs
                    or not all(isinstance(r, str) and _NAME_RE.match(r) for r in refs)):
                raise NetlistError(f"component {self.name}: {self.kind} needs meta['refs'] = {spec.refs} element "
                                   f"names, got {refs!r}")
            if len({r.upper() for r in refs}) != len(refs):
                raise NetlistError(f"component {self.name}: {self.kind} names {refs[0]} twice")
            self.meta["refs"] = tuple(refs)

    @property
    def spec(self) -> KindSpec:
        """This component's row of :data:`KIND`."""
        return KIND[self.kind]


DENSE_READOUT_LIMIT = 200_000   # readout matrices with more entries are kept (and written) sparse


@dataclass
class Readout:
    """Original QP variables from node voltages: x = matrix @ V(nodes) + offset. matrix (n, k), offset (n,).

    ``matrix`` may be dense (array-like) or scipy.sparse; it is kept as a dense ``np.ndarray`` when it has at most
    DENSE_READOUT_LIMIT entries (so small designs keep the plain list form in JSON) and as ``scipy.sparse.csr_matrix``
    otherwise. JSON: ``{"nodes": [...], "matrix": [[...]] | {"format": "csr", "shape": [n, k], "indptr": [...],
    "indices": [...], "data": [...]} | {"format": "coo", "shape": [n, k], "row": [...], "col": [...],
    "data": [...]}, "offset": [...]}``; :meth:`from_json` accepts all three."""

    nodes: list
    matrix: object
    offset: np.ndarray
    duals: dict | None = None   # {"ineq"|"eq"|"lb"|"ub"|"fixed": Readout} multipliers of the original QP's rows

    def __post_init__(self):
        import scipy.sparse as sp
        if self.duals is not None:
            if not isinstance(self.duals, dict) or not all(isinstance(v, Readout) for v in self.duals.values()):
                raise NetlistError("readout: duals must map a row group name to a Readout")
            bad = set(self.duals) - set(DUAL_GROUPS)
            if bad:
                raise NetlistError(f"readout: unknown dual group(s) {sorted(bad)}; use {list(DUAL_GROUPS)}")
        self.nodes = [str(n).lower() for n in self.nodes]
        self.offset = np.asarray(self.offset, dtype=float).reshape(-1)
        M = self.matrix
        if sp.issparse(M):
            M = sp.csr_matrix(M, dtype=float)
            if M.shape[0] * M.shape[1] <= DENSE_READOUT_LIMIT:
                M = M.toarray()
        else:
            M = np.atleast_2d(np.asarray(M, dtype=float))
            if M.size > DENSE_READOUT_LIMIT:
                M = sp.csr_matrix(M)
        self.matrix = M
        if self.matrix.shape != (self.offset.size, len(self.nodes)):
            raise NetlistError(f"readout: matrix shape {self.matrix.shape} does not match "
                               f"{self.offset.size} outputs x {len(self.nodes)} nodes")
        data = self.matrix.data if sp.issparse(self.matrix) else self.matrix
        if not np.all(np.isfinite(data)) or not np.all(np.isfinite(self.offset)):
            raise NetlistError("readout: matrix and offset must be finite")

    @property
    def is_sparse(self) -> bool:
        """True when ``matrix`` is held (and written) as a sparse CSR matrix."""
        import scipy.sparse as sp
        return sp.issparse(self.matrix)

    def dense(self) -> np.ndarray:
        """``matrix`` as a dense (n, k) array (for consumers that index it; sparse-aware code should not)."""
        return self.matrix.toarray() if self.is_sparse else self.matrix

    def apply(self, voltages) -> np.ndarray:
        """x (n,) from a mapping node->voltage (V), or an array of shape (k,) or (k, T) in ``nodes`` order."""
        if isinstance(voltages, dict):
            v = np.array([voltages[n] if n != GROUND else 0.0 for n in self.nodes], dtype=float)
        else:
            v = np.asarray(voltages, dtype=float)
        out = np.asarray(self.matrix @ v)
        return out + (self.offset if out.ndim == 1 else self.offset[:, None])

    def apply_duals(self, voltages) -> dict:
        """Multipliers of the original QP's rows read from the node voltages: {group: (rows,)} for the groups in
        ``duals`` (see :data:`DUAL_GROUPS`; {} when the readout has none). ``voltages``: node -> V mapping that
        includes the row centre nodes ``c<i>`` (each group has its own ``nodes`` list)."""
        if not self.duals:
            return {}
        return {k: r.apply(voltages) for k, r in self.duals.items()}

    def to_json(self) -> dict:
        if self.duals:
            out = Readout(self.nodes, self.matrix, self.offset).to_json()
            out["duals"] = {k: r.to_json() for k, r in self.duals.items()}
            return out
        if self.is_sparse:
            M = self.matrix
            mat = {"format": "csr", "shape": [int(M.shape[0]), int(M.shape[1])], "indptr": M.indptr.tolist(),
                   "indices": M.indices.tolist(), "data": M.data.tolist()}
        else:
            mat = self.matrix.tolist()
        return {"nodes": self.nodes, "matrix": mat, "offset": self.offset.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "Readout":
        missing = {"nodes", "matrix", "offset"} - set(d)
        if missing:
            raise NetlistError(f"readout file: missing keys {sorted(missing)}")
        duals = d.get("duals")
        if duals is not None:
            if not isinstance(duals, dict):
                raise NetlistError("readout file: 'duals' must be an object {group: readout}")
            duals = {str(k): cls.from_json(v) if isinstance(v, dict) else _bad_dual(k) for k, v in duals.items()}
        return cls(d["nodes"], _matrix_from_json(d["matrix"]), d["offset"], duals=duals)


# Groups of multipliers a Readout can carry (H x + f + A_ineq' ineq + A_eq' eq + ub - lb + fixed = 0, see
# circuitqp.certificate): "fixed" is the free-sign multiplier of a variable with lb = ub (folded into lb/ub by its sign)
DUAL_GROUPS = ("ineq", "eq", "lb", "ub", "fixed")


def _bad_dual(k):
    raise NetlistError(f"readout file: duals[{k!r}] must be an object with nodes, matrix and offset")


def _matrix_from_json(m):
    """Dense nested lists, or a {"format": "csr"|"coo", ...} dict, as a matrix (NetlistError when malformed)."""
    if not isinstance(m, dict):
        return m
    import scipy.sparse as sp
    fmt = m.get("format")
    try:
        shape = tuple(int(v) for v in m["shape"])
        if len(shape) != 2 or min(shape) < 0:
            raise ValueError(f"shape {m['shape']}")
        if fmt == "csr":
            indptr = np.asarray(m["indptr"], dtype=np.int64)
            indices = np.asarray(m["indices"], dtype=np.int64)
            data = np.asarray(m["data"], dtype=float)
            if (indptr.size != shape[0] + 1 or indptr[0] != 0 or np.any(np.diff(indptr) < 0)
                    or indptr[-1] != data.size or indices.size != data.size
                    or (indices.size and (indices.min() < 0 or indices.max() >= shape[1]))):
                raise ValueError("inconsistent indptr/indices/data")
            return sp.csr_matrix((data, indices, indptr), shape=shape)
        if fmt == "coo":
            row = np.asarray(m["row"], dtype=np.int64)
            col = np.asarray(m["col"], dtype=np.int64)
            data = np.asarray(m["data"], dtype=float)
            if not (row.size == col.size == data.size) or (row.size and (
                    row.min() < 0 or row.max() >= shape[0] or col.min() < 0 or col.max() >= shape[1])):
                raise ValueError("inconsistent row/col/data")
            return sp.csr_matrix((data, (row, col)), shape=shape)
    except (KeyError, TypeError, ValueError) as exc:
        raise NetlistError(f"readout file: bad sparse matrix ({exc})") from None
    raise NetlistError(f"readout file: matrix format {fmt!r} unknown (use nested lists, 'csr' or 'coo')")


@dataclass
class Netlist:
    """A circuit: components, diode/other models, analyses, solver options and the readout map."""

    title: str = "circuitqp"
    components: list = field(default_factory=list)
    models: dict = field(default_factory=dict)   # name -> (type, {param: value})
    analyses: list = field(default_factory=list)  # [{"type": "op"}, {"type": "tran", "step", "stop", "start"}]
    options: dict = field(default_factory=dict)
    readout: Readout | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self._names = {}
        comps, self.components = self.components, []
        for c in comps:
            self.add(c)

    def copy(self) -> "Netlist":
        """Deep copy (components, models, analyses, options, readout, meta); the copy shares nothing with ``self``."""
        return Netlist(title=self.title, components=[copy.deepcopy(c) for c in self.components],
                       models=copy.deepcopy(self.models), analyses=copy.deepcopy(self.analyses),
                       options=copy.deepcopy(self.options), readout=copy.deepcopy(self.readout),
                       meta=copy.deepcopy(self.meta))

    # ------------------------------------------------------------------ building
    def add(self, comp: Component) -> Component:
        """Append a component; names are unique case-insensitively."""
        key = comp.name.upper()
        if key in self._names:
            raise NetlistError(f"duplicate component name {comp.name!r}")
        self._names[key] = comp
        self.components.append(comp)
        return comp

    def __getitem__(self, name: str) -> Component:
        try:
            return self._names[name.upper()]
        except KeyError:
            raise KeyError(f"no component named {name!r}") from None

    def __contains__(self, name: str) -> bool:
        return name.upper() in self._names

    def by_kind(self, kind: str) -> list:
        return [c for c in self.components if c.kind == kind]

    def by_role(self, role: str) -> list:
        return [c for c in self.components if c.role == role]

    # ------------------------------------------------------------------ queries
    def nets(self) -> list:
        """All nets in first-use order, ground included."""
        seen = {}
        for c in self.components:
            for n in c.nodes:
                seen.setdefault(n, None)
        return list(seen)

    def nodes(self) -> list:
        """Non-ground nets in first-use order."""
        return [n for n in self.nets() if n != GROUND]

    def counts(self) -> dict:
        """Component counts by kind, plus ``nodes`` (non-ground nets) and ``components``."""
        out = {}
        for c in self.components:
            out[c.kind] = out.get(c.kind, 0) + 1
        out["nodes"] = len(self.nodes())
        out["components"] = len(self.components)
        return out

    def graph(self) -> nx.MultiGraph:
        """Nets as vertices, one edge per two-terminal branch (G/E: output branch and a control edge)."""
        g = nx.MultiGraph()
        g.add_nodes_from(self.nets())
        for c in self.components:
            if len(c.nodes) >= 2:
                g.add_edge(c.nodes[0], c.nodes[1], name=c.name, kind=c.kind, branch="out")
            if len(c.nodes) == 4:
                g.add_edge(c.nodes[2], c.nodes[3], name=c.name, kind=c.kind, branch="ctrl")
        return g

    def check(self) -> None:
        """Raise NetlistError for an empty circuit, a net with a single connection (floating), or a net with
        no DC path to ground (through R, L, V, D, E outputs, or G elements)."""
        if not self.components:
            raise NetlistError("netlist has no components")
        if GROUND not in self.nets():
            raise NetlistError("netlist has no ground net '0'")
        terminals = {}
        for c in self.components:
            for n in c.nodes:
                terminals[n] = terminals.get(n, 0) + 1
        for c in self.components:
            for r in (c.meta or {}).get("refs", ()) if c.spec.refs else ():
                if r.upper() not in self._names:
                    raise NetlistError(f"{c.name}: refers to {r}, which is not in the netlist")
        floating = sorted(n for n, k in terminals.items() if k < 2 and n != GROUND)
        if floating:
            raise NetlistError(f"floating net(s) with a single connection: {', '.join(floating[:10])}")
        dc = nx.Graph()
        dc.add_nodes_from(self.nets())
        for c in self.components:
            if KIND[c.kind].dc_path:
                dc.add_edge(c.nodes[0], c.nodes[1])
        reach = nx.node_connected_component(dc, GROUND)
        cut = [n for n in self.nets() if n not in reach]
        if cut:
            raise NetlistError(f"net(s) with no DC path to ground: {', '.join(cut[:10])}")

    # ------------------------------------------------------------------ output
    def write(self, path: str, tran: dict | None = None) -> None:
        """Write SPICE text to ``path`` and, when there is a readout, ``NAME.readout.json`` beside it; both
        atomically (temporary file + rename). The deck text comes from the writer registered under ``"spice"``
        in :data:`WRITERS` (:func:`circuitqp.netlist.spice.write_spice`, registered when the package loads)."""
        text = WRITERS["spice"](self, tran=tran)
        files = {path: text}
        if self.readout is not None:
            files[readout_path(path)] = self.readout_json()
        atomic_write_many(files)

    def readout_json(self, extra: dict | None = None) -> str:
        """JSON text of ``NAME.readout.json``: the readout map, plus ``"diode_trim"`` ({V card: dV (V)}, the
        drops the SPICE writer adds to row sources for ngspice's Shockley diodes; the reader subtracts them again so
        the read IR is the synthesized one), ``"realization"`` (its type, e.g. "opamp") and the entries of ``extra``
        (e.g. ``"problem"``)."""
        d = self.readout.to_json()
        trim = {k: float(v) for k, v in (self.meta.get("diode_trim") or {}).items()
                if k in self and self[k].spec.card == "source" and self[k].wave is None}
        if trim:
            d["diode_trim"] = trim
        real = (self.meta.get("realization") or {})
        if isinstance(real, dict) and real.get("type"):
            d["realization"] = str(real["type"])          # selects the certificate tolerance of a read-back deck
        d.update(extra or {})
        return json.dumps(d, indent=1) + "\n"


# deck writers by format name: {"spice": write_spice(netlist, tran=None) -> str}. circuitqp/netlist/__init__.py
# registers the SPICE writer, so the IR does not import its writer (no ir <-> spice module cycle)
WRITERS: dict = {}


def readout_path(cir_path: str) -> str:
    """``OUT.cir`` -> ``OUT.readout.json``."""
    root, _ = os.path.splitext(cir_path)
    return root + ".readout.json"
