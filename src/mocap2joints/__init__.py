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

_EXPORTS: dict[str, str] = {
    # errors
    "Mocap2JointsError": "errors", "ConfigError": "errors", "ModelError": "errors",
    "MarkerSetError": "errors", "FileFormatError": "errors", "UnitsError": "errors",
    "MissingMarkersError": "errors", "CalibrationError": "errors", "IKError": "errors",
    "DatasetError": "errors", "EstimatorError": "errors", "DimensionError": "errors",
    # conventions and settings
    "DOF_NAMES": "conventions", "Settings": "config", "PalmConfig": "config",
    "GapConfig": "config", "FilterConfig": "config", "CalibrationConfig": "config",
    "IKConfig": "config", "StaticConfig": "config", "PriorConfig": "config",
    "EvaluationConfig": "config",
    # containers, model, marker sets
    "MarkerTrajectories": "trajectories", "JointAngleTable": "angles",
    "MarkerSet": "markerset", "load_markerset": "markerset", "match_labels": "markerset",
    "HandModel": "model", "load_model": "model",
    "load_hand_params": "handparams", "hand_params_to_urdf": "handparams",
    # I/O
    "read_markers": "io", "write_markers": "io", "read_angle_table": "io",
    "write_angle_table": "io",
    # processing
    "register_palm": "frames", "fill_gaps": "gaps", "smooth": "filtering",
    "moving_average": "filtering", "calibrate": "calibration", "write_subject": "calibration",
    "Subject": "subject", "load_subject": "subject", "solve_ik": "ik", "IKResult": "ik",
    "process_trial": "pipeline", "process_markers": "pipeline", "TrialResult": "pipeline",
    "static_posture": "statics",
    # datasets
    "load_dataset": "dataset", "run_batch": "batch", "build_ground_truth": "groundtruth",
    # priors, gloves, estimators, evaluation
    "Prior": "priors", "fit_prior": "priors", "save_prior": "priors", "load_prior": "priors",
    "selection_matrix": "glove", "calibrate_glove": "glove",
    "estimate_noise_covariance": "glove",
    "Pinv": "estimators", "PdfMax": "estimators", "Conditional": "estimators",
    "MVE": "estimators", "make_estimator": "estimators",
    "evaluate_methods": "evaluation", "compare": "evaluation",
    # synthetic data and the demo
    "synthesize": "synth", "write_dataset": "synth", "run_demo": "demo",
}  # fmt: skip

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
