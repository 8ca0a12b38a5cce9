"""Board presets: ``BoardConfig.reference()`` is the REFERENCE design of ``circuitqp.board.design``, the defaults (the
board that flies today) are ``BoardConfig.previous()``; the dynamic rows' NICs are compensated for their
rheostat ratio."""
import numpy as np
import pytest

from circuitqp.board.design import board_config, mav_like_qp
from circuitqp.board.model import Board, BoardConfig, BoardError, board_template, realize_board
from circuitqp.realize import PREVIOUS_REFERENCE, REFERENCE, AutoComp


def _values(nl):
    return {c.name: (c.kind, c.nodes, c.value) for c in nl.components}


def test_reference_preset_is_the_reference_design():
    cfg = BoardConfig.reference()
    ref = board_config()
    assert cfg.part == ref.part == REFERENCE["part"]
    assert (cfg.r_box, cfg.r_mirror, cfg.nic_margin_mirror) == (ref.r_box, ref.r_mirror, ref.nic_margin_mirror)
    assert cfg.comp == ref.comp and isinstance(cfg.comp, AutoComp)
    assert cfg.comp.digipot_ratio == cfg.nic_ratio_dyn
    assert _values(realize_board(cfg)) == _values(realize_board(ref))
    assert BoardConfig.reference(tol=0.02).tol == 0.02


def test_defaults_are_the_reference_board_and_previous_differs():
    ref, prev = BoardConfig.reference(), BoardConfig.previous()
    assert ref == BoardConfig() and prev == board_config(PREVIOUS_REFERENCE)
    assert prev.part == PREVIOUS_REFERENCE["part"] and prev.comp == PREVIOUS_REFERENCE["nic_comp"]
    nl = realize_board(prev)
    assert "nic_comp_z" not in nl.meta["realization"]                 # 1 nF across R2, no C_Z
    assert "nic_comp_z" in realize_board(ref).meta["realization"]
    assert _values(nl) != _values(realize_board(ref))


def test_dynamic_rows_are_compensated_for_their_rheostat_ratio():
    """A plain "auto" board sizes the dynamic rows' C_Z for R1/R2 = nic_ratio_dyn (the template's GN metadata),
    the same as the AutoComp with digipot_ratio."""
    cfg = BoardConfig(nic_ratio_dyn=0.5)
    gn = [c for c in board_template(cfg).components if c.role == "negres" and c.meta.get("digipot")]
    assert len(gn) == cfg.n_dyn and all(c.meta["nic_ratio"] == 0.5 for c in gn)
    plain = realize_board(BoardConfig(nic_ratio_dyn=0.5, nic_comp="auto"))
    given = realize_board(BoardConfig(nic_ratio_dyn=0.5, nic_comp=AutoComp(digipot_ratio=0.5)))
    zp, zg = plain.meta["realization"]["nic_comp_z"], given.meta["realization"]["nic_comp_z"]
    assert zp.keys() == zg.keys()
    for row in zp:
        assert zp[row] == pytest.approx(zg[row], rel=1e-12)
    cp = plain["CN0_Z"].meta["port_capacitance"]
    assert zp[0] * 0.5 == pytest.approx((1 + AutoComp().excess) * max(cp, AutoComp().floor), rel=1e-12)


@pytest.mark.parametrize("kw", [dict(nic_comp="fast"), dict(nic_comp=-1e-9), dict(nic_margin_mirror=0.7)])
def test_bad_compensation_or_margin_is_refused(kw):
    with pytest.raises(BoardError):
        BoardConfig(**kw)


def test_reference_board_general_engine_takes_a_diode_switching_step():
    """The step of tests/board/test_board.py::test_closed_form_event_path_equals_the_event_driven_engine (a CBF
    row becomes active, then inactive) on the REFERENCE board, by the event-driven engine alone (fast=False).
    It used to end in "no consistent switch state at t = 0 (cycling among DUN0_WL, DR11)": DR11 has no
    consistent state at the slope level there, and ``ExactEngine.consistent`` now takes the least-violation set
    (tests/sim/test_consistent_state.py)."""
    rng = np.random.default_rng(5)
    K = 4
    h, A, b = mav_like_qp(rng, BoardConfig().h_design, K, push=None)
    b_act = b.copy()
    b_act[0] = -8.0
    bd = Board(BoardConfig.reference(), seed=13, fast=False)
    bd.reset(bd.program(h, A, b))
    for bb in (b_act, b):
        r = bd.step(bd.program(h, A, bb), 100e-6, settle_stop=False)
        assert r["stable"], r.get("message")


def test_a_window_the_event_driven_engine_gives_up_runs_on_the_stiff_integrator(monkeypatch):
    """When the event-driven engine raises (a flight of reference board 2 once hit "switching does not advance
    (Zeno/chattering)"), the window runs on the stiff integrator instead of restarting the board from DC: the
    same two diode-switching steps as above, every window forced onto the integrator, give the event-driven
    answers to the integrator's tolerance, stable, with no DC restart."""
    from circuitqp.errors import SimulationError
    rng = np.random.default_rng(5)
    h, A, b = mav_like_qp(rng, BoardConfig().h_design, 4, push=None)
    b_act = b.copy()
    b_act[0] = -8.0
    boards = [Board(BoardConfig.reference(), seed=13, fast=False) for _ in range(2)]
    for bd in boards:
        bd.reset(bd.program(h, A, b))
    forced = boards[1]
    eng_cls = type(forced._engine(forced.program(h, A, b).key))

    def give_up(self, *a, **k):
        if self.board_forced:
            raise SimulationError("switching does not advance (forced by the test)")
        return orig_run(self, *a, **k)

    orig_run = eng_cls.run
    monkeypatch.setattr(eng_cls, "board_forced", False, raising=False)
    monkeypatch.setattr(eng_cls, "run", give_up)
    for bb in (b_act, b):
        ra = boards[0].step(boards[0].program(h, A, bb), 100e-6, settle_stop=False)
        monkeypatch.setattr(eng_cls, "board_forced", True, raising=False)
        rb = forced.step(forced.program(h, A, bb), 100e-6, settle_stop=False)
        monkeypatch.setattr(eng_cls, "board_forced", False, raising=False)
        assert ra["stable"] and rb["stable"], rb.get("message")
        scale = max(1.0, np.abs(ra["x_exact"]).max())
        assert np.abs(rb["x_exact"] - ra["x_exact"]).max() < 1e-4 * scale
    assert forced.counters.get("integrator_windows", 0) >= 2
    assert forced.counters.get("sim_failed", 0) == 0
