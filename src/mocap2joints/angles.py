"""Joint-angle tables: a plain container, no I/O and no solvers."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mocap2joints.errors import DimensionError

__all__ = ["JointAngleTable"]


@dataclass(frozen=True, eq=False)
class JointAngleTable:
    """Joint angles of one trial, one row per frame.

    Parameters
    ----------
    angles : ndarray, shape (T, n_dof)
        Joint angles [rad], relative to the subject's reference pose when the model
        was calibrated (see ``meta["zero"]``).  ``NaN`` where a DoF could not be
        determined in that frame (never an invented value).
    dof_names : tuple of str
        Column names (URDF joint names; canonical order for the bundled model).
    time : ndarray, shape (T,)
        Sample times [s].
    quality : dict of str -> ndarray, shape (T,)
        Per-frame diagnostics, e.g. ``rms_mm``, ``max_mm`` (marker residuals [mm]),
        ``converged`` (bool), ``filled`` (number of filled marker samples used),
        ``worst_marker`` (index), ``iterations``.
    meta : dict
        Units, model and marker-set identity, settings, provenance.
    """

    angles: np.ndarray
    dof_names: tuple[str, ...]
    time: np.ndarray
    quality: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        a = np.asarray(self.angles, dtype=float)
        if a.ndim != 2 or a.shape[1] != len(self.dof_names):
            raise DimensionError(
                f"angles shape {a.shape} does not match {len(self.dof_names)} DoF names"
            )
        t = np.asarray(self.time, dtype=float)
        if t.shape != (a.shape[0],):
            raise DimensionError(f"time has shape {t.shape}, expected ({a.shape[0]},)")
        q = {}
        for k, v in self.quality.items():
            v = np.asarray(v)
            if v.shape[:1] != (a.shape[0],):
                raise DimensionError(f"quality column {k!r} has {v.shape[0]} rows, expected {a.shape[0]}")
            q[k] = v
        object.__setattr__(self, "angles", a)
        object.__setattr__(self, "dof_names", tuple(self.dof_names))
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "quality", q)
        object.__setattr__(self, "meta", dict(self.meta))

    @property
    def n_frames(self) -> int:
        """Number of rows T."""
        return self.angles.shape[0]

    def column(self, dof: str) -> np.ndarray:
        """Angles [rad] of one DoF."""
        try:
            return self.angles[:, self.dof_names.index(dof)]
        except ValueError:
            raise DimensionError(
                f"no DoF {dof!r} (have: {', '.join(self.dof_names)})"
            ) from None

    def replace(self, **changes) -> JointAngleTable:
        """A copy with some fields replaced."""
        return replace(self, **changes)
