"""``mocap2joints estimate``: reconstruct hand postures from glove readings."""

from __future__ import annotations

import argparse

HELP = "estimate full 15-DoF postures from glove readings with a prior (MVE, pdf-max, ...)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``estimate``."""
    p.add_argument("readings", help="READINGS.csv: optional id column, one column per sensor, "
                   "optional '# units: deg|rad' comment (read for a selection H)")
    p.add_argument("--prior", required=True, help="PRIOR.npz from `mocap2joints prior`")
    p.add_argument("--H", dest="H", required=True,
                   help="H.csv (sensor x DoF, maps rad -> readings) or selection:TM,IM,MM,RM,LM")
    noise = p.add_mutually_exclusive_group()
    noise.add_argument("--R", dest="R", default=None,
                       help="R.csv noise covariance [readings^2] (mve only: an error with "
                            "another --method)")
    noise.add_argument("--noise-sd", type=float, default=None,
                       help="white noise sd of every reading, in readings units (mve only: an "
                            "error with another --method; R = sd^2 I)")
    p.add_argument("--method", choices=("mve", "pdfmax", "conditional", "pinv"),
                   default="mve", help="estimator (default mve)")
    p.add_argument("--readings-units", choices=("deg", "rad"), default=None,
                   help="for a selection H only: units of the readings (and of --R/--noise-sd) "
                        "when READINGS.csv has no '# units:' comment (default: that comment, "
                        "else rad; contradicting it is an error). A calibrated H.csv defines "
                        "its own reading units.")
    p.add_argument("--regularisation", type=float, default=None,
                   help="add this to the diagonal of H P_o H^T + R [readings^2] when it is "
                        "ill-conditioned")
    p.add_argument("--units", choices=("deg", "rad"), default="deg",
                   help="angle units of the output table (default deg)")
    p.add_argument("-o", "--output", required=True, help="estimates CSV to write")


def run(args: argparse.Namespace) -> int:
    """Read prior, H, R, readings -> fit + predict -> write estimates."""
    from pathlib import Path

    import numpy as np

    from mocap2joints.errors import ConfigError, DimensionError
    from mocap2joints.io.glove import read_H, read_R, read_readings
    from mocap2joints.io.postures import write_estimates
    from mocap2joints.synergy.estimators import make_estimator
    from mocap2joints.synergy.glove import parse_H_spec
    from mocap2joints.synergy.priors import load_prior

    prior = load_prior(args.prior)
    selection = args.H.strip().lower().startswith("selection:")
    if selection:
        H, sensors = parse_H_spec(args.H, prior.dofs)
        offset = np.zeros(len(sensors))
    else:
        if args.readings_units is not None:
            raise ConfigError("--readings-units applies to a selection H only; a calibrated "
                              "H.csv maps radians to the glove's own reading units")
        H, sensors, offset = read_H(args.H, dofs=prior.dofs)
    if args.method != "mve" and (args.R is not None or args.noise_sd is not None):
        raise ConfigError(f"--{'R' if args.R is not None else 'noise-sd'} is for --method mve "
                          f"only; {args.method} has no noise model (drop it or use mve)")
    Y, ids, meta = read_readings(args.readings, sensors=sensors)
    if Y.shape[0] == 0:
        raise DimensionError(f"{args.readings}: no readings")
    units = readings_units(meta, args.readings_units, path=args.readings) if selection \
        else None
    scale = np.pi / 180 if units == "deg" else 1.0
    R = None
    if args.R is not None:
        R = read_R(args.R, sensors=sensors)[0] * scale**2
    elif args.noise_sd is not None:
        R = (args.noise_sd * scale) ** 2 * np.eye(len(sensors))
    est = make_estimator(args.method, H, R, regularisation=args.regularisation).fit(prior)
    X = est.predict((Y - offset) * scale)  # y = H x + offset (offset 0 unless in H.csv)
    sd = getattr(est, "posterior_sd_", None)
    write_estimates(Path(args.output), X, dofs=prior.dofs, ids=ids, sd=sd, units=args.units,
                    method=args.method, comments=[
                        f"prior: {Path(args.prior).name}", f"H: {args.H}",
                        *([f"readings units: {units}"] if units else [])])
    print(f"wrote {args.output}: {X.shape[0]} postures ({args.method}, {args.units})")
    return 0


#: ``# units:`` values meaning "not stated" (``batch`` writes this for unlabelled gloves).
_UNSTATED = ("", "reading units")


def readings_units(meta: dict, given: str | None, *, path) -> str:
    """Angle units of the readings for a selection ``H``: ``"deg"`` or ``"rad"``.

    The file's ``# units:`` comment when it states one, else ``given``
    (``--readings-units``), else ``"rad"``.

    Raises
    ------
    UnitsError
        The comment names no angle unit, or ``given`` contradicts it.
    """
    from mocap2joints.errors import UnitsError
    from mocap2joints.io.commentcsv import angle_unit

    raw = str(meta.get("units", "")).strip()
    if raw.lower() in _UNSTATED:
        return given or "rad"
    declared = angle_unit(raw, path=path)
    if given is not None and given != declared:
        raise UnitsError(f"the file says '# units: {raw}' but --readings-units {given} was "
                         "given; drop the option or fix the file", path=path)
    return declared
