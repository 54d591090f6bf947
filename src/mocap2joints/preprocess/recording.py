"""The whole recording's cleaning before the blocks (:mod:`mocap2joints.pipeline`).

Not public API.  Marker-set labels, scale check, mirror image of a left hand, then
(sequential solve) spikes out and gaps filled; in the parallel solve the workers
remove and fill them block by block and :func:`recording_reports` reports on the
whole recording.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from mocap2joints.config import Settings
from mocap2joints.kinematics.markerset import match_labels
from mocap2joints.preprocess.gaps import GapReport, SpikeReport, clean_gaps, report_gaps
from mocap2joints.preprocess.plausibility import check_scale
from mocap2joints.trajectories import MarkerTrajectories

if TYPE_CHECKING:
    from mocap2joints.calibration.subject import Subject

__all__ = ["Recording", "clean_recording", "recording_reports"]

log = logging.getLogger("mocap2joints.pipeline")


@dataclass(frozen=True)
class Recording:
    """What the cleaning of the whole recording keeps besides the markers."""

    src_meta: dict[str, Any]
    times: np.ndarray
    rate: float
    extras: tuple[str, ...]
    file_labels: dict[str, str]
    spikes: SpikeReport
    gaps: GapReport
    own: bool  # the markers' array is ours (may be cleaned in place and released)

    @property
    def source(self) -> str:
        """The recording's name for messages (its file, or ``"recording"``)."""
        return str(self.src_meta.get("source", "recording"))


def clean_recording(traj: MarkerTrajectories, subject: Subject, settings: Settings, *,
                    owned: bool, fill: bool = True) -> tuple[MarkerTrajectories, Recording]:
    """Marker-set labels, scale check, mirror (left hand), spikes out, gaps filled (S_MC).

    Without ``fill``, the spikes and gaps are left in (the blocks' workers remove and
    fill them, :func:`recording_reports` then reports on them) and the reports are empty.
    """
    ms = subject.model.markerset
    src_meta, times, rate = traj.meta, traj.time, traj.rate_hz
    markers, extras = match_labels(ms, traj)
    check_scale(markers, ms.palm, ms.offsets[ms.palm_indices])
    file_labels = dict(markers.meta.get("file_labels") or {})
    if subject.side == "left":  # a left hand is converted as its mirror image
        from mocap2joints.calibration.trials import mirror

        markers = mirror(markers)
    source = src_meta.get("source", "recording")
    if extras:
        log.info("%s: ignoring markers not in the marker set: %s", source, ", ".join(extras))
    for kind, items in (src_meta.get("ignored") or {}).items():  # e.g. Motive rigid bodies
        log.info("%s: ignoring %s: %s", source, kind, ", ".join(items))
    # clean in place when the array is ours: read here, or a copy made by the selection
    own = owned or not np.may_share_memory(markers.positions, traj.positions)
    del traj
    if not fill:
        spikes = SpikeReport(markers.names, tuple(np.zeros(0, np.intp) for _ in markers.names),
                             settings.gaps.max_spike_mm or None)
        return markers, Recording(src_meta, times, rate, tuple(extras), file_labels, spikes,
                                   report_gaps(np.zeros((0, markers.n_markers), bool),
                                               markers.names, rate, config=settings.gaps,
                                               spikes=spikes), own)
    markers, spikes, gap_report, own = clean_gaps(markers, config=settings.gaps, inplace=own)
    return markers, Recording(src_meta, times, rate, tuple(extras), file_labels, spikes,
                               gap_report, own)


def recording_reports(markers: MarkerTrajectories, rec: Recording,
                      spike_frames: tuple[np.ndarray, ...], settings: Settings) -> Recording:
    """``rec`` with the spike and gap reports of ``markers`` (before removal and filling).

    ``spike_frames``: the spikes the blocks removed, per marker (whole recording).
    """
    spikes = SpikeReport(markers.names, tuple(np.asarray(f, np.intp) for f in spike_frames),
                         settings.gaps.max_spike_mm or None)
    missing = markers.missing
    for m, f in enumerate(spikes.frames):
        missing[f, m] = True
    gaps = report_gaps(missing, markers.names, rec.rate, config=settings.gaps, spikes=spikes)
    return replace(rec, spikes=spikes, gaps=gaps)
