"""``mocap2joints view``: one trial -> a self-contained interactive HTML page."""

from __future__ import annotations

import argparse
from pathlib import Path

from mocap2joints.cli.common import (
    add_model_options,
    add_processing_options,
    settings_from_args,
    subject_from_args,
)

HELP = "write an interactive 3D view of one trial (markers, fitted hand, angles) as one HTML file"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``view``."""
    p.add_argument("trial", metavar="TRIAL", help="marker file (.c3d, .trc, .tsv, .csv)")
    add_model_options(p)
    add_processing_options(p)
    p.add_argument("--angles", metavar="ANGLES",
                   help="angle table of this trial written by `convert` (.csv, .parquet, .mot); "
                   "default: solve the trial here with the same settings as convert")
    p.add_argument("--fps", type=float, default=30.0, metavar="N",
                   help="frames per second shown (the trial is decimated to it; default 30)")
    p.add_argument("-o", "--output", required=True, metavar="VIEW.html", help="output page")


def run(args: argparse.Namespace) -> int:
    """Check the options, build the view, write the page atomically."""
    from mocap2joints.errors import ConfigError
    from mocap2joints.evaluation.view import build_view, plotly_available, write_view_html

    out = Path(args.output)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"output {out}: the view is an HTML page; name it VIEW.html")
    if not (args.fps > 0 and args.fps < float("inf")):
        raise ConfigError(f"--fps {args.fps:g}: give a positive number of frames per second")
    if not plotly_available():
        raise ConfigError("view needs plotly, which is not installed: "
                          "pip install 'mocap2joints[viz]'")
    subject = subject_from_args(args)
    settings = settings_from_args(args)
    table = None
    if args.angles:
        from mocap2joints.io.tables import read_angle_table

        table = read_angle_table(args.angles)
    view = build_view(args.trial, subject, settings=settings, input_units=args.input_units,
                      angles=table, angles_source=args.angles, fps=args.fps)
    size = write_view_html(view, out)
    s = view.info["summary"]
    conv = s.get("converged_pct")
    print(f"{args.trial}: {view.info['trial_frames']} frames, {view.n_frames} shown at "
          f"{args.fps:g} fps" + (f", {conv:.1f}% converged" if conv is not None else "")
          + f" -> {out} ({size / 1e6:.1f} MB)")
    return 0


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``view``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    return ([args.trial, args.angles, args.model, args.markers, args.subject], [args.output])
