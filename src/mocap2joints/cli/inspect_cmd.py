"""``mocap2joints inspect``: what a marker recording holds."""

from __future__ import annotations

import argparse
import json

from mocap2joints.cli.common import add_input_format_option, add_keep_zeros_option

HELP = "show format, rate, frames, units, marker labels and missing fractions of a recording"

#: Keys of the ``--json`` object, in this order.
KEYS = ("format", "rate_hz", "n_frames", "units", "markers", "missing_fraction", "lost_samples")

#: The accepted length units as listed in the help (= ``conventions.LENGTH_UNITS``; a
#: test checks they agree).
INPUT_UNITS_HELP = "m, cm, mm, um, in"

#: Unit the coordinates are read in when ``--input-units`` is not given: ``inspect``
#: prints no positions and missing fractions do not depend on units, so this only lets
#: a file that does not state its units (or states an unknown one) be described.
_PLACEHOLDER_UNIT = "m"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``inspect``."""
    p.add_argument("file", help="recording (.c3d, .trc, .tsv Qualisys, .csv: wide table, OptiTrack "
                   "Motive or Vicon Nexus export)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_input_format_option(p)
    p.add_argument("--input-units", default=None, metavar="U",
                   help=f"length unit of the file's coordinates ({INPUT_UNITS_HELP}) when the "
                   "file does not state it or states it wrongly; only checked and echoed, "
                   "since inspect prints no positions")
    add_keep_zeros_option(p)


def summary(path, *, input_units: str | None = None, keep_zeros: bool = False,
            fmt: str | None = None) -> dict:
    """The facts printed by ``inspect`` (keys :data:`KEYS`).

    ``units`` is the length unit *as stated in the file* (``None`` when it states
    none); ``input_units`` (validated) does not change it.  ``format`` is the
    exporter recognised; ``lost_samples`` counts, per marker, samples written as
    exact ``0,0,0`` (unless ``keep_zeros``), beyond the coordinate bound or flagged
    invalid by the file (C3D negative residual, whatever ``keep_zeros``), which are
    missing (and so part of ``missing_fraction``).
    """
    from mocap2joints.io import read_markers

    traj = read_markers(path, units=input_units or _PLACEHOLDER_UNIT, keep_zeros=keep_zeros,
                        fmt=fmt)
    lost = traj.meta.get("lost_samples") or {}
    return {
        "format": traj.meta["format"],
        "rate_hz": float(traj.rate_hz),
        "n_frames": int(traj.n_frames),
        "units": traj.meta.get("units"),
        "markers": list(traj.names),
        "missing_fraction": traj.missing_fraction(),
        "lost_samples": {"zero": lost.get("zero", {}), "out_of_range": lost.get("out_of_range", {}),
                         "invalid": lost.get("invalid", {}), "total": int(lost.get("total", 0))},
        "ignored": dict(traj.meta.get("ignored") or {}),
    }


def run(args: argparse.Namespace) -> int:
    """Print the summary (human-readable or JSON)."""
    info = summary(args.file, input_units=args.input_units, keep_zeros=args.keep_zeros,
                   fmt=args.input_format)
    if args.json:
        print(json.dumps({k: info[k] for k in KEYS}))
        return 0
    units = info["units"] if info["units"] is not None else "not stated in the file"
    if args.input_units:
        units += f"; read as {args.input_units}"
    rows = [("file", str(args.file)), ("format", info["format"]),
            ("rate_hz", f"{info['rate_hz']:g}"), ("n_frames", str(info["n_frames"])),
            ("units", units), ("markers", str(len(info["markers"]))),
            ("lost_samples", _lost_line(info["lost_samples"]))]
    if info["ignored"]:  # e.g. Motive rigid bodies and unlabelled markers
        rows.append(("ignored", "; ".join(f"{k}: {', '.join(v)}"
                                          for k, v in info["ignored"].items())))
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    if info["markers"]:
        wn = max(len(n) for n in info["markers"])
        lost = info["lost_samples"]
        lines.append(f"  {'label':<{wn}}  missing  (lost: zero / out of range)")
        lines += [f"  {n:<{wn}}  {100 * f:6.2f} %"
                  + (f"  ({lost['zero'].get(n, 0)} / {lost['out_of_range'].get(n, 0)})"
                     if n in lost["zero"] or n in lost["out_of_range"] else "")
                  for n, f in info["missing_fraction"].items()]
    print("\n".join(lines))
    return 0


def _lost_line(lost: dict) -> str:
    """``N (Z exact 0,0,0, F out of range)``, or ``0``."""
    if not lost["total"]:
        return "0"
    z, f = sum(lost["zero"].values()), sum(lost["out_of_range"].values())
    bad = sum(lost["invalid"].values())
    flagged = f", {bad} flagged invalid by the file (C3D residual < 0)" if bad else ""
    return (f"{lost['total']} ({z} exact 0,0,0, {f} beyond the coordinate bound{flagged}; "
            "read as missing)")
