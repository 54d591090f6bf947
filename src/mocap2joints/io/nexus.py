"""Vicon Nexus CSV exports: the ``Trajectories`` block.

Layout (comma separated; blocks separated by a blank line)::

    Devices                        (optional blocks before or after: ignored)
    1000
    ...
    <blank line>
    Trajectories
    480                            rate [Hz]
    ,,S1:P1,,,S1:P2,,,...          Subject:Marker labels, one per X/Y/Z triple
    Frame,Sub Frame,X,Y,Z,X,Y,Z,...
    ,,mm,mm,mm,mm,mm,mm,...        units row
    1,0,12.5,...
    <blank line>
    Model Outputs ...

Empty cells are missing samples (Nexus writes gaps so; exact ``0,0,0`` triples are
turned into missing samples by :func:`~mocap2joints.io.lost.mark_lost_samples`).
Times are ``(Frame - 1) / rate`` [s] (Nexus numbers frames from 1; ``meta
["first_frame"]`` keeps the first).  Columns after the X/Y/Z triples (e.g. the
``X'`` velocity columns some pipelines add) are ignored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocap2joints.errors import FileFormatError
from mocap2joints.io._common import (
    check_rate,
    format_rows,
    marker_recording,
    parse_numeric,
    resolve_units,
    scaled_xyz,
    stated_rate,
    writer_units,
)
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.io.stream import TextHead
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["read_nexus", "write_nexus", "is_nexus"]

_BLOCKS = ("devices", "joints", "model outputs", "segments", "trajectories")


def _first_cell(line: str) -> str:
    return line.lstrip("\ufeff").split(",", 1)[0].strip()


def is_nexus(first_line: str) -> bool:
    """Whether a file's first line opens a Nexus CSV block (``Trajectories``, ``Devices``...)."""
    return _first_cell(first_line).lower() in _BLOCKS


def read_nexus(
    path: str | Path, /, *, units: str | None = None, rate_hz: float | None = None
) -> MarkerTrajectories:
    """Read the ``Trajectories`` block of a Vicon Nexus CSV export.

    Parameters
    ----------
    path : str or Path
        The ``.csv`` export.
    units : str, optional
        Length unit, overriding the units row.
    rate_hz : float, optional
        Sampling rate [Hz], overriding the block's rate line.

    Returns
    -------
    MarkerTrajectories
        Positions (T, M, 3) [m], labels as written (``Subject:Marker``); ``meta
        ["blocks"]`` lists the blocks found (only ``Trajectories`` is read).

    Raises
    ------
    FileFormatError
        No ``Trajectories`` block, or a malformed header row or data cell (naming
        line and column).
    UnitsError
        Units row absent or unknown and no ``units`` given.
    """
    path = Path(path)
    rate_override = check_rate(rate_hz)
    head = TextHead(path)
    blocks, start = _find_block(head, path)
    rate_line, label_line, axis_line, unit_line = (head.line(start + k) for k in range(1, 5))
    if rate_line is None or label_line is None or axis_line is None:
        raise FileFormatError("truncated Trajectories block header", path=path, line=start + 1)
    rate = stated_rate(rate_override, _first_cell(rate_line), path=path, line=start + 2,
                       column=1, what="Trajectories rate")
    axes = [c.strip() for c in axis_line.split(",")]
    order, cols = _marker_columns(path, label_line, axes, start)
    has_units = unit_line is not None and not _first_cell(unit_line) and \
        any(c.strip() for c in unit_line.split(","))
    found_units = _units_row(path, unit_line, cols, start) if has_units else None
    unit, scale = resolve_units(path, found_units, units, line=start + 5)
    rows: list[tuple[int, list[str]]] = []
    k = start + (5 if has_units else 4)
    while (line := head.line(k)) is not None and line.strip(",\t "):
        rows.append((k + 1, line.split(",")))
        k += 1
    frame, xyz = _parse_rows(path, rows, axes, order, cols)
    return marker_recording(
        path, "nexus", positions=scaled_xyz(np.ascontiguousarray(xyz), len(order), scale),
        names=order, rate_hz=rate, time=(frame - 1.0) / rate, units_found=found_units,
        units_used=unit, units_given=units, blocks=blocks,
        first_frame=int(frame[0]) if rows else None)


def _find_block(head: TextHead, path: Path) -> tuple[list[str], int]:
    """The blocks' names and the 0-based line of the ``Trajectories`` block's name."""
    blocks: list[str] = []
    start = None
    i = 0
    prev_blank = True
    while (line := head.line(i)) is not None:
        cell = _first_cell(line)
        if prev_blank and cell.lower() in _BLOCKS:
            blocks.append(cell)
            if cell.lower() == "trajectories" and start is None:
                start = i
        prev_blank = not line.strip(",\t \ufeff")
        i += 1
    if start is None:
        raise FileFormatError("Nexus CSV without a 'Trajectories' block (found blocks: "
                              f"{', '.join(blocks) or 'none'}); export the trajectories",
                              path=path, line=1)
    return blocks, start


def _marker_columns(path: Path, label_line: str, axes: list[str],
                    start: int) -> tuple[list[str], list[int]]:
    """Marker labels (in order) and their X/Y/Z columns."""
    labels = [c.strip() for c in label_line.split(",")]
    if len(axes) < 2 or axes[0].lower() != "frame" or axes[1].lower() != "sub frame":
        raise FileFormatError("Trajectories block: expected a 'Frame,Sub Frame,X,Y,Z,...' row",
                              path=path, line=start + 4, column=1)
    order: list[str] = []
    cols: list[int] = []
    j = 2
    while j + 2 < len(axes) and [a.upper() for a in axes[j:j + 3]] == ["X", "Y", "Z"]:
        name = labels[j] if j < len(labels) else ""
        if not name:
            raise FileFormatError("Trajectories block: an X/Y/Z triple has no marker label",
                                  path=path, line=start + 3, column=j + 1)
        if name in order:
            raise FileFormatError(f"marker {name!r} appears twice", path=path, line=start + 3,
                                  column=j + 1)
        order.append(name)
        cols += [j, j + 1, j + 2]
        j += 3
    if not order:
        raise FileFormatError("Trajectories block has no X/Y/Z marker columns", path=path,
                              line=start + 4, column=3)
    return order, cols


def _units_row(path: Path, unit_line: str | None, cols: list[int], start: int) -> str | None:
    """The one length unit the units row gives the marker columns (``None``: none)."""
    ucells = [c.strip() for c in (unit_line or "").split(",")]
    used = {ucells[k] for k in cols if k < len(ucells) and ucells[k]}
    if len(used) > 1:
        raise FileFormatError(f"Trajectories block mixes length units {sorted(used)}",
                              path=path, line=start + 5)
    return used.pop() if used else None


def _parse_rows(path: Path, rows: list[tuple[int, list[str]]], axes: list[str],
                order: list[str], cols: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Frame numbers (T,), checked to increase, and the X/Y/Z cells (T, 3 M) of ``rows``."""
    n_fields = len(axes)
    names = ["Frame", "Sub Frame"] + list(axes[2:])
    for m, name in enumerate(order):
        for a in range(3):
            names[cols[3 * m + a]] = f"{name} {axes[cols[3 * m + a]]}"
    frame = parse_numeric(rows, n_fields=n_fields, path=path, names=names,
                          required=frozenset({0}), usecols=[0])[:, 0] if rows else np.zeros(0)
    xyz = parse_numeric(rows, n_fields=n_fields, path=path, names=names,
                        usecols=cols) if rows else np.zeros((0, len(cols)))
    if frame.size > 1 and (np.diff(frame) <= 0).any():
        b = int(np.flatnonzero(np.diff(frame) <= 0)[0]) + 1
        raise FileFormatError(f"Frame does not increase ({frame[b - 1]:g} then {frame[b]:g})",
                              path=path, line=rows[b][0], column=1)
    return frame, xyz


def write_nexus(path: str | Path, traj: MarkerTrajectories, /, *, units: str = "mm",
                subject: str = "S1", devices: bool = False) -> None:
    """Write a Nexus-style CSV export (atomically): for tests and synthetic data.

    Frames are numbered from 1 (times are not written: Nexus has none); lost samples
    are empty cells.  ``devices=True`` adds a small invented ``Devices`` (force
    plate) block before the trajectories, as real exports have (ignored by the
    reader); off by default so that the file holds only ``traj``.
    """
    scale, dec = writer_units(path, units)
    t_n, m_n = traj.n_frames, traj.n_markers
    out: list[str] = []
    if devices:
        out += ["Devices", f"{10 * traj.rate_hz:g}", ",,Force Plate 1 - Force,,",
                "Frame,Sub Frame,Fx,Fy,Fz", ",,N,N,N", "1,0,0.1,0.2,9.8", "1,1,0.1,0.2,9.7", ""]
    out += ["Trajectories", f"{traj.rate_hz:g}",
            ",," + ",".join(f"{subject}:{n},," for n in traj.names).rstrip(","),
            "Frame,Sub Frame," + ",".join(["X,Y,Z"] * m_n),
            ",," + ",".join([f"{units},{units},{units}"] * m_n)]
    cells = format_rows(traj.positions.reshape(t_n, 3 * m_n) / scale, dec, sep=",")
    out += [f"{i + 1},0,{c}" for i, c in enumerate(cells)]
    atomic_write_text(path, "\n".join(out) + "\n")
