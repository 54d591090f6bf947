"""``mocap2joints calibrate``: a reference trial (+ ROM trials) -> a calibrated subject folder."""

from __future__ import annotations

import argparse

from mocap2joints.cli.common import add_input_format_option, add_keep_zeros_option, add_model_options

HELP = ("calibrate segment lengths, chain bases, marker offsets and the reference pose on a "
        "still reference window and optional range-of-motion trials")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``calibrate``."""
    p.add_argument("reference_trial", metavar="REFERENCE_TRIAL",
                   help="trial with the hand at rest (.c3d, .trc, .tsv, .csv); need not be "
                   "straight: its angles are estimated and become the zero of every output")
    p.add_argument("--rom", action="append", default=[], metavar="TRIAL",
                   help="range-of-motion trial (each finger flexes and spreads, the thumb "
                   "circles); repeatable; frames are chosen for diversity, some held out")
    p.add_argument("--window", metavar="START:END", default=None,
                   help="still window of the reference trial [s] (default: the stillest 1 s)")
    p.add_argument("--reference", choices=("natural", "extended"), default="natural",
                   help="prior of the reference-pose angles: a natural rest pose (default; thumb "
                   "MCP ~40 deg, finger MCPs ~17-20 deg, sd 12 deg) or the straight pose "
                   "(0 +- 5 deg)")
    p.add_argument("--marker-sd-mm", type=float, default=2.0, metavar="MM",
                   help="expected marker-placement error per coordinate [mm] (default 2; 0.3 "
                   "for markers placed where the marker set says)")
    p.add_argument("--side", choices=("right", "left"), default="right",
                   help="hand side (left: model and marker set mirrored; same DoF names and "
                   "signs as the right hand)")
    add_model_options(p, subject=False)
    p.add_argument("--input-units", metavar="UNIT",
                   help="length unit of the recordings when the files do not say")
    add_keep_zeros_option(p)
    add_input_format_option(p)
    p.add_argument("-o", "--output", required=True, metavar="SUBJECT_DIR",
                   help="subject folder to write (model.urdf, markers.yaml, calibration.json)")


def run(args: argparse.Namespace) -> int:
    """Read the trials, calibrate, write the subject folder, print a summary."""
    from dataclasses import replace

    from mocap2joints.calibration.fit import calibrate, write_subject
    from mocap2joints.calibration.trials import load_calibration_trial, parse_window
    from mocap2joints.config import Settings
    from mocap2joints.kinematics.model import load_model

    settings = Settings()
    settings = replace(settings, gaps=replace(settings.gaps, keep_zeros=args.keep_zeros))
    window = parse_window(args.window)
    config = replace(settings.calibration, reference=args.reference,
                     marker_sd_mm=args.marker_sd_mm)
    model = load_model(args.model, args.markers)

    def load(path):
        return load_calibration_trial(path, model, units=args.input_units,
                                      gaps=settings.gaps, side=args.side,
                                      fmt=args.input_format)

    ref = load(args.reference_trial)
    rom = [load(p) for p in args.rom]
    result = calibrate(model, ref, rom=rom, window=window, config=config)
    result = replace(result, side=args.side, reference_source=str(args.reference_trial),
                     rom_sources=tuple(str(p) for p in args.rom))
    write_subject(result, args.output)
    rep = result.report()

    def mm(v):
        return "n/a" if v is None else f"{v:.3f} mm"

    print(f"calibrated {args.reference_trial} -> {args.output}: finger-marker RMS residual "
          f"{mm(rep.get('residual_rms_mm'))}, palm registration RMS {mm(rep.get('palm_rms_mm'))}; "
          f"{rep.get('n_fitted', '?')} parameters fitted, {rep.get('n_fixed', '?')} held at their "
          f"prior (see {args.output}/calibration.json)")
    print(result.summary())
    return 0


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``calibrate``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    from pathlib import Path

    from mocap2joints.calibration.subject import CALIBRATION_FILE, MARKERS_FILE, MODEL_FILE

    out = Path(args.output)
    return ([args.reference_trial, *args.rom, args.model, args.markers],
            [out / MODEL_FILE, out / MARKERS_FILE, out / CALIBRATION_FILE])
