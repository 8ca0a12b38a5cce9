"""The one MNA kernel: device-blind sparse modified nodal analysis, for the transient engines and the DC.

``Circuit(netlist)`` builds the devices (``circuitqp.devices``), lets each allocate its unknowns, records the
sparse pattern of G (conductance) and C (capacitance) once, and restamps only values afterwards
(``restamp``; piecewise-linear state changes and value variants reuse the pattern). The system is

    C x'(t) + G x(t) + f(x) = U w(t),       w(t) = source waveforms (m,), f = nonlinear device currents.

``Circuit.reduce(states)`` turns the linear (or piecewise-linear, for fixed device states) system into an explicit
ODE on its dynamic subspace (circuitqp.sim.reduce: one algorithm over dense or sparse matrices).

``PortSystem.from_netlist(netlist)`` is the same kernel in the form the exact piecewise-linear DC needs
(circuitqp.sim.dc): the devices' own stamps with C open, L short and every ideal diode a port, assembled per
device class in one vectorized batch (a batch device is the factory's device with array-valued name, nets and
value, checked against two one-by-one stamps before use).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from circuitqp import devices as devmod
from circuitqp.devices.base import JacobianStamper, SetupContext, Stamper
from circuitqp.errors import NetlistError, SimulationError, SingularCircuitError
from circuitqp.sim.reduce import (DENSE_MAX, HigherIndexError, Reduced, constraint_rows,  # noqa: F401 (re-exports)
                                  reduce_dense, reduce_descriptor)


def _pattern(rows, cols, n):
    """CSR pattern (explicit zeros kept) and the map triplet -> data slot."""
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    key = rows * n + cols
    uniq, inv = np.unique(key, return_inverse=True)
    r, c = uniq // n, uniq % n
    indptr = np.searchsorted(r, np.arange(n + 1))
    return indptr, c.astype(np.int32), inv, uniq.size


class _Sparse:
    """A sparse matrix with a fixed pattern, restamped from triplet values."""

    def __init__(self, rows, cols, n):
        self.n = n
        self.indptr, self.indices, self.map, self.nnz = _pattern(rows, cols, n)

    def matrix(self, vals) -> sp.csr_matrix:
        data = np.bincount(self.map, weights=np.asarray(vals, float), minlength=self.nnz) if self.nnz else \
            np.zeros(0)
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


class Circuit:
    """MNA of a netlist. Unknowns: node voltages (in ``netlist.nodes()`` order), then device branch currents and
    internal nodes. ``names[k]`` labels unknown k."""

    def __init__(self, netlist, diode: str = "auto", tstep: float = 1e-9, tstop: float = float("inf")):
        self.netlist = netlist
        self.devices = devmod.build(netlist, diode=diode, tstep=tstep, tstop=tstop)
        nets = netlist.nodes()
        ctx = SetupContext(nets)
        for d in self.devices:
            d.setup(ctx)
        self.names = ctx.names
        self.kinds = ctx.kinds
        self.owner = ctx.owner
        self.N = ctx.size
        self.n_nets = len(nets)
        self.index = ctx.index
        self.is_node = np.array([k != "branch" for k in self.kinds])
        self.by_name = {d.name.upper(): d for d in self.devices}
        self.pl = [d for d in self.devices if d.piecewise]
        self.nl = [d for d in self.devices if d.nonlinear]
        self._pos = {id(d): k for k, d in enumerate(self.devices)}
        self._plpos = {id(d): k for k, d in enumerate(self.pl)}
        self._stamped = [int(d.state) for d in self.pl]
        # ---- pattern, recorded once
        st = Stamper()
        self._g_slots, self._c_slots = [], []
        for d in self.devices:
            g0, c0 = len(st.G[0]), len(st.C[0])
            d.stamp(st)
            self._g_slots.append((g0, len(st.G[0])))
            self._c_slots.append((c0, len(st.C[0])))
        self._Gs = _Sparse(st.G[0], st.G[1], self.N)
        self._Cs = _Sparse(st.C[0], st.C[1], self.N)
        self._gvals = np.array(st.G[2], float)
        self._cvals = np.array(st.C[2], float)
        # ---- sources
        rows, cols, vals, self.waves, self.source_names = [], [], [], [], []
        self._src_index = {}
        for d in self.devices:
            for r, co, w in d.sources():
                s = len(self.waves)
                self._src_index.setdefault(id(d), []).append(s)
                self.waves.append(w)
                self.source_names.append(d.name)
                rows += list(r)
                cols += [s] * len(r)
                vals += list(co)
        self.m = len(self.waves)
        self.U = sp.csr_matrix((vals, (rows, cols)), shape=(self.N, self.m))
        # ---- nonlinear Jacobian pattern
        if self.nl:
            js = JacobianStamper()
            x0 = np.zeros(self.N)
            for d in self.nl:
                d.load(x0, js)
            self._Js = _Sparse(js.rows, js.cols, self.N)
        # ---- nonlinear charges q(x) (junction capacitance, diffusion charge): pattern of dq/dx, rows they touch
        self.qd = [d for d in self.devices if d.charged]
        self.charge_rows = np.zeros(0, np.int64)
        if self.qd:
            qs = JacobianStamper()
            for d in self.qd:
                d.charge(np.zeros(self.N), qs)
            self._Qs = _Sparse(qs.rows, qs.cols, self.N)
            self.charge_rows = np.unique(np.asarray(qs.rows, np.int64))
        self.G = self._Gs.matrix(self._gvals)
        self.C = self._Cs.matrix(self._cvals)
        self._dense_cache = None
        self.version = 0

    def dense(self):
        """(G, C) as dense arrays (cached until the next restamp)."""
        if self._dense_cache is None:
            self._dense_cache = (self.G.toarray(), self.C.toarray())
        return self._dense_cache

    # ------------------------------------------------------------------------------------------- stamping
    def restamp(self, devices=None) -> None:
        """Recompute the values of ``devices`` (default: all) and rebuild G and C (same pattern)."""
        targets = self.devices if devices is None else devices
        pos = self._pos
        for d in targets:
            k = pos[id(d)]
            st = Stamper()
            d.stamp(st)
            (g0, g1), (c0, c1) = self._g_slots[k], self._c_slots[k]
            if len(st.G[2]) != g1 - g0 or len(st.C[2]) != c1 - c0:
                raise SimulationError(f"device {d.name} changed its stamp pattern")
            self._gvals[g0:g1] = st.G[2]
            self._cvals[c0:c1] = st.C[2]
            if d.piecewise:
                self._stamped[self._plpos[id(d)]] = int(d.state)
        self.G = self._Gs.matrix(self._gvals)
        self.C = self._Cs.matrix(self._cvals)
        self._dense_cache = None
        self.version = getattr(self, "version", 0) + 1

    def set_values(self, values: dict) -> None:
        """Change element values {name: value} (SI) and restamp those elements."""
        ds = []
        for name, v in values.items():
            d = self.device(name)
            d.set_value(v)
            ds.append(d)
            for s, (_, _, w) in zip(self._src_index.get(id(d), []), d.sources()):
                self.waves[s] = w
        self.restamp(ds)

    def device(self, name: str):
        try:
            return self.by_name[name.upper()]
        except KeyError:
            raise KeyError(f"no device named {name!r}") from None

    # ------------------------------------------------------------------------------------------- PL states
    def states(self) -> tuple:
        return tuple([int(d.state) for d in self.pl])

    def set_states(self, states) -> None:
        """Set piecewise-linear device states and restamp the devices whose stamped state differs."""
        changed = []
        for k, (d, s) in enumerate(zip(self.pl, states)):
            d.state = int(s)
            if self._stamped[k] != d.state:
                changed.append(d)
        if changed:
            self.restamp(changed)

    def sync(self) -> None:
        """Restamp devices whose state was changed directly (``device.switch()``)."""
        self.set_states(self.states())

    # ------------------------------------------------------------------------------------------- evaluation
    def w(self, t: float, order: int = 0) -> np.ndarray:
        """Source waveform values (order 0) or right derivatives (order >= 1) at time t (s), shape (m,)."""
        if order == 0:
            return self._w_fast(float(t))
        return np.array([wave.deriv(t, order) for wave in self.waves])

    def _w_fast(self, t: float) -> np.ndarray:
        """Waveform values with DC sources and PWL sources past their last corner taken from tables."""
        from circuitqp.netlist.waveforms import PWL, Waveform
        prep = self.__dict__.get("_w_prep")
        if prep is None or prep[0] is not self.waves or prep[1] != len(self.waves) or \
                prep[5] != [id(w) for w in self.waves]:
            const = np.array([type(w) is Waveform for w in self.waves], bool)
            base = np.array([w.dc if c else 0.0 for w, c in zip(self.waves, const)])
            var = np.flatnonzero(~const)
            tend = np.array([self.waves[k].t[-1] if isinstance(self.waves[k], PWL) else np.inf for k in var])
            vend = np.array([self.waves[k].v[-1] if isinstance(self.waves[k], PWL) else 0.0 for k in var])
            prep = (self.waves, len(self.waves), base, var, (tend, vend), [id(w) for w in self.waves])
            self._w_prep = prep
        _, _, base, var, (tend, vend), _ = prep
        out = base.copy()
        if var.size:
            done = t >= tend
            out[var[done]] = vend[done]
            for k in var[~done]:
                out[k] = self.waves[k].value(t)
        return out

    def u(self, t: float) -> np.ndarray:
        return self.U @ self.w(t)

    def nonlinear(self, x: np.ndarray):
        """Nonlinear currents f(x) (N,) and Jacobian df/dx (CSR)."""
        f = np.zeros(self.N)
        js = JacobianStamper()
        for d in self.nl:
            for r, i in d.load(x, js):
                f[r] += i
        J = self._Js.matrix(js.vals) if self.nl else sp.csr_matrix((self.N, self.N))
        return f, J

    def charge(self, x: np.ndarray):
        """Nonlinear device charges q(x) (N,) (C, row sums of the charges on each unknown's node) and dq/dx (CSR,
        F); zeros when no device stores nonlinear charge. The system is d/dt (C x + q(x)) + G x + f(x) = U w."""
        q = np.zeros(self.N)
        if not self.qd:
            return q, sp.csr_matrix((self.N, self.N))
        qs = JacobianStamper()
        for d in self.qd:
            for r, v in d.charge(x, qs):
                q[r] += v
        return q, self._Qs.matrix(qs.vals)

    def nonlinear_dense(self, x: np.ndarray):
        """Nonlinear currents f(x) (N,) and the Jacobian as a dense (N, N) array."""
        f = np.zeros(self.N)
        js = JacobianStamper()
        for d in self.nl:
            for r, i in d.load(x, js):
                f[r] += i
        if not self.nl:
            return f, np.zeros((self.N, self.N))
        flat = np.asarray(js.rows, dtype=np.int64) * self.N + np.asarray(js.cols, dtype=np.int64)
        J = np.bincount(flat, weights=js.vals, minlength=self.N * self.N).reshape(self.N, self.N)
        return f, J

    def node_names(self) -> list:
        return self.names[:self.n_nets]

    def label(self, k: int) -> str:
        return self.names[k]

    def null_names(self, M, cols=None, top: int = 5) -> list:
        """Unknowns taking part most in the (near) null space of M (names of columns ``cols``)."""
        cols = list(range(M.shape[1])) if cols is None else list(cols)
        if M.shape[0] == 0 or M.shape[1] == 0:
            return []
        if M.shape[0] <= 2500:
            A = M.toarray() if sp.issparse(M) else np.asarray(M)   # dense only when small (50k unknowns: 20 GB)
            _, s, vt = np.linalg.svd(A)
            v = np.abs(vt[-1])
        else:  # pragma: no cover - large circuits: inverse iteration with a shift
            lu = spla.splu(sp.csc_matrix(M) + 1e-12 * sp.identity(M.shape[0], format="csc"))
            v = np.abs(lu.solve(np.random.default_rng(0).standard_normal(M.shape[0])))
        order = np.argsort(-v)
        return [self.names[cols[i]] for i in order[:top] if v[i] > 0.05 * v[order[0]]]

    # ------------------------------------------------------------------------------------------- reduction
    def reduce(self, states=None) -> "Reduced":
        """Explicit ODE of the linear system for the given piecewise-linear ``states`` (see module docstring)."""
        if states is not None:
            self.set_states(states)
        if self.nl:
            raise SimulationError("the exact piecewise-linear engine needs a circuit without smooth nonlinear "
                                  f"devices ({', '.join(d.name for d in self.nl[:5])}); use method='bdf'")
        return reduce_descriptor(self, self.G, self.C)


# ============================================================================================================
# DC port form of the same kernel (the exact piecewise-linear DC, circuitqp.sim.dc)
class _One:
    """Netlist stand-in holding one component (to ask the device factory which device a component makes)."""

    def __init__(self, c, models, options):
        self.components, self.models, self.options = [c], models, options


class no_gc:
    """Context manager pausing the cyclic garbage collector (restored on exit): assembling a large circuit creates
    hundreds of thousands of small acyclic objects, and each automatic collection would traverse the whole heap."""

    def __enter__(self):
        import gc
        self.was = gc.isenabled()
        gc.disable()
        return self

    def __exit__(self, *exc):
        import gc
        if self.was:
            gc.enable()
        return False


class _BatchContext(SetupContext):
    """SetupContext whose ``node``/``branch``/``internal`` also take arrays (a batch device allocates one unknown
    per member). Extra unknowns are allocated provisionally and renumbered in component order afterwards, so the
    unknown vector is the one a per-device setup in netlist order gives (nodes, then extra unknowns)."""

    def __init__(self, nets: list):
        super().__init__(nets)
        self.n_nets = len(nets)
        self.pos = None          # component position(s) of the device being set up (int or array)
        self.extra_pos = []      # per provisional extra unknown: (component position, allocation sequence)
        self.extra_names = []
        self.extra_kinds = []
        self._seq = 0

    def node(self, net):
        if isinstance(net, np.ndarray):
            look = self.__dict__.get("_look")
            if look is None:
                look = self._look = dict(self.index)
                look["0"] = -1
            try:
                return np.fromiter(map(look.__getitem__, net), np.int64, count=net.size)
            except KeyError as exc:
                raise NetlistError(f"unknown net {exc.args[0]!r}") from None
        return super().node(net)

    def register(self, device) -> None:
        """Also keep batch devices (array names), whose members :meth:`branch_of` finds by name."""
        if isinstance(device.name, np.ndarray):
            self.__dict__.setdefault("batches", []).append(device)
        else:
            super().register(device)

    def branch_of(self, name, who: str = ""):
        """Branch-current unknown of ``name``, also when it is a member of a batch device (the member table is
        built on the first call: only circuits with current-controlled sources pay for it)."""
        members = self.__dict__.get("members")
        if members is None:
            members = self.members = {str(nm).upper(): (d, k) for d in self.__dict__.get("batches", [])
                                      for k, nm in enumerate(d.name.tolist())}
        hit = members.get(str(name).upper())
        if hit is None:
            return super().branch_of(name, who)
        d, k = hit
        if d.branch_kind in (None, "switch"):
            raise NetlistError(f"{who + ': ' if who else ''}{name} carries no branch current")
        return int(np.atleast_1d(d.find_branch())[k])

    def _new(self, name, kind, owner):
        raise AssertionError("allocated through branch/internal")  # pragma: no cover

    def _alloc(self, fmt, owner, kind):
        owners = np.atleast_1d(np.asarray(owner, dtype=object))
        n = owners.size
        k0 = self.n_nets + len(self.extra_names)
        pos = np.broadcast_to(np.asarray(self.pos, np.int64), (n,))
        self.extra_pos.extend(zip(pos.tolist(), range(self._seq, self._seq + n)))
        self._seq += n
        self.extra_names.extend(fmt(o) for o in owners)
        self.extra_kinds.extend([kind] * n)
        out = np.arange(k0, k0 + n, dtype=np.int64)
        return out if isinstance(owner, np.ndarray) else int(out[0])

    def branch(self, owner, label: str = ""):
        tail = ":" + label if label else ""
        return self._alloc(lambda o: f"I({o}{tail})", owner, "branch")

    def internal(self, owner, label: str):
        return self._alloc(lambda o: f"{str(o).lower()}#{label}", owner, "internal")

    def renumber(self) -> np.ndarray:
        """Map provisional index -> final index (identity on nodes; extra unknowns in component order)."""
        m = len(self.extra_names)
        order = sorted(range(m), key=self.extra_pos.__getitem__)
        new = np.empty(self.n_nets + m, np.int64)
        new[:self.n_nets] = np.arange(self.n_nets)
        new[self.n_nets + np.asarray(order, np.int64)] = self.n_nets + np.arange(m)
        self.names = self.names[:self.n_nets] + [self.extra_names[i] for i in order]
        self.kinds = self.kinds[:self.n_nets] + [self.extra_kinds[i] for i in order]
        return new


class _BatchStamper(Stamper):
    """Stamper accepting array arguments (one entry per batch member) and recording, per entry, the component
    position and the call's slot, so the entries can be summed in the order of a per-device loop."""

    def __init__(self):
        super().__init__()
        self.pos = None
        self._slot = 0
        self.gk, self.ck = [], []

    def start(self, pos):
        self.pos, self._slot = pos, 0

    def _put(self, M, keys, i, j, v):
        i, j, v = np.broadcast_arrays(np.asarray(i, np.int64), np.asarray(j, np.int64), np.asarray(v, float))
        p = np.broadcast_to(np.asarray(self.pos, np.int64), i.shape)
        keep = (i >= 0) & (j >= 0)
        M[0].append(i[keep].reshape(-1)), M[1].append(j[keep].reshape(-1)), M[2].append(v[keep].reshape(-1))
        keys.append((p[keep] * 64 + self._slot).reshape(-1))
        self._slot += 1
        if self._slot > 64:  # pragma: no cover - no device stamps that many entries
            raise SimulationError("a device stamped more than 64 entries")

    def g(self, i, j, v) -> None:
        self._put(self.G, self.gk, i, j, v)

    def c(self, i, j, v) -> None:
        self._put(self.C, self.ck, i, j, v)


def _cat(parts, dtype):
    return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)


def _batch_devices(nl, batch: bool = True) -> list:
    """(device, component positions) pairs for every component of ``nl``, every D an ideal diode. Components of
    one kind and model without a waveform form one *batch device*: the device the factory
    (``circuitqp.devices.build``) makes for the first of them, with ``name``, ``nets`` and ``value`` replaced by
    arrays over the group, so that its own ``setup``/``stamp``/``sources`` stamp the whole group at once. A device
    class whose methods are not elementwise (a two-member trial raises) is stamped per component instead."""
    from circuitqp import devices as devmod
    models = getattr(nl, "models", None) or {}
    options = getattr(nl, "options", None) or {}
    comps = nl.components
    groups, single = {}, []
    if batch:
        keys = [(c.kind, c.model) if c.wave is None else None for c in comps]
        code = {k: i for i, k in enumerate(dict.fromkeys(keys))}          # groups in first-appearance order
        codes = np.fromiter(map(code.__getitem__, keys), np.int64, count=len(keys))
        order = np.argsort(codes, kind="stable")
        cuts = np.searchsorted(codes[order], np.arange(len(code) + 1))
        for key, i in code.items():
            groups[key] = order[cuts[i]:cuts[i + 1]].tolist()
        single = groups.pop(None, [])
    else:
        single = list(range(len(comps)))
    out = []
    for (kind, model), pos in groups.items():
        cs = [comps[i] for i in pos]
        proto = devmod.build(_One(cs[0], models, options), diode="ideal")[0]
        if proto.dc_inert:                   # nothing at DC (a mutual inductance): left out of the port form
            continue
        if len(pos) == 1 or not _elementwise(proto, cs[:2], models, options):
            single.extend(pos)
            continue
        out.append((_as_batch(proto, cs), np.asarray(pos, np.int64)))
    for ci in sorted(single):
        d = devmod.build(_One(comps[ci], models, options), diode="ideal")[0]
        if not d.dc_inert:
            out.append((d, ci))
    return out


def _as_batch(proto, cs):
    """Copy of ``proto`` whose name, nets and value are arrays over the components ``cs``."""
    import copy
    d = copy.copy(proto)
    d.name = np.array([c.name for c in cs], dtype=object)
    d.nets = tuple(np.array(t, dtype=object) for t in zip(*[c.nodes for c in cs]))
    values = [c.value for c in cs]
    try:
        d.value = np.array(values, float)
    except TypeError:                        # None (no value: diodes)
        d.value = np.array([np.nan if v is None else v for v in values], float)
    return d


def _elementwise(proto, cs, models, options) -> bool:
    """True when the device class stamps a batch elementwise: a batch of the two components ``cs`` gives the same
    unknowns, G/C entries (in per-device order) and source rows as the two devices set up and stamped one by one."""
    from circuitqp import devices as devmod
    nets = list(dict.fromkeys(n for c in cs for n in c.nodes if n != "0"))
    try:
        d = _as_batch(proto, cs)
        ctx = _BatchContext(nets)
        ctx.pos = np.arange(len(cs))
        d.setup(ctx)
        new = ctx.renumber()
        st = _BatchStamper()
        st.start(np.arange(len(cs)))
        d.stamp(st)
        src = []
        for r, co, _ in d.sources():
            for rr, cc in zip(r, co):
                rr = np.broadcast_to(np.asarray(rr, np.int64), (len(cs),))
                src.append([(int(new[x]) if x >= 0 else -1, float(cc)) for x in rr])
        got = []
        for M, keys in ((st.G, st.gk), (st.C, st.ck)):
            rows, cols, vals, k = (_cat(M[0], np.int64), _cat(M[1], np.int64), _cat(M[2], float),
                                   _cat(keys, np.int64))
            o = np.argsort(k, kind="stable")
            got.append(list(zip(new[rows[o]].tolist(), new[cols[o]].tolist(), vals[o].tolist())))
        got_src = sorted(zip(*src)) if src else []
    except (TypeError, ValueError, IndexError):
        return False
    ref_ctx = SetupContext(nets)
    ref = Stamper()
    ref_src = []
    for c in cs:
        dv = devmod.build(_One(c, models, options), diode="ideal")[0]
        dv.setup(ref_ctx)
        dv.stamp(ref)
        per = [(r, co) for r, co, _ in dv.sources()]
        ref_src.append(tuple((int(x), float(y)) for rr, cc in per for x, y in zip(rr, cc)))
    want = [list(zip(*M)) for M in (ref.G, ref.C)]
    if ref_ctx.names != ctx.names or [list(map(tuple, w)) for w in want] != got:
        return False
    if got_src and sorted(tuple(x for x in m if x[0] >= 0) for m in got_src) != \
            sorted(tuple(x for x in m if x[0] >= 0) for m in ref_src):
        return False
    return bool(got_src) == any(ref_src)


class _Port:
    """A port of :class:`PortSystem`: the piecewise-linear device's ``name`` and ``nodes`` (anode, cathode)."""

    __slots__ = ("name", "nodes")

    def __init__(self, name, nodes):
        self.name, self.nodes = name, nodes

    def __repr__(self):
        return f"Port({self.name}, {self.nodes})"


@dataclass
class PortSystem:
    """The kernel's DC form with every piecewise-linear device (ideal diode) as a port: ``Y x = u + B i`` over the
    unknowns without the port branches (C open, L short), diode port currents i (A, anode -> cathode) and port
    voltages v = V(anode) - V(cathode) = -B' x. Built from the same device stamps as :class:`Circuit` (batched per
    device class for speed, :func:`_batch_devices`); ``Y`` is CSC (N, N), ``B`` CSC (N, ports), ``u`` (N,).

    ``nodes``/``idx``: non-ground nets (V unknowns 0..len-1); ``bidx``: branch devices (V, E, L) -> unknown;
    ``diodes``: the ports (``.name``, ``.nodes``) in netlist order; ``fixed_sources``: (node row, branch row, sign)
    of independent voltage sources that alone fix a grounded node (node voltage = sign * u[branch row])."""

    nodes: list
    idx: dict
    bidx: dict
    N: int
    Y: sp.csc_matrix
    u: np.ndarray
    B: sp.csc_matrix
    diodes: list
    fixed_sources: list

    @classmethod
    def from_netlist(cls, nl, source_scale: float = 1.0, batch: bool = True) -> "PortSystem":
        """Assemble from ``nl`` (a Netlist, or any object with ``components`` (and optionally ``models``,
        ``options``) whose components have ``kind, name, nodes, value, wave, model``). Independent sources take
        their DC value (the component value) times ``source_scale``."""
        with no_gc():
            return cls._assemble(nl, source_scale, batch)

    @classmethod
    def _assemble(cls, nl, source_scale, batch):
        from itertools import chain
        nets = dict.fromkeys(chain.from_iterable([c.nodes for c in nl.components]))
        nets.pop("0", None)
        nodes = list(nets)
        nn = len(nodes)
        ctx = _BatchContext(nodes)
        st = _BatchStamper()
        devs = _batch_devices(nl, batch)
        for d, pos in devs:
            ctx.pos = pos
            d.setup(ctx)
        new = ctx.renumber()
        Ntot = len(ctx.names)
        comps = nl.components
        u = np.zeros(Ntot)
        port_cols, port_names, port_pos, br_rows, br_names, br_kind, br_terms = [], [], [], [], [], [], []
        for d, pos in devs:
            st.start(pos)
            d.stamp(st)
            srcs = d.sources()
            if srcs:
                dc = np.array([(comps[p].value or 0.0) for p in np.atleast_1d(pos)]) * source_scale
            for r, co, _ in srcs:
                for rr, cc in zip(r, co):
                    rr = np.broadcast_to(np.asarray(rr, np.int64), dc.shape)
                    ok = rr >= 0
                    np.add.at(u, new[rr[ok]], float(cc) * dc[ok])
            if d.branch_kind is None:
                continue
            j = new[np.atleast_1d(d.find_branch())]
            names = np.atleast_1d(np.asarray(d.name, dtype=object))
            if d.piecewise:
                if d.branch_kind != "switch":
                    raise NetlistError(f"{names[0]}: piecewise-linear device without a switch branch is not "
                                       "supported by the ideal DC solver")
                port_cols.append(j), port_names.extend(names.tolist()), port_pos.append(np.atleast_1d(pos))
            else:
                br_rows.append(j), br_names.extend(names.tolist())
                br_kind.extend([d.branch_kind] * j.size)
                a, b = (np.broadcast_to(np.asarray(t, np.int64), j.shape) for t in d.idx[:2])
                br_terms.append(np.stack([a, b], 1))
        if d_bad := [n for n, k in zip(ctx.names[nn:], ctx.kinds[nn:]) if k == "internal"]:
            raise NetlistError(f"internal node {d_bad[0]} is not supported by the ideal DC solver")
        rows, cols, vals = _cat(st.G[0], np.int64), _cat(st.G[1], np.int64), _cat(st.G[2], float)
        keys = _cat(st.gk, np.int64)
        order = np.argsort(keys, kind="stable")
        rows, cols, vals = new[rows[order]], new[cols[order]], vals[order]
        # ports: their branch rows go, their branch columns become -B
        pc = _cat(port_cols, np.int64)
        ppos = _cat(port_pos, np.int64)
        porder = np.argsort(ppos, kind="stable")               # ports in netlist order
        pc = pc[porder]
        port_names = [port_names[k] for k in porder]
        is_port = np.zeros(Ntot, bool)
        is_port[pc] = True
        keep = np.flatnonzero(~is_port)
        N = keep.size
        red = np.full(Ntot, -1, np.int64)
        red[keep] = np.arange(N)
        port_of = np.full(Ntot, -1, np.int64)
        port_of[pc] = np.arange(pc.size)
        in_y = ~is_port[rows] & ~is_port[cols]
        Y = sp.csc_matrix((vals[in_y], (red[rows[in_y]], red[cols[in_y]])), shape=(N, N))
        in_b = ~is_port[rows] & is_port[cols]
        B = sp.csc_matrix((-vals[in_b], (red[rows[in_b]], port_of[cols[in_b]])), shape=(N, pc.size))
        diodes = [_Port(nm, comps[p].nodes) for nm, p in zip(port_names, ppos[porder].tolist())]
        brr = red[_cat(br_rows, np.int64)]
        bidx = dict(sorted(zip(br_names, brr.tolist()), key=lambda kv: kv[1]))   # in unknown order
        # independent voltage sources alone at a grounded node (the interior-point start eliminates them)
        fixed = []
        if brr.size:
            terms = np.concatenate(br_terms)
            cnt = np.bincount(terms[terms >= 0], minlength=nn)
            for j, declared, (a, b) in zip(brr.tolist(), br_kind, terms.tolist()):
                if declared == "source" and (a < 0) != (b < 0):
                    node = b if a < 0 else a
                    if cnt[node] == 1:
                        fixed.append((node, j, 1.0 if b < 0 else -1.0))
        return cls(nodes=nodes, idx=ctx.index, bidx=bidx, N=N, Y=Y, u=u[keep], B=B, diodes=diodes,
                   fixed_sources=fixed)

    def factor(self, Y=None):
        """Sparse LU of ``Y`` (default: the port-open matrix); SingularCircuitError naming the nets involved."""
        Y = self.Y if Y is None else Y
        try:
            lu = spla.splu(Y.tocsc(), permc_spec="COLAMD")
        except RuntimeError:
            raise SingularCircuitError(self._singular_message(Y)) from None
        # splu may succeed on numerically singular matrices: check the pivots
        d = np.abs(lu.U.diagonal())
        if d.size and d.min() <= 1e-13 * max(d.max(), 1e-300):
            raise SingularCircuitError(self._singular_message(Y))
        return lu

    def _singular_message(self, Y) -> str:
        """Name the nets whose rows/columns take part in the null space."""
        names = self.nodes + list(self.bidx)
        try:
            if Y.shape[0] <= 800:
                _, s, vt = np.linalg.svd(Y.toarray())
                v = np.abs(vt[-1])
                worst = [names[i] for i in np.argsort(-v)[:5] if i < len(names) and v[i] > 1e-3]
                return f"singular MNA matrix (floating node or source loop); involved: {', '.join(worst)}"
        except Exception:  # pragma: no cover
            pass
        return "singular MNA matrix (floating node or source loop)"
