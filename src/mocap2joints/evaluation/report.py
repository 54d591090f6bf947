"""Markdown tables and matplotlib figures (Agg backend) for evaluation reports.

Everything here consumes results (:class:`~mocap2joints.evaluation.statistics.Evaluation`,
:class:`~mocap2joints.synergy.priors.Prior`, a :class:`~mocap2joints.kinematics.model.HandModel`) and
writes files; nothing is computed that the tables do not already contain, except
forward kinematics for the stick figures.  Angles are shown in degrees, lengths in
millimetres.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from mocap2joints.io.atomic import atomic_path, atomic_write_text

__all__ = [
    "dataframe_to_markdown",
    "tables_to_markdown",
    "plot_dof_errors",
    "plot_qq",
    "hand_chains",
    "plot_hands",
    "write_report",
    "write_evaluation_report",
]


def _figure(**kw):
    """A matplotlib Figure from the object API: no pyplot, no backend, no global state."""
    from matplotlib.figure import Figure

    return Figure(**kw)


def _save(fig, path: Path) -> Path:
    """Write ``fig`` atomically (format from the suffix); release it even on error."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=120, bbox_inches="tight", format=path.suffix.lstrip(".") or "png")
    finally:
        fig.clear()
    return path


# -------------------------------------------------------------------------- markdown
def _cell(v) -> str:
    if isinstance(v, float | np.floating):
        return "" if np.isnan(v) else f"{v:.4g}"
    return str(v).replace("|", "\\|")


def dataframe_to_markdown(df: pd.DataFrame, /, *, bold: pd.DataFrame | None = None) -> str:
    """A pipe table of ``df`` (index not shown; floats with 4 significant digits).

    Parameters
    ----------
    bold : DataFrame of bool, optional
        Same shape as ``df``; ``True`` cells are written in bold.
    """
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for i, row in enumerate(df.itertuples(index=False)):
        cells = [_cell(v) for v in row]
        if bold is not None:
            cells = [f"**{c}**" if bool(bold.iat[i, j]) and c else c for j, c in enumerate(cells)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def tables_to_markdown(evaluation, /, *, title: str | None = None) -> str:
    """Markdown of an evaluation: the paper-style per-DoF table and the pose summary.

    Non-significant p-values are bold (as in the paper); ``*`` marks measured DoFs;
    ◊ = two-tailed t-test (T_eq), ‡ = Welch t-test (T_neq), no symbol = Mann-Whitney
    U, ``–`` = identical samples (not tested).
    """
    ev = evaluation
    out = [f"### {title}\n"] if title else []
    table = ev.paper_table()
    bold = pd.DataFrame(False, index=table.index, columns=table.columns)
    for col in [c for c in table.columns if c.startswith("p (")]:
        a_b = col[3:-1].split(" vs ")
        sub = ev.dof_tests[(ev.dof_tests.method_a == a_b[0]) & (ev.dof_tests.method_b == a_b[1])]
        bold[col] = (sub.significant == False).to_numpy()  # noqa: E712 (None -> False)
    out.append("Absolute estimation errors per DoF [deg] (mean ± sd and max over "
               f"{int(ev.summary.n_poses.iloc[0])} poses).\n\n")
    out.append(dataframe_to_markdown(table, bold=bold))
    if ev.meta.get("paired"):
        legend = ("paired tests: † paired t-test (differences pass Lilliefors), § Wilcoxon "
                  "signed-rank")
    else:
        legend = ("◊ T_eq (two-tailed t-test), ‡ T_neq (Welch), no symbol U (Mann-Whitney)")
    if ev.meta.get("correction", "none") != "none":
        legend += f"; per-DoF p-values {ev.meta['correction']}-adjusted across DoFs"
    out.append(f"\n`*` measured DoF; p-values: {legend}; **bold** = no significant "
               f"difference at {ev.meta.get('alpha', 0.05):g}; p < "
               f"{ev.meta.get('p_floor', 1e-4):g} shown as 0; – identical samples.\n")
    s = ev.summary
    pose = pd.DataFrame({
        "method": s.method,
        "pose error mean±sd [deg]": [f"{m:.2f}±{d:.2f}" for m, d in zip(s.mean_deg, s.sd_deg,
                                                                         strict=True)],
        "max [deg]": [f"{v:.2f}" for v in s.max_deg],
        "MSE [deg²]": [f"{v:.0f}" for v in s.mse_deg2],
    })
    out.append("\nPose errors (mean absolute error over DoFs per pose).\n\n")
    out.append(dataframe_to_markdown(pose))
    if len(ev.pose_tests):
        t = ev.pose_tests
        tests = pd.DataFrame({"comparison": [f"{a} vs {b}" for a, b in zip(t.method_a,
                                                                           t.method_b,
                                                                           strict=True)],
                              "test": t.test, "statistic": t.statistic, "p": t.p_text})
        out.append("\n" + dataframe_to_markdown(tests))
    b = getattr(ev, "bootstrap", None)
    if b is not None and len(b):
        ci = pd.DataFrame({
            "quantity": b.quantity, "estimate [deg]": [f"{v:.2f}" for v in b.estimate_deg],
            f"{100 * b.level.iloc[0]:g} % CI [deg]": [
                f"[{lo:.2f}, {hi:.2f}]" for lo, hi in zip(b.ci_low_deg, b.ci_high_deg,
                                                         strict=True)]})
        out.append(f"\nBootstrap confidence intervals of the mean pose error ({int(b.n_boot.iloc[0])} "
                   f"resamples of the poses, seed {int(b.seed.iloc[0])}; differences paired).\n\n")
        out.append(dataframe_to_markdown(ci))
    if ev.n_excluded:
        out.append(f"\n{ev.n_excluded} poses with missing values were excluded.\n")
    return "".join(out)


# --------------------------------------------------------------------------- figures
def plot_dof_errors(evaluation, path: str | Path, /, *, title: str | None = None) -> Path:
    """Grouped bars of the mean ± sd absolute error per DoF, methods side by side [deg]."""
    ev = evaluation
    dofs = list(ev.dofs)
    x = np.arange(len(dofs))
    k = len(ev.methods)
    width = 0.8 / k
    fig = _figure(figsize=(max(6.0, 0.6 * len(dofs) * max(k, 2) / 2 + 2), 3.6))
    ax = fig.subplots()
    for i, m in enumerate(ev.methods):
        sub = ev.per_dof[ev.per_dof.method == m].set_index("dof").loc[dofs]
        ax.bar(x + (i - (k - 1) / 2) * width, sub.mean_deg, width, yerr=sub.sd_deg,
               capsize=2, label=m)
    ax.set_xticks(x, [f"{d}*" if d in ev.measured else d for d in dofs])
    ax.set_ylabel("absolute error [deg]")
    ax.set_ylim(bottom=0)
    ax.legend(frameon=False)
    ax.set_title(title or "Absolute estimation error per DoF (mean ± sd); * measured")
    return _save(fig, Path(path))


def plot_qq(prior, path: str | Path, /, *, title: str | None = None) -> Path:
    """Q-Q plots of ordered squared Mahalanobis distances.

    Left, the paper's: against chi-square(n) quantiles.  Right (when the prior holds
    it): against the small-sample reference ``(N-1)^2/N Beta(n/2, (N-n-1)/2)`` of
    distances from the sample's own mean and covariance, with the 45-degree line and
    Mardia's multivariate normality test in the title.
    """
    d = np.sort(np.asarray(prior.mahalanobis, float))
    q = np.asarray(prior.chi2_quantiles, float)
    qb = np.asarray(getattr(prior, "beta_quantiles", np.zeros(0)), float)
    two = qb.size == d.size and d.size > 0 and bool(np.all(np.isfinite(qb)))
    fig = _figure(figsize=(8.8 if two else 4.4, 4.2))
    axes = fig.subplots(1, 2 if two else 1)
    axes = np.atleast_1d(axes)
    r2 = prior.adjusted_r2
    r2_txt = "n/a" if np.isnan(r2) else f"{r2:.2f}"
    panels = [(axes[0], q, f"chi-square({prior.n_dof}) quantile",
               title or f"Paper's check (N = {prior.n_postures}): adj. R² = {r2_txt}")]
    if two:
        rb = prior.beta_adjusted_r2
        m = getattr(prior, "mardia", None)
        mtxt = "" if m is None else f"; Mardia p = {m.p:.2f}"
        panels.append((axes[1], qb, f"(N-1)²/N · Beta({prior.n_dof}/2, (N-{prior.n_dof}-1)/2) "
                       "quantile", f"Small-sample reference: adj. R² = {rb:.2f}{mtxt}"))
    for ax, ref, xlabel, ttl in panels:
        ax.plot(ref, d, "o", ms=3.5, label="postures")
        hi = float(max(ref.max(initial=1.0), d.max(initial=1.0)))
        ax.plot([0, hi], [0, hi], "k--", lw=1, label="45° line")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("ordered squared Mahalanobis distance")
        ax.set_title(ttl, fontsize=9)
        ax.legend(frameon=False, loc="upper left")
    return _save(fig, Path(path))


def normality_text(prior) -> str:
    """One paragraph on the prior's normality: the paper's R², the Beta reference, Mardia."""
    txt = (f"adjusted R² of the chi-square Q-Q plot (the paper's check): "
           f"{prior.adjusted_r2:.3f}")
    if np.isfinite(getattr(prior, "beta_adjusted_r2", np.nan)):
        txt += (f"; against the small-sample Beta reference of distances from the sample's "
                f"own mean and covariance: {prior.beta_adjusted_r2:.3f}")
    m = getattr(prior, "mardia", None)
    if m is not None:
        verdict = "not rejected" if m.p >= 0.05 else "rejected"
        txt += (f"; Mardia's test ({m.method}{f', {m.n_sim} draws' if m.n_sim else ''}): "
                f"skewness p = {m.p_skewness:.3f}, kurtosis p = {m.p_kurtosis:.3f}, "
                f"omnibus p = {m.p:.3f} (normality {verdict} at 5 %)")
    return txt + "."


def hand_chains(model, q, /) -> dict[str, np.ndarray]:
    """Polylines of the stick figure at angles ``q`` [rad].

    Links are grouped into chains by the name prefix before ``_`` (``index_IA``,
    ``index_proximal``, ... -> ``index``); each chain starts at the root link's
    origin and passes through its links' origins in model order, ending at the
    marker on the chain's last link farthest from that link's origin (the nail
    marker, when there is one).

    Returns
    -------
    dict chain -> ndarray, shape (k, 3)
        Points in the root (palm) frame [m].
    """
    T = model.link_transforms(np.asarray(q, float))
    root = model.root_link
    chains: dict[str, list[str]] = {}
    for name in T:
        if name == root or "_" not in name:
            continue
        chains.setdefault(name.split("_", 1)[0], []).append(name)
    markers = model.marker_positions(q) if model.n_markers else np.zeros((0, 3))
    links = [m.link for m in model.markerset.markers]
    out = {}
    for chain, names in chains.items():
        pts = [T[root][:3, 3]] + [T[n][:3, 3] for n in names]
        last = names[-1]
        on_last = [i for i, lk in enumerate(links) if lk == last]
        if on_last:
            far = max(on_last, key=lambda i: np.linalg.norm(markers[i] - T[last][:3, 3]))
            pts.append(markers[far])
        P = np.array(pts)
        keep = np.r_[True, np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-9]
        out[chain] = P[keep]
    return out


def plot_hands(model, X_true, estimates: Mapping[str, np.ndarray], path: str | Path, /, *,
               poses: Sequence[int] = (0,), labels: Sequence[str] | None = None) -> Path:
    """Stick figures: true (black) vs reconstructed (colour) hands, one panel per pose/method.

    Parameters
    ----------
    model : HandModel
    X_true : array_like, shape (N, n)
        [rad], DoF order of ``model``.
    estimates : mapping name -> array_like, shape (N, n)
    poses : sequence of int
        Rows to draw (one figure row each).
    labels : sequence of str, optional
        Row titles (e.g. pose ids).
    """
    X_true = np.atleast_2d(np.asarray(X_true, float))
    names = list(estimates)
    import matplotlib

    fig = _figure(figsize=(3.2 * len(names), 3.0 * len(poses)))
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for r, i in enumerate(poses):
        true = hand_chains(model, X_true[i])
        for c, name in enumerate(names):
            ax = fig.add_subplot(len(poses), len(names), r * len(names) + c + 1,
                                 projection="3d")
            est = hand_chains(model, np.asarray(estimates[name], float)[i])
            for k, P in true.items():
                ax.plot(*(1e3 * P.T), "-o", color="k", ms=2, lw=1.6,
                        label="true" if k == next(iter(true)) else None)
            for k, P in est.items():
                ax.plot(*(1e3 * P.T), "--o", color=colours[c % len(colours)], ms=2, lw=1.4,
                        label=name if k == next(iter(est)) else None)
            ax.view_init(elev=25, azim=-60)
            ax.set_box_aspect((1, 1, 1))
            P = 1e3 * np.vstack([*true.values(), *est.values()])
            mid, half = 0.5 * (P.max(0) + P.min(0)), 0.5 * float(np.ptp(P, axis=0).max()) + 5
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ax.set_zlim(mid[2] - half, mid[2] + half)
            ax.tick_params(labelsize=6)
            lab = labels[r] if labels is not None else f"pose {i}"
            ax.set_title(f"{lab}: {name}", fontsize=8)
            if r == 0:
                ax.legend(fontsize=6, frameon=False, loc="upper left")
    fig.suptitle("true (black) vs estimated (dashed); palm frame [mm]", fontsize=9)
    return _save(fig, Path(path))


# ---------------------------------------------------------------------------- report
def write_report(out_dir: str | Path, sections: Sequence[tuple[str, str, Sequence]], /, *,
                 title: str = "mocap2joints report", intro: str = "") -> Path:
    """Write ``out_dir/report.md`` from ``(title, markdown, figures)`` sections.

    Parameters
    ----------
    out_dir : path-like
    sections : sequence of (str, str, sequence of path-like)
        Section heading, Markdown body, figure files (linked relative to ``out_dir``).
    title, intro : str
        Document heading and first paragraph.

    Returns
    -------
    Path
        The report file.
    """
    out_dir = Path(out_dir)
    parts = [f"# {title}\n\n"]
    if intro:
        parts.append(intro.rstrip() + "\n\n")
    for heading, body, figures in sections:
        parts.append(f"## {heading}\n\n")
        if body:
            parts.append(body.rstrip() + "\n\n")
        for fig in figures:
            rel = Path(os.path.relpath(Path(fig).resolve(), out_dir.resolve())).as_posix()
            parts.append(f"![{Path(fig).stem}]({rel})\n\n")
    path = out_dir / "report.md"
    atomic_write_text(path, "".join(parts))
    return path


def _pick_poses(errors: pd.Series, k: int = 3) -> list[int]:
    """Row positions of the best, median and worst pose of ``errors``."""
    order = np.argsort(errors.to_numpy(), kind="stable")
    picks = [order[0], order[len(order) // 2], order[-1]][:k]
    return list(dict.fromkeys(int(i) for i in picks))


def write_evaluation_report(out_dir: str | Path, evaluation, /, *, X_true=None,
                            estimates: Mapping[str, np.ndarray] | None = None, prior=None,
                            model=None, zero_offsets=None, figures: bool = True,
                            sources: Mapping[str, str] | None = None) -> Path:
    """Write an evaluation's tables (CSV + Markdown), figures and ``report.md``.

    Files in ``out_dir``: ``per_dof.csv``, ``dof_tests.csv``, ``pose_summary.csv``,
    ``pose_tests.csv``, ``pose_errors.csv`` (all degrees), ``tables.md``,
    ``dof_errors.png``, ``prior_qq.png`` (with ``prior``), ``hands.png`` (with
    ``model``, ``X_true`` and ``estimates``: best, median and worst pose of the
    reference method), ``report.md``.

    Parameters
    ----------
    X_true : array_like, shape (N, n), optional
        Rows aligned with ``evaluation.pose_errors`` [rad] (for the stick figures).
    estimates : mapping name -> array_like (N, n), optional
    prior : Prior, optional
    model : HandModel, optional
    zero_offsets : array_like, shape (n,), optional
        The subject's reference-pose angles [rad]: postures are relative to them, the
        stick figures draw ``x + zero_offsets`` (default: zeros).
    sources : mapping, optional
        Input files, listed in the report.

    Returns
    -------
    Path
        ``out_dir/report.md``.
    """
    ev = evaluation
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = _write_tables(out, ev)
    intro = ""
    if sources:
        intro = "Inputs: " + ", ".join(f"{k} = `{v}`" for k, v in sources.items()) + "."
    figs: list[Path] = []
    if figures:
        figs.append(plot_dof_errors(ev, out / "dof_errors.png"))
    sections: list[tuple[str, str, list[Path]]] = [("Reconstruction errors", md, figs)]
    if prior is not None:
        sections.append(_prior_section(prior, out, figures=figures))
    if figures and model is not None and X_true is not None and estimates:
        sections.append(_hands_section(ev, out, model, X_true, estimates, zero_offsets))
    return write_report(out, sections, title="Hand pose reconstruction: evaluation",
                        intro=intro)


def _write_tables(out: Path, ev) -> str:
    """Write the evaluation's CSV tables and ``tables.md``; return the Markdown."""
    note = "# angles in degrees (errors are absolute joint-angle errors)\n"
    for name, df, index in (("per_dof", ev.per_dof, False), ("dof_tests", ev.dof_tests, False),
                            ("pose_summary", ev.summary, False),
                            ("pose_tests", ev.pose_tests, False),
                            ("pose_errors", ev.pose_errors, True),
                            ("bootstrap_ci", getattr(ev, "bootstrap", None), False)):
        if df is None or (name == "bootstrap_ci" and not len(df)):
            continue
        atomic_write_text(out / f"{name}.csv", note + df.to_csv(index=index))
    md = tables_to_markdown(ev)
    atomic_write_text(out / "tables.md", md)
    return md


def _prior_section(prior, out: Path, *, figures: bool) -> tuple[str, str, list[Path]]:
    """The report's "Prior normality" section (and its Q-Q plot)."""
    n_txt = "an unknown number of" if prior.n_postures is None else str(prior.n_postures)
    body = (f"{n_txt} postures, {prior.n_dof} DoFs; the first three synergies "
            f"explain {100 * float(np.sum(prior.explained_variance_ratio[:3])):.1f}% of "
            "the variance; ")
    has_qq = np.asarray(prior.mahalanobis).size > 0
    if has_qq:
        body += normality_text(prior)
    else:
        body += "the prior file holds no postures, so no normality check."
    return ("Prior normality", body,
            [plot_qq(prior, out / "prior_qq.png")] if figures and has_qq else [])


def _hands_section(ev, out: Path, model, X_true, estimates: Mapping[str, np.ndarray],
                   zero_offsets) -> tuple[str, str, list[Path]]:
    """The "Reconstructed hands" section: best, median and worst pose of the reference."""
    picks = _pick_poses(ev.pose_errors[ev.reference])
    ids = [str(ev.pose_errors.index[i]) for i in picks]
    # pose_errors holds only the poses without NaN: map its rows back to X_true's
    Xt = np.atleast_2d(np.asarray(X_true, float))
    ok = np.isfinite(Xt).all(axis=1)
    for E in estimates.values():
        ok &= np.isfinite(np.asarray(E, float)).all(axis=1)
    rows = [int(np.flatnonzero(ok)[i]) for i in picks]
    # the tables are relative to the reference pose; the model draws absolute angles
    zero = np.zeros(Xt.shape[1]) if zero_offsets is None else np.asarray(zero_offsets, float)
    hands = plot_hands(model, Xt + zero, {k: np.asarray(v, float) + zero
                                          for k, v in estimates.items()},
                       out / "hands.png", poses=rows, labels=[f"id {i}" for i in ids])
    return ("Reconstructed hands",
            f"Best, median and worst pose of `{ev.reference}` (ids "
            f"{', '.join(ids)}): true hand in black, estimates dashed.",
            [hands])
