"""Wide CSV marker tables: one row per frame, three columns per marker.

Layout::

    # units: mm                      (optional comment lines "# key: value")
    # rate_hz: 480
    time,P1_x,P1_y,P1_z,P2_x,...     (or "P1 X", "P1 Y", "P1 Z"; suffix case-insensitive)
    0.000000000,12.5,...

Units come from the ``# units:`` comment or the ``units=`` argument; without either
the file is rejected (:class:`~mocap2joints.errors.UnitsError`) -- never guessed.
The rate comes from ``rate_hz=``, else a ``# rate_hz:`` comment, else the ``time``
column, which must then be uniform: every time may deviate from the least-squares
line ``t0 + i dt`` by at most the rounding of its written digits (half a unit of the
last decimal) plus 0.1 % of ``dt``.  Empty cells, ``nan`` and ``null`` are missing.
Columns that are neither ``time``, ``frame`` nor a marker coordinate are ignored
(listed in ``meta["ignored_columns"]``).
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from mocap2joints.errors import FileFormatError
from mocap2joints.io._common import (
    check_rate,
    format_rows,
    marker_recording,
    resolve_units,
    scaled_xyz,
    stated_rate,
    writer_units,
)
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.io.stream import NumericBody, TextHead, check_increasing, read_body
from mocap2joints.io.timecheck import check_time_matches_rate
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["read_csv_markers", "write_csv_markers"]

_COORD = re.compile(r"^(?P<name>.+?)[ _](?P<axis>[xyzXYZ])$")
_COMMENT = re.compile(r"^#\s*(?P<key>[A-Za-z_][\w ]*?)\s*[:=]\s*(?P<value>.*?)\s*$")
_TIME = {"time", "time_s", "time [s]", "time(s)", "t"}
_FRAME = {"frame", "frame#", "frame_number", "index"}

#: Allowed non-uniformity of the time column beyond rounding, as a fraction of dt.
TIME_JITTER = 1e-3


def _split(line: str, sep: str) -> list[str]:
    if '"' in line:
        return next(csv.reader([line], delimiter=sep))
    return line.split(sep)


def read_csv_markers(
    path: str | Path, /, *, units: str | None = None, rate_hz: float | None = None
) -> MarkerTrajectories:
    """Read a wide CSV marker table.

    Parameters
    ----------
    path : str or Path
        The ``.csv`` file.
    units : str, optional
        Length unit of the coordinates, overriding a ``# units:`` comment.
    rate_hz : float, optional
        Sampling rate [Hz]; required when there is neither a ``time`` column nor a
        ``# rate_hz:`` comment.

    Returns
    -------
    MarkerTrajectories
        Positions (T, M, 3) [m], names in column order.

    Raises
    ------
    UnitsError
        No units in the file and none given, or an unknown unit.
    FileFormatError
        Naming the file, line and column of a malformed header or cell, or a
        non-uniform time column without ``rate_hz``.
    """
    path = Path(path)
    rate_override = check_rate(rate_hz)
    text = TextHead(path)
    comments, i = _comments(text)
    head = text.line(i)
    if head is None:
        raise FileFormatError("no header row (time, NAME_x, NAME_y, NAME_z, ...)", path=path,
                              line=i + 1)
    hline = i + 1
    sep = "," if "," in head else "\t" if "\t" in head else ";" if ";" in head else ","
    hdr = [c.strip() for c in _split(head, sep)]
    time_col, order, cols, ignored = _marker_columns(hdr, path, hline)
    units_found, units_line = comments.get("units", (None, None))
    unit, scale = resolve_units(path, units_found or None, units, line=units_line)
    groups = {"xyz": cols} if time_col is None else {"time": [time_col], "xyz": cols}
    rate_from_time = rate_override is None and "rate_hz" not in comments
    body = read_body(path, offset=text.offset(i + 1), first_line=i + 2, sep=sep,
                     n_fields=len(hdr), names=hdr, groups=groups, comment="#",
                     split=lambda ln: _split(ln, sep), encoding=text.encoding,
                     required=frozenset({time_col} if time_col is not None else ()),
                     decimals_col=time_col if rate_from_time else None)
    pos = scaled_xyz(body.arrays["xyz"], len(order), scale)
    t: np.ndarray | None = None
    if time_col is not None:
        t = body.arrays["time"][:, 0]
        check_increasing(path, t, body, column=time_col + 1, what="time")
    rate = _rate(path, rate_override, comments, t, time_col, body, hline)
    return marker_recording(
        path, "csv", positions=pos, names=order, rate_hz=rate, time=t,
        units_found=units_found or None, units_used=unit, units_given=units,
        ignored_columns=ignored, comments={k: v for k, (v, _) in comments.items()})


def _comments(text: TextHead) -> tuple[dict[str, tuple[str, int]], int]:
    """The ``# key: value`` comments (value, 1-based line) and the 0-based header line."""
    comments: dict[str, tuple[str, int]] = {}
    i = 0
    while (line := text.line(i)) is not None and (not line.strip()
                                                  or line.lstrip().startswith("#")):
        mt = _COMMENT.match(line.strip())
        if mt:
            comments[mt["key"].strip().lower()] = (mt["value"], i + 1)
        i += 1
    return comments, i


def _marker_columns(hdr: list[str], path: Path,
                    hline: int) -> tuple[int | None, list[str], list[int], list[str]]:
    """The time column, the markers (in order), their X/Y/Z columns and the ignored columns."""
    time_col = None
    order: list[str] = []
    axes: dict[str, dict[str, int]] = {}
    ignored = []
    for j, c in enumerate(hdr):
        low = c.lower()
        if low in _TIME and time_col is None:
            time_col = j
            continue
        if low in _FRAME or not c:
            continue
        mt = _COORD.match(c)
        if not mt:
            ignored.append(c)
            continue
        name, axis = mt["name"].strip(), mt["axis"].lower()
        if name not in axes:
            axes[name] = {}
            order.append(name)
        if axis in axes[name]:
            raise FileFormatError(f"column {c!r} repeats coordinate {axis} of marker {name!r}",
                                  path=path, line=hline, column=j + 1)
        axes[name][axis] = j
    if not order:
        raise FileFormatError("not a CSV export this package understands: no marker columns "
                              "found (understood: wide CSV with time,NAME_x,NAME_y,NAME_z or "
                              "'NAME X' columns; OptiTrack Motive CSV 1.1-1.23, first row "
                              "'Format Version,...'; Vicon Nexus CSV with a 'Trajectories' "
                              "block; TRC with a 'PathFileType' first row)", path=path,
                              line=hline)
    for name in order:
        lack = [a for a in "xyz" if a not in axes[name]]
        if lack:
            first = min(axes[name].values())
            raise FileFormatError(f"marker {name!r} lacks its {', '.join(lack)} column(s)",
                                  path=path, line=hline, column=first + 1)
    return time_col, order, [axes[n][a] for n in order for a in "xyz"], ignored


def _rate(path: Path, rate_override: float | None, comments: dict[str, tuple[str, int]],
          t: np.ndarray | None, time_col: int | None, body: NumericBody, hline: int) -> float:
    """Sampling rate [Hz]: ``rate_hz=``, else ``# rate_hz:``, else the uniform times.

    A ``# rate_hz:`` comment must agree with the time column, when there is one.
    """
    if rate_override is not None:
        return rate_override
    if "rate_hz" in comments:
        value, rate_line = comments["rate_hz"]
        rate = stated_rate(None, value, path=path, line=rate_line, column=1, what="rate_hz")
        if t is not None and time_col is not None:  # the comment and the times must agree
            check_time_matches_rate(path, t, rate, body, column=time_col + 1,
                                    what_time="time", what_rate="# rate_hz:")
        return rate
    if t is None or time_col is None:  # t is None exactly when time_col is
        raise FileFormatError("no 'time' column and no '# rate_hz:' comment; pass rate_hz "
                              "(--rate)", path=path, line=hline)
    return _uniform_rate(path, t, 15 if body.exponent else body.decimals, body, time_col)


def _uniform_rate(path, t: np.ndarray, decimals: int, body, time_col: int) -> float:
    """Rate [Hz] from a time column that must be uniform (see module docstring).

    ``decimals``: digits written after the point (15 when some time has an exponent).
    """
    n = len(t)
    if n < 2:
        raise FileFormatError("one frame cannot give a sampling rate; pass rate_hz", path=path)
    idx = np.arange(n, dtype=float)
    dt, t0 = np.polyfit(idx, t, 1)
    resid = np.abs(t - (t0 + dt * idx))
    tol = 0.5 * 10.0 ** (-decimals) + TIME_JITTER * dt
    if resid.max() > tol:
        k = int(np.argmax(resid))
        raise FileFormatError(f"time column is not uniform (sample {k} is {resid[k]:.3g} s "
                              f"off the regular grid of dt = {dt:.6g} s); pass rate_hz or "
                              "resample", path=path, line=body.line_of(k),
                              column=time_col + 1)
    return float(1.0 / dt)


def write_csv_markers(path: str | Path, traj: MarkerTrajectories, /, *,
                      units: str = "mm") -> None:
    """Write a wide CSV marker table (atomically).

    Header comments ``# units:`` and ``# rate_hz:``, then ``time,NAME_x,NAME_y,NAME_z,...``;
    coordinates with enough decimals for 1 nm (6 in mm), times with 9 decimals [s],
    missing samples as empty cells.
    """
    scale, dec = writer_units(path, units)
    t_n, m_n = traj.n_frames, traj.n_markers

    def q(s: str) -> str:
        return '"' + s.replace('"', '""') + '"' if any(ch in s for ch in ',"') else s

    out = [f"# units: {units}", f"# rate_hz: {traj.rate_hz!r}",
           ",".join(["time"] + [q(f"{n}_{a}") for n in traj.names for a in "xyz"])]
    cells = format_rows(traj.positions.reshape(t_n, 3 * m_n) / scale, dec, sep=",")
    out += [f"{traj.time[i]:.9f},{c}" for i, c in enumerate(cells)]
    atomic_write_text(path, "\n".join(out) + "\n")
