"""TRC marker files (OpenSim / Cortex ``PathFileType 4 (X/Y/Z)``).

Layout (tab separated)::

    PathFileType  4  (X/Y/Z)  trial.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    480  480  1000  19  mm  480  1  1000
    Frame#  Time  P1        P2 ...
                  X1 Y1 Z1  X2 Y2 Z2 ...
    <blank line>
    1  0.000000  x y z  x y z ...

Empty cells are missing samples.  Tolerated quirks: extra header lines before the
``Frame#`` row, blank lines, trailing tabs, any first frame number, and a file
re-saved comma-separated (by a spreadsheet): the separator is that of the
``PathFileType`` line (tab unless it holds a comma and no tab).  ``NumFrames``
or ``NumMarkers`` disagreeing with the data is an error naming the header line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mocap2joints.errors import FileFormatError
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
from mocap2joints.io.stream import TextHead, check_increasing, read_body
from mocap2joints.io.timecheck import check_plausible_rate, check_time_matches_rate
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["read_trc", "write_trc"]

_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
         "OrigDataStartFrame", "OrigNumFrames")


def _separator(head: TextHead) -> str:
    """Cell separator: tab, or comma for a TRC re-saved comma-separated."""
    first = head.line(0) or ""
    return "," if "," in first and "\t" not in first else "\t"


def _find(head: TextHead, start: int, first_cell: str, sep: str = "\t") -> int | None:
    """First header line from ``start`` whose first cell is ``first_cell``.

    The search stops at the first data row (a line starting with a number).
    """
    i = start
    while (line := head.line(i)) is not None:
        cell = line.split(sep, 1)[0].strip()
        if cell.lower() == first_cell.lower():
            return i
        if is_number(cell):
            return None
        i += 1
    return None


def read_trc(
    path: str | Path, /, *, units: str | None = None, rate_hz: float | None = None
) -> MarkerTrajectories:
    """Read a TRC file.

    The header is parsed line by line; the numeric body is streamed into a
    preallocated array (:func:`~mocap2joints.io._common.read_body`), so the memory
    needed is about that of the returned positions.

    Parameters
    ----------
    path : str or Path
        The ``.trc`` file.
    units : str, optional
        Length unit of the coordinates, overriding the ``Units`` header field.
    rate_hz : float, optional
        Sampling rate [Hz], overriding ``DataRate`` (times stay those of the file).

    Returns
    -------
    MarkerTrajectories
        Positions (T, M, 3) [m], names in file order, times from the ``Time`` column.

    Raises
    ------
    FileFormatError
        Naming the file, line and column of a malformed header or data cell.
    UnitsError
        ``Units`` absent or unknown and no ``units`` given.
    """
    path = Path(path)
    rate_override = check_rate(rate_hz)
    head = TextHead(path)
    sep = _separator(head)
    hdr = _Header.read(head, path, sep)
    rate = stated_rate(rate_override, hdr.values.get("DataRate", ""), path=path,
                       line=hdr.line + 1, column=hdr.column("DataRate"), what="DataRate")
    check_plausible_rate(rate, path=path, what="DataRate", line=hdr.line + 1,
                         column=hdr.column("DataRate"))
    found_units = hdr.values.get("Units") or None
    unit, scale = resolve_units(path, found_units, units, line=hdr.line + 1,
                                column=hdr.column("Units") if "Units" in hdr.keys else None)
    f, names = _marker_names(head, path, sep, hdr)
    n_fields = 2 + 3 * len(names)
    col_names = ["Frame#", "Time"] + [f"{n} {a}" for n in names for a in "XYZ"]
    body = read_body(path, offset=head.offset(f + 2), first_line=f + 3, sep=sep,
                     n_fields=n_fields, names=col_names, required=frozenset({0, 1}),
                     encoding=head.encoding,
                     groups={"frame": [0], "time": [1], "xyz": list(range(2, n_fields))},
                     rows_stated=hdr.n_frames)
    check_frame_count(hdr.n_frames, body.n_rows, what="NumFrames", path=path,
                      line=hdr.line + 1, column=hdr.column("NumFrames"))
    t = body.arrays["time"][:, 0]
    check_increasing(path, t, body, column=2, what="Time")
    if rate_override is None:  # an explicit rate_hz overrides the file's rate and its times
        check_time_matches_rate(path, t, rate, body, column=2)
    return marker_recording(
        path, "trc", positions=scaled_xyz(body.arrays["xyz"], len(names), scale), names=names,
        rate_hz=rate, time=t, units_found=found_units, units_used=unit, units_given=units,
        separator="comma" if sep == "," else "tab", first_frame=body.first_int("frame"),
        header={key: hdr.values[key] for key in hdr.keys if key in hdr.values and key})


@dataclass(frozen=True)
class _Header:
    """The ``DataRate NumFrames ...`` line (0-based ``line``) and the values below it."""

    line: int
    keys: list[str]
    values: dict[str, str]
    n_frames: int
    n_markers: int

    def column(self, key: str) -> int:
        """1-based column of ``key``."""
        return self.keys.index(key) + 1

    @classmethod
    def read(cls, head: TextHead, path: Path, sep: str) -> _Header:
        """Find and check the header; ``NumFrames`` and ``NumMarkers`` as numbers."""
        k = _find(head, 0, "DataRate", sep)
        key_line, val_line = (head.line(k), head.line(k + 1)) if k is not None else (None, None)
        if k is None or key_line is None or val_line is None:
            raise FileFormatError("not a TRC file: no 'DataRate NumFrames ...' header line",
                                  path=path, line=1)
        keys = [c.strip() for c in key_line.split(sep)]
        vals = [c.strip() for c in val_line.split(sep)]
        for key in ("DataRate", "NumFrames", "NumMarkers"):
            if key not in keys:
                raise FileFormatError(f"TRC header lacks {key!r}", path=path, line=k + 1)
            if keys.index(key) >= len(vals) or not vals[keys.index(key)]:
                raise FileFormatError(f"TRC header gives no value for {key!r}", path=path,
                                      line=k + 2, column=keys.index(key) + 1)
        values = dict(zip(keys, vals, strict=False))

        def num(key: str) -> int:
            return int(parse_float(values[key], path=path, line=k + 2,
                                   column=keys.index(key) + 1, what=key))

        return cls(k + 1, keys, values, num("NumFrames"), num("NumMarkers"))


def _marker_names(head: TextHead, path: Path, sep: str, hdr: _Header) -> tuple[int, list[str]]:
    """0-based line of the ``Frame#`` row and the marker names it gives (checked)."""
    f = _find(head, hdr.line + 1, "Frame#", sep)
    name_line, coord_line = (head.line(f), head.line(f + 1)) if f is not None else (None, None)
    if f is None or name_line is None or coord_line is None:
        raise FileFormatError("TRC header lacks the 'Frame#  Time  <names>' row", path=path,
                              line=hdr.line + 2)
    names = [c.strip() for c in name_line.split(sep)[2:] if c.strip()]
    if len(names) != hdr.n_markers:
        raise FileFormatError(f"NumMarkers says {hdr.n_markers} but the Frame# row names "
                              f"{len(names)} markers", path=path, line=f + 1)
    coord = [c.strip() for c in coord_line.split(sep)[2:] if c.strip()]
    if len(coord) != 3 * len(names):
        raise FileFormatError(f"coordinate row has {len(coord)} labels, expected "
                              f"{3 * len(names)} (X1 Y1 Z1 ...)", path=path, line=f + 2)
    return f, names


def write_trc(path: str | Path, traj: MarkerTrajectories, /, *, units: str = "mm",
              sep: str = "\t") -> None:
    """Write a TRC file (atomically), frames numbered from 1, missing samples as empty cells.

    Coordinates are written with enough decimals for 1 nm resolution (6 in mm), times
    with 9 decimals [s].  ``sep=","`` writes the comma-separated variant a spreadsheet
    saves.
    """
    scale, dec = writer_units(path, units)
    rate = repr(float(traj.rate_hz))
    t_n, m_n = traj.n_frames, traj.n_markers
    out = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "\t".join(_KEYS),
        "\t".join([rate, rate, str(t_n), str(m_n), units, rate, "1", str(t_n)]),
        "\t".join(["Frame#", "Time"] + [f"{n}\t\t" for n in traj.names]).rstrip("\t"),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m_n + 1)),
        "",
    ]
    cells = format_rows(traj.positions.reshape(t_n, 3 * m_n) / scale, dec, sep="\t")
    out += [f"{i + 1}\t{traj.time[i]:.9f}\t{c}" for i, c in enumerate(cells)]
    if sep != "\t":
        out = [line.replace("\t", sep) for line in out]
    atomic_write_text(path, "\n".join(out) + "\n")
