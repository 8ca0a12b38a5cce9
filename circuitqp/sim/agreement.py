"""Agreement of two transient results (native vs ngspice): the certificate of a waveform.

A QP answer is checked by its KKT certificate; a waveform has no such certificate, so the tool checks it against
the other engine run on the same circuit and grid. :func:`waveform_agreement` compares every net both results
hold on the first result's time grid (the second is interpolated linearly onto it where the grids differ) and
states the worst difference, where and when it occurred, and whether it is inside the tolerance

    tol(net) = abs_tol + rel_tol * (max - min of the net's waveform in the reference result),

so a 1 mV tolerance on a 1 V net and 0.1 % of the swing on a 100 V net are both met by a correct run.

    from circuitqp.sim.agreement import waveform_agreement
    ag = waveform_agreement(native, ng)          # ag.ok, ag.max_diff_v, ag.node, ag.time_s
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

#: default tolerances: 1 mV plus 0.1 % of the net's swing
ABS_TOL_V = 1e-3
REL_TOL = 1e-3


@dataclass(frozen=True)
class Agreement:
    """Result of :func:`waveform_agreement`. ``ok``: every compared net within its tolerance; ``max_diff_v`` the
    largest |a - b| (V) over nets and times, at net ``node`` and time ``time_s`` (s), whose tolerance there is
    ``tolerance_v`` (V); ``worst_ratio`` max over nets of max|a - b| / tol(net) (<= 1 when ok); ``compared`` the
    number of nets compared; ``missing`` nets of ``a`` that ``b`` does not hold (not compared); ``reason`` a line
    saying what was found."""

    ok: bool
    max_diff_v: float
    node: str | None
    time_s: float | None
    tolerance_v: float
    worst_ratio: float
    compared: int
    missing: tuple = field(default_factory=tuple)
    reason: str = ""

    def to_json(self) -> dict:
        d = asdict(self)
        d["missing"] = list(self.missing)
        return d


def waveform_agreement(a, b, abs_tol: float = ABS_TOL_V, rel_tol: float = REL_TOL, nodes=None) -> Agreement:
    """Compare the node waveforms of TransientResults ``a`` (reference grid) and ``b`` on ``a.time`` (s).

    ``nodes``: the nets to compare (default every net of ``a``; names as in ``a.nodes``); nets that ``b`` lacks are
    listed in ``missing``. Times of ``a`` outside ``b``'s time span are not compared. Raises ValueError for
    non-positive tolerances or when no net/time can be compared (an agreement of nothing is no check)."""
    if not (abs_tol > 0 and rel_tol >= 0 and np.isfinite(abs_tol) and np.isfinite(rel_tol)):
        raise ValueError(f"tolerances must be finite, abs_tol > 0 and rel_tol >= 0 (got {abs_tol}, {rel_tol})")
    ta, tb = np.asarray(a.time, float), np.asarray(b.time, float)
    if ta.size == 0 or tb.size == 0:
        raise ValueError("a result without time points cannot be compared")
    inside = (ta >= tb[0] - 1e-15 * max(1.0, abs(tb[0]))) & (ta <= tb[-1] + 1e-15 * max(1.0, abs(tb[-1])))
    if not inside.any():
        raise ValueError(f"the time grids do not overlap ({ta[0]:.3g}..{ta[-1]:.3g} s vs {tb[0]:.3g}..{tb[-1]:.3g} s)")
    same_grid = ta.shape == tb.shape and np.allclose(ta, tb, rtol=1e-12, atol=1e-18)
    bn = {str(k).lower(): v for k, v in b.nodes.items()}
    names = list(a.nodes) if nodes is None else [str(n) for n in nodes]
    missing, worst, best = [], None, (0.0, None, None, ABS_TOL_V)
    compared = 0
    for name in names:
        key = str(name).lower()
        if name not in a.nodes and key not in a.nodes:
            raise ValueError(f"net {name!r} is not in the first result")
        va = np.asarray(a.nodes[name] if name in a.nodes else a.nodes[key], float)
        if key not in bn:
            missing.append(key)
            continue
        vb = np.asarray(bn[key], float)
        vb = vb if same_grid else np.interp(ta, tb, vb)
        va_i, vb_i = va[inside], vb[inside]
        finite = np.isfinite(va_i) & np.isfinite(vb_i)
        tol = abs_tol + rel_tol * (float(np.ptp(vb_i[finite])) if finite.any() else 0.0)
        d = np.where(finite, np.abs(va_i - vb_i), np.inf)
        d[~(np.isfinite(va_i) | np.isfinite(vb_i))] = 0.0        # both non-finite in the same place: no evidence
        k = int(np.argmax(d))
        ratio = float(d[k] / tol)
        compared += 1
        if worst is None or ratio > worst:
            worst = ratio
            best = (float(d[k]), key, float(ta[inside][k]), tol)
    if compared == 0:
        raise ValueError("no net is held by both results" + (f" (missing: {', '.join(missing[:8])})" if missing else ""))
    diff, node, t, tol = best
    ok = bool(worst <= 1.0)
    reason = (f"{compared} nets agree (closest to its tolerance: {node}, {diff:.3g} V of {tol:.3g} V at "
              f"t = {t:.4g} s)" if ok else f"{node} differs by {diff:.3g} V at t = {t:.4g} s (tolerance {tol:.3g} V)")
    return Agreement(ok, diff, node, t, tol, float(worst), compared, tuple(missing), reason)
