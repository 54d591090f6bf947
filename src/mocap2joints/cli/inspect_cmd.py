"""``mocap2joints inspect``: what a marker recording holds."""

from __future__ import annotations

import argparse
import json

HELP = "show format, rate, frames, units, marker labels and missing fractions of a recording"

#: Keys of the ``--json`` object, in this order.
KEYS = ("format", "rate_hz", "n_frames", "units", "markers", "missing_fraction")

#: The accepted length units as listed in the help (= ``conventions.LENGTH_UNITS``; kept
#: literal so that ``--help`` imports no numpy; a test checks they agree).
INPUT_UNITS_HELP = "m, cm, mm, um, in"

#: Unit the coordinates are read in when ``--input-units`` is not given: ``inspect``
#: prints no positions and missing fractions do not depend on units, so this only lets
#: a file that does not state its units (or states an unknown one) be described.
_PLACEHOLDER_UNIT = "m"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``inspect``."""
    p.add_argument("file", help="recording (.c3d, .trc, .tsv Qualisys, .csv)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--input-format", metavar="FORMAT", default=None,
                   choices=("c3d", "trc", "qualisys", "tsv", "csv"),
                   help="format of the recording when its extension does not tell")
    p.add_argument("--input-units", default=None, metavar="U",
                   help=f"length unit of the file's coordinates ({INPUT_UNITS_HELP}) when the "
                   "file does not state it or states it wrongly; only checked and echoed, "
                   "since inspect prints no positions")


def summary(path, *, input_units: str | None = None, fmt: str | None = None) -> dict:
    """The facts printed by ``inspect`` (keys :data:`KEYS`).

    ``units`` is the length unit *as stated in the file* (``None`` when it states
    none); ``input_units`` (validated) does not change it.
    """
    from mocap2joints.io import read_markers

    traj = read_markers(path, units=input_units or _PLACEHOLDER_UNIT, fmt=fmt)
    return {
        "format": traj.meta["format"],
        "rate_hz": float(traj.rate_hz),
        "n_frames": int(traj.n_frames),
        "units": traj.meta.get("units"),
        "markers": list(traj.names),
        "missing_fraction": traj.missing_fraction(),
    }


def run(args: argparse.Namespace) -> int:
    """Print the summary (human-readable or JSON)."""
    info = summary(args.file, input_units=args.input_units, fmt=args.input_format)
    if args.json:
        print(json.dumps({k: info[k] for k in KEYS}))
        return 0
    units = info["units"] if info["units"] is not None else "not stated in the file"
    if args.input_units:
        units += f"; read as {args.input_units}"
    rows = [("file", str(args.file)), ("format", info["format"]),
            ("rate_hz", f"{info['rate_hz']:g}"), ("n_frames", str(info["n_frames"])),
            ("units", units), ("markers", str(len(info["markers"])))]
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    if info["markers"]:
        wn = max(len(n) for n in info["markers"])
        lines.append(f"  {'label':<{wn}}  missing")
        lines += [f"  {n:<{wn}}  {100 * f:6.2f} %" for n, f in info["missing_fraction"].items()]
    print("\n".join(lines))
    return 0
