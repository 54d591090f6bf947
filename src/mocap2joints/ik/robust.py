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
3. **Hypotheses** for each finger with an outlier, each re-solved and judged on the
   fingers it touches only (so repairs on different fingers of one frame combine):
   exchanging the finger's worst marker with a partner of the same or a neighbouring
   finger (adjacent chains in the marker set's order) whose residual is at least half
   the threshold (a swap raises both) -- accepted when no outlier is left and their
   worst residual halves; dropping one of the finger's high-residual markers, or the
   one farthest from its running median over ``median_frames`` (a ghost leaves its
   own trajectory, a swap does not in mid-span); dropping two of them.
4. **Choice**: a fitting swap keeps every sample and wins, unless a fitting drop
   removes a sample that alone left its trajectory while one of the swap's markers did
   not (a ghost) and fits better by :data:`SWAP_MARGIN`.  Among fitting drops the
   sample farthest off its trajectory goes (with the palm fixed the finger's fit alone
   cannot tell a ghost on a tip marker from a bent finger).
5. **Second pass** around the first one's frames and around sample-to-sample jumps of
   a finger marker above ``outlier_mm``, on the repaired markers: a marker that left
   its running median by ``outlier_mm`` with a residual above half the threshold is an
   outlier too (a ghost the fit partly absorbs).

Samples filled by the gap step are never dropped; frames that no hypothesis fixes are
``unresolved`` (the pipeline does not call them converged).  The returned markers have
swapped samples exchanged back and rejected samples missing (the pipeline fills them
like removed spikes and flags them).  Palm markers are never rejected or swapped.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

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


#: A fitting swap gives way to a fitting drop of a ghost-like sample only when the drop
#: fits this much better (largest residual ratio).
SWAP_MARGIN = 1.5


def _apply(X: np.ndarray, key: tuple) -> np.ndarray:
    """Markers of some frames under a hypothesis (a copy)."""
    Xs = X.copy()
    if key[0] == "swap":
        i, j = key[1], key[2]
        Xs[:, [i, j]] = Xs[:, [j, i]]
    else:
        Xs[:, list(key[1:])] = np.nan
    return Xs


def _refit(model, Xs: np.ndarray, ik: IKConfig, angles: np.ndarray, touched: np.ndarray
           ) -> np.ndarray:
    """Residuals [mm] (n, M) after re-solving, on the ``touched`` markers only (else NaN)."""
    r = _solve(model, Xs, ik, _q0(angles))
    return np.where(np.isfinite(Xs[:, :, 0]) & touched[None, :], r.residuals_mm, np.nan)


def _ghost_not_swap(swap, drop, dev: np.ndarray, cfg: RobustConfig) -> bool:
    """Whether a fitting drop beats a fitting swap: a ghost, not a swap.

    A swap keeps every sample, so it wins unless the dropped sample stands off its own
    trajectory while one of the swap's markers does not (a ghost, whose marker jumped
    alone) and the drop fits clearly better (by :data:`SWAP_MARGIN`).
    """
    if drop is None:
        return False
    h = 0.5 * cfg.outlier_mm
    ghost = dev[drop[1][1]] >= h and min(dev[swap[1][1]], dev[swap[1][2]]) < h
    return bool(ghost and SWAP_MARGIN * drop[0] < swap[0])


def _best_drop(drops: list, dev: np.ndarray, cfg: RobustConfig):
    """The drop to apply.

    The sample farthest off its own trajectory when one clearly is (the finger's fit
    alone cannot tell a ghost on a tip marker from a bent finger), else the best
    fitting one.
    """
    if not drops:
        return None
    by_dev = max(drops, key=lambda o: dev[o[1][1]])
    if dev[by_dev[1][1]] >= 0.5 * cfg.outlier_mm:
        return by_dev
    return min(drops, key=lambda o: o[0])


def _temporal_deviation(X: np.ndarray, frames: np.ndarray, n: int) -> np.ndarray:
    """Distance [mm] of each marker at ``frames`` from its running median over ``n`` frames.

    A ghost of fewer than ``n / 2`` frames leaves the median on the marker's own
    trajectory, so its samples stand out; a smooth (locally monotonic) motion keeps
    the median on the sample itself.
    """
    h = n // 2
    T = X.shape[0]
    out = np.zeros((frames.size, X.shape[1]))
    for s in range(0, frames.size, 1024):
        fr = frames[s:s + 1024]
        idx = np.clip(fr[:, None] + np.arange(-h, h + 1)[None, :], 0, T - 1)
        win = X[idx]  # (F, n, M, 3)
        med = np.median(win, axis=1)  # NaN where a window holds a gap: those redone below
        gap_f, gap_m = np.nonzero(np.isnan(med).any(axis=2))
        if gap_f.size:
            with warnings.catch_warnings():  # all-NaN windows (a long gap): no median, no deviation
                warnings.simplefilter("ignore", RuntimeWarning)
                med[gap_f, gap_m] = np.nanmedian(win[gap_f, :, gap_m], axis=1)
        d = np.linalg.norm(X[fr] - med, axis=2) * 1e3
        out[s:s + 1024] = np.nan_to_num(d, nan=0.0)
    return out


def _solve(model, X, ik: IKConfig, q0):
    return solve_ik(model, X, config=ik, free_root=False, q0=q0)


def _q0(angles: np.ndarray):
    a = angles[0] if angles.shape[0] else None
    return None if a is None or not np.isfinite(a).all() else a


def repair_markers(model, markers: np.ndarray, /, *, config: RobustConfig | None = None,
                   ik_config: IKConfig | None = None,
                   filled: np.ndarray | None = None) -> tuple[np.ndarray, RepairReport]:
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
    filled : ndarray (T, M) bool, optional
        Samples filled by the gap step (already flagged, interpolated): never dropped
        (a swap may still exchange them).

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
    keep = np.zeros((T, M), bool) if filled is None else np.asarray(filled, bool)
    def run(frames, res_rows, thr_rows, out_rows, angles_rows, dev):
        """One repair pass on ``frames`` (rows aligned with it); writes X and the report."""
        F = frames.size
        base_rr = np.where(fmask[None, :], res_rows, np.nan)
        allowed = _partners(fingers)
        n_fing = int(fingers.max()) + 1
        in_f = [np.flatnonzero(fingers == c) for c in range(n_fing)]
        # hypotheses: ("swap", i, j) / ("drop", k) / ("drop2", k, l) -> frames (positions in
        # `frames`); each is judged on the fingers it touches only (with the palm fixed, a
        # finger's residuals depend on its own markers), so repairs on different fingers combine
        hyps: dict[tuple, list[int]] = {}
        flagged: list[list[int]] = []
        for k in range(F):
            fl = sorted({int(fingers[m]) for m in np.flatnonzero(out_rows[k])})
            flagged.append(fl)
            with np.errstate(invalid="ignore"):
                high = fmask & (res_rows[k] >= 0.5 * thr_rows[k])
            for c in fl:
                mk = in_f[c]
                i = int(mk[np.argmax(np.where(out_rows[k, mk], res_rows[k, mk], -np.inf))])
                if cfg.repair_swaps:
                    partners = np.flatnonzero(allowed[i] & high)
                    for jj in partners[np.argsort(-res_rows[k, partners])][:cfg.max_partners].tolist():
                        hyps.setdefault(("swap", *sorted((i, jj))), []).append(k)
                if cfg.reject_outliers:
                    order = mk[high[mk]]
                    order = order[np.argsort(-res_rows[k, order])][:cfg.max_partners].tolist()
                    top = int(mk[np.argmax(dev[k, mk])])
                    if dev[k, top] >= 0.5 * cfg.outlier_mm and top not in order:
                        order.append(top)
                    order = [m for m in order if not keep[frames[k], m]]
                    for m in order:
                        hyps.setdefault(("drop", m), []).append(k)
                    if cfg.max_rejected >= 2:
                        c3 = sorted(order, key=lambda m: -dev[k, m])[:3]
                        for a in range(len(c3)):
                            for b in range(a + 1, len(c3)):
                                hyps.setdefault(("drop2", *sorted((c3[a], c3[b]))), []).append(k)
        fits: dict[tuple, dict[int, float]] = {}
        for key, ks in hyps.items():
            idx = np.array(ks)
            touched = np.isin(fingers, sorted({int(fingers[m]) for m in key[1:]}))
            Xs = _apply(X[frames[idx]], key)
            rr = _refit(model, Xs, ik, angles_rows[idx], touched)
            with np.errstate(invalid="ignore"):
                ok = ~(rr > thr_rows[idx, None]).any(axis=1)
            mx = np.max(np.where(np.isfinite(rr), rr, -np.inf), axis=1)
            before = np.max(np.where(np.isfinite(base_rr[idx]) & touched[None, :], base_rr[idx],
                                     -np.inf), axis=1)
            if key[0] == "swap":
                ok &= mx < 0.5 * before
            fits[key] = {int(idx[n]): float(mx[n]) for n in np.flatnonzero(ok).tolist()}
        by_frame: list[list[tuple[float, tuple]]] = [[] for _ in range(F)]
        for key, fk in fits.items():
            for k, mx in fk.items():
                by_frame[k].append((mx, key))
        for k in range(F):
            f = int(frames[k])
            todo = set(flagged[k])
            options = by_frame[k]
            while todo:
                c = min(todo)
                mine = [o for o in options if c in {int(fingers[m]) for m in o[1][1:]}
                        and {int(fingers[m]) for m in o[1][1:]} <= todo | {c}]
                swaps = [o for o in mine if o[1][0] == "swap"]
                drops = [o for o in mine if o[1][0] == "drop"]
                drops2 = [o for o in mine if o[1][0] == "drop2"]
                pick = None
                best_swap = min(swaps, key=lambda o: o[0]) if swaps else None
                best_drop = _best_drop(drops, dev[k], cfg)
                if best_swap is not None and not _ghost_not_swap(best_swap, best_drop, dev[k], cfg):
                    pick = best_swap[1]
                elif best_drop is not None:
                    pick = best_drop[1]
                elif drops2:
                    pick = max(drops2, key=lambda o: dev[k, o[1][1]] + dev[k, o[1][2]])[1]
                if pick is None:
                    # unresolved: flagged; a sample far off its own trajectory still goes, so
                    # that the filter does not spread it over the neighbouring frames
                    m = int(in_f[c][np.argmax(dev[k, in_f[c]])])
                    if cfg.reject_outliers and dev[k, m] >= cfg.outlier_mm and not keep[f, m]:
                        X[f, m] = np.nan
                        rejected[f, m] = True
                    unresolved[f] = True
                    todo.discard(c)
                    continue
                if pick[0] == "swap":
                    a, b = pick[1], pick[2]
                    X[f, [a, b]] = X[f, [b, a]]
                    swapped[f] = True
                    pair[f] = (a, b)
                else:
                    X[f, list(pick[1:])] = np.nan
                    rejected[f, list(pick[1:])] = True
                todo -= {int(fingers[m]) for m in pick[1:]}

    base = _solve(model, X, ik, None)
    res = np.where(np.isfinite(X[:, :, 0]), base.residuals_mm, np.nan)
    thr = _thresholds(res, fmask, cfg)
    with np.errstate(invalid="ignore"):
        out = (res > thr[:, None]) & fmask[None, :]
    frames = np.flatnonzero(out.any(axis=1))
    if frames.size:
        dev = np.where(fmask[None, :], _temporal_deviation(X, frames, cfg.median_frames), 0.0)
        run(frames, res[frames], thr[frames], out[frames], base.angles[frames], dev)
    # second pass around the first one's frames and around jumps of a finger marker (a
    # sample-to-sample step above outlier_mm), on the repaired markers: a ghost that the
    # finger's fit absorbs (residual below the threshold) still stands off its own
    # trajectory; the filter would otherwise spread it over the neighbouring frames
    with np.errstate(invalid="ignore"):
        step = np.linalg.norm(np.diff(X[:, fmask], axis=0), axis=2) * 1e3
        jumps = np.flatnonzero((step > cfg.outlier_mm).any(axis=1)) + 1
    seeds = np.union1d(frames, jumps)
    if seeds.size == 0:
        return X, report
    h = cfg.median_frames // 2
    zone = np.zeros(T, bool)
    for d in range(-h, h + 1):
        zone[np.clip(seeds + d, 0, T - 1)] = True
    zone_f = np.flatnonzero(zone)
    # re-solve only the zone's runs of frames that hold a first-pass repair: elsewhere the
    # markers are those of the detection solve, whose fit stands (a re-solve there would
    # differ by the solver's tolerance only, ~1e-7 mm)
    res_z, ang_z = base.residuals_mm[zone_f], base.angles[zone_f]
    run_id = np.cumsum(np.r_[True, np.diff(zone_f) > 1])
    hit = np.unique(run_id[swapped[zone_f] | rejected[zone_f].any(axis=1)])
    redo = np.flatnonzero(np.isin(run_id, hit))
    if redo.size:
        again = _solve(model, X[zone_f[redo]], ik, _q0(ang_z[redo]))
        res_z[redo], ang_z[redo] = again.residuals_mm, again.angles
    res2 = np.where(np.isfinite(X[zone_f, :, 0]), res_z, np.nan)
    thr2 = _thresholds(res2, fmask, cfg)
    with np.errstate(invalid="ignore"):
        raised = (res2 > 0.5 * thr2[:, None]) & fmask[None, :]
    # the running median only where a residual is raised: elsewhere no marker can be an
    # outlier (out2 below needs a residual above half the threshold), so its rows are unused
    cand = np.flatnonzero(raised.any(axis=1))
    dev2 = np.zeros(res2.shape)
    if cand.size:
        dev2[cand] = np.where(fmask[None, :],
                              _temporal_deviation(X, zone_f[cand], cfg.median_frames), 0.0)
    # off its own trajectory and with a raised residual (both evidences: a fast motion
    # sampled slowly also leaves the running median, but fits)
    far = (dev2 >= cfg.outlier_mm) & raised
    far[swapped[zone_f]] = False  # a repaired swap's own edges are not ghosts
    with np.errstate(invalid="ignore"):
        out2 = ((res2 > thr2[:, None]) | far) & fmask[None, :]
    sel = np.flatnonzero(out2.any(axis=1))
    unresolved[zone_f[sel]] = False  # decided again below
    run(zone_f[sel], res2[sel], thr2[sel], out2[sel], ang_z[sel], dev2[sel])
    return X, report
