"""Compiled parsing of plain decimal cells, exact where it answers (not public API).

:func:`parse_block` reads the numeric cells of a block of delimited lines in one
compiled pass (numba, cached on disk) with the value Python's ``float`` gives the
stripped cell, or declines the whole block (``None``) so the caller uses its slower
parsers.  It answers only where the answer is exact by construction (Clinger's fast
path): a cell ``[+-]digits[.digits][(e|E)[+-]digits]`` whose digits, read as an
integer ``m``, satisfy ``m <= 2**53`` and whose decimal exponent ``k`` satisfies
``|k| <= 22``.  Then ``m`` and ``10**|k|`` are both exact doubles and ``m * 10**k``
(``m / 10**-k``) is one correctly rounded IEEE operation: the nearest double to the
decimal, which is what ``float`` returns.  Anything else (more digits, larger
exponents, ``inf``, characters that are not a number or a missing-value token)
declines.  Missing-value tokens (``na``) become NaN.

Why: the marker readers' bodies are tens of MB of such cells; pandas' C parser read
them at about the same speed but costs ~0.3 s of import and ~80 MB of memory per
process.  It stays the fallback for blocks declined here.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["parse_block"]

_POW10 = np.array([10.0 ** k for k in range(23)])  # exact doubles: 10**22 < 2**53 * 2**22
_MAX_EXACT = 9007199254740992  # 2**53: every integer up to it is an exact double


@njit(cache=True, nogil=True, inline="always")
def _is_token(buf, a, b, tokens, offsets):  # pragma: no cover - compiled
    """Whether ``buf[a:b]`` equals one of the tokens (concatenated, with offsets)."""
    for t in range(offsets.size - 1):
        t0, t1 = offsets[t], offsets[t + 1]
        if t1 - t0 != b - a:
            continue
        same = True
        for i in range(b - a):
            if buf[a + i] != tokens[t0 + i]:
                same = False
                break
        if same:
            return True
    return False


@njit(cache=True, nogil=True, inline="always")
def _exponent(buf, i, e, sep):  # pragma: no cover - compiled
    """The signed exponent from ``i`` (after the ``e``): (exponent, digits, next index, byte).

    Reading stops once the exponent exceeds 100000 (far beyond the exact path).
    """
    c = buf[i] if i < e else sep
    neg = False
    if c == 43 or c == 45:
        neg = c == 45
        i += 1
        c = buf[i] if i < e else sep
    ex = 0
    n = 0
    while 48 <= c <= 57 and ex < 100000:
        ex = ex * 10 + (c - 48)
        n += 1
        i += 1
        c = buf[i] if i < e else sep
    return (-ex if neg else ex), n, i, c


@njit(cache=True, nogil=True, inline="always")
def _not_plain(buf, a, i, e, sep, maybe_token, tokens, offsets):  # pragma: no cover
    """(value, end, ok) of a cell that is not a plain number: NaN for a token, else decline.

    ``maybe_token``: no digit was read, so the stripped cell may be a missing-value token.
    """
    j = i
    while j < e and buf[j] != sep:
        j += 1
    lo, hi = a, j
    while lo < hi and buf[lo] == 32:
        lo += 1
    while hi > lo and buf[hi - 1] == 32:
        hi -= 1
    if maybe_token and _is_token(buf, lo, hi, tokens, offsets):
        return np.nan, j, True
    return 0.0, j, False


@njit(cache=True, nogil=True, inline="always")
def _cell(buf, a, e, sep, tokens, offsets, pow10):  # pragma: no cover - compiled
    """(value, end, ok) of the cell starting at ``a`` (line ends at ``e``), one pass.

    ``end``: index of the separator (or line feed) that ends the cell; ``ok`` False:
    not a number on the exact path nor a missing-value token.
    """
    i = a
    while i < e and buf[i] == 32:
        i += 1
    neg = False
    if i < e and (buf[i] == 43 or buf[i] == 45):  # + -
        neg = buf[i] == 45
        i += 1
    m = 0
    digits = 0
    frac = 0
    c = buf[i] if i < e else sep
    while 48 <= c <= 57:
        m = m * 10 + (c - 48)
        digits += 1
        i += 1
        c = buf[i] if i < e else sep
    if c == 46:  # .
        i += 1
        c = buf[i] if i < e else sep
        while 48 <= c <= 57:
            m = m * 10 + (c - 48)
            digits += 1
            frac += 1
            i += 1
            c = buf[i] if i < e else sep
    ex = 0
    if digits > 0 and (c == 101 or c == 69):  # e E
        ex, n_ex, i, c = _exponent(buf, i + 1, e, sep)
        if n_ex == 0:
            digits = -1  # "1e": not a number
    while i < e and buf[i] == 32:
        i += 1
    if i < e and buf[i] != sep or digits <= 0:  # not a plain number: a token, or decline
        return _not_plain(buf, a, i, e, sep, digits == 0, tokens, offsets)
    if digits > 18 or m > _MAX_EXACT:  # (19 digits may have wrapped around int64)
        return 0.0, i, False
    k = ex - frac
    if m == 0:
        v = 0.0
    elif 0 <= k <= 22:
        v = m * pow10[k]
    elif -22 <= k < 0:
        v = m / pow10[-k]
    else:
        return 0.0, i, False
    return (-v if neg else v), i, True


@njit(cache=True, nogil=True)
def _cell_call(buf, a, e, sep, tokens, offsets, pow10):  # pragma: no cover - compiled
    """:func:`_cell`, compiled apart: the hot loop of :func:`_parse` calls it rarely."""
    return _cell(buf, a, e, sep, tokens, offsets, pow10)


@njit(cache=True, nogil=True)
def _parse(buf, starts, ends, sep, col_of, out, tokens, offsets, pow10):  # pragma: no cover
    """Fill ``out[r, col_of[cell]]``; -1 when every cell was exact, else the row declined.

    The common cell, ``[-]digits[.digits]`` up to the separator or the line end, is read
    here; any other (spaces, ``+``, an exponent, a token, too many digits) by
    :func:`_cell`, which gives the same value for the common one.
    """
    n_need = col_of.size
    for r in range(starts.size):
        i = starts[r]
        e = ends[r]
        cell = 0
        while True:
            if cell < n_need and col_of[cell] >= 0:
                a = i
                c = buf[i]
                neg = c == 45
                if neg:
                    i += 1
                    c = buf[i]
                m = 0
                i0 = i
                while 48 <= c <= 57:
                    m = m * 10 + (c - 48)
                    i += 1
                    c = buf[i]
                frac = 0
                if c == 46:
                    i += 1
                    c = buf[i]
                    f0 = i
                    while 48 <= c <= 57:
                        m = m * 10 + (c - 48)
                        i += 1
                        c = buf[i]
                    frac = i - f0
                    nd = i - i0 - 1
                else:
                    nd = i - i0
                if (c == sep or i == e) and 0 < nd <= 18 and m <= _MAX_EXACT:
                    v = m / pow10[frac]  # (frac <= nd <= 18: an exact power of ten)
                    j = i
                else:
                    v, j, ok = _cell_call(buf, a, e, sep, tokens, offsets, pow10)
                    if not ok:
                        return r
                    neg = False  # (the sign is in v)
                out[r, col_of[cell]] = -v if neg else v
            else:
                j = i
                while j < e and buf[j] != sep:
                    j += 1
            cell += 1
            if j >= e:
                break
            i = j + 1
        if cell < n_need:
            return r
    return -1


_TOKEN_CACHE: dict[frozenset[str], tuple[np.ndarray, np.ndarray]] = {}


def _tokens(na: frozenset[str]) -> tuple[np.ndarray, np.ndarray]:
    if na not in _TOKEN_CACHE:
        enc = [t.encode("ascii") for t in sorted(na) if t.isascii() and t.strip() == t]
        offsets = np.cumsum([0] + [len(t) for t in enc]).astype(np.int64)
        _TOKEN_CACHE[na] = (np.frombuffer(b"".join(enc) or b"\0", np.uint8).copy(), offsets)
    return _TOKEN_CACHE[na]


def _digit_tokens(na: frozenset[str]) -> bool:
    return any(ch.isdigit() for t in na for ch in t)


def parse_block(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, sep: str,
                ucols: list[int], na: frozenset[str]) -> np.ndarray | None:
    """Values of the cells ``ucols`` of each line, or ``None`` if one is not exact.

    Parameters
    ----------
    buf : ndarray of uint8
        The text block (ASCII; carriage returns already removed).
    starts, ends : ndarray of int64 (n,)
        Byte index of the first character and of the line feed of each line.
    sep : str
        One-character cell separator.
    ucols : list of int
        0-based cell indices to read, increasing; the output's columns.
    na : frozenset of str
        Cells (stripped) read as NaN.

    Returns
    -------
    ndarray (n, len(ucols)) or None
        ``float(cell.strip())`` of every cell (NaN for ``na`` tokens); ``None`` when a
        cell is not a plain decimal on the exact path (see the module docstring) or a
        line has fewer cells than asked for.
    """
    if _digit_tokens(na):  # a token that reads as a number: not this parser's rule
        return None
    col_of = np.full(max(ucols) + 1 if ucols else 0, -1, np.int64)
    col_of[np.asarray(ucols, dtype=np.int64)] = np.arange(len(ucols))
    out = np.empty((starts.size, len(ucols)))
    tokens, offsets = _tokens(na)
    bad = _parse(buf, starts.astype(np.int64), ends.astype(np.int64), np.uint8(ord(sep)),
                 col_of, out, tokens, offsets, _POW10)
    return out if bad < 0 else None
