"""Streamed reading of the numeric body of delimited marker files.

Not public API.  A reader parses its header line by line from a :class:`TextHead`
and hands the body to :func:`read_body`, which fills preallocated arrays
(:func:`releasable_empty`) block by block: each block of text goes through a
compiled exact parser of plain decimals (:mod:`._numparse`; pandas' C parser where it
declines, and in a process that has not loaded numba: a read-only command such as
``inspect`` pays less for pandas' import than for numba's, a command that runs the IK
has numba loaded already) after a vectorised structure check, and a block it cannot vouch for is
re-parsed cell by cell by :func:`~mocap2joints.io._common.parse_numeric`, which
gives the values and errors (exact line and column) of reading the whole file line
by line.  Lines are those of ``str.splitlines`` on the decoded text, as when the
whole file was read at once; the encoding (UTF-8, BOM tolerated, else Latin-1) is
decided on the first 64 KiB of the file.
"""

from __future__ import annotations

import csv
import io
import mmap
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mocap2joints.errors import FileFormatError
from mocap2joints.io._common import NA_TOKENS, parse_numeric
from mocap2joints.io._parse_threads import THREADS, parse_threads, parsed

__all__ = ["BLOCK_BYTES", "NumericBody", "TextHead", "check_increasing", "parse_threads",
           "read_body", "release_rows", "releasable_empty", "token_decimals"]


# --------------------------------------------------------------------------- big arrays
_MAP_MIN_BYTES = 1 << 24  # smaller arrays are ordinary numpy arrays


def releasable_empty(shape: tuple[int, ...]) -> np.ndarray:
    """An uninitialised float64 array whose leading rows can be returned to the OS.

    Large arrays live in their own private anonymous memory map (POSIX), so
    :func:`release_rows` can give back the memory of rows already consumed, and
    pages never written cost no memory at all; elsewhere, or when small, this is
    :func:`numpy.empty`.
    """
    nbytes = int(np.prod(shape, dtype=np.int64)) * 8
    if nbytes < _MAP_MIN_BYTES or not hasattr(mmap, "MADV_DONTNEED") or os.name != "posix":
        return np.empty(shape)
    mm = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE)
    return np.frombuffer(mm, dtype=np.float64).reshape(shape)


def release_rows(arr: np.ndarray, stop: int) -> bool:
    """Return the memory of rows ``[0, stop)`` of ``arr`` to the OS, if it can be.

    Only for an array (or a view with positive row stride) made by
    :func:`releasable_empty` that nobody will read again below row ``stop``: the
    released rows read as zeros afterwards.  Whole pages only; a no-op (``False``)
    for other arrays.

    Returns
    -------
    bool
        Whether memory was released.
    """
    base: object = arr
    while isinstance(base, np.ndarray):
        base = base.base
    if isinstance(base, memoryview):
        base = base.obj
    if not isinstance(base, mmap.mmap) or stop <= 0 or arr.ndim == 0 or arr.strides[0] <= 0:
        return False
    start = arr.__array_interface__["data"][0] - np.frombuffer(base, np.uint8).ctypes.data
    end = start + min(int(stop), arr.shape[0]) * arr.strides[0]
    page = mmap.PAGESIZE
    lo = -(-start // page) * page
    hi = min(end, len(base)) // page * page
    if hi <= lo:
        return False
    base.madvise(mmap.MADV_DONTNEED, lo, hi - lo)
    return True


# --------------------------------------------------------------------------- streamed text
#: Text bytes parsed per block by :func:`read_body` (its working memory is a few times this).
BLOCK_BYTES = 1 << 22

_BOM = b"\xef\xbb\xbf"


def _open(path: Path):
    try:
        return path.open("rb")
    except OSError as exc:
        raise FileFormatError(f"cannot read file: {exc.strerror}", path=path) from None


class TextHead:
    """The first lines of a text file, read and decoded block by block on demand.

    Lines are those :func:`~mocap2joints.io._common.read_lines` gives (``str.splitlines`` of the decoded text)
    but only as many blocks are read as the lines asked for need, so a reader can
    parse its header and hand the (large) numeric body to :func:`read_body` by byte
    offset.  The encoding (UTF-8, BOM tolerated, else Latin-1) is decided on the
    first block.

    Parameters
    ----------
    path : Path
        The file.
    block : int
        Bytes read at a time [bytes].
    """

    def __init__(self, path: str | Path, *, block: int = 1 << 16):
        self.path = Path(path)
        self._block = int(block)
        self._lines: list[str] = []
        self._offsets: list[int] = [0]  # byte offset of the start of each line (+ end)
        self._next = 0  # file offset of the first byte not decoded yet
        self._eof = False
        self._encoding: str | None = None  # decided on the first block
        with _open(self.path):
            pass

    @property
    def encoding(self) -> str:
        """Text encoding of the file (``"utf-8"`` or ``"latin-1"``), from its first block."""
        if self._encoding is None:
            self._more()  # the first block decides it (an empty file: UTF-8)
        return self._encoding if self._encoding is not None else "utf-8"

    def _more(self) -> bool:
        if self._eof:
            return False
        size = self._block
        with _open(self.path) as fh:
            while True:
                fh.seek(self._next)
                data = fh.read(size)
                at_eof = len(data) < size
                cut = len(data) if at_eof else data.rfind(b"\n") + 1
                if cut > 0 or at_eof:
                    break
                size *= 2  # no line end in the block: read a longer one
        data = data[:cut]
        self._eof = at_eof
        start = self._next
        if self._encoding is None:
            if data.startswith(_BOM):
                data = data[len(_BOM):]
                start += len(_BOM)
                self._offsets[0] = start
            try:
                data.decode("utf-8")
                self._encoding = "utf-8"
            except UnicodeDecodeError:
                self._encoding = "latin-1"
        self._next = start + len(data)
        try:
            enc = self._encoding
            text = data.decode(enc)
        except UnicodeDecodeError:
            enc = "latin-1"
            text = data.decode(enc)
        off = self._offsets[-1]
        for line, whole in zip(text.splitlines(), text.splitlines(keepends=True), strict=True):
            off += len(whole) if whole.isascii() else len(whole.encode(enc))
            self._lines.append(line)
            self._offsets.append(off)
        return True

    def line(self, i: int) -> str | None:
        """Line ``i`` (0-based) without its terminator; ``None`` past the end of the file."""
        while i >= len(self._lines) and self._more():
            pass
        return self._lines[i] if i < len(self._lines) else None

    def offset(self, i: int) -> int:
        """Byte offset of the start of line ``i`` (the file size past the last line)."""
        while i >= len(self._lines) and self._more():
            pass
        return self._offsets[min(i, len(self._lines))]


def token_decimals(tokens) -> tuple[bool, int]:
    """Whether some token has an exponent, and the most decimals of the others.

    Tokens are stripped first; scanning stops at the first token with an ``e``.
    """
    d = 0
    for tok in tokens:
        tok = tok.strip()
        if "e" in tok.lower():
            return True, d
        if "." in tok:
            d = max(d, len(tok) - tok.index(".") - 1)
    return False, d


@dataclass(frozen=True, eq=False)
class NumericBody:
    """Numeric data rows parsed by :func:`read_body`.

    Attributes
    ----------
    arrays : dict of str -> ndarray (n_rows, k)
        One float64 array per requested column group, columns in the requested order.
    n_rows : int
        Data rows (blank and comment lines are not rows).
    exponent : bool
        Some token of ``decimals_col`` has an exponent (``e``).
    decimals : int
        Most digits after the decimal point among the ``decimals_col`` tokens.
    first_line : int
        1-based line number of the first line of the body.
    """

    arrays: dict[str, np.ndarray]
    n_rows: int
    exponent: bool
    decimals: int
    first_line: int
    _kept_before_skip: np.ndarray  # per skipped line: data rows before it

    def first_int(self, group: str) -> int | None:
        """The first row's value of ``group`` as an integer (``None`` without rows)."""
        return int(self.arrays[group][0, 0]) if self.n_rows else None

    def line_of(self, row: int) -> int:
        """1-based line number of data row ``row`` (0-based)."""
        k = int(np.searchsorted(self._kept_before_skip, row, side="right"))
        return self.first_line + int(row) + k


def _count_lines(path: Path, offset: int) -> int:
    """Upper bound of the number of lines from ``offset`` on (universal line ends)."""
    n = 0
    prev_cr = False
    with _open(path) as fh:
        fh.seek(offset)
        while block := fh.read(BLOCK_BYTES):
            n += block.count(b"\n")
            if b"\r" in block:
                n += block.count(b"\r") - block.count(b"\r\n")
            if prev_cr and block[0] == 10:
                n -= 1
            prev_cr = block[-1] == 13
    return n + 1


def _blocks(path: Path, offset: int, size: int):
    """Successive pieces of the file from ``offset``, each ending after a line feed."""
    with _open(path) as fh:
        fh.seek(offset)
        rest = b""
        while True:
            data = fh.read(size)
            if not data:
                if rest:
                    yield rest
                return
            if rest:
                data = rest + data
            cut = data.rfind(b"\n") + 1
            if cut == 0:
                rest = data
                continue
            yield data[:cut]
            rest = data[cut:]


_NUMERIC_BYTES = b"0123456789+-.eE naNAulULifItyFTY\n"
_TABLES: dict[str, tuple[bytes, np.ndarray]] = {}


def _byte_classes(sep: str) -> tuple[bytes, np.ndarray]:
    """The plain bytes and the class of every byte value for the fast parser.

    0 = plain (digits, signs, point, exponent, NA/inf letters, space, separator,
    line feed); 1 = other printable (fine outside the parsed columns); 2 = needs the
    precise parser (quotes, comments, control characters, non-ASCII).
    """
    if sep not in _TABLES:
        plain = _NUMERIC_BYTES + sep.encode("ascii")
        cls = np.full(256, 2, np.uint8)
        cls[0x20:0x7F] = 1
        cls[np.frombuffer(plain, np.uint8)] = 0
        cls[[ord('"'), ord("#")]] = 2
        _TABLES[sep] = (plain, cls)
    return _TABLES[sep]


class _Lines(NamedTuple):
    """Byte positions in a block: line feeds, line starts, separators, spaces.

    ``s0[i]`` / ``s1[i]``: index in ``seps`` of the first separator at or after the
    start / the end of line ``i``.
    """

    nl: np.ndarray
    starts: np.ndarray
    seps: np.ndarray
    s0: np.ndarray
    s1: np.ndarray
    spaces: np.ndarray

    @classmethod
    def of(cls, buf: np.ndarray, sep: str) -> _Lines:
        """Positions in ``buf`` (bytes ending with a line feed)."""
        nl = np.flatnonzero(buf == 10)
        starts = np.empty_like(nl)
        starts[0] = 0
        starts[1:] = nl[:-1] + 1
        seps = np.flatnonzero(buf == ord(sep))
        return cls(nl, starts, seps, np.searchsorted(seps, starts), np.searchsorted(seps, nl),
                   np.flatnonzero(buf == 32))


def _cells_fit(lines: _Lines, kept: np.ndarray, n_cells: np.ndarray, n_fields: int) -> bool:
    """Whether every kept line has ``n_fields`` cells, extra trailing ones blank."""
    if (n_cells < n_fields).any():
        return False
    long = n_cells > n_fields
    if long.any():  # extra trailing cells must be blank
        nl, seps, s0, s1, spaces = lines.nl, lines.seps, lines.s0, lines.s1, lines.spaces
        li = kept[long]
        p = seps[s0[li] + n_fields - 1]
        tail_sep = s1[li] - (s0[li] + n_fields)
        tail_space = np.searchsorted(spaces, nl[li]) - np.searchsorted(spaces, p)
        if (nl[li] - p - 1 - tail_sep - tail_space > 0).any():
            return False
    return True


def _fast_block(chunk: bytes, *, sep: str, n_fields: int, use: list[int], required_pos,
                na: frozenset[str], decimals_col: int | None):
    """Parse one block without Python objects per cell (``None``: use the precise parser).

    ``None`` for any malformed, short or quoted row, odd characters, ...

    Returns ``(n_lines, n_rows, skipped line indices, values (n_rows, len(use)),
    (exponent, decimals))``.
    """
    if b"\r" in chunk:
        if chunk.count(b"\r") != chunk.count(b"\r\n"):
            return None  # lone carriage returns: line ends the precise parser handles
        chunk = chunk.replace(b"\r\n", b"\n")
    if not chunk.endswith(b"\n"):
        chunk += b"\n"
    buf = np.frombuffer(chunk, np.uint8)
    plain, table = _byte_classes(sep)
    cls = table[buf] if chunk.translate(None, plain) else None  # (usually all plain)
    if cls is not None and (cls == 2).any():
        return None
    lines = _Lines.of(buf, sep)
    nl, starts, seps, s0, s1, spaces = (lines.nl, lines.starts, lines.seps, lines.s0,
                                        lines.s1, lines.spaces)
    n_space = np.searchsorted(spaces, nl) - np.searchsorted(spaces, starts)
    n_ws = n_space + (s1 - s0 if sep == "\t" else 0)
    keep = nl - starts > n_ws  # not a blank line
    kept = np.flatnonzero(keep)
    n_cells = s1[kept] - s0[kept] + 1
    if not _cells_fit(lines, kept, n_cells, n_fields):
        return None
    other = np.flatnonzero(cls == 1) if cls is not None else ()
    if len(other):  # letters etc. are fine only in columns that are not parsed
        line = np.searchsorted(nl, other)
        cell = np.searchsorted(seps, other) - s0[line]
        if np.isin(cell, use).any():
            return None
    skipped = np.flatnonzero(~keep)
    if not kept.size:
        return nl.size, 0, skipped, np.empty((0, len(use))), (False, 0)
    ucols = sorted(set(use))
    vals = None
    if "numba" in sys.modules:  # a process that runs the IK: no pandas import (see above)
        from mocap2joints.io._numparse import parse_block

        vals = parse_block(buf, starts[kept], nl[kept], sep, ucols, na)  # exact cells
    if vals is None:  # a cell off the exact path, or no numba loaded: pandas' C parser
        import pandas as pd

        data = chunk if skipped.size == 0 else buf[np.repeat(keep, nl - starts + 1)].tobytes()
        try:
            df = pd.read_csv(io.BytesIO(data), sep=sep, header=None,
                             names=list(range(int(n_cells.max()))), usecols=ucols,
                             dtype=np.float64, na_values=sorted(na), keep_default_na=False,
                             quoting=csv.QUOTE_NONE, engine="c", skip_blank_lines=False)
        except (ValueError, TypeError, OverflowError):
            return None
        if len(df) != kept.size:
            return None
        vals = df.to_numpy(dtype=np.float64)
    if ucols != use:
        vals = vals[:, [ucols.index(c) for c in use]]
    if required_pos and np.isnan(vals[:, required_pos]).any():
        return None
    dec = (False, 0)
    if decimals_col is not None:
        dec = _column_decimals(chunk, buf, decimals_col, lines=lines, kept=kept,
                               n_cells=n_cells)
    return nl.size, int(kept.size), skipped, vals, dec


def _column_decimals(chunk: bytes, buf: np.ndarray, c: int, *, lines: _Lines, kept: np.ndarray,
                     n_cells: np.ndarray) -> tuple[bool, int]:
    """:func:`token_decimals` of column ``c`` of the ``kept`` lines, from byte positions."""
    starts, nl, seps, s0, spaces = lines.starts, lines.nl, lines.seps, lines.s0, lines.spaces
    base = s0[kept]
    cs = starts[kept] if c == 0 else seps[base + c - 1] + 1
    last = n_cells - 1 == c
    ce = nl[kept].copy()
    if (~last).any():
        ce[~last] = seps[base[~last] + c]
    if spaces.size:
        return token_decimals(chunk[a:b].decode("ascii") for a, b in zip(cs, ce, strict=True))
    ex = np.flatnonzero((buf == ord("e")) | (buf == ord("E")))
    if (np.searchsorted(ex, ce) > np.searchsorted(ex, cs)).any():
        return True, 0
    dots = np.flatnonzero(buf == ord("."))
    i = np.searchsorted(dots, cs)
    has = i < dots.size
    dot = dots[np.minimum(i, max(dots.size - 1, 0))] if dots.size else cs
    has &= dot < ce
    return False, int((ce - dot - 1)[has].max(initial=0))


def _precise_block(chunk: bytes, line0: int, *, encoding: str, split, comment: str | None,
                   n_fields: int, path: Path, names, na, required, use: list[int],
                   decimals_col: int | None):
    """Parse one block cell by cell with :func:`parse_numeric` (errors name line, column).

    Same result tuple as :func:`_fast_block`.
    """
    try:
        text = chunk.decode(encoding)
    except UnicodeDecodeError:
        text = chunk.decode("latin-1")
    lines = text.splitlines()
    rows, skipped = [], []
    for j, ln in enumerate(lines):
        if not ln.strip() or (comment is not None and ln.lstrip().startswith(comment)):
            skipped.append(j)
            continue
        rows.append((line0 + j, split(ln)))
    if rows:
        vals = parse_numeric(rows, n_fields=n_fields, path=path, names=names, na=na,
                             required=required, usecols=use)
    else:
        vals = np.empty((0, len(use)))
    dec = (token_decimals(r[1][decimals_col] for r in rows) if decimals_col is not None
           else (False, 0))
    return len(lines), len(rows), np.asarray(skipped, dtype=np.int64), vals, dec


def read_body(path: str | Path, *, offset: int, first_line: int, sep: str, n_fields: int,
              groups: dict[str, list[int]], names: list[str] | None = None,
              na: frozenset[str] = NA_TOKENS, required: frozenset[int] = frozenset(),
              check: tuple[int, ...] = (), comment: str | None = None, split=None,
              encoding: str = "utf-8", decimals_col: int | None = None,
              block_bytes: int = BLOCK_BYTES) -> NumericBody:
    """Parse the numeric rows of a delimited text file into preallocated float64 arrays.

    The file is read from byte ``offset`` on in blocks of about ``block_bytes``, each
    parsed without a Python object per cell after a vectorised check of its structure
    (see the module docstring), so the memory used is the output plus about one block.
    A block the check or the parsers decline -- or whose values could differ from
    Python's ``float`` of the stripped cell -- is parsed again cell by cell with
    :func:`parse_numeric`, which gives the values and the errors (naming line and
    column) of reading the whole file line by line.

    Parameters
    ----------
    path : str or Path
        The file.
    offset, first_line : int
        Byte offset and 1-based line number of the first body line.
    sep : str
        One-character cell separator (not a space).
    n_fields : int
        Expected cells per row (fewer is an error; more must be blank).
    groups : dict of str -> list of int
        Output arrays: name -> 0-based file columns, in output order.
    names : list of str, optional
        Column names for messages.
    na : frozenset of str
        Cells read as NaN (after ``strip()``).
    required : frozenset of int
        Columns (among ``groups`` and ``check``) that must not be missing.
    check : tuple of int
        Further columns that must hold numbers but are not kept.
    comment : str, optional
        Lines whose first non-blank character is this are skipped, like blank lines.
    split : callable, optional
        ``line -> cells`` for the cell-by-cell parser (default ``line.split(sep)``).
    encoding : str
        Text encoding (Latin-1 is used for a block that does not decode).
    decimals_col : int, optional
        Column whose tokens' decimals are reported (:class:`NumericBody`).
    block_bytes : int
        Block size [bytes].

    Returns
    -------
    NumericBody

    Raises
    ------
    FileFormatError
        Naming the file, line and column of the first bad cell or short row.
    """
    path = Path(path)
    split = split or (lambda line: line.split(sep))
    use = [c for cols in groups.values() for c in cols] + [c for c in check]
    required_pos = [k for k, c in enumerate(use) if c in required]

    def fast(chunk: bytes):
        return _fast_block(chunk, sep=sep, n_fields=n_fields, use=use, required_pos=required_pos,
                           na=na, decimals_col=decimals_col)

    out = _Output(groups, _count_lines(path, offset))
    tally = _Tally(first_line)
    for chunk, res in parsed(_blocks(path, offset, block_bytes), fast, THREADS.get()):
        if res is None:
            res = _precise_block(chunk, tally.line0, encoding=encoding, split=split,
                                 comment=comment, n_fields=n_fields, path=path, names=names,
                                 na=na, required=required, use=use, decimals_col=decimals_col)
        out.store(tally.rows, res[3])
        tally.add(res)
    return NumericBody(out.arrays(tally.rows), tally.rows, tally.exponent, tally.decimals,
                       first_line, tally.kept_before())


class _Tally:
    """Rows, lines, skipped lines and decimals of the blocks :func:`read_body` has parsed."""

    def __init__(self, first_line: int):
        self.rows = 0
        self.line0 = first_line  # 1-based line of the next block's first line
        self.skips: list[np.ndarray] = []
        self.exponent, self.decimals = False, 0

    def add(self, res) -> None:
        """Count one block's result tuple (:func:`_fast_block`)."""
        n_lines, n, skipped, _vals, (ex, d) = res
        if skipped.size:
            self.skips.append(self.rows + skipped - np.arange(skipped.size))
        self.exponent = self.exponent or ex
        self.decimals = max(self.decimals, d)
        self.rows += n
        self.line0 += n_lines

    def kept_before(self) -> np.ndarray:
        """Per skipped line: the data rows before it (:class:`NumericBody`)."""
        return np.concatenate(self.skips) if self.skips else np.zeros(0, np.int64)


class _Output:
    """The preallocated arrays of :func:`read_body`, one per column group."""

    def __init__(self, groups: dict[str, list[int]], capacity: int):
        self._out = {g: releasable_empty((capacity, len(cols))) for g, cols in groups.items()}
        self._where = {}
        k = 0
        for g, cols in groups.items():
            self._where[g] = slice(k, k + len(cols))
            k += len(cols)

    def store(self, rows: int, vals: np.ndarray) -> None:
        """Write the values (n, all groups' columns) of a block from row ``rows`` on."""
        n = vals.shape[0]
        for g, arr in self._out.items():
            if rows + n > arr.shape[0]:  # more lines than counted (exotic line ends)
                grown = releasable_empty((max(rows + n, 2 * arr.shape[0]), arr.shape[1]))
                grown[:rows] = arr[:rows]
                self._out[g] = arr = grown
            arr[rows:rows + n] = vals[:, self._where[g]]

    def arrays(self, rows: int) -> dict[str, np.ndarray]:
        """The first ``rows`` rows of each group (rows never written cost no memory)."""
        return {g: arr[:rows] for g, arr in self._out.items()}


def check_increasing(path: str | Path, t: np.ndarray, body: NumericBody, *, column: int,
                     what: str) -> None:
    """Raise naming the line where the times ``t`` of ``body``'s rows stop increasing."""
    if len(t) > 1:
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise FileFormatError(f"{what} does not increase ({t[i - 1]} then {t[i]})",
                                  path=path, line=body.line_of(i), column=column)
