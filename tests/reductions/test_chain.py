"""The whole chain: synthesize is synthesis_chain(...).apply, its readout is the composed inverse of every step, the
step-by-step inverse equals the composed map, and the ideal circuit's operating point maps to the QP optimum."""
import numpy as np
import scipy.sparse as sp
from hypothesis import assume, given, settings, strategies as st
from reductions_common import rel, small_qp

from circuitqp.errors import RangeError
from circuitqp.reductions import (AffineMap, Chain, IdentityMap, RowBalancing, RowScaling, SignSplit,
                                  UniformScale, VoltageScaling)
from circuitqp.reference import solve_reference
from circuitqp.sim.dc import solve_dc
from circuitqp.synth import synthesis_chain, synthesize


def dense(M):
    return M.toarray() if sp.issparse(M) else np.asarray(M)


@settings(max_examples=10)
@given(seed=st.integers(0, 2**31 - 1), hessian=st.sampled_from(["exact", "paper"]))
def test_chain_readout_is_the_composed_inverse(seed, hessian):
    qp = small_qp(seed)
    try:
        design = synthesize(qp, hessian=hessian)
    except RangeError:
        assume(False)
    chain = synthesis_chain(hessian)
    assert [type(r) for r in chain.reductions][3:] == [SignSplit, RowScaling, RowBalancing, VoltageScaling]
    built, inv = chain.apply(design.qp)
    composed = Chain.compose(inv)
    ro = design.netlist.readout
    assert ro.nodes == built.arr.roles().variables
    assert np.array_equal(dense(ro.matrix), dense(composed.P)) and np.array_equal(ro.offset, composed.o)
    V = np.random.default_rng(seed).normal(size=len(ro.nodes))
    assert rel(chain.invert(V, inv), composed(V)) < 1e-12                 # step by step = composed
    op = solve_dc(design.netlist, check=False, initial_on=design.dc_on)
    x = ro.apply(op.voltages)
    assert rel(x, chain.invert(np.array([op.voltages[k] for k in ro.nodes]), inv)) < 1e-12
    if hessian == "exact":
        assert rel(x, solve_reference(qp).x) < 1e-8


def test_identity_and_scale_compose_without_rounding():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(3, 4))
    m = AffineMap(P, rng.normal(size=3))
    assert m.compose(AffineMap.identity(4)) is m
    s = 0.37
    scaled = m.compose(UniformScale(4, s))
    assert np.array_equal(scaled.P, P / s) and np.array_equal(scaled.o, m.o)
    assert isinstance(AffineMap.identity(2), IdentityMap)
    for bad in (AffineMap.identity(5), UniformScale(5, s)):
        try:
            m.compose(bad)
        except ValueError as exc:
            assert "4" in str(exc) and "5" in str(exc)
        else:
            raise AssertionError("a map on the wrong number of values composed")
