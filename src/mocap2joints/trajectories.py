"""Marker trajectories: a plain container, no I/O and no solvers."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mocap2joints.errors import DimensionError, MissingMarkersError

__all__ = ["MarkerTrajectories"]

_CHECK_FRAMES = 1 << 13  # frames checked at a time for incomplete samples


def _incomplete_samples(pos: np.ndarray) -> bool:
    """Whether some sample has a non-finite coordinate but is not all-NaN."""
    for s in range(0, pos.shape[0], _CHECK_FRAMES):
        blk = pos[s:s + _CHECK_FRAMES]
        tot = blk[..., 0] + blk[..., 1]  # non-finite iff some coordinate is
        tot += blk[..., 2]
        bad = ~np.isfinite(tot)
        if bad.any() and not np.isnan(blk[bad]).all():
            return True
    return False


@dataclass(frozen=True, eq=False, init=False)
class MarkerTrajectories:
    """Marker positions of one recording.

    Parameters
    ----------
    positions : ndarray, shape (T, M, 3)
        Positions [m]; ``NaN`` marks a missing sample (all three coordinates).
    names : tuple of str, length M
        Marker names (labels as in the file, or marker-set names after :meth:`select`).
    rate_hz : float
        Sampling rate [Hz].
    time : ndarray, shape (T,), optional
        Sample times [s]; defaults to ``arange(T) / rate_hz``.
    filled : ndarray of bool, shape (T, M), optional
        ``True`` where a sample was filled (interpolated) rather than measured.
    frame : str
        Name of the frame the positions are expressed in (``"S_MC"`` for the capture
        system, ``"S_H"`` after palm registration).
    meta : dict
        Free-form provenance (source file, format, units as found, ...).
    """

    positions: np.ndarray
    names: tuple[str, ...]
    rate_hz: float
    time: np.ndarray
    filled: np.ndarray
    frame: str
    meta: dict[str, Any]

    # An explicit constructor (init=False): ``time``/``filled`` may be omitted or None
    # here, yet the attributes are always arrays.  ``dataclasses.replace`` (and so
    # :meth:`replace`) passes every field by keyword, which this signature accepts.
    def __init__(
        self,
        positions: ArrayLike,
        names: Iterable[str],
        rate_hz: float,
        time: ArrayLike | None = None,
        filled: ArrayLike | None = None,
        frame: str = "S_MC",
        meta: dict[str, Any] | None = None,
        *,
        _whole: bool = False,
    ):
        pos = np.asarray(positions, dtype=float)
        if pos.ndim != 3 or pos.shape[2] != 3:
            raise DimensionError(f"marker positions must have shape (T, M, 3), got {pos.shape}")
        labels = tuple(str(n) for n in names)
        if len(labels) != pos.shape[1]:
            raise DimensionError(f"{len(labels)} marker names for {pos.shape[1]} markers")
        if len(set(labels)) != len(labels):
            dup = sorted({n for n in labels if labels.count(n) > 1})
            raise DimensionError(f"duplicate marker names: {', '.join(dup)}")
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise DimensionError(f"sampling rate must be a positive number, got {rate_hz}")
        # A sample is missing as a whole: any NaN coordinate -> all NaN.  The input is
        # copied only if some sample needs that (checked block by block: no
        # full-size temporaries), so containers can share (never modify) arrays.
        # ``_whole`` (select, slice_frames): a view of a container's samples, whole already.
        if not _whole and _incomplete_samples(pos):
            pos = pos.copy()
            pos[~np.isfinite(pos).all(axis=2)] = np.nan
        t = (
            np.arange(pos.shape[0]) / float(rate_hz)
            if time is None
            else np.asarray(time, dtype=float)
        )
        if t.shape != (pos.shape[0],):
            raise DimensionError(f"time has shape {t.shape}, expected ({pos.shape[0]},)")
        mask = (
            np.zeros(pos.shape[:2], dtype=bool)
            if filled is None
            else np.asarray(filled, dtype=bool)
        )
        if mask.shape != pos.shape[:2]:
            raise DimensionError(f"filled mask has shape {mask.shape}, expected {pos.shape[:2]}")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "names", labels)
        object.__setattr__(self, "rate_hz", float(rate_hz))
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "filled", mask)
        object.__setattr__(self, "frame", frame)
        object.__setattr__(self, "meta", dict(meta) if meta is not None else {})

    # ------------------------------------------------------------------ views
    @property
    def n_frames(self) -> int:
        """Number of samples T."""
        return self.positions.shape[0]

    @property
    def n_markers(self) -> int:
        """Number of markers M."""
        return self.positions.shape[1]

    @property
    def missing(self) -> np.ndarray:
        """Boolean mask (T, M), ``True`` where a sample is missing."""
        return np.isnan(self.positions[:, :, 0])

    def missing_fraction(self) -> dict[str, float]:
        """Fraction of missing samples per marker (file order)."""
        frac = self.missing.mean(axis=0) if self.n_frames else np.zeros(self.n_markers)
        return {n: float(f) for n, f in zip(self.names, frac, strict=True)}

    def index(self, name: str) -> int:
        """Column of marker ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise MissingMarkersError(
                f"marker {name!r} not in recording (has: {', '.join(self.names)})",
                missing=(name,),
            ) from None

    def replace(self, **changes) -> MarkerTrajectories:
        """A copy with some fields replaced (the container is immutable)."""
        return replace(self, **changes)

    def select(self, names, *, rename=None) -> MarkerTrajectories:
        """Keep markers ``names`` (in that order), optionally renaming them.

        When they are consecutive columns in the same order, the positions are a view
        of this recording's (containers never modify their arrays), else a copy.

        Raises
        ------
        MissingMarkersError
            Listing every requested marker that is absent.
        """
        names = tuple(names)
        missing = tuple(n for n in names if n not in self.names)
        if missing:
            src = self.meta.get("source")
            where = f" in {src}" if src else ""
            raise MissingMarkersError(
                f"recording{where} lacks required markers: {', '.join(missing)} "
                f"(has: {', '.join(self.names)}); fix the labels or add 'label:' "
                "entries to the marker set",
                missing=missing,
            )
        idx = [self.names.index(n) for n in names]
        new_names = tuple(rename[n] for n in names) if rename else names
        cols: slice | list[int]
        if idx and idx == list(range(idx[0], idx[0] + len(idx))):
            cols = slice(idx[0], idx[0] + len(idx))  # a view, not a copy (arrays are shared)
        else:
            cols = idx
        return self._view(positions=self.positions[:, cols, :], names=new_names,
                          filled=self.filled[:, cols])

    def slice_frames(self, start: int, stop: int) -> MarkerTrajectories:
        """Samples ``start:stop``."""
        return self._view(positions=self.positions[start:stop], time=self.time[start:stop],
                          filled=self.filled[start:stop])

    def _view(self, **changes) -> MarkerTrajectories:
        """:meth:`replace` with positions that are a view of this container's.

        Their samples are whole already, so they are not checked again (~0.5 s of CPU
        per million frames: ``convert --jobs`` slices every block out of the recording).
        """
        kept = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in changes}
        return MarkerTrajectories(**kept, **changes, _whole=True)
