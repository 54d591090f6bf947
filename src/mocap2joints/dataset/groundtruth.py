"""Ground truth for glove calibration and evaluation, from a batch output folder.

Inputs (written by :func:`mocap2joints.dataset.batch.run_batch`)::

    OUT/validation_postures.csv   static postures [deg] (columns trial, ..., one per DoF)
    OUT/glove_static.csv          optional: trial, one column per sensor [reading units]
    OUT/glove_noise.csv           optional: pooled noise covariance R [reading units^2]

Output: ``GT.npz`` (no pickles; the file keeps the paper's orientation, the Python
API holds rows: :attr:`GroundTruthSet.postures` is ``X.T``) with

* ``X`` (n, N) [rad]: one validation posture per *column* (the paper's ``X_g``),
  rows in the order of ``dofs``: the canonical ``TR TA TM TI IA IM IP MM MP RA RM RP
  LA LM LP`` for the canonical hand, a custom model's joints in the table's order;
* ``dofs`` (n,), ``ids`` (N,): DoF names and the trial id of each column;
* ``Y`` (m, N) and ``sensors`` (m,) when ``glove_static.csv`` exists: the glove
  reading of the same trial in the same column as ``X``;
* ``R`` (m, m) when ``glove_noise.csv`` exists (same sensor order as ``Y``);

and a JSON sidecar (``GT.json``) with units, shapes, ids, the excluded postures and
the provenance (SHA-256 of the inputs, the batch's settings digest and version).

Pairing policy: when glove readings exist, ``X`` and ``Y`` hold only the trials that
have *both* a finite posture and a finite glove reading; the others are excluded and
reported (``excluded`` in the sidecar, a log warning, the CLI output).  With
``strict=True`` any exclusion is an error instead.  Without glove readings, postures
with a NaN DoF are excluded the same way.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints import __version__
from mocap2joints.deprecation import ColumnAliases, legacy_rows
from mocap2joints.errors import DatasetError, FileFormatError
from mocap2joints.io.files import sha256_file

__all__ = ["GroundTruthSet", "build_ground_truth", "write_ground_truth_files"]

log = logging.getLogger(__name__)

#: Deprecated column-oriented arguments of :class:`GroundTruthSet` -> row-oriented ones.
_COLUMN_ALIASES = {"X": "postures", "Y": "readings"}


@dataclass(frozen=True, eq=False, init=False)
class GroundTruthSet(ColumnAliases):
    """Paired ground truth (see the module docstring), one posture per row.

    Construct with keywords (``postures=``, ``readings=``, ...).  The
    column-oriented ``X=`` / ``Y=`` keywords (and positional arguments, which follow
    the old order ``X, dofs, ids, Y, sensors, R, excluded, meta``) are deprecated:
    they transpose and emit a :class:`DeprecationWarning`.

    Attributes
    ----------
    postures : ndarray, shape (N, n)
        Postures [rad], one per row.
    dofs : tuple of str
        Column names of ``postures``.
    ids : tuple of str
        Trial id of each row.
    readings : ndarray, shape (N, m), or None
        Glove readings [reading units], row ``i`` paired with ``postures[i]``.
    sensors : tuple of str or None
    R : ndarray, shape (m, m), or None
        Glove noise covariance [reading units^2].
    excluded : tuple of (str, str)
        ``(trial, reason)`` of every validation posture left out.
    meta : dict
        Units and provenance (the JSON sidecar; its shapes are those of the file,
        one posture per column).
    X, Y : ndarray, shape (n, N) and (m, N)
        Deprecated: ``postures.T`` and ``readings.T``.
    """

    postures: np.ndarray
    dofs: tuple[str, ...]
    ids: tuple[str, ...]
    readings: np.ndarray | None = None
    sensors: tuple[str, ...] | None = None
    R: np.ndarray | None = None
    excluded: tuple[tuple[str, str], ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def __init__(self, *args, postures=None, dofs: Sequence[str] | None = None,
                 ids: Sequence[str] | None = None, readings=None,
                 sensors: Sequence[str] | None = None, R=None,
                 excluded: Sequence[tuple[str, str]] | None = None,
                 meta: dict[str, Any] | None = None, X=None, Y=None) -> None:
        kw = legacy_rows("GroundTruthSet", args,
                         ("X", "dofs", "ids", "Y", "sensors", "R", "excluded", "meta"),
                         {"postures": postures, "dofs": dofs, "ids": ids, "readings": readings,
                          "sensors": sensors, "R": R, "excluded": excluded, "meta": meta,
                          "X": X, "Y": Y}, _COLUMN_ALIASES)
        if kw["postures"] is None or kw["dofs"] is None or kw["ids"] is None:
            raise TypeError("GroundTruthSet() needs postures= (N, n), dofs= and ids=")
        s = kw["sensors"]
        for name, value in (("postures", kw["postures"]), ("dofs", tuple(kw["dofs"])),
                            ("ids", tuple(kw["ids"])), ("readings", kw["readings"]),
                            ("sensors", None if s is None else tuple(s)), ("R", kw["R"]),
                            ("excluded", tuple(kw["excluded"] or ())),
                            ("meta", {} if kw["meta"] is None else kw["meta"])):
            object.__setattr__(self, name, value)


def build_ground_truth(batch_dir: str | Path, /, *, dofs: tuple[str, ...] | None = None,
                       strict: bool = False) -> GroundTruthSet:
    """Read a batch output folder and pair validation postures with glove readings.

    Parameters
    ----------
    batch_dir : path
        Output folder of ``mocap2joints batch``.
    dofs : tuple of str
        Column order of ``postures`` (default: the DoF columns of
        ``validation_postures.csv``, canonical order for the 15 canonical DoFs).
    strict : bool
        Raise instead of excluding postures without a (finite) glove reading.

    Returns
    -------
    GroundTruthSet

    Raises
    ------
    DatasetError
        No validation postures, or (``strict``) unpaired postures.
    FileFormatError, DimensionError
        Malformed tables (file, line and column named).
    """
    from mocap2joints.io.glove import read_R

    root = Path(batch_dir)
    vpath = root / "validation_postures.csv"
    X, ids, dofs = _read_validation(vpath, dofs)
    excluded: list[tuple[str, str]] = []
    keep = _finite_postures(X, ids, dofs, excluded)
    gpath, npath = root / "glove_static.csv", root / "glove_noise.csv"
    Y = sensors = R = None
    glove_units = None
    if gpath.is_file():
        keep, Y, sensors, glove_units = _pair_readings(gpath, ids, keep, excluded)
        if npath.is_file():
            R, _ = read_R(npath, sensors=sensors)
    _report_excluded(vpath, excluded, strict=strict, n_kept=len(keep))
    X = X[:, keep]
    out_ids = tuple(ids[j] for j in keep)
    meta = _sidecar(root, X=X, Y=Y, R=R, dofs=dofs, sensors=sensors, ids=out_ids,
                    excluded=excluded, glove_units=glove_units)
    # X, Y hold one posture per column (as the file); the Python API holds rows
    return GroundTruthSet(postures=X.T, dofs=tuple(dofs), ids=out_ids,
                          readings=None if Y is None else Y.T, sensors=sensors, R=R,
                          excluded=tuple(excluded), meta=meta)


def _read_validation(vpath: Path, dofs: tuple[str, ...] | None
                     ) -> tuple[np.ndarray, list[str], tuple[str, ...]]:
    """Validation postures, one per column [rad], their trial ids and DoF names."""
    from mocap2joints.io.postures import read_postures

    if not vpath.is_file():
        raise DatasetError(f"{vpath} not found: run `mocap2joints batch` on a dataset with "
                           "validation trials first")
    rows_X, vids, vmeta = read_postures(vpath, dofs=dofs)
    if vids is None:
        raise FileFormatError("no 'trial' column", path=vpath)
    ids = [str(v) for v in vids]
    if not ids:
        raise DatasetError(f"{vpath}: no validation postures (did every validation trial fail? "
                           "see summary.csv)")
    return rows_X.T, ids, tuple(vmeta["dofs"])


def _finite_postures(X: np.ndarray, ids: Sequence[str], dofs: Sequence[str],
                     excluded: list[tuple[str, str]]) -> list[int]:
    """Columns of ``X`` without a NaN DoF; the others are appended to ``excluded``."""
    keep = []
    for j, tid in enumerate(ids):
        bad = [d for d, v in zip(dofs, X[:, j], strict=True) if not np.isfinite(v)]
        if bad:
            excluded.append((tid, f"posture has no value for {', '.join(bad)}"))
        else:
            keep.append(j)
    return keep


def _pair_readings(gpath: Path, ids: Sequence[str], keep: list[int],
                   excluded: list[tuple[str, str]]):
    """Pair the kept postures with ``glove_static.csv``.

    Returns the postures still kept, ``Y`` (m, N) with one reading per column in
    that order, the sensor names and the readings' units; unpaired postures are
    appended to ``excluded``.
    """
    from mocap2joints.io.commentcsv import read_comment_table

    gt = read_comment_table(gpath)
    if not gt.header or gt.header[0] != "trial":
        raise FileFormatError("first column must be 'trial'", path=gpath, line=1)
    sensors = tuple(gt.header[1:])
    glove_units = gt.meta.get("units", "reading units")
    G = np.column_stack([gt.column(s, allow_nan=True) for s in sensors]) if gt.rows else \
        np.zeros((0, len(sensors)))
    rows = {str(t): G[i] for i, t in enumerate(gt.text_column("trial"))}
    paired = []
    for j in keep:
        y = rows.get(ids[j])
        if y is None:
            excluded.append((ids[j], "no glove reading (no glove file in the manifest, or "
                                     "its glove file failed)"))
        elif not np.all(np.isfinite(y)):
            excluded.append((ids[j], "glove reading has missing sensors"))
        else:
            paired.append(j)
    Y = np.column_stack([rows[ids[j]] for j in paired]) if paired else \
        np.zeros((len(sensors), 0))
    return paired, Y, sensors, glove_units


def _report_excluded(vpath: Path, excluded: Sequence[tuple[str, str]], *, strict: bool,
                     n_kept: int) -> None:
    """Log the excluded postures (``strict``: raise); raise when none is left."""
    if excluded:
        msg = "; ".join(f"{t}: {r}" for t, r in excluded)
        if strict:
            raise DatasetError(f"{vpath}: {len(excluded)} validation posture(s) cannot be "
                               f"paired: {msg}", problems=tuple(f"{t}: {r}" for t, r in excluded))
        log.warning("ground truth: excluded %d posture(s): %s", len(excluded), msg)
    if not n_kept:
        raise DatasetError(f"{vpath}: no usable validation posture left after pairing "
                           f"({len(excluded)} excluded)")


def _sidecar(root: Path, *, X, Y, R, dofs, sensors, ids, excluded, glove_units
             ) -> dict[str, Any]:
    """The JSON sidecar: units, the file's shapes (one posture per column), provenance."""
    vpath, gpath, npath = (root / "validation_postures.csv", root / "glove_static.csv",
                           root / "glove_noise.csv")
    run = {}
    try:
        run = json.loads((root / "run.json").read_text())
    except (OSError, ValueError):
        pass
    return {
        "units": {"X": "rad", "Y": glove_units, "R": None if R is None else f"({glove_units})^2"},
        "orientation": "one posture per column: X (n_dof, N), Y (m, N)",
        "dofs": list(dofs), "sensors": None if sensors is None else list(sensors),
        "ids": list(ids), "n": len(ids),
        "shapes": {"X": list(X.shape), "Y": None if Y is None else list(Y.shape),
                   "R": None if R is None else list(R.shape)},
        "excluded": [{"trial": t, "reason": r} for t, r in excluded],
        "pairing": "X and Y hold the trials with both a finite posture and a finite glove "
                   "reading, same column order" if Y is not None else "postures only",
        "provenance": {
            "batch_dir": str(root.resolve()),
            "validation_postures_sha256": sha256_file(vpath),
            "glove_static_sha256": sha256_file(gpath if gpath.is_file() else None),
            "glove_noise_sha256": sha256_file(npath if npath.is_file() else None),
            "batch_version": run.get("version"), "batch_settings_digest": run.get("settings_digest"),
            "mocap2joints": __version__,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
        },
    }


def write_ground_truth_files(gt: GroundTruthSet, path: str | Path, /) -> tuple[Path, Path]:
    """Write ``GT.npz`` and its JSON sidecar (``GT.json``) atomically.

    Returns
    -------
    (Path, Path)
        The ``.npz`` and ``.json`` paths.
    """
    from mocap2joints.io.atomic import atomic_write_text
    from mocap2joints.io.postures import GroundTruth, write_ground_truth

    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    write_ground_truth(path, GroundTruth(postures=gt.postures, dofs=gt.dofs,
                                         ids=np.array(gt.ids, dtype=np.str_),
                                         readings=gt.readings, sensors=gt.sensors, R=gt.R))
    side = path.with_suffix(".json")
    atomic_write_text(side, json.dumps({**gt.meta, "npz": path.name}, indent=2) + "\n")
    return path, side
