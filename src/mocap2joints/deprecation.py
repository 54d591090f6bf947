"""Deprecated spellings of the Python API: one warning helper, one argument resolver.

Posture matrices in the Python API hold one posture per **row** (``(N, n)``, as
scikit-learn does).  Some early names held one posture per column (the paper's
orientation); they still work, emit a :class:`DeprecationWarning` naming the
replacement, and will be removed in a later major version.  Files keep their own
layout (``GT.npz`` stores ``X`` as ``n x N``); the readers and writers transpose.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["ColumnAliases", "warn_deprecated", "legacy_rows"]


class ColumnAliases:
    """Deprecated ``X`` / ``Y`` properties of a container of ``postures`` and ``readings``.

    ``X`` is ``postures.T`` (n, N) and ``Y`` is ``readings.T`` (m, N) (``None``
    without readings), one posture per column; each read warns, naming the class.
    """

    postures: np.ndarray
    readings: np.ndarray | None

    @property
    def X(self) -> np.ndarray:
        """Deprecated: ``postures.T``, shape (n, N), one posture per column."""
        name = type(self).__name__
        warn_deprecated(f"{name}.X (one posture per column)",
                        f"{name}.postures (N, n), one posture per row", stacklevel=3)
        return self.postures.T

    @property
    def Y(self) -> np.ndarray | None:
        """Deprecated: ``readings.T``, shape (m, N), one posture per column."""
        name = type(self).__name__
        warn_deprecated(f"{name}.Y (one posture per column)",
                        f"{name}.readings (N, m), one posture per row", stacklevel=3)
        return None if self.readings is None else self.readings.T


def warn_deprecated(old: str, new: str, /, *, stacklevel: int = 3) -> None:
    """Emit a :class:`DeprecationWarning`: ``old`` is deprecated, use ``new``."""
    warnings.warn(f"{old} is deprecated; use {new}", DeprecationWarning, stacklevel=stacklevel)


def legacy_rows(owner: str, args: Sequence[Any], order: Sequence[str], kwargs: Mapping[str, Any],
                pairs: Mapping[str, str], /) -> dict[str, Any]:
    """Resolve a constructor's arguments when deprecated spellings may be among them.

    Deprecated spellings: positional arguments (they follow the old ``order``, whose
    posture matrices hold one posture per column) and the old column-oriented
    keywords (``pairs``).  Each such array is transposed into its row-oriented
    name; one :class:`DeprecationWarning` names what was used and its replacement.

    Parameters
    ----------
    owner : str
        Class or function name (for the messages).
    args : sequence
        The positional arguments received.
    order : sequence of str
        Their old names, in the old order.
    kwargs : mapping
        The keyword arguments received (``None``: not given).
    pairs : mapping of str to str
        Deprecated column-oriented name -> row-oriented name (e.g.
        ``{"X": "postures", "Y": "readings"}``).

    Returns
    -------
    dict
        The arguments under their current names (deprecated names removed).

    Raises
    ------
    TypeError
        Too many positional arguments, or one value given twice (a deprecated name
        and its replacement, or positionally and by keyword).
    """
    if len(args) > len(order):
        raise TypeError(f"{owner}() takes at most {len(order)} positional arguments "
                        f"({', '.join(order)}), got {len(args)}")
    given = dict(kwargs)
    for name, value in zip(order, args, strict=False):
        if given.get(name) is not None:
            raise TypeError(f"{owner}() got multiple values for argument {name!r}")
        given[name] = value
    used = [old for old in pairs if given.get(old) is not None]
    if not (args or used):
        return given
    what = (f"positional arguments ({', '.join(order[:len(args)])})" if args else
            ", ".join(f"{old}=" for old in used))
    repl = ", ".join(f"{pairs[old]}=" for old in used) or "keywords"
    warn_deprecated(f"{owner}() with {what}, one posture per column,",
                    f"{owner}({repl}...) with one posture per row (the transpose)",
                    stacklevel=4)
    out = {k: v for k, v in given.items() if k not in pairs}
    for old in used:
        new = pairs[old]
        if out.get(new) is not None:
            raise TypeError(f"{owner}(): pass {new}= (one posture per row) or the deprecated "
                            f"{old}= (one per column), not both")
        out[new] = np.asarray(given[old]).T
    return out
