"""Compiled, exact ``%.9f`` / ``%.10g`` formatting of table rows (not public API).

:func:`format_rows` writes the text of a block of rows in one compiled pass (numba,
cached on disk): each cell is what Python's ``%`` gives the cell's value, byte for
byte, or the whole block is declined (``None``) and the caller formats it in Python.

Exactness.  Python's (and glibc's) ``%.9f`` and ``%.10g`` round the exact binary
value of a double to the nearest decimal, ties to even.  A double is ``m * 2**e``
with integers ``m < 2**53`` and ``e``, read off its bits; every decision here is made
in integer arithmetic on ``m`` and ``e``, never with a floating-point product (``x *
1e9`` is itself rounded and can cross a half-way point):

* ``%.9f``: the integer part of ``|x|`` is ``m >> -e``, the fraction ``f * 2**e`` with
  ``f = m mod 2**-e``.  When ``-e <= 64`` the fraction is ``F / 2**64`` with the 64-bit
  integer ``F = f * 2**(64 + e)``; ``F * 10**9`` is formed exactly in two 64-bit limbs:
  the high limb is the floor of ``fraction * 10**9``, the low limb the rest in units
  of ``2**-64``, compared exactly with one half (``2**63``; at a tie the floor's parity
  decides).  Smaller ``|x|`` (``-e > 64``: below ``2**-12``): ``f * 5**9 * 2**(e + 9)``,
  the product ``f * 5**9 < 2**74`` in two limbs shifted right by ``-(e + 9)``, the bit
  below the floor and the bits under it deciding the same way.  A fraction that
  rounds to ``10**9`` carries into the integer part.
* ``%.10g``: the ten significant digits are ``n = round(|x| * 10**(9 - X))`` with
  ``X = floor(log10 |x|)``.  For ``9 - X >= 0`` that is ``m * 5**(9 - X) * 2**(e + 9 -
  X)``, as above (``5**k`` for ``k <= 27`` is a 64-bit integer); for ``9 - X < 0`` it is
  ``m * 2**e / 10**(X - 9)``, an integer division with its remainder compared to half
  the divisor.  ``X`` is first taken from the binary exponent (the true one or one
  more) and lowered until the floor has ten digits; ``n = 10**10`` after rounding
  means ``X + 1`` (``9999999999.5`` prints ``1e+10``).  Then Python's layout: exponent
  form when ``X < -4`` or ``X >= 10`` (``e-05``: two exponent digits at least),
  trailing zeros and a trailing dot removed.

Infinities print ``inf`` / ``-inf``, the sign of zero is kept (``-0.000000000``,
``-0``), NaN prints the caller's token (empty in CSV, ``nan`` in ``.mot``).  Declined
(the block goes back to Python): ``|x| >= 2**63`` (either format) and, for ``%.10g``,
``0 < |x| < 1e-18`` (``5**(9 - X)`` would need more than 64 bits; subnormals).

Why: writing a 96k-frame table (26 columns) to CSV took ~0.45 s CPU, most of it one
Python ``%`` format per row; with this formatter ~0.08 s.  Loaded from numba's cache
it adds ~7 ms to a process's first table (import ~2 ms, cache load ~5 ms).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["FIXED9", "SIG10", "INT", "BOOL", "format_rows"]

#: Column codes: ``%.9f``, ``%.10g`` (float64 columns), ``%d`` (int64), ``True``/``False``.
FIXED9, SIG10, INT, BOOL = 0, 1, 2, 3
#: The most bytes a cell of each code takes: ``-`` + 19 digits + ``.`` + 9 digits;
#: ``-1.234567891e-05``; ``-9223372036854775808``; ``False``.
_WIDTH = (30, 16, 20, 5)

_POW5 = np.array([5 ** k for k in range(28)], dtype=np.uint64)  # 5**27 < 2**63
_POW10 = np.array([10 ** k for k in range(19)], dtype=np.int64)
_M32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_ONE = np.uint64(1)
_TEN = np.uint64(10)
_U_E9 = np.uint64(10 ** 9)
_HALF = np.uint64(1 << 63)
_ZERO = np.uint64(0)
_LOW63 = np.uint64(0x7FFFFFFFFFFFFFFF)
_INF_BITS = np.uint64(0x7FF0000000000000)
_E9 = 1_000_000_000
_E10 = 10_000_000_000


@njit(cache=True, nogil=True, inline="always")
def _mul(a, b):  # pragma: no cover - compiled
    """``a * b`` exactly, as (high, low) 64-bit limbs of uint64 ``a`` and ``b``."""
    a0, a1 = a & _M32, a >> _S32
    b0, b1 = b & _M32, b >> _S32
    p00, p01, p10 = a0 * b0, a0 * b1, a1 * b0
    mid = (p00 >> _S32) + (p01 & _M32) + (p10 & _M32)
    lo = (p00 & _M32) | (mid << _S32)
    hi = a1 * b1 + (p01 >> _S32) + (p10 >> _S32) + (mid >> _S32)
    return hi, lo


@njit(cache=True, nogil=True, inline="always")
def _mul_e9(a):  # pragma: no cover - compiled
    """``a * 10**9`` exactly, as (high, low) 64-bit limbs of uint64 ``a``."""
    p0 = (a & _M32) * _U_E9  # < 2**62
    p1 = (a >> _S32) * _U_E9
    lo = p0 + (p1 << _S32)
    hi = (p1 >> _S32) + (_ONE if lo < p0 else _ZERO)
    return hi, lo


@njit(cache=True, nogil=True, inline="always")
def _shift_round(hi, lo, t):  # pragma: no cover - compiled
    """(q, up, ok): ``q = floor(P / 2**t)``, ``P = hi * 2**64 + lo``, ``t >= 1``.

    ``up``: rounding ``P / 2**t`` to the nearest integer, ties to even, gives ``q + 1``
    (the bit below ``q`` is set and either a lower bit is set or ``q`` is odd).
    ``ok`` False when ``q`` does not fit 62 bits.
    """
    if t < 64:
        if (hi >> np.uint64(t)) != _ZERO:
            return 0, False, False
        q = (lo >> np.uint64(t)) | (hi << np.uint64(64 - t))
        half = (lo >> np.uint64(t - 1)) & _ONE
        below = lo & ((_ONE << np.uint64(t - 1)) - _ONE)
    elif t == 64:
        q = hi
        half = lo >> np.uint64(63)
        below = lo & _LOW63
    elif t < 128:
        u = t - 64
        q = hi >> np.uint64(u)
        half = (hi >> np.uint64(u - 1)) & _ONE
        below = (hi & ((_ONE << np.uint64(u - 1)) - _ONE)) | lo
    elif t == 128:
        q = _ZERO
        half = hi >> np.uint64(63)
        below = (hi & _LOW63) | lo
    else:
        q = _ZERO
        half = _ZERO
        below = _ZERO
    if q > _LOW63 >> _ONE:
        return 0, False, False
    up = half != _ZERO and (below != _ZERO or (q & _ONE) != _ZERO)
    return np.int64(q), up, True


@njit(cache=True, nogil=True, inline="always")
def _scaled(m, e, s):  # pragma: no cover - compiled
    """(q, up, ok): ``q = floor(m * 2**e * 10**s)``; ``up``: round half to even adds one.

    ``m``: 0 <= m < 2**53; ``ok`` False when ``s`` or the result is out of range.
    """
    if s >= 0:
        if s > 27:
            return 0, False, False
        hi, lo = _mul(np.uint64(m), _POW5[s])
        sh = e + s
        if sh >= 0:
            if hi != _ZERO or sh > 61 or lo >= (_ONE << np.uint64(62 - sh)):
                return 0, False, False
            return np.int64(lo) << sh, False, True
        return _shift_round(hi, lo, -sh)
    k = -s
    if k > 18:
        return 0, False, False
    den = _POW10[k]
    if e >= 0:
        if e > 10 or (m >> (63 - e)) != 0:  # m * 2**e < 2**63
            return 0, False, False
        num = m << e
    else:
        if -e > 62 or (den >> (63 + e)) != 0:  # den * 2**-e < 2**63
            return 0, False, False
        num = m
        den = den << -e
    q = num // den
    r = num - q * den
    d = den - r
    return q, r > d or (r == d and (q & 1) == 1), True


@njit(cache=True, nogil=True, inline="always")
def _split(b):  # pragma: no cover - compiled
    """(negative, m, e, special) of the float64 bits ``b``: ``|x| = m * 2**e``.

    ``special``: 0 finite, 1 infinite, 2 NaN.
    """
    neg = (b >> np.uint64(63)) != _ZERO
    ex = np.int64((b >> np.uint64(52)) & np.uint64(0x7FF))
    frac = np.int64(b & np.uint64(0xFFFFFFFFFFFFF))
    if ex == 0x7FF:
        return neg, frac, 0, 1 if frac == 0 else 2
    if ex == 0:
        return neg, frac, -1074, 0
    return neg, frac | (1 << 52), ex - 1075, 0


@njit(cache=True, nogil=True, inline="always")
def _put_uint(out, p, v, nd):  # pragma: no cover - compiled
    """The ``nd`` lowest decimal digits of ``v >= 0`` (leading zeros kept) at ``p``."""
    u = np.uint64(v)  # unsigned: no floor-division sign fix-ups (twice as fast)
    for i in range(nd - 1, -1, -1):
        q = u // _TEN
        out[p + i] = np.uint8(48 + (u - q * _TEN))
        u = q
    return p + nd


@njit(cache=True, nogil=True, inline="always")
def _n_digits(v):  # pragma: no cover - compiled
    """Decimal digits of ``v >= 0``."""
    n = 1
    while n < 19 and v >= _POW10[n]:
        n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def _put_int_part(out, p, v):  # pragma: no cover - compiled
    """The digits of ``v >= 0``; below 100 without branches (one or two digits at random)."""
    if v < 100:
        d1 = v // 10
        d0 = v - 10 * d1
        two = np.int64(v >= 10)
        out[p] = 48 + (d1 if two else d0)
        out[p + 1] = 48 + d0
        p += 1 + two
    else:
        p = _put_uint(out, p, v, _n_digits(v))
    return p


@njit(cache=True, nogil=True, inline="always")
def _put_inf(out, p, neg):  # pragma: no cover - compiled
    """``inf`` or ``-inf``."""
    if neg:
        out[p] = 45
        p += 1
    out[p] = 105
    out[p + 1] = 110
    out[p + 2] = 102
    return p + 3


@njit(cache=True, nogil=True, inline="always")
def _put_bool(out, p, v):  # pragma: no cover - compiled
    """``True`` or ``False``."""
    if v:
        out[p] = 84
        out[p + 1] = 114
        out[p + 2] = 117
        out[p + 3] = 101
        return p + 4
    out[p] = 70
    out[p + 1] = 97
    out[p + 2] = 108
    out[p + 3] = 115
    out[p + 4] = 101
    return p + 5


@njit(cache=True, nogil=True, inline="always")
def _fixed9(b, out, p):  # pragma: no cover - compiled
    """``'%.9f' % x`` of the finite or infinite float64 bits ``b`` at ``p``; -1: declined."""
    neg, m, e, special = _split(b)
    if special == 1:
        return _put_inf(out, p, neg)
    if e >= 0:
        if e > 10:  # |x| >= 2**63
            return -1
        ip = m << e
        fd = 0
    else:
        t = -e
        if t >= 53:
            ip = 0
            f = m
        else:
            ip = m >> t
            f = m & ((1 << t) - 1)
        fd = 0
        if f != 0 and t <= 64:  # the fraction is F / 2**64 exactly: F * 10**9 in two limbs
            hi, lo = _mul_e9(np.uint64(f) << np.uint64(64 - t))
            up = (lo > _HALF) | ((lo == _HALF) & ((hi & _ONE) != _ZERO))
            fd = np.int64(hi) + np.int64(up)  # (no branch: rounding up is a coin toss)
        elif f != 0:  # |x| < 2**-12
            q, up, ok = _scaled(f, e, 9)
            if not ok:
                return -1
            fd = q + 1 if up else q
        if fd == _E9:
            ip += 1
            fd = 0
    out[p] = 45  # the sign, the integer part's digits: without branches below 100
    p += np.int64(neg)  # (a sign or a second digit is a coin toss in angle columns)
    if ip < 100:  # _put_int_part written out: called here, it ran 1.5x slower
        d1 = ip // 10
        d0 = ip - 10 * d1
        two = np.int64(ip >= 10)
        out[p] = 48 + (d1 if two else d0)
        out[p + 1] = 48 + d0
        p += 1 + two
    else:
        p = _put_uint(out, p, ip, _n_digits(ip))
    out[p] = 46
    return _put_uint(out, p + 1, fd, 9)


@njit(cache=True, nogil=True, inline="always")
def _sig10(b, out, p):  # pragma: no cover - compiled
    """``'%.10g' % x`` of the finite or infinite float64 bits ``b`` at ``p``; -1: declined."""
    neg, m, e, special = _split(b)
    if special == 1:
        return _put_inf(out, p, neg)
    if m == 0:
        if neg:
            out[p] = 45
            p += 1
        out[p] = 48
        return p + 1
    if m < (1 << 52):  # subnormal: far below 1e-18
        return -1
    # 2**(e + 52) <= |x| < 2**(e + 53): X = floor(log10|x|) is this or one less
    x10 = np.int64(np.floor((e + 53) * 0.30102999566398120))
    q, up = 0, False
    for _ in range(4):
        q, up, ok = _scaled(m, e, 9 - x10)
        if not ok:
            return -1
        if q < _E9:
            x10 -= 1
        elif q >= _E10:
            x10 += 1
        else:
            break
    if q < _E9 or q >= _E10:
        return -1
    n = q + 1 if up else q
    if n == _E10:
        n = _E9
        x10 += 1
    nd = 10
    while n % 10 == 0:
        n //= 10
        nd -= 1
    if neg:
        out[p] = 45
        p += 1
    if x10 < -4 or x10 >= 10:  # d[.ddd]e+XX
        lead = n // _POW10[nd - 1]
        out[p] = 48 + lead
        p += 1
        if nd > 1:
            out[p] = 46
            p = _put_uint(out, p + 1, n - lead * _POW10[nd - 1], nd - 1)
        out[p] = 101
        out[p + 1] = 45 if x10 < 0 else 43
        a = -x10 if x10 < 0 else x10
        return _put_uint(out, p + 2, a, 2 if a < 100 else 3)
    if x10 < 0:  # 0.000ddd
        out[p] = 48
        out[p + 1] = 46
        p += 2
        for _ in range(-x10 - 1):
            out[p] = 48
            p += 1
        return _put_uint(out, p, n, nd)
    n_int = x10 + 1  # digits before the dot
    if nd <= n_int:  # an integer: pad with zeros
        return _put_uint(out, p, n * _POW10[n_int - nd], n_int)
    scale = _POW10[nd - n_int]
    ip = n // scale
    p = _put_uint(out, p, ip, n_int)
    out[p] = 46
    return _put_uint(out, p + 1, n - ip * scale, nd - n_int)


@njit(cache=True, nogil=True, inline="always")
def _put_int(out, p, v):  # pragma: no cover - compiled
    """``'%d' % v`` of an int64 (its minimum included)."""
    if v >= 0:
        return _put_int_part(out, p, v)
    out[p] = 45
    u = np.uint64(-(v + 1)) + _ONE  # |v| without overflow at -2**63
    nd = 1
    w = u // _TEN
    while w != _ZERO:
        w //= _TEN
        nd += 1
    return _put_uint(out, p + 1, u, nd)


@njit(cache=True, nogil=True)
def _rows(n, fbits, ints, codes, index, sep, nan, out):  # pragma: no cover - compiled
    """Write ``n`` rows into ``out``; the bytes used, or -1 when a value is declined.

    Column ``c`` is row ``index[c]`` of ``fbits`` (float64 bits) or of ``ints``
    (int64, 0/1 for bools), as ``codes[c]`` says.
    """
    n_col = codes.size
    n_nan = nan.size
    p = 0
    for r in range(n):
        for c in range(n_col):
            code = codes[c]
            j = index[c]
            if code == FIXED9 or code == SIG10:
                b = fbits[j, r]
                if (b & _LOW63) > _INF_BITS:  # NaN
                    for i in range(n_nan):  # (inline: an array passed to a helper here
                        out[p + i] = nan[i]  # costs ~10 ns per cell, even if not called)
                    p += n_nan
                elif code == FIXED9:
                    p = _fixed9(b, out, p)
                else:
                    p = _sig10(b, out, p)
                if p < 0:
                    return -1
            elif code == INT:
                p = _put_int(out, p, ints[j, r])
            else:
                p = _put_bool(out, p, ints[j, r] != 0)
            out[p] = sep if c + 1 < n_col else 10
            p += 1
    return p


def format_rows(columns: list[tuple[int, np.ndarray]], /, *, sep: str = ",",
                nan: str = "") -> str | None:
    """The text of the rows (each ending with a newline), or ``None`` if declined.

    Parameters
    ----------
    columns : list of (code, ndarray (n,))
        One per column, in order: :data:`FIXED9` / :data:`SIG10` with float64 values,
        :data:`INT` with int64 values, :data:`BOOL` with bool values.
    sep : str
        One ASCII character between cells.
    nan : str
        ASCII text of a NaN float cell.

    Returns
    -------
    str or None
        Cells as ``'%.9f' % x``, ``'%.10g' % x``, ``'%d' % v``, ``str(bool(v))`` give
        them (NaN: ``nan``); ``None`` when a float is outside the exact range (see the
        module docstring).
    """
    n = len(columns[0][1]) if columns else 0
    floats = [v for code, v in columns if code in (FIXED9, SIG10)]
    ints = [v for code, v in columns if code not in (FIXED9, SIG10)]
    codes = np.array([code for code, _ in columns], dtype=np.int64)
    index = np.zeros(len(columns), dtype=np.int64)
    index[codes <= SIG10] = np.arange(len(floats))
    index[codes > SIG10] = np.arange(len(ints))
    fbits = (np.array(floats, dtype=np.float64) if floats else np.empty((0, n))).view(np.uint64)
    iv = np.array(ints, dtype=np.int64) if ints else np.empty((0, n), dtype=np.int64)
    nan_b = np.frombuffer(nan.encode("ascii") or b"\0", np.uint8)[:len(nan)].copy()
    width = sum(max(_WIDTH[code], len(nan) if code <= SIG10 else 0) + 1 for code, _ in columns)
    out = np.empty(n * width, dtype=np.uint8)
    used = _rows(n, fbits, iv, codes, index, np.uint8(ord(sep)), nan_b, out)
    return None if used < 0 else str(out[:used].data, "ascii")  # (one copy; not tobytes)
