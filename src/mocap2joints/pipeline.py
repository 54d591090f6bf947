"""One trial end to end: markers on disk -> joint-angle table.

Data flow (each step a pure function of the previous step's output)::

    read_markers -> match_labels -> fill_gaps (S_MC) -> register_palm (S_H)
        -> smooth (S_H) -> solve_ik -> subtract the reference-pose zero
        -> JointAngleTable (+ per-frame quality) and a summary

Gaps are filled in the capture frame (palm markers included, so that short palm
occlusions do not cost frames); the moving-average filter runs in the palm frame, as
the paper does.  Frames whose palm cannot be registered, and DoFs whose markers are
missing, are NaN in the output and flagged — never invented.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .angles import JointAngleTable
from .config import Settings
from .filtering import smooth
from .frames import register_palm
from .gaps import GapReport, fill_gaps
from .ik import IKResult, solve_ik
from .markerset import match_labels
from .subject import Subject
from .trajectories import MarkerTrajectories

__all__ = ["TrialResult", "process_trial", "process_markers"]

log = logging.getLogger(__name__)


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
        What was filled.
    extras : tuple of str
        Markers in the file that the marker set does not use (ignored, reported).
    summary : dict
        JSON-ready summary (frames, converged %, residual percentiles [mm], gaps
        filled, palm frames flagged, timing [s]).
    """

    table: JointAngleTable
    ik: IKResult
    gaps: GapReport
    extras: tuple[str, ...]
    summary: dict[str, Any] = field(default_factory=dict)


def process_trial(path: str | Path, subject: Subject, /, *, settings: Settings | None = None,
                  input_units: str | None = None) -> TrialResult:
    """Read a marker file and convert it to joint angles.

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
    """
    from .io import read_markers

    t0 = time.perf_counter()
    traj = read_markers(path, units=input_units)
    t_read = time.perf_counter() - t0
    res = process_markers(traj, subject, settings=settings)
    res.summary["timing_s"]["read"] = t_read
    res.summary["timing_s"]["total"] += t_read
    return res


def process_markers(traj: MarkerTrajectories, subject: Subject, /, *,
                    settings: Settings | None = None) -> TrialResult:
    """Convert in-memory capture-frame markers (file labels) to joint angles."""
    settings = settings or Settings()
    model = subject.model
    timing: dict[str, float] = {}
    t = time.perf_counter()
    markers, extras = match_labels(model.markerset, traj)
    if extras:
        log.info("%s: ignoring markers not in the marker set: %s",
                 traj.meta.get("source", "recording"), ", ".join(extras))
    markers, gap_report = fill_gaps(markers, config=settings.gaps)
    timing["gaps"] = time.perf_counter() - t

    t = time.perf_counter()
    ms = model.markerset
    palm = register_palm(markers, ms.palm, ms.offsets[ms.palm_indices], config=settings.palm,
                         weights=ms.weights[ms.palm_indices])
    in_palm = smooth(palm.markers, config=settings.filter)
    timing["palm_filter"] = time.perf_counter() - t

    t = time.perf_counter()
    ik = solve_ik(model, in_palm.positions, config=settings.ik,
                  free_root=settings.palm.method == "joint")
    timing["ik"] = time.perf_counter() - t

    angles = ik.angles - subject.zero_offsets[None, :]
    n_filled = (in_palm.filled & np.isfinite(in_palm.positions[:, :, 0])).sum(axis=1)
    quality = {
        "rms_mm": ik.rms_mm,
        "max_mm": ik.max_mm,
        "converged": ik.converged & palm.ok,
        "filled": n_filled.astype(np.int32),
        "palm_ok": palm.ok,
        "iterations": ik.iterations,
        "worst_marker": ik.worst_marker,
    }
    meta = {
        "source": traj.meta.get("source"),
        "format": traj.meta.get("format"),
        "quality_units": {"rms_mm": "mm", "max_mm": "mm", "time": "s"},
        "zero": "angles are relative to the subject's reference pose (q - zero_offsets)"
        if subject.calibrated else "angles are model angles (no reference-pose calibration)",
        "zero_offsets_rad": [float(v) for v in subject.zero_offsets],
        "subject": subject.name,
        "model_digest": model.digest,
        "marker_names": list(model.marker_names),
        "filter": in_palm.meta.get("filter"),
        "palm_method": settings.palm.method,
        "rate_hz": traj.rate_hz,
    }
    table = JointAngleTable(angles, model.dof_names, traj.time, quality, meta)
    summary = _summary(table, ik, gap_report, palm.ok, extras, timing)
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
        "gaps_filled_samples": int(gaps.samples_filled),
        "gaps": gaps.to_dict(),
        "undetermined_dof_frames": {d: int((~ik.determined[:, i]).sum())
                                    for i, d in enumerate(table.dof_names)},
        "extra_markers": list(extras),
        "timing_s": {**timing, "total": total},
        "frames_per_s": float(n / total) if total > 0 else None,
        "units": {"residual_rms_mm": "mm", "timing_s": "s"},
    }
