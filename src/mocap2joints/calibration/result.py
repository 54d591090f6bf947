"""The result of a reference-pose calibration and its JSON report (``calibration.json``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from mocap2joints.calibration.identifiability import IDENT_TOL
from mocap2joints.calibration.uncertainty import PRIOR_SD, SIGMA_DATA
from mocap2joints.config import CalibrationConfig
from mocap2joints.kinematics.model import HandModel

__all__ = ["CalibrationResult"]


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Result of :func:`calibrate`.

    Attributes
    ----------
    model : HandModel
        The calibrated model (new URDF lengths and bases, fitted marker offsets).
    zero_offsets : ndarray (n_dof,)
        Joint angles at the reference pose [rad], DoF order.  The pipeline outputs
        ``q - zero_offsets`` (the reference pose is zero).
    parameters : list of dict
        One entry per parameter: ``name, kind`` (length | base | marker_offset |
        offset_angle), ``unit, nominal, fitted, sd, identifiable, fixed, reason``
        and ``rel_residual`` (identifiability measure), plus kind-specific keys
        (length: ``joint, segment``; base: ``joint, axis``; marker_offset:
        ``marker, direction``).
    residuals_mm : ndarray (M,)
        Marker residual norms at the fit [mm] (palm markers: registration residual;
        NaN for markers not measured).
    window : tuple of float
        ``(t0, t1)`` of the averaged window [s].
    reference_markers : ndarray (M, 3)
        Averaged reference markers in the palm frame S_H [m] (NaN: not measured).
    motion_mm : ndarray (M,)
        Marker sd within the window [mm], after removing gross outliers.
    outliers : ndarray (M,) int
        Outlier samples ignored in the window, per marker (see
        :func:`~mocap2joints.calibration.windows.reject_outliers`).
    noise_sd_mm : float
        sd of an averaged marker coordinate used for the parameter sds [mm].
    sd_source : str
        ``"residual"`` (residual variance) or ``"window scatter"``.
    nominal_model : HandModel
        The model calibration started from.
    config : CalibrationConfig
        Settings used.
    """

    model: HandModel
    zero_offsets: np.ndarray
    parameters: list[dict[str, Any]]
    residuals_mm: np.ndarray
    window: tuple[float, float]
    reference_markers: np.ndarray
    motion_mm: np.ndarray
    noise_sd_mm: float
    sd_source: str
    nominal_model: HandModel
    config: CalibrationConfig = field(default_factory=CalibrationConfig)
    palm_rms_mm: float = float("nan")
    n_frames: int = 0
    outliers: np.ndarray | None = None

    @property
    def dof_names(self) -> tuple[str, ...]:
        """DoF order of :attr:`zero_offsets`."""
        return self.model.dof_names

    @property
    def not_identifiable(self) -> list[str]:
        """Names of the parameters found not identifiable (kept at the model's values)."""
        return [p["name"] for p in self.parameters if not p["identifiable"]]

    def report(self) -> dict[str, Any]:
        """JSON-ready summary (this is ``calibration.json``)."""
        names = self.model.marker_names
        res = {n: _num(v) for n, v in zip(names, self.residuals_mm, strict=True)}
        fit = [r for n, r in zip(names, self.residuals_mm, strict=True)
               if n not in self.model.markerset.palm and np.isfinite(r)]
        return {
            "format": "mocap2joints-calibration",
            "version": 1,
            "units": {"length": "m", "base": "m", "marker_offset": "m", "offset_angle": "rad",
                      "zero_offsets": "rad and deg (keys 'rad', 'deg')", "residuals": "mm",
                      "time": "s"},
            "model": {"nominal_source": self.nominal_model.source,
                      "nominal_digest": self.nominal_model.digest,
                      "calibrated_digest": self.model.digest},
            "window": {"t0_s": self.window[0], "t1_s": self.window[1], "n_frames": self.n_frames},
            "zero_offsets": {
                "dof_names": list(self.dof_names),
                "rad": {d: float(v) for d, v in zip(self.dof_names, self.zero_offsets, strict=True)},
                "deg": {d: float(np.rad2deg(v))
                        for d, v in zip(self.dof_names, self.zero_offsets, strict=True)},
                "note": "joint angles at the reference pose; pipeline output angles are "
                        "q - zero_offsets",
            },
            "parameters": self.parameters,
            "fixed": {p["name"]: p["reason"] for p in self.parameters if p["fixed"]},
            "not_identifiable": self.not_identifiable,
            "residuals_mm": res,
            "residual_rms_mm": _num(np.sqrt(np.mean(np.square(fit)))) if fit else None,
            "residual_max_mm": _num(np.max(fit)) if fit else None,
            "n_fitted": sum(not p["fixed"] and "tied_to" not in p for p in self.parameters),
            "n_fixed": sum(p["fixed"] and "tied_to" not in p for p in self.parameters),
            "motion_sd_mm": {n: _num(v) for n, v in zip(names, self.motion_mm, strict=True)},
            "window_outliers": {n: int(c) for n, c in zip(names, self.outliers, strict=True) if c}
            if self.outliers is not None else {},
            "palm_rms_mm": _num(self.palm_rms_mm),
            "noise": {"sd_mm": _num(self.noise_sd_mm), "source": self.sd_source},
            "settings": {"calibration": asdict(self.config), "identifiability_tol": dict(IDENT_TOL),
                         "sigma_data_m": SIGMA_DATA, "prior_sd": dict(PRIOR_SD),
                         "prior_sd_units": {"offset_angle": "rad", "length_rel": "1",
                                            "length_min": "m", "base": "m",
                                            "marker_offset": "m"}},
        }


def _num(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None
