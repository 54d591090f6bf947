"""Diagnostic figures of a converted trial (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.io.atomic import atomic_path

__all__ = ["plot_residuals"]

#: Time buckets of a long trial's lines: the figure is ~1000 px wide, so every bucket
#: keeps its minimum and maximum (peaks survive) and at most 2 x 2000 points are drawn.
PLOT_BUCKETS = 2000


def _envelope(t: np.ndarray, y: np.ndarray, n: int = PLOT_BUCKETS):
    """(t, y) decimated to each of ``n`` equal buckets' min and max, in time order.

    Short series (<= 4 n points) are returned whole; NaN buckets stay NaN (gaps).
    """
    T = len(t)
    if T <= 4 * n:
        return t, y
    b = T // n
    m = n * b
    yb = np.asarray(y[:m], float).reshape(n, b)
    nan = np.isnan(yb)
    lo = np.argmin(np.where(nan, np.inf, yb), axis=1)
    hi = np.argmax(np.where(nan, -np.inf, yb), axis=1)
    base = np.arange(n) * b
    idx = np.unique(np.concatenate([base + lo, base + hi, np.arange(m, T)]))
    return t[idx], y[idx]


def plot_residuals(table: JointAngleTable, path: str | Path, /, *, title: str | None = None) -> None:
    """Residual-over-time figure: per-frame RMS and max marker residual [mm].

    Frames flagged not converged are marked in red; filled-marker frames shaded.
    """
    from matplotlib.figure import Figure  # object API: no pyplot, no backend switch

    t = table.time
    q = table.quality
    fig = Figure(figsize=(9, 3.2), constrained_layout=True)
    ax = fig.subplots()
    ax.plot(*_envelope(t, q["max_mm"]), lw=0.7, color="0.6", label="max marker residual")
    ax.plot(*_envelope(t, q["rms_mm"]), lw=0.9, color="C0", label="RMS marker residual")
    bad = ~np.asarray(q.get("converged", np.ones(len(t), bool)), bool)
    if bad.any():
        ax.plot(*_envelope(t[bad], np.nan_to_num(q["rms_mm"][bad])), "r.", ms=3,
                label="not converged / flagged")
    filled = np.asarray(q.get("filled", np.zeros(len(t))), float) > 0
    if filled.any():
        tf = t
        if len(t) > 4 * PLOT_BUCKETS:  # shade per bucket: any filled frame in it
            b = len(t) // PLOT_BUCKETS
            m = PLOT_BUCKETS * b
            tf = np.append(t[:m:b], t[-1])
            filled = np.append(filled[:m].reshape(PLOT_BUCKETS, b).any(axis=1),
                               filled[m:].any())
        ax.fill_between(tf, 0, 1, where=filled, color="C1", alpha=0.15, lw=0,
                        transform=ax.get_xaxis_transform(), label="uses filled markers")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("marker residual [mm]")
    ax.set_ylim(bottom=0)
    ax.set_title(title or str(table.meta.get("source", "")), fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
