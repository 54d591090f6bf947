"""mocap2joints: optical hand motion capture -> joint angles, synergy priors, MVE.

The public API, by stage of the data flow (see the README's architecture section)::

    read_markers -> MarkerTrajectories -> fill_gaps / register_palm / smooth
      -> calibrate (Subject) -> solve_ik -> JointAngleTable -> static_posture
      -> run_batch -> fit_prior / build_ground_truth
      -> MVE, Pinv, PdfMax, Conditional -> evaluate_methods -> run_demo

Names are imported lazily on first use, so ``import mocap2joints`` (and the CLI's
``--help``) does not load Pinocchio, numba or matplotlib.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_MODULES: dict[str, tuple[str, ...]] = {
    "errors": (
        "Mocap2JointsError", "ConfigError", "ModelError", "MarkerSetError", "FileFormatError", "UnitsError",
        "MissingMarkersError", "CalibrationError", "IKError", "DatasetError", "EstimatorError",
        "NotFittedError", "StaticPostureError", "DimensionError",
    ),
    "conventions": ("DOF_NAMES",),
    "config": (
        "Settings", "PalmConfig", "GapConfig", "FilterConfig", "CalibrationConfig", "IKConfig",
        "StaticConfig", "PriorConfig", "EvaluationConfig", "PosteriorConfig",
    ),
    "trajectories": ("MarkerTrajectories",),
    "angles": ("JointAngleTable",),
    "kinematics.markerset": ("MarkerSet", "load_markerset", "match_labels"),
    "kinematics.model": ("HandModel", "load_model"),
    "kinematics.handparams": ("load_hand_params", "hand_params_to_urdf"),
    "io": ("read_markers", "write_markers", "read_angle_table", "write_angle_table"),
    "preprocess.frames": ("register_palm",),
    "preprocess.gaps": ("fill_gaps",),
    "preprocess.filtering": ("smooth", "moving_average"),
    "calibration.fit": ("calibrate", "write_subject"),
    "calibration.subject": ("Subject", "load_subject"),
    "ik.solver": ("solve_ik", "IKResult"),
    "ik.posterior": ("conditional_fill",),
    "pipeline": ("process_trial", "process_markers", "TrialResult"),
    "statics": ("static_posture",),
    "dataset.manifest": ("load_dataset",),
    "dataset.batch": ("run_batch",),
    "dataset.groundtruth": ("build_ground_truth",),
    "synergy.priors": ("Prior", "fit_prior", "save_prior", "load_prior"),
    "synergy.glove": ("selection_matrix", "calibrate_glove", "estimate_noise_covariance"),
    "synergy.estimators": ("Pinv", "PdfMax", "Conditional", "MVE", "make_estimator"),
    "synergy.design": ("design_glove", "GloveDesign"),
    "evaluation.statistics": ("evaluate_methods", "compare", "compare_paired", "bootstrap_ci"),
    "synth": ("synthesize", "write_dataset"),
    "demo": ("run_demo",),
}
_EXPORTS: dict[str, str] = {name: module for module, names in _MODULES.items() for name in names}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mocap2joints' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
