"""``mocap2joints calibrate``: a reference trial -> a calibrated subject folder."""

from __future__ import annotations

import argparse

from mocap2joints.cli.common import add_input_format_option, add_keep_zeros_option, add_model_options

HELP = "calibrate segment lengths, marker offsets and zero angles on a reference trial"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``calibrate``."""
    p.add_argument("reference", metavar="REFERENCE_TRIAL",
                   help="static trial, fingers extended (.c3d, .trc, .tsv, .csv)")
    add_model_options(p, subject=False)
    p.add_argument("--input-units", metavar="UNIT",
                   help="length unit of the recording when the file does not say")
    add_keep_zeros_option(p)
    add_input_format_option(p)
    p.add_argument("-o", "--output", required=True, metavar="SUBJECT_DIR",
                   help="subject folder to write (model.urdf, markers.yaml, calibration.json)")


def run(args: argparse.Namespace) -> int:
    """Read, match labels, fill short gaps, calibrate, write the subject folder."""
    from dataclasses import replace

    from mocap2joints.calibration.fit import calibrate, write_subject
    from mocap2joints.config import Settings
    from mocap2joints.io import read_markers
    from mocap2joints.kinematics.markerset import match_labels
    from mocap2joints.kinematics.model import load_model
    from mocap2joints.preprocess.gaps import fill_gaps
    from mocap2joints.preprocess.plausibility import check_scale

    settings = Settings()
    settings = replace(settings, gaps=replace(settings.gaps, keep_zeros=args.keep_zeros))
    model = load_model(args.model, args.markers)
    traj = read_markers(args.reference, units=args.input_units,
                        keep_zeros=settings.gaps.keep_zeros, fmt=args.input_format)
    matched, _extras = match_labels(model.markerset, traj)
    ms = model.markerset
    check_scale(matched, ms.palm, ms.offsets[ms.palm_indices])
    matched, _ = fill_gaps(matched, config=settings.gaps)
    result = calibrate(model, matched, config=settings.calibration)
    write_subject(result, args.output)
    rep = result.report()

    def mm(v):
        return "n/a" if v is None else f"{v:.3f} mm"

    print(f"calibrated {args.reference} -> {args.output}: finger-marker RMS residual "
          f"{mm(rep.get('residual_rms_mm'))}, palm registration RMS {mm(rep.get('palm_rms_mm'))}; "
          f"{rep.get('n_fitted', '?')} parameters fitted, {rep.get('n_fixed', '?')} kept at model "
          f"values (see {args.output}/calibration.json)")
    return 0


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``calibrate``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    from pathlib import Path

    from mocap2joints.calibration.subject import CALIBRATION_FILE, MARKERS_FILE, MODEL_FILE

    out = Path(args.output)
    return ([args.reference, args.model, args.markers],
            [out / MODEL_FILE, out / MARKERS_FILE, out / CALIBRATION_FILE])
