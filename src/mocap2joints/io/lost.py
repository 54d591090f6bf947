"""Lost samples written as positions: exact ``0,0,0`` triples and absurd coordinates.

Capture systems do not all write a lost sample as an empty cell: Vicon TRC and CSV
exports write an exact ``0,0,0`` triple, and a corrupted or mis-exported file can
hold coordinates such as ``1e30``.  Read as positions, either drags the IK of its
frames to nonsense.  :func:`mark_lost_samples` runs after every reader (in
:func:`mocap2joints.io.markers.read_markers`) and turns both into missing samples
(``NaN``), counted per marker in ``meta["lost_samples"]``:

* **zero**: all three coordinates exactly ``0.0`` (a measured marker at the exact
  origin of the capture volume to the last written digit does not happen in hand
  captures); kept as a position with ``keep_zeros=True`` (``--keep-zeros``);
* **out of range**: some coordinate farther than :data:`MAX_COORDINATE_M` from the
  capture origin.  The bound is loose on purpose (10 km: capture volumes are tens of
  metres; a millimetre file read as metres stays well inside it, so that the unit
  check downstream can say which unit the file probably uses);
* **invalid**: samples the file itself flags as invalid and the reader already set
  missing (C3D: a negative residual), counted from ``meta["lost_invalid"]``; lost
  whatever ``keep_zeros`` says.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["MAX_COORDINATE_M", "mark_lost_samples"]

#: Coordinates farther than this from the capture origin are lost samples [m].
MAX_COORDINATE_M = 1.0e4

_BLOCK = 1 << 11  # frames processed at a time (temporaries of ~0.1 MB at 19 markers)


def mark_lost_samples(traj: MarkerTrajectories, /, *, keep_zeros: bool = False,
                      max_coordinate_m: float = MAX_COORDINATE_M) -> MarkerTrajectories:
    """Set exact-zero and out-of-range samples missing, in place, and count them.

    Parameters
    ----------
    traj : MarkerTrajectories
        A recording just read (its positions array belongs to the caller and is
        modified in place when some sample is lost).
    keep_zeros : bool
        Keep exact ``0,0,0`` triples as positions.
    max_coordinate_m : float
        Bound on ``|x|, |y|, |z|`` [m]; farther samples are lost.

    Returns
    -------
    MarkerTrajectories
        ``traj`` with ``meta["lost_samples"]`` set: ``{"zero": {marker: n},
        "out_of_range": {marker: n}, "invalid": {marker: n}, "total": n, "keep_zeros": bool,
        "max_coordinate_m": float}`` (markers with ``n > 0`` only, file labels).
    """
    pos = traj.positions
    n_m = traj.n_markers
    zero = np.zeros(n_m, dtype=np.int64)
    far = np.zeros(n_m, dtype=np.int64)
    if not pos.flags.writeable:
        pos = pos.copy()
        traj = traj.replace(positions=pos)
    for s in range(0, traj.n_frames, _BLOCK):
        blk = pos[s:s + _BLOCK]
        # a sample is all finite or all NaN (the container's rule), so its largest |coordinate|
        # says both: beyond the bound, or exactly 0 (all three; -0.0 too); NaN: neither
        a = np.abs(blk)
        top = np.maximum(a[..., 0], a[..., 1])
        np.maximum(top, a[..., 2], out=top)
        big = top > max_coordinate_m
        if not keep_zeros:
            z = top == 0.0
            zero += z.sum(axis=0)
            big |= z
            far += (big & ~z).sum(axis=0)
        else:
            far += big.sum(axis=0)
        if big.any():
            blk[big] = np.nan
    invalid = {n: int(c) for n, c in (traj.meta.pop("lost_invalid", None) or {}).items() if c}
    report: dict[str, Any] = {
        "zero": {n: int(c) for n, c in zip(traj.names, zero, strict=True) if c},
        "out_of_range": {n: int(c) for n, c in zip(traj.names, far, strict=True) if c},
        "invalid": invalid,
        "total": int(zero.sum() + far.sum() + sum(invalid.values())),
        "keep_zeros": bool(keep_zeros),
        "max_coordinate_m": float(max_coordinate_m),
    }
    traj.meta["lost_samples"] = report
    return traj
