"""Blocks of a trial: the per-block stages, and the parallel solve of ``convert --jobs``.

A trial is converted block by block: :func:`clean_block` runs palm registration, the
robust repairs and the filter on a block plus a margin of context on both sides (the
filter's and the repairs' reach, computed by the pipeline), so that a block's cleaned
markers are those of the whole recording (see
:func:`mocap2joints.pipeline.process_markers`).  The IK is the only stage with a memory
across blocks: every frame starts from the previous frame's solution (the warm start),
the first frame of a trial from the neutral pose.

Parallel solve (:func:`solve_parallel`, ``jobs > 1``)
-----------------------------------------------------
The frames are cut into blocks of equal length (:func:`block_bounds`: at most
``block_frames`` each, a multiple of ``jobs`` of them), solved in worker processes
(:class:`mocap2joints.dataset.runners.LocalPool`, the pool ``batch`` uses).  Every
block but the first starts *cold* (from the neutral pose, as the trial's first frame
does) :data:`OVERLAP_FRAMES` frames before its first frame: those frames are solved
twice, and the block's copy is discarded, so that what is kept was solved from a
warm start that has converged past the cold one.

*Seam check.*  The warm start a block has reached at its first frame is compared
with the one the previous block ended with (every joint, including the values held
for undetermined DoFs); where they differ by more than :data:`SEAM_TOL_RAD` (the cold
start found another local minimum and has not left it yet, or a stretch without
markers covers the overlap, during which the sequential solve holds older values), the
block is solved again in the calling process, warm-started from the previous block's
end -- exactly what the sequential solve does.  The result is therefore that of the
sequential solve within the solver's tolerance (the stop on the step, 1e-10 rad, or
on the relative cost, which leaves ~1e-8 rad on weakly determined DoFs), and every
seam is checked, not assumed.

The cleaning stages (palm, repairs, filter) of a block see the same margin in both
modes, so a ghost or a swap that spans a block boundary is repaired the same way on
both sides of it (the robust repairs look no farther than that margin).

In the parallel solve the workers also remove the spikes and fill the gaps of their
block (the parent does not clean the whole recording first): with
:func:`~mocap2joints.preprocess.gaps.fill_reach` more frames of context, a block's
samples are those of the whole recording's removal and filling, and the parent
reports on the whole recording from the spikes the workers found
(:func:`~mocap2joints.preprocess.gaps.report_gaps`).
"""

from __future__ import annotations

import logging
import os
import pickle
import time
import uuid
from collections import deque
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from mocap2joints.config import Settings
from mocap2joints.errors import ConfigError, IKError
from mocap2joints.ik.evidence import refill_rejected
from mocap2joints.ik.robust import repair_markers
from mocap2joints.ik.solver import IKResult, IKStream
from mocap2joints.preprocess.filtering import smooth
from mocap2joints.preprocess.frames import register_palm
from mocap2joints.preprocess.gaps import clean_gaps, fill_reach
from mocap2joints.trajectories import MarkerTrajectories

if TYPE_CHECKING:
    from mocap2joints.dataset.runners import LocalPool

__all__ = ["BlockFlags", "CleanBlock", "clean_block", "block_bounds",
           "resolve_jobs", "start_pool", "solve_parallel", "OVERLAP_FRAMES", "SEAM_TOL_RAD",
           "MIN_BLOCK_FRAMES"]

log = logging.getLogger("mocap2joints.pipeline")

#: Frames solved twice before each block but the first (0.25 s at 480 Hz); measured on
#: noisy synthetic trials, a cold start agrees with the warm chain to ~1e-14 rad after
#: at most a few frames, so a seam rarely needs the re-solve.
OVERLAP_FRAMES = 120
#: Largest difference [rad] of the warm starts at a seam (see the module docstring).
#: Both warm starts come out of the same deterministic solve of the same frames (the
#: cold chain has caught up with the warm one), so their difference shrinks with each
#: frame instead of adding up the two stops' distances to the optimum (up to the
#: relative-cost stop's ~1e-8 rad, ~4e-8 rad with the joint palm's kernel): measured
#: 1.3e-15 rad at most on the tests' trials and on 40 s noisy 16-block trials.  A seam
#: over it costs a serial re-solve of that block, never a different result.
SEAM_TOL_RAD = 1e-7
#: Shortest block worth a worker process [frames]; a shorter trial is solved in one process.
MIN_BLOCK_FRAMES = 1000


def resolve_jobs(jobs: Any) -> int:
    """Worker processes for ``jobs``: ``0`` and ``1`` both solve in this process.

    ``0`` means "in this process", as it does for ``batch --jobs``; give the number of
    cores (``os.cpu_count()``) to use them all.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 0:
        raise ConfigError(f"jobs must be a whole number >= 0 (0 or 1 = this process, "
                          f"N = N worker processes), got {jobs!r}")
    return max(int(jobs), 1)


def start_pool(jobs: int) -> LocalPool:
    """The local pool of ``jobs`` workers (its server starts importing the pipeline now)."""
    from mocap2joints.dataset.runners import LocalPool

    return LocalPool(jobs)


def block_bounds(n_frames: int, jobs: int, block_frames: int) -> list[tuple[int, int]]:
    """``[start, stop)`` of equal blocks: at most ``block_frames``, a multiple of ``jobs``."""
    if n_frames <= 0:
        return [(0, 0)]
    n_blocks = jobs * -(-n_frames // (jobs * block_frames))
    size = -(-n_frames // n_blocks)
    return [(s, min(n_frames, s + size)) for s in range(0, n_frames, size)]


@dataclass(eq=False)
class BlockFlags:
    """Per-frame flags of the cleaning stages (whole recording, or one block).

    Attributes
    ----------
    palm_ok : ndarray (T,) bool
        The palm was registered.
    swapped : ndarray (T,) bool
        A label swap was repaired.
    swap_pair : ndarray (T, 2) int
        The two markers exchanged (``-1``: none).
    rejected : ndarray (T, M) bool
        Samples rejected as outliers (then filled and flagged).
    unresolved : ndarray (T,) bool
        An outlier no repair removed.
    n_filled : ndarray (T,) int32
        Filled samples among the markers used.
    valid : ndarray (T, M) bool or None
        Measured or filled samples, for filters that describe the whole recording
        (:attr:`~mocap2joints.preprocess.filtering.FilterKind.whole_meta`).
    """

    palm_ok: np.ndarray
    swapped: np.ndarray
    swap_pair: np.ndarray
    rejected: np.ndarray
    unresolved: np.ndarray
    n_filled: np.ndarray
    valid: np.ndarray | None

    @classmethod
    def empty(cls, n_frames: int, n_markers: int, *, with_valid: bool) -> BlockFlags:
        """All clear (no swap, nothing rejected, palm not yet registered)."""
        return cls(np.zeros(n_frames, bool), np.zeros(n_frames, bool),
                   np.full((n_frames, 2), -1, np.int64), np.zeros((n_frames, n_markers), bool),
                   np.zeros(n_frames, bool), np.zeros(n_frames, np.int32),
                   np.zeros((n_frames, n_markers), bool) if with_valid else None)

    def put(self, start: int, block: BlockFlags) -> None:
        """Copy a block's flags into frames ``start : start + len(block)``."""
        for f in fields(self):
            mine, theirs = getattr(self, f.name), getattr(block, f.name)
            if mine is not None:
                mine[start:start + theirs.shape[0]] = theirs

    def tail(self, start: int) -> BlockFlags:
        """The flags of frames ``start:`` (views)."""
        return BlockFlags(self.palm_ok[start:], self.swapped[start:], self.swap_pair[start:],
                          self.rejected[start:], self.unresolved[start:],
                          self.n_filled[start:],
                          None if self.valid is None else self.valid[start:])


@dataclass(eq=False)
class CleanBlock:
    """One block after palm registration, repairs and filter.

    Attributes
    ----------
    markers : ndarray (n, M, 3)
        Filtered palm-frame markers S_H [m] of the block's own frames.
    flags : BlockFlags
        Flags of those frames.
    filter_meta : dict
        The filter's description (``meta["filter"]`` of the smoothed markers).
    """

    markers: np.ndarray
    flags: BlockFlags
    filter_meta: dict[str, Any]


def clean_block(model, settings: Settings, window: MarkerTrajectories, core: slice, *,
                with_valid: bool) -> CleanBlock:
    """Palm registration, robust repairs and filter of ``window``; the ``core`` frames out.

    ``window`` is the block plus the pipeline's margin of frames of context each side
    (capture frame S_MC, gaps filled); the context is cleaned too, and dropped.
    """
    ms = model.markerset
    palm = register_palm(window, ms.palm, ms.offsets[ms.palm_indices], config=settings.palm,
                         weights=ms.weights[ms.palm_indices])
    in_hand = palm.markers
    n = core.stop - core.start
    flags = BlockFlags.empty(n, window.n_markers, with_valid=False)
    if settings.robust.enabled:  # outliers and swaps out before the filter smears them
        fixed, rep = repair_markers(model, in_hand.positions, config=settings.robust,
                                    ik_config=settings.ik, filled=in_hand.filled,
                                    T_H_MC=palm.T_H_MC)
        in_hand = in_hand.replace(positions=fixed)
        if rep.rejected.any():  # a rejected sample is a removed spike: filled, flagged
            in_hand = refill_rejected(in_hand, rep.rejected, T_H_MC=palm.T_H_MC,
                                      config=settings.gaps)
        flags.swapped, flags.swap_pair = rep.swapped[core], rep.swap_pair[core]
        flags.rejected, flags.unresolved = rep.rejected[core], rep.unresolved[core]
        del fixed, rep
    in_palm = smooth(in_hand, config=settings.filter)
    X = in_palm.positions[core]
    flags.palm_ok = palm.ok[core]
    flags.n_filled = (in_palm.filled[core] & np.isfinite(X[:, :, 0])).sum(axis=1).astype(np.int32)
    if with_valid:
        flags.valid = np.isfinite(in_hand.positions[core, :, 0])
    return CleanBlock(X, flags, dict(in_palm.meta.get("filter") or {}))


# ------------------------------------------------------------------ parallel solve
def _ik_tail(ik: IKResult, start: int) -> IKResult:
    """``ik`` without its first ``start`` frames."""
    return replace(ik, **{f.name: getattr(ik, f.name)[start:] for f in fields(ik)
                          if isinstance(getattr(ik, f.name), np.ndarray)})


def _fill_window(settings: Settings, raw: MarkerTrajectories, clean: tuple[int, int],
                 core: tuple[int, int], *, own: bool
                 ) -> tuple[MarkerTrajectories, tuple[np.ndarray, ...]]:
    """Spikes out and gaps filled in ``raw``; its frames ``clean`` and the core's spikes.

    ``raw`` reaches :func:`~mocap2joints.preprocess.gaps.fill_reach` frames beyond
    ``clean`` on each side (or the recording's end), so the samples of ``clean`` are
    those of the whole recording's spike removal and gap filling.  Returns the spikes
    removed in frames ``core`` (window indices out: relative to ``core[0]``).
    """
    cut, spikes, _, _ = clean_gaps(raw, config=settings.gaps, inplace=own)
    found = tuple(f[(f >= core[0]) & (f < core[1])] - core[0] for f in spikes.frames)
    return cut.slice_frames(*clean), found


def _solve_block(model, settings: Settings, window: MarkerTrajectories, first: int, start: int,
                 stop: int, with_valid: bool, warm_state: np.ndarray | None = None, *,
                 raw: tuple[int, int, bool]) -> dict[str, Any]:
    """Clean and solve frames ``start:stop`` of ``window`` (window indices).

    Cold: the IK starts from the neutral pose at ``first`` (the overlap ``first:start``
    is solved, then dropped); with ``warm_state``: it continues that state at ``start``.
    ``raw = (lo, hi, own)``: ``window`` still has its spikes and gaps, and frames
    ``lo:hi`` of it, once they are removed and filled, are the window to clean
    (``own``: the array may be cleaned in place, i.e. it is not the caller's); the
    spikes of ``start:stop`` are returned under ``"spikes"``.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    lo, hi, own = raw
    window, spikes = _fill_window(settings, window, (lo, hi), (start, stop), own=own)
    first, start, stop = first - lo, start - lo, stop - lo
    blk = clean_block(model, settings, window, slice(first, stop), with_valid=with_valid)
    t1 = time.perf_counter()
    seam = start - first
    free_root = settings.palm.method == "joint"
    if warm_state is None:
        stream = IKStream(model, stop - first, config=settings.ik, free_root=free_root)
        if seam:
            stream.solve(0, blk.markers[:seam])
        seam_state = stream.warm_state
        stream.solve(seam, blk.markers[seam:])
        ik = _ik_tail(stream.result(), seam)
    else:
        stream = IKStream(model, stop - start, config=settings.ik, free_root=free_root,
                          warm_state=warm_state)
        stream.solve(0, blk.markers[seam:])
        seam_state = np.asarray(warm_state, float)
        ik = stream.result()
    return {"flags": blk.flags.tail(seam), "ik": ik, "seam_state": seam_state, "spikes": spikes,
            "end_state": stream.warm_state, "filter_meta": blk.filter_meta,
            "clean_s": t1 - t0, "ik_s": time.perf_counter() - t1,
            "cpu_s": time.process_time() - c0, "pid": os.getpid()}


_WORKER_MODEL: dict[str, Any] = {}


def _block_task(token: str, payload: bytes, settings: Settings, window: MarkerTrajectories,
                first: int, start: int, stop: int, with_valid: bool, clean: tuple[int, int],
                parent_pid: int) -> dict[str, Any]:
    """A worker's block (the model is unpickled once per trial and kept).

    ``window`` is cleaned in place only in another process than ``parent_pid`` (there
    it is a copy, unpickled); run in the parent itself, it is a view of the parent's
    markers and is copied first.
    """
    model = _WORKER_MODEL.get(token)
    if model is None:
        _WORKER_MODEL.clear()
        model = _WORKER_MODEL[token] = pickle.loads(payload)  # noqa: S301 - our own parent's
    own = os.getpid() != parent_pid
    return _solve_block(model, settings, window, first, start, stop, with_valid,
                        raw=(*clean, own))


class _IKOut:
    """A whole recording's :class:`IKResult` filled block by block, in any order."""

    def __init__(self, n_frames: int):
        self.n_frames = n_frames
        self.arrays: dict[str, np.ndarray] = {}
        self.first: IKResult | None = None
        self.elapsed = 0.0

    def put(self, start: int, ik: IKResult) -> None:
        if self.first is None:
            self.first = ik
            self.arrays = {f.name: np.empty((self.n_frames, *a.shape[1:]), a.dtype)
                           for f in fields(ik) if isinstance(a := getattr(ik, f.name), np.ndarray)}
        for name, arr in self.arrays.items():
            arr[start:start + ik.n_frames] = getattr(ik, name)
        self.elapsed += ik.elapsed_s

    def result(self) -> IKResult:
        if self.first is None:  # (solve_parallel always has a block)
            raise IKError("no block of the recording was solved")
        res = replace(self.first, elapsed_s=self.elapsed, **self.arrays)  # type: ignore[arg-type]
        n_bad = int((~res.converged).sum())
        if n_bad:
            logging.getLogger("mocap2joints.ik.solver").info(
                "IK: %d of %d frames did not converge", n_bad, res.n_frames)
        return res


def solve_parallel(markers: MarkerTrajectories, model, settings: Settings, flags: BlockFlags,
                   pool: LocalPool, bounds: list[tuple[int, int]], *, margin: int
                   ) -> tuple[IKResult, dict[str, Any], dict[str, Any]]:
    """Clean and solve the blocks ``bounds`` in ``pool`` (see the module docstring).

    Each block is cleaned with ``margin`` frames of context on both sides.
    ``markers`` still have their spikes and gaps (they are not modified): each worker
    removes and fills them on its block with
    :func:`~mocap2joints.preprocess.gaps.fill_reach` more frames of context, which
    gives the samples of the whole recording's removal and filling, and the spikes
    removed (frames per marker, whole recording) are returned in the third item's
    ``"spike_frames"``.

    ``flags`` (whole recording) is filled in.  Returns the IK result of every frame,
    the filter's description and what the parallel solve did (blocks, seams solved
    again, the workers' time [s]).
    """
    n_t = markers.n_frames
    with_valid = flags.valid is not None
    windows = _block_windows(bounds, n_t, margin, fill_reach(settings.gaps, markers.rate_hz))
    token, payload = uuid.uuid4().hex, pickle.dumps(model, protocol=pickle.HIGHEST_PROTOCOL)

    def task(b: int):
        rlo, rhi, a, s, e, clean = windows[b]
        return (("block", str(b)), _block_task,
                (token, payload, settings, markers.slice_frames(rlo, rhi), a, s, e, with_valid,
                 clean, os.getpid()))

    out = _IKOut(n_t)
    got = _Collected()
    try:
        for (_, key), res in pool.run(deque(task(b) for b in range(len(bounds)))):
            if isinstance(res, BaseException):
                raise res
            got.put(int(key), res, bounds, flags, out)
    except KeyboardInterrupt:
        pool.abort()
        raise
    again = _resolve_seams(model, settings, markers, windows, bounds, got.states, flags, out,
                           with_valid=with_valid)
    return out.result(), got.filter_meta, got.info(bounds, again, markers.n_markers)


def _block_windows(bounds: list[tuple[int, int]], n_t: int, margin: int,
                   reach: int) -> list[tuple[int, int, int, int, int, tuple[int, int]]]:
    """Each block's frames to hand to a worker, and the offsets of its parts in them.

    Returns
    -------
    list of (rlo, rhi, a, s, e, (clo, chi))
        Per block: the frames ``rlo:rhi`` of the recording a worker receives (the
        cleaned window ``lo:hi`` with ``reach`` frames of gap-filling context); in
        them, the start of the solve ``a`` (the block's start less
        :data:`OVERLAP_FRAMES`, except for the first block), of the block ``s``, its
        end ``e`` and the cleaned window ``clo:chi`` (``margin`` frames of context).
    """
    windows = []
    for b, (s, e) in enumerate(bounds):
        a = max(0, s - OVERLAP_FRAMES) if b else 0
        lo, hi = max(0, a - margin), min(n_t, e + margin)
        rlo, rhi = max(0, lo - reach), min(n_t, hi + reach)
        windows.append((rlo, rhi, a - rlo, s - rlo, e - rlo, (lo - rlo, hi - rlo)))
    return windows


class _Collected:
    """What the blocks' workers returned, besides the flags and the IK result."""

    def __init__(self) -> None:
        self.states: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.spikes: dict[int, tuple[np.ndarray, ...]] = {}
        self.filter_meta: dict[str, Any] = {}
        self.worker = {"palm_filter": 0.0, "ik": 0.0, "cpu": 0.0}
        self.per_worker: dict[int, float] = {}

    def put(self, b: int, res: dict[str, Any], bounds: list[tuple[int, int]],
            flags: BlockFlags, out: _IKOut) -> None:
        """Store block ``b``'s result ``res``: flags and angles into ``flags`` and ``out``."""
        flags.put(bounds[b][0], res["flags"])
        out.put(bounds[b][0], res["ik"])
        self.states[b] = res["seam_state"], res["end_state"]
        self.spikes[b] = res["spikes"]
        if b == 0:
            self.filter_meta = res["filter_meta"]
        self.worker["palm_filter"] += res["clean_s"]
        self.worker["ik"] += res["ik_s"]
        self.worker["cpu"] += res["cpu_s"]
        self.per_worker[res["pid"]] = self.per_worker.get(res["pid"], 0.0) + res["cpu_s"]

    def info(self, bounds: list[tuple[int, int]], again: list[int],
             n_markers: int) -> dict[str, Any]:
        """What the parallel solve did (the third item :func:`solve_parallel` returns)."""
        return {"blocks": len(bounds), "block_frames": bounds[0][1] - bounds[0][0],
                "overlap_frames": OVERLAP_FRAMES, "blocks_solved_again": again,
                "worker_s": self.worker,
                "worker_cpu_s": sorted(self.per_worker.values(), reverse=True),
                "spike_frames": tuple(np.concatenate([bounds[b][0] + self.spikes[b][m]
                                                      for b in range(len(bounds))])
                                      for m in range(n_markers)),
                "units": {"worker_s": "s, summed over blocks (wall of each stage; cpu: CPU "
                          "time)",
                          "worker_cpu_s": "s, CPU time of each worker process",
                          "parent_cpu_s": "s, CPU time of this process while it read the file "
                          "(all threads; the main thread's alone) and while the blocks were "
                          "solved"}}


def _resolve_seams(model, settings: Settings, markers: MarkerTrajectories, windows: list,
                   bounds: list[tuple[int, int]],
                   states: dict[int, tuple[np.ndarray, np.ndarray]], flags: BlockFlags,
                   out: _IKOut, *, with_valid: bool) -> list[int]:
    """Solve again, in this process, each block whose cold start missed the previous end.

    A block is solved again from the previous block's end state when its state at
    the seam differs from that end by more than :data:`SEAM_TOL_RAD`; its flags and
    angles replace the worker's in ``flags`` and ``out``.  Returns the blocks solved
    again.
    """
    again = []
    end = states[0][1]
    for b in range(1, len(bounds)):
        seam, nxt = states[b]
        if np.max(np.abs(seam - end)) > SEAM_TOL_RAD:  # the cold start had not caught up
            rlo, rhi, a, s, e, clean = windows[b]
            res = _solve_block(model, settings, markers.slice_frames(rlo, rhi), a, s, e,
                               with_valid, warm_state=end, raw=(*clean, False))
            flags.put(bounds[b][0], res["flags"])
            out.put(bounds[b][0], res["ik"])
            nxt = res["end_state"]
            again.append(b)
        end = nxt
    if again:
        log.info("convert --jobs: %d of %d block seams solved again from the previous block's "
                 "end (the cold start had not converged to it)", len(again), len(bounds))
    return again
