"""Qualisys Track Manager (QTM) TSV 3-D exports.

Layout (tab separated)::

    NO_OF_FRAMES      1000
    NO_OF_CAMERAS     8
    NO_OF_MARKERS     19
    FREQUENCY         480
    NO_OF_ANALOG      0
    ANALOG_FREQUENCY  0
    DESCRIPTION       --
    TIME_STAMP        2021-03-04, 10:11:12.000   123.456
    DATA_INCLUDED     3D
    EVENT             start  1  0.000          (optional, repeated)
    MARKER_NAMES      P1  P2  ...
    TRAJECTORY_TYPES  Measured  Mixed  Gap-filled ...   (optional)
    Frame  Time  P1 X  P1 Y  P1 Z  ...          (optional column header)
    1      0.00000  x  y  z ...

Coordinates are millimetres (the format defines them).  A missing sample is a
``0.000 0.000 0.000`` triple, ``null`` or empty cells.  Without a column header the
rows hold either ``Frame Time x y z ...`` or only ``x y z ...`` (older QTM).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mocap2joints.errors import FileFormatError, UnitsError
from mocap2joints.io._common import (
    check_frame_count,
    check_rate,
    format_rows,
    is_number,
    marker_recording,
    parse_float,
    resolve_units,
    scaled_xyz,
    stated_rate,
    writer_units,
)
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.io.stream import NumericBody, TextHead, check_increasing, read_body
from mocap2joints.io.timecheck import check_time_matches_rate
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["read_qualisys", "write_qualisys"]

_KEY = re.compile(r"^[A-Z][A-Z0-9_]*$")


def read_qualisys(
    path: str | Path, /, *, units: str | None = None, rate_hz: float | None = None
) -> MarkerTrajectories:
    """Read a QTM TSV 3-D export.

    Parameters
    ----------
    path : str or Path
        The ``.tsv`` file.
    units : str, optional
        Length unit of the coordinates (default: mm, as the format defines).
    rate_hz : float, optional
        Sampling rate [Hz], overriding ``FREQUENCY``.

    Returns
    -------
    MarkerTrajectories
        Positions (T, M, 3) [m]; ``meta`` adds ``trajectory_types`` (per marker),
        ``events`` (name, frame, time) and the raw ``header``.

    Raises
    ------
    FileFormatError
        Naming the file, line and column of a malformed header or data cell.
    """
    path = Path(path)
    rate_override = check_rate(rate_hz)
    text = TextHead(path)
    hdr = _read_header(text, path)
    names = [n for n in hdr.fields["MARKER_NAMES"] if n]
    n_frames_hdr = _check_header(hdr, path, names, needs_rate=rate_override is None)
    rate = stated_rate(rate_override, hdr.value("FREQUENCY"), path=path,
                       line=hdr.where.get("FREQUENCY", 0), column=2, what="FREQUENCY")
    _check_3d(hdr, path)
    unit, scale = resolve_units(path, "mm", units)
    lay = _layout(text, path, hdr.end, names)
    body = _read_data(text, path, lay)
    check_frame_count(n_frames_hdr, body.n_rows, what="NO_OF_FRAMES", path=path,
                      line=hdr.where["NO_OF_FRAMES"], column=2)
    # a 0, 0, 0 triple is QTM's missing sample: left to io.lost.mark_lost_samples, which
    # counts it (and keeps it as a position with --keep-zeros)
    xyz = scaled_xyz(body.arrays["xyz"], len(names), scale)
    t = _times(path, body, lay, rate, check_rate=rate_override is None)
    types = [c for c in hdr.fields.get("TRAJECTORY_TYPES", []) if c]
    return marker_recording(
        path, "qualisys", positions=xyz, names=names, rate_hz=rate, time=t, units_found="mm",
        units_used=unit, units_given=units, units_default_source="format",
        trajectory_types=dict(zip(names, types, strict=False)) if types else {},
        events=hdr.events,
        first_frame=body.first_int("frame") if lay.frame_col is not None else None,
        header={k: " ".join(v) for k, v in hdr.fields.items() if k != "MARKER_NAMES"})


def _check_3d(hdr: _Header, path: Path) -> None:
    """Refuse an export whose ``DATA_INCLUDED`` is not ``3D`` (no marker trajectories)."""
    data_included = hdr.fields.get("DATA_INCLUDED", ["3D"])[0]
    if data_included and data_included.upper() != "3D":
        raise FileFormatError(f"DATA_INCLUDED is {data_included!r}; only 3D exports are "
                              "marker trajectories", path=path, line=hdr.where["DATA_INCLUDED"],
                              column=2)


def _read_data(text: TextHead, path: Path, lay: _Layout) -> NumericBody:
    """The data rows: ``xyz`` (and ``frame`` / ``time`` when there are such columns).

    Every other column must hold numbers too (residuals, ...), but is not kept.
    """
    groups = {"xyz": lay.cols}
    if lay.frame_col is not None:
        groups["frame"] = [lay.frame_col]
    if lay.time_col is not None:
        groups["time"] = [lay.time_col]
    used = {c for g in groups.values() for c in g}
    return read_body(path, offset=text.offset(lay.data_start), first_line=lay.data_start + 1,
                     sep="\t", n_fields=lay.n_fields, names=lay.names,
                     required=frozenset(c for c in (lay.frame_col, lay.time_col) if c is not None),
                     groups=groups, encoding=text.encoding,
                     check=tuple(c for c in range(lay.n_fields) if c not in used))


def _times(path: Path, body: NumericBody, lay: _Layout, rate: float, *,
           check_rate: bool) -> np.ndarray:
    """Frame times [s]: the ``Time`` column, else ``frame / rate``; increasing.

    With ``check_rate`` (no ``rate_hz`` given) the ``Time`` column must match
    ``FREQUENCY``.
    """
    if lay.time_col is not None:
        t = body.arrays["time"][:, 0]
    else:
        t = np.arange(body.n_rows) / rate
    check_increasing(path, t, body, column=(lay.time_col or 0) + 1, what="Time")
    if lay.time_col is not None and check_rate:
        check_time_matches_rate(path, t, rate, body, column=lay.time_col + 1,
                                what_rate="FREQUENCY")
    return t


@dataclass(frozen=True)
class _Header:
    """The ``KEY value ...`` lines: values by key, their 1-based lines, the events."""

    fields: dict[str, list[str]]
    where: dict[str, int]
    events: list[tuple[str, int, float]]
    end: int  # 0-based line after the header

    def value(self, key: str) -> str:
        """First value of ``key`` (``""`` when absent)."""
        return (self.fields.get(key) or [""])[0]


def _read_header(text: TextHead, path: Path) -> _Header:
    """Parse the header lines up to the column header or the first data row."""
    header: dict[str, list[str]] = {}
    where: dict[str, int] = {}
    events: list[tuple[str, int, float]] = []
    i = 0
    while (line := text.line(i)) is not None:
        cells = line.split("\t")
        key = cells[0].strip()
        if not line.strip():
            i += 1
            continue
        if key.lower() == "frame" or is_number(key) or not _KEY.match(key):
            break
        vals = [c.strip() for c in cells[1:]]
        if key == "EVENT":
            if len(vals) < 3:
                raise FileFormatError("EVENT line needs name, frame and time", path=path,
                                      line=i + 1)
            events.append((vals[0], int(parse_float(vals[1], path=path, line=i + 1, column=3,
                                                     what="event frame")),
                           parse_float(vals[2], path=path, line=i + 1, column=4,
                                       what="event time")))
        else:
            header[key] = vals
            where[key] = i + 1
        i += 1
    if "MARKER_NAMES" not in header:
        raise FileFormatError("not a Qualisys TSV 3D export: no MARKER_NAMES line", path=path,
                              line=i + 1)
    return _Header(header, where, events, i)


def _check_header(hdr: _Header, path: Path, names: list[str], *, needs_rate: bool) -> int:
    """Check the required keys and ``NO_OF_MARKERS``; return ``NO_OF_FRAMES``."""
    header, where = hdr.fields, hdr.where
    for key in ("NO_OF_FRAMES", "NO_OF_MARKERS") + (("FREQUENCY",) if needs_rate else ()):
        if key not in header or not header[key] or not header[key][0]:
            raise FileFormatError(f"header lacks {key}", path=path, line=where.get(key))

    def num(key: str) -> float:
        return parse_float(header[key][0], path=path, line=where[key], column=2, what=key)

    n_frames_hdr, n_markers_hdr = int(num("NO_OF_FRAMES")), int(num("NO_OF_MARKERS"))
    if n_markers_hdr != len(names):
        raise FileFormatError(f"NO_OF_MARKERS says {n_markers_hdr} but MARKER_NAMES lists "
                              f"{len(names)}", path=path, line=where["MARKER_NAMES"])
    return n_frames_hdr


class _Layout(NamedTuple):
    """Where the body starts (0-based line) and which of its columns hold what."""

    data_start: int
    n_fields: int
    names: list[str]
    cols: list[int]
    frame_col: int | None
    time_col: int | None


def _layout(text: TextHead, path: Path, end: int, names: list[str]) -> _Layout:
    """The body's columns, from the column header (``Frame Time P1 X ...``) if any."""
    col_names = [f"{n} {a}" for n in names for a in "XYZ"]
    j = end  # the first non-blank line after the header: column header or first data row
    while (line := text.line(j)) is not None and not line.strip():
        j += 1
    first_cells = line.split("\t") if line is not None else None
    if first_cells is not None and first_cells[0].strip().lower() == "frame":
        return _layout_from_column_header(path, j, first_cells, col_names)
    m = len(names)
    first = list(first_cells) if first_cells is not None else []
    while first and not first[-1].strip():
        first.pop()
    if len(first) == 3 * m + 2:
        frame_col, time_col, off = 0, 1, 2
    elif len(first) == 3 * m or first_cells is None:
        frame_col, time_col, off = None, None, 0
    else:
        raise FileFormatError(f"data rows have {len(first)} values; expected {3 * m} "
                              f"or {3 * m + 2} for {m} markers", path=path,
                              line=j + 1)
    return _Layout(j, off + 3 * m, (["Frame", "Time"] if off else []) + col_names,
                   list(range(off, off + 3 * m)), frame_col, time_col)


def _layout_from_column_header(path: Path, j: int, hcells: list[str],
                               col_names: list[str]) -> _Layout:
    """The body's columns named by the column header on 0-based line ``j``."""
    hdr = [c.strip() for c in hcells]
    lookup = {c: k for k, c in enumerate(hdr) if c}
    cols = []
    known = set(col_names) | {"Frame", "Time"}
    stray = [k for k, c in enumerate(hdr) if c and c not in known]
    for cname in col_names:
        if cname not in lookup:
            raise FileFormatError(f"column header lacks {cname!r} (MARKER_NAMES and the "
                                  "column header disagree)", path=path, line=j + 1,
                                  column=(stray[0] if stray else len(hdr)) + 1)
        cols.append(lookup[cname])
    return _Layout(j + 1, max(lookup.values()) + 1, list(hdr), cols, lookup.get("Frame"),
                   lookup.get("Time"))


def write_qualisys(path: str | Path, traj: MarkerTrajectories, /, *, units: str = "mm") -> None:
    """Write a QTM-style TSV 3-D export (atomically).

    Missing samples are written as ``0.000000 0.000000 0.000000`` (QTM's convention),
    coordinates in mm with 6 decimals (1 nm), times with 9 decimals [s].
    ``TRAJECTORY_TYPES`` is ``Measured``, ``Mixed`` (some samples filled) or
    ``Gap-filled`` from ``traj.filled``.
    """
    if units.strip().lower() not in ("mm", "millimeter", "millimeters", "millimetre",
                                     "millimetres"):
        raise UnitsError(f"Qualisys TSV stores millimetres; cannot write units {units!r}",
                         path=path)
    scale, dec = writer_units(path, "mm")
    t_n, m_n = traj.n_frames, traj.n_markers
    kinds = []
    for j in range(m_n):
        f = traj.filled[~traj.missing[:, j], j]
        kinds.append("Measured" if not f.any() else "Gap-filled" if f.all() else "Mixed")
    out = [
        f"NO_OF_FRAMES\t{t_n}",
        "NO_OF_CAMERAS\t0",
        f"NO_OF_MARKERS\t{m_n}",
        f"FREQUENCY\t{traj.rate_hz!r}",
        "NO_OF_ANALOG\t0",
        "ANALOG_FREQUENCY\t0",
        "DESCRIPTION\t--",
        "TIME_STAMP\t--",
        "DATA_INCLUDED\t3D",
        "MARKER_NAMES\t" + "\t".join(traj.names),
        "TRAJECTORY_TYPES\t" + "\t".join(kinds),
        "\t".join(["Frame", "Time"] + [f"{n} {a}" for n in traj.names for a in "XYZ"]),
    ]
    zero = f"{0.0:.{dec}f}"
    cells = format_rows(traj.positions.reshape(t_n, 3 * m_n) / scale, dec, sep="\t",
                        missing=zero)
    out += [f"{i + 1}\t{traj.time[i]:.9f}\t{c}" for i, c in enumerate(cells)]
    atomic_write_text(path, "\n".join(out) + "\n")
