"""One block of a delimited body parsed without a Python object per cell (not public API).

:func:`fast_block` checks a block's structure with vectorised byte searches (cells
per line, blank trailing cells, characters outside the parsed columns) and parses
its numeric cells with the compiled exact parser (:func:`mocap2joints.io._numparse.parse_block`)
or, where that declines or numba is not loaded, pandas' C parser; it returns
``None`` for anything it cannot vouch for, and the caller
(:func:`mocap2joints.io.stream.read_body`) parses that block cell by cell.
"""

from __future__ import annotations

import csv
import io
import sys
from typing import NamedTuple

import numpy as np

__all__ = ["fast_block", "token_decimals"]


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


def fast_block(chunk: bytes, *, sep: str, n_fields: int, use: list[int], required_pos,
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
    vals = _values(chunk, buf, lines, keep, n_cells, sep=sep, ucols=ucols, na=na)
    if vals is None:
        return None
    if ucols != use:
        vals = vals[:, [ucols.index(c) for c in use]]
    if required_pos and np.isnan(vals[:, required_pos]).any():
        return None
    dec = (False, 0)
    if decimals_col is not None:
        dec = _column_decimals(chunk, buf, decimals_col, lines=lines, kept=kept,
                               n_cells=n_cells)
    return nl.size, int(kept.size), skipped, vals, dec


def _values(chunk: bytes, buf: np.ndarray, lines: _Lines, keep: np.ndarray,
            n_cells: np.ndarray, *, sep: str, ucols: list[int],
            na: frozenset[str]) -> np.ndarray | None:
    """Columns ``ucols`` of the lines ``keep`` (not blank), (n_rows, len(ucols)) floats.

    The compiled exact parser in a process that has loaded numba, else (or where it
    declines) pandas' C parser; ``None`` where pandas fails or miscounts the rows.
    """
    nl, starts = lines.nl, lines.starts
    kept = np.flatnonzero(keep)
    if "numba" in sys.modules:  # a process that runs the IK: no pandas import (see above)
        from mocap2joints.io._numparse import parse_block

        vals = parse_block(buf, starts[kept], nl[kept], sep, ucols, na)  # exact cells
        if vals is not None:
            return vals
    import pandas as pd  # a cell off the exact path, or no numba loaded: pandas' C parser

    data = chunk if keep.all() else buf[np.repeat(keep, nl - starts + 1)].tobytes()
    try:
        df = pd.read_csv(io.BytesIO(data), sep=sep, header=None,
                         names=list(range(int(n_cells.max()))), usecols=ucols,
                         dtype=np.float64, na_values=sorted(na), keep_default_na=False,
                         quoting=csv.QUOTE_NONE, engine="c", skip_blank_lines=False)
    except (ValueError, TypeError, OverflowError):
        return None
    if len(df) != kept.size:
        return None
    return df.to_numpy(dtype=np.float64)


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
