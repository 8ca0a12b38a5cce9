"""Laws for the large-array paths of the realization and the operating point (issue 11, engine scale).

Each fast path is checked against the plain computation it replaces: the indexed port capacitances against the
one-port scan, the blocked driving-point solves of ``nic_headroom`` against a dense inverse, the vectorized
low-rank single-flip DC against the per-device one, the operating point started from the ideal array's diode
states (``meta["op_hint"]``) against the one found without that hint, the integrator's amortized refactorization
against its Woodbury solve, and the staged Arnoldi budget of the sparse stability verdict against the full one.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from hypothesis import given, settings, strategies as st

from circuitqp import testing
from circuitqp.netlist.ir import GROUND
from circuitqp.realize import (REFERENCE, Parasitics, _driving_point, nic_headroom, port_capacitance,
                               port_capacitances, realize)
from circuitqp.sim import op
from circuitqp.sim.mna import Circuit
from circuitqp.synth import synthesize

REF_KW = {k: REFERENCE[k] for k in ("nic_comp", "nic_margin", "nic_min_headroom")}
PAR = Parasitics(c_variable=REFERENCE["c_variable"], c_row=REFERENCE["c_row"], c_nic=REFERENCE["c_nic"])


@pytest.fixture(scope="module")
def mpc100():
    """The 100-variable MPC array (1,640 ideal diodes once realized: above op.BLOCK_PIVOT_MIN)."""
    qp = testing.mpc_qp(6, 4, 10)
    design = synthesize(qp)
    return qp, design, realize(design.netlist, "opamp", parasitics=PAR, **REF_KW)


def _partners(nl):
    out = {}
    for c in nl.components:
        if c.role == "diode" and c.kind == "D":
            out.setdefault(c.nodes[0], []).append(c.nodes[1])
            out.setdefault(c.nodes[1], []).append(c.nodes[0])
    return out


def test_indexed_port_capacitances_equal_the_one_port_scan(mpc100):
    nl = mpc100[2]
    partner = _partners(nl)
    ports = [(c.nodes[0], tuple(partner.get(c.nodes[0], ()))) for c in nl.components if c.role == "nic"
             and c.kind == "C"]
    assert len(ports) > 100
    batch = port_capacitances(nl, ports)
    for (p, through), cb in zip(ports, batch):
        nets = {p, *through} - {GROUND}
        scan = 0.0
        for c in nl.components:              # the definition, written out
            if c.kind == "C" and c.role != "nic" and ((c.nodes[0] in nets) != (c.nodes[1] in nets)):
                scan += float(c.value)
        assert cb == scan                    # same terms summed in the same order
        assert port_capacitance(nl, p, through) == cb


def test_auto_compensation_was_sized_from_the_port_capacitance(mpc100):
    nl = mpc100[2]
    partner = _partners(nl)
    sizes = nl.meta["realization"]["nic_comp_z"]
    zs = [c for c in nl.components if c.role == "nic" and c.kind == "C"]
    assert len(zs) == len(sizes)
    for c in zs[:50]:
        cp = port_capacitance(nl, c.nodes[0], tuple(partner.get(c.nodes[0], ())))
        assert c.meta["port_capacitance"] == cp
        assert sizes[c.meta["row"]] == c.value


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), blk=st.integers(1, 9), n=st.integers(3, 30))
def test_blocked_driving_point_solves_equal_a_dense_inverse(seed, blk, n):
    """z_k = e_k' M^-1 e_k, e_k = unit(a_k) - unit(b_k), ground = -1, for any block size."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n)) + n * np.eye(n)
    import scipy.sparse as sp
    lu = spla.splu(sp.csc_matrix(M))
    k = int(rng.integers(1, 3 * n))
    ia = rng.integers(-1, n, k)
    ib = rng.integers(-1, n, k)
    z = _driving_point(lu, n, ia, ib, blk)
    Mi = np.linalg.inv(M)
    for j in range(k):
        e = np.zeros(n)
        if ia[j] >= 0:
            e[ia[j]] += 1.0
        if ib[j] >= 0:
            e[ib[j]] -= 1.0
        assert z[j] == pytest.approx(e @ Mi @ e, rel=1e-9, abs=1e-12)


def test_nic_headroom_equals_the_definition(mav_design):
    """1 - G_ext/g with G_ext the port conductance of the rest (dense inverse of the DC matrix, Sherman-Morrison)."""
    nl = mav_design.netlist
    h = nic_headroom(nl)
    ckt = Circuit(nl)
    op.operating_point(ckt)
    Gi = np.linalg.inv(ckt.G.toarray())
    idx = {n: i for i, n in enumerate(ckt.names[:ckt.n_nets])}
    negres = [c for c in nl.components if c.role == "negres" and c.kind == "G"]
    assert len(negres) == len(h) > 0
    for c in negres:
        e = np.zeros(ckt.N)
        a, b = c.nodes[0], c.nodes[1]
        if a != GROUND:
            e[idx[a]] += 1.0
        if b != GROUND:
            e[idx[b]] -= 1.0
        z = e @ Gi @ e
        g = -c.value
        assert h[c.meta.get("row", c.name)] == pytest.approx(1.0 - (1.0 + g * z) / z / g, rel=1e-9, abs=1e-12)


def test_realization_records_the_ideal_diode_states(mpc100):
    qp, design, nl = mpc100
    ideal = Circuit(design.netlist)
    op.operating_point(ideal)
    on = {d.name for d in ideal.pl if d.state == 1}
    assert on                                 # the case has active rows
    assert set(nl.meta["op_hint"]) == on
    assert all(v == 1 for v in nl.meta["op_hint"].values())


def test_operating_point_from_the_hint_equals_the_one_without(mpc100):
    nl = mpc100[2]
    a = Circuit(nl)
    assert len(a.pl) > op.BLOCK_PIVOT_MIN
    xa = op.operating_point(a)
    bare = nl.copy()
    del bare.meta["op_hint"]
    b = Circuit(bare)
    xb = op.operating_point(b)
    assert a.states() == b.states()
    assert np.abs(xa - xb).max() <= 1e-9 * max(1.0, np.abs(xb).max())
    # a consistent state set: every switching function within its tolerance at the solution
    from circuitqp.sim.events import _event_rows, _event_tols, _scales
    g = _event_rows(a) @ xa
    assert np.all(g >= -_event_tols(a, *_scales(a, xa)))


def test_sparse_single_flips_equal_the_per_device_rule(mpc100):
    """The vectorized low-rank greedy follows the same flips as the per-device one from hints with a few wrong
    row diodes: the same outcome (both give up, or the same states and x)."""
    nl = mpc100[2]
    ref = Circuit(nl)
    op.operating_point(ref)
    good = np.array(ref.states())
    rows = [k for k, d in enumerate(ref.pl) if d.name.upper().startswith("DR")]
    u = ref.u(0.0)
    solved = 0
    for seed in range(3):
        wrong = good.copy()
        wrong[np.random.default_rng(seed).choice(rows, 4, replace=False)] ^= 1
        fast, slow = Circuit(nl), Circuit(nl)
        x_fast = op._op_greedy_sparse(fast, u, list(wrong))
        x_slow = op._op_greedy_loop(slow, u, list(wrong))
        assert (x_fast is None) == (x_slow is None)
        if x_slow is None:
            continue
        solved += 1
        assert fast.states() == slow.states() == ref.states()
        assert np.abs(x_fast - x_slow).max() <= 1e-9 * max(1.0, np.abs(x_slow).max())
    assert solved >= 2


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), flips=st.integers(1, 6), uses=st.integers(1, 4))
def test_amortized_refactor_equals_the_woodbury_solve(seed, flips, uses):
    """Law: refactoring an entry at the present states once the Woodbury work exceeds a factorization (the
    integrator's per-step work then does not grow with the rank) gives the same solutions as the update."""
    from circuitqp.netlist.ir import Component as K, Netlist
    from circuitqp.sim.integrator import FactorCache
    rng = np.random.default_rng(seed)
    comps = [K("V", "V1", ("n0", "0"), 1.0)]
    for i in range(8):
        comps.append(K("R", f"R{i}", (f"n{i}", f"n{i + 1}"), float(rng.uniform(100, 1e4))))
        comps.append(K("C", f"C{i}", (f"n{i + 1}", "0"), float(rng.uniform(1e-12, 1e-9))))
        comps.append(K("D", f"D{i}", (f"n{i + 1}", "0"), model="DI"))
        comps.append(K("R", f"RG{i}", (f"n{i + 1}", "0"), float(rng.uniform(1e3, 1e5))))
    nl = Netlist(title="ladder", components=comps, models={"DI": ("D", {"N": 1e-6})})
    states = np.zeros(8, int)
    states[rng.choice(8, size=flips, replace=False)] = 1
    alpha = 1e9
    bs = [rng.standard_normal(len(Circuit(nl, diode="ideal").names)) for _ in range(uses)]
    out = {}
    for work in (0.0, np.inf):
        ckt = Circuit(nl, diode="ideal")
        fc = FactorCache(ckt, refactor_work=work)
        fc.solve(alpha, bs[0])                          # base: all off
        ckt.set_states(states)
        out[work] = [fc.solve(alpha, b) for b in bs], dict(fc.counters)
    (xr, cr), (xw, cw) = out[0.0], out[np.inf]
    assert cr["woodbury_refactors"] == 1 and cr["factorizations"] == 2
    assert cw["woodbury_refactors"] == 0 and cw["factorizations"] == 1 and cw["woodbury_solves"] == uses
    for a, b in zip(xr, xw):
        assert np.allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())


@pytest.mark.parametrize("excess", [None, -0.5])
def test_staged_arnoldi_budget_gives_the_full_budget_verdict(mpc100, excess):
    """Law: running each shift first with FIRST_RESTARTS restarts (dropping a shift where nothing converged,
    rerunning with the full budget where some did) gives the verdict of the full budget: same eigenvalues and
    modes, on the stable array and on an under-compensated (unstable) realization of it."""
    from circuitqp.sim import stability
    qp, design, nl = mpc100
    if excess is not None:
        nl = realize(design.netlist, "opamp", parasitics=PAR, nic_comp="auto", nic_comp_excess=excess,
                     nic_margin=REFERENCE["nic_margin"], nic_min_headroom=REFERENCE["nic_min_headroom"])
    ckt = Circuit(nl)
    op.operating_point(ckt)
    assert ckt.N > stability.SPARSE_MIN_UNKNOWNS
    st_ = {d.name: int(d.state) for d in ckt.pl}
    full = stability._analyze_sparse(ckt, ckt.G, st_, 6, 8, 1e-10, 1.0, first_restarts=None)
    staged = stability._analyze_sparse(ckt, ckt.G, st_, 6, 8, 1e-10, 1.0)
    assert full.eigenvalues.size > 0
    assert np.array_equal(staged.eigenvalues, full.eigenvalues)
    assert staged.modes == full.modes and staged.stable == full.stable
    assert full.stable == (excess is None)
