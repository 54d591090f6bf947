"""The demo: the whole chain on the bundled synthetic sample."""

import json
import warnings

import numpy as np
import pytest

from mocap2joints.dataset.groundtruth import build_ground_truth
from mocap2joints.demo import _glove_loo, run_demo
from mocap2joints.synergy.estimators import make_estimator
from mocap2joints.synergy.glove import calibrate_glove
from mocap2joints.synergy.priors import load_prior


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    with warnings.catch_warnings():  # the demo never uses the deprecated column-oriented API
        warnings.filterwarnings("error", message=".*is deprecated; use ",
                                category=DeprecationWarning)
        return run_demo(out, jobs=2, progress=False)


def test_report_has_every_section_and_figure(demo):
    text = demo.report.read_text()
    for heading in ("Batch conversion", "Pipeline accuracy on the synthetic truth",
                    "Prior (postural synergies)", "noise-free (paper Table 1)",
                    "deg noise (paper Table 2)", "leave-one-out (paper Table 3)"):
        assert heading in text, heading
    assert "**synthetic**" in text
    for rel in ("prior_qq.png", "sim_noise_free/hands.png", "sim_noisy/dof_errors.png",
                "glove/hands.png"):
        assert (demo.out_dir / rel).stat().st_size > 1000
        assert f"]({rel})" in text
    head = json.loads((demo.out_dir / "headline.json").read_text())
    assert head["units"].startswith("deg")


def test_mve_beats_pinv_in_every_experiment(demo):
    # the validation postures come from the prior's population: MVE minimises the MSE
    for key, methods in demo.headline.items():
        assert methods["mve"]["mse_deg2"] < methods["pinv"]["mse_deg2"], key
        assert methods["mve"]["pose_error_mean_deg"] < methods["pinv"]["pose_error_mean_deg"]
    # noise costs MVE accuracy (same postures, same H_s)
    assert demo.headline["sim_noisy"]["mve"]["mse_deg2"] > demo.headline["sim_noise_free"][
        "mve"]["mse_deg2"]


def test_glove_experiment_is_out_of_sample(demo):
    gt = build_ground_truth(demo.out_dir / "batch")
    prior = load_prior(demo.out_dir / "prior.npz")
    est = _glove_loo(gt, prior)("mve")
    i = 3
    keep = np.arange(gt.postures.shape[0]) != i
    cal = calibrate_glove(postures=gt.postures[keep], readings=gt.readings[keep], offset=True)
    manual = make_estimator("mve", cal.H, gt.R).fit(prior).predict(
        (gt.readings[i] - cal.offset)[None, :])[0]
    np.testing.assert_allclose(est[i], manual, atol=1e-12)
    # ... and differs from the in-sample calibration (the posture is not in its own fit)
    cal_all = calibrate_glove(postures=gt.postures, readings=gt.readings, offset=True)
    insample = make_estimator("mve", cal_all.H, gt.R).fit(prior).predict(
        (gt.readings[i] - cal_all.offset)[None, :])[0]
    assert np.abs(est[i] - insample).max() > 1e-6


def test_rerun_resumes_the_batch(demo, capsys):
    again = run_demo(demo.out_dir, jobs=2, progress=False)
    assert "44 trials: 0 converted, 44 unchanged" in again.report.read_text()
    assert again.headline == demo.headline


def _trace_posterior(P, S, r):
    """Oracle: tr(P_o - P_o[:, S] (P_o[S, S] + r I)^-1 P_o[S, :]) by an explicit inverse."""
    S = list(S)
    A = np.linalg.inv(P[np.ix_(S, S)] + r * np.eye(len(S)))
    return float(np.trace(P - P[:, S] @ A @ P[S, :]))


def test_the_designed_glove_is_the_brute_force_optimum_and_beats_H_s(demo):
    """Every 5-subset of the prior's 15 DoFs (3003) scored one by one: the design is the best."""
    import itertools

    design = json.loads((demo.out_dir / "glove_design.json").read_text())
    prior = load_prior(demo.out_dir / "prior.npz")
    P, dofs = np.asarray(prior.covariance), tuple(prior.dofs)
    n = len(dofs)
    assert n == 15
    for key, noise in (("noise_0deg", 0.0), ("noise_7deg", 7.0)):
        rec = design[key]
        r = np.deg2rad(noise) ** 2
        scores = {S: _trace_posterior(P, S, r) for S in itertools.combinations(range(n), 5)}
        assert len(scores) == 3003
        best = min(scores.values())
        chosen = tuple(sorted(dofs.index(d) for d in rec["designed"]["sensors"]))
        assert len(chosen) == 5
        # the design attains the oracle's minimum (to rounding: exact ties may rank either way)
        np.testing.assert_allclose(scores[chosen], best, rtol=1e-9)
        # the reported predicted RMS error is sqrt(trace / n) of that subset [deg]
        np.testing.assert_allclose(rec["designed"]["predicted_rmse_deg"],
                                   np.rad2deg(np.sqrt(best / n)), rtol=1e-9)
        h_s = tuple(dofs.index(d) for d in rec["H_s"]["sensors"])
        np.testing.assert_allclose(rec["H_s"]["predicted_rmse_deg"],
                                   np.rad2deg(np.sqrt(scores[tuple(sorted(h_s))] / n)),
                                   rtol=1e-9)
        assert rec["designed"]["predicted_rmse_deg"] <= rec["H_s"]["predicted_rmse_deg"]
        assert rec["designed"]["predicted_rmse_deg"] <= rec["random_median"][
            "predicted_rmse_deg"]
    assert "Designing the glove" in demo.report.read_text()


def test_report_links_the_view_of_one_trial(demo):
    pytest.importorskip("plotly", reason="the [viz] extra (plotly) is not installed")
    text = demo.report.read_text()
    assert "Interactive view of one trial" in text
    assert demo.view is not None and f"]({demo.view.name})" in text
    html = demo.view.read_text()
    assert demo.view.stat().st_size > 1e6 and 'id="m2j-data"' in html  # plotly.js inline
    assert "batch/trials/S1_g001.csv" in html  # drawn from the batch's own table


def test_demo_without_plotly_skips_the_view_and_says_so(demo, tmp_path, monkeypatch):
    from mocap2joints.config import Settings
    from mocap2joints.demo import _view_section
    from mocap2joints.evaluation import view

    monkeypatch.setattr(view, "plotly_available", lambda: False)
    path, (title, body, figs) = _view_section(demo.out_dir / "batch", tmp_path, Settings())
    assert path is None and "Skipped: plotly is not installed" in body and "[viz]" in body
    assert list(tmp_path.iterdir()) == []


def test_prior_regularised_ik_is_reported_against_its_oracle(demo):
    rec = json.loads((demo.out_dir / "prior_ik.json").read_text())
    assert len(rec["trials"]) == 3
    # filling from the prior is far better than its mean and near the oracle that knows
    # the true visible DoFs (the visible DoFs carry the pipeline's ~0.3 deg error)
    assert rec["filled_rmse_deg"] < 0.3 * rec["prior_mean_rmse_deg"]
    assert rec["filled_rmse_deg"] < rec["oracle_rmse_deg"] + 1.0
    assert 90 <= rec["sd_coverage_2sd_pct"] <= 100
    assert "Prior-regularised IK" in demo.report.read_text()
