"""Plausibility of a recording's length scale, from its palm markers.

The palm markers sit on one rigid body (the back of the hand) whose inter-marker
distances the marker set states.  A file read in the wrong length unit shows them
10x, 100x or 1000x off.  :func:`check_scale` compares the median measured distance
with the marker set's and, outside :data:`SCALE_TOLERANCE`, raises an error naming
the unit the file probably uses.
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np

from mocap2joints.conventions import LENGTH_UNITS, length_scale
from mocap2joints.errors import UnitsError
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["SCALE_TOLERANCE", "check_scale"]

#: Accepted ratio of measured to marker-set palm distances: within [1/3, 3].  Hands
#: differ in size by well under a factor of 2 (adult palm widths 70-95 mm) and marker
#: placement adds millimetres; a unit error is a factor of 2.54 (in/cm) or >= 10.
SCALE_TOLERANCE = 3.0

_MAX_FRAMES = 2000  # frames sampled for the median (enough for a robust figure)


def check_scale(markers: MarkerTrajectories, palm: tuple[str, ...], palm_offsets: np.ndarray,
                /) -> float | None:
    """Check that the palm markers' distances are plausible in the unit used.

    Parameters
    ----------
    markers : MarkerTrajectories
        Positions [m] as read (marker-set names; any frame).
    palm : tuple of str
        Palm marker names.
    palm_offsets : ndarray, shape (P, 3)
        Their positions on the palm link [m] (the marker set's offsets).

    Returns
    -------
    float or None
        The ratio measured / expected of the median pairwise distance; ``None`` when
        no frame has two palm markers.

    Raises
    ------
    UnitsError
        When the ratio is outside ``[1 / SCALE_TOLERANCE, SCALE_TOLERANCE]``; the
        message names the unit read, the measured and expected distances and the
        unit the file probably uses.
    """
    idx = [markers.names.index(p) for p in palm]
    step = max(1, markers.n_frames // _MAX_FRAMES)
    pts = markers.positions[::step][:, idx, :]
    ratios = []
    for a, b in combinations(range(len(idx)), 2):
        ref = float(np.linalg.norm(palm_offsets[a] - palm_offsets[b]))
        if ref <= 0:
            continue
        d = np.linalg.norm(pts[:, a] - pts[:, b], axis=1)
        d = d[np.isfinite(d)]
        if d.size:
            ratios.append(float(np.median(d)) / ref)
    if not ratios:
        return None
    ratio = float(np.median(ratios))
    if 1.0 / SCALE_TOLERANCE <= ratio <= SCALE_TOLERANCE:
        return ratio
    meta = markers.meta
    used = str(meta.get("units_used") or "m")
    expected_mm = 1e3 * float(np.median([np.linalg.norm(palm_offsets[a] - palm_offsets[b])
                                         for a, b in combinations(range(len(idx)), 2)]))
    where = (f"(median pair {expected_mm * ratio:.3g} mm read as {used}, expected "
             f"{expected_mm:.3g} mm)")
    if ratio <= 0:
        raise UnitsError(f"palm markers {', '.join(palm)} coincide {where}: not a hand "
                         "recording, or the wrong markers are labelled as palm markers",
                         path=meta.get("source"))
    try:
        want = length_scale(used) / ratio  # [m per unit] that would make the palm fit
    except KeyError:
        want = 1.0 / ratio
    guess = min(LENGTH_UNITS, key=lambda u: abs(math.log(LENGTH_UNITS[u] / want)))
    hint = (f"the file probably uses {guess}; pass --input-units {guess}" if guess != used
            else "check the marker labels and the marker set")
    raise UnitsError(f"palm markers {', '.join(palm)} are {ratio:.3g} times as far apart as "
                     f"the marker set says {where}: {hint}", path=meta.get("source"))
