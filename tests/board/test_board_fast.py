"""The board's fast path: per diode-state set the reduced model is affine in the rheostat conductances (the
parametric model equals a fresh reduction), rank-1 eigen-updates equal an eigendecomposition, the compiled
closed-form step equals its numpy formulas, and a flight on the fast path equals one on the exact path."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from circuitqp.board.design import mav_like_qp
from circuitqp.board.kernels import closed_form_step, secular_rank1
from circuitqp.board.model import Board, BoardConfig

FIELDS = ("A", "B", "Bd", "Oy", "Ow", "Od", "Odd")


def _qp(rng, K=4, push=None):
    return mav_like_qp(rng, BoardConfig().h_design, K, push=push)


def _close(red_a, red_b, rtol):
    for f in FIELDS:
        a, b = getattr(red_a, f), getattr(red_b, f)
        assert a.shape == b.shape
        if a.size:
            assert np.abs(a - b).max() <= rtol * max(np.abs(b).max(), 1e-300), f


def _check_mixed_codes(bd, p1, p2, sel, states):
    """Program p2's codes with the entries ``sel`` taken from p1: the reduction of ``states`` is a new parametric
    model (not a fresh reduction) and equals a fresh reduction of the circuit to 1e-12."""
    codes = p2.codes.copy()
    codes[sel] = p1.codes[sel]
    bd.apply(type(p1)(codes=codes, dac=p2.dac, kappa=p2.kappa, clamped=[], key=codes.tobytes()))
    bd.ckt.set_states(states)
    n0 = bd.counters.get("param_models", 0)
    got = bd._reduced(states)
    assert bd.counters["param_models"] == n0 + 1
    _close(got, bd.ckt.reduce(), 1e-12)


def test_parametric_reduction_equals_a_fresh_reduction():
    rng = np.random.default_rng(21)
    bd = Board(BoardConfig(), seed=3)
    h, A, b = _qp(rng)
    A2 = A.copy()
    A2[4, :3] *= 1.07                                     # the CLF row moved: its stars, NIC, cross, ground
    p1, p2 = bd.program(h, A, b), bd.program(h, A2, b)
    assert np.count_nonzero(p1.codes != p2.codes) >= 2
    ckt = bd.ckt
    bd.reset(p1)
    states = ckt.states()
    bd._reduced(states)
    bd.apply(p2)
    bd._reduced(states)
    moved = np.flatnonzero(p1.codes != p2.codes)
    for sel in (moved[::2], moved[1::2]):
        _check_mixed_codes(bd, p1, p2, sel, states)


def test_parametric_reduction_with_a_conducting_row():
    """A CBF row pushed against (its diode conducts: c and m nets tied) — the affine model still holds."""
    rng = np.random.default_rng(22)
    bd = Board(BoardConfig(), seed=4)
    h, A, b = _qp(rng, push=-8.0)
    A2 = A.copy()
    A2[0, 0] *= 1.3                                        # the active row's stars moved
    A2[4, :3] *= 0.95
    ckt = bd.ckt
    p1, p2 = bd.program(h, A, b), bd.program(h, A2, b)
    bd.reset(p1)
    states = ckt.states()
    assert states[[d.name for d in ckt.pl].index("DR0")] == 1      # the pushed row's diode conducts
    bd._reduced(states)
    bd.apply(p2)
    bd._reduced(states)
    moved = np.flatnonzero(p1.codes != p2.codes)
    assert any(bd.pot_names[i].startswith("RS0_") for i in moved)
    _check_mixed_codes(bd, p1, p2, moved[::2], states)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), scale=st.floats(1e-6, 1e-2))
def test_secular_rank1_update_is_an_eigendecomposition(seed, scale):
    """diag(lam) + p q^T V = V diag(mu) and W V = I for W = diag(1/s) Y (a law for any simple spectrum): here
    well-separated real and complex-pair spectra and perturbations of relative size ``scale``."""
    rng = np.random.default_rng(seed)
    r = 24
    nc = r // 4                                            # complex pairs
    re = -np.geomspace(1e3, 1e9, r - nc) * rng.uniform(0.9, 1.1, r - nc)
    lam = np.concatenate([re[:nc] + 0.3j * re[:nc], re[:nc] - 0.3j * re[:nc], re[nc:]]).astype(complex)
    p = (rng.standard_normal(r) + 1j * rng.standard_normal(r)) * np.sqrt(scale * np.abs(lam))
    q = (rng.standard_normal(r) + 1j * rng.standard_normal(r)) * np.sqrt(scale * np.abs(lam))
    X, Y = np.empty((r, r), complex), np.empty((r, r), complex)
    mu, s = np.empty(r, complex), np.empty(r, complex)
    status, kc = secular_rank1(lam, p, q, 60, X, Y, mu, s)
    assert status == 0 and np.isfinite(kc)
    T = np.diag(lam) + np.outer(p, q)
    nrm = np.abs(T).max()
    assert np.abs(T @ X - X * mu[None, :]).max() <= 1e-12 * nrm * np.abs(X).max()
    W = Y / s[:, None]
    assert np.abs(W @ X - np.eye(r)).max() <= 1e-9
    ev = np.linalg.eigvals(T)                      # backward stable: error ~ eps ||T|| (not eps |mu|)
    assert max(np.abs(ev - m).min() for m in mu) <= 1e-12 * nrm


@settings(max_examples=200, deadline=None)
@given(lam=st.lists(st.integers(-3, 3), min_size=2, max_size=4), data=st.data())
def test_secular_rank1_reports_degenerate_updates_and_never_raises(lam, data):
    """Small-integer spectra and perturbations (exact zeros and cancellations: coinciding poles, w_i = 0, 1 + h = 0
    — a flight on board 11 raised ZeroDivisionError in the compiled kernel): a status, never an exception. (Near a
    pole a status-0 answer can still be inaccurate: ``Board._modal_update`` checks every update's residual and
    falls back to a full eigendecomposition.)"""
    r = len(lam)
    ints = st.lists(st.integers(-2, 2), min_size=r, max_size=r)
    lam = np.asarray(lam, complex)
    p, q = np.asarray(data.draw(ints), complex), np.asarray(data.draw(ints), complex)
    X, Y = np.empty((r, r), complex), np.empty((r, r), complex)
    mu, s = np.empty(r, complex), np.empty(r, complex)
    status, kc = secular_rank1(lam, p, q, 60, X, Y, mu, s)
    assert status in (0, 1, 2, 3)
    assert (status == 0) == bool(np.isfinite(kc))


def test_closed_form_kernel_equals_the_numpy_formulas():
    rng = np.random.default_rng(23)
    r, n, m, ne, no = 7, 11, 3, 5, 2
    c_ = lambda *s: rng.standard_normal(s) + 1j * rng.standard_normal(s)
    lam = -rng.uniform(1e3, 1e6, r) + 1j * rng.uniform(-1e5, 1e5, r)
    Vinv, V, Bdm, Bm, EyV = c_(r, r), c_(r, r), c_(r, m), c_(r, m), c_(ne, r)
    yproj, xs, dw, w = rng.standard_normal((r, r)), rng.standard_normal(r), rng.standard_normal(m), \
        rng.standard_normal(m)
    Ew, tol, absO = rng.standard_normal((ne, m)), np.full(ne, 1e-9), np.abs(rng.standard_normal((no, r)))
    Oy, Ow = rng.standard_normal((n, r)), rng.standard_normal((n, m))
    T = 3e-5
    c, xi, g, x = np.empty(r, complex), np.empty(r, complex), np.empty(ne), np.empty(n)
    bad, s0 = closed_form_step(Vinv.real.copy(), Vinv.imag.copy(), yproj, xs, Bdm, dw, Bm, w, 1.0 / lam,
                               EyV.real.copy(), EyV.imag.copy(), Ew, np.abs(EyV), tol, True, absO, 1e-3, lam, T,
                               V.real.copy(), V.imag.copy(), Oy, Ow, c, xi, g, x)
    xi_ref = -(Bm @ w) / lam
    c_ref = Vinv @ (yproj @ xs) + Bdm @ dw - xi_ref
    g_ref = (EyV @ xi_ref).real + Ew @ w
    x_ref = Oy @ (V @ (xi_ref + np.exp(lam * T) * c_ref)).real + Ow @ w
    np.testing.assert_allclose(xi, xi_ref, rtol=1e-12)
    np.testing.assert_allclose(c, c_ref, rtol=1e-12, atol=1e-12 * np.abs(c_ref).max())
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12 * np.abs(g_ref).max())
    np.testing.assert_allclose(x, x_ref, rtol=1e-11, atol=1e-11 * np.abs(x_ref).max())
    assert bad == bool(np.any(g_ref - np.abs(EyV) @ np.abs(c_ref) < -tol))
    assert s0 == bool((absO @ np.abs(c_ref)).max() <= 1e-3)


def test_fast_path_steps_equal_the_exact_path():
    """A sequence of steps whose CLF row turns a little each step (a code-set miss nearly every step, 1-4 codes
    moving, as in flight): on the affine reductions and rank-1 eigen-updates the board gives the same
    unquantized readout as with a fresh reduction and eigendecomposition per code set (to 1e-9 V), and so the
    same ADC codes up to one LSB where a value sits on a code boundary."""
    rng = np.random.default_rng(24)
    h, A, b = _qp(rng)
    out = {}
    for fast in (True, False):
        bd = Board(BoardConfig(), seed=9)
        bd.parametric = bd.eigen_update = fast
        AA = A.copy()
        xs, xe = [], []
        for t in range(40):
            AA[4, :3] = A[4, :3] * (1.0 + 0.004 * t * np.array([1.0, -0.5, 0.25]))
            bb = b.copy()
            bb[4] += 0.05 * t
            r = bd.step(bd.program(h, AA, bb), 5e-4)
            assert r["stable"]
            xs.append(r["x"])
            xe.append(bd.readout_nodes(bd.x).copy())
        out[fast] = (np.array(xs), np.array(xe), dict(bd.counters))
    cnt = out[True][2]
    assert cnt["model_misses"] >= 20
    assert cnt.get("param_models", 0) >= 10 and cnt.get("eigen_updates", 0) >= 10
    assert out[False][2].get("param_models", 0) == 0 and out[False][2].get("eigen_updates", 0) == 0
    assert np.abs(out[True][1] - out[False][1]).max() <= 1e-9
    lsb_mu = BoardConfig().adc.lsb / BoardConfig().k          # one ADC LSB of z - zn in variable units
    assert np.all(np.abs(out[True][0] - out[False][0]) <= lsb_mu + 1e-12)
