"""``mocap2joints batch``: convert a whole dataset (parallel, resumable)."""

from __future__ import annotations

import argparse
import sys

from mocap2joints.cli.common import (
    add_posterior_options,
    add_processing_options,
    settings_from_args,
)

HELP = "convert a dataset (manifest.csv/.yaml): calibrate subjects, convert every trial in parallel"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``batch``."""
    p.add_argument("dataset", metavar="DATASET_DIR",
                   help="folder with manifest.csv or manifest.yaml (columns subject,trial,file,role,"
                   "object,glove,markerset,model,units,window; see the README)")
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR",
                   help="output folder (re-using it resumes: unchanged trials are skipped)")
    p.add_argument("--jobs", "-j", type=int, default=None, metavar="N",
                   help="local worker processes (default: all cores; 0 = run in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="submit to an existing Dask cluster, e.g. tcp://10.0.0.5:8786 (needs "
                   "pip install mocap2joints[dask]; workers must see the same paths)")
    p.add_argument("--force", action="store_true",
                   help="redo every subject and trial even when unchanged")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="longest one subject or trial may take in a local worker [s] (default "
                   "1800; 0 = no limit); a task over it fails alone and its worker is killed")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no progress bar (there is one only when stderr is a terminal)")
    p.add_argument("--accept-poor", action="store_true",
                   help="keep trials of quality 'poor' (few converged frames, large residuals) in "
                   "postures.csv, validation_postures.csv and the glove tables (default: left "
                   "out and listed)")
    # convert's --input-units/--filter/--window/--max-gap/--no-filter/--palm
    add_processing_options(p)
    add_posterior_options(p)
    p.add_argument("--reference", choices=("natural", "extended"), default=None,
                   help="calibration prior of the reference pose (as in calibrate; default "
                   "natural)")
    p.add_argument("--marker-sd-mm", type=float, default=None, metavar="MM",
                   help="calibration: expected marker-placement error [mm] (as in calibrate; "
                   "default 2)")


def run(args: argparse.Namespace) -> int:
    """Run the batch; exit code 1 when any trial failed."""
    from mocap2joints.dataset.batch import run_batch
    from mocap2joints.errors import ConfigError

    if args.timeout is not None and (args.jobs == 0 or args.scheduler):
        where = "--jobs 0 (in this process)" if args.jobs == 0 else "--scheduler (Dask)"
        raise ConfigError(f"--timeout applies to local worker processes only, not with {where}; "
                          "drop --timeout or run with --jobs N >= 1")

    report = run_batch(args.dataset, args.output, settings=settings_from_args(args),
                       jobs=args.jobs, scheduler=args.scheduler, force=args.force,
                       progress=not args.quiet, input_units=args.input_units,
                       accept_poor=args.accept_poor,
                       **({} if args.timeout is None else {"timeout": args.timeout}))
    print(f"{report.n_trials} trials: {report.done} converted, {report.skipped} skipped "
          f"(unchanged), {report.failed} failed; {report.subjects_calibrated} subject(s) "
          f"calibrated, {report.subjects_reused} reused; {report.seconds:.1f} s -> {report.out_dir}")
    for trial, error in report.failures:
        print(f"FAILED {trial}: {error}", file=sys.stderr)
    if report.poor:
        kept = ("kept in the posture tables (--accept-poor)" if report.accept_poor else
                "left out of the posture and glove tables (--accept-poor keeps them)")
        print(f"{len(report.poor)} poor trial(s), {kept}:", file=sys.stderr)
        for trial, why in report.poor:
            print(f"POOR {trial}: {why}", file=sys.stderr)
    return 0 if report.ok else 1
