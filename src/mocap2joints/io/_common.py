"""Helpers shared by the marker readers and writers: units, text tables, errors.

Not public API.  :func:`parse_numeric` converts rows of text cells at once and, on
failure, names the exact line and column (the marker readers stream their bodies
through :mod:`.stream`, which falls back on it); :func:`make_trajectories` turns
container validation errors into :class:`~mocap2joints.errors.FileFormatError`
naming the file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.conventions import LENGTH_UNITS, length_scale
from mocap2joints.errors import ConfigError, DimensionError, FileFormatError, UnitsError
from mocap2joints.io.files import read_bytes
from mocap2joints.trajectories import MarkerTrajectories

#: Tokens read as a missing value in text formats (compared after ``strip()``).
NA_TOKENS = frozenset({"", "nan", "NaN", "NAN", "null", "NULL", "NA"})

_VALID_UNITS = ", ".join(LENGTH_UNITS)


def read_lines(path: str | Path) -> list[str]:
    """Text lines of ``path`` without line terminators (UTF-8, BOM tolerated, else Latin-1)."""
    raw = read_bytes(path)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.splitlines()


def resolve_units(
    path: str | Path,
    found: str | None,
    override: str | None,
    *,
    line: int | None = None,
    column: int | None = None,
) -> tuple[str, float]:
    """Length unit to apply and its scale [m per unit].

    ``override`` (the caller's ``units=``) wins over the unit ``found`` in the file.

    Raises
    ------
    UnitsError
        When neither is given or the unit is unknown (never guessed).
    """
    if override is not None:
        try:
            return override, length_scale(override)
        except KeyError:
            raise UnitsError(f"unknown length unit {override!r} given for this file "
                             f"(valid: {_VALID_UNITS})", path=path) from None
    if found is None or not str(found).strip():
        raise UnitsError("the file does not state its length units; pass units= "
                         f"(--input-units), one of {_VALID_UNITS}", path=path)
    try:
        return str(found).strip(), length_scale(str(found))
    except KeyError:
        raise UnitsError(f"unknown length unit {found!r} in the file (valid: {_VALID_UNITS}); "
                         "pass units= (--input-units) to override", path=path, line=line,
                         column=column) from None


def writer_units(path: str | Path, units: str) -> tuple[float, int]:
    """Scale [m per unit] and the number of decimals giving <= 1 nm resolution (>= 6).

    Raises
    ------
    UnitsError
        For an unknown unit.
    """
    try:
        scale = length_scale(units)
    except KeyError:
        raise UnitsError(f"cannot write in unknown length unit {units!r} "
                         f"(valid: {_VALID_UNITS})", path=path) from None
    return scale, max(6, math.ceil(math.log10(scale * 1e9) - 1e-9))


def check_rate(rate_hz: float | None) -> float | None:
    """Validate a caller-supplied sampling rate [Hz]."""
    if rate_hz is None:
        return None
    try:
        r = float(rate_hz)
    except (TypeError, ValueError):
        r = float("nan")
    if not (math.isfinite(r) and r > 0):
        raise ConfigError(f"rate_hz must be a positive number of Hz, got {rate_hz!r}")
    return r


def parse_float(
    token: str, *, path: str | Path, line: int, column: int, what: str
) -> float:
    """One number from a header cell."""
    try:
        v = float(token)
    except ValueError:
        raise FileFormatError(f"{what} must be a number, got {token.strip()!r}",
                              path=path, line=line, column=column) from None
    if not math.isfinite(v):
        raise FileFormatError(f"{what} must be finite, got {token.strip()!r}",
                              path=path, line=line, column=column)
    return v


def parse_numeric(rows: list[tuple[int, list[str]]], *, n_fields: int, path: str | Path,
                  names: list[str] | None = None, na: frozenset[str] = NA_TOKENS,
                  required: frozenset[int] = frozenset(),
                  usecols: list[int] | None = None) -> np.ndarray:
    """Convert rows of text cells into an array of shape (n_rows, len(usecols)).

    Parameters
    ----------
    rows : list of (int, list of str)
        1-based line number and cells of each data row.
    n_fields : int
        Expected number of cells; extra trailing cells must be blank (trailing
        separators), fewer cells is an error (a truncated or mislabelled row).
    names : list of str, optional
        Names of the ``n_fields`` columns, used in messages.
    na : frozenset of str
        Cells (after ``strip()``) read as ``NaN``.
    required : frozenset of int
        File columns (0-based) that must not be missing (e.g. time).
    usecols : list of int, optional
        0-based columns to convert (default: all ``n_fields``); others are not read.

    Raises
    ------
    FileFormatError
        Naming the file, the 1-based line and column of the first bad cell.
    """
    use = list(range(n_fields)) if usecols is None else list(usecols)
    flat: list[str] = []
    for lineno, cells in rows:
        if len(cells) != n_fields:  # (the common case costs no call)
            _check_cell_count(cells, n_fields, path, lineno)
        flat.extend(cells[j] for j in use)
    width = len(use)
    tokens = ["nan" if c.strip() in na else c for c in flat]
    try:
        arr = np.array(tokens, dtype=float).reshape(len(rows), width)
    except ValueError:
        arr = None
    req = [k for k, j in enumerate(use) if j in required]
    if arr is not None and not (req and np.isnan(arr[:, req]).any()):
        return arr
    _raise_first_bad_cell(rows, tokens, use, names=names, required=required, path=path)
    raise FileFormatError("cannot parse the data rows", path=path)  # pragma: no cover


def _check_cell_count(cells: list[str], n_fields: int, path: str | Path, lineno: int) -> None:
    """Refuse a row with fewer than ``n_fields`` cells, or a value after the last one."""
    if len(cells) < n_fields:
        raise FileFormatError(
            f"row has {len(cells)} cells, expected {n_fields} (truncated row or wrong "
            "number of markers?)", path=path, line=lineno, column=len(cells) + 1)
    if len(cells) > n_fields:
        for j in range(n_fields, len(cells)):
            if cells[j].strip():
                raise FileFormatError(
                    f"unexpected value {cells[j].strip()!r} after the last column "
                    f"(expected {n_fields} cells)", path=path, line=lineno, column=j + 1)


def _raise_first_bad_cell(rows: list[tuple[int, list[str]]], tokens: list[str], use: list[int],
                          *, names: list[str] | None, required: frozenset[int],
                          path: str | Path) -> None:
    """Raise naming the first missing required value or non-number (row-major order)."""
    width = len(use)
    for i, (lineno, _cells) in enumerate(rows):
        for k, j in enumerate(use):
            tok = tokens[i * width + k]
            label = f" ({names[j]})" if names and j < len(names) else ""
            if j in required and tok == "nan":
                raise FileFormatError(f"missing value in required column{label}",
                                      path=path, line=lineno, column=j + 1)
            try:
                float(tok)
            except ValueError:
                raise FileFormatError(f"not a number: {tok.strip()!r}{label}",
                                      path=path, line=lineno, column=j + 1) from None


def make_trajectories(
    path: str | Path,
    *,
    positions: np.ndarray,
    names: list[str] | tuple[str, ...],
    rate_hz: float,
    time: np.ndarray | None,
    meta: dict[str, Any],
    line: int | None = None,
) -> MarkerTrajectories:
    """Build the container; validation problems become errors naming the file.

    ``positions`` belongs to the reader: samples with a missing coordinate are set
    all-NaN in place (block by block), so the container need not copy it.
    """
    from mocap2joints.io.timecheck import check_plausible_rate

    check_plausible_rate(rate_hz, path=path)
    pos = positions
    if isinstance(pos, np.ndarray) and pos.ndim == 3 and pos.shape[2] == 3 \
            and pos.dtype == np.float64 and pos.flags.writeable:
        step = 1 << 13
        for s in range(0, pos.shape[0], step):
            blk = pos[s:s + step]
            tot = blk[..., 0] + blk[..., 1]  # non-finite iff some coordinate is
            tot += blk[..., 2]
            bad = ~np.isfinite(tot)
            if bad.any():
                blk[bad] = np.nan
    try:
        return MarkerTrajectories(positions=positions, names=tuple(names), rate_hz=rate_hz,
                                  time=time, meta=meta)
    except DimensionError as exc:
        raise FileFormatError(str(exc), path=path, line=line) from None


def stated_rate(override: float | None, token: str, *, path: str | Path, line: int,
                column: int, what: str) -> float:
    """The sampling rate [Hz]: the caller's ``override``, else the file's ``token``.

    Raises
    ------
    FileFormatError
        When the file's rate is not a number or not positive (naming line and column).
    """
    if override is not None:
        return override
    rate = parse_float(token, path=path, line=line, column=column, what=what)
    if rate <= 0:
        raise FileFormatError(f"{what} must be positive, got {rate}", path=path, line=line,
                              column=column)
    return rate


def check_frame_count(stated: int, n_rows: int, *, what: str, path: str | Path,
                      line: int | None, column: int | None = None) -> None:
    """Refuse a body whose ``n_rows`` data rows disagree with the ``stated`` frame count."""
    if n_rows != stated:
        raise FileFormatError(f"{what} says {stated} but the file holds {n_rows} data rows "
                              "(truncated file?)", path=path, line=line, column=column)


def scaled_xyz(xyz: np.ndarray, n_markers: int, scale: float) -> np.ndarray:
    """Rows of X/Y/Z cells (T, 3 M) as positions (T, M, 3) [m], scaled in place."""
    pos = xyz.reshape(xyz.shape[0], n_markers, 3)
    pos *= scale
    return pos


def marker_recording(
    path: str | Path,
    fmt: str,
    *,
    positions: np.ndarray,
    names: list[str] | tuple[str, ...],
    rate_hz: float,
    time: np.ndarray | None,
    units_found: str | None,
    units_used: str,
    units_given: str | None,
    units_default_source: str = "file",
    **extra: Any,
) -> MarkerTrajectories:
    """The reader's result: :func:`base_meta` plus the format's ``extra`` keys, validated.

    ``units_source`` is ``"argument"`` when the caller gave ``units_given``, else
    ``units_default_source``.
    """
    source = "argument" if units_given is not None else units_default_source
    meta = base_meta(path, fmt, units_found, units_used, positions.shape[0], source)
    meta.update(extra)
    return make_trajectories(path, positions=positions, names=names, rate_hz=rate_hz,
                             time=time, meta=meta)


def base_meta(path: str | Path, fmt: str, units: str | None, units_used: str,
              n_frames: int, units_source: str) -> dict[str, Any]:
    """The ``meta`` keys every reader sets."""
    return {
        "source": str(path),
        "format": fmt,
        "units": units,
        "units_used": units_used,
        "units_source": units_source,
        "n_frames": int(n_frames),
    }


def format_rows(values: np.ndarray, decimals: int, *, sep: str, missing: str = "") -> list[str]:
    """Format a 2-D float array (T, K) as T text rows (``missing`` for NaN cells)."""
    values = np.asarray(values, dtype=float)
    if values.shape[1] == 0:
        return ["" for _ in range(values.shape[0])]
    fmt = sep.join([f"%.{decimals}f"] * values.shape[1])
    # "%f" renders NaN as "nan", which no number contains; infinities are not data
    values = np.where(np.isfinite(values), values, np.nan)
    return [(fmt % tuple(r)).replace("nan", missing) for r in values.tolist()]


def is_number(s: str) -> bool:
    """``True`` when ``float(s)`` parses (header scanners use it to spot the first data row)."""
    try:
        float(s)
    except ValueError:
        return False
    return True
