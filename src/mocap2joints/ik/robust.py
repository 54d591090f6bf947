"""Robust IK: reject outlying marker samples and repair label swaps, frame by frame.

Real hand captures hold artefacts that a least-squares fit spreads over the whole
hand: ghosts (a marker displaced by 1-4 cm for one to several frames) and label
swaps (two neighbouring markers exchanged for tenths of a second to seconds).
:func:`repair_markers` finds and removes them *before* the filter and the final IK,
on the unfiltered palm-frame markers, with the public solver (:func:`solve_ik`):

1. **Detection solve** with the palm fixed (``free_root=False``): the palm pose is
   the palm markers' own (Kabsch) registration, so every finger is an independent
   chain given the palm and an artefact raises the residuals of its own finger only.
2. **Noise level** of a frame: the median residual of its finger markers; a finger
   marker is an *outlier* when its residual exceeds ``max(RobustConfig.outlier_mm,
   RobustConfig.outlier_factor * median)``.
3. **Swaps** (``repair_swaps``): for a frame with outliers, the worst marker is
   exchanged with each allowed partner (a marker of the same finger or of a
   neighbouring finger -- adjacent chains in the marker set's order -- whose residual
   is at least half the threshold: the residuals of a swap rise together); the
   exchange is accepted when the re-solved frame has no outlier left and its
   largest residual is below half of the original one.  The best fitting partner
   wins.
4. **Rejection** (``reject_outliers``): otherwise the worst marker is dropped (its
   sample set missing) and the frame re-solved, up to ``max_rejected`` markers; the
   rejection is accepted when no outlier remains and every DoF that the full frame
   determined is still determined.  Frames that no hypothesis fixes are left as they
   are (the final IK flags them).

The returned markers have the swapped samples exchanged back and rejected samples
missing (``NaN``: the NaN-aware moving average then takes that frame's value from
its measured neighbours, and the frame is flagged).  Palm markers are never
rejected or swapped.  Isolation follows: once the artefact is gone, the final solve
(joint palm included) sees only artefact-free markers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocap2joints.config import IKConfig, RobustConfig
from mocap2joints.ik.solver import solve_ik

__all__ = ["RepairReport", "marker_fingers", "repair_markers"]


@dataclass(frozen=True, eq=False)
class RepairReport:
    """What :func:`repair_markers` changed in a block of frames.

    Attributes
    ----------
    swapped : ndarray (T,) bool
        A swap was repaired in that frame.
    swap_pair : ndarray (T, 2) int
        The two marker indices exchanged (``-1`` where none).
    rejected : ndarray (T, M) bool
        Samples rejected as outliers (set missing).
    unresolved : ndarray (T,) bool
        Frames with an outlier that no hypothesis removed (left unchanged).
    """

    swapped: np.ndarray
    swap_pair: np.ndarray
    rejected: np.ndarray
    unresolved: np.ndarray
    extra: dict = field(default_factory=dict)


def marker_fingers(model, /) -> np.ndarray:
    """Chain (finger) number of every marker, ``-1`` for markers on the root (palm).

    Chains are numbered in the order in which the marker set first names one of their
    markers (thumb, index, middle, ring, little for the bundled set): chains ``c`` and
    ``c + 1`` are neighbouring fingers.
    """
    pm = model.model
    tops = []
    for fid in model.marker_frame_ids:
        j = int(pm.frames[fid].parentJoint)
        while j != 0 and int(pm.parents[j]) != 0:
            j = int(pm.parents[j])
        tops.append(j)
    order: list[int] = []
    for j in tops:
        if j != 0 and j not in order:
            order.append(j)
    return np.array([order.index(j) if j != 0 else -1 for j in tops], dtype=np.int64)


def _partners(fingers: np.ndarray) -> np.ndarray:
    """(M, M) bool: markers ``i`` and ``j`` may be swapped (same or neighbouring finger)."""
    fi, fj = fingers[:, None], fingers[None, :]
    ok = (fi >= 0) & (fj >= 0) & (np.abs(fi - fj) <= 1)
    np.fill_diagonal(ok, False)
    return ok


def _thresholds(res: np.ndarray, finger_mask: np.ndarray, cfg: RobustConfig) -> np.ndarray:
    """Outlier threshold per frame [mm]."""
    r = np.where(finger_mask[None, :], res, np.nan)
    n = np.isfinite(r).sum(axis=1)
    med = np.full(res.shape[0], np.nan)
    has = n > 0
    if has.any():
        med[has] = np.nanmedian(r[has], axis=1)
    return np.maximum(cfg.outlier_mm, cfg.outlier_factor * np.nan_to_num(med, nan=0.0))


def _solve(model, X, ik: IKConfig, q0):
    return solve_ik(model, X, config=ik, free_root=False, q0=q0)


def _q0(angles: np.ndarray):
    a = angles[0] if angles.shape[0] else None
    return None if a is None or not np.isfinite(a).all() else a


def repair_markers(model, markers: np.ndarray, /, *, config: RobustConfig | None = None,
                   ik_config: IKConfig | None = None) -> tuple[np.ndarray, RepairReport]:
    """Reject outlying samples and undo label swaps in palm-frame markers.

    Parameters
    ----------
    model : HandModel
        Kinematic model (marker order ``model.marker_names``).
    markers : ndarray (T, M, 3)
        Unfiltered markers in the palm frame S_H [m]; ``NaN`` = missing.
    config : RobustConfig, optional
        Thresholds and which repairs run.
    ik_config : IKConfig, optional
        Solver settings of the detection solves.

    Returns
    -------
    markers : ndarray (T, M, 3)
        A copy with swapped samples exchanged back and rejected samples ``NaN``.
    report : RepairReport
    """
    cfg = config or RobustConfig()
    ik = ik_config or IKConfig()
    X = np.array(markers, dtype=float, copy=True)
    T, M = X.shape[:2]
    swapped = np.zeros(T, bool)
    pair = np.full((T, 2), -1, np.int64)
    rejected = np.zeros((T, M), bool)
    unresolved = np.zeros(T, bool)
    report = RepairReport(swapped, pair, rejected, unresolved)
    if T == 0 or not (cfg.repair_swaps or cfg.reject_outliers):
        return X, report
    fingers = marker_fingers(model)
    fmask = fingers >= 0
    base = _solve(model, X, ik, None)
    res = np.where(np.isfinite(X[:, :, 0]), base.residuals_mm, np.nan)
    thr = _thresholds(res, fmask, cfg)
    with np.errstate(invalid="ignore"):
        out = (res > thr[:, None]) & fmask[None, :]
    frames = np.flatnonzero(out.any(axis=1))
    if frames.size == 0:
        return X, report
    worst_res = np.where(out[frames], res[frames], -np.inf)
    worst = np.argmax(worst_res, axis=1)
    base_max = np.nanmax(np.where(fmask[None, :], res[frames], np.nan), axis=1)
    fixed = np.zeros(frames.size, bool)

    if cfg.repair_swaps:
        allowed = _partners(fingers)
        best = np.full(frames.size, np.inf)
        best_j = np.full(frames.size, -1)
        hyps: dict[tuple[int, int], list[int]] = {}
        for k, fr0 in enumerate(frames.tolist()):
            i = int(worst[k])
            with np.errstate(invalid="ignore"):
                cand = np.flatnonzero(allowed[i] & (res[fr0] >= 0.5 * thr[fr0]))
            cand = cand[np.argsort(-res[fr0, cand])][:cfg.max_partners]
            for j in cand.tolist():
                hyps.setdefault((i, j), []).append(k)
        for (i, j), ks in hyps.items():
            idx = np.array(ks)
            Xs = X[frames[idx]].copy()
            Xs[:, [i, j]] = Xs[:, [j, i]]
            r = _solve(model, Xs, ik, _q0(base.angles[frames[idx]]))
            rr = np.where(np.isfinite(Xs[:, :, 0]), r.residuals_mm, np.nan)
            with np.errstate(invalid="ignore"):
                ok = ~((rr > thr[frames[idx], None]) & fmask[None, :]).any(axis=1)
            mx = np.nanmax(np.where(fmask[None, :], rr, np.nan), axis=1)
            ok &= mx < 0.5 * base_max[idx]
            ok &= r.determined.all(axis=1) | ~base.determined[frames[idx]].all(axis=1)
            better = ok & (mx < best[idx])
            best[idx[better]] = mx[better]
            best_j[idx[better]] = j
        for kk in np.flatnonzero(best_j >= 0):
            fs, a, b = int(frames[kk]), int(worst[kk]), int(best_j[kk])
            X[fs, [a, b]] = X[fs, [b, a]]
            swapped[fs] = True
            pair[fs] = (min(a, b), max(a, b))
            fixed[kk] = True

    if cfg.reject_outliers:
        todo = np.flatnonzero(~fixed)
        drop = [[int(worst[k])] for k in todo]
        for _round in range(cfg.max_rejected):
            if todo.size == 0:
                break
            fr = frames[todo]
            Xs = X[fr].copy()
            for n in range(todo.size):
                Xs[n, drop[n]] = np.nan
            r = _solve(model, Xs, ik, _q0(base.angles[fr]))
            rr = np.where(np.isfinite(Xs[:, :, 0]), r.residuals_mm, np.nan)
            with np.errstate(invalid="ignore"):
                still = (rr > thr[fr, None]) & fmask[None, :]
            kept_det = (r.determined | ~base.determined[fr]).all(axis=1)
            ok = ~still.any(axis=1) & kept_det
            for n in np.flatnonzero(ok).tolist():
                fs = int(fr[n])
                X[fs, drop[n]] = np.nan
                rejected[fs, drop[n]] = True
                fixed[todo[n]] = True
            nxt: list[int] = []
            nxt_drop: list[list[int]] = []
            for n in np.flatnonzero(~ok & still.any(axis=1) & kept_det).tolist():
                w = int(np.argmax(np.where(still[n], rr[n], -np.inf)))
                nxt.append(int(todo[n]))
                nxt_drop.append(drop[n] + [w])
            todo, drop = np.array(nxt, dtype=np.int64), nxt_drop
    unresolved[frames[~fixed]] = True
    return X, report
