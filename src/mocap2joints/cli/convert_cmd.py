"""``mocap2joints convert``: one marker recording -> a joint-angle table."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from mocap2joints.cli.common import (
    add_input_format_option,
    add_model_options,
    add_posterior_options,
    add_processing_options,
    settings_from_args,
    subject_from_args,
)

HELP = "convert one marker recording to joint angles (CSV, Parquet or OpenSim .mot)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``convert``."""
    p.add_argument("trial", metavar="TRIAL",
                   help="marker file (.c3d, .trc, .tsv, .csv: wide, Motive or Nexus)")
    add_model_options(p)
    add_processing_options(p)
    add_input_format_option(p)
    add_posterior_options(p)
    p.add_argument("--units", choices=("deg", "rad"), default="deg",
                   help="angle units of the output table (default deg; .mot is always deg)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output table: OUT.csv, OUT.parquet or OUT.mot")
    p.add_argument("--no-plots", action="store_true", help="do not write the residual PNG")
    p.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                   help="worker processes solving blocks of a long trial in parallel (default 1; "
                   "0 = in this process, as for batch); the angles equal the one-process "
                   "result within the solver's tolerance (trials shorter than two blocks of 1000 "
                   "frames run in one process)")


def outputs_for(out: Path) -> tuple[Path, Path]:
    """The JSON summary and residual PNG written beside ``out``."""
    return out.with_suffix(".summary.json"), out.with_suffix(".residuals.png")


def run(args: argparse.Namespace) -> int:
    """Convert, then write the table, its JSON summary and the residual plot."""
    from mocap2joints.errors import ConfigError
    from mocap2joints.io.atomic import atomic_write_text
    from mocap2joints.io.files import json_default
    from mocap2joints.io.tables import write_angle_table
    from mocap2joints.pipeline import process_trial

    out = Path(args.output)
    if args.jobs < 0:
        raise ConfigError(f"--jobs must be >= 0 (0 or 1 = this process, N = N worker "
                          f"processes), got {args.jobs}")
    if out.suffix.lower() not in (".csv", ".parquet", ".mot"):
        raise ConfigError(f"output {out}: unknown table format {out.suffix!r} "
                          "(use .csv, .parquet or .mot)")
    if out.suffix.lower() == ".mot" and args.units == "rad":
        raise ConfigError("--units rad is not possible for .mot: OpenSim motion files are degrees")
    subject = subject_from_args(args)
    settings = settings_from_args(args)
    quiet = _DropRecord("uncalibrated_prior")  # said once below, with the uncalibrated warning
    logging.getLogger("mocap2joints.pipeline").addFilter(quiet)
    try:
        result = process_trial(args.trial, subject, settings=settings,
                               input_units=args.input_units, fmt=args.input_format,
                               jobs=args.jobs)
    finally:
        logging.getLogger("mocap2joints.pipeline").removeFilter(quiet)
    write_angle_table(out, result.table, units=args.units)
    summary_path, png = outputs_for(out)
    summary = {"trial": str(args.trial), "output": str(out), "angle_units": args.units,
               **result.summary}
    atomic_write_text(summary_path, json.dumps(summary, indent=2, default=json_default) + "\n")
    if not args.no_plots:
        from mocap2joints.evaluation.plots import plot_residuals

        plot_residuals(result.table, png, title=f"{Path(args.trial).name}: marker residuals")
    s = result.summary
    r = s["residual_rms_mm"]
    # once, and only with a result (an error stays one line)
    if subject is not None and not subject.calibrated:
        print("mocap2joints convert: warning: no --subject: the model is uncalibrated (nominal "
              "segment lengths and marker offsets; angles are model angles, not relative to a "
              "reference pose" + ("; --prior's angles should be relative to one" if args.prior
                                  else "") + "); run `mocap2joints calibrate` on a reference "
              "trial first", file=sys.stderr)
    print(f"{args.trial}: {s['frames']} frames, {s['converged_pct']:.1f}% converged, "
          f"RMS residual p50 {_mm(r['p50'])} mm / p95 {_mm(r['p95'])} mm, "
          f"{s['gaps_filled_samples']} marker samples filled, "
          f"{(s.get('lost_samples') or {}).get('total', 0)} lost (0,0,0, out of range or flagged invalid)"
          + (f", {s['posterior']['prior_filled_dof_frames']} DoF-frames from the prior"
             if "prior_filled_dof_frames" in s.get("posterior", {}) else "")
          + f", quality {s.get('status', 'ok')} -> {out}")
    if s.get("status", "ok") != "ok":
        print(f"mocap2joints convert: warning: {args.trial} is {s['status']}: "
              f"{'; '.join(s['quality']['reasons'])}", file=sys.stderr)
    if s.get("at_limit_dofs"):
        held = ", ".join(f"{d} {p:.1f} %" for d, p in s["at_limit_dofs"].items())
        print(f"mocap2joints convert: warning: DoFs held at a joint limit (share of frames): "
              f"{held}", file=sys.stderr)
    return 0


class _DropRecord(logging.Filter):
    """Drops log records carrying the attribute ``key`` (a warning the CLI words itself)."""

    def __init__(self, key: str):
        super().__init__()
        self.key = key

    def filter(self, record: logging.LogRecord) -> bool:  # noqa: D102
        return not getattr(record, self.key, False)


def _mm(v: float | None) -> str:
    """A residual [mm] with two decimals; ``nan`` only when absent (``None``), not for 0.0."""
    return f"{float('nan') if v is None else v:.2f}"


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``convert``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    out = Path(args.output)
    summary, png = outputs_for(out)
    return ([args.trial, args.model, args.markers, args.subject],
            [out, summary, *([] if args.no_plots else [png])])
