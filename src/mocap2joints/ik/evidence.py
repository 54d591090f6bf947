"""Temporal evidence for robust IK: jumps, ghost segments, running medians, refills.

What :mod:`mocap2joints.ik.robust` needs to tell an artefact from a motion, on the
markers alone (no solve): the palm-frame <-> capture-frame transforms of the palm
registration and a *steady* palm frame (its pose averaged over a few frames), the
velocity-aware jumps of every marker, the ghost segments they delimit, every marker's
distance from its running median, and the refill of rejected samples in the capture
frame.
"""

from __future__ import annotations

import warnings

import numpy as np

from mocap2joints.config import GapConfig
from mocap2joints.preprocess.gaps import fill_gaps
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["VELOCITY_STEPS", "STEADY_FRAMES", "rigid_inverse", "steady_transform", "move",
           "jumps", "ghost_segments", "running_median_deviation", "refill_rejected"]


#: Steps on either side whose median is a sample's local velocity (ghost detection).
VELOCITY_STEPS = 2


#: Frames of the centred moving average of the palm pose that defines the *steady*
#: palm frame (running medians are taken there): 11 frames cut the registration's
#: jitter 3.3x and follow a palm turning at 20 rad/s^2 within 0.6 mm at 120 Hz.
STEADY_FRAMES = 11


def rigid_inverse(T_H_MC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of the palm -> capture transforms (T, 3, 3), (T, 3)."""
    R = np.swapaxes(T_H_MC[:, :3, :3], 1, 2)
    return R, -np.einsum("tij,tj->ti", R, T_H_MC[:, :3, 3])


def _orthonormal(A: np.ndarray) -> np.ndarray:
    """Rotations (T, 3, 3) nearest-ish to near-rotations ``A``: Gram-Schmidt on the rows.

    A mean of rotations a few degrees apart is a rotation to second order; the
    Gram-Schmidt projection is within that of the SVD's (and an order cheaper).
    """
    with np.errstate(invalid="ignore", divide="ignore"):  # no registration near: NaN
        x = A[:, 0] / np.linalg.norm(A[:, 0], axis=1, keepdims=True)
        y = A[:, 1] - np.sum(A[:, 1] * x, axis=1, keepdims=True) * x
        y /= np.linalg.norm(y, axis=1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def steady_transform(T_H_MC: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` palm -> steady palm frame: the pose averaged over ``n`` frames, per frame.

    The rotation average is the moving mean of the rotation matrices projected back
    on SO(3) (:func:`_orthonormal`); frames without a registration (NaN) are left out
    of the means.
    """
    T = T_H_MC.shape[0]
    ok = np.isfinite(T_H_MC[:, :3, :4]).all(axis=(1, 2))
    A = np.where(ok[:, None, None], T_H_MC[:, :3, :4], 0.0)
    c = np.cumsum(np.concatenate([np.zeros((1, 3, 4)), A]), axis=0)
    k = np.cumsum(np.r_[0.0, ok])
    lo, hi = np.clip(np.arange(T) - n // 2, 0, T), np.clip(np.arange(T) + n // 2 + 1, 0, T)
    mean = (c[hi] - c[lo]) / np.maximum(k[hi] - k[lo], 1.0)[:, None, None]
    Rs, ts = _orthonormal(mean[:, :, :3]), mean[:, :, 3]  # capture -> steady palm frame
    Ri, ti = rigid_inverse(np.where(ok[:, None, None], T_H_MC, np.nan))
    return Rs @ Ri, np.einsum("tij,tj->ti", Rs, ti) + ts


def move(X: np.ndarray, Rt: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """Markers (..., M, 3) under rigid transforms ``x -> R x + t``, R (..., 3, 3), t (..., 3).

    ``None``: the markers as they are.
    """
    if Rt is None:
        return X
    R, t = Rt
    return np.matmul(X, np.swapaxes(R, -1, -2)) + t[..., None, :]


# --- jumps, ghost segments, running median ------------------------------------------

def _median4(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Elementwise median of four equally shaped arrays (NaN propagates).

    The mean of the two middle values: ``max(min(a, b), min(c, d))`` and
    ``min(max(a, b), max(c, d))`` (six elementwise operations, several times faster
    than ``np.median`` over a stacked axis), in two result-sized buffers.  One outlier
    among the four leaves it between the other three.
    """
    lo = np.minimum(a, b)
    tmp = np.minimum(c, d)
    np.maximum(lo, tmp, out=lo)
    hi = np.maximum(a, b)
    np.maximum(c, d, out=tmp)
    np.minimum(hi, tmp, out=hi)
    del tmp
    lo += hi
    lo *= 0.5
    return lo


def jumps(X: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Velocity-aware jump [m] (T, len(cols), 3) of each sample-to-sample step.

    ``J[t] = (X[t] - X[t-1]) - v[t]``, ``v[t]`` the per-coordinate median of the
    :data:`VELOCITY_STEPS` (2) steps on either side: the local velocity, which a
    ghost's own exit step (one of the four, for a ghost of one or two frames) does not
    move; at the recording's edges the first / last step stands in for the missing
    ones.  Zero where a step or its neighbours touch a missing sample, and at ``t = 0``.
    """
    T = X.shape[0]
    out = np.zeros((T, cols.size, 3))
    if T < 2 or cols.size == 0:
        return out
    n = T - 1
    # the steps d[t - 1] = X[t] - X[t-1], padded with the edges' own steps (one array;
    # contiguous columns are taken as a view, not copied first)
    sel = X[:, cols[0]:cols[-1] + 1] if np.array_equal(cols, np.arange(cols[0], cols[-1] + 1)) \
        else X[:, cols]
    dp = np.empty((n + 4, cols.size, 3))
    d = dp[2:n + 2]
    np.subtract(sel[1:], sel[:-1], out=d)
    dp[:2], dp[n + 2:] = d[0], d[n - 1]
    v = _median4(dp[0:n], dp[1:n + 1], dp[3:n + 3], dp[4:n + 4])
    np.subtract(d, v, out=out[1:])
    del dp, v
    return np.nan_to_num(out, copy=False, nan=0.0)


def ghost_segments(markers: np.ndarray, fingers: np.ndarray, /, *, jump_mm: float,
                   max_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Samples of finger markers that jumped off their trajectory and back.

    A *jump* is a sample-to-sample step minus the local velocity (the median of the
    neighbouring steps, :func:`jumps`).  A marker's ghost segment is ``[a, b)`` when
    it jumps by more than ``jump_mm`` at ``a`` and back at ``b`` (the second jump
    undoes at least half of the first), ``1 <= b - a <= max_frames``, and no other
    marker of its finger jumps by half ``jump_mm`` at ``a`` or ``b`` (a ghost jumps
    alone; a whole finger jumping is a motion): the samples in between stand off the
    trajectory by about the smaller of the two jumps.  A smooth motion, however fast,
    has no jumps; a label swap of at most ``max_frames`` frames between two fingers
    makes a segment on both of its markers.

    Parameters
    ----------
    markers : ndarray (T, M, 3)
        Palm-frame markers [m]; ``NaN`` = missing (no jump next to a missing sample).
    fingers : ndarray (M,) int
        Chain of each marker (:func:`marker_fingers`), ``-1`` = palm (skipped).
    jump_mm : float
        Least jump [mm].
    max_frames : int
        Longest segment [frames].

    Returns
    -------
    off_mm : ndarray (T, M)
        Distance off the trajectory [mm] in ghost segments, 0 elsewhere.
    jump_frames : ndarray (n,) int
        Frames ``t`` with a jump of a finger marker into ``t`` (any, paired or not).
    """
    X = np.asarray(markers, float)
    T, M = X.shape[:2]
    off = np.zeros((T, M))
    cols = np.flatnonzero(np.asarray(fingers) >= 0)
    if T < 2 or cols.size == 0:
        return off, np.zeros(0, np.int64)
    J = jumps(X, cols)
    J *= 1e3
    size = np.linalg.norm(J, axis=2)
    big = size > jump_mm
    # a ghost jumps alone: the other markers of its finger keep their velocity then (a
    # whole finger jumping at once is a motion, however abrupt: e.g. held postures)
    fing = np.asarray(fingers)[cols]
    alone = np.ones_like(big)
    for f in np.unique(fing).tolist():
        mk = np.flatnonzero(fing == f)
        if mk.size > 1:
            loud = size[:, mk] >= 0.5 * jump_mm
            n_loud = loud.sum(axis=1, keepdims=True)
            alone[:, mk] = (n_loud - loud) == 0
    for c in np.flatnonzero(big.any(axis=0)).tolist():
        at = np.flatnonzero(big[:, c])
        for n, a in enumerate(at.tolist()):
            if not alone[a, c]:
                continue
            for b in at[n + 1:].tolist():
                if b - a > max_frames:
                    break
                back = np.linalg.norm(J[a, c] + J[b, c])
                if alone[b, c] and back < 0.5 * min(size[a, c], size[b, c]):
                    seg = off[a:b, cols[c]]
                    np.maximum(seg, min(size[a, c], size[b, c]), out=seg)
                    break
    return off, np.flatnonzero(big.any(axis=1))


def running_median_deviation(X: np.ndarray, frames: np.ndarray, n: int,
                              Rt: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Distance [mm] of each marker at ``frames`` from its running median over ``n`` frames.

    A ghost of fewer than ``n / 2`` frames leaves the median on the marker's own
    trajectory, so its samples stand out; a smooth (locally monotonic) motion keeps
    the median on the sample itself.  ``Rt``: per-frame rigid transforms (T, 3, 3),
    (T, 3) into the frame where the medians are taken (:func:`move`).
    """
    h = n // 2
    T = X.shape[0]
    out = np.zeros((frames.size, X.shape[1]))
    for s in range(0, frames.size, 1024):
        fr = frames[s:s + 1024]
        idx = np.clip(fr[:, None] + np.arange(-h, h + 1)[None, :], 0, T - 1)
        win = move(X[idx], None if Rt is None else (Rt[0][idx], Rt[1][idx]))  # (F, n, M, 3)
        med = np.median(win, axis=1)  # NaN where a window holds a gap: those redone below
        gap_f, gap_m = np.nonzero(np.isnan(med).any(axis=2))
        if gap_f.size:
            with warnings.catch_warnings():  # all-NaN windows (a long gap): no median, no deviation
                warnings.simplefilter("ignore", RuntimeWarning)
                med[gap_f, gap_m] = np.nanmedian(win[gap_f, :, gap_m], axis=1)
        d = np.linalg.norm(win[:, h] - med, axis=2) * 1e3
        out[s:s + 1024] = np.nan_to_num(d, nan=0.0)
    return out


def refill_rejected(markers: MarkerTrajectories, rejected: np.ndarray, /, *,
                    T_H_MC: np.ndarray | None = None, config: GapConfig | None = None
                    ) -> MarkerTrajectories:
    """Fill the rejected samples like gaps (where short enough) and flag them as filled.

    The fill runs in the capture frame when ``T_H_MC`` is given: in the palm frame the
    registration's frame-to-frame jitter (2-3 mm on a fingertip) sits on the samples
    around the gap that the cubic fill fits, and a 10-frame fill there overshot by up
    to 10 mm (measured: 17 deg on a middle-finger PIP).

    Parameters
    ----------
    markers : MarkerTrajectories
        Palm-frame markers [m] as :func:`repair_markers` returned them (rejected
        samples ``NaN``).
    rejected : ndarray (T, M) bool
        :attr:`RepairReport.rejected`.
    T_H_MC : ndarray (T, 4, 4), optional
        Capture -> palm frame transforms of the frames.
    config : GapConfig, optional
        Longest gap filled, method and context (the gap step's settings).

    Returns
    -------
    MarkerTrajectories
        A copy: rejected samples filled where the gap allows (and flagged ``filled``);
        the others left missing.
    """
    pos = markers.positions
    if T_H_MC is None:
        refill, _ = fill_gaps(markers, config=config or GapConfig())
        got = refill.positions
    else:
        pose = np.asarray(T_H_MC, float)
        cap = markers.replace(positions=move(pos, rigid_inverse(pose)))
        refill, _ = fill_gaps(cap, config=config or GapConfig())
        got = move(refill.positions, (pose[:, :3, :3], pose[:, :3, 3]))
    take = np.asarray(rejected, bool) & ~refill.missing
    out = pos.copy()
    out[take] = got[take]
    return markers.replace(positions=out, filled=markers.filled | take)
