"""Reports of spike removal and gap filling (:mod:`mocap2joints.preprocess.gaps`).

Not imported directly: the classes are those of :mod:`mocap2joints.preprocess.gaps`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["GapReport", "MarkerGapStats", "SpikeReport"]


@dataclass(frozen=True)
class MarkerGapStats:
    """Gap statistics of one marker.

    Attributes
    ----------
    name : str
        Marker name.
    n_gaps : int
        Runs of missing samples before filling (interior and at the ends).
    n_filled_gaps : int
        Runs that were filled.
    samples_filled : int
        Samples filled.
    samples_unfilled : int
        Samples still missing after filling.
    longest_unfilled_gap_s : float
        Longest run still missing after filling [s] (0 when none).
    """

    name: str
    n_gaps: int
    n_filled_gaps: int
    samples_filled: int
    samples_unfilled: int
    longest_unfilled_gap_s: float

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serialisable), without the name."""
        return {
            "n_gaps": self.n_gaps,
            "n_filled_gaps": self.n_filled_gaps,
            "samples_filled": self.samples_filled,
            "samples_unfilled": self.samples_unfilled,
            "longest_unfilled_gap_s": self.longest_unfilled_gap_s,
        }


@dataclass(frozen=True, eq=False)
class SpikeReport:
    """What :func:`~mocap2joints.preprocess.gaps.remove_spikes` did.

    Attributes
    ----------
    names : tuple of str
        Marker names, in the recording's order.
    frames : tuple of ndarray of int
        Per marker, the frames removed (increasing).
    max_spike_mm : float or None
        Threshold used [mm] (``None``: detection disabled).
    """

    names: tuple[str, ...]
    frames: tuple[np.ndarray, ...]
    max_spike_mm: float | None

    def __getitem__(self, name: str) -> np.ndarray:
        """Frames removed from marker ``name``."""
        try:
            return self.frames[self.names.index(name)]
        except ValueError:
            raise KeyError(f"no marker {name!r} in spike report "
                           f"(has: {', '.join(self.names)})") from None

    @property
    def counts(self) -> dict[str, int]:
        """Spikes removed per marker."""
        return {n: int(f.size) for n, f in zip(self.names, self.frames, strict=True)}

    @property
    def total(self) -> int:
        """Spikes removed over all markers."""
        return sum(int(f.size) for f in self.frames)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serialisable): threshold [mm], total and per-marker counts."""
        return {"max_spike_mm": self.max_spike_mm, "spikes_removed": self.total,
                "markers": self.counts}


@dataclass(frozen=True)
class GapReport:
    """What :func:`~mocap2joints.preprocess.gaps.fill_gaps` did.

    Attributes
    ----------
    markers : tuple of MarkerGapStats
        One entry per marker, in the recording's order.
    method : str
        Interpolation method used.
    max_gap_samples : int
        Longest gap filled [samples], ``floor(max_gap_s * rate_hz + 1e-9)``.
    context_samples : int
        Context used on each side of a gap [samples].
    rate_hz : float
        Sampling rate [Hz].
    spikes : SpikeReport or None
        Spikes removed before filling (``fill_gaps(..., spikes=)``), if any step did.
    """

    markers: tuple[MarkerGapStats, ...]
    method: str
    max_gap_samples: int
    context_samples: int
    rate_hz: float
    spikes: SpikeReport | None = None

    def __getitem__(self, name: str) -> MarkerGapStats:
        """Statistics of marker ``name``."""
        for m in self.markers:
            if m.name == name:
                return m
        raise KeyError(f"no marker {name!r} in gap report "
                       f"(has: {', '.join(m.name for m in self.markers)})")

    @property
    def n_gaps(self) -> int:
        """Total runs of missing samples over all markers."""
        return sum(m.n_gaps for m in self.markers)

    @property
    def n_filled_gaps(self) -> int:
        """Total runs filled."""
        return sum(m.n_filled_gaps for m in self.markers)

    @property
    def samples_filled(self) -> int:
        """Total samples filled."""
        return sum(m.samples_filled for m in self.markers)

    @property
    def samples_unfilled(self) -> int:
        """Total samples still missing."""
        return sum(m.samples_unfilled for m in self.markers)

    @property
    def longest_unfilled_gap_s(self) -> float:
        """Longest run still missing over all markers [s]."""
        return max((m.longest_unfilled_gap_s for m in self.markers), default=0.0)

    @property
    def spikes_removed(self) -> int:
        """Spikes removed before filling (0 when none were looked for)."""
        return self.spikes.total if self.spikes is not None else 0

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-serialisable): settings, per-marker stats, totals.

        ``spikes_removed`` (per marker and in the totals) and ``max_spike_mm`` come
        from :attr:`spikes` (0 and ``None`` without it).
        """
        counts = self.spikes.counts if self.spikes is not None else {}
        return {
            "method": self.method,
            "max_gap_samples": self.max_gap_samples,
            "max_gap_s": self.max_gap_samples / self.rate_hz,
            "context_samples": self.context_samples,
            "rate_hz": self.rate_hz,
            "max_spike_mm": self.spikes.max_spike_mm if self.spikes is not None else None,
            "markers": {m.name: {**m.to_dict(), "spikes_removed": counts.get(m.name, 0)}
                        for m in self.markers},
            "totals": {
                "n_gaps": self.n_gaps,
                "n_filled_gaps": self.n_filled_gaps,
                "samples_filled": self.samples_filled,
                "samples_unfilled": self.samples_unfilled,
                "longest_unfilled_gap_s": self.longest_unfilled_gap_s,
                "spikes_removed": self.spikes_removed,
            },
        }


def _marker_stats(names: tuple[str, ...], col: np.ndarray, length: np.ndarray,
                  fill: np.ndarray, rate: float) -> tuple[MarkerGapStats, ...]:
    """Per-marker gap counts of the runs (``fill``: the runs filled)."""
    stats = []
    for m, name in enumerate(names):
        here = col == m
        unfilled = here & ~fill
        stats.append(MarkerGapStats(
            name=name,
            n_gaps=int(here.sum()),
            n_filled_gaps=int((here & fill).sum()),
            samples_filled=int(length[here & fill].sum()),
            samples_unfilled=int(length[unfilled].sum()),
            longest_unfilled_gap_s=float(length[unfilled].max(initial=0) / rate),
        ))
    return tuple(stats)
