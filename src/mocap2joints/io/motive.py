"""OptiTrack Motive CSV exports (format versions 1.1 to 1.23 and later).

Layout (comma separated)::

    Format Version,1.23,Take Name,T1,Capture Frame Rate,240.000000,Export Frame Rate,240.000000,
        ...,Total Exported Frames,1200,Rotation Type,Quaternion,Length Units,Millimeters,...
    <blank line>
    ,Type,Rigid Body,...,Rigid Body Marker,...,Marker,Marker,Marker,...
    ,Name,hand,...,hand:Marker1,...,hand:P1,hand:P1,hand:P1,...,Unlabeled 1000,...
    ,ID,1,...
    ,,Rotation,...,Position,Position,Position,...
    Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,...
    0,0.000000,...

The first row holds ``key,value`` pairs; the rate is ``Export Frame Rate`` (else
``Capture Frame Rate``); ``Length Units`` (``Millimeters``, ``Centimeters``,
``Meters``) is absent in format 1.1, where ``units=`` (``--input-units``) is required.
Then come the ``Type`` / ``Name`` / ``ID`` (/ ``Parent``) rows -- with their keyword in
the first or second cell, or none at all (then they are taken in that order) -- the
quantity row (``Position``, ``Rotation``, ``Mean Marker Error``, ...) and the axis row
starting with ``Frame``.  An optional ``TimeCode`` column after the time is skipped.

The markers are the ``Marker`` columns with ``Position`` X/Y/Z and a name other than
``Unlabeled ...``; names are kept as written (``Asset:Marker``: the marker-set
matching ignores the ``Asset:`` prefix).  Rigid bodies, rigid-body and bone markers
and unlabelled markers are ignored and listed in ``meta["ignored"]``.  Empty cells
are missing samples.
"""

from __future__ import annotations

from pathlib import Path

from mocap2joints.errors import FileFormatError
from mocap2joints.io._common import (
    check_frame_count,
    check_rate,
    format_rows,
    marker_recording,
    resolve_units,
    scaled_xyz,
    stated_rate,
    writer_units,
)
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.io.stream import TextHead, check_increasing, read_body
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["read_motive", "write_motive", "is_motive"]

_KEYWORDS = ("type", "name", "id", "parent")
_MAX_HEADER_LINES = 40
#: Motive's unit words -> the package's length units.
_UNITS = {"millimeters": "mm", "centimeters": "cm", "meters": "m", "inches": "in"}


def is_motive(first_line: str) -> bool:
    """Whether a file's first line is a Motive CSV header row."""
    return first_line.lstrip("\ufeff").strip().lower().startswith("format version,")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.split(",")]


def read_motive(
    path: str | Path, /, *, units: str | None = None, rate_hz: float | None = None
) -> MarkerTrajectories:
    """Read an OptiTrack Motive CSV export.

    Parameters
    ----------
    path : str or Path
        The ``.csv`` export.
    units : str, optional
        Length unit of the coordinates, overriding ``Length Units`` (required for
        format 1.1, which states none).
    rate_hz : float, optional
        Sampling rate [Hz], overriding the export frame rate (times stay the file's).

    Returns
    -------
    MarkerTrajectories
        The labelled markers' positions (T, M, 3) [m], names as in the file;
        ``meta["header"]`` holds the first row's pairs, ``meta["ignored"]`` the
        rigid bodies, their markers and the unlabelled markers skipped.

    Raises
    ------
    FileFormatError
        Naming the file, line and column of a malformed header or data cell.
    UnitsError
        No ``Length Units`` and no ``units`` given, or an unknown unit.
    """
    path = Path(path)
    rate_override = check_rate(rate_hz)
    head = TextHead(path)
    cells, header = _header_pairs(head, path)
    rows, frame_line, axes = _label_rows(head, path)
    keyed, qty = _keyed_rows(rows, path, frame_line)
    order, cols, ignored = _marker_columns(path, axes, keyed, qty)
    unit_word = header.get("Length Units")
    found_units = _UNITS.get(unit_word.strip().lower(), unit_word) if unit_word else None
    unit, scale = resolve_units(path, found_units, units, line=1)
    rate = _rate(path, cells, header, rate_override)
    names_row = keyed["name"][1]
    col_names = [f"{_cell(names_row, k) or axes[k]} {axes[k]}" for k in range(len(axes))]
    body = read_body(path, offset=head.offset(frame_line + 1), first_line=frame_line + 2,
                     sep=",", n_fields=len(axes), names=col_names, required=frozenset({0, 1}),
                     encoding=head.encoding,
                     groups={"frame": [0], "time": [1], "xyz": cols})
    total = header.get("Total Exported Frames")
    if total and total.isdigit():
        check_frame_count(int(total), body.n_rows, what="Total Exported Frames", path=path,
                          line=1, column=cells.index("Total Exported Frames") + 2)
    t = body.arrays["time"][:, 0]
    check_increasing(path, t, body, column=2, what="Time (Seconds)")
    return marker_recording(
        path, "motive", positions=scaled_xyz(body.arrays["xyz"], len(order), scale),
        names=order, rate_hz=rate, time=t, units_found=found_units, units_used=unit,
        units_given=units, format_version=header.get("Format Version", ""),
        take_name=header.get("Take Name"), header=header, ignored=ignored,
        first_frame=body.first_int("frame"))


def _rate(path: Path, cells: list[str], header: dict[str, str],
          rate_override: float | None) -> float:
    """Sampling rate [Hz]: ``rate_hz``, else ``Export Frame Rate``, else ``Capture Frame Rate``."""
    rate_key = next((k for k in ("Export Frame Rate", "Capture Frame Rate") if header.get(k)),
                    None)
    if rate_override is None and rate_key is None:
        raise FileFormatError("Motive CSV header states no Export/Capture Frame Rate; pass "
                              "rate_hz (--rate)", path=path, line=1)
    return stated_rate(rate_override, header.get(rate_key or "", ""), path=path, line=1,
                       column=cells.index(rate_key) + 2 if rate_key else 0,
                       what=rate_key or "")


def _cell(row: list[str], j: int) -> str:
    return row[j] if j < len(row) else ""


def _header_pairs(head: TextHead, path: Path) -> tuple[list[str], dict[str, str]]:
    """The first row's cells and its ``key,value`` pairs."""
    first = head.line(0)
    if first is None or not is_motive(first):
        raise FileFormatError("not a Motive CSV export: the first row does not start with "
                              "'Format Version'", path=path, line=1)
    cells = _cells(first.lstrip("\ufeff"))
    return cells, {cells[i]: cells[i + 1] if i + 1 < len(cells) else ""
                   for i in range(0, len(cells), 2) if cells[i]}


def _label_rows(head: TextHead, path: Path) -> tuple[list[tuple[int, list[str]]], int, list[str]]:
    """The non-blank rows above the axis row, its 0-based line and its cells."""
    rows: list[tuple[int, list[str]]] = []
    frame_line = None
    for i in range(1, _MAX_HEADER_LINES):
        line = head.line(i)
        if line is None:
            break
        c = _cells(line)
        if c and c[0].lower() == "frame":
            frame_line = i
            axes = c
            break
        if any(c):
            rows.append((i, c))
    if frame_line is None:
        raise FileFormatError("Motive CSV without the 'Frame,Time (Seconds),X,Y,Z,...' row",
                              path=path, line=2)
    if len(axes) < 2 or not axes[1].lower().startswith("time"):
        raise FileFormatError(f"second cell of the Frame row must be the time, got "
                              f"{axes[1] if len(axes) > 1 else ''!r}", path=path,
                              line=frame_line + 1, column=2)
    return rows, frame_line, axes


def _keyed_rows(rows: list[tuple[int, list[str]]], path: Path,
                frame_line: int) -> tuple[dict[str, tuple[int, list[str]]], list[str]]:
    """The Type / Name / ID / Parent rows by keyword, and the quantity row."""
    keyed = {}
    plain = []
    for i, c in rows:
        key = next((x.lower() for x in c[:2] if x), "")
        if key in _KEYWORDS:
            keyed[key] = (i, c)
        else:
            plain.append((i, c))
    if not plain:
        raise FileFormatError("Motive CSV lacks the quantity row (',,Position,Position,...') "
                              "above the Frame row", path=path, line=frame_line)
    qty_line, qty = plain[-1]
    if not keyed:  # no keywords: Type, Name, ID, Parent in order
        keyed = {k: r for k, r in zip(_KEYWORDS, plain[:-1], strict=False)}
    for k in ("type", "name"):
        if k not in keyed:
            raise FileFormatError(f"Motive CSV lacks the {k.capitalize()} row", path=path,
                                  line=qty_line + 1)
    return keyed, qty


def _marker_columns(path: Path, axes: list[str], keyed: dict[str, tuple[int, list[str]]],
                    qty: list[str]) -> tuple[list[str], list[int], dict[str, list[str]]]:
    """Labelled markers (in order), their X/Y/Z columns, and what was ignored by kind."""
    types, names_row = keyed["type"][1], keyed["name"][1]
    ignored: dict[str, list[str]] = {}
    order: list[str] = []
    cols: list[int] = []
    j = 3 if len(axes) > 2 and axes[2].lower() == "timecode" else 2
    while j < len(axes):
        typ, qn = _cell(types, j), _cell(qty, j).lower()
        if axes[j].upper() == "X" and qn == "position" and \
                [a.upper() for a in axes[j:j + 3]] == ["X", "Y", "Z"]:
            name = next((_cell(names_row, k) for k in range(j, j + 3) if _cell(names_row, k)),
                        "")
            kind = typ.lower()
            if kind == "marker" and name and not name.lower().startswith("unlabeled"):
                if name in order:
                    raise FileFormatError(f"marker {name!r} appears twice", path=path,
                                          line=keyed["name"][0] + 1, column=j + 1)
                order.append(name)
                cols += [j, j + 1, j + 2]
            else:
                what = ("unlabelled markers" if kind == "marker" else
                        f"{kind or 'untyped'} positions")
                ignored.setdefault(what, []).append(name or f"column {j + 1}")
            j += 3
            continue
        if typ and qn != "position":
            label = _cell(names_row, j) or f"column {j + 1}"
            group = f"{typ.lower()} {qn or 'values'}"
            if label not in ignored.get(group, []):
                ignored.setdefault(group, []).append(label)
        j += 1
    if not order:
        found = ", ".join(f"{k}: {len(v)}" for k, v in ignored.items()) or "none"
        raise FileFormatError(f"Motive CSV has no labelled marker positions (Type 'Marker', "
                              f"Position X/Y/Z; found {found}); label the markers in Motive "
                              "and export them", path=path, line=keyed["type"][0] + 1)
    return order, cols, ignored


def write_motive(path: str | Path, traj: MarkerTrajectories, /, *, units: str = "mm",
                 version: str = "1.23", asset: str = "hand", rigid_body: bool = False,
                 unlabelled: int = 0) -> None:
    """Write a Motive-style CSV export (atomically): for tests and synthetic data.

    Parameters
    ----------
    path : str or Path
        Target file.
    traj : MarkerTrajectories
        Positions [m]; written as labelled ``Marker`` columns named ``asset:name``.
    units : str
        Length unit (``mm``, ``cm`` or ``m``); format ``"1.1"`` writes no ``Length
        Units`` (as Motive 1.1 did).
    version : str
        ``Format Version`` written; ``"1.1"`` also uses the older keyword-less label
        rows and ``Total Frames``.
    asset : str
        Asset (skeleton / marker set) name prefixed to the labels.
    rigid_body : bool
        Add a rigid body (rotation + position, all-NaN mean-error column) before the
        markers, as Motive exports by default.  Off by default: the file then holds
        only ``traj`` (the synthetic data switch it on to look like real exports).
    unlabelled : int
        Unlabelled marker columns added after the labelled ones (empty cells;
        default none).
    """
    scale, dec = writer_units(path, units)
    t_n, m_n = traj.n_frames, traj.n_markers
    pairs = _header_row(traj, units, version)
    types, names, ids, qty, axes = _label_columns(traj, version, asset, rigid_body, unlabelled)
    if version == "1.1":
        label_rows = [",," + ",".join(r) for r in (types, names, ids)]
    else:
        label_rows = [f",{k}," + ",".join(r) for k, r in (("Type", types), ("Name", names),
                                                          ("ID", ids))]
    out = [",".join(f"{k},{v}" for k, v in pairs), "", *label_rows,
           ",," + ",".join(qty), "Frame,Time (Seconds)," + ",".join(axes)]
    cells = format_rows(traj.positions.reshape(t_n, 3 * m_n) / scale, dec, sep=",")
    pre = ",,,,,,,," if rigid_body else ""
    post = ",,," * unlabelled
    out += [f"{i},{traj.time[i]:.6f},{pre}{c}{post}" for i, c in enumerate(cells)]
    atomic_write_text(path, "\n".join(out) + "\n")


def _header_row(traj: MarkerTrajectories, units: str, version: str) -> list[tuple[str, str]]:
    """The ``key,value`` pairs of the first row :func:`write_motive` writes."""
    word = {v: k for k, v in _UNITS.items()}.get(units)
    rate = f"{traj.rate_hz:.6f}"
    t_n = traj.n_frames
    pairs = [("Format Version", version), ("Take Name", "synthetic"), ("Take Notes", ""),
             ("Capture Frame Rate", rate), ("Export Frame Rate", rate),
             ("Capture Start Time", "2026-01-01 09.00.00.000 AM"),
             ("Capture Start Frame", "0")]
    if version == "1.1":
        pairs += [("Total Frames", str(t_n)), ("Rotation Type", "Quaternion")]
    else:
        pairs += [("Total Frames in Take", str(t_n)), ("Total Exported Frames", str(t_n)),
                  ("Rotation Type", "Quaternion"), ("Length Units", word or units),
                  ("Coordinate Space", "Global")]
    return pairs


def _label_columns(traj: MarkerTrajectories, version: str, asset: str, rigid_body: bool,
                   unlabelled: int) -> tuple[list[str], ...]:
    """The Type, Name, ID, quantity and axis cells of :func:`write_motive`'s columns."""
    types: list[str] = []
    names: list[str] = []
    ids: list[str] = []
    qty: list[str] = []
    axes: list[str] = []
    if rigid_body:
        types += ["Rigid Body"] * 8
        names += [asset] * 8
        ids += ["1"] * 8
        qty += ["Rotation"] * 4 + ["Position"] * 3 + ["Mean Marker Error"]
        axes += ["X", "Y", "Z", "W", "X", "Y", "Z", ""]
    for k, n in enumerate(traj.names):
        types += ["Marker"] * 3
        names += [f"{asset}:{n}"] * 3
        ids += [f"{asset}:{n}" if version != "1.1" else str(k + 2)] * 3
        qty += ["Position"] * 3
        axes += ["X", "Y", "Z"]
    for u in range(unlabelled):
        types += ["Marker"] * 3
        names += [f"Unlabeled {1000 + u}"] * 3
        ids += [f"{1000 + u}"] * 3
        qty += ["Position"] * 3
        axes += ["X", "Y", "Z"]
    return types, names, ids, qty, axes
