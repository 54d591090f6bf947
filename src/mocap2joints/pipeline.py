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
from typing import Any

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.calibration.subject import Subject
from mocap2joints.config import Settings
from mocap2joints.errors import ConfigError
from mocap2joints.ik.solver import IKResult, IKStream
from mocap2joints.io.stream import release_rows
from mocap2joints.kinematics.markerset import match_labels
from mocap2joints.preprocess.filtering import chunk_margin, smooth, unfiltered_segments
from mocap2joints.preprocess.frames import register_palm
from mocap2joints.preprocess.gaps import GapReport, fill_gaps, remove_spikes
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["TrialResult", "process_trial", "process_markers", "CHUNK_FRAMES"]

log = logging.getLogger(__name__)

#: Frames per block of palm registration, filtering and IK (the temporaries of one
#: block: ~50 MB at 19 markers).
CHUNK_FRAMES = 50_000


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
                  input_units: str | None = None,
                  chunk_frames: int = CHUNK_FRAMES) -> TrialResult:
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
    chunk_frames : int
        Frames per block of palm registration, filtering and IK (see
        :func:`process_markers`); the result does not depend on it.
    """
    from mocap2joints.io import read_markers

    t0 = time.perf_counter()
    box = [read_markers(path, units=input_units)]
    t_read = time.perf_counter() - t0
    res = _process(box, subject, settings, chunk_frames, owned=True)
    res.summary["timing_s"]["read"] = t_read
    res.summary["timing_s"]["total"] += t_read
    return res


def process_markers(traj: MarkerTrajectories, subject: Subject, /, *,
                    settings: Settings | None = None,
                    chunk_frames: int = CHUNK_FRAMES) -> TrialResult:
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

    Returns
    -------
    TrialResult
    """
    return _process([traj], subject, settings, chunk_frames, owned=False)


def _process(box: list[MarkerTrajectories], subject: Subject, settings: Settings | None,
             chunk_frames: int, *, owned: bool) -> TrialResult:
    """Run the pipeline on the recording in ``box``.

    ``box`` holds the only reference this function keeps to the recording (popped,
    so an ``owned`` recording is freed as soon as it is no longer needed).
    """
    settings = settings or Settings()
    if isinstance(chunk_frames, bool) or not isinstance(chunk_frames, (int, np.integer)) \
            or chunk_frames < 1:
        raise ConfigError(f"chunk_frames must be a positive number of frames, got "
                          f"{chunk_frames!r}")
    chunk = int(chunk_frames)
    model = subject.model
    ms = model.markerset
    timing: dict[str, float] = {}
    t = time.perf_counter()
    traj = box.pop()
    src_meta, times, rate = traj.meta, traj.time, traj.rate_hz
    markers, extras = match_labels(ms, traj)
    if subject.side == "left":  # a left hand is converted as its mirror image
        from mocap2joints.calibration.trials import mirror

        markers = mirror(markers)
    if extras:
        log.info("%s: ignoring markers not in the marker set: %s",
                 src_meta.get("source", "recording"), ", ".join(extras))
    # clean in place when the array is ours: read here, or a copy made by the selection
    own = owned or not np.may_share_memory(markers.positions, traj.positions)
    del traj
    markers, spikes = remove_spikes(markers, config=settings.gaps, inplace=own)
    own = own or spikes.total > 0  # (then remove_spikes made a copy)
    markers, gap_report = fill_gaps(markers, config=settings.gaps, inplace=own, spikes=spikes)
    timing["gaps"] = time.perf_counter() - t

    n_t, n_m = markers.n_frames, markers.n_markers
    margin = chunk_margin(settings.filter, rate)
    stream = IKStream(model, n_t, config=settings.ik, free_root=settings.palm.method == "joint")
    palm_ok = np.zeros(n_t, dtype=bool)
    n_filled = np.zeros(n_t, dtype=np.int32)
    butter = settings.filter.kind == "butterworth"
    valid = np.zeros((n_t, n_m), dtype=bool) if butter else None
    filter_meta: dict[str, Any] = {}
    t_palm = t_ik = 0.0
    for s in range(0, max(n_t, 1), chunk):
        t1 = time.perf_counter()
        e = min(n_t, s + chunk)
        lo, hi = max(0, s - margin), min(n_t, e + margin)
        core = slice(s - lo, e - lo)
        palm = register_palm(markers.slice_frames(lo, hi), ms.palm,
                             ms.offsets[ms.palm_indices], config=settings.palm,
                             weights=ms.weights[ms.palm_indices])
        in_palm = smooth(palm.markers, config=settings.filter)
        if s == 0:  # (the loop always runs once)
            filter_meta = dict(in_palm.meta.get("filter") or {})
        X = in_palm.positions[core]
        palm_ok[s:e] = palm.ok[core]
        n_filled[s:e] = (in_palm.filled[core] & np.isfinite(X[:, :, 0])).sum(axis=1)
        if valid is not None:  # butterworth
            valid[s:e] = np.isfinite(palm.markers.positions[core, :, 0])
        del palm, in_palm
        t2 = time.perf_counter()
        stream.solve(s, X)
        del X
        if own:  # frames before the next block's margin are no longer needed
            release_rows(markers.positions, e - margin)
        t_ik += time.perf_counter() - t2
        t_palm += t2 - t1
    del markers  # an owned recording is released here, before the outputs are assembled
    if valid is not None:  # butterworth
        n_short, n_samples = unfiltered_segments(valid, rate_hz=rate, config=settings.filter)
        filter_meta.update(short_segments_unfiltered=n_short, samples_unfiltered=n_samples)
        del valid
    timing["palm_filter"] = t_palm
    timing["ik"] = t_ik
    ik = stream.result()

    angles = ik.angles - subject.zero_offsets[None, :]
    quality = {
        "rms_mm": ik.rms_mm,
        "max_mm": ik.max_mm,
        "converged": ik.converged & palm_ok,
        "filled": n_filled,
        "palm_ok": palm_ok,
        "iterations": ik.iterations,
        "worst_marker": ik.worst_marker,
    }
    meta = {
        "source": src_meta.get("source"),
        "format": src_meta.get("format"),
        "quality_units": {"rms_mm": "mm", "max_mm": "mm", "time": "s"},
        "zero": "angles are relative to the subject's reference pose (q - zero_offsets)"
        if subject.calibrated else "angles are model angles (no reference-pose calibration)",
        "zero_offsets_rad": [float(v) for v in subject.zero_offsets],
        "subject": subject.name,
        "model_digest": model.digest,
        "marker_names": list(model.marker_names),
        "spikes": spikes.to_dict(),
        "filter": filter_meta or None,
        "palm_method": settings.palm.method,
        "rate_hz": rate,
    }
    table = JointAngleTable(angles, model.dof_names, times, quality, meta)
    summary = _summary(table, ik, gap_report, palm_ok, extras, timing)
    return TrialResult(table, ik, gap_report, tuple(extras), summary)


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
