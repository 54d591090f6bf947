"""The comment-CSV table shared by the estimation-stage files.

Plain CSV with optional leading ``#`` comment lines; ``# key: value`` comments before
the header are metadata (``# units: deg``).  :mod:`mocap2joints.io.glove` (H, R,
readings) and :mod:`mocap2joints.io.postures` (estimates, postures, ground truth) are
built on it.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocap2joints.errors import DimensionError, FileFormatError, UnitsError
from mocap2joints.io.files import read_bytes

__all__ = ["ANGLE_UNITS", "ID_COLUMNS", "POSTURE_META_COLUMNS", "CommentTable", "angle_unit",
           "check_names", "csv_text", "format_number", "read_comment_table"]

ANGLE_UNITS = {"deg": "deg", "degree": "deg", "degrees": "deg", "rad": "rad",
               "radian": "rad", "radians": "rad"}
ID_COLUMNS = ("id", "trial")
#: non-angle columns of a postures table (the batch runner writes subject, object, n_used)
POSTURE_META_COLUMNS = ("id", "trial", "subject", "object", "role", "n_used")


def angle_unit(unit: str, *, path=None) -> str:
    """Canonical angle unit (``"deg"`` or ``"rad"``); :class:`UnitsError` otherwise."""
    key = str(unit).strip().lower()
    if key not in ANGLE_UNITS:
        raise UnitsError(f"unknown angle unit {unit!r} (valid: deg, rad)", path=path)
    return ANGLE_UNITS[key]


@dataclass
class CommentTable:
    """A parsed comment-CSV: ``# key: value`` metadata, header, rows and their file lines."""

    path: Path
    meta: dict[str, str]
    header: list[str]
    rows: list[list[str]]
    lines: list[int]  # 1-based file line of each row

    def column(self, name: str, *, allow_nan: bool = False) -> np.ndarray:
        """Column ``name`` as floats; a bad cell raises a located :class:`FileFormatError`."""
        j = self.header.index(name)
        out = np.empty(len(self.rows))
        for i, (row, line) in enumerate(zip(self.rows, self.lines, strict=True)):
            cell = row[j].strip()
            try:
                v = float(cell) if cell else float("nan")
            except ValueError:
                raise FileFormatError(f"{cell!r} is not a number", path=self.path, line=line,
                                      column=name) from None
            if np.isnan(v) and not allow_nan:
                raise FileFormatError("empty or NaN value", path=self.path, line=line,
                                      column=name)
            out[i] = v
        return out

    def text_column(self, name: str) -> np.ndarray:
        """Column ``name`` as stripped strings."""
        j = self.header.index(name)
        return np.array([row[j].strip() for row in self.rows], dtype=np.str_)


def read_comment_table(path: str | Path) -> CommentTable:
    """Parse a comment-CSV; empty lines are skipped, ``#`` lines before the header are metadata."""
    path = Path(path)
    raw = read_bytes(path)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise FileFormatError(f"not UTF-8 text (byte 0x{raw[exc.start]:02x}); save the file as "
                              "UTF-8", path=path, line=line) from None
    meta: dict[str, str] = {}
    header: list[str] | None = None
    rows, lines = [], []
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        if row[0].lstrip().startswith("#"):
            key, sep, val = ",".join(row).lstrip()[1:].partition(":")
            if sep and header is None:
                meta[key.strip().lower()] = val.strip()
            continue
        if header is None:
            header = [h.strip() for h in row]
            dup = sorted({h for h in header if header.count(h) > 1})
            if dup:
                raise FileFormatError(f"duplicate columns {', '.join(dup)}", path=path,
                                      line=lineno)
            continue
        if len(row) != len(header):
            raise FileFormatError(f"{len(row)} fields, header has {len(header)}", path=path,
                                  line=lineno)
        rows.append(row)
        lines.append(lineno)
    if header is None:
        raise FileFormatError("no header line", path=path)
    return CommentTable(path, meta, header, rows, lines)


def check_names(found: Sequence[str], expected: Sequence[str], *, what: str, path) -> None:
    """Raise :class:`DimensionError` naming missing and unexpected column names."""
    missing = [n for n in expected if n not in found]
    extra = [n for n in found if n not in expected]
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing)}")
        if extra:
            parts.append(f"unexpected {', '.join(extra)}")
        raise DimensionError(f"{path}: {what} columns do not match ({'; '.join(parts)}; "
                             f"expected {' '.join(expected)})")


def csv_text(header: Sequence[str], rows, comments: Sequence[str] = ()) -> str:
    """CSV text with ``# comment`` lines, a header and rows."""
    buf = io.StringIO()
    for c in comments:
        buf.write(f"# {c}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def format_number(v: float) -> str:
    """Shortest text that reads back as the same float (``repr``)."""
    return repr(float(v))
