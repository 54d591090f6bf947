"""One trial end to end: markers on disk -> joint-angle table.

Data flow (each step a pure function of the previous step's output)::

    read_markers -> match_labels -> remove_spikes -> fill_gaps (S_MC)
        -> register_palm (S_H) -> smooth (S_H) -> solve_ik
        -> subtract the reference-pose zero
        -> JointAngleTable (+ per-frame quality) and a summary

Single-sample spikes (ghost markers, swaps) are removed and gaps are filled in the
capture frame (palm markers included, so that short palm occlusions do not cost
frames); a removed spike is a 1-sample gap, filled and flagged like any other.  The
moving-average filter runs in the palm frame, as the paper does.  Palm registration,
filter and IK run block by block (:data:`CHUNK_FRAMES` frames plus filter context),
so a long trial needs little more memory than its marker array and the outputs (see
:func:`process_markers`).  Frames whose palm cannot be registered, and DoFs whose
markers are missing, are NaN in the output and flagged — never invented.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.blocks import (
    MIN_BLOCK_FRAMES,
    BlockFlags,
    block_bounds,
    clean_block,
    resolve_jobs,
    solve_parallel,
    start_pool,
)
from mocap2joints.calibration.subject import Subject
from mocap2joints.config import QualityConfig, Settings
from mocap2joints.errors import ConfigError, NoUsableFramesError
from mocap2joints.ik.solver import IKResult, IKStream
from mocap2joints.io.stream import parse_threads, release_rows
from mocap2joints.preprocess.filtering import FILTERS, chunk_margin
from mocap2joints.preprocess.gaps import GapReport
from mocap2joints.preprocess.recording import Recording, clean_recording, recording_reports
from mocap2joints.trajectories import MarkerTrajectories

if TYPE_CHECKING:
    from mocap2joints.dataset.runners import LocalPool

__all__ = ["TrialResult", "process_trial", "process_markers", "trial_quality", "CHUNK_FRAMES"]

log = logging.getLogger(__name__)

#: Frames per block of palm registration, filtering and IK (the temporaries of one
#: block: ~20 MB at 19 markers; 50,000 before issue 12: same output, +40 MB peak).
CHUNK_FRAMES = 20_000


@dataclass(frozen=True, eq=False)
class TrialResult:
    """Everything one trial produced.

    Attributes
    ----------
    table : JointAngleTable
        Angles [rad] relative to the reference pose, with quality columns.
    ik : IKResult
        Solver diagnostics (per-marker residuals, iterations, ...).
    gaps : GapReport
        What was filled, and (:attr:`GapReport.spikes`) the spikes removed before.
    extras : tuple of str
        Markers in the file that the marker set does not use (ignored, reported).
    summary : dict
        JSON-ready summary (frames, converged %, residual percentiles [mm], spikes
        removed, gaps filled, palm frames flagged, timing [s]).
    """

    table: JointAngleTable
    ik: IKResult
    gaps: GapReport
    extras: tuple[str, ...]
    summary: dict[str, Any] = field(default_factory=dict)


def process_trial(path: str | Path, subject: Subject, /, *, settings: Settings | None = None,
                  input_units: str | None = None, fmt: str | None = None,
                  chunk_frames: int = CHUNK_FRAMES, jobs: int = 1) -> TrialResult:
    """Read a marker file and convert it to joint angles.

    The recording read here belongs to the pipeline: spikes are removed and gaps
    filled in place, and the memory of the frames already converted is returned to
    the OS block by block (:func:`~mocap2joints.io.stream.release_rows`), so a long
    trial needs about the larger of its marker array and the outputs in memory.

    Parameters
    ----------
    path : path
        C3D, TRC, Qualisys TSV or wide CSV recording.
    subject : Subject
        Calibrated (or default) model and reference-pose zero offsets.
    settings : Settings
        Gap, filter, palm and IK settings.
    input_units : str, optional
        Length unit of the file when the file does not say (``--input-units``).
    fmt : str, optional
        Marker file format when the extension does not tell (``--input-format``; see
        :func:`mocap2joints.io.markers.read_markers`).
    chunk_frames : int
        Frames per block of palm registration, filtering and IK (see
        :func:`process_markers`); the result does not depend on it.
    jobs : int
        Worker processes solving the blocks in parallel (``convert --jobs``; ``1``:
        ``0`` or ``1``: this process only); see :func:`process_markers`.  The
        workers' pool starts before the file is read, so that its start-up overlaps
        the reading.

    Returns
    -------
    TrialResult
        ``summary["status"]`` is ``"ok"`` or ``"poor"`` (:func:`trial_quality`, the
        reasons in ``summary["quality"]``).

    Raises
    ------
    NoUsableFramesError
        No frame converged (a ``failed`` trial: every marker missing, wrong labels,
        wrong units...).
    """
    from mocap2joints.io import read_markers

    settings = settings or Settings()
    jobs = resolve_jobs(jobs)
    pool = start_pool(jobs) if jobs > 1 else None
    try:
        t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
        with parse_threads(jobs):  # the workers have no data yet: the parse uses the cores
            box = [read_markers(path, units=input_units, keep_zeros=settings.gaps.keep_zeros,
                                fmt=fmt)]
        t_read = time.perf_counter() - t0
        cpu_read = {"read": time.process_time() - c0, "read_main_thread": time.thread_time() - m0}
        res = _process(box, subject, settings, chunk_frames, owned=True, jobs=jobs, pool=pool)
    finally:
        if pool is not None:
            pool.close()
    if res.summary["status"] == "failed":
        raise NoUsableFramesError(res.summary["quality"]["reasons"][0], path=path)
    res.summary["timing_s"]["read"] = t_read
    if "parent_cpu_s" in res.summary.get("parallel", {}):
        res.summary["parallel"]["parent_cpu_s"].update(cpu_read)
    res.summary["timing_s"]["total"] += t_read
    return res


def process_markers(traj: MarkerTrajectories, subject: Subject, /, *,
                    settings: Settings | None = None,
                    chunk_frames: int = CHUNK_FRAMES, jobs: int = 1) -> TrialResult:
    """Convert in-memory capture-frame markers (file labels) to joint angles.

    Spikes are removed and gaps filled on the whole recording (``traj`` is not
    modified); palm registration, filtering and IK then run on blocks of
    ``chunk_frames`` frames, each filtered with a margin of context on both sides
    (:func:`~mocap2joints.preprocess.filtering.chunk_margin`) and the IK warm start carried from
    block to block, while the temporaries stay those of one block and the outputs go
    into preallocated arrays.  The result is bit for bit that of the unblocked
    computation with the moving average (exact integer window sums) or no filter;
    with the Butterworth filter (IIR) the filtered markers agree to ~1e-13 m, and the
    angles to the IK's own resolution (~1e-8 rad on weakly determined DoFs, where the
    relative-cost stop may fire one iteration earlier or later).

    With ``jobs > 1`` the blocks (``jobs`` or a multiple of it, at most ``chunk_frames``
    frames each) are solved in as many worker processes, each IK starting cold a few
    frames before its block; every seam is checked against the previous block's end
    and solved again where the two disagree, so the angles are those of the
    sequential solve within the solver's tolerance (:mod:`mocap2joints.blocks`); the
    workers remove the spikes and fill the gaps of their own block, with the context
    that gives the whole recording's samples, flags and reports.  A
    trial too short for two blocks of :data:`~mocap2joints.blocks.MIN_BLOCK_FRAMES`
    is solved in this process.  ``summary["parallel"]`` says what was done.

    Parameters
    ----------
    traj : MarkerTrajectories
        Capture-frame markers [m], labels as in the file.
    subject : Subject
        Model and reference-pose zero offsets.
    settings : Settings, optional
        Gap, filter, palm and IK settings.
    chunk_frames : int
        Frames per block (>= 1).
    jobs : int
        Worker processes (``0`` or ``1``: this process only).

    Returns
    -------
    TrialResult
    """
    jobs = resolve_jobs(jobs)
    pool = start_pool(jobs) if jobs > 1 else None
    try:
        return _process([traj], subject, settings, chunk_frames, owned=False, jobs=jobs,
                        pool=pool)
    finally:
        if pool is not None:
            pool.close()


def _process(box: list[MarkerTrajectories], subject: Subject, settings: Settings | None,
             chunk_frames: int, *, owned: bool, jobs: int = 1,
             pool: LocalPool | None = None) -> TrialResult:
    """Run the pipeline on the recording in ``box``: clean, solve block by block, assemble.

    ``box`` holds the only reference this function keeps to the recording (popped,
    so an ``owned`` recording is freed as soon as it is no longer needed).  With
    ``jobs > 1`` the blocks are solved in ``pool`` (:mod:`mocap2joints.blocks`).
    """
    settings = settings or Settings()
    chunk = _check_chunk(chunk_frames)
    n_t = box[0].n_frames
    bounds = block_bounds(n_t, jobs, min(chunk, max(1, -(-n_t // jobs))))
    in_pool = jobs > 1 and len(bounds) > 1 and bounds[0][1] >= MIN_BLOCK_FRAMES
    if in_pool and pool is None:
        raise ConfigError("jobs > 1 needs a worker pool (blocks.start_pool)")
    t = time.perf_counter()
    # in the pool, each worker removes the spikes and fills the gaps of its own block
    markers, rec = clean_recording(box.pop(), subject, settings, owned=owned, fill=not in_pool)
    timing: dict[str, float] = {"gaps": time.perf_counter() - t}
    n_m = markers.n_markers
    whole_meta = FILTERS[settings.filter.kind].whole_meta  # e.g. Butterworth's short runs
    flags = BlockFlags.empty(n_t, n_m, with_valid=whole_meta is not None)
    margin = _block_margin(settings, rec.rate)
    parallel: dict[str, Any] | None = None
    if in_pool and pool is not None:  # (checked above)
        t, c = time.perf_counter(), time.process_time()
        ik, filter_meta, parallel = solve_parallel(markers, subject.model, settings, flags, pool,
                                                   bounds, margin=margin)
        timing["blocks"] = time.perf_counter() - t
        parallel["parent_cpu_s"] = {"blocks": time.process_time() - c}
        t = time.perf_counter()
        rec = recording_reports(markers, rec, parallel.pop("spike_frames"), settings)
        timing["gaps"] += time.perf_counter() - t
        parallel["jobs"] = jobs
    else:
        if jobs > 1:
            log.info("%s: %d frames: too short for %d jobs (blocks of at least %d frames); "
                     "solved in one process", rec.source, n_t, jobs, MIN_BLOCK_FRAMES)
            parallel = {"jobs": jobs, "blocks": 1}
        ik, filter_meta, steps = _solve_sequential(markers, subject.model, settings, flags, chunk,
                                                   margin, own=rec.own)
        timing.update(steps)
    del markers  # an owned recording is released here, before the outputs are assembled
    if flags.valid is not None and whole_meta is not None:
        filter_meta.update(whole_meta(flags.valid, rate_hz=rec.rate, config=settings.filter))
        flags.valid = None
    res = _assemble(ik, flags, filter_meta, rec, subject, settings, timing)
    if parallel is not None:
        res.summary["parallel"] = parallel
    return res


def _block_margin(settings: Settings, rate_hz: float) -> int:
    """Frames of context each side of a block: the filter's, plus the robust repairs' reach."""
    margin = chunk_margin(settings.filter, rate_hz)
    if settings.robust.enabled:  # the repairs look this far around a frame (running median
        margin += 2 * (settings.robust.median_frames // 2) + 2  # and the zone around it),
        # and refill rejected samples as gaps (a gap's length and its fit context)
        margin += int(np.ceil((settings.gaps.max_gap_s + settings.gaps.context_s) * rate_hz)) + 2
    return margin


def _check_chunk(chunk_frames: Any) -> int:
    if isinstance(chunk_frames, bool) or not isinstance(chunk_frames, (int, np.integer)) \
            or chunk_frames < 1:
        raise ConfigError(f"chunk_frames must be a positive number of frames, got "
                          f"{chunk_frames!r}")
    return int(chunk_frames)


def _solve_sequential(markers: MarkerTrajectories, model, settings: Settings, flags: BlockFlags,
                      chunk: int, margin: int, *, own: bool
                      ) -> tuple[IKResult, dict[str, Any], dict[str, float]]:
    """Clean and solve the blocks in order, the IK warm start carried from block to block.

    Returns the IK result, the filter's description and the time of the cleaning
    (``palm_filter``) and IK (``ik``) steps [s].
    """
    n_t = markers.n_frames
    stream = IKStream(model, n_t, config=settings.ik, free_root=settings.palm.method == "joint")
    filter_meta: dict[str, Any] = {}
    t_palm = t_ik = 0.0
    for s in range(0, max(n_t, 1), chunk):  # (the loop always runs once)
        t1 = time.perf_counter()
        e = min(n_t, s + chunk)
        lo, hi = max(0, s - margin), min(n_t, e + margin)
        blk = clean_block(model, settings, markers.slice_frames(lo, hi), slice(s - lo, e - lo),
                          with_valid=flags.valid is not None)
        if s == 0:
            filter_meta = blk.filter_meta
        flags.put(s, blk.flags)
        t2 = time.perf_counter()
        stream.solve(s, blk.markers)
        del blk
        if own:  # frames before the next block's margin are no longer needed
            release_rows(markers.positions, e - margin)
        t_ik += time.perf_counter() - t2
        t_palm += t2 - t1
    return stream.result(), filter_meta, {"palm_filter": t_palm, "ik": t_ik}


def _assemble(ik: IKResult, flags: BlockFlags, filter_meta: dict[str, Any], rec: Recording,
              subject: Subject, settings: Settings, timing: dict[str, float]) -> TrialResult:
    """Angles relative to the reference pose, quality columns, meta and the summary."""
    model = subject.model
    angles = ik.angles - subject.zero_offsets[None, :]
    # the projected solver holds a DoF the markers push past its range exactly at the limit:
    # a constant at a limit is a flag, not a measurement (undetermined DoFs are NaN, not held)
    at_limit = ik.at_limits & ik.determined
    posterior: dict[str, Any] = {}
    extra_quality: dict[str, np.ndarray] = {}
    if settings.posterior.active:  # --prior / --uncertainty (ik.posterior)
        from mocap2joints.ik.posterior import regularise

        if settings.posterior.prior is not None and not subject.calibrated:
            log.warning("--prior with an uncalibrated model: the angles are model angles, "
                        "the prior should be relative to a reference pose (use --subject)",
                        extra={"uncalibrated_prior": True})  # convert prints its own, once
        angles, extra_quality, posterior = regularise(model, ik, angles, subject.zero_offsets,
                                                      settings.posterior,
                                                      frames_ok=ik.converged & flags.palm_ok)
    quality = {
        "rms_mm": ik.rms_mm,
        "max_mm": ik.max_mm,
        "converged": ik.converged & flags.palm_ok & ~flags.unresolved,
        "filled": flags.n_filled,
        "palm_ok": flags.palm_ok,
        "iterations": ik.iterations,
        "worst_marker": ik.worst_marker,
        "at_limit": at_limit.sum(axis=1).astype(np.int32),
        "rejected": flags.rejected.sum(axis=1).astype(np.int32),
        "swapped": flags.swapped,
        **extra_quality,
    }
    table = JointAngleTable(angles, model.dof_names, rec.times, quality,
                            _table_meta(rec, subject, settings, filter_meta, posterior, flags))
    summary = _summary(table, ik, rec.gaps, flags.palm_ok, rec.extras, timing)
    summary["lost_samples"] = _lost_summary(rec.src_meta.get("lost_samples"), rec.file_labels)
    summary["robust"] = _robust_summary(settings, model.marker_names, rec.times, flags.swapped,
                                        flags.swap_pair, flags.rejected, flags.unresolved)
    summary["at_limit_frames"] = int((quality["at_limit"] > 0).sum())
    summary["at_limit_dofs"] = _limit_summary(at_limit, model.dof_names, settings.quality)
    summary["calibrated"] = bool(subject.calibrated)
    _judge(summary, settings, n_converged=int(quality["converged"].sum()),
           n_frames=table.n_frames, n_palm_flagged=int((~flags.palm_ok).sum()))
    if posterior:
        summary["posterior"] = posterior
    return TrialResult(table, ik, rec.gaps, rec.extras, summary)


def _table_meta(rec: Recording, subject: Subject, settings: Settings,
                filter_meta: dict[str, Any], posterior: dict[str, Any], flags: BlockFlags
                ) -> dict[str, Any]:
    """The angle table's metadata (source, zero, filter, robust flags...)."""
    model = subject.model
    return {
        "source": rec.src_meta.get("source"),
        "format": rec.src_meta.get("format"),
        "quality_units": {"rms_mm": "mm", "max_mm": "mm", "time": "s"},
        "zero": "angles are relative to the subject's reference pose (q - zero_offsets)"
        if subject.calibrated else "angles are model angles (no reference-pose calibration)",
        "zero_offsets_rad": [float(v) for v in subject.zero_offsets],
        "subject": subject.name,
        "model_digest": model.digest,
        "marker_names": list(model.marker_names),
        "spikes": rec.spikes.to_dict(),
        "filter": filter_meta or None,
        "palm_method": settings.palm.method,
        "rate_hz": rec.rate,
        **({"posterior": posterior} if posterior else {}),
        **({"robust_flags": _robust_flags(model.marker_names, flags.swapped, flags.swap_pair,
                                          flags.rejected)}
           if settings.robust.enabled else {}),
    }


def _judge(summary: dict[str, Any], settings: Settings, *, n_converged: int, n_frames: int,
           n_palm_flagged: int) -> None:
    """Set ``summary["status"]`` and ``summary["quality"]`` (``failed``: no frame converged)."""
    status, reasons = trial_quality(summary, settings.quality)
    if n_converged == 0:  # process_trial raises NoUsableFramesError with the first reason
        status = "failed"
        reasons.insert(0, f"no usable frame: 0 of {n_frames} frames converged "
                       f"({n_palm_flagged} without a registered palm; RMS residual p50 "
                       f"{_fmt(summary['residual_rms_mm']['p50'])} mm); check the marker labels, "
                       "the length units and the marker set")
    summary["status"] = status
    summary["quality"] = {"status": status, "reasons": reasons,
                          "thresholds": {
                              "min_converged_pct": settings.quality.min_converged_pct,
                              "max_rms_p50_mm": settings.quality.max_rms_p50_mm,
                              "max_rms_p95_mm": settings.quality.max_rms_p95_mm}}


def _robust_summary(settings: Settings, names, times: np.ndarray, swapped: np.ndarray,
                    pair: np.ndarray, rejected: np.ndarray, unresolved: np.ndarray
                    ) -> dict[str, Any]:
    """Swaps repaired (spans of consecutive frames with one pair) and samples rejected."""
    spans: list[dict[str, Any]] = []
    idx = np.flatnonzero(swapped)
    if idx.size:
        # a new span where the frames stop being consecutive or the pair changes
        cut = np.flatnonzero((np.diff(idx) != 1) | (pair[idx[1:]] != pair[idx[:-1]]).any(axis=1))
        for a, b in zip(np.r_[0, cut + 1], np.r_[cut, idx.size - 1], strict=True):
            f0, f1 = int(idx[a]), int(idx[b])
            spans.append({"markers": [names[int(k)] for k in pair[f0]], "frames": [f0, f1 + 1],
                          "time_s": [float(times[f0]), float(times[f1])]})
    counts = rejected.sum(axis=0)
    return {
        "enabled": settings.robust.enabled,
        "swapped_frames": int(swapped.sum()),
        "swaps": spans,
        "rejected_samples": {names[k]: int(c) for k, c in enumerate(counts) if c},
        "rejected_frames": int(rejected.any(axis=1).sum()),
        "unresolved_frames": int(unresolved.sum()),
        "units": {"frames": "[start, stop) frame indices", "time_s": "s"},
    }


def _robust_flags(names, swapped: np.ndarray, pair: np.ndarray, rejected: np.ndarray
                  ) -> dict[str, Any]:
    """Per-marker flags of robust IK for the table's meta (runs of frames, JSON-ready).

    ``swaps``: ``{"markers": [a, b], "frames": [start, stop)}`` per run of frames in
    which the labels ``a`` and ``b`` were exchanged (repaired); ``rejected``: per marker,
    the ``[start, stop)`` runs of frames whose sample was rejected.
    """
    def runs(mask: np.ndarray) -> list[list[int]]:
        d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
        return [[int(a), int(b)] for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1),
                                                  strict=True)]

    swaps = []
    for a, b in sorted({(int(i), int(j)) for i, j in pair[swapped]}):
        on = swapped & (pair[:, 0] == a) & (pair[:, 1] == b)
        swaps += [{"markers": [names[a], names[b]], "frames": r} for r in runs(on)]
    swaps.sort(key=lambda s: s["frames"][0])
    return {"swaps": swaps,
            "rejected": {names[m]: runs(rejected[:, m]) for m in range(rejected.shape[1])
                         if rejected[:, m].any()},
            "units": {"frames": "[start, stop) frame indices"}}


def _limit_summary(at_limit: np.ndarray, dofs, cfg: QualityConfig) -> dict[str, float]:
    """DoFs at a limit in more than ``cfg.at_limit_report_pct`` % of frames -> that %."""
    n = at_limit.shape[0]
    if n == 0:
        return {}
    pct = 100.0 * at_limit.mean(axis=0)
    return {d: round(float(p), 2) for d, p in zip(dofs, pct, strict=True)
            if p > cfg.at_limit_report_pct}


def trial_quality(summary: dict[str, Any], config: QualityConfig | None = None, /
                  ) -> tuple[str, list[str]]:
    """``("ok" | "poor", reasons)`` of a converted trial from its summary.

    ``poor`` when fewer than ``config.min_converged_pct`` % of frames converged or
    the per-frame RMS residual's median or 95th percentile exceeds its threshold
    [mm]; each reason is one human-readable line.
    """
    cfg = config or QualityConfig()
    reasons = []
    conv = float(summary.get("converged_pct") or 0.0)
    if conv < cfg.min_converged_pct:
        reasons.append(f"{conv:.1f} % of frames converged (< {cfg.min_converged_pct:g} %)")
    r = summary.get("residual_rms_mm") or {}
    for key, lim in (("p50", cfg.max_rms_p50_mm), ("p95", cfg.max_rms_p95_mm)):
        v = r.get(key)
        if v is not None and v > lim:
            reasons.append(f"RMS residual {key} {v:.2f} mm (> {lim:g} mm)")
    return ("poor" if reasons else "ok"), reasons


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def _lost_summary(lost: dict[str, Any] | None, file_labels: dict[str, str]) -> dict[str, Any]:
    """Lost samples (exact zeros, out of range, invalid) per marker-set marker, from the reader's count."""
    if not lost:
        return {"zero": {}, "out_of_range": {}, "invalid": {}, "total": 0}
    by_label = {lab: name for name, lab in file_labels.items()}
    out: dict[str, Any] = {}
    for kind in ("zero", "out_of_range", "invalid"):  # invalid: C3D residual < 0
        out[kind] = {by_label.get(lab, lab): n for lab, n in lost.get(kind, {}).items()
                     if lab in by_label}
    out["total"] = int(sum(sum(out[k].values()) for k in ("zero", "out_of_range", "invalid")))
    out["keep_zeros"] = lost.get("keep_zeros", False)
    return out


def _summary(table: JointAngleTable, ik: IKResult, gaps: GapReport, palm_ok: np.ndarray,
             extras, timing: dict[str, float]) -> dict[str, Any]:
    n = table.n_frames
    conv = table.quality["converged"]
    rms = ik.rms_mm[np.isfinite(ik.rms_mm)]

    def pct(p):
        return float(np.percentile(rms, p)) if rms.size else None

    total = float(sum(timing.values()))
    return {
        "frames": int(n),
        "converged_pct": float(100.0 * conv.mean()) if n else 0.0,
        "palm_flagged_frames": int((~palm_ok).sum()),
        "residual_rms_mm": {"p50": pct(50), "p95": pct(95), "max": pct(100)},
        "spikes_removed": int(gaps.spikes_removed),
        "gaps_filled_samples": int(gaps.samples_filled),
        "gaps": gaps.to_dict(),
        "undetermined_dof_frames": {d: int((~ik.determined[:, i]).sum())
                                    for i, d in enumerate(table.dof_names)},
        "extra_markers": list(extras),
        "timing_s": {**timing, "total": total},
        "frames_per_s": float(n / total) if total > 0 else None,
        "units": {"residual_rms_mm": "mm", "timing_s": "s"},
    }
