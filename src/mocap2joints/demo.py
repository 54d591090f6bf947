"""The whole chain on a dataset (default: the bundled synthetic sample), offline.

calibrate -> batch -> prior -> ground truth -> gloves -> estimate -> evaluate ->
``OUT_DIR/report.md``.  Three glove experiments, as in the paper:

1. the simulated selection glove ``H_s`` (TM, IM, MM, RM, LM), noise-free (Table 1);
2. the same with 7 deg Gaussian noise, ``R = (7 pi/180)^2 I`` (Table 2);
3. the simulated low-cost glove of the validation subject, ``H_g`` calibrated by
   eq. 17 on the validation postures, ``R`` from the fluctuations of its readings
   during the static holds (Table 3).

The prior comes from the grasp postures of one subject, the ground truth from the
validation postures of another (as in the paper).  When the dataset carries a
synthetic truth (``truth/trials.json``), the report also states how far the
pipeline's static postures are from it.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.config import CalibrationConfig, EvaluationConfig, Settings
from mocap2joints.dataset.batch import run_batch
from mocap2joints.dataset.groundtruth import build_ground_truth, write_ground_truth_files
from mocap2joints.errors import DatasetError
from mocap2joints.evaluation.report import (
    normality_text,
    plot_qq,
    tables_to_markdown,
    write_evaluation_report,
    write_report,
)
from mocap2joints.evaluation.statistics import evaluate_methods
from mocap2joints.gaussian import condition_on
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.io.postures import read_postures
from mocap2joints.synergy.estimators import make_estimator
from mocap2joints.synergy.glove import calibrate_glove, selection_matrix
from mocap2joints.synergy.priors import fit_prior, save_prior

__all__ = ["DemoResult", "run_demo"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoResult:
    """Where the demo wrote things, and its headline numbers (degrees)."""

    out_dir: Path
    report: Path
    headline: dict[str, Any] = field(default_factory=dict)
    #: the interactive view of one trial (None: plotly, the ``[viz]`` extra, missing)
    view: Path | None = None


#: Calibration priors matching the bundled sample (straight rest poses, exact markers).
SAMPLE_CALIBRATION = CalibrationConfig(reference="extended", marker_sd_mm=0.3)


def run_demo(out_dir: str | Path, /, *, dataset: str | Path | None = None,
             settings: Settings | None = None, jobs: int | None = None,
             progress: bool = True) -> DemoResult:
    """Run the whole chain and write ``out_dir/report.md``.

    Parameters
    ----------
    out_dir : path
        Output folder (re-running resumes the batch step).
    dataset : path, optional
        Dataset folder (default: the bundled synthetic sample).
    settings : Settings, optional
        Processing and evaluation settings (``settings.evaluation``: noise sd, seed,
        glove DoFs, test significance).  On the bundled sample, whose subjects rest
        straight with markers where the marker set says, default calibration settings
        are replaced by the matching priors (``reference="extended"``,
        ``marker_sd_mm=0.3``).
    jobs : int, optional
        Batch worker processes (default: all cores).
    """
    from mocap2joints.resources import sample_data_dir

    settings = settings or Settings()
    if dataset is None and settings.calibration == CalibrationConfig():
        settings = replace(settings, calibration=SAMPLE_CALIBRATION)
    ev_cfg: EvaluationConfig = settings.evaluation
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = Path(dataset) if dataset is not None else sample_data_dir()

    # 1-2. calibrate + batch ------------------------------------------------
    batch_dir = out / "batch"
    batch = run_batch(data, batch_dir, settings=settings, jobs=jobs, progress=progress)
    if batch.failed:
        log.warning("%d trials failed; see %s", batch.failed, batch_dir / "summary.csv")
    # 3. prior from the grasp postures; 4. ground truth -------------------------
    prior, qq = _demo_prior(batch_dir, out, data, settings)
    gt = build_ground_truth(batch_dir)
    write_ground_truth_files(gt, out / "groundtruth.npz")
    X = gt.postures  # (N, n) rows = postures [rad]
    if X.shape[0] < 2:
        raise DatasetError(f"only {X.shape[0]} validation postures in {data}; need several")
    # 5-6. estimate + evaluate -----------------------------------------------
    sections, headline = _evaluate_experiments(_experiments(gt, prior, ev_cfg), gt, out,
                                               batch_dir, ev_cfg)
    # 7-8. beyond the paper: glove design, prior-regularised IK -----------------
    sections += _beyond_the_paper(data, batch_dir, out, prior, gt, settings)
    # report -----------------------------------------------------------------
    view_path, view_section = _view_section(batch_dir, out, settings)
    head = [_batch_section(batch, batch_dir), view_section, _truth_section(data, batch_dir),
            ("Prior (postural synergies)", _prior_text(prior), [qq])]
    intro = (f"Dataset: `{data}`{' (**synthetic**)' if _is_synthetic(data) else ''}. "
             "All angles in degrees; errors are absolute joint-angle errors. "
             f"Prior: {prior.n_postures} grasp postures; ground truth: {X.shape[0]} "
             f"validation postures. Simulated noise seed {ev_cfg.seed}.")
    report = write_report(out, [s for s in head if s] + sections,
                          title="mocap2joints demo: motion capture -> synergy prior -> MVE",
                          intro=intro)
    atomic_write_text(out / "headline.json", json.dumps(
        {"units": "deg (mse: deg^2)", **headline}, indent=2) + "\n")
    return DemoResult(out, report, headline, view_path)


def _demo_prior(batch_dir: Path, out: Path, data: Path, settings: Settings):
    """Fit and save the prior of the grasp postures (``out/prior.npz``) and its Q-Q plot.

    The DoF names come from the postures table (a custom model's joints flow through).
    """
    Xp, _ids, pmeta = read_postures(batch_dir / "postures.csv")
    prior = fit_prior(Xp, dofs=pmeta["dofs"], config=settings.prior)
    save_prior(out / "prior.npz", prior, {"postures": str(batch_dir / "postures.csv"),
                                          "dataset": str(data)})
    return prior, plot_qq(prior, out / "prior_qq.png")


def _experiments(gt, prior, ev_cfg: EvaluationConfig) -> list[tuple]:
    """The glove experiments: ``(title, key, method -> estimates (N, n), measured, note)``.

    The simulated selection glove reads ``ev_cfg.glove_dofs`` of the ground truth's
    DoFs, noise-free and with ``ev_cfg.noise_deg`` (seeded by ``ev_cfg.seed``); the
    low-cost glove experiment runs when the ground truth has paired readings.
    """
    X = gt.postures
    rng = np.random.default_rng(ev_cfg.seed)
    measured = tuple(ev_cfg.glove_dofs)
    Hs = selection_matrix(measured, gt.dofs)
    sd = np.deg2rad(ev_cfg.noise_deg)

    def fixed(H, Y, R):
        """Estimates of every posture with one measurement model."""
        return lambda method: make_estimator(method, H, R if method == "mve" else None
                                             ).fit(prior).predict(Y)

    Y0 = X @ Hs.T
    Yn = Y0 + rng.normal(0.0, sd, Y0.shape)
    experiments = [
        ("Simulated glove H_s, noise-free (paper Table 1)", "sim_noise_free",
         fixed(Hs, Y0, np.zeros((len(measured),) * 2)), measured, ""),
        (f"Simulated glove H_s, {ev_cfg.noise_deg:g} deg noise (paper Table 2)", "sim_noisy",
         fixed(Hs, Yn, sd**2 * np.eye(len(measured))), measured, ""),
    ]
    if gt.readings is not None:
        experiments.append(("Low-cost glove, H_g by eq. 17, leave-one-out (paper Table 3)",
                            "glove", _glove_loo(gt, prior), (), _glove_note(gt)))
    return experiments


def _evaluate_experiments(experiments, gt, out: Path, batch_dir: Path,
                          ev_cfg: EvaluationConfig) -> tuple[list[tuple[str, str, list]],
                                                             dict[str, Any]]:
    """Estimate with MVE and Pinv, evaluate and write each experiment's report folder.

    Returns the report sections and the headline numbers (degrees).
    """
    X = gt.postures
    sections: list[tuple[str, str, list]] = []
    headline: dict[str, Any] = {}
    subject = _validation_subject(batch_dir, gt.ids)
    for title, key, estimate, meas, note in experiments:
        est = {m: estimate(m) for m in ("mve", "pinv")}
        ev = evaluate_methods(X, est, dofs=gt.dofs, measured=meas, ids=gt.ids, config=ev_cfg)
        sub = out / key
        write_evaluation_report(sub, ev, X_true=X, estimates=est,
                                model=subject.model if subject else None,
                                zero_offsets=subject.zero_offsets if subject else None)
        s = ev.summary.set_index("method")
        headline[key] = {m: {"pose_error_mean_deg": float(s.at[m, "mean_deg"]),
                             "pose_error_sd_deg": float(s.at[m, "sd_deg"]),
                             "mse_deg2": float(s.at[m, "mse_deg2"])} for m in s.index}
        body = tables_to_markdown(ev) + (f"\n{note}\n" if note else "")
        body += f"\nDetails, CSV tables and figures: [{key}/report.md]({key}/report.md)\n"
        figs = [p for p in (sub / "dof_errors.png", sub / "hands.png") if p.exists()]
        sections.append((title, body, figs))
    return sections, headline


def _beyond_the_paper(data: Path, batch_dir: Path, out: Path, prior, gt,
                      settings: Settings) -> list[tuple]:
    """Glove design and prior-regularised IK sections (their JSON records written)."""
    ev_cfg = settings.evaluation
    design_section, design = _design_section(prior, gt.postures, tuple(ev_cfg.glove_dofs),
                                             ev_cfg.noise_deg, ev_cfg.seed)
    sections = [design_section]
    atomic_write_text(out / "glove_design.json", json.dumps(
        {"units": "deg", **design}, indent=2) + "\n")
    post = _posterior_section(data, batch_dir, out / "prior.npz", gt.ids, settings)
    if post is not None:
        sections.append(post[0])
        atomic_write_text(out / "prior_ik.json", json.dumps(
            {"units": "deg", **post[1]}, indent=2) + "\n")
    return sections


def _view_section(batch_dir: Path, out: Path, settings: Settings):
    """The interactive view of the first converted grasp trial, and its report section.

    Drawn from the batch's own angle table (nothing is solved twice).  Without plotly
    (the ``[viz]`` extra) the view is skipped and the section says so.
    """
    from mocap2joints.calibration.subject import load_subject
    from mocap2joints.evaluation.view import build_view, plotly_available, write_view_html
    from mocap2joints.io.tables import read_angle_table

    title = "Interactive view of one trial"
    if not plotly_available():
        # no log line: the report says so and `mocap2joints demo` prints it once
        return None, (title, "Skipped: plotly is not installed "
                      "(`pip install 'mocap2joints[viz]'` adds it).", [])
    records = []
    for p in sorted((batch_dir / "trials").glob("*.json")):
        rec = json.loads(p.read_text())
        if rec.get("status") == "ok" and (batch_dir / "trials" / f"{p.stem}.csv").is_file():
            records.append(rec)
    grasps = [r for r in records if r.get("role") == "grasp"] or records
    if not grasps:
        return None, (title, "Skipped: no trial was converted.", [])
    rec = grasps[0]
    trial, table_path = str(rec["trial"]), batch_dir / "trials" / f"{rec['trial']}.csv"
    run = json.loads((batch_dir / "run.json").read_text()) if (batch_dir / "run.json").is_file() \
        else {}
    units = ((run.get("inputs") or {}).get(trial) or {}).get("units")
    view = build_view(rec["file"], load_subject(batch_dir / "subjects" / str(rec["subject"])),
                      settings=settings, input_units=units, angles=read_angle_table(table_path),
                      angles_source=f"batch/trials/{trial}.csv")
    path = out / f"view_{trial}.html"
    size = write_view_html(view, path)
    body = (f"[`{path.name}`]({path.name}): trial `{trial}` (subject {rec['subject']}) in 3D, "
            f"measured and model markers, bones, residuals and flags, with its joint angles "
            f"over time ({view.n_frames} frames shown, {size / 1e6:.1f} MB, one file that opens "
            "offline in a browser; `mocap2joints view` makes one for any trial).")
    return path, (title, body, [])


def _design_section(prior, X, measured, noise_deg: float, seed: int, n_random: int = 200):
    """Designed selection glove vs the paper's ``H_s`` vs random choices (report section).

    The designs minimise ``trace(P_p)`` under the prior (noise-free and with
    ``noise_deg``); all are scored by the predicted RMS error ``sqrt(trace(P_p)/n)``
    and by the measured MVE pose error on the ground-truth postures ``X`` (rows, rad).
    """
    from mocap2joints.evaluation.statistics import pose_errors
    from mocap2joints.synergy.design import design_glove, selection_criterion

    dofs = tuple(prior.dofs)
    n, K = len(dofs), len(measured)
    rng = np.random.default_rng(seed)
    rows, record = [], {}
    for noise in (0.0, float(noise_deg)):
        r = np.deg2rad(noise) ** 2
        design = design_glove(prior, sensors=K, noise_deg=noise)
        Yn = rng.normal(0.0, np.sqrt(r), (X.shape[0], K))

        def score(S, Yn=Yn, r=r):
            idx = [dofs.index(d) for d in S]
            H = selection_matrix(S, dofs)
            est = make_estimator("mve", H, r * np.eye(K)).fit(prior)
            err = float(np.mean(np.rad2deg(pose_errors(X, est.predict(X @ H.T + Yn)))))
            pred = float(np.rad2deg(np.sqrt(selection_criterion(prior.covariance, idx,
                                                                noise_var=r) / n)))
            return pred, err

        pairs = [score(tuple(dofs[i] for i in sorted(rng.choice(n, K, replace=False))))
                 for _ in range(n_random)]
        rand = np.array(pairs)
        d_pred, d_err = score(design.sensors)
        s_pred, s_err = score(tuple(measured))
        frac = float(np.mean(rand[:, 0] < s_pred))
        rows.append(f"| {noise:g} | {','.join(design.sensors)}: {d_pred:.2f} / {d_err:.2f} | "
                    f"{s_pred:.2f} / {s_err:.2f} | "
                    f"{np.median(rand[:, 0]):.2f} / {np.median(rand[:, 1]):.2f} | "
                    f"{100 * frac:.0f}% |")
        record[f"noise_{noise:g}deg"] = {
            "designed": {"sensors": list(design.sensors), "predicted_rmse_deg": d_pred,
                         "pose_error_deg": d_err},
            "H_s": {"sensors": list(measured), "predicted_rmse_deg": s_pred,
                    "pose_error_deg": s_err},
            "random_median": {"predicted_rmse_deg": float(np.median(rand[:, 0])),
                              "pose_error_deg": float(np.median(rand[:, 1]))},
            "random_better_than_H_s_pct": 100 * frac, "n_random": n_random}
    body = (f"`mocap2joints design-glove --prior prior.npz --sensors {K}` chooses the {K} joints "
            "whose selection glove minimises the MVE posterior error trace(P_p) under the prior "
            "(exhaustive over all subsets). Each cell: predicted RMS error "
            "sqrt(trace(P_p)/n) / measured MVE pose error on the validation postures [deg]; "
            f"random: median over {n_random} random {K}-joint choices (seed {seed}). The design "
            "is fitted on the prior's postures only, the pose errors are on another subject's "
            "postures.\n\n| noise [deg] | designed | paper's H_s | random (median) | random "
            "choices predicted better than H_s |\n|---|---|---|---|---|\n" + "\n".join(rows))
    return ("Designing the glove (beyond the paper)", body, []), record


def _posterior_section(data: Path, batch_dir: Path, prior_path: Path, ids, settings: Settings,
                       *, n_trials: int = 3, finger: str = "I"):
    """Occluded-finger fill vs the conditional-Gaussian oracle, and sd coverage (report).

    Uses the first ``n_trials`` validation trials that have a synthetic truth
    (``truth/<trial>.csv``): their markers with the ``finger`` markers removed for 1 s
    in the hold, converted with ``--prior`` (the demo's prior, fitted on another
    subject); and, unchanged, with ``--uncertainty`` for the 2-sd coverage.
    """
    from dataclasses import replace

    from mocap2joints.calibration.subject import load_subject
    from mocap2joints.config import PosteriorConfig
    from mocap2joints.io import read_markers
    from mocap2joints.pipeline import process_markers
    from mocap2joints.synergy.priors import load_prior

    prior = load_prior(prior_path)
    rows, inside, fill = [], [], []
    for tid in list(ids)[:n_trials]:
        truth_csv = data / "truth" / f"{tid}.csv"
        files = sorted((data / "trials").glob(f"{tid}.*"))
        info = batch_dir / "trials" / f"{tid}.json"
        if not (truth_csv.is_file() and files and info.is_file()):
            continue
        subject = load_subject(batch_dir / "subjects" / json.loads(info.read_text())["subject"])
        dofs = tuple(subject.model.dof_names)
        truth = _truth_angles(truth_csv, dofs)
        traj = read_markers(files[0])
        if truth is None or truth.shape[0] != traj.n_frames or dofs != tuple(prior.dofs):
            continue
        rate = traj.rate_hz
        occ = slice(int(2 * rate), int(3 * rate))
        pos = traj.positions.copy()
        labels = subject.model.markerset
        hidden = [k for k, name in enumerate(traj.names)
                  if name.split(":")[-1] in labels.names and name.split(":")[-1][0] == finger]
        pos[occ, hidden] = np.nan
        res = process_markers(traj.replace(positions=pos), subject, settings=replace(
            settings, posterior=PosteriorConfig(prior=str(prior_path))))
        u = [i for i, d in enumerate(dofs) if d[0] == finger]
        d = [i for i in range(len(dofs)) if i not in u]
        mu, P = prior.mean, prior.covariance
        G = condition_on(P, d).gain[u]  # P_ud P_dd^-1
        tr = truth[occ]
        oracle = mu[u] + (tr[:, d] - mu[d]) @ G.T
        fill.append((np.mean((res.table.angles[occ][:, u] - tr[:, u]) ** 2),
                     np.mean((oracle - tr[:, u]) ** 2), np.mean((mu[u] - tr[:, u]) ** 2)))
        plain = process_markers(traj, subject, settings=replace(
            settings, posterior=PosteriorConfig(uncertainty=True)))
        sd = np.column_stack([plain.table.quality[f"sd_{n}"] for n in dofs])
        z = np.abs(plain.table.angles - truth) / sd
        inside.append(z[np.isfinite(z)] <= 2)
        rows.append(str(tid))
    if not rows:
        return None
    f, o, m = (float(np.rad2deg(np.sqrt(np.mean([r[k] for r in fill])))) for k in range(3))
    cov = 100 * float(np.mean(np.concatenate(inside)))
    record = {"trials": rows, "finger": finger, "occluded_s": 1.0,
              "filled_rmse_deg": f, "oracle_rmse_deg": o, "prior_mean_rmse_deg": m,
              "sd_coverage_2sd_pct": cov}
    body = (f"Beyond the paper: `convert --prior` on {len(rows)} validation trials "
            f"({', '.join(rows)}; calibrated subject, default settings) with the "
            f"{'index' if finger == 'I' else finger} finger's markers removed for 1 s of "
            f"the hold. Filled DoFs: RMS error {f:.2f} deg, against {o:.2f} deg for the "
            "conditional-Gaussian oracle given the *true* visible DoFs (same prior) and "
            f"{m:.2f} deg for the prior mean. Without occlusion, `--uncertainty`: "
            f"{cov:.1f} % of all angles lie within 2 sd of the truth (95 % expected for "
            "white marker noise only; the sd leaves out model and calibration error).")
    return ("Prior-regularised IK and per-frame uncertainty", body, []), record


def _glove_loo(gt, prior):
    """Leave-one-out glove experiment (returns ``method -> estimates (N, n)``).

    Each posture is estimated with ``H_g`` calibrated (eq. 17, with a per-sensor offset)
    on all the other postures, so no posture is reconstructed with a matrix fitted to it.
    """
    X, Y = gt.postures, gt.readings  # (N, n), (N, m): one posture per row
    N = X.shape[0]

    def estimate(method):
        out = np.empty((N, X.shape[1]))
        for i in range(N):
            keep = np.arange(N) != i
            cal = calibrate_glove(postures=X[keep], readings=Y[keep], offset=True)
            R = gt.R if gt.R is not None else np.diag(cal.rms**2)
            est = make_estimator(method, cal.H, R if method == "mve" else None).fit(prior)
            out[i] = est.predict((Y[i] - cal.offset)[None, :])[0]
        return out

    return estimate


def _glove_note(gt) -> str:
    cal = calibrate_glove(postures=gt.postures, readings=gt.readings, offset=True)
    N = gt.postures.shape[0]
    return (f"Each of the {N} postures is reconstructed with H_g calibrated on the "
            f"other {N - 1} (eq. 17 with a constant offset per sensor, which the "
            "synthetic glove has; the offset is subtracted before estimation), so the figures "
            "are out of sample. In-sample calibration RMS residual per sensor (all postures): "
            f"{', '.join(f'{v:.3g}' for v in cal.rms)} (reading units). R comes from the "
            "fluctuations of the readings about their static-hold means.")


def _is_synthetic(data: Path) -> bool:
    readme = data / "README.md"
    return readme.is_file() and "SYNTHETIC" in readme.read_text(errors="replace")


def _validation_subject(batch_dir: Path, ids):
    """The calibrated subject of the validation trials (for the stick figures)."""
    from mocap2joints.calibration.subject import load_subject

    subjects = set()
    for tid in ids:
        info = batch_dir / "trials" / f"{tid}.json"
        if info.is_file():
            subjects.add(json.loads(info.read_text()).get("subject"))
    subjects.discard(None)
    if len(subjects) != 1 or not (batch_dir / "subjects" / str(next(iter(subjects)))).is_dir():
        return None  # several (or unknown) validation subjects: no single model to draw
    return load_subject(batch_dir / "subjects" / str(subjects.pop()))


def _prior_text(prior) -> str:
    n = int(prior.n_postures or 0)
    evr = prior.explained_variance_ratio
    cum = np.cumsum(evr)
    k90 = int(np.searchsorted(cum, 0.9) + 1)
    return (f"{prior.n_postures} postures ({prior.n_excluded} excluded for missing values). "
            f"Explained variance of the first synergies: "
            f"{', '.join(f'{100 * v:.1f}%' for v in evr[:4])}; {k90} synergies explain 90%. "
            "Normality (paper section 3): "
            f"{normality_text(prior)} With few postures, distances computed from the "
            "sample's own mean and covariance are bounded by (N-1)²/N = "
            f"{(n - 1) ** 2 / n:.1f}, so against chi-square the tail bends away whatever "
            "the data; the Beta reference is the exact law for Gaussian postures.")


def _batch_section(batch, batch_dir: Path):
    import pandas as pd

    summary = pd.read_csv(batch_dir / "summary.csv", comment="#")
    ok = summary[summary.status != "failed"]
    lines = [f"{len(summary)} trials: {int((summary.status == 'ok').sum())} converted, "
             f"{int((summary.status == 'skipped').sum())} unchanged since the last run "
             f"(skipped), {int((summary.status == 'failed').sum())} failed."]
    if len(ok):
        lines.append(f"Frames converged: median {ok.converged_pct.median():.1f}% per trial; "
                     f"marker residual RMS per trial: median p50 {ok.rms_p50_mm.median():.2f} mm, "
                     f"median p95 {ok.rms_p95_mm.median():.2f} mm; gap samples filled: "
                     f"{int(ok.gaps_filled.sum())}.")
    failed = summary[summary.status == "failed"]
    for row in failed.itertuples():
        lines.append(f"- failed `{row.trial}`: {row.error}")
    lines.append("Per-trial tables: `batch/trials/`, summary: `batch/summary.csv`, provenance: "
                 "`batch/run.json`.")
    return ("Batch conversion", "\n\n".join(lines), [])


def _truth_section(data: Path, batch_dir: Path):
    """Static postures of the pipeline vs the synthetic truth (when the dataset has one)."""
    truth_file = data / "truth" / "trials.json"
    if not truth_file.is_file():
        return None
    truth = json.loads(truth_file.read_text())
    rows, dofs = [], None
    for name in ("postures.csv", "validation_postures.csv"):
        path = batch_dir / name
        if not path.is_file():
            continue
        X, ids, meta = read_postures(path)
        if dofs is not None and tuple(meta["dofs"]) != dofs:
            continue  # tables of different DoFs cannot share one column table
        for x, tid in zip(X, ids if ids is not None else [], strict=False):
            t = truth.get(str(tid)) if isinstance(truth, dict) else None
            static = _truth_static(t, meta["dofs"])
            if static is not None:
                rows.append(np.rad2deg(x) - static)
                dofs = tuple(meta["dofs"])
    if not rows or dofs is None:
        return None
    err = np.abs(np.array(rows))
    per_dof = np.nanmean(err, axis=0)
    worst = ", ".join(f"{d} {v:.2f}" for d, v in
                      sorted(zip(dofs, per_dof, strict=True), key=lambda p: -p[1])[:3])
    body = (f"Static postures of {len(rows)} grasp/validation trials against the generator's "
            f"true static postures: mean absolute error {np.nanmean(err):.2f} deg over all "
            f"DoFs (max {np.nanmax(err):.2f} deg); worst DoFs (mean): {worst} deg. "
            "This is the motion-capture pipeline's own error, before any glove.")
    table = "| " + " | ".join(dofs) + " |\n|" + "---|" * len(dofs) + "\n| " + \
        " | ".join(f"{v:.2f}" for v in per_dof) + " |\n"
    return ("Pipeline accuracy on the synthetic truth", body + "\n\n" + table, [])


def _truth_static(t, dofs) -> np.ndarray | None:
    """True static posture [deg] of one trial of ``truth/trials.json`` (synth's layout)."""
    v = t.get("static_posture_deg") if isinstance(t, dict) else None
    if not isinstance(v, dict):
        return None
    try:
        return np.array([float(v[d]) for d in dofs])
    except (KeyError, TypeError, ValueError):
        return None


def _truth_angles(path: Path, dofs) -> np.ndarray | None:
    """True joint angles [rad] of ``truth/<trial>.csv`` in the order ``dofs``.

    The file (synth's layout): ``#`` comment lines, a header ``time,<DoF>,...``, one
    row per frame in degrees.  ``None`` when its DoFs are not ``dofs``.
    """
    with open(path) as fh:
        lines = (line for line in fh if not line.startswith("#"))
        header = next(lines, "").strip().split(",")[1:]
    if sorted(header) != sorted(dofs):
        return None
    A = np.loadtxt(path, delimiter=",", comments="#", skiprows=3, ndmin=2)[:, 1:]
    return np.deg2rad(A[:, [header.index(d) for d in dofs]])
