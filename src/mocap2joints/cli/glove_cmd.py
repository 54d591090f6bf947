"""``mocap2joints calibrate-glove``: estimate a glove's H from paired postures (eq. 17)."""

from __future__ import annotations

import argparse

HELP = "calibrate a sensing glove: H_g = Y ((X^T)^+)^T from ground-truth postures and readings"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``calibrate-glove``."""
    p.add_argument("ground_truth",
                   help="GT.npz with X (15 x N) [rad], dofs, ids, Y (m x N), sensors; N >= 15")
    p.add_argument("--offset", action="store_true",
                   help="also fit a constant reading per sensor (y = H x + offset; for gloves "
                        "that do not read 0 at the reference pose; not in the paper)")
    p.add_argument("-o", "--output", required=True,
                   help="H.csv to write (residuals go to the same name with .json)")


def run(args: argparse.Namespace) -> int:
    """Read GT.npz -> calibrate_glove -> write H.csv and a residual JSON."""
    import json
    from pathlib import Path

    from mocap2joints.errors import FileFormatError
    from mocap2joints.io.atomic import atomic_write_text
    from mocap2joints.io.glove import write_H
    from mocap2joints.io.postures import read_ground_truth
    from mocap2joints.synergy.glove import calibrate_glove

    gt = read_ground_truth(args.ground_truth)
    if gt.readings is None or gt.sensors is None:  # read_ground_truth sets both or neither
        raise FileFormatError("no glove readings Y in the ground truth; calibration needs "
                              "paired readings", path=args.ground_truth)
    cal = calibrate_glove(postures=gt.postures, readings=gt.readings, offset=args.offset)
    out = Path(args.output)
    write_H(out, cal.H, sensors=gt.sensors, dofs=gt.dofs,
            offset=cal.offset if args.offset else None,
            comments=[f"calibrated from {Path(args.ground_truth).name}: "
                      f"{cal.n_postures} postures (paper eq. 17)"])
    report = {
        "ground_truth": str(args.ground_truth), "n_postures": cal.n_postures,
        "rank": cal.rank, "condition_number": cal.condition, "offset_fitted": args.offset,
        "units": "readings (rms, residuals); H maps rad -> readings",
        "rms": dict(zip(gt.sensors, map(float, cal.rms), strict=True)),
        "residuals": {s: dict(zip(map(str, gt.ids), map(float, r), strict=True))
                      for s, r in zip(gt.sensors, cal.reading_residuals.T, strict=True)},
    }
    side = out.with_suffix(".json")
    atomic_write_text(side, json.dumps(report, indent=2) + "\n")
    rms = ", ".join(f"{s} {v:.3g}" for s, v in report["rms"].items())
    print(f"wrote {out} and {side}: {cal.n_postures} postures, residual rms {rms}")
    return 0


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``calibrate-glove``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    from pathlib import Path

    out = Path(args.output)
    return [args.ground_truth], [out, out.with_suffix(".json")]
