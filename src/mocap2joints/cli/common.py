"""Options shared by several subcommands, and turning them into library objects."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_model_options", "add_processing_options", "subject_from_args", "settings_from_args"]


def add_model_options(p: argparse.ArgumentParser, *, subject: bool = True) -> None:
    """``--subject DIR`` or ``--model URDF --markers MARKERSET``."""
    if subject:
        p.add_argument("--subject", metavar="SUBJECT_DIR",
                       help="calibrated subject folder (from `mocap2joints calibrate`)")
    p.add_argument("--model", metavar="URDF", help="hand URDF (default: the bundled 15-DoF hand)")
    p.add_argument("--markers", metavar="MARKERSET",
                   help="marker-set YAML (default: the bundled 19-marker set)")


def add_processing_options(p: argparse.ArgumentParser) -> None:
    """Gap, filter, palm and unit options."""
    p.add_argument("--input-units", metavar="UNIT",
                   help="length unit of the recording(s): m, cm, mm, um or in; needed when a file "
                   "does not state its unit, and overrides the file's when given (batch: for "
                   "trials whose manifest 'units' cell is blank)")
    p.add_argument("--no-filter", action="store_true", help="disable the moving-average pre-filter")
    p.add_argument("--filter", choices=("moving_average", "butterworth"), default="moving_average",
                   help="pre-filter kind (default: moving_average)")
    p.add_argument("--window", type=float, metavar="S", default=None,
                   help="moving-average window [s] (default 0.05, rounded to an odd sample count)")
    p.add_argument("--max-gap", type=float, metavar="S", default=None,
                   help="longest gap filled [s] (default 0.05; 0 disables)")
    p.add_argument("--palm", choices=("kabsch", "joint"), default=None,
                   help="palm pose: 'kabsch' (palm markers only) or 'joint' (estimated with the "
                   "fingers from all markers; default)")


def settings_from_args(args: argparse.Namespace):
    """Settings with the command-line overrides applied."""
    from dataclasses import replace

    from mocap2joints.config import Settings

    s = Settings()
    f = s.filter
    if getattr(args, "no_filter", False):
        f = replace(f, kind="none")
    else:
        if getattr(args, "filter", None):
            f = replace(f, kind=args.filter)
        if getattr(args, "window", None) is not None:
            f = replace(f, window_s=args.window)
    g = s.gaps if getattr(args, "max_gap", None) is None else replace(s.gaps, max_gap_s=args.max_gap)
    palm = s.palm if getattr(args, "palm", None) is None else replace(s.palm, method=args.palm)
    cal = s.calibration
    if getattr(args, "reference", None) is not None:
        cal = replace(cal, reference=args.reference)
    if getattr(args, "marker_sd_mm", None) is not None:
        cal = replace(cal, marker_sd_mm=args.marker_sd_mm)
    return replace(s, filter=f, gaps=g, palm=palm, calibration=cal)


def subject_from_args(args: argparse.Namespace):
    """A Subject from ``--subject`` or ``--model/--markers`` (uncalibrated)."""
    from mocap2joints.calibration.subject import Subject, load_subject
    from mocap2joints.errors import ConfigError
    from mocap2joints.kinematics.model import load_model

    if getattr(args, "subject", None):
        if args.model or args.markers:
            raise ConfigError("give either --subject or --model/--markers, not both")
        return load_subject(Path(args.subject))
    return Subject.from_model(load_model(args.model, args.markers))
