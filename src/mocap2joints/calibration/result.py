"""The result of a subject calibration and its JSON report (``calibration.json``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from mocap2joints.calibration import priors as PR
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
        offset_angle), ``unit, prior`` (``mean, sd``), ``nominal`` (the prior mean),
        ``fitted, sd`` (Laplace posterior), ``data_share`` (``1 - sd^2 / sd_prior^2``:
        0 = prior only, 1 = data only), ``identifiable`` (``data_share >= 0.5``),
        ``fixed`` (group switched off), ``bound`` (None, ``lower``/``upper``: within 2 sd
        or the flag margin of a bound, ``at lower``/``at upper``), ``reason``, plus
        kind-specific keys (length: ``joint, segment``; base: ``joint, axis``;
        marker_offset: ``marker, direction``, ``tied_to, fraction, placement_error``
        for along-bone coordinates, ``palm``; offset_angle: ``limits``).
    residuals_mm : ndarray (M,)
        RMS marker residual over the fitted frames [mm] (NaN: never measured).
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
    scale: float = 1.0
    zero_sd: np.ndarray | None = None
    frames_used: list[dict[str, Any]] = field(default_factory=list)
    frames_held: list[dict[str, Any]] = field(default_factory=list)
    frame_rms_mm: np.ndarray | None = None
    heldout_rms_mm: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    iterations: int = 0
    converged: bool = True
    rom_sources: tuple[str, ...] = ()
    reference_source: str = ""
    side: str = "right"

    @property
    def dof_names(self) -> tuple[str, ...]:
        """DoF order of :attr:`zero_offsets`."""
        return self.model.dof_names

    @property
    def not_identifiable(self) -> list[str]:
        """Parameters the markers barely determined (``data_share < 0.5``: near the prior)."""
        return [p["name"] for p in self.parameters if not p["identifiable"]]

    @property
    def flagged(self) -> list[str]:
        """Parameters and reference angles at or near a bound."""
        return [p["name"] for p in self.parameters if p.get("bound")]

    def summary(self) -> str:
        """Short human summary: hand scale, residuals, worst markers, flagged parameters."""
        names = self.model.marker_names
        order = [k for k in np.argsort(-np.nan_to_num(self.residuals_mm, nan=-1.0))
                 if np.isfinite(self.residuals_mm[k])][:3]
        worst = ", ".join(f"{names[k]} {self.residuals_mm[k]:.2f} mm" for k in order)
        ho = self.heldout_rms_mm.get("rms_mm") if self.heldout_rms_mm else None
        fit_rms = float(np.sqrt(np.nanmean(np.square(self.residuals_mm))))
        lines = [f"hand scale {self.scale:.3f} x nominal; {1 + len(self.frames_used)} frames "
                 f"(reference + {len(self.frames_used)} ROM), {self.side} hand, reference prior "
                 f"{self.config.reference}, marker sd {self.config.marker_sd_mm:g} mm",
                 f"residual RMS {fit_rms:.2f} mm (fitted frames)"
                 + (f", {ho:.2f} mm held out ({self.heldout_rms_mm['n_frames']} frames)"
                    if ho is not None and self.heldout_rms_mm.get("n_frames") else
                    f", {ho:.2f} mm predicted for each marker left out (no ROM trial)"
                    if ho is not None else ", no held-out frames (no ROM trial)"),
                 f"worst markers: {worst}",
                 "flagged (at/near a bound): " + (", ".join(
                     f"{p['name']} ({p['bound']})" for p in self.parameters if p.get("bound"))
                     or "none"),
                 f"weakly determined (near their prior): {len(self.not_identifiable)} of "
                 f"{len(self.parameters)} parameters"]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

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
            "reference_angles": {
                "dof_names": list(self.dof_names),
                "deg": {d: float(np.rad2deg(v))
                        for d, v in zip(self.dof_names, self.zero_offsets, strict=True)},
                "sd_deg": {d: float(np.rad2deg(v)) for d, v in zip(
                    self.dof_names, self.zero_sd if self.zero_sd is not None
                    else np.zeros(len(self.dof_names)), strict=True)},
                "prior": self.config.reference,
            },
            "hand_scale": float(self.scale),
            "side": self.side,
            "parameters": self.parameters,
            "flagged": self.flagged,
            "fixed": {p["name"]: p["reason"] for p in self.parameters if p["fixed"]},
            "not_identifiable": self.not_identifiable,
            "residuals_mm": res,
            "residual_rms_mm": _num(np.sqrt(np.mean(np.square(fit)))) if fit else None,
            "residual_max_mm": _num(np.max(fit)) if fit else None,
            "frames": {
                "reference": {"trial": self.reference_source, "t0_s": self.window[0],
                              "t1_s": self.window[1], "n_samples": self.n_frames},
                "rom_trials": list(self.rom_sources),
                "used": self.frames_used, "held_out": self.frames_held,
                "note": "ROM frames: trial = index into rom_trials, frame = sample index",
            },
            "frame_rms_mm": [_num(v) for v in (self.frame_rms_mm if self.frame_rms_mm
                                                 is not None else [])],
            "held_out": self.heldout_rms_mm,
            "warnings": list(self.warnings),
            "solver": {"iterations": int(self.iterations), "converged": bool(self.converged)},
            "n_fitted": sum(not p["fixed"] for p in self.parameters),
            "n_fixed": sum(p["fixed"] for p in self.parameters),
            "motion_sd_mm": {n: _num(v) for n, v in zip(names, self.motion_mm, strict=True)},
            "window_outliers": {n: int(c) for n, c in zip(names, self.outliers, strict=True) if c}
            if self.outliers is not None else {},
            "palm_rms_mm": _num(self.palm_rms_mm),
            "noise": {"sd_mm": _num(self.noise_sd_mm), "source": self.sd_source},
            "settings": {"calibration": asdict(self.config),
                         "priors": {"length_sd_rel": PR.LENGTH_SD_REL, "base_sd_m": PR.BASE_SD_M,
                                    "marker_sd_m": self.config.marker_sd_mm * 1e-3,
                                    "reference": self.config.reference,
                                    "natural_reference_deg": {
                                        k: list(v) for k, v in PR.NATURAL_REFERENCE_DEG.items()},
                                    "extended_sd_deg": PR.EXTENDED_SD_DEG,
                                    "length_bounds_rel": list(PR.LENGTH_BOUNDS)}},
        }


def _num(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None
