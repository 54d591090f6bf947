"""``mocap2joints model``: regenerate a URDF from a hand parameter file."""

from __future__ import annotations

import argparse

HELP = "generate the hand URDF from a parameter file (default: the bundled 15-DoF hand)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``model``."""
    p.add_argument("params", nargs="?", default=None,
                   help="hand parameter YAML (default: bundled models/hand_params.yaml)")
    p.add_argument("-o", "--output", required=True, help="URDF file to write")


def run(args: argparse.Namespace) -> int:
    """Write the URDF atomically."""
    from mocap2joints.io.atomic import atomic_write_text
    from mocap2joints.kinematics.handparams import hand_params_to_urdf, load_hand_params

    text = hand_params_to_urdf(load_hand_params(args.params))
    atomic_write_text(args.output, text)
    print(f"wrote {args.output}")
    return 0


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``model``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    return [args.params], [args.output]
