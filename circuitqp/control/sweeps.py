"""Sweeps of the Fig. 5 flight (issue item 6): collision rate and minimum barrier against loop rate and against the
analog error level, on dask.distributed. It uses the same scheduler choice as the Monte Carlo runner
(:func:`circuitqp.parallel.connect`).

    from circuitqp.control.sweeps import run_grid, plot_grid
    g = run_grid(rates=[50, 100, 200, 500, 1000, 2000], sigmas=[0, 1, 4, 10], seeds=range(5))
    plot_grid(g, "sweep.png")

Every cell (rate [Hz], sigma [% of range], seed) is one flight with the ``analog-model`` backend. ``delay`` picks the
computation delay: ``"hybrid"`` is the hybrid budget of the timing model, ``"digital"`` the 8.9 ms CVXGEN budget,
or a number [s]. A rate that the budget cannot support is recorded with ``status = "unsupported"`` and the timing
model's message; it is not flown.
Command line: ``circuitqp sweep`` (:mod:`circuitqp.cli.sweep`).
Scheduler: ``None`` starts a LocalCluster (single-threaded worker processes), ``"tcp://HOST:PORT"`` uses an
existing one, ``"inline"`` runs in this process. A ``client`` can also be passed in.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from circuitqp.errors import InputError


def fly_cell(rate_hz: float, sigma_pct: float, seed: int, duration: float | None = None, delay="hybrid",
             bias_pct: float = 0.0) -> dict:
    """One Fig. 5 flight at loop rate ``rate_hz`` [Hz] with analog error sigma ``sigma_pct`` [% of range] and noise
    ``seed``. Returns a JSON-ready record (status, collisions, min_barrier, per-phase minima, fallbacks, delay)."""
    from circuitqp.control.backends import AnalogModelBackend
    from circuitqp.control.crazyflie import accel_bounds
    from circuitqp.control.scenario import fig5_scenario, simulate
    from circuitqp.control.timing import TimingModel
    rec = {"rate_hz": float(rate_hz), "sigma_pct": float(sigma_pct), "seed": int(seed)}
    try:
        if delay in ("hybrid", "digital"):
            budget = TimingModel().check_rate(rate_hz, "analog-model" if delay == "hybrid" else "digital")["total"]
        else:
            budget = float(delay)
        sc = fig5_scenario()
        bnd = accel_bounds(sc.params)
        be = AnalogModelBackend(bnd.mu_max - bnd.mu_min, sigma_pct=sigma_pct, bias_pct=bias_pct, seed=seed)
        s = simulate(sc, rate_hz, be, budget, duration=duration).summary
    except InputError as exc:
        rec.update(status="unsupported", message=str(exc))
        return rec
    rec.update(status="ok", delay_s=s["effective_delay_s"], collisions=s["collisions"],
               collided=bool(s["collisions"] > 0), min_barrier=s["min_barrier"],
               min_barrier_by_phase=s["min_barrier_by_phase"], fallbacks=s["qp"]["fallbacks"],
               tracking_rms_m=s["tracking_rms_m"], wall_time_s=s["wall_time_s"])
    return rec


@dataclass
class GridResult:
    """Sweep records plus the tables: collision_rate and min_barrier (worst over seeds), both (len(rates),
    len(sigmas)) arrays with NaN for unsupported rates."""

    rates: list
    sigmas: list
    seeds: list
    records: list = field(default_factory=list)

    def _table(self, fn) -> np.ndarray:
        T = np.full((len(self.rates), len(self.sigmas)), np.nan)
        for i, r in enumerate(self.rates):
            for j, sg in enumerate(self.sigmas):
                cell = [x for x in self.records if x["rate_hz"] == float(r) and x["sigma_pct"] == float(sg)
                        and x["status"] == "ok"]
                if cell:
                    T[i, j] = fn(cell)
        return T

    @property
    def collision_rate(self) -> np.ndarray:
        """Fraction of seeds that collided, per (rate, sigma)."""
        return self._table(lambda c: float(np.mean([x["collided"] for x in c])))

    @property
    def min_barrier(self) -> np.ndarray:
        """Minimum of B over the flight, worst seed, per (rate, sigma)."""
        return self._table(lambda c: float(min(x["min_barrier"] for x in c)))

    def to_dict(self) -> dict:
        """JSON-ready tables and records."""
        nan2none = lambda a: [[None if np.isnan(v) else float(v) for v in row] for row in a]  # noqa: E731
        return {"rates_hz": list(map(float, self.rates)), "sigmas_pct": list(map(float, self.sigmas)),
                "seeds": list(map(int, self.seeds)), "collision_rate": nan2none(self.collision_rate),
                "min_barrier": nan2none(self.min_barrier), "records": self.records}

    def format(self) -> str:
        """Plain-text tables (rows: rates, columns: sigma)."""
        lines = []
        for name, T in (("collision rate", self.collision_rate), ("min barrier (worst seed)", self.min_barrier)):
            lines.append(f"{name}: rate [Hz] \\ sigma [%] " + " ".join(f"{s:>8g}" for s in self.sigmas))
            for r, row in zip(self.rates, T):
                lines.append(f"{r:>10g} " + " ".join("      --" if np.isnan(v) else f"{v:8.3f}" for v in row))
        return "\n".join(lines)


def run_grid(rates, sigmas, seeds=(0,), duration: float | None = None, delay="hybrid", scheduler=None,
             n_workers: int | None = None, client=None, timeout: float = 5.0) -> GridResult:
    """Fly every (rate, sigma, seed) cell on dask (see the module docstring). rates [Hz] > 0, sigmas [%] >= 0."""
    rates, sigmas, seeds = [float(r) for r in rates], [float(s) for s in sigmas], [int(s) for s in seeds]
    if not rates or not sigmas or not seeds:
        raise InputError("run_grid: rates, sigmas and seeds must be non-empty")
    if any(not (np.isfinite(r) and r > 0) for r in rates):
        raise InputError(f"run_grid: rates {rates} must be positive [Hz]")
    if any(not (np.isfinite(s) and s >= 0) for s in sigmas):
        raise InputError(f"run_grid: sigmas {sigmas} must be >= 0 [% of range]")
    cells = [(r, s, sd) for r in rates for s in sigmas for sd in seeds]
    own = None
    if client is None:
        from circuitqp.parallel import connect
        client, own = connect(scheduler, n_workers=n_workers, timeout=timeout)
    try:
        if client is None:       # "inline"
            recs = [fly_cell(r, s, sd, duration, delay) for r, s, sd in cells]
        else:
            futs = client.map(fly_cell, [c[0] for c in cells], [c[1] for c in cells], [c[2] for c in cells],
                              duration=duration, delay=delay, pure=False)
            recs = client.gather(futs)
    finally:
        if own is not None:
            client.close()
            own.close()
    return GridResult(rates=rates, sigmas=sigmas, seeds=seeds, records=list(recs))


def grid_png(g: GridResult, dpi: int = 120) -> bytes:
    """PNG bytes, two panels: collision rate and worst-seed min barrier against loop rate, one line per error
    level."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from circuitqp.fileio import figure_png
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for j, s in enumerate(g.sigmas):
        ax[0].semilogx(g.rates, g.collision_rate[:, j], "o-", label=f"sigma {s:g} %")
        ax[1].semilogx(g.rates, g.min_barrier[:, j], "o-", label=f"sigma {s:g} %")
    ax[0].set(xlabel="loop rate [Hz]", ylabel="collision rate", ylim=(-0.05, 1.05))
    ax[1].axhline(0.0, color="k", lw=0.8)
    ax[1].set(xlabel="loop rate [Hz]", ylabel="min barrier B (worst seed)")
    ax[0].legend()
    fig.tight_layout()
    return figure_png(fig, dpi=dpi)


def plot_grid(g: GridResult, path: str) -> str:
    """Write :func:`grid_png` to ``path`` (atomically); returns the path."""
    from circuitqp.fileio import atomic_write_many
    atomic_write_many({path: grid_png(g)})
    return path
