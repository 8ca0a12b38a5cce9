"""Many boards in the loop: one Fig. 5 flight per board, boards drawn from one seed, in parallel on dask.

Board i of ``fly_boards(n, seed)`` has part seed ``board_seeds(n, seed)[i]`` (``numpy.random.SeedSequence(seed)``
children), independent of scheduling, so a parallel run is bit-identical to a sequential one.
"""
from __future__ import annotations

import time

import numpy as np

from circuitqp.errors import InputError


def board_seeds(n: int, seed: int) -> list:
    """Part seeds (n,) of boards 0..n-1 drawn from ``seed``."""
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise InputError(f"--boards {n!r}: must be an integer >= 1")
    return [int(s) for s in np.random.SeedSequence(int(seed)).generate_state(int(n), dtype=np.uint32)]


def fly_board(board_seed: int, duration: float = 20.0, rate_hz: float = 1000.0, sample_s: float = 5e-4,
              budget_s: float | None = None, config=None) -> dict:
    """Fly the Fig. 5 scenario for ``duration`` s at ``rate_hz`` with board ``board_seed`` in the loop
    (``analog-circuit``). ``budget_s`` (s): computation delay; default the TimingModel's hybrid budget.
    ``config``: the board design, a ``circuitqp.board.model.BoardConfig`` or a preset name of
    :data:`circuitqp.control.flight.BOARD_PRESETS` ("default" = ``BoardConfig()``, "previous", "reference");
    None = ``BoardConfig()``. Returns {board_seed, board (preset name or "custom"), sample_s, summary, mu_qp (M, 3),
    t_ctrl (M,), settling_s (M,) (NaN = not settled), pots_written (M,) (rheostats whose code changed),
    status (M,) (the backend's: optimal / infeasible = the MCU's row check failed / unstable), min_barrier,
    wall_s, cpu_s (process CPU time of the flight, board build included), build_s, counters}."""
    from circuitqp.control.backends import BoardCircuitBackend
    from circuitqp.control.flight import board_config
    from circuitqp.control.scenario import fig5_scenario, simulate
    from circuitqp.control.timing import TimingModel
    name, cfg = board_config(config)
    sc = fig5_scenario(duration=duration)
    c0, t_build = time.process_time(), time.perf_counter()
    be = BoardCircuitBackend(board_seed=board_seed, sample_s=sample_s, config=cfg)
    t_build = time.perf_counter() - t_build
    settle, pots, status = [], [], []

    class _Log:                                   # records the board's settling per step, passes results on
        name = be.name

        def solve(self, qp):
            r = be.solve(qp)
            ts = r.info.get("settling_time_s")
            settle.append(np.nan if ts is None else ts)
            pots.append(int(r.info.get("pots_written", 0)))
            status.append(str(r.info.get("status", "")))
            return r

        def describe(self):
            return be.describe()

    budget = TimingModel().check_rate(rate_hz, "analog-circuit")["total"] if budget_s is None else budget_s
    t0 = time.perf_counter()
    res = simulate(sc, rate_hz, _Log(), budget)
    return {"board_seed": int(board_seed), "board": name, "sample_s": float(sample_s), "summary": res.summary,
            "mu_qp": res.mu_qp,
            "t_ctrl": res.t_ctrl, "settling_s": np.array(settle, float), "pots_written": np.array(pots, int),
            "status": np.array(status), "min_barrier": float(np.min(res.barrier)),
            "wall_s": time.perf_counter() - t0, "build_s": t_build, "cpu_s": time.process_time() - c0,
            "counters": dict(be.board.counters)}


def fly_boards(n: int, seed: int = 0, duration: float = 20.0, rate_hz: float = 1000.0, sample_s: float = 5e-4,
               scheduler: str | None = "processes", client=None, config=None) -> list:
    """Flights of ``n`` boards (list of :func:`fly_board` dicts, board order). ``scheduler``: a dask scheduler
    name ("processes", "threads", "synchronous") or None for a plain sequential loop; ``client``: a
    ``dask.distributed.Client`` (overrides ``scheduler``); ``config``: the board design of every board
    (:func:`fly_board`)."""
    from circuitqp.control.flight import board_config
    seeds = board_seeds(n, seed)
    board_config(config)                          # a bad preset name fails here, before any flight
    if scheduler is None and client is None:
        return [fly_board(s, duration, rate_hz, sample_s, config=config) for s in seeds]
    import dask
    tasks = [dask.delayed(fly_board)(s, duration, rate_hz, sample_s, config=config) for s in seeds]
    if client is not None:
        return list(client.gather(client.compute(tasks)))
    if scheduler not in ("processes", "threads", "synchronous"):
        raise InputError(f"scheduler {scheduler!r}: use 'processes', 'threads', 'synchronous' or None")
    return list(dask.compute(*tasks, scheduler=scheduler))
