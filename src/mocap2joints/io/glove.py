"""Glove matrices: ``H.csv``, ``R.csv`` and readings (comment-CSV tables).

============== =============================================================== =========
file           layout                                                          units
============== =============================================================== =========
``H.csv``      ``sensor``, one column per DoF, optional ``offset``; row = sensor readings/rad
``R.csv``      ``sensor`` then one column per sensor (same order as the rows)  readings^2
READINGS.csv   optional ``id``, then one column per sensor; one row a reading  readings
============== =============================================================== =========

``H`` maps joint angles in **radians** to readings: ``y = H x + offset`` (the optional
``offset`` column, in reading units, is 0 when absent; the paper has no offset).
Columns may come in any order;
readers return them in the requested order.  Missing or unexpected names raise
:class:`~mocap2joints.errors.DimensionError` naming them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mocap2joints.conventions import default_dofs, dofs_of_columns
from mocap2joints.errors import DimensionError, FileFormatError
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.io.commentcsv import (
    check_names,
    csv_text,
    format_number,
    read_comment_table,
)

__all__ = ["read_H", "read_R", "read_readings", "write_H", "write_R", "write_readings"]


# --------------------------------------------------------------------------- H and R
def write_H(path: str | Path, H, /, *, sensors: Sequence[str],
            dofs: Sequence[str] | None = None, offset=None, comments: Sequence[str] = ()) -> None:
    """Write ``H`` (m, n) [readings/rad] and an optional ``offset`` (m,) as ``H.csv``.

    ``dofs`` names the columns of ``H`` (default: the canonical hand).
    """
    dofs = default_dofs(dofs)
    H = np.asarray(H, float)
    if H.shape != (len(sensors), len(dofs)):
        raise DimensionError(f"H has shape {H.shape}, expected ({len(sensors)} sensors, "
                             f"{len(dofs)} DoFs)")
    header, M = ["sensor", *dofs], H
    if offset is not None:
        b = np.asarray(offset, float).reshape(-1)
        if b.shape != (len(sensors),):
            raise DimensionError(f"offset has {b.size} values for {len(sensors)} sensors")
        header, M = [*header, "offset"], np.column_stack([H, b])
    rows = [[s, *map(format_number, r)] for s, r in zip(sensors, M, strict=True)]
    model = "y = H x + offset" if offset is not None else "y = H x"
    atomic_write_text(path, csv_text(header, rows, [
        f"H maps joint angles [rad] to glove readings: {model}", *comments]))


def read_H(path: str | Path, /, *, dofs: Sequence[str] | None = None
           ) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """Read ``H.csv``.

    Parameters
    ----------
    dofs : sequence of str, optional
        Column order wanted (a prior's ``dofs``; a missing or extra DoF column is an
        error).  Default: the file's DoF columns, in canonical order when they are
        canonical names, else in file order (a custom model's joints).

    Returns
    -------
    H : ndarray, shape (m, n)
        Columns in the order ``dofs`` [readings/rad].
    sensors : tuple of str
        Row names, file order.
    offset : ndarray, shape (m,)
        The ``offset`` column [readings] (zeros when absent).  Estimators take
        ``y - offset`` as their readings.
    """
    t = read_comment_table(path)
    if not t.header or t.header[0] != "sensor":
        raise FileFormatError(f"first column must be 'sensor', got {t.header[:1]}", path=t.path,
                              line=1)
    cols = [h for h in t.header[1:] if h != "offset"]
    dofs = dofs_of_columns(cols) if dofs is None else tuple(dofs)
    check_names(cols, dofs, what="H DoF", path=t.path)
    if not t.rows:
        raise FileFormatError("no sensor rows", path=t.path)
    sensors = tuple(t.text_column("sensor"))
    H = np.column_stack([t.column(d) for d in dofs])
    offset = t.column("offset") if "offset" in t.header else np.zeros(len(sensors))
    return H, sensors, offset


def write_R(path: str | Path, R, /, *, sensors: Sequence[str]) -> None:
    """Write the noise covariance ``R`` (m, m) [readings^2] as ``R.csv`` (atomic)."""
    R = np.asarray(R, float)
    if R.shape != (len(sensors), len(sensors)):
        raise DimensionError(f"R has shape {R.shape}, expected {len(sensors)} x {len(sensors)}")
    rows = [[s, *map(format_number, r)] for s, r in zip(sensors, R, strict=True)]
    atomic_write_text(path, csv_text(["sensor", *sensors], rows,
                                      ["R: noise covariance of the readings [readings^2]"]))


def read_R(path: str | Path, /, *, sensors: Sequence[str] | None = None
           ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Read ``R.csv``; rows and columns must name the same sensors (and ``sensors``).

    Returns
    -------
    R : ndarray, shape (m, m)
        In the order ``sensors`` (file order when not given).
    sensors : tuple of str
    """
    t = read_comment_table(path)
    if not t.header or t.header[0] != "sensor":
        raise FileFormatError("first column must be 'sensor'", path=t.path)
    rows = list(t.text_column("sensor"))
    cols = t.header[1:]
    check_names(rows, cols, what="R row names vs", path=t.path)
    order = tuple(sensors) if sensors is not None else tuple(cols)
    check_names(cols, order, what="R sensor", path=t.path)
    M = np.column_stack([t.column(c) for c in cols])  # rows file order, cols file order
    ri = [rows.index(s) for s in order]
    ci = [cols.index(s) for s in order]
    return M[np.ix_(ri, ci)], order


# --------------------------------------------------------------------------- readings
def write_readings(path: str | Path, Y, /, *, sensors: Sequence[str], ids=None,
                   comments: Sequence[str] = ()) -> None:
    """Write readings ``Y`` (N, m), one row per reading (atomic)."""
    Y = np.atleast_2d(np.asarray(Y, float))
    if Y.shape[1] != len(sensors):
        raise DimensionError(f"Y has {Y.shape[1]} columns, {len(sensors)} sensors")
    header = (["id"] if ids is not None else []) + list(sensors)
    lead = [[str(i)] for i in ids] if ids is not None else [[] for _ in range(len(Y))]
    rows = [[*a, *map(format_number, r)] for a, r in zip(lead, Y, strict=True)]
    atomic_write_text(path, csv_text(header, rows, comments))


def read_readings(path: str | Path, /, *, sensors: Sequence[str]
                  ) -> tuple[np.ndarray, np.ndarray | None, dict[str, str]]:
    """Read ``READINGS.csv``: optional ``id`` column and exactly the ``sensors``.

    A ``trial`` column (as in ``glove_static.csv`` written by ``batch``) is the id
    column when there is no ``id``.

    Returns
    -------
    Y : ndarray, shape (N, m)
        Sensor order ``sensors``; empty cells are NaN (their estimates are NaN).
    ids : ndarray of str or None
    meta : dict
        ``# key: value`` comments (e.g. ``units``).
    """
    t = read_comment_table(path)
    id_col = "id" if "id" in t.header else ("trial" if "trial" in t.header else None)
    cols = [h for h in t.header if h != id_col]
    check_names(cols, sensors, what="readings sensor", path=t.path)
    Y = np.column_stack([t.column(s, allow_nan=True) for s in sensors]) if t.rows else \
        np.zeros((0, len(sensors)))
    ids = t.text_column(id_col) if id_col else None
    return Y, ids, t.meta
