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
3. **Ghost segments** (:func:`ghost_segments`): a marker that jumps off its own
   trajectory by more than ``outlier_mm`` and jumps back within ``median_frames - 1``
   frames (the *jump* of a sample-to-sample step is its difference from the local
   velocity, the median of the four neighbouring steps: a fast but smooth motion has
   none; judged in the capture frame, free of the palm registration's jitter) is an
   outlier over the frames in between, whatever its residual (a ghost on a fingertip
   that the finger follows by bending leaves a low one).  When no marker of its own
   or a neighbouring finger shares the segment (a swap would), its samples are
   rejected outright, before the hypotheses.
4. **Hypotheses** for each finger with an outlier, each re-solved and judged on the
   fingers it touches only (so repairs on different fingers of one frame combine):
   exchanging the finger's worst marker with a partner of the same or a neighbouring
   finger (adjacent chains in the marker set's order) whose residual is at least half
   the threshold (a swap raises both) -- accepted when no outlier is left and their
   worst residual halves; dropping one of the finger's high-residual markers, or the
   one farthest off its own trajectory; dropping two of them.  A sample is only
   dropped on evidence: a residual of at least twice the threshold, or a distance of
   at least ``outlier_mm / 2`` off its trajectory (its ghost segment's jump, else its
   running median over ``median_frames``); a residual just above the threshold on a
   sample that stays on its trajectory is the detection solve's noise (the palm
   markers' jitter, levered to the fingertips), not an artefact.
5. **Choice**: a fitting swap keeps every sample and wins, unless a fitting drop
   removes a sample that alone left its trajectory while one of the swap's markers did
   not (a ghost) and fits better by :data:`SWAP_MARGIN`.  Among fitting drops the
   sample farthest off its trajectory goes (with the palm fixed the finger's fit alone
   cannot tell a ghost on a tip marker from a bent finger).
6. **Second pass** around the first one's frames and around jumps, on the repaired
   markers: a marker that left its running median by ``outlier_mm`` with a residual
   above half the threshold is an outlier too (a ghost the fit partly absorbs).

Samples filled by the gap step are never dropped; frames that no hypothesis fixes are
``unresolved`` (the pipeline does not call them converged).  The returned markers have
swapped samples exchanged back and rejected samples missing (the pipeline fills them
like removed spikes and flags them).  Palm markers are never rejected or swapped.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from mocap2joints.config import IKConfig, RobustConfig
from mocap2joints.ik.evidence import (
    STEADY_FRAMES,
    ghost_segments,
    move,
    refill_rejected,
    rigid_inverse,
    running_median_deviation,
    steady_transform,
)
from mocap2joints.ik.solver import solve_ik

__all__ = ["RepairReport", "ghost_segments", "marker_fingers", "refill_rejected",
           "repair_markers"]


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


#: A fitting swap gives way to a fitting drop of a ghost-like sample only when the drop
#: fits this much better (largest residual ratio).
SWAP_MARGIN = 1.5

#: A sample is dropped without temporal evidence (off its trajectory) only when its
#: residual is at least this many times the outlier threshold: the detection solve's
#: noise (palm jitter levered to a fingertip) reaches the threshold, not twice it.
GROSS_FACTOR = 2.0

#: ``(tol_step [rad], tol_cost)`` at least, for the detection solves: their residuals are
#: compared with thresholds of millimetres, and at these tolerances they are within
#: ~1e-4 mm of the final solve's (1e-10 rad) optimum, at 1.3x the speed (0.5 mm noise)
DETECT_TOL = (1e-6, 1e-8)


@dataclass(frozen=True, eq=False)
class _Hand:
    """What every pass shares: the model, settings and the marker-set structure."""

    model: object
    ik: IKConfig
    cfg: RobustConfig
    fingers: np.ndarray  # (M,) chain of each marker, -1 = palm
    keep: np.ndarray  # (T, M) samples never dropped (filled by the gap step)
    pose: np.ndarray | None  # (T, 4, 4) T_H_MC of the frames

    @cached_property
    def to_capture(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Palm -> capture frame, per frame (None: no pose given)."""
        return None if self.pose is None else rigid_inverse(self.pose)

    @cached_property
    def to_steady(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Palm -> steady palm frame, per frame (None: no pose given)."""
        return None if self.pose is None else steady_transform(self.pose, STEADY_FRAMES)

    def segments(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ghost segments of palm-frame markers, their jumps judged in the capture frame.

        In the palm frame every finger marker also carries the palm registration's
        frame-to-frame jitter (the palm markers' noise levered to the fingertips,
        2-3 mm per sample on a thumb tip with 0.5 mm marker noise).
        """
        return ghost_segments(move(X, self.to_capture), self.fingers,
                              jump_mm=self.cfg.outlier_mm, max_frames=self.cfg.median_frames - 1)

    @property
    def fmask(self) -> np.ndarray:
        """(M,) bool: finger markers."""
        return self.fingers >= 0

    @property
    def n_fingers(self) -> int:
        """Number of chains."""
        return int(self.fingers.max()) + 1

    def in_finger(self, c: int) -> np.ndarray:
        """Marker indices of chain ``c``."""
        return np.flatnonzero(self.fingers == c)

    def chains(self, markers) -> set[int]:
        """Chains of some markers."""
        return {int(self.fingers[m]) for m in markers}

    def partners(self) -> np.ndarray:
        """(M, M) bool: markers ``i`` and ``j`` may be swapped (same or neighbouring finger)."""
        fi, fj = self.fingers[:, None], self.fingers[None, :]
        ok = (fi >= 0) & (fj >= 0) & (np.abs(fi - fj) <= 1)
        np.fill_diagonal(ok, False)
        return ok


def _thresholds(res: np.ndarray, finger_mask: np.ndarray, cfg: RobustConfig) -> np.ndarray:
    """Outlier threshold per frame [mm].

    The median of a frame's finger residuals is taken from the sorted rows (NaN sorts
    last; the mean of the two middle values of an even count, as ``np.nanmedian``
    gives it), several times faster than ``np.nanmedian`` on short rows.
    """
    r = np.sort(res[:, finger_mask], axis=1)
    n = (~np.isnan(r)).sum(axis=1)
    med = np.zeros(r.shape[0])
    has = n > 0
    if has.any():  # then r has columns, and the rows without any are masked out
        rows = np.arange(r.shape[0])
        lo = r[rows, (n - 1) // 2]  # a row without any reads column -1 or 0: masked
        hi = r[rows, n // 2]
        med = np.where(has, (lo + hi) / 2, 0.0)
    return np.maximum(cfg.outlier_mm, cfg.outlier_factor * med)


def _apply(X: np.ndarray, key: tuple) -> np.ndarray:
    """Markers of some frames under a hypothesis (a copy)."""
    Xs = X.copy()
    if key[0] == "swap":
        i, j = key[1], key[2]
        Xs[:, [i, j]] = Xs[:, [j, i]]
    else:
        Xs[:, list(key[1:])] = np.nan
    return Xs


def _solve(model, X, ik: IKConfig, q0):
    return solve_ik(model, X, config=ik, free_root=False, q0=q0)


def _q0(angles: np.ndarray):
    a = angles[0] if angles.shape[0] else None
    return None if a is None or not np.isfinite(a).all() else a


def _refit(model, Xs: np.ndarray, ik: IKConfig, angles: np.ndarray, touched: np.ndarray
           ) -> np.ndarray:
    """Residuals [mm] (n, M) after re-solving, on the ``touched`` markers only (else NaN)."""
    r = _solve(model, Xs, ik, _q0(angles))
    return np.where(np.isfinite(Xs[:, :, 0]) & touched[None, :], r.residuals_mm, np.nan)


# --- temporal evidence: off the trajectory ---------------------------------------------

def _off_trajectory(hand: _Hand, X: np.ndarray, frames: np.ndarray, seg: np.ndarray
                    ) -> np.ndarray:
    """Distance [mm] (F, M) of each finger marker at ``frames`` off its own trajectory.

    Where a marker of a finger is in a ghost segment, the finger's markers get their
    segment distances (a ghost of up to ``median_frames - 1`` frames: the running
    median of a long one is half ghost and cannot tell it from its neighbours); else
    the distance from the running median, taken in the steady palm frame (the
    registration's jitter would otherwise stand out of it).
    """
    dev = np.where(hand.fmask[None, :],
                   running_median_deviation(X, frames, hand.cfg.median_frames,
                                             hand.to_steady), 0.0)
    s = seg[frames]
    for c in range(hand.n_fingers):
        mk = hand.in_finger(c)
        rows = (s[:, mk] > 0).any(axis=1)
        dev[np.ix_(rows, mk)] = s[np.ix_(rows, mk)]
    return dev


# --- one repair pass: propose, judge, decide --------------------------------------------

@dataclass(frozen=True, eq=False)
class _Rows:
    """A pass's frames and what the detection solve says about them (rows aligned)."""

    frames: np.ndarray  # (F,) frame indices
    res: np.ndarray  # (F, M) residuals [mm], NaN = missing
    thr: np.ndarray  # (F,) outlier threshold [mm]
    out: np.ndarray  # (F, M) outliers
    angles: np.ndarray  # (F, n_dof) detection-solve angles (warm start)
    dev: np.ndarray  # (F, M) distance off the trajectory [mm]


def _drop_candidates(hand: _Hand, rows: _Rows, k: int, mk: np.ndarray, high: np.ndarray
                     ) -> list[int]:
    """Markers of one finger that may be dropped in row ``k``, most suspect first.

    The high-residual ones (at most ``max_partners``) and the one farthest off its
    trajectory, each only on evidence (:data:`GROSS_FACTOR` times the threshold, or
    half ``outlier_mm`` off its trajectory) and never a gap-filled sample.
    """
    cfg, res, dev = hand.cfg, rows.res[k], rows.dev[k]
    order = mk[high[mk]]
    order = order[np.argsort(-res[order])][:cfg.max_partners].tolist()
    top = int(mk[np.argmax(dev[mk])])
    if dev[top] >= 0.5 * cfg.outlier_mm and top not in order:
        order.append(top)
    f = int(rows.frames[k])
    with np.errstate(invalid="ignore"):
        return [m for m in order if not hand.keep[f, m]
                and (res[m] >= GROSS_FACTOR * rows.thr[k] or dev[m] >= 0.5 * cfg.outlier_mm)]


def _propose(hand: _Hand, rows: _Rows) -> tuple[dict[tuple, list[int]], list[list[int]]]:
    """Hypotheses ``("swap", i, j)`` / ``("drop", k)`` / ``("drop2", k, l)`` -> rows.

    Returns the hypotheses with the rows they are tested on, and each row's fingers
    holding an outlier.
    """
    cfg = hand.cfg
    allowed = hand.partners()
    hyps: dict[tuple, list[int]] = {}
    flagged: list[list[int]] = []
    for k in range(rows.frames.size):
        fl = sorted(hand.chains(np.flatnonzero(rows.out[k])))
        flagged.append(fl)
        with np.errstate(invalid="ignore"):
            high = hand.fmask & ((rows.res[k] >= 0.5 * rows.thr[k])
                                 | (rows.dev[k] >= 0.5 * cfg.outlier_mm))
        for c in fl:
            mk = hand.in_finger(c)
            i = int(mk[np.argmax(np.where(rows.out[k, mk], np.nan_to_num(rows.res[k, mk]),
                                          -np.inf))])
            if cfg.repair_swaps:
                partners = np.flatnonzero(allowed[i] & high)
                by_res = np.argsort(-np.nan_to_num(rows.res[k, partners], nan=-1.0))
                for j in partners[by_res][:cfg.max_partners].tolist():
                    hyps.setdefault(("swap", *sorted((i, j))), []).append(k)
            if cfg.reject_outliers:
                order = _drop_candidates(hand, rows, k, mk, high)
                for m in order:
                    hyps.setdefault(("drop", m), []).append(k)
                if cfg.max_rejected >= 2:
                    c3 = sorted(order, key=lambda m: -rows.dev[k, m])[:3]
                    for a in range(len(c3)):
                        for b in range(a + 1, len(c3)):
                            hyps.setdefault(("drop2", *sorted((c3[a], c3[b]))), []).append(k)
    return hyps, flagged


def _judge(hand: _Hand, X: np.ndarray, rows: _Rows, hyps: dict[tuple, list[int]]
           ) -> list[list[tuple[float, tuple]]]:
    """Per row, the fitting hypotheses as ``(largest residual [mm], key)``.

    Each hypothesis is re-solved on its rows and judged on the fingers it touches
    (with the palm fixed a finger's residuals depend on its own markers only): no
    outlier left there, at least one marker left there to judge (dropping a finger's
    last marker fits nothing: a lone tip marker that the finger cannot reach is
    unresolved, not rejected), and for a swap their worst residual at least halved.
    """
    base = np.where(hand.fmask[None, :], rows.res, np.nan)
    options: list[list[tuple[float, tuple]]] = [[] for _ in range(rows.frames.size)]
    for key, ks in hyps.items():
        idx = np.array(ks)
        touched = np.isin(hand.fingers, sorted(hand.chains(key[1:])))
        rr = _refit(hand.model, _apply(X[rows.frames[idx]], key), hand.ik, rows.angles[idx],
                    touched)
        with np.errstate(invalid="ignore"):
            ok = ~(rr > rows.thr[idx, None]).any(axis=1)
        mx = np.max(np.where(np.isfinite(rr), rr, -np.inf), axis=1)
        ok &= np.isfinite(mx)  # a drop that leaves its finger no marker fits nothing
        if key[0] == "swap":
            before = np.max(np.where(np.isfinite(base[idx]) & touched[None, :], base[idx],
                                     -np.inf), axis=1)
            ok &= mx < 0.5 * before
        for n in np.flatnonzero(ok).tolist():
            options[int(idx[n])].append((float(mx[n]), key))
    return options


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


def _choose(hand: _Hand, options: list, c: int, todo: set[int], dev: np.ndarray):
    """The hypothesis repairing finger ``c`` (touching no finger already repaired), or None."""
    mine = [o for o in options if c in hand.chains(o[1][1:])
            and hand.chains(o[1][1:]) <= todo | {c}]
    swaps = [o for o in mine if o[1][0] == "swap"]
    drops = [o for o in mine if o[1][0] == "drop"]
    drops2 = [o for o in mine if o[1][0] == "drop2"]
    best_swap = min(swaps, key=lambda o: o[0]) if swaps else None
    best_drop = _best_drop(drops, dev, hand.cfg)
    if best_swap is not None and not _ghost_not_swap(best_swap, best_drop, dev, hand.cfg):
        return best_swap[1]
    if best_drop is not None:
        return best_drop[1]
    if drops2:
        return max(drops2, key=lambda o: dev[o[1][1]] + dev[o[1][2]])[1]
    return None


def _unresolved(hand: _Hand, X: np.ndarray, report: RepairReport, rows: _Rows, k: int, c: int
                ) -> None:
    """Finger ``c`` of row ``k`` has an outlier that no hypothesis removes.

    A residual below :data:`GROSS_FACTOR` times the threshold on markers that all stay on
    their trajectories is the detection solve's noise: left alone.  Otherwise the frame
    is unresolved (not converged), and a sample far off its own trajectory still goes,
    so that the filter does not spread it over the neighbouring frames.
    """
    cfg, f, mk = hand.cfg, int(rows.frames[k]), hand.in_finger(c)
    worst_res = float(np.nanmax(np.r_[rows.res[k, mk], 0.0]))
    m = int(mk[np.argmax(rows.dev[k, mk])])
    if worst_res < GROSS_FACTOR * rows.thr[k] and rows.dev[k, m] < 0.5 * cfg.outlier_mm:
        return
    if cfg.reject_outliers and rows.dev[k, m] >= cfg.outlier_mm and not hand.keep[f, m]:
        X[f, m] = np.nan
        report.rejected[f, m] = True
    report.unresolved[f] = True


def _decide(hand: _Hand, X: np.ndarray, report: RepairReport, rows: _Rows,
            flagged: list[list[int]], options: list[list[tuple[float, tuple]]]) -> None:
    """Apply, frame by frame and finger by finger, the chosen hypotheses (writes X, report)."""
    for k in range(rows.frames.size):
        f = int(rows.frames[k])
        todo = set(flagged[k])
        while todo:
            c = min(todo)
            pick = _choose(hand, options[k], c, todo, rows.dev[k])
            if pick is None:
                _unresolved(hand, X, report, rows, k, c)
                todo.discard(c)
                continue
            if pick[0] == "swap":
                a, b = pick[1], pick[2]
                X[f, [a, b]] = X[f, [b, a]]
                report.swapped[f] = True
                report.swap_pair[f] = (a, b)
            else:
                X[f, list(pick[1:])] = np.nan
                report.rejected[f, list(pick[1:])] = True
            todo -= hand.chains(pick[1:])


def _run(hand: _Hand, X: np.ndarray, report: RepairReport, rows: _Rows) -> None:
    """One repair pass on ``rows``: propose, judge, decide (writes X and the report)."""
    if rows.frames.size == 0:
        return
    hyps, flagged = _propose(hand, rows)
    _decide(hand, X, report, rows, flagged, _judge(hand, X, rows, hyps))


# --- the two passes -------------------------------------------------------------------

def _outliers(hand: _Hand, res: np.ndarray, thr: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """(F, M) finger markers above the threshold or in a ghost segment."""
    with np.errstate(invalid="ignore"):
        return ((res > thr[:, None]) | (seg >= hand.cfg.outlier_mm)) & hand.fmask[None, :]


def _drop_lone_ghosts(hand: _Hand, X: np.ndarray, report: RepairReport, seg: np.ndarray
                      ) -> np.ndarray:
    """Reject the samples of ghost segments that no possible swap partner shares.

    A marker that jumped off its trajectory and back by ``outlier_mm`` while no marker
    of its own or a neighbouring finger did is a ghost, whatever the fit says: its
    samples go before the hypotheses, so that an artefact in the same frames on a
    neighbouring finger (a swap) is repaired on its own.  A short swap (segments on
    both of its markers) is left to the hypotheses.  Returns ``seg`` without them.
    """
    cfg = hand.cfg
    on = (seg >= cfg.outlier_mm) & hand.fmask[None, :]
    if not on.any():
        return seg
    shared = (on.astype(np.int64) @ hand.partners().astype(np.int64)) > 0
    lone = on & ~shared & ~hand.keep & np.isfinite(X[:, :, 0])
    X[lone] = np.nan
    report.rejected[lone] = True
    return np.where(lone, 0.0, seg)


def _first_pass(hand: _Hand, X: np.ndarray, report: RepairReport, seg: np.ndarray):
    """Detection solve of every frame, then repairs where an outlier is; the solve."""
    base = _solve(hand.model, X, hand.ik, None)
    res = np.where(np.isfinite(X[:, :, 0]), base.residuals_mm, np.nan)
    thr = _thresholds(res, hand.fmask, hand.cfg)
    out = _outliers(hand, res, thr, seg)
    frames = np.flatnonzero(out.any(axis=1))
    if frames.size:
        _run(hand, X, report, _Rows(frames, res[frames], thr[frames], out[frames],
                                    base.angles[frames], _off_trajectory(hand, X, frames, seg)))
    return base, frames


def _zone(seeds: np.ndarray, T: int, h: int) -> np.ndarray:
    """Frames within ``h`` of a seed."""
    zone = np.zeros(T, bool)
    for d in range(-h, h + 1):
        zone[np.clip(seeds + d, 0, T - 1)] = True
    return np.flatnonzero(zone)


def _second_pass(hand: _Hand, X: np.ndarray, report: RepairReport, base, seeds: np.ndarray,
                 seg: np.ndarray) -> None:
    """Repairs again around ``seeds``, on the repaired markers.

    A ghost that the finger's fit absorbs (residual below the threshold) still stands
    off its own trajectory; the filter would otherwise spread it over the neighbouring
    frames.
    """
    cfg, fmask = hand.cfg, hand.fmask
    zone_f = _zone(seeds, X.shape[0], cfg.median_frames // 2)
    # re-solve only the zone's runs of frames that hold a first-pass repair: elsewhere the
    # markers are those of the detection solve, whose fit stands (a re-solve there would
    # differ by the solver's tolerance only, ~1e-7 mm)
    res_z, ang_z = base.residuals_mm[zone_f], base.angles[zone_f]
    run_id = np.cumsum(np.r_[True, np.diff(zone_f) > 1])
    hit = np.unique(run_id[report.swapped[zone_f] | report.rejected[zone_f].any(axis=1)])
    redo = np.flatnonzero(np.isin(run_id, hit))
    if redo.size:
        again = _solve(hand.model, X[zone_f[redo]], hand.ik, _q0(ang_z[redo]))
        res_z[redo], ang_z[redo] = again.residuals_mm, again.angles
    res2 = np.where(np.isfinite(X[zone_f, :, 0]), res_z, np.nan)
    thr2 = _thresholds(res2, fmask, cfg)
    seg2 = hand.segments(X)[0] if redo.size else seg  # the markers changed: again
    with np.errstate(invalid="ignore"):
        raised = (res2 > 0.5 * thr2[:, None]) & fmask[None, :]
    # the trajectory deviation only where a residual is raised or a segment is: elsewhere
    # no marker can be an outlier (out2 below), so its rows are unused
    cand = np.flatnonzero(raised.any(axis=1) | (seg2[zone_f] > 0).any(axis=1))
    dev2 = np.zeros(res2.shape)
    if cand.size:
        dev2[cand] = _off_trajectory(hand, X, zone_f[cand], seg2)
    # off its own trajectory and with a raised residual (both evidences: a fast motion
    # sampled slowly also leaves the running median, but fits), or in a ghost segment
    far = (dev2 >= cfg.outlier_mm) & raised
    far[report.swapped[zone_f]] = False  # a repaired swap's own edges are not ghosts
    out2 = _outliers(hand, res2, thr2, seg2[zone_f]) | (far & fmask[None, :])
    sel = np.flatnonzero(out2.any(axis=1))
    report.unresolved[zone_f[sel]] = False  # decided again below
    _run(hand, X, report, _Rows(zone_f[sel], res2[sel], thr2[sel], out2[sel], ang_z[sel],
                                dev2[sel]))


def repair_markers(model, markers: np.ndarray, /, *, config: RobustConfig | None = None,
                   ik_config: IKConfig | None = None, filled: np.ndarray | None = None,
                   T_H_MC: np.ndarray | None = None) -> tuple[np.ndarray, RepairReport]:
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
        Solver settings of the detection solves; their tolerances at least
        :data:`DETECT_TOL`.
    filled : ndarray (T, M) bool, optional
        Samples filled by the gap step (already flagged, interpolated): never dropped
        (a swap may still exchange them).
    T_H_MC : ndarray (T, 4, 4), optional
        Capture -> palm frame transforms of the frames (the palm registration's): ghost
        jumps are then judged in the capture frame and running medians in a steady palm
        frame (the pose averaged over :data:`STEADY_FRAMES` frames), free of the
        registration's jitter (strongly recommended: without them a fingertip's jitter
        can pass for a jump).

    Returns
    -------
    markers : ndarray (T, M, 3)
        A copy with swapped samples exchanged back and rejected samples ``NaN``.
    report : RepairReport
    """
    cfg = config or RobustConfig()
    X = np.array(markers, dtype=float, copy=True)
    T, M = X.shape[:2]
    report = RepairReport(np.zeros(T, bool), np.full((T, 2), -1, np.int64),
                          np.zeros((T, M), bool), np.zeros(T, bool))
    if T == 0 or not (cfg.repair_swaps or cfg.reject_outliers):
        return X, report
    keep = np.zeros((T, M), bool) if filled is None else np.asarray(filled, bool)
    pose = None if T_H_MC is None else np.asarray(T_H_MC, float)
    ik = ik_config or IKConfig()
    ik = replace(ik, tol_step=max(ik.tol_step, DETECT_TOL[0]),
                 tol_cost=max(ik.tol_cost, DETECT_TOL[1]))
    hand = _Hand(model, ik, cfg, marker_fingers(model), keep, pose)
    seg, jumps = hand.segments(X)
    if cfg.reject_outliers:
        seg = _drop_lone_ghosts(hand, X, report, seg)
    base, frames = _first_pass(hand, X, report, seg)
    seeds = np.union1d(frames, jumps)
    if seeds.size:
        _second_pass(hand, X, report, base, seeds, seg)
    return X, report
