"""Streamed reading of the numeric body of delimited marker files.

Not public API.  A reader parses its header line by line from a :class:`TextHead`
and hands the body to :func:`read_body`, which fills preallocated arrays
(:func:`releasable_empty`) block by block: each block of text goes through a
compiled exact parser of plain decimals (:mod:`._numparse`; pandas' C parser where it
declines, and in a process that has not loaded numba: a read-only command such as
``inspect`` pays less for pandas' import than for numba's, a command that runs the IK
has numba loaded already) after a vectorised structure check (:mod:`._blockparse`), and a
block it cannot vouch for is
re-parsed cell by cell by :func:`~mocap2joints.io._common.parse_numeric`, which
gives the values and errors (exact line and column) of reading the whole file line
by line.  Lines are those of ``str.splitlines`` on the decoded text, as when the
whole file was read at once; the encoding (UTF-8, BOM tolerated, else Latin-1) is
decided on the first 64 KiB of the file.
"""

from __future__ import annotations

import mmap
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocap2joints.errors import FileFormatError
from mocap2joints.io._blockparse import fast_block as _fast_block
from mocap2joints.io._blockparse import token_decimals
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


_SAMPLE_BYTES = 1 << 20


def _rows_estimate(path: Path, offset: int) -> int:
    """Lines from ``offset`` on, from the file's size and its first MiB's lines, x 1.25.

    A stated row count above it is not trusted for allocating (a corrupted header could
    ask for terabytes); 0 when the sample holds no line end.
    """
    with _open(path) as fh:
        fh.seek(offset)
        sample = fh.read(_SAMPLE_BYTES)
    n = sample.count(b"\n")
    if not n:
        return 0
    return int(1.25 * (path.stat().st_size - offset) * n / len(sample)) + 64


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


def _precise_block(chunk: bytes, line0: int, *, encoding: str, split, comment: str | None,
                   n_fields: int, path: Path, names, na, required, use: list[int],
                   decimals_col: int | None):
    """Parse one block cell by cell with :func:`parse_numeric` (errors name line, column).

    Same result tuple as :func:`~mocap2joints.io._blockparse.fast_block`.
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
              block_bytes: int = BLOCK_BYTES, rows_stated: int | None = None) -> NumericBody:
    """Parse the numeric rows of a delimited text file into preallocated float64 arrays.

    The file is read from byte ``offset`` on in blocks of about ``block_bytes``, so the
    memory used is the output plus about one block; values and errors (naming line and
    column) are those of reading the whole file line by line (module docstring).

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
    rows_stated : int, optional
        The data rows the file's header says it holds (TRC ``NumFrames``): unless they
        exceed what the file's size plausibly holds (:func:`_rows_estimate`), the output
        is allocated for them instead of after a pass counting the file's lines (a 1 GB
        file: 0.6 s); more rows than stated grow it.

    Returns
    -------
    NumericBody

    Raises
    ------
    FileFormatError
        Naming the file, line and column of the first bad cell or short row.
    """
    path = Path(path)
    use = [c for cols in groups.values() for c in cols] + [c for c in check]
    parse = _Parsers(path=path, sep=sep, n_fields=n_fields, use=use,
                     required_pos=[k for k, c in enumerate(use) if c in required],
                     names=names, na=na, required=required, comment=comment,
                     split=split or (lambda line: line.split(sep)), encoding=encoding,
                     decimals_col=decimals_col)
    stated = None if rows_stated is None else max(0, int(rows_stated))
    if stated is not None and stated <= _rows_estimate(path, offset):
        capacity = stated
    else:  # not stated, or more than the file can plausibly hold: count
        capacity = _count_lines(path, offset)
    out = _Output(groups, capacity)
    tally = _Tally(first_line)
    for chunk, res in parsed(_blocks(path, offset, block_bytes), parse.fast, THREADS.get()):
        if res is None:
            res = parse.precise(chunk, tally.line0)
        out.store(tally.rows, res[3])
        tally.add(res)
    return NumericBody(out.arrays(tally.rows), tally.rows, tally.exponent, tally.decimals,
                       first_line, tally.kept_before())


@dataclass(frozen=True, kw_only=True)
class _Parsers:
    """The two parsers of one block, with :func:`read_body`'s options (see there).

    Keyword-only: twelve options of mixed types, none to be swapped by position.
    """

    path: Path
    sep: str
    n_fields: int
    use: list[int]  # the file columns parsed: the groups' then the checked ones
    required_pos: list[int]  # positions in ``use`` of the required columns
    names: list[str] | None
    na: frozenset[str]
    required: frozenset[int]
    comment: str | None
    split: Callable[[str], list[str]]
    encoding: str
    decimals_col: int | None

    def fast(self, chunk: bytes):
        """:func:`~mocap2joints.io._blockparse.fast_block` (``None``: it declines)."""
        return _fast_block(chunk, sep=self.sep, n_fields=self.n_fields, use=self.use,
                           required_pos=self.required_pos, na=self.na,
                           decimals_col=self.decimals_col)

    def precise(self, chunk: bytes, line0: int):
        """:func:`_precise_block` of a block whose first line is ``line0`` (1-based)."""
        return _precise_block(chunk, line0, encoding=self.encoding, split=self.split,
                              comment=self.comment, n_fields=self.n_fields, path=self.path,
                              names=self.names, na=self.na, required=self.required,
                              use=self.use, decimals_col=self.decimals_col)


class _Tally:
    """Rows, lines, skipped lines and decimals of the blocks :func:`read_body` has parsed."""

    def __init__(self, first_line: int):
        self.rows = 0
        self.line0 = first_line  # 1-based line of the next block's first line
        self.skips: list[np.ndarray] = []
        self.exponent, self.decimals = False, 0

    def add(self, res) -> None:
        """Count one block's result tuple (:func:`~mocap2joints.io._blockparse.fast_block`)."""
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
