"""Small-signal stability: linearize at the operating point, compute the finite generalized eigenvalues of the
pencil (G, C) for the active diode set (the eigenvalues of the reduced y' = A y, see circuitqp.sim.mna), and name
the dominant unstable mode and the nets that take part most (largest components of its eigenvector, mapped to
node voltages). Circuits of index >= 2 (``HigherIndexError`` from the reduction) are analysed on the pencil
itself: the finite generalized eigenvalues of -G v = s C v (dense QZ).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from circuitqp.errors import UnstableCircuitError
from circuitqp.sim.mna import Circuit, HigherIndexError, reduce_descriptor


@dataclass
class Verdict:
    """Eigenvalues (1/s, complex, sorted by real part, largest first) of one diode-state set and its modes."""

    stable: bool
    eigenvalues: np.ndarray
    modes: list = field(default_factory=list)       # dicts, unstable first
    states: dict = field(default_factory=dict)
    dynamic_order: int = 0
    threshold: float = 0.0
    method: str = "dense"     # "dense" (all eigenvalues), "pencil" (dense QZ), "sparse" (shift-invert, partial)

    def unstable_modes(self) -> list:
        return [m for m in self.modes if m["unstable"]]

    def dominant(self) -> dict | None:
        return self.modes[0] if self.modes else None

    def summary(self) -> str:
        if not self.modes:
            return "no dynamic modes (purely resistive circuit)"
        d = self.modes[0]
        kind = "unstable" if d["unstable"] else "slowest"
        osc = f", {d['frequency_hz']:.4g} Hz" if d["frequency_hz"] else ""
        return (f"{'UNSTABLE' if not self.stable else 'stable'}: {kind} mode s = {d['re']:.4g}"
                f"{d['im']:+.4g}j 1/s{osc}; nets {', '.join(d['nets'])}")

    def raise_if_unstable(self):
        if not self.stable:
            raise UnstableCircuitError(self.summary(), modes=self.unstable_modes())

    def to_json(self) -> dict:
        return {"stable": self.stable, "dynamic_order": self.dynamic_order, "modes": self.modes,
                "states": self.states}


def _mode(lam, v_nodes, names, unstable, top):
    mag = np.abs(v_nodes)
    tot = mag.max(initial=0.0)
    order = np.argsort(-mag)[:top]
    nets = [names[i] for i in order if tot > 0 and mag[i] >= 0.05 * tot]
    return {"re": float(lam.real), "im": float(abs(lam.imag)), "unstable": bool(unstable),
            "growth_rate_1_per_s": float(lam.real), "frequency_hz": float(abs(lam.imag) / (2 * np.pi)),
            "time_constant_s": float(1.0 / abs(lam.real)) if lam.real != 0 else None,
            "nets": nets, "weights": [float(mag[names.index(n)] / tot) for n in nets]}


def analyze(ckt: Circuit, states=None, x_op=None, top: int = 6, max_modes: int = 8, rel_tol: float = 1e-10,
            abs_tol: float = 1.0) -> Verdict:
    """Verdict for the diode-state set ``states`` (default: current). Smooth nonlinear devices are linearized at
    ``x_op`` (default: the DC operating point). A mode is unstable when Re(s) > max(rel_tol*max|s|, abs_tol)
    (1/s): the eigenvalue rounding level of the fastest modes, or a growth slower than e per second."""
    if states is not None:
        ckt.set_states(states)
    G, C = ckt.G, ckt.C
    if ckt.nl:
        if x_op is None:
            from circuitqp.sim.op import operating_point
            x_op = operating_point(ckt)
        _, J = ckt.nonlinear(x_op)
        G = G + J
        if getattr(ckt, "qd", None):
            C = C + ckt.charge(x_op)[1]        # junction (depletion + diffusion) capacitance at the operating point
    st = {d.name: int(d.state) for d in ckt.pl}
    if ckt.N > SPARSE_MIN_UNKNOWNS:
        return _analyze_sparse(ckt, G, st, top, max_modes, rel_tol, abs_tol, C=C)
    try:
        red = reduce_descriptor(ckt, G, C)
    except HigherIndexError:
        return _analyze_pencil(ckt, G, st, top, max_modes, rel_tol, abs_tol, C=C)
    if red.r == 0:
        return Verdict(True, np.zeros(0, complex), [], st, 0, 0.0)
    # the engine's modal form of the same reduction (same matrix object: reduce_descriptor's memo) when it has one
    lam, V = red.info.get("eig") or np.linalg.eig(red.A)
    order = np.argsort(-lam.real)
    lam, V = lam[order], V[:, order]
    thr = max(rel_tol * np.abs(lam).max(), abs_tol)
    unstable = lam.real > thr
    names = ckt.names
    nn = ckt.n_nets
    modes, seen = [], 0
    for k in range(lam.size):
        if lam[k].imag < 0 and np.any(np.isclose(lam[:k], np.conj(lam[k]))):
            continue   # report a complex pair once
        if seen >= max_modes and not unstable[k]:
            break
        vn = red.Oy[:nn] @ V[:, k]
        modes.append(_mode(lam[k], vn, names[:nn], unstable[k], top))
        seen += 1
    return Verdict(not unstable.any(), lam, modes, st, red.r, thr)


def _analyze_pencil(ckt, G, st, top, max_modes, rel_tol, abs_tol, max_unknowns: int = 3000, C=None) -> Verdict:
    """Verdict from the finite generalized eigenvalues of -G v = s C v (any index; dense, N <= max_unknowns)."""
    import scipy.linalg as sla
    from circuitqp.errors import SimulationError
    if ckt.N > max_unknowns:
        raise SimulationError(f"stability of an index-2 circuit with {ckt.N} unknowns: the dense pencil "
                              f"eigenproblem is limited to {max_unknowns}")
    Gd = G.toarray() if hasattr(G, "toarray") else np.asarray(G)
    Cd = (ckt.C if C is None else C).toarray()
    (alpha, beta), V = sla.eig(-Gd, Cd, homogeneous_eigvals=True)
    fin = np.abs(beta) > 1e-12 * np.maximum(np.abs(alpha), 1e-300)
    cs = np.abs(Cd).max(initial=0.0)
    gs = np.abs(Gd).max(initial=0.0)
    # |s| beyond 1e10 times the largest G/C ratio is the rounding image of an infinite eigenvalue
    fin &= np.abs(alpha) < 1e10 * (gs / max(cs, 1e-300)) * np.abs(beta)
    lam = alpha[fin] / beta[fin]
    V = V[:, fin]
    if lam.size == 0:
        return Verdict(True, np.zeros(0, complex), [], st, 0, 0.0)
    order = np.argsort(-lam.real)
    lam, V = lam[order], V[:, order]
    thr = max(rel_tol * np.abs(lam).max(), abs_tol)
    unstable = lam.real > thr
    names, nn = ckt.names, ckt.n_nets
    modes, seen = [], 0
    for k in range(lam.size):
        if lam[k].imag < 0 and np.any(np.isclose(lam[:k], np.conj(lam[k]))):
            continue
        if seen >= max_modes and not unstable[k]:
            break
        modes.append(_mode(lam[k], V[:nn, k], names[:nn], unstable[k], top))
        seen += 1
    return Verdict(not unstable.any(), lam, modes, st, int(lam.size), thr)


SPARSE_MIN_UNKNOWNS = 1500   # above this many MNA unknowns the verdict uses sparse shift-invert Arnoldi
SHIFTS = (0.0, 1e4, 1e6, 1e8)    # 1/s (real shifts: complex ones cost 20-60x more per solve here)
MAX_RESTARTS = 30           # ARPACK restarts per shift
FIRST_RESTARTS = 10         # a shift with no converged eigenvalue after this many restarts is dropped (see below)


def _analyze_sparse(ckt, G, st, top, max_modes, rel_tol, abs_tol, k: int = 6, shifts=SHIFTS, C=None,
                    first_restarts: int | None = FIRST_RESTARTS) -> Verdict:
    """Verdict from the eigenvalues of the pencil -G v = s C v nearest to each shift sigma (shift-invert Arnoldi
    on (G + sigma C)^-1 C, whose eigenvalue theta gives s = sigma - 1/theta; one sparse LU per shift). Partial
    by construction: a mode far from every shift can be missed, which is why the transient also checks the
    waveform for divergence. ``dynamic_order`` is the number of distinct eigenvalues found.

    Each shift first runs ``first_restarts`` ARPACK restarts: converged there, the result is the one of a
    ``MAX_RESTARTS`` run (the iteration is deterministic, the budget only truncates it); some eigenvalues
    converged, the shift is rerun with the full budget (same start vector, so the same result as before); none
    converged, the shift is dropped. On stable arrays the positive shifts converge nothing in all 30 restarts
    (every mode lies in a dense cluster far from them; 1,000-variable array: ~750 solves per shift for no
    eigenvalue, 55-60 % of the transient's time), so this is where the budget goes; ``first_restarts=None``
    runs every shift with the full budget."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    N = ckt.N
    C = sp.csc_matrix(ckt.C if C is None else C)
    Gc = sp.csc_matrix(G)
    lams, vecs = [], []
    for sigma in shifts:
        try:
            lu = spla.splu((Gc + sigma * C).astype(complex if isinstance(sigma, complex) else float).tocsc())
        except RuntimeError:
            continue
        dt = complex if isinstance(sigma, complex) else float
        op = spla.LinearOperator((N, N), matvec=lambda v, lu=lu: lu.solve(np.asarray(C @ v, dtype=dt)),
                                 dtype=dt)
        def run(restarts, op=op, dt=dt):
            return spla.eigs(op, k=min(k, N - 2), which="LM", tol=1e-8, maxiter=restarts,
                             ncv=min(N - 1, max(4 * k, 30)), v0=np.ones(N, dtype=dt))
        try:
            try:
                th, V = run(first_restarts or MAX_RESTARTS)
            except spla.ArpackNoConvergence as exc:
                if first_restarts is None or first_restarts >= MAX_RESTARTS:
                    raise
                if exc.eigenvalues.size == 0:
                    continue                             # nothing converges near this shift
                th, V = run(MAX_RESTARTS)
        except spla.ArpackNoConvergence as exc:
            th, V = exc.eigenvalues, exc.eigenvectors
        except (ValueError, RuntimeError):
            continue
        ok = np.abs(th) > 1e-300
        for t_, v_ in zip(th[ok], V[:, ok].T):
            lams.append(sigma - 1.0 / t_)
            vecs.append(v_)
    if not lams:
        return Verdict(True, np.zeros(0, complex), [], st, 0, 0.0, "sparse")
    lam = np.array(lams, complex)
    # infinite eigenvalues (algebraic part) show up as huge |s|; distinct values only
    keep, seen = [], []
    scale = max(np.abs(ckt.G).max() / max(np.abs(C).max(), 1e-300), 1.0)
    for i in np.argsort(-lam.real):
        if abs(lam[i]) > 1e10 * scale:
            continue
        if any(abs(lam[i] - s_) <= 1e-6 * max(abs(s_), 1.0) for s_ in seen):
            continue
        seen.append(lam[i])
        keep.append(i)
    lam = lam[keep]
    thr = max(rel_tol * np.abs(lam).max(initial=0.0), abs_tol)
    unstable = lam.real > thr
    names, nn = ckt.names, ckt.n_nets
    modes, cnt = [], 0
    for j, i in enumerate(keep):
        if lam[j].imag < 0 and np.any(np.isclose(lam[:j], np.conj(lam[j]))):
            continue
        if cnt >= max_modes and not unstable[j]:
            break
        modes.append(_mode(lam[j], vecs[i][:nn], names[:nn], unstable[j], top))
        cnt += 1
    return Verdict(not unstable.any(), lam, modes, st, int(lam.size), thr, "sparse")


def analyze_netlist(netlist, diode: str = "auto", **kw) -> Verdict:
    """Verdict of ``netlist`` at its DC operating point (diode states from the operating point)."""
    from circuitqp.sim.op import operating_point
    ckt = Circuit(netlist, diode=diode)
    x = operating_point(ckt)
    return analyze(ckt, x_op=x, **kw)
