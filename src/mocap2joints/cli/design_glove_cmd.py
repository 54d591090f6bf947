"""``mocap2joints design-glove``: choose where a selection glove's K sensors go."""

from __future__ import annotations

import argparse

HELP = ("choose K joint sensors minimising the MVE posterior error under a prior "
        "(trace or log det of P_p, eqs. 13-16) -> a selection H.csv")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``design-glove``."""
    p.add_argument("--prior", required=True, metavar="PRIOR",
                   help="PRIOR.npz (or .mat) with dofs, mean, covariance")
    p.add_argument("--sensors", required=True, type=int, metavar="K",
                   help="number of joint sensors K")
    p.add_argument("--candidates", default=None, metavar="DOF,DOF,...",
                   help="DoFs a sensor may be placed on (default: all)")
    p.add_argument("--noise-deg", type=float, default=0.0, metavar="D",
                   help="sensor noise sd [deg] (default 0: the noise-free limit, eq. 16)")
    p.add_argument("--criterion", choices=("trace", "logdet"), default="trace",
                   help="minimise trace(P_p) (expected squared error, default) or "
                        "log det(P_p) (needs --noise-deg > 0)")
    p.add_argument("-o", "--output", required=True, metavar="H.csv",
                   help="selection H.csv to write (the ranking goes to the same name .json)")


def ranking_path(out):
    """The ranking JSON written beside the selection ``out`` (same name, ``.json``)."""
    from pathlib import Path

    out = Path(out)
    side = out.with_suffix(".json")
    return out.with_name(out.name + ".json") if side == out else side


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``design-glove``, for :func:`mocap2joints.cli.common.guard_outputs`.

    The inputs include the prior's JSON sidecar: ``-o p.csv`` beside ``p.npz`` would
    otherwise replace ``p.json`` by the ranking.
    """
    from mocap2joints.synergy.priors import sidecar_path

    return [args.prior, sidecar_path(args.prior)], [args.output, ranking_path(args.output)]


def design_record(design, prior_path: str) -> dict:
    """JSON-ready record of a :class:`~mocap2joints.synergy.design.GloveDesign`."""
    import numpy as np

    to_deg2 = (180 / np.pi) ** 2
    unit = "rad^2" if design.criterion == "trace" else "log(rad^2) (sum over DoFs)"
    rec = {
        "prior": prior_path,
        "sensors": list(design.sensors),
        "criterion": design.criterion,
        "noise_deg": design.noise_deg,
        "value": design.value,
        "value_units": unit,
        "expected_rmse_deg": float(np.sqrt(np.sum(design.posterior_sd**2) / len(design.dofs))
                                   * 180 / np.pi),
        "expected_sd_deg": {d: float(np.rad2deg(s))
                            for d, s in zip(design.dofs, design.posterior_sd, strict=True)},
        "trace_deg2": float(np.sum(design.posterior_sd**2) * to_deg2),
        "search": design.search,
        "subsets_evaluated": design.n_evaluated,
        "candidates": list(design.candidates),
        "runners_up": [{"sensors": list(s), "value": v} for s, v in design.runners_up],
        "units": {"expected_sd_deg": "deg", "trace_deg2": "deg^2", "noise_deg": "deg",
                  "value": unit},
    }
    return rec


def run(args: argparse.Namespace) -> int:
    """Read the prior -> design_glove -> write H.csv and the ranking JSON."""
    import json
    from pathlib import Path

    import numpy as np

    from mocap2joints.conventions import DEFAULT_GLOVE_DOFS
    from mocap2joints.io.atomic import atomic_write_text
    from mocap2joints.io.glove import write_H
    from mocap2joints.synergy.design import design_glove, selection_criterion
    from mocap2joints.synergy.priors import load_prior

    prior = load_prior(args.prior)
    cand = None
    if args.candidates is not None:
        cand = [c.strip() for c in args.candidates.split(",") if c.strip()]
    d = design_glove(prior, sensors=args.sensors, candidates=cand, noise_deg=args.noise_deg,
                     criterion=args.criterion)
    out = Path(args.output)
    rec = design_record(d, str(args.prior))
    if all(s in prior.dofs for s in DEFAULT_GLOVE_DOFS) and len(d.sensors) == 5:
        idx = [prior.dofs.index(s) for s in DEFAULT_GLOVE_DOFS]
        rec["paper_H_s"] = {"sensors": list(DEFAULT_GLOVE_DOFS), "value": selection_criterion(
            prior.covariance, idx, noise_var=np.deg2rad(d.noise_deg) ** 2,
            criterion=d.criterion)}
    side = ranking_path(out)
    write_H(out, d.H, sensors=d.sensors, dofs=d.dofs, comments=[
        "units: rad", f"selection glove designed by `mocap2joints design-glove` from "
        f"{Path(args.prior).name}: readings = the joint angles [rad], gain 1; criterion "
        f"{d.criterion}, noise {d.noise_deg:g} deg"])
    atomic_write_text(side, json.dumps(rec, indent=2) + "\n")
    crit = f"trace(P_p) = {rec['trace_deg2']:.1f} deg^2"
    ref = rec.get("paper_H_s")
    if ref is not None:
        unit = (180 / np.pi) ** 2 if d.criterion == "trace" else 1.0
        crit += (f" ({d.criterion}: {d.value * unit:.4g} vs {ref['value'] * unit:.4g} for "
                 f"the paper's H_s)")
    print(f"wrote {out} and {side}: sensors {','.join(d.sensors)} ({d.search}, "
          f"{d.n_evaluated} subsets), {crit}")
    return 0
