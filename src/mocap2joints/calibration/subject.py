"""A subject: a (calibrated) hand model plus the joint angles of its reference pose.

A calibrated subject folder holds three files, written atomically by
:func:`write_subject`:

``model.urdf``
    The subject's URDF (segment lengths and chain bases from calibration).
``markers.yaml``
    The marker set with the fitted offsets (:meth:`MarkerSet.to_yaml`).
``calibration.json``
    :meth:`CalibrationResult.report`: fitted parameters with sds and residuals,
    which parameters were fixed and why, settings, and ``zero_offsets`` in rad and
    deg.  The pipeline reports joint angles as ``q - zero_offsets`` [rad], so the
    subject's reference pose is zero.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mocap2joints.errors import CalibrationError
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.kinematics.markerset import load_markerset
from mocap2joints.kinematics.model import HandModel

if TYPE_CHECKING:
    from mocap2joints.calibration.result import CalibrationResult

__all__ = ["Subject", "load_subject", "write_subject", "MODEL_FILE", "MARKERS_FILE",
           "CALIBRATION_FILE"]

MODEL_FILE = "model.urdf"
MARKERS_FILE = "markers.yaml"
CALIBRATION_FILE = "calibration.json"


def _digest(model: HandModel, zero: np.ndarray, side: str = "right") -> str:
    h = hashlib.sha256(model.digest.encode())
    h.update(json.dumps([float(v) for v in zero]).encode())
    if side != "right":  # right-hand digests are those of earlier versions
        h.update(side.encode())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class Subject:
    """A hand model and the zero of its joint angles.

    Attributes
    ----------
    model : HandModel
        The subject's model.
    zero_offsets : ndarray (n_dof,)
        Joint angles at the reference pose [rad], model DoF order (zeros when not
        calibrated).  Output angles are ``q - zero_offsets``.
    name : str
        Subject name.
    path : Path or None
        Folder it was loaded from.
    digest : str
        SHA-256 of the model (URDF + marker set), the zero offsets and the side.
    side : {"right", "left"}
        A left hand's recordings are mirrored (``y -> -y``) before the right-handed
        model is applied (:mod:`mocap2joints.calibration.trials`).
    """

    model: HandModel
    zero_offsets: np.ndarray
    name: str = "subject"
    path: Path | None = None
    digest: str = ""
    side: str = "right"

    def __post_init__(self):
        z = np.asarray(self.zero_offsets, float).reshape(-1)
        if z.shape != (self.model.n_dof,):
            raise CalibrationError(f"subject {self.name}: {z.size} zero offsets for a model with "
                                   f"{self.model.n_dof} DoF")
        object.__setattr__(self, "zero_offsets", z)
        if self.side not in ("right", "left"):
            raise CalibrationError(f"subject {self.name}: side must be right or left, got "
                                   f"{self.side!r}")
        if not self.digest:
            object.__setattr__(self, "digest", _digest(self.model, z, self.side))

    @property
    def calibrated(self) -> bool:
        """True when the zero offsets come from a reference-pose calibration."""
        return self.path is not None or bool(np.any(self.zero_offsets != 0))

    @classmethod
    def from_model(cls, model: HandModel, *, name: str = "uncalibrated") -> Subject:
        """An uncalibrated subject: ``model`` with zero offsets 0."""
        return cls(model, np.zeros(model.n_dof), name=name)

    def relative(self, angles: np.ndarray) -> np.ndarray:
        """Angles (..., n_dof) [rad] relative to the reference pose: ``q - zero_offsets``."""
        return np.asarray(angles, float) - self.zero_offsets


def write_subject(result: CalibrationResult, out_dir, /, *, name: str | None = None) -> Path:
    """Write ``model.urdf``, ``markers.yaml`` and ``calibration.json`` into ``out_dir``.

    Parameters
    ----------
    result : CalibrationResult
        Output of :func:`~mocap2joints.calibration.fit.calibrate`.
    out_dir : str or Path
        Subject folder (created).
    name : str, optional
        Subject name stored in ``calibration.json`` (default: the folder name).

    Returns
    -------
    Path
        The folder.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rep = result.report()
    rep = {"subject": name or out.name, **rep,
           "files": {"model": MODEL_FILE, "markers": MARKERS_FILE}}
    atomic_write_text(out / MODEL_FILE, result.model.urdf_text)
    atomic_write_text(out / MARKERS_FILE, result.model.markerset.to_yaml())
    atomic_write_text(out / CALIBRATION_FILE, json.dumps(rep, indent=2, allow_nan=False) + "\n")
    return out


def load_subject(path, /) -> Subject:
    """Load a subject folder written by :func:`write_subject`.

    Raises
    ------
    CalibrationError
        A file is missing or ``calibration.json`` does not match the model's DoFs.
    ModelError, MarkerSetError
        The URDF or marker set is invalid.
    """
    folder = Path(path)
    files = {k: folder / k for k in (MODEL_FILE, MARKERS_FILE, CALIBRATION_FILE)}
    missing = [k for k, p in files.items() if not p.is_file()]
    if missing:
        raise CalibrationError(f"subject folder {folder} lacks {', '.join(missing)}; write it "
                               "with `mocap2joints calibrate` (calibration.write_subject)")
    ms = load_markerset(files[MARKERS_FILE])
    model = HandModel(files[MODEL_FILE].read_text(), ms, source=str(files[MODEL_FILE]))
    try:
        cal = json.loads(files[CALIBRATION_FILE].read_text())
        zero = cal["zero_offsets"]["rad"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise CalibrationError(f"{files[CALIBRATION_FILE]}: not a calibration file "
                               f"(expected zero_offsets.rad): {exc}") from None
    absent = [d for d in model.dof_names if d not in zero]
    if absent:
        raise CalibrationError(f"{files[CALIBRATION_FILE]}: zero_offsets lack DoFs "
                               f"{', '.join(absent)} of {files[MODEL_FILE]}")
    z = np.array([float(zero[d]) for d in model.dof_names])
    side = cal.get("side", "right")
    if side not in ("right", "left"):
        raise CalibrationError(f"{files[CALIBRATION_FILE]}: side must be right or left, got "
                               f"{side!r}")
    return Subject(model, z, name=str(cal.get("subject") or folder.name), path=folder, side=side)
