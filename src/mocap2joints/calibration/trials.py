"""Calibration inputs from disk: read, select the marker set's markers, fill gaps, mirror.

A left hand is calibrated and converted as the mirror image of a right hand: its
markers are reflected through the capture frame's ``x z`` plane (``y -> -y``), which
maps a left hand onto a right one (a reflection through any plane does; the palm
frame is then registered as for a right hand, so the reflection's plane does not
matter).  The right-hand model then applies unchanged: same DoF names, same signs
(positive flexion flexes, positive abduction moves the finger the same anatomical
way as on the right hand).  The subject folder stores the (right-handed) mirror
model and ``side: left``; :func:`~mocap2joints.pipeline.process_trial` reflects every
trial of a left-handed subject the same way.
"""

from __future__ import annotations

import numpy as np

from mocap2joints.config import GapConfig
from mocap2joints.errors import ConfigError
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["SIDES", "mirror", "load_calibration_trial", "parse_window"]

SIDES = ("right", "left")
_MIRROR = np.array([1.0, -1.0, 1.0])


def mirror(traj: MarkerTrajectories) -> MarkerTrajectories:
    """The recording reflected through the capture frame's ``x z`` plane (``y -> -y``)."""
    return traj.replace(positions=traj.positions * _MIRROR,
                        meta={**traj.meta, "mirrored": "y -> -y (left hand as a right hand)"})


def check_side(side: str) -> str:
    """``side`` if valid, else a :class:`ConfigError` naming the choices."""
    if side not in SIDES:
        raise ConfigError(f"side must be right or left, got {side!r}")
    return side


def parse_window(text: str | None) -> tuple[float, float] | None:
    """``START:END`` [s] -> ``(start, end)``; None or empty -> None."""
    if text is None or not str(text).strip():
        return None
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = float(parts[0]), float(parts[1])
    except ValueError:
        raise ConfigError(f"window {text!r} is not START:END in seconds (e.g. 0:1.5)") from None
    if not (np.isfinite(a) and np.isfinite(b) and b > a >= 0):
        raise ConfigError(f"window {text!r}: need 0 <= START < END [s]")
    return a, b


def load_calibration_trial(path, model, /, *, units: str | None = None,
                           gaps: GapConfig | None = None, side: str = "right",
                           fmt: str | None = None) -> MarkerTrajectories:
    """Read a trial, keep the marker set's markers (renamed), fill short gaps, mirror if left.

    Parameters
    ----------
    path : str or Path
        Recording (any format :func:`~mocap2joints.io.read_markers` reads).
    model : HandModel
        Its marker set selects and orders the markers.
    units : str, optional
        Length unit when the file does not say (or to override it).
    gaps : GapConfig, optional
        Gap filling (default settings).
    side : {"right", "left"}
        ``left``: reflect the markers (module docstring).
    fmt : str, optional
        File format (``--input-format``); default: from the file.

    Raises
    ------
    UnitsError
        The palm markers' distances are implausible for a hand in the file's unit
        (the message names the unit the file probably uses).
    """
    from mocap2joints.io import read_markers
    from mocap2joints.kinematics.markerset import match_labels
    from mocap2joints.preprocess.gaps import fill_gaps
    from mocap2joints.preprocess.plausibility import check_scale

    check_side(side)
    gaps = gaps or GapConfig()
    traj = read_markers(path, units=units, keep_zeros=gaps.keep_zeros, fmt=fmt)
    matched, _extras = match_labels(model.markerset, traj)
    ms = model.markerset
    check_scale(matched, ms.palm, ms.offsets[ms.palm_indices])
    matched, _ = fill_gaps(matched, config=gaps)
    return mirror(matched) if side == "left" else matched
