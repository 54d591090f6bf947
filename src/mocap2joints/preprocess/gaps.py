"""Spike removal and bounded gap filling of marker trajectories, with reports.

A *gap* is a run of missing samples of one marker.  Only gaps strictly inside the
recording (a measured sample on both sides) and at most ``max_gap_s`` long are
filled; longer gaps and gaps touching the start or the end stay ``NaN`` (nothing is
extrapolated).  Each coordinate is interpolated as a function of the sample index
(uniform sampling at ``rate_hz`` is assumed) by

* ``"cubic"``: the not-a-knot cubic spline (:class:`scipy.interpolate.CubicSpline`)
  through the *measured* samples lying within ``context_s`` before and after the gap
  (samples filled by this call are never used as support, so the result does not
  depend on the order in which gaps are visited).  When fewer than 2 measured
  samples lie within the context on either side, the gap is filled linearly;
* ``"linear"``: the straight line between the two samples bounding the gap.

Both are linear maps of the support samples, ``fill = W @ support``, with ``W``
depending only on the gap length and on which context samples are measured.  ``W``
is computed once per layout and cached, and all gaps sharing a layout are filled by
one batched product, so the cost is a small constant per gap, not per sample.

*Spikes* (:func:`remove_spikes`, run before filling) are isolated single-sample
glitches -- a ghost marker, a one-frame label swap -- that a moving average would
otherwise smear into the angles.  The test works on the residual from the midpoint
of the neighbours (half the second difference),
``r[k] = x[k] - (x[k-1] + x[k+1]) / 2`` (3-vector, per marker).  Sample ``k`` is a
spike when

1. ``x[k-1]``, ``x[k]``, ``x[k+1]`` are measured and ``|r[k]| > max_spike_mm``;
2. its neighbours look like the neighbours of a single displaced sample: a
   displacement ``d`` at ``k`` gives ``r[k] = d`` and ``r[k-1] = r[k+1] = -d/2``, so
   ``|r[k+-1] + r[k]/2| <= |r[k]|/4`` is required on each side where ``r[k+-1]`` is
   defined, and it must be defined on at least one side (``x[k-2]`` or ``x[k+2]``
   measured).

Condition 2 keeps the measured neighbours of a spike (``|r| = |d|/2``, possibly
above the threshold) from being taken for spikes, also when the spike itself sits
next to a gap and cannot be tested; it rejects steps (a persistent swap, ``r``
``-D/2, +D/2``) too.  Not detected, and left in: a spike next to a gap or at an end
(one neighbour missing), and spikes closer than 3 samples on the same marker (their
residuals overlap).  On noise of sd ``s`` per coordinate, ``r`` has sd
``sqrt(1.5) s`` per coordinate (0.61 mm at 0.5 mm: 5 mm is > 8 sd in 3-D); motion
adds ``a / (2 f^2)`` (acceleration ``a`` at rate ``f``: ~0.005 mm at 480 Hz and
< 0.5 mm at 48 Hz for the ~2 m/s^2 of finger motion in grasping; the synthetic
trials, palm reach and turn included, reach 0.02 mm at 480 Hz and 1.2 mm at 48 Hz),
so the default 5 mm flags no clean sample at either rate.  It takes 23 m/s^2 to
reach 5 mm at 48 Hz (2300 m/s^2 at 480 Hz): raise ``max_spike_mm`` for fast
movements sampled slowly.
The removed samples are missing afterwards; :func:`fill_gaps` fills them as 1-sample
gaps (flagged ``filled``).
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache

import numpy as np

from mocap2joints.config import GapConfig
from mocap2joints.preprocess.gap_reports import (
    GapReport,
    MarkerGapStats,
    SpikeReport,
    _marker_stats,
)
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["MarkerGapStats", "GapReport", "SpikeReport", "fill_gaps", "fill_reach", "find_runs",
           "remove_spikes", "report_gaps"]

log = logging.getLogger(__name__)

_DEFAULT = GapConfig()  # frozen: safe to share as a default


def find_runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of ``True`` along axis 0 of a 2-D boolean mask.

    Parameters
    ----------
    mask : ndarray of bool, shape (T, M)

    Returns
    -------
    col, start, stop : ndarray of int, shape (R,)
        Run ``r`` covers ``mask[start[r]:stop[r], col[r]]``; runs are sorted by
        column, then by start.
    """
    mask = np.asarray(mask, dtype=bool)
    n_t, n_m = mask.shape
    padded = np.zeros((n_m, n_t + 2), dtype=np.int8)
    padded[:, 1:-1] = mask.T
    d = np.diff(padded, axis=1)
    col, start = np.nonzero(d == 1)
    _, stop = np.nonzero(d == -1)
    return col, start, stop


@lru_cache(maxsize=4096)
def _weights(length: int, offsets: tuple[int, ...], cubic: bool) -> np.ndarray:
    """Interpolation weights ``W`` (length, len(offsets)) for one gap layout.

    ``offsets`` are the support samples' indices relative to the gap's first
    sample (negative before the gap, ``>= length`` after it), increasing.
    """
    off = np.asarray(offsets, dtype=float)
    n_left = int((off < 0).sum())
    n_right = off.size - n_left
    j = np.arange(length, dtype=float)
    if cubic and n_left >= 2 and n_right >= 2:
        return _not_a_knot_weights(off, n_left - 1, j)
    # Linear between the samples bounding the gap (offsets -1 and length).
    w = np.zeros((length, off.size))
    a = (j + 1.0) / (length + 1.0)
    w[:, n_left - 1] = 1.0 - a
    w[:, n_left] = a
    return w


def _not_a_knot_weights(x: np.ndarray, i: int, xe: np.ndarray) -> np.ndarray:
    """Weights (len(xe), n) of the not-a-knot cubic spline through knots ``x`` (n >= 4).

    The spline of values ``y`` at ``xe`` (all inside ``[x[i], x[i+1]]``) is ``W @ y``:
    the slopes solve the spline's tridiagonal system with not-a-knot ends (third
    derivative continuous at ``x[1]`` and ``x[n-2]``), as in
    :class:`scipy.interpolate.CubicSpline` (not imported: ~0.4 s), applied to the unit
    vectors; the interval is then the cubic Hermite of its end values and slopes.
    """
    n = x.size
    h = np.diff(x)
    Dy = (np.eye(n)[1:] - np.eye(n)[:-1]) / h[:, None]  # slope of each interval, per y
    A = np.zeros((n, n))
    B = np.zeros((n, n))
    for k in range(1, n - 1):  # continuity of the second derivative at interior knots
        A[k, k - 1] = h[k]
        A[k, k] = 2.0 * (h[k - 1] + h[k])
        A[k, k + 1] = h[k - 1]
        B[k] = 3.0 * (h[k] * Dy[k - 1] + h[k - 1] * Dy[k])
    d = h[0] + h[1]  # not-a-knot at x[1]
    A[0, 0], A[0, 1] = h[1], d
    B[0] = ((h[0] + 2.0 * d) * h[1] * Dy[0] + h[0] ** 2 * Dy[1]) / d
    d = h[-1] + h[-2]  # not-a-knot at x[n-2]
    A[-1, -1], A[-1, -2] = h[-2], d
    B[-1] = ((h[-1] + 2.0 * d) * h[-2] * Dy[-1] + h[-1] ** 2 * Dy[-2]) / d
    S = np.linalg.solve(A, B)  # slopes at the knots, per unit value
    hi = h[i]
    t = (xe - x[i]) / hi
    h00 = (1.0 + 2.0 * t) * (1.0 - t) ** 2
    h10 = t * (1.0 - t) ** 2
    h01 = t * t * (3.0 - 2.0 * t)
    h11 = t * t * (t - 1.0)
    W = np.outer(h10 * hi, S[i]) + np.outer(h11 * hi, S[i + 1])
    W[:, i] += h00
    W[:, i + 1] += h01
    return np.ascontiguousarray(W)


def _seconds_to_samples(seconds: float, rate_hz: float) -> int:
    return int(math.floor(seconds * rate_hz + 1e-9))


def _spike_frames(x: np.ndarray, thr2: float, buf: np.ndarray) -> np.ndarray:
    """Spike frames of one marker (see the module docstring).

    ``x`` (T, 3) [m], ``thr2`` the squared threshold [m^2], ``buf`` (>= T-2, 3)
    scratch.  O(T) with ``buf`` and one (T-2,) array as temporaries.
    """
    n = x.shape[0] - 2  # residuals r[j] belong to sample k = j + 1
    if n < 1:
        return np.zeros(0, dtype=np.intp)
    r = buf[:n]
    np.add(x[:-2], x[2:], out=r)
    r *= -0.5
    r += x[1:-1]
    e2 = np.einsum("ij,ij->i", r, r)  # NaN where a sample of the triple is missing
    cand = np.flatnonzero(e2 > thr2)
    if cand.size == 0:
        return cand
    half = 0.5 * r[cand]
    slack2 = e2[cand] / 16.0
    ok = np.ones(cand.size, dtype=bool)
    tested = np.zeros(cand.size, dtype=bool)
    for side in (-1, 1):
        j = np.clip(cand + side, 0, n - 1)
        defined = (cand + side >= 0) & (cand + side < n) & np.isfinite(e2[j])
        d = r[j] + half
        ok &= ~defined | (np.einsum("ij,ij->i", d, d) <= slack2)
        tested |= defined
    return cand[ok & tested] + 1


def remove_spikes(
    traj: MarkerTrajectories, /, *, config: GapConfig = _DEFAULT, inplace: bool = False
) -> tuple[MarkerTrajectories, SpikeReport]:
    """Remove isolated single-sample spikes (set them missing) before gap filling.

    Sample ``k`` of a marker is removed when it lies more than
    ``config.max_spike_mm`` from the midpoint of its two measured neighbours and its
    neighbours show the signature of one displaced sample (see the module docstring
    for the test, what it does not catch, and why the threshold is safe).

    Parameters
    ----------
    traj : MarkerTrajectories
        Recording; positions (T, M, 3) [m], ``NaN`` = missing.
    config : GapConfig
        ``max_spike_mm`` [mm]; ``None`` or 0 disables (nothing removed).
    inplace : bool
        Write the ``NaN`` into ``traj.positions`` itself (for a caller that owns the
        array); otherwise the positions are copied when something is removed.
        Detection runs marker by marker with one marker's (T, 3) scratch array.

    Returns
    -------
    cleaned : MarkerTrajectories
        Spikes set to ``NaN``; ``meta["spikes"]`` holds the threshold and the total.
        Same positions array when ``inplace`` or nothing was removed.
    report : SpikeReport
        Frames removed per marker.
    """
    thr = config.max_spike_mm
    n_t, n_m = traj.n_frames, traj.n_markers
    found: list[np.ndarray] = []
    if thr:
        buf = np.empty((max(n_t - 2, 0), 3))
        thr2 = (thr * 1e-3) ** 2
        for m in range(n_m):
            found.append(_spike_frames(traj.positions[:, m], thr2, buf))
        del buf
    else:
        found = [np.zeros(0, dtype=np.intp) for _ in range(n_m)]
    report = SpikeReport(names=traj.names, frames=tuple(found), max_spike_mm=thr or None)
    pos = traj.positions
    if report.total:
        if not inplace:
            pos = pos.copy()
        for m, f in enumerate(found):
            pos[f, m] = np.nan
    log.debug("removed %d spikes (> %s mm) in %d markers x %d frames",
              report.total, thr, n_m, n_t)
    meta = dict(traj.meta)
    meta["spikes"] = {"max_spike_mm": report.max_spike_mm, "spikes_removed": report.total}
    return traj.replace(positions=pos, meta=meta), report


def fill_gaps(
    traj: MarkerTrajectories, /, *, config: GapConfig = _DEFAULT, inplace: bool = False,
    spikes: SpikeReport | None = None,
) -> tuple[MarkerTrajectories, GapReport]:
    """Fill short interior gaps of every marker.

    Parameters
    ----------
    traj : MarkerTrajectories
        Recording; positions (T, M, 3) [m], ``NaN`` = missing.
    config : GapConfig
        ``max_gap_s`` (longest gap filled [s], converted to
        ``floor(max_gap_s * rate_hz + 1e-9)`` samples), ``method`` and ``context_s``
        (support on each side [s], same conversion, at least 1 sample).
    inplace : bool
        Write the filled samples into ``traj.positions`` itself (for a caller that
        owns the array: no copy of a long recording).  Filled samples are never
        used as support, so the result is the same either way.
    spikes : SpikeReport, optional
        What :func:`remove_spikes` removed from ``traj`` before; recorded in the
        report (:attr:`GapReport.spikes`) and in ``meta["gaps"]``.  Filling does not
        depend on it.

    Returns
    -------
    filled : MarkerTrajectories
        The filled samples set and ``filled[t, m] = True`` there (OR-ed with the
        input mask); ``meta["gaps"]`` holds a summary of the report.  Its positions
        are a copy of the input's (or, with ``inplace`` or nothing to fill, the same
        array).
    report : GapReport
        Per-marker counts (gaps, filled gaps, filled samples, longest unfilled gap).
    """
    rate = traj.rate_hz
    cubic = config.method == "cubic"
    n_t, n_m = traj.n_frames, traj.n_markers

    missing = traj.missing
    max_n, ctx, col, start, stop, length, fill = _gap_runs(missing, rate, config)

    pos = traj.positions if inplace or not fill.any() else traj.positions.copy()
    filled_mask = traj.filled.copy()

    if fill.any():
        regular = fill & _full_support(col, start, stop, n_t, ctx if cubic else 1)
        _fill_regular(traj.positions, pos, filled_mask, col[regular], start[regular],
                      length[regular], n_sup=ctx if cubic else 1, cubic=cubic)
        _fill_irregular(traj.positions, pos, filled_mask, missing, col, start, stop,
                        np.flatnonzero(fill & ~regular), ctx=ctx, cubic=cubic)

    report = _report(traj.names, col, length, fill, rate, config, max_n, ctx, spikes)
    log.debug("filled %d of %d gaps (%d samples) in %d markers x %d frames",
              report.n_filled_gaps, report.n_gaps, report.samples_filled, n_m, n_t)
    meta = dict(traj.meta)
    meta["gaps"] = {
        "method": config.method,
        "max_gap_s": config.max_gap_s,
        "max_gap_samples": max_n,
        "context_samples": ctx,
        "samples_filled": report.samples_filled,
        "samples_unfilled": report.samples_unfilled,
        "spikes_removed": report.spikes_removed,
    }
    return traj.replace(positions=pos, filled=filled_mask, meta=meta), report


def clean_gaps(traj: MarkerTrajectories, /, *, config: GapConfig = _DEFAULT,
               inplace: bool = False
               ) -> tuple[MarkerTrajectories, SpikeReport, GapReport, bool]:
    """:func:`remove_spikes`, then :func:`fill_gaps` (the pipeline's order).

    ``inplace`` as for both.  Returns the cleaned trajectories, both reports and
    whether the cleaned positions are the caller's to modify (``inplace``, or
    :func:`remove_spikes` removed something and so made a copy).
    """
    cut, spikes = remove_spikes(traj, config=config, inplace=inplace)
    own = inplace or spikes.total > 0  # (then remove_spikes made a copy)
    filled, report = fill_gaps(cut, config=config, inplace=own, spikes=spikes)
    return filled, spikes, report, own


def report_gaps(missing: np.ndarray, names: tuple[str, ...], rate_hz: float, /, *,
                config: GapConfig = _DEFAULT, spikes: SpikeReport | None = None) -> GapReport:
    """The :class:`GapReport` :func:`fill_gaps` gives, from the missing mask alone.

    For a caller that fills the gaps of a recording block by block (``convert --jobs``:
    each block with enough context that its samples are filled as in the whole
    recording) and reports on the whole recording.

    Parameters
    ----------
    missing : ndarray (T, M) bool
        Missing samples before filling (spikes removed included).
    names : tuple of str
        Marker names.
    rate_hz : float
        Sampling rate [Hz].
    config : GapConfig
        As for :func:`fill_gaps`.
    spikes : SpikeReport, optional
        As for :func:`fill_gaps`.

    Returns
    -------
    GapReport
    """
    max_n, ctx, col, _, _, length, fill = _gap_runs(missing, rate_hz, config)
    return _report(tuple(names), col, length, fill, rate_hz, config, max_n, ctx, spikes)


def _gap_lengths(config: GapConfig, rate_hz: float) -> tuple[int, int]:
    """Longest filled gap and the support each side [samples] (``fill_gaps``'s conversion)."""
    return (_seconds_to_samples(config.max_gap_s, rate_hz),
            max(1, _seconds_to_samples(config.context_s, rate_hz)))


def _gap_runs(missing: np.ndarray, rate_hz: float, config: GapConfig) -> tuple[
        int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``max_n, ctx`` and the runs of ``missing``: ``col, start, stop, length, fill``.

    ``fill``: the interior runs of at most ``max_n`` samples (those :func:`fill_gaps`
    fills).
    """
    max_n, ctx = _gap_lengths(config, rate_hz)
    col, start, stop = find_runs(missing)
    length = stop - start
    fill = (start > 0) & (stop < missing.shape[0]) & (length <= max_n)
    return max_n, ctx, col, start, stop, length, fill


def _report(names: tuple[str, ...], col: np.ndarray, length: np.ndarray, fill: np.ndarray,
            rate: float, config: GapConfig, max_n: int, ctx: int,
            spikes: SpikeReport | None) -> GapReport:
    return GapReport(markers=_marker_stats(names, col, length, fill, rate),
                     method=config.method, max_gap_samples=max_n, context_samples=ctx,
                     rate_hz=rate, spikes=spikes)


def fill_reach(config: GapConfig, rate_hz: float) -> int:
    """Frames of context around a block that make its spikes and fills those of the whole.

    A filled gap is at most ``max_gap_samples`` long and its support reaches
    ``context_samples`` further; a sample's spike test reads two samples each side,
    for which 4 samples are added (twice that reach: 24 + 24 + 4 = 52 frames at
    480 Hz with the defaults); a gap that runs into the block's context edge is then
    longer than any filled gap, so it is left unfilled there as in the whole recording.
    """
    max_n, ctx = _gap_lengths(config, rate_hz)
    return max_n + ctx + 4


def _full_support(col: np.ndarray, start: np.ndarray, stop: np.ndarray, n_t: int,
                  n_sup: int) -> np.ndarray:
    """Per run: whether its ``n_sup`` context samples on each side are measured.

    Neighbouring runs of the same marker bound the measured stretch around each run.
    """
    same_prev = np.r_[False, col[1:] == col[:-1]]
    same_next = np.r_[col[:-1] == col[1:], False]
    prev_stop = np.where(same_prev, np.r_[0, stop[:-1]], 0)
    next_start = np.where(same_next, np.r_[start[1:], n_t], n_t)
    return (start - n_sup >= prev_stop) & (stop + n_sup <= next_start)


def _fill_regular(src: np.ndarray, pos: np.ndarray, filled_mask: np.ndarray, col: np.ndarray,
                  start: np.ndarray, length: np.ndarray, *, n_sup: int, cubic: bool) -> None:
    """Fill gaps with full support, all gaps of one length at once (same weights)."""
    offs = np.r_[np.arange(-n_sup, 0), np.arange(n_sup)]
    for L in np.unique(length):
        sel = np.flatnonzero(length == L)
        L = int(L)
        support = tuple(int(o) for o in np.r_[offs[:n_sup], offs[n_sup:] + L])
        w = _weights(L, support, cubic)
        rows = start[sel, None] + np.asarray(support)[None, :]
        cols = col[sel, None]
        vals = np.einsum("ln,gnc->glc", w, src[rows, cols])
        out_rows = start[sel, None] + np.arange(L)[None, :]
        pos[out_rows, cols] = vals
        filled_mask[out_rows, cols] = True


def _fill_irregular(src: np.ndarray, pos: np.ndarray, filled_mask: np.ndarray,
                    missing: np.ndarray, col: np.ndarray, start: np.ndarray, stop: np.ndarray,
                    runs: np.ndarray, *, ctx: int, cubic: bool) -> None:
    """Fill gaps with another gap or a recording end within the context, one by one."""
    n_t = missing.shape[0]
    for r in runs:
        m, s, e = int(col[r]), int(start[r]), int(stop[r])
        # Only cubic gaps can be irregular: linear support is the two
        # bounding samples, which are always measured.
        lo, hi = max(0, s - ctx), min(n_t, e + ctx)
        left = np.flatnonzero(~missing[lo:s, m]) + lo
        right = np.flatnonzero(~missing[e:hi, m]) + e
        idx = np.r_[left, right]
        w = _weights(e - s, tuple(int(i) for i in idx - s), cubic)
        pos[s:e, m] = w @ src[idx, m]
        filled_mask[s:e, m] = True
