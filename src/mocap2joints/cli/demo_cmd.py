"""``mocap2joints demo``: the whole chain on the bundled synthetic data."""

from __future__ import annotations

import argparse

HELP = "run the whole chain on the bundled synthetic sample and write OUT_DIR/report.md"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``demo``."""
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output folder")
    p.add_argument("--dataset", metavar="DATASET_DIR",
                   help="another dataset folder (default: the bundled synthetic sample)")
    p.add_argument("--jobs", type=int, default=None, help="batch worker processes (default: all cores)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated glove noise")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the demo and print where the report is."""
    import time
    from dataclasses import replace

    from mocap2joints.config import Settings
    from mocap2joints.demo import run_demo

    s = Settings()
    s = replace(s, evaluation=replace(s.evaluation, seed=args.seed))
    t0 = time.perf_counter()
    res = run_demo(args.output, dataset=args.dataset, settings=s, jobs=args.jobs,
                   progress=not args.quiet)
    dt = time.perf_counter() - t0
    for key, methods in res.headline.items():
        parts = [f"{m} {v['pose_error_mean_deg']:.2f}±{v['pose_error_sd_deg']:.2f}"
                 for m, v in methods.items()]
        print(f"{key}: pose error [deg] " + ", ".join(parts))
    if res.view is not None:
        print(f"view: {res.view}")
    else:
        print("view: skipped (plotly is not installed: pip install 'mocap2joints[viz]')")
    print(f"report: {res.report}  ({dt:.0f} s)")
    return 0
