"""``mocap2joints groundtruth``: validation postures (+ glove readings) -> GT.npz."""

from __future__ import annotations

import argparse

HELP = "pair the validation postures of a batch output with its glove readings -> GT.npz"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``groundtruth``."""
    p.add_argument("batch_dir", metavar="BATCH_OUT_DIR", help="output folder of `mocap2joints batch`")
    p.add_argument("-o", "--output", required=True, metavar="GT.npz",
                   help="ground-truth file (X 15xN [rad], dofs, ids, Y mxN, sensors, R); a JSON "
                   "sidecar with units and provenance is written beside it")
    p.add_argument("--strict", action="store_true",
                   help="fail when a validation posture has no glove reading (default: exclude "
                   "it and report it)")


def run(args: argparse.Namespace) -> int:
    """Build and write the ground truth."""
    from mocap2joints.dataset.groundtruth import build_ground_truth, write_ground_truth_files

    gt = build_ground_truth(args.batch_dir, strict=args.strict)
    npz, side = write_ground_truth_files(gt, args.output)
    # shapes as in the file: one posture per column (the transpose of the rows held here)
    (N, n), Y = gt.postures.shape, gt.readings
    glove = (f", Y {Y.shape[1]}x{Y.shape[0]} ({', '.join(gt.sensors or ())})"
             if Y is not None else ", no glove readings")
    noise = ", R" if gt.R is not None else ""
    print(f"X {n}x{N} [rad]{glove}{noise} -> {npz} (+ {side.name})")
    for trial, reason in gt.excluded:
        print(f"excluded {trial}: {reason}")
    return 0


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``groundtruth``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    from pathlib import Path

    out = Path(args.output)
    if out.suffix != ".npz":
        out = out.with_name(out.name + ".npz")
    src = Path(args.batch_dir)
    return [src, src / "trials"], [out, out.with_suffix(".json")]
