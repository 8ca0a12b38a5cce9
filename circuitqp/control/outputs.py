"""Run outputs of a MAV flight: trajectory.csv, obstacles.csv, summary.json and the plots, rendered in memory and
written atomically (:func:`circuitqp.fileio.atomic_replace_dir`: a temporary folder next to DIR replaces it only
when complete)."""
from __future__ import annotations

import io
import json

import numpy as np

from circuitqp.control.scenario import SimResult, radial_distance


def _csv(header: list, cols: np.ndarray, fmt: str = "%.6g") -> str:
    buf = io.StringIO()
    np.savetxt(buf, cols, delimiter=",", header=",".join(header), comments="", fmt=fmt)
    return buf.getvalue()


def trajectory_csv(res: SimResult, every: int = 1) -> str:
    """Columns t,x,y,z,vx,vy,vz,qw,qx,qy,qz,x_ref,y_ref,z_ref,b_min (SI units), every ``every``-th tick."""
    s = slice(None, None, every)
    cols = np.column_stack([res.t[s], res.x[s, 0:10], res.ref[s, 0:3], res.barrier[s].min(axis=1)])
    return _csv(["t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "x_ref", "y_ref", "z_ref", "b_min"],
                cols, fmt="%.9g")


def obstacles_csv(res: SimResult, every: int = 1) -> str:
    """Columns t,k,cx,cy,cz,a,b,c,D,B — one row per obstacle per sample; B = sum(((r - c)/axis)^2) - D^2."""
    OB = res.scenario.obstacles
    nk = OB.shape[0]
    t = res.t[::every]
    n = t.size
    cen = res.obst[::every, :, 0:3].reshape(n * nk, 3)
    tt = np.repeat(t, nk)
    kk = np.tile(np.arange(nk), n)
    ax = np.tile(OB[:, 8:12], (n, 1))
    B = res.barrier[::every].reshape(n * nk)
    cols = np.column_stack([tt, kk, cen, ax, B])
    return _csv(["t", "k", "cx", "cy", "cz", "a", "b", "c", "D", "B"], cols, fmt="%.9g")


def _ellipsoid(ax, centre, axes, D, color, alpha=0.25):
    u = np.linspace(0, 2 * np.pi, 24)
    v = np.linspace(0, np.pi, 12)
    X = centre[0] + D * axes[0] * np.outer(np.cos(u), np.sin(v))
    Y = centre[1] + D * axes[1] * np.outer(np.sin(u), np.sin(v))
    Z = centre[2] + D * axes[2] * np.outer(np.ones_like(u), np.cos(v))
    ax.plot_surface(X, Y, Z, color=color, alpha=alpha, linewidth=0)


def closest_approaches(res: SimResult, n: int = 2, min_separation_s: float = 1.0) -> list[int]:
    """Tick indices of the n deepest minima of min_k B, at least min_separation_s apart."""
    bmin = res.barrier.min(axis=1)
    order = np.argsort(bmin)
    picked = []
    for i in order:
        if all(abs(res.t[i] - res.t[j]) >= min_separation_s for j in picked):
            picked.append(int(i))
        if len(picked) == n:
            break
    return sorted(picked)


def plot_path(res: SimResult, path: str, title: str = "") -> None:
    """Write :func:`path_png` to ``path`` (atomically)."""
    from circuitqp.fileio import atomic_write_many
    atomic_write_many({path: path_png(res, title)})


def path_png(res: SimResult, title: str = "") -> bytes:
    """PNG bytes: 3-D flight path and reference with the obstacles drawn at the two closest approaches."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    OB = res.scenario.obstacles
    fig = plt.figure(figsize=(6.5, 6.5))
    ax = fig.add_subplot(111, projection="3d")
    ax.plot(res.ref[:, 0], res.ref[:, 1], res.ref[:, 2], color="green", lw=1.0, label="reference")
    ax.plot(res.x[:, 0], res.x[:, 1], res.x[:, 2], color="black", lw=1.2, label="flight path")
    colors = ("tab:orange", "tab:red")
    for c, i in zip(colors, closest_approaches(res)):
        for k in range(OB.shape[0]):
            _ellipsoid(ax, res.obst[i, k, 0:3], OB[k, 8:11], OB[k, 11], c)
        ax.scatter(*res.x[i, 0:3], color=c, s=20, label=f"t = {res.t[i]:.2f} s, B_min = {res.barrier[i].min():.3g}")
    bad = res.barrier.min(axis=1) < 0
    if bad.any():
        ax.scatter(res.x[bad, 0], res.x[bad, 1], res.x[bad, 2], color="red", s=3, label="inside an obstacle")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    lim = 0.5
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    from circuitqp.fileio import figure_png
    return figure_png(fig, dpi=110)


def distance_series(res: SimResult) -> np.ndarray:
    """Distance [m] to the closest obstacle surface (radial, negative inside) at every tick."""
    OB = res.scenario.obstacles
    return radial_distance(res.x[:, None, 0:3], res.obst[:, :, 0:3], OB[None, :, 8:11], OB[None, :, 11]).min(axis=1)


def plot_distance(results: list, labels: list, path: str) -> None:
    """Write :func:`distance_png` to ``path`` (atomically)."""
    from circuitqp.fileio import atomic_write_many
    atomic_write_many({path: distance_png(results, labels)})


def distance_png(results: list, labels: list) -> bytes:
    """PNG bytes: distance to the closest obstacle over time for one or more flights (Fig. 5c)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for res, lab in zip(results, labels):
        a1.plot(res.t, distance_series(res), lw=1, label=lab)
        a2.plot(res.t, res.barrier.min(axis=1), lw=1, label=lab)
    for a in (a1, a2):
        a.axhline(0.0, color="k", lw=0.8)
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    a1.set_ylabel("distance to closest\nobstacle [m]")
    a2.set_ylabel("min_k B_k [-]")
    a2.set_xlabel("t [s]")
    a2.set_yscale("symlog", linthresh=0.05)
    fig.tight_layout()
    from circuitqp.fileio import figure_png
    return figure_png(fig, dpi=110)


def write_outputs(res: SimResult, outdir: str, summary: dict, title: str = "", every: int = 1,
                  compare: list | None = None) -> list[str]:
    """Write DIR/trajectory.csv, obstacles.csv, summary.json, path3d.png, distance.png atomically.
    ``compare``: extra (SimResult, label) pairs drawn in distance.png. Returns the written file names."""
    from circuitqp.fileio import atomic_replace_dir
    runs = [(res, title or "this run")] + list(compare or [])
    files = {"trajectory.csv": trajectory_csv(res, every), "obstacles.csv": obstacles_csv(res, every),
             "summary.json": json.dumps(summary, indent=2, default=_jsonable) + "\n",
             "path3d.png": path_png(res, title),
             "distance.png": distance_png([r for r, _ in runs], [lab for _, lab in runs])}
    return atomic_replace_dir(outdir, files)


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
