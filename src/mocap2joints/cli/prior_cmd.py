"""``mocap2joints prior``: fit the synergy prior to static postures."""

from __future__ import annotations

import argparse

HELP = "fit the Gaussian synergy prior (mean, covariance, synergies) to static postures"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``prior``."""
    p.add_argument("postures",
                   help="postures CSV (one row per posture, one column per DoF, optional "
                        "id/trial columns) or a batch output directory holding postures.csv")
    p.add_argument("--units", choices=("deg", "rad"), default=None,
                   help="angle units of the table (default None = from its '# units:' comment; "
                        "required when the table has none, an error when it contradicts it)")
    p.add_argument("--shrinkage", choices=("ledoit-wolf",), default=None,
                   help="shrink the covariance (needed with fewer postures than DoF + 1)")
    p.add_argument("-o", "--output", required=True,
                   help="PRIOR.npz to write (PRIOR.json and PRIOR_qq.png are written beside)")


def run(args: argparse.Namespace) -> int:
    """Read postures -> fit_prior -> write npz, json sidecar and Q-Q plot."""
    from pathlib import Path

    from mocap2joints import __version__
    from mocap2joints.config import PriorConfig
    from mocap2joints.evaluation.report import plot_qq
    from mocap2joints.io.postures import read_postures
    from mocap2joints.synergy.priors import fit_prior, save_prior

    X, ids, meta = read_postures(args.postures, units=args.units)
    prior = fit_prior(X, dofs=meta["dofs"], config=PriorConfig(shrinkage=args.shrinkage))
    out = Path(args.output)
    side = save_prior(out, prior, provenance={
        "postures": meta["path"], "input_units": meta["units"], "shrinkage": args.shrinkage,
        "ids": None if ids is None else [str(i) for i, ok in zip(ids, ~_nan_rows(X),
                                                                  strict=True) if ok],
        "mocap2joints": __version__})
    qq = plot_qq(prior, out.with_name(out.stem + "_qq.png"))
    r2 = "n/a" if prior.adjusted_r2 != prior.adjusted_r2 else f"{prior.adjusted_r2:.2f}"
    rb = prior.beta_adjusted_r2
    extra = "" if rb != rb else f" (small-sample Beta reference {rb:.2f})"
    if prior.mardia is not None:
        extra += f", Mardia p = {prior.mardia.p:.2f}"
    print(f"wrote {out}, {side}, {qq}: {prior.n_postures} postures ({prior.n_excluded} "
          f"excluded), first synergy explains {100 * prior.explained_variance_ratio[0]:.1f}% "
          f"of the variance, Q-Q adjusted R^2 = {r2}{extra}")
    return 0


def _nan_rows(X):
    import numpy as np

    return np.isnan(X).any(axis=1)


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``prior``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    from pathlib import Path

    out = Path(args.output)
    return [args.postures], [out, out.with_suffix(".json"), out.with_name(out.stem + "_qq.png")]
