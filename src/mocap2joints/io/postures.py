"""Posture files: estimates and postures CSVs, the ``GT.npz`` ground truth.

============== =============================================================== =========
file           layout                                                          units
============== =============================================================== =========
estimates      optional ``id``, one column per DoF, ``sd_<DoF>`` posterior sd ``# units``
postures       optional ``id`` / ``trial``, one column per DoF, one row a pose ``# units``
``GT.npz``     ``X`` (n, N) [rad], ``dofs``, ``ids``, ``Y`` (m, N), ``sensors``
============== =============================================================== =========

In the Python API postures are rows; ``GT.npz`` keeps the paper's orientation
(``X`` is ``(n, N)``) and the readers and writers convert at the file boundary.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.conventions import default_dofs, dofs_of_columns
from mocap2joints.deprecation import ColumnAliases, legacy_rows
from mocap2joints.errors import DimensionError, FileFormatError, UnitsError
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.io.commentcsv import (
    ID_COLUMNS,
    POSTURE_META_COLUMNS,
    angle_unit,
    check_names,
    csv_text,
    format_number,
    read_comment_table,
)

__all__ = ["Estimates", "GroundTruth", "read_estimates", "read_evaluation_inputs",
           "read_ground_truth", "read_postures", "write_estimates", "write_ground_truth",
           "write_postures"]


# -------------------------------------------------------------------------- estimates
@dataclass(frozen=True, eq=False)
class Estimates:
    """Contents of an estimates CSV.

    Attributes
    ----------
    X : ndarray, shape (N, n)
        Estimated postures [rad] (converted from the file's units).
    dofs : tuple of str
    ids : ndarray of str or None
    sd : ndarray, shape (N, n), or None
        Posterior standard deviations [rad].
    units : str
        Units of the file (``deg`` / ``rad``).
    meta : dict
    """

    X: np.ndarray
    dofs: tuple[str, ...]
    ids: np.ndarray | None
    sd: np.ndarray | None
    units: str
    meta: dict = field(default_factory=dict)


def write_estimates(path: str | Path, X, /, *, dofs: Sequence[str] | None = None, ids=None,
                    sd=None, units: str = "deg", method: str | None = None,
                    comments: Sequence[str] = ()) -> None:
    """Write estimated postures (atomic).

    Parameters
    ----------
    X : array_like, shape (N, n)
        [rad]; written in ``units``.
    sd : array_like, shape (n,) or (N, n), optional
        Posterior sd [rad], written as ``sd_<DoF>`` columns in ``units``.
    dofs : sequence of str, optional
        Column names of ``X`` (a prior's ``dofs``); default: the canonical hand.
    units : {"deg", "rad"}
    """
    u = angle_unit(units)
    dofs = default_dofs(dofs)
    X = np.atleast_2d(np.asarray(X, float))
    if X.shape[1] != len(dofs):
        raise DimensionError(f"X has {X.shape[1]} columns, {len(dofs)} DoFs")
    conv = np.rad2deg if u == "deg" else (lambda a: a)
    blocks = [conv(X)]
    header = (["id"] if ids is not None else []) + list(dofs)
    if sd is not None:
        S = np.broadcast_to(np.asarray(sd, float), X.shape)
        blocks.append(conv(S))
        header += [f"sd_{d}" for d in dofs]
    V = np.hstack(blocks)
    lead = [[str(i)] for i in ids] if ids is not None else [[] for _ in range(len(V))]
    rows = [[*a, *map(format_number, r)] for a, r in zip(lead, V, strict=True)]
    notes = [f"units: {u}"] + ([f"method: {method}"] if method else []) + [
        "one row per reading; columns = joint angles"
        + ("; sd_<DoF> = posterior standard deviation" if sd is not None else ""),
        *comments]
    atomic_write_text(path, csv_text(header, rows, notes))


def read_estimates(path: str | Path, /, *, dofs: Sequence[str] | None = None) -> Estimates:
    """Read an estimates CSV written by :func:`write_estimates` (needs ``# units``).

    ``dofs``: the DoF columns expected, in the order wanted (any other is an error);
    default: the file's, in canonical order when they are canonical names (all 15
    then required), else in file order (a custom model's joints).
    """
    t = read_comment_table(path)
    if "units" not in t.meta:
        raise UnitsError("no '# units: deg|rad' comment header; angle units are never "
                         "guessed", path=t.path)
    u = angle_unit(t.meta["units"], path=t.path)
    cols = [h for h in t.header if h != "id" and not h.startswith("sd_")]
    dofs = dofs_of_columns(cols) if dofs is None else tuple(dofs)
    check_names(cols, dofs, what="estimate DoF", path=t.path)
    conv = np.deg2rad if u == "deg" else (lambda a: a)
    X = conv(np.column_stack([t.column(d, allow_nan=True) for d in dofs]))
    sd = None
    if any(h.startswith("sd_") for h in t.header):
        check_names([h for h in t.header if h.startswith("sd_")], [f"sd_{d}" for d in dofs],
                     what="posterior sd", path=t.path)
        sd = conv(np.column_stack([t.column(f"sd_{d}", allow_nan=True) for d in dofs]))
    ids = t.text_column("id") if "id" in t.header else None
    return Estimates(X=X, dofs=tuple(dofs), ids=ids, sd=sd, units=u, meta=t.meta)


# --------------------------------------------------------------------------- postures
def write_postures(path: str | Path, X, /, *, dofs: Sequence[str] | None = None, ids=None,
                   units: str = "deg") -> None:
    """Write static postures (N, n) [rad] as a table in ``units`` (atomic).

    ``dofs`` names the columns of ``X`` (default: the canonical hand).
    """
    u = angle_unit(units)
    dofs = default_dofs(dofs)
    X = np.atleast_2d(np.asarray(X, float))
    if X.shape[1] != len(dofs):
        raise DimensionError(f"X has {X.shape[1]} columns, {len(dofs)} DoFs")
    V = np.rad2deg(X) if u == "deg" else X
    header = (["id"] if ids is not None else []) + list(dofs)
    lead = [[str(i)] for i in ids] if ids is not None else [[] for _ in range(len(V))]
    rows = [[*a, *map(format_number, r)] for a, r in zip(lead, V, strict=True)]
    atomic_write_text(path, csv_text(header, rows, [f"units: {u}"]))


def read_postures(path: str | Path, /, *, dofs: Sequence[str] | None = None,
                  units: str | None = None) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """Read a postures table (a file, or a directory holding ``postures.csv``).

    Columns: one per DoF, plus optional ``id``, ``trial``, ``subject``, ``object``,
    ``role``, ``n_used`` (ignored except for the ids).

    Parameters
    ----------
    dofs : sequence of str, optional
        Expected DoF columns (any other column is an error).  Default: every column
        that is not one of the above: the 15 canonical DoFs in canonical order when
        the columns are canonical names (a missing one is an error), else the columns in
        file order (a custom URDF's joints); ``meta["dofs"]`` says which.
    units : {"deg", "rad"}, optional
        Units of the table.  Default: the ``# units:`` comment (``batch`` writes
        ``# units: deg``); a table without one needs ``units`` (never guessed).  A
        value contradicting the comment is an error.

    Returns
    -------
    X : ndarray, shape (N, n)
        [rad]; empty cells are NaN (the prior excludes such rows).
    ids : ndarray of str or None
        ``id`` column (else ``trial``).
    meta : dict
        Comment metadata plus ``units`` and ``path``.

    Raises
    ------
    UnitsError
        No ``# units:`` comment and no ``units``, an unknown unit, or ``units``
        contradicting the comment (the file is named).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "postures.csv"
    t = read_comment_table(path)
    u = _table_units(t.meta, units, path)
    cols = [h for h in t.header if h not in POSTURE_META_COLUMNS]
    if dofs is None:
        if not cols:
            raise DimensionError(f"{path}: no DoF columns (only {', '.join(t.header)})")
        # canonical names (all or some: then the rest is missing, an error below) ->
        # canonical order; any other names are a custom model's joints, in file order
        dofs = dofs_of_columns(cols)
    check_names(cols, dofs, what="posture DoF", path=path)
    X = np.column_stack([t.column(d, allow_nan=True) for d in dofs]) if t.rows else \
        np.zeros((0, len(dofs)))
    ids = next((t.text_column(c) for c in ID_COLUMNS if c in t.header), None)
    X = np.deg2rad(X) if u == "deg" else X
    _check_angles(X, t, dofs, u)
    return X, ids, {**t.meta, "units": u, "path": str(path), "dofs": tuple(dofs)}


def _table_units(meta: dict[str, str], units: str | None, path: Path) -> str:
    """The angle unit of a postures table: ``units`` if given, else its ``# units:`` comment.

    Raises :class:`UnitsError` without either, for an unknown unit, or when ``units``
    contradicts the comment.
    """
    declared = angle_unit(meta["units"], path=path) if "units" in meta else None
    if units is not None:
        u = angle_unit(units, path=path)
    elif declared is not None:
        u = declared
    else:
        raise UnitsError("no '# units: deg|rad' comment and no units given; angle units are "
                         "never guessed: pass --units deg|rad (units=) or add the comment",
                         path=path)
    if declared is not None and declared != u:
        raise UnitsError(f"the file says '# units: {declared}' but --units {u} was given",
                         path=path)
    return u


#: Largest joint angle magnitude accepted in a postures table [rad]: far beyond any joint
#: (a table of degrees read as radians stays below it), far below float64 overflow in the
#: covariance.
MAX_ANGLE_RAD = 1e4


def _check_angles(X: np.ndarray, t, dofs, units: str) -> None:
    """Refuse an infinite or implausible angle (:data:`MAX_ANGLE_RAD`), naming its cell."""
    bad = np.argwhere(np.abs(np.nan_to_num(X, nan=0.0)) > MAX_ANGLE_RAD)
    if bad.size:
        i, j = (int(v) for v in bad[0])
        shown = np.rad2deg(X[i, j]) if units == "deg" else X[i, j]
        raise FileFormatError(f"joint angle {shown:g} {units} is not plausible (|angle| <= "
                              f"{MAX_ANGLE_RAD:g} rad); a corrupted cell?", path=t.path,
                              line=t.lines[i], column=dofs[j])


# ------------------------------------------------------------------------ ground truth
@dataclass(frozen=True, eq=False, init=False)
class GroundTruth(ColumnAliases):
    """Contents of ``GT.npz``, one posture per row.

    Construct with keywords: ``GroundTruth(postures=..., dofs=..., ids=...,
    readings=..., sensors=..., R=...)``.  The column-oriented ``X=`` / ``Y=``
    keywords (and positional arguments, which follow the old order ``X, dofs, ids,
    Y, sensors, R``) still work but are deprecated: they transpose and emit a
    :class:`DeprecationWarning`.

    Attributes
    ----------
    postures : ndarray, shape (N, n)
        Ground-truth postures, one per row [rad].
    dofs : tuple of str
        Column names of ``postures``.
    ids : ndarray of str, shape (N,)
    readings : ndarray, shape (N, m), or None
        Paired glove readings, row ``i`` of posture ``i`` [reading units].
    sensors : tuple of str or None
        Column names of ``readings``.
    R : ndarray, shape (m, m), or None
        Glove noise covariance [reading units^2].
    X, Y : ndarray, shape (n, N) and (m, N)
        Deprecated: ``postures.T`` and ``readings.T`` (one posture per column, the
        layout of the file).
    """

    postures: np.ndarray
    dofs: tuple[str, ...]
    ids: np.ndarray
    readings: np.ndarray | None = None
    sensors: tuple[str, ...] | None = None
    R: np.ndarray | None = None

    def __init__(self, *args, postures=None, dofs: Sequence[str] | None = None, ids=None,
                 readings=None, sensors: Sequence[str] | None = None, R=None, X=None, Y=None
                 ) -> None:
        kw = legacy_rows("GroundTruth", args, ("X", "dofs", "ids", "Y", "sensors", "R"),
                         {"postures": postures, "dofs": dofs, "ids": ids, "readings": readings,
                          "sensors": sensors, "R": R, "X": X, "Y": Y},
                         {"X": "postures", "Y": "readings"})
        if kw["postures"] is None or kw["dofs"] is None or kw["ids"] is None:
            raise TypeError("GroundTruth() needs postures= (N, n), dofs= and ids=")
        for name in ("postures", "ids", "readings", "R"):
            object.__setattr__(self, name, kw[name])
        object.__setattr__(self, "dofs", tuple(kw["dofs"]))
        s = kw["sensors"]
        object.__setattr__(self, "sensors", None if s is None else tuple(s))


def write_ground_truth(path: str | Path, gt: GroundTruth) -> None:
    """Write ``GT.npz`` (atomic, no pickles)."""
    from mocap2joints.io.atomic import atomic_path

    # Any, not ndarray: mypy would match **arrays against savez's `allow_pickle: bool`.
    # the file keeps the paper's orientation: one posture per column (the transposed view
    # is written as it lies in memory, so the bytes are those of the column-oriented API)
    arrays: dict[str, Any] = {"X": gt.postures.T,
                              "dofs": np.array(gt.dofs, dtype=np.str_),
                              "ids": np.asarray(gt.ids).astype(np.str_)}
    if gt.readings is not None:
        arrays["Y"] = gt.readings.T
        arrays["sensors"] = np.array(gt.sensors or (), dtype=np.str_)
    if gt.R is not None:
        arrays["R"] = gt.R
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def read_ground_truth(path: str | Path, /) -> GroundTruth:
    """Read ``GT.npz`` (``X`` (n, N) rad, ``dofs``, ``ids``; optional ``Y``, ``sensors``, ``R``).

    The file holds one posture per column; the returned :class:`GroundTruth` holds
    them as rows (``postures`` (N, n), ``readings`` (N, m)).
    """
    from mocap2joints.io.npz import float_array, read_npz, str_array

    path = Path(path)
    data = read_npz(path, what="ground truth")
    missing = [k for k in ("X", "dofs") if k not in data]
    if missing:
        raise FileFormatError(f"missing arrays {', '.join(missing)} (expected X (n x N) "
                              "[rad], dofs, ids, Y (m x N), sensors)", path=path)
    what = "ground truth"
    X = float_array(data, "X", path=path, what=what)
    dofs = tuple(str(d) for d in str_array(data, "dofs", path=path, what=what))
    if X.ndim != 2 or X.shape[0] != len(dofs):
        raise DimensionError(f"{path}: X has shape {X.shape}, expected ({len(dofs)} DoFs, N "
                             "postures) with one posture per column")
    N = X.shape[1]
    ids = str_array(data, "ids", path=path, what=what) if "ids" in data else \
        np.arange(N).astype(np.str_)
    if ids.shape != (N,):
        raise DimensionError(f"{path}: {ids.size} ids for {N} postures")
    Y = sensors = None
    if "Y" in data:
        Y = np.atleast_2d(float_array(data, "Y", path=path, what=what))
        sensors = tuple(str(s) for s in str_array(data, "sensors", path=path, what=what)) \
            if "sensors" in data else tuple(f"s{i + 1}" for i in range(Y.shape[0]))
        if Y.shape != (len(sensors), N):
            raise DimensionError(f"{path}: Y has shape {Y.shape}, expected ({len(sensors)} "
                                 f"sensors, {N} postures)")
    R = None
    if "R" in data and Y is not None:
        R = float_array(data, "R", path=path, what=what)
        if R.shape != (Y.shape[0], Y.shape[0]):
            raise DimensionError(f"{path}: R has shape {R.shape}, expected {Y.shape[0]} x "
                                 f"{Y.shape[0]} for the sensors of Y")
    return GroundTruth(postures=X.T, dofs=dofs, ids=ids, readings=None if Y is None else Y.T,
                       sensors=sensors, R=R)


def read_evaluation_inputs(truth: str | Path, estimates: Sequence[tuple[str, str | Path]], /
                           ) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray,
                                      tuple[str, ...]]:
    """Read ``GT.npz`` and estimates CSVs and align their rows by ``id``.

    Estimates with an ``id`` column are matched to the ground truth's ``ids``: every
    file must hold the same set of ids, all present in the truth (a subset of the
    truth is fine, e.g. without the glove-calibration postures).  Files without ids
    must have one row per ground-truth posture, in its order.

    Returns
    -------
    X_true : ndarray, shape (N, n)
        Postures as **rows** [rad].
    estimates : dict name -> ndarray, shape (N, n)
        [rad], rows aligned with ``X_true``.
    ids : ndarray of str, shape (N,)
    dofs : tuple of str

    Raises
    ------
    DimensionError
        Unknown, duplicate or mismatching ids, or wrong row counts (named).
    """
    gt = read_ground_truth(truth)
    Xt = gt.postures
    gt_ids = [str(i) for i in gt.ids]
    pos = {i: k for k, i in enumerate(gt_ids)}
    if len(pos) != len(gt_ids):
        raise DimensionError(f"{truth}: duplicate ids in the ground truth")
    rows: np.ndarray | None = None
    out: dict[str, np.ndarray] = {}
    for name, path in estimates:
        if name in out:
            raise DimensionError(f"estimate name {name!r} given twice")
        e = read_estimates(path, dofs=gt.dofs)
        if e.ids is None:
            if e.X.shape[0] != len(gt_ids):
                raise DimensionError(f"{path}: {e.X.shape[0]} rows without ids, the ground "
                                     f"truth has {len(gt_ids)} postures")
            r, X = np.arange(len(gt_ids)), e.X
        else:
            ids = [str(i) for i in e.ids]
            unknown = [i for i in ids if i not in pos]
            if unknown:
                raise DimensionError(f"{path}: ids not in the ground truth: "
                                     f"{', '.join(unknown[:5])}")
            if len(set(ids)) != len(ids):
                raise DimensionError(f"{path}: duplicate ids")
            order = np.argsort([pos[i] for i in ids], kind="stable")
            r, X = np.array([pos[ids[k]] for k in order]), e.X[order]
        if rows is not None and not np.array_equal(rows, r):
            raise DimensionError(f"{path}: covers other postures than the first estimate "
                                 "file; estimate the same readings with every method")
        rows = r
        out[name] = X
    if rows is None:
        raise DimensionError("no estimates given")
    return Xt[rows], out, np.asarray(gt_ids)[rows], gt.dofs
