"""One entry point for marker recordings: pick the format, read or write.

Formats: ``"c3d"`` (.c3d), ``"trc"`` (.trc), ``"qualisys"`` (.tsv, QTM 3-D export),
``"csv"`` (.csv, wide table).  With an unknown extension the content decides
(C3D magic byte, ``PathFileType`` or ``NO_OF_FRAMES`` first line).
"""

from __future__ import annotations

from pathlib import Path

from mocap2joints.errors import ConfigError, FileFormatError
from mocap2joints.io.c3d import read_c3d, write_c3d
from mocap2joints.io.csvwide import read_csv_markers, write_csv_markers
from mocap2joints.io.qualisys import read_qualisys, write_qualisys
from mocap2joints.io.trc import read_trc, write_trc
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["FORMATS", "detect_format", "read_markers", "write_markers"]

#: format -> (reader, writer, extension)
FORMATS = {
    "c3d": (read_c3d, write_c3d, ".c3d"),
    "trc": (read_trc, write_trc, ".trc"),
    "qualisys": (read_qualisys, write_qualisys, ".tsv"),
    "csv": (read_csv_markers, write_csv_markers, ".csv"),
}
_ALIASES = {"tsv": "qualisys", "qtm": "qualisys"}
_BY_EXT = {ext: name for name, (_, _, ext) in FORMATS.items()}


def _normalise(fmt: str) -> str:
    key = _ALIASES.get(fmt.strip().lower(), fmt.strip().lower())
    if key not in FORMATS:
        raise ConfigError(f"unknown marker file format {fmt!r} (valid: {', '.join(FORMATS)})")
    return key


def detect_format(path: str | Path, /) -> str:
    """Format name of a marker file, from its extension, else from its first bytes.

    Raises
    ------
    FileFormatError
        When neither the extension nor the content identifies a supported format.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext in _BY_EXT:
        return _BY_EXT[ext]
    try:
        with path.open("rb") as fh:
            head = fh.read(512)
    except OSError as exc:
        raise FileFormatError(f"cannot read file: {exc.strerror}", path=path) from None
    if len(head) >= 2 and head[1] == 0x50:
        return "c3d"
    text = head.decode("latin-1").lstrip("\ufeff")
    if text.startswith("PathFileType"):
        return "trc"
    if text.startswith("NO_OF_FRAMES"):
        return "qualisys"
    raise FileFormatError("cannot tell the marker file format from the extension "
                          f"{ext or '(none)'!r} or the content; rename it to .c3d, .trc, .tsv "
                          f"or .csv, or name the format (--input-format {'|'.join(FORMATS)}; "
                          "from Python: fmt=)", path=path)


def read_markers(
    path: str | Path,
    /,
    *,
    fmt: str | None = None,
    units: str | None = None,
    rate_hz: float | None = None,
) -> MarkerTrajectories:
    """Read a marker recording.

    Parameters
    ----------
    path : str or Path
        The recording.
    fmt : {"c3d", "trc", "qualisys", "csv"}, optional
        Format; default from the extension / content (:func:`detect_format`).
    units : str, optional
        Length unit of the stored coordinates (``m``, ``cm``, ``mm``, ``um``, ``in``),
        overriding or supplying the file's (the CLI's ``--input-units``).
    rate_hz : float, optional
        Sampling rate [Hz], overriding or supplying the file's.

    Returns
    -------
    MarkerTrajectories
        Positions (T, M, 3) [m], labels in file order, ``NaN`` = missing.  ``meta``
        holds ``source``, ``format``, ``units`` (as found in the file, ``None`` if
        absent), ``units_used``, ``n_frames`` and format-specific extras.

    Raises
    ------
    UnitsError
        Units missing or unknown (naming the file).
    FileFormatError
        Malformed or truncated file (naming file, line and column).
    """
    path = Path(path)
    name = _normalise(fmt) if fmt is not None else detect_format(path)
    if not path.is_file():
        raise FileFormatError("cannot read file: no such file", path=path)
    return FORMATS[name][0](path, units=units, rate_hz=rate_hz)


def write_markers(
    path: str | Path,
    traj: MarkerTrajectories,
    /,
    *,
    fmt: str | None = None,
    units: str = "mm",
) -> None:
    """Write a marker recording atomically (format from ``fmt`` or the extension).

    Parameters
    ----------
    path : str or Path
        Target file.
    traj : MarkerTrajectories
        Positions [m].
    fmt : {"c3d", "trc", "qualisys", "csv"}, optional
        Format; default from the extension.
    units : str
        Length unit written (default ``"mm"``; Qualisys TSV is always mm).  Text
        formats write enough decimals for 1 nm resolution.
    """
    path = Path(path)
    if fmt is not None:
        name = _normalise(fmt)
    elif path.suffix.lower() in _BY_EXT:
        name = _BY_EXT[path.suffix.lower()]
    else:
        raise ConfigError(f"cannot choose a marker format for {path} from its extension; "
                          f"use one of {', '.join(_BY_EXT)} (from Python: or pass fmt=)")
    FORMATS[name][1](path, traj, units=units)
