"""Static posture of a grasp hold: the mean of equally spaced samples at its end.

The paper averages "the last 50 acquired samples equally spaced on a period of
5 s".  Here the hold ends at ``hold_end`` [s] (default: the last frame's time)
and the window is ``[hold_end - window_s, hold_end]``.  ``n_samples`` target times
``np.linspace(t_start, t_end, n_samples)`` (both ends included, spacing
``window_s / (n_samples - 1)``) are each mapped to the *nearest* frame (found with
:func:`numpy.searchsorted`; a tie goes to the earlier frame).  Frames with any
``NaN`` angle, or flagged ``converged = False`` in ``table.quality``, are skipped
and counted; the posture is the plain mean of the remaining rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.config import StaticConfig
from mocap2joints.errors import StaticPostureError

__all__ = ["StaticPosture", "StaticPostureError", "static_posture", "hold_indices"]

_DEFAULT = StaticConfig()  # frozen: safe to share as a default


@dataclass(frozen=True, eq=False)
class StaticPosture:
    """Static posture of one trial.

    Attributes
    ----------
    dof_names : tuple of str
        DoF names (the table's column order).
    mean : ndarray, shape (n_dof,)
        Mean joint angles over the used samples [rad].
    sd : ndarray, shape (n_dof,)
        Sample standard deviation (N - 1) over the used samples [rad]: a quality
        figure for how still the hold was (``NaN`` when fewer than 2 were used).
    n_used : int
        Samples averaged.
    n_requested : int
        Samples requested (``StaticConfig.n_samples``).
    t_start, t_end : float
        The window [s].
    indices : ndarray of int, shape (n_requested,)
        Frames picked for the target times.
    used : ndarray of bool, shape (n_requested,)
        Which of those frames were usable.
    source : str or None
        The trial (``table.meta["source"]``).
    """

    dof_names: tuple[str, ...]
    mean: np.ndarray
    sd: np.ndarray
    n_used: int
    n_requested: int
    t_start: float
    t_end: float
    indices: np.ndarray
    used: np.ndarray
    source: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """User-facing dict (JSON-serialisable); angles in degrees (``units``)."""
        def deg(v):
            return {d: (None if not np.isfinite(x) else float(np.degrees(x)))
                    for d, x in zip(self.dof_names, v, strict=True)}

        return {
            "source": self.source,
            "units": "deg",
            "mean": deg(self.mean),
            "sd": deg(self.sd),
            "n_used": self.n_used,
            "n_requested": self.n_requested,
            "t_start_s": self.t_start,
            "t_end_s": self.t_end,
        }


def hold_indices(time: np.ndarray, t_start: float, t_end: float, n: int) -> np.ndarray:
    """Frames nearest to ``n`` equally spaced times over ``[t_start, t_end]``.

    Parameters
    ----------
    time : ndarray, shape (T,)
        Increasing sample times [s].
    t_start, t_end : float
        Window [s].
    n : int
        Number of target times (``np.linspace(t_start, t_end, n)``; ``[t_end]``
        when ``n == 1``).

    Returns
    -------
    ndarray of int, shape (n,)
        Nearest frame of each target time (ties go to the earlier frame).
    """
    targets = np.linspace(t_start, t_end, n) if n > 1 else np.array([float(t_end)])
    right = np.clip(np.searchsorted(time, targets, side="left"), 0, len(time) - 1)
    left = np.clip(right - 1, 0, len(time) - 1)
    take_left = np.abs(targets - time[left]) <= np.abs(time[right] - targets)
    return np.where(take_left, left, right)


def static_posture(table: JointAngleTable, /, *, config: StaticConfig = _DEFAULT,
                   hold_end: float | None = None) -> StaticPosture:
    """Mean posture over the final ``window_s`` of a static hold.

    Parameters
    ----------
    table : JointAngleTable
        Joint angles (T, n_dof) [rad] with increasing times [s].
    config : StaticConfig
        ``n_samples`` equally spaced over the final ``window_s`` [s].
    hold_end : float, optional
        End of the hold [s]; default the time of the last frame.

    Returns
    -------
    StaticPosture

    Raises
    ------
    StaticPostureError
        The recording (up to ``hold_end``) is shorter than the window, ``hold_end``
        lies outside the recording, the frame rate is too low to give distinct
        frames, or fewer than half of the requested samples are usable.
    """
    src = table.meta.get("source")
    trial = f"trial {src}" if src else "trial (no source)"
    t = table.time
    start, end, dt = _hold_window(t, trial, config, hold_end)
    idx = hold_indices(t, start, end, config.n_samples)
    if np.unique(idx).size < idx.size:
        raise StaticPostureError(
            f"{trial}: {config.n_samples} samples over {config.window_s:g} s need a frame "
            f"interval below {config.window_s / max(1, config.n_samples - 1):g} s, the "
            f"recording has {dt:g} s; lower static.n_samples")
    rows = table.angles[idx]
    used = np.isfinite(rows).all(axis=1)
    if "converged" in table.quality:
        used &= np.asarray(table.quality["converged"], dtype=bool)[idx]
    n_used = int(used.sum())
    if 2 * n_used < config.n_samples:
        raise StaticPostureError(
            f"{trial}: only {n_used} of {config.n_samples} static samples in "
            f"[{start:.3f}, {end:.3f}] s are usable (NaN or not converged); check the IK "
            "quality of the hold or choose another hold_end")
    good = rows[used]
    sd = good.std(axis=0, ddof=1) if n_used > 1 else np.full(good.shape[1], np.nan)
    return StaticPosture(dof_names=table.dof_names, mean=good.mean(axis=0), sd=sd,
                         n_used=n_used, n_requested=config.n_samples, t_start=start,
                         t_end=end, indices=idx, used=used,
                         source=None if src is None else str(src))


def _hold_window(t: np.ndarray, trial: str, config: StaticConfig,
                 hold_end: float | None) -> tuple[float, float, float]:
    """Start and end [s] of the final ``window_s`` of the hold, and the median frame interval.

    Raises
    ------
    StaticPostureError
        No frames, times not strictly increasing, ``hold_end`` outside the recording
        or a recording (up to ``hold_end``) shorter than the window; ``trial`` names it.
    """
    if t.size == 0:
        raise StaticPostureError(f"{trial}: no frames, cannot take a static posture")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise StaticPostureError(f"{trial}: frame times are not strictly increasing")
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    tol = 1e-9 * max(1.0, abs(float(t[-1])))
    end = float(t[-1]) if hold_end is None else float(hold_end)
    if not (np.isfinite(end) and t[0] - tol <= end <= t[-1] + tol):
        raise StaticPostureError(f"{trial}: hold_end {hold_end} s outside the recording "
                                 f"[{t[0]:g}, {t[-1]:g}] s")
    start = end - config.window_s
    if start < t[0] - tol:
        raise StaticPostureError(
            f"{trial}: recording up to the hold end ({end - t[0]:.3f} s) is shorter than the "
            f"static window ({config.window_s:g} s); record longer or lower static.window_s")
    return start, end, dt
