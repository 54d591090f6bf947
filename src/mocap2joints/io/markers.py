"""One entry point for marker recordings: pick the format, read or write.

Formats: ``"c3d"`` (.c3d), ``"trc"`` (.trc, tab- or comma-separated), ``"qualisys"``
(.tsv, QTM 3-D export), ``"csv"`` (.csv, wide table), ``"motive"`` (.csv, OptiTrack
Motive export, first row ``Format Version,...``) and ``"nexus"`` (.csv, Vicon Nexus
export with a ``Trajectories`` block).  A ``.csv`` file's first line tells which of
the CSV exporters wrote it (a TRC re-saved as ``.csv`` is a TRC); with an unknown
extension the content decides (C3D magic byte, ``PathFileType``, ``NO_OF_FRAMES``,
``Format Version`` or a Nexus block name on the first line).
"""

from __future__ import annotations

from pathlib import Path

from mocap2joints.errors import ConfigError, FileFormatError
from mocap2joints.io.c3d import read_c3d, write_c3d
from mocap2joints.io.csvwide import read_csv_markers, write_csv_markers
from mocap2joints.io.lost import mark_lost_samples
from mocap2joints.io.motive import is_motive, read_motive, write_motive
from mocap2joints.io.nexus import is_nexus, read_nexus, write_nexus
from mocap2joints.io.qualisys import read_qualisys, write_qualisys
from mocap2joints.io.trc import read_trc, write_trc
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["ALIASES", "FORMATS", "detect_format", "read_markers", "write_markers"]

#: format -> (reader, writer, extension)
FORMATS = {
    "c3d": (read_c3d, write_c3d, ".c3d"),
    "trc": (read_trc, write_trc, ".trc"),
    "qualisys": (read_qualisys, write_qualisys, ".tsv"),
    "csv": (read_csv_markers, write_csv_markers, ".csv"),
    "motive": (read_motive, write_motive, ".csv"),
    "nexus": (read_nexus, write_nexus, ".csv"),
}
#: other names accepted for a format (``fmt=``, ``--input-format``)
ALIASES = {"tsv": "qualisys", "qtm": "qualisys", "optitrack": "motive", "vicon": "nexus"}
_ALIASES = ALIASES
#: extension -> format written (and read unless the content says otherwise): the first
#: format registered with that extension
_BY_EXT: dict[str, str] = {}
for _name, (_r, _w, _ext) in FORMATS.items():
    _BY_EXT.setdefault(_ext, _name)

#: What each CSV-like exporter looks like, for the error on an unrecognised CSV.
UNDERSTOOD_CSV = ("wide CSV (time,NAME_x,NAME_y,NAME_z,...)",
                  "OptiTrack Motive CSV 1.1-1.23 (first row 'Format Version,...')",
                  "Vicon Nexus CSV (a 'Trajectories' block)",
                  "TRC saved comma-separated (first row 'PathFileType')")


def _sniff(head: bytes) -> str | None:
    """Format named by a file's first bytes, or ``None``."""
    if len(head) >= 2 and head[1] == 0x50 and not head[:1].isalpha():
        return "c3d"
    text = head.decode("latin-1").lstrip("\ufeff").lstrip("\xef\xbb\xbf")
    first = text.split("\n", 1)[0].split("\r", 1)[0]
    if first.startswith("PathFileType"):
        return "trc"
    if first.startswith("NO_OF_FRAMES"):
        return "qualisys"
    if is_motive(first):
        return "motive"
    if is_nexus(first):
        return "nexus"
    return None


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
    if ext in _BY_EXT and ext not in (".csv", ".txt"):
        return _BY_EXT[ext]
    try:
        with path.open("rb") as fh:
            head = fh.read(512)
    except OSError as exc:
        if ext in _BY_EXT:
            return _BY_EXT[ext]  # the reader names the problem
        raise FileFormatError(f"cannot read file: {exc.strerror}", path=path) from None
    found = _sniff(head)
    if found is not None:
        return found
    if ext in _BY_EXT:
        return _BY_EXT[ext]
    raise FileFormatError("cannot tell the marker file format from the extension "
                          f"{ext or '(none)'!r} or the content (understood: C3D, TRC, "
                          f"Qualisys TSV, {'; '.join(UNDERSTOOD_CSV)}); rename it to .c3d, .trc, "
                          f".tsv or .csv, or name the format (--input-format {'|'.join(FORMATS)}; "
                          "from Python: fmt=)", path=path)


def read_markers(
    path: str | Path,
    /,
    *,
    fmt: str | None = None,
    units: str | None = None,
    rate_hz: float | None = None,
    keep_zeros: bool = False,
) -> MarkerTrajectories:
    """Read a marker recording; lost samples written as positions become missing.

    Every reader's output passes :func:`~mocap2joints.io.lost.mark_lost_samples`:
    exact ``0,0,0`` triples (Vicon's lost sample) and coordinates beyond
    :data:`~mocap2joints.io.lost.MAX_COORDINATE_M` are set ``NaN`` and counted per
    marker in ``meta["lost_samples"]``.

    Parameters
    ----------
    path : str or Path
        The recording.
    fmt : {"c3d", "trc", "qualisys", "csv", "motive", "nexus"}, optional
        Format; default from the extension / content (:func:`detect_format`).
    units : str, optional
        Length unit of the stored coordinates (``m``, ``cm``, ``mm``, ``um``, ``in``),
        overriding or supplying the file's (the CLI's ``--input-units``).
    rate_hz : float, optional
        Sampling rate [Hz], overriding or supplying the file's.
    keep_zeros : bool
        Keep exact ``0,0,0`` triples as positions (``--keep-zeros``).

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
    traj = FORMATS[name][0](path, units=units, rate_hz=rate_hz)
    return mark_lost_samples(traj, keep_zeros=keep_zeros)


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
    fmt : str, optional
        A key of :data:`FORMATS` or :data:`ALIASES`; default from the extension.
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
