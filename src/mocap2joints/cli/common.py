"""Options shared by several subcommands, and turning them into library objects."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_force_option", "add_input_format_option", "add_keep_zeros_option", "add_model_options",
           "add_posterior_options", "add_processing_options", "guard_outputs", "settings_from_args",
           "subject_from_args"]


def add_model_options(p: argparse.ArgumentParser, *, subject: bool = True) -> None:
    """``--subject DIR`` or ``--model URDF --markers MARKERSET``."""
    if subject:
        p.add_argument("--subject", metavar="SUBJECT_DIR",
                       help="calibrated subject folder (from `mocap2joints calibrate`)")
    p.add_argument("--model", metavar="URDF", help="hand URDF (default: the bundled 15-DoF hand)")
    p.add_argument("--markers", metavar="MARKERSET",
                   help="marker-set YAML (default: the bundled 19-marker set)")


def add_input_format_option(p: argparse.ArgumentParser) -> None:
    """``--input-format``: the marker file format when the extension does not tell.

    The choices are the readers of :data:`mocap2joints.io.markers.FORMATS` and their
    :data:`~mocap2joints.io.markers.ALIASES`, so a new reader is accepted here at once.
    """
    from mocap2joints.io.markers import ALIASES, FORMATS

    names = list(FORMATS)
    aliases = ", ".join(f"{a}={f}" for a, f in ALIASES.items())
    p.add_argument("--input-format", metavar="FORMAT", default=None,
                   choices=(*names, *ALIASES),
                   help="format of the recording when its extension does not tell "
                   f"({', '.join(names)}; also {aliases})")


def add_processing_options(p: argparse.ArgumentParser) -> None:
    """Gap, filter, palm and unit options.

    The ``--filter`` choices are the kinds of
    :data:`mocap2joints.preprocess.filtering.FILTERS` (but ``"none"``: ``--no-filter``).
    """
    p.add_argument("--input-units", metavar="UNIT",
                   help="length unit of the recording(s): m, cm, mm, um or in; needed when a file "
                   "does not state its unit, and overrides the file's when given (batch: for "
                   "trials whose manifest 'units' cell is blank)")
    p.add_argument("--no-filter", action="store_true", help="disable the moving-average pre-filter")
    from mocap2joints.preprocess.filtering import FILTERS

    kinds = [k for k in FILTERS if k != "none"]  # "none" is --no-filter
    p.add_argument("--filter", choices=kinds, default=None,
                   help=f"pre-filter kind: {', '.join(kinds)} (default: moving_average)")
    p.add_argument("--window", type=float, metavar="S", default=None,
                   help="moving-average window [s] (default 0.05, rounded to an odd sample count)")
    p.add_argument("--max-gap", type=float, metavar="S", default=None,
                   help="longest gap filled [s] (default 0.05; 0 disables)")
    add_keep_zeros_option(p)
    p.add_argument("--no-repair", action="store_true",
                   help="no label-swap repair and no outlier rejection before the IK (frames "
                   "with artefacts are then only flagged)")
    p.add_argument("--palm", choices=("kabsch", "joint"), default=None,
                   help="palm pose: 'kabsch' (palm markers only) or 'joint' (estimated with the "
                   "fingers from all markers; default)")


def add_keep_zeros_option(p: argparse.ArgumentParser) -> None:
    """``--keep-zeros``: exact 0,0,0 samples are positions, not lost samples."""
    p.add_argument("--keep-zeros", action="store_true",
                   help="read exact 0,0,0 marker samples as positions (default: they are lost "
                   "samples, as Vicon TRC/CSV exports write them; counted in the summary)")


def add_posterior_options(p: argparse.ArgumentParser) -> None:
    """``--prior``, ``--uncertainty``, ``--marker-noise-mm`` (convert, batch)."""
    p.add_argument("--prior", metavar="PRIOR", default=None,
                   help="PRIOR.npz/.mat in the output's angle convention (relative to the "
                   "reference pose, as `mocap2joints prior` writes it): DoFs the markers do not "
                   "determine in a frame come from the prior conditioned on the determined ones "
                   "(counted in a prior_filled column); implies --uncertainty")
    p.add_argument("--uncertainty", action="store_true",
                   help="add sd_<DoF> columns: posterior sd of each angle from the IK's "
                   "Gauss-Newton information (marker noise from the residuals)")
    p.add_argument("--marker-noise-mm", type=float, default=None, metavar="MM",
                   help="marker noise sd per coordinate [mm] for the sd columns (default: "
                   "estimated from the trial's residuals); implies --uncertainty")


def settings_from_args(args: argparse.Namespace):
    """Settings with the command-line overrides applied."""
    from dataclasses import replace

    from mocap2joints.config import Settings
    from mocap2joints.errors import ConfigError

    s = Settings()
    f = s.filter
    if getattr(args, "no_filter", False):
        given = [o for o, v in (("--filter", getattr(args, "filter", None)),
                                ("--window", getattr(args, "window", None))) if v is not None]
        if given:
            raise ConfigError(f"--no-filter with {' and '.join(given)}: the pre-filter is "
                              "either off or configured; drop one of them")
        f = replace(f, kind="none")
    else:
        if getattr(args, "filter", None):
            f = replace(f, kind=args.filter)
        if getattr(args, "window", None) is not None:
            f = replace(f, window_s=args.window)
    g = s.gaps if getattr(args, "max_gap", None) is None else replace(s.gaps, max_gap_s=args.max_gap)
    if getattr(args, "keep_zeros", False):
        g = replace(g, keep_zeros=True)
    palm = s.palm if getattr(args, "palm", None) is None else replace(s.palm, method=args.palm)
    robust = s.robust
    if getattr(args, "no_repair", False):
        robust = replace(robust, repair_swaps=False, reject_outliers=False)
    post = s.posterior
    prior = getattr(args, "prior", None)
    if prior is not None or getattr(args, "uncertainty", False) or \
            getattr(args, "marker_noise_mm", None) is not None:
        from mocap2joints.config import PosteriorConfig
        from mocap2joints.io.files import sha256_file
        from mocap2joints.synergy.priors import load_prior

        if prior is not None:
            load_prior(prior)  # refuse a bad prior up front (one line, exit 2)
            prior = str(Path(prior).resolve())
        post = PosteriorConfig(prior=prior, prior_sha256=sha256_file(prior) if prior else None,
                               uncertainty=True, marker_noise_mm=getattr(
                                   args, "marker_noise_mm", None))
    cal = s.calibration
    if getattr(args, "reference", None) is not None:
        cal = replace(cal, reference=args.reference)
    if getattr(args, "marker_sd_mm", None) is not None:
        cal = replace(cal, marker_sd_mm=args.marker_sd_mm)
    return replace(s, filter=f, gaps=g, palm=palm, calibration=cal, robust=robust,
                   posterior=post)


def subject_from_args(args: argparse.Namespace):
    """A Subject from ``--subject`` or ``--model/--markers`` (uncalibrated)."""
    from mocap2joints.calibration.subject import Subject, load_subject
    from mocap2joints.errors import ConfigError
    from mocap2joints.kinematics.model import load_model

    if getattr(args, "subject", None):
        if args.model or args.markers:
            raise ConfigError("give either --subject or --model/--markers, not both")
        return load_subject(Path(args.subject))
    return Subject.from_model(load_model(args.model, args.markers))


def add_force_option(p: argparse.ArgumentParser) -> None:
    """``--force``: replace existing output files."""
    p.add_argument("--force", action="store_true",
                   help="replace output files that already exist (never an input file)")


def _identity(p: Path) -> tuple:
    """What makes two paths the same file: (device, inode) when it exists, else the real path."""
    try:
        st = p.stat()
        return ("inode", st.st_dev, st.st_ino)
    except OSError:
        import os

        return ("path", os.path.realpath(p))


def guard_outputs(outputs, inputs, *, force: bool) -> None:
    """Refuse to write where a command must not (before any work is done).

    Parameters
    ----------
    outputs : iterable of path
        Every file the command will write.
    inputs : iterable of path or None
        Every file the command reads (``None`` entries are ignored; folders count by
        the files in them).
    force : bool
        ``--force``: existing outputs may be replaced (inputs never).

    Raises
    ------
    OutputError
        An output is one of the inputs, is a folder, lies below a path that is a file,
        or exists without ``force``.
    """
    from mocap2joints.errors import OutputError

    ins: dict[tuple, Path] = {}
    for p in inputs:
        if p is None:
            continue
        p = Path(p)
        for f in (sorted(x for x in p.iterdir() if x.is_file()) if p.is_dir() else [p]):
            ins.setdefault(_identity(f), f)
    for out in map(Path, outputs):
        same = ins.get(_identity(out))
        if same is not None:
            raise OutputError(f"output {out} is the input {same}: a command never writes over "
                              "its input; choose another output name", path=out)
        if out.is_dir():
            raise OutputError(f"output {out} is a folder; give a file name", path=out)
        anc = out.parent
        while not anc.exists() and anc != anc.parent:
            anc = anc.parent
        if anc.exists() and not anc.is_dir():
            raise OutputError(f"cannot write {out}: {anc} is a file, not a folder", path=out)
        if out.exists() and not force:
            raise OutputError(f"output {out} already exists; pass --force to replace it",
                              path=out)
