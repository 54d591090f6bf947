"""``mocap2joints evaluate``: compare estimates with ground truth (paper sections 4-5)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pathlib import Path

HELP = "errors, statistical tests, tables and figures of estimates against ground truth"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``evaluate``."""
    p.add_argument("--truth", required=True, help="GT.npz with X (15 x N) [rad], dofs, ids")
    p.add_argument("--estimate", action="append", required=True, metavar="NAME=FILE",
                   help="estimates CSV of a method (repeat; the first, or 'mve', is the "
                        "reference of the comparisons)")
    p.add_argument("--prior", default=None, help="PRIOR.npz: adds the Q-Q normality plot")
    p.add_argument("--measured", default=None,
                   help="comma-separated measured DoFs (starred), e.g. TM,IM,MM,RM,LM")
    p.add_argument("--subject", default=None, metavar="SUBJECT_DIR",
                   help="calibrated subject of the ground truth, for the stick figures (its "
                        "model, drawn at the posture + its zero offsets); default: the bundled "
                        "model at zero offsets")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level (0.05)")
    p.add_argument("--paired", action="store_true",
                   help="compare the methods' errors on the same postures as pairs (Wilcoxon "
                        "signed-rank; paired t where the differences pass Lilliefors) and add "
                        "bootstrap 95%% CIs of the mean pose errors and their difference "
                        "(default: the paper's unpaired procedure)")
    p.add_argument("--correction", choices=("none", "holm"), default="none",
                   help="adjust the per-DoF p-values of each comparison across DoFs (holm: "
                        "Holm's step-down; default none, as in the paper)")
    p.add_argument("--bootstrap", type=int, default=None, metavar="N",
                   help="bootstrap resamples for --paired (default 10000)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the bootstrap of --paired (default 0)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument("-o", "--output", required=True, help="output directory")


def run(args: argparse.Namespace) -> int:
    """Read truth and estimates -> evaluate_methods -> write tables, figures, report.md."""
    from pathlib import Path

    from mocap2joints.config import EvaluationConfig
    from mocap2joints.evaluation.report import write_evaluation_report
    from mocap2joints.evaluation.statistics import evaluate_methods
    from mocap2joints.io.postures import read_evaluation_inputs
    from mocap2joints.synergy.priors import load_prior

    named = _named_estimates(args.estimate)
    measured = tuple(s.strip() for s in (args.measured or "").split(",") if s.strip())
    n_boot, seed = _bootstrap_options(args)
    X, estimates, ids, dofs = read_evaluation_inputs(args.truth, named)
    ev = evaluate_methods(X, estimates, dofs=dofs, measured=measured, ids=ids,
                          config=EvaluationConfig(alpha=args.alpha, seed=seed),
                          paired=args.paired, correction=args.correction,
                          n_boot=n_boot)
    prior = load_prior(args.prior) if args.prior else None
    model, zero = _figure_model(args, dofs)
    report = write_evaluation_report(Path(args.output), ev, X_true=X, estimates=estimates,
                                     prior=prior, model=model, zero_offsets=zero,
                                     figures=not args.no_figures,
                                     sources={"truth": str(args.truth),
                                              **{n: str(p) for n, p in named}})
    print(f"wrote {report}: pose error {_summary(ev)}")
    return 0


def _named_estimates(items: list[str]) -> list[tuple[str, Path]]:
    """``--estimate NAME=FILE`` items as (name, path), refusing any other spelling."""
    from pathlib import Path

    from mocap2joints.errors import ConfigError

    named = []
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise ConfigError(f"--estimate {item!r} is not NAME=FILE (e.g. mve=mve.csv)")
        named.append((name.strip(), Path(path.strip())))
    return named


def _bootstrap_options(args: argparse.Namespace) -> tuple[int, int]:
    """``--bootstrap`` resamples and ``--seed`` (defaults 10000, 0), with ``--alpha`` checked.

    Both need ``--paired``; at least 100 resamples; ``0 < alpha < 1``.
    """
    from mocap2joints.errors import ConfigError

    given = [o for o, v in (("--bootstrap", args.bootstrap), ("--seed", args.seed))
             if v is not None]
    if given and not args.paired:
        raise ConfigError(f"{' and '.join(given)} without --paired: only the paired comparison "
                          "bootstraps; add --paired or drop them")
    n_boot = 10_000 if args.bootstrap is None else args.bootstrap
    seed = 0 if args.seed is None else args.seed
    if n_boot < 100:
        raise ConfigError(f"--bootstrap {args.bootstrap}: use at least 100 resamples")
    if not 0 < args.alpha < 1:
        raise ConfigError(f"--alpha {args.alpha}: must be in (0, 1)")
    return n_boot, seed


def _figure_model(args: argparse.Namespace, dofs) -> tuple[Any, Any]:
    """The model (and zero offsets) for the stick figures: ``--subject``'s, else the bundled one.

    ``--subject`` must have the ground truth's DoFs; the bundled model is used only
    when its DoFs match and it loads (else no figures, with a warning); ``(None,
    None)`` with ``--no-figures``.
    """
    import logging
    from pathlib import Path

    from mocap2joints.errors import ConfigError, Mocap2JointsError

    if args.subject:
        from mocap2joints.calibration.subject import load_subject

        subject = load_subject(Path(args.subject))
        model = subject.model
        if tuple(model.dof_names) != tuple(dofs):
            raise ConfigError(f"--subject {args.subject}: its DoFs {' '.join(model.dof_names)} "
                              f"differ from the ground truth's {' '.join(dofs)}")
        return model, subject.zero_offsets
    if args.no_figures:
        return None, None
    try:
        from mocap2joints.kinematics.model import load_model

        model = load_model()
        return (model if tuple(model.dof_names) == tuple(dofs) else None), None
    except (Mocap2JointsError, ImportError) as exc:
        logging.getLogger(__name__).warning("no stick figures: bundled model not "
                                            "loadable (%s)", exc)
        return None, None


def _summary(ev) -> str:
    """The printed pose-error summary: mean±sd per method, and the paired CIs if any."""
    s = ev.summary.set_index("method")
    summary = "; ".join(f"{m} {s.at[m, 'mean_deg']:.2f}±{s.at[m, 'sd_deg']:.2f} deg"
                        for m in ev.methods)
    if len(ev.bootstrap):
        b = ev.bootstrap[ev.bootstrap.quantity.str.contains(" - ")]
        summary += "".join(f"; {r.quantity} {r.estimate_deg:.2f} [{r.ci_low_deg:.2f}, "
                           f"{r.ci_high_deg:.2f}] deg (95% CI)" for r in b.itertuples())
    return summary


def io_paths(args: argparse.Namespace) -> tuple[list, list]:
    """(inputs, outputs) of ``evaluate``, for :func:`mocap2joints.cli.common.guard_outputs`."""
    from pathlib import Path

    out = Path(args.output)
    estimates = [item.partition("=")[2].strip() or None for item in args.estimate]
    return ([args.truth, args.prior, *estimates],
            [out / "report.md", out / "tables.md"])
