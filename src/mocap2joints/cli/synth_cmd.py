"""``mocap2joints synth``: write a SYNTHETIC dataset (markers, glove, truth)."""

from __future__ import annotations

import argparse
import shlex

HELP = "generate a SYNTHETIC motion-capture dataset (markers, glove, manifest, truth)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``synth``."""
    p.add_argument("out_dir", metavar="OUT_DIR", help="folder to write (must be empty or new)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--profile", choices=("full", "sample", "realistic", "subjects"),
                   default="full",
                   help="full: 480 Hz, 30 grasps, 20 validation (default); sample: the small "
                        "committed dataset (48 Hz, 24 grasps, 18 validation); realistic: 240 Hz, "
                        "6 grasps, 4 validation with label swaps, multi-frame ghosts, occlusion "
                        "bursts and 0,0,0 samples, trials also as Motive CSV, Nexus CSV and "
                        "comma-separated TRC (truth in truth/trials.json); subjects: 50 Hz, "
                        "3 subjects that look like real ones (sizes 0.85-1.15x, markers "
                        "misplaced 2 mm, natural rest poses, one left hand: manifest column "
                        "side), each a reference, a ROM trial (role rom) and --n-grasps grasps")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="marker and glove rate [Hz] (default: the profile's)")
    p.add_argument("--n-grasps", type=int, default=None, metavar="N",
                   help="grasp trials of subject S1 (default: the profile's)")
    p.add_argument("--n-validation", type=int, default=None, metavar="N",
                   help="validation trials of subject S2 (default: the profile's)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty OUT_DIR (replacing a previous dataset)")


def _command(args: argparse.Namespace) -> str:
    parts = ["mocap2joints", "synth", args.out_dir, "--seed", str(args.seed),
             "--profile", args.profile]
    for flag, value in (("--rate", args.rate), ("--n-grasps", args.n_grasps),
                        ("--n-validation", args.n_validation)):
        if value is not None:
            parts += [flag, f"{value:g}" if isinstance(value, float) else str(value)]
    return shlex.join(parts)


def run(args: argparse.Namespace) -> int:
    """Generate in memory (``synthesize``), then write (``write_dataset``)."""
    from mocap2joints.synth import synthesize, write_dataset

    ds = synthesize(args.seed, args.profile, rate_hz=args.rate, n_grasps=args.n_grasps,
                    n_validation=args.n_validation)
    info = write_dataset(ds, args.out_dir, force=args.force, command=_command(args))
    print(f"wrote SYNTHETIC dataset to {args.out_dir}: {len(ds.trials)} trials, "
          f"{info['files']} files, {info['bytes'] / 1e6:.1f} MB ({ds.profile.rate_hz:g} Hz)")
    return 0
