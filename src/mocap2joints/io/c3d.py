"""C3D marker recordings (via ezc3d).

Reading: positions from ``data["points"]`` (4, M, T), labels from ``POINT:LABELS``,
rate from ``POINT:RATE``, units from ``POINT:UNITS``.  A sample is missing when
ezc3d returns ``NaN`` or when its residual (``data["meta_points"]["residuals"]``) is
negative, the C3D convention for an invalid point (its coordinates are then usually
zeros).  Negative-residual samples are lost samples whatever ``keep_zeros`` says (the
system itself flagged them): :func:`~mocap2joints.io.lost.mark_lost_samples` counts them
as ``"invalid"`` (from ``meta["lost_invalid"]``).  ``time = (first_frame + arange(T)) /
rate`` with ezc3d's 0-based first frame.

Writing: ``POINT`` data as 32-bit floats (``POINT:SCALE = -1``) in ``units``
(default mm), residual ``-1`` and zero coordinates for missing samples, ``0``
otherwise.  Float32 keeps about 7 significant digits (relative precision
``2**-24 ~ 6e-8``): 1000 mm is stored to ~0.06 um.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Literal

import numpy as np

from mocap2joints.errors import FileFormatError
from mocap2joints.io._common import (
    base_meta,
    check_rate,
    make_trajectories,
    resolve_units,
    writer_units,
)
from mocap2joints.io.atomic import atomic_path
from mocap2joints.io.c3dcheck import check_c3d_structure
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["read_c3d", "write_c3d", "trajectories_from_ezc3d"]

log = logging.getLogger(__name__)


def _param(c3d, group: str, name: str):
    try:
        return c3d["parameters"][group][name]["value"]
    except KeyError:
        return None


def read_c3d(
    path: str | Path, /, *, units: str | None = None, rate_hz: float | None = None
) -> MarkerTrajectories:
    """Read the 3-D points of a C3D file.

    Parameters
    ----------
    path : str or Path
        The ``.c3d`` file.
    units : str, optional
        Length unit of the stored points, overriding ``POINT:UNITS``.
    rate_hz : float, optional
        Sampling rate [Hz], overriding ``POINT:RATE``.

    Returns
    -------
    MarkerTrajectories
        Positions (T, M, 3) [m], labels in file order, ``NaN`` where missing.

    Raises
    ------
    FileFormatError
        Not a C3D file, truncated data, duplicate labels.
    UnitsError
        ``POINT:UNITS`` absent or unknown and no ``units`` given.
    """
    import ezc3d

    path = Path(path)
    if not path.is_file():
        raise FileFormatError("cannot read file: no such file", path=path)
    check_c3d_structure(path)  # ezc3d crashes or spins on sections that overrun the file
    try:
        c3d = ezc3d.c3d(str(path))
    except (OSError, RuntimeError, ValueError) as exc:
        raise FileFormatError(f"not a readable C3D file ({exc})", path=path) from None
    announced = _header_frames(path)
    held = int(np.shape(c3d["data"]["points"])[2])
    if announced is not None and held < announced:
        raise FileFormatError(f"truncated C3D: the header announces {announced} frames but "
                              f"the file holds {held}", path=path)
    return trajectories_from_ezc3d(c3d, path, units=units, rate_hz=rate_hz)


#: The C3D header stores the frame count in 16 bits; ezc3d truncates longer writes.
C3D_MAX_FRAMES = 0xFFFF


def _header_frames(path: Path) -> int | None:
    """Frame count announced by the raw C3D header (ezc3d shrinks it on truncation).

    Words 4 and 5 of the 512-byte header are the first and last frame (unsigned 16-bit,
    byte order from the processor type of the parameter section: 84/85 little-endian,
    86 big-endian).  ``None`` when unknown (e.g. > 65535 frames).
    """
    with path.open("rb") as fh:
        head = fh.read(512)
        if len(head) < 10:
            return None
        fh.seek(max(head[0] - 1, 0) * 512 + 3)
        proc = fh.read(1)
    order: Literal["big", "little"] = "big" if proc and proc[0] == 86 else "little"
    first = int.from_bytes(head[6:8], order)
    last = int.from_bytes(head[8:10], order)
    if last == 0xFFFF or last < first:
        return None
    return last - first + 1


def trajectories_from_ezc3d(
    c3d, path: str | Path, /, *, units: str | None = None, rate_hz: float | None = None
) -> MarkerTrajectories:
    """Convert an in-memory ``ezc3d.c3d`` object (see :func:`read_c3d`)."""
    rate_override = check_rate(rate_hz)
    points = np.asarray(c3d["data"]["points"], dtype=float)  # (4, M, T)
    labels = [str(s).strip() for s in (_param(c3d, "POINT", "LABELS") or [])]
    if points.ndim != 3 or points.shape[0] < 3:
        raise FileFormatError(f"unexpected POINT data shape {points.shape}", path=path)
    n_markers, n_frames = points.shape[1], points.shape[2]
    if len(labels) < n_markers:
        raise FileFormatError(f"POINT:LABELS has {len(labels)} labels for {n_markers} points",
                              path=path)
    labels = labels[:n_markers]
    header = c3d["header"]["points"]
    first = int(header.get("first_frame", 0))
    found_units = _param(c3d, "POINT", "UNITS")
    found_units = str(found_units[0]).strip() if found_units else None
    unit, scale = resolve_units(path, found_units or None, units)
    if rate_override is not None:
        rate = rate_override
    else:
        r = _param(c3d, "POINT", "RATE")
        rate = float(np.asarray(r).ravel()[0]) if r is not None and np.size(r) else float(
            header.get("frame_rate", 0.0))
        if not (np.isfinite(rate) and rate > 0):
            raise FileFormatError(f"POINT:RATE is {rate}; pass rate_hz", path=path)
    xyz = points[:3].transpose(2, 1, 0).copy()  # (T, M, 3)
    invalid = ~np.isfinite(xyz).all(axis=2)
    residuals = c3d["data"].get("meta_points", {}).get("residuals")
    if residuals is not None and np.size(residuals):
        res = np.asarray(residuals, dtype=float).reshape(-1, n_markers, n_frames)[0].T
        flagged = res < 0
        invalid |= flagged
        # counted by io.lost.mark_lost_samples as "invalid", --keep-zeros or not
        meta_invalid = {lab: int(n) for lab, n in zip(labels, flagged.sum(axis=0), strict=True)
                        if n}
    else:
        meta_invalid = {}
    xyz[invalid] = np.nan
    dup = sorted({n for n in labels if labels.count(n) > 1})
    if dup:
        raise FileFormatError(f"duplicate point labels {', '.join(map(repr, dup))} in "
                              "POINT:LABELS; relabel the trial", path=path)
    meta = base_meta(path, "c3d", found_units or None, unit, n_frames,
                     "argument" if units is not None else "file")
    meta["lost_invalid"] = meta_invalid
    meta.update(first_frame=first, analog_rate_hz=float(c3d["header"]["analogs"].get(
        "frame_rate", 0.0)))
    time = (first + np.arange(n_frames)) / rate
    return make_trajectories(path, positions=xyz * scale, names=labels, rate_hz=rate,
                             time=time, meta=meta)


def write_c3d(path: str | Path, traj: MarkerTrajectories, /, *, units: str = "mm") -> None:
    """Write marker trajectories as a C3D file (atomically).

    Parameters
    ----------
    path : str or Path
        Target ``.c3d`` file.
    traj : MarkerTrajectories
        Positions [m]; ``NaN`` samples are written as zeros with residual -1.
    units : str
        Length unit stored in ``POINT:UNITS`` (default ``"mm"``).

    Notes
    -----
    C3D has no time column: ``time[0] * rate`` is stored as the first frame (rounded);
    non-uniform times are not representable and are logged.
    """
    import ezc3d

    if traj.n_frames > C3D_MAX_FRAMES:
        raise FileFormatError(
            f"cannot write {traj.n_frames} frames to C3D: the format (and ezc3d) holds at most "
            f"{C3D_MAX_FRAMES} frames per file; write TRC/CSV instead or split the trial",
            path=path)
    scale, _ = writer_units(path, units)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(traj.rate_hz)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(traj.names)
    c3d.add_parameter("POINT", "UNITS", [units])
    pos = traj.positions / scale  # (T, M, 3)
    missing = traj.missing
    pts = np.ones((4, traj.n_markers, traj.n_frames))
    pts[:3] = np.nan_to_num(pos, nan=0.0).transpose(2, 1, 0)
    pts[:3, missing.T] = 0.0
    c3d["data"]["points"] = pts
    c3d["data"]["meta_points"] = {
        "residuals": np.where(missing.T, -1.0, 0.0)[None, :, :],
        "camera_masks": np.zeros((7, traj.n_markers, traj.n_frames), dtype=bool),
    }
    first = int(round(traj.time[0] * traj.rate_hz)) if traj.n_frames else 0
    first = max(first, 0)
    c3d["header"]["points"]["first_frame"] = first
    if traj.n_frames:
        ideal = (first + np.arange(traj.n_frames)) / traj.rate_hz
        dev = float(np.max(np.abs(ideal - traj.time)))
        if dev > 1e-6:
            log.warning("%s: C3D cannot store non-uniform times; times deviate by up to "
                        "%.3g s from (first_frame + i) / rate", path, dev)
    with atomic_path(path, suffix=".c3d") as tmp:
        c3d.write(str(tmp))
