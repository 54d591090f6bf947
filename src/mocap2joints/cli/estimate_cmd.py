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
    from mocap2joints.synergy.estimators import ESTIMATORS  # numpy only: --help stays instant

    p.add_argument("--method", choices=list(ESTIMATORS), default="mve",
                   help=f"estimator: {', '.join(ESTIMATORS)} (default mve)")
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

    if args.noise_sd is not None and not (0 <= args.noise_sd <= MAX_ABS ** 0.5):
        raise ConfigError(f"--noise-sd must be a number from 0 to {MAX_ABS ** 0.5:g} "
                          f"(readings units), got {args.noise_sd}")
    prior = load_prior(args.prior)
    check_prior(prior, args.prior)
    selection = args.H.strip().lower().startswith("selection:")
    if selection:
        H, sensors = parse_H_spec(args.H, prior.dofs)
        offset = np.zeros(len(sensors))
    else:
        if args.readings_units is not None:
            raise ConfigError("--readings-units applies to a selection H only; a calibrated "
                              "H.csv maps radians to the glove's own reading units")
        H, sensors, offset = read_H(args.H, dofs=prior.dofs)
        check_H(H, sensors, args.H, offset=offset)
    if args.method != "mve" and (args.R is not None or args.noise_sd is not None):
        raise ConfigError(f"--{'R' if args.R is not None else 'noise-sd'} is for --method mve "
                          f"only; {args.method} has no noise model (drop it or use mve)")
    Y, ids, meta = read_readings(args.readings, sensors=sensors)
    if Y.shape[0] == 0:
        raise DimensionError(f"{args.readings}: no readings")
    check_readings(Y, ids, sensors, args.readings)
    units = readings_units(meta, args.readings_units, path=args.readings) if selection \
        else None
    scale = np.pi / 180 if units == "deg" else 1.0
    R = None
    if args.R is not None:
        R = read_R(args.R, sensors=sensors)[0]
        check_R(R, args.R)
        R = R * scale**2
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
    (``--readings-units``); never guessed.

    Raises
    ------
    UnitsError
        The comment names no angle unit, ``given`` contradicts it, or neither states one.
    """
    from mocap2joints.errors import UnitsError
    from mocap2joints.io.commentcsv import angle_unit

    raw = str(meta.get("units", "")).strip()
    if raw.lower() in _UNSTATED:
        if given is None:
            raise UnitsError("the readings state no angle unit (no '# units: deg|rad' line) and "
                             "a selection H compares them with angles: add the line or pass "
                             "--readings-units deg|rad", path=path)
        return given
    declared = angle_unit(raw, path=path)
    if given is not None and given != declared:
        raise UnitsError(f"the file says '# units: {raw}' but --readings-units {given} was "
                         "given; drop the option or fix the file", path=path)
    return declared


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``estimate``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    selection = args.H.strip().lower().startswith("selection:")
    return [args.readings, args.prior, None if selection else args.H, args.R], [args.output]


#: Largest magnitude accepted in H [readings/rad], R [readings^2], readings and the prior:
#: far beyond any glove (16-bit counts per radian are ~1e4), far below float64 overflow
#: in ``H P_o H^T + R``.
MAX_ABS = 1e12


def check_bounded(M, name: str, unit: str, path) -> float:
    """Refuse a matrix with non-finite entries or one above :data:`MAX_ABS`; its largest |entry|.

    ``name`` and ``unit`` (of the entries) are for the messages.
    """
    import numpy as np

    from mocap2joints.errors import EstimatorError

    if not np.isfinite(M).all():
        raise EstimatorError(f"{path}: {name} has non-finite entries")
    scale = float(np.abs(M).max(initial=0.0))
    if scale > MAX_ABS:
        raise EstimatorError(f"{path}: {name} has an entry of magnitude {scale:.3g} (limit "
                             f"{MAX_ABS:g} {unit}): a corrupted matrix?")
    return scale


def check_R(R, path) -> None:
    """Refuse a noise covariance that is not finite, symmetric PSD, or implausibly large."""
    import numpy as np

    from mocap2joints.errors import EstimatorError

    scale = check_bounded(R, "R", "readings^2", path)
    if not np.allclose(R, R.T, rtol=0, atol=1e-9 * max(scale, 1e-300)):
        raise EstimatorError(f"{path}: R is not symmetric")
    if scale and float(np.linalg.eigvalsh(R).min()) < -1e-9 * scale:
        raise EstimatorError(f"{path}: R is not positive semi-definite (a covariance must be)")


def check_readings(Y, ids, sensors, path) -> None:
    """Refuse infinite readings (``NaN`` is a missing reading; ``inf`` is not a value)."""
    import numpy as np

    from mocap2joints.errors import FileFormatError

    bad = np.argwhere(np.isinf(Y) | (np.abs(np.nan_to_num(Y)) > MAX_ABS))
    if bad.size:
        i, j = (int(v) for v in bad[0])
        row = f"id {ids[i]}" if ids is not None else f"row {i + 1}"
        raise FileFormatError(f"reading of sensor {sensors[j]} at {row} is not a finite "
                              f"number of plausible size ({Y[i, j]}; limit {MAX_ABS:g}); "
                              f"{len(bad)} such cell(s): fix or empty them (an empty cell is "
                              "a missing reading)", path=path)


def check_H(H, sensors, path, *, offset=None) -> None:
    """Refuse an H (or offset) with a non-finite or huge entry, or an all-zero sensor row."""
    import numpy as np

    from mocap2joints.errors import EstimatorError

    if offset is not None and not (np.isfinite(offset).all()
                                   and np.abs(offset).max(initial=0.0) <= MAX_ABS):
        raise EstimatorError(f"{path}: the offset column has non-finite or huge entries "
                             f"(limit {MAX_ABS:g})")
    check_bounded(H, "H", "readings per rad", path)
    zero = [s for s, row in zip(sensors, H, strict=True) if not np.any(row)]
    if zero:
        raise EstimatorError(f"{path}: the H row(s) of sensor(s) {', '.join(zero)} are all "
                             "zero: such a sensor measures no DoF; drop it or recalibrate "
                             "(`mocap2joints calibrate-glove`)")


def check_prior(prior, path) -> None:
    """Refuse a prior whose covariance is not finite, not symmetric PSD, or zero."""
    import numpy as np

    from mocap2joints.errors import EstimatorError

    P = np.asarray(prior.covariance, float)
    mu = np.asarray(prior.mean, float)
    if not (np.isfinite(P).all() and np.isfinite(mu).all()):
        raise EstimatorError(f"{path}: the prior mean or covariance has non-finite entries")
    scale = float(np.abs(P).max(initial=0.0))
    if scale > MAX_ABS or float(np.abs(mu).max(initial=0.0)) > MAX_ABS:
        raise EstimatorError(f"{path}: the prior mean or covariance has entries beyond "
                             f"{MAX_ABS:g} (rad, rad^2): a corrupted prior?")
    if scale == 0.0:
        raise EstimatorError(f"{path}: the prior covariance is zero: it carries no synergy "
                             "information (fit it on varied postures with `mocap2joints "
                             "prior`)")
    if not np.allclose(P, P.T, rtol=0, atol=1e-9 * scale):
        raise EstimatorError(f"{path}: the prior covariance is not symmetric")
    lo = float(np.linalg.eigvalsh(P).min())
    if lo < -1e-9 * scale:
        raise EstimatorError(f"{path}: the prior covariance is not positive semi-definite "
                             f"(smallest eigenvalue {lo:.3g})")
