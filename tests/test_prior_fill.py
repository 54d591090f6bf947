"""Prior-regularised IK (occluded DoFs from the synergy prior) and per-frame sd."""

from dataclasses import replace

import numpy as np
import pytest

from mocap2joints.calibration.subject import Subject
from mocap2joints.cli import main
from mocap2joints.config import FilterConfig, PosteriorConfig, Settings
from mocap2joints.ik.posterior import conditional_fill
from mocap2joints.io import read_angle_table, write_markers
from mocap2joints.kinematics.model import HandModel
from mocap2joints.pipeline import process_markers
from mocap2joints.synergy.priors import fit_prior, save_prior
from mocap2joints.synth import synthesize

RATE = 48.0  # the "sample" profile


@pytest.fixture(scope="module")
def ds():
    return synthesize(2, "sample")


@pytest.fixture(scope="module")
def prior_file(ds, tmp_path_factory):
    """Prior from the true static postures of grasps 2.. (trial 1 is held out)."""
    grasps = ds.by_role("grasp")
    X = np.array([g.q_rel[g.static_frames].mean(axis=0) for g in grasps[1:]])
    path = tmp_path_factory.mktemp("prior") / "prior.npz"
    save_prior(path, fit_prior(X))
    return path


def subject_of(ds, trial):
    s = ds.subjects[trial.subject]
    return Subject(HandModel(s.urdf, s.markerset, source="true"), s.q_ref, name=trial.subject)


def occlude(trial, prefix, frames):
    pos = trial.markers.positions.copy()
    for k, name in enumerate(trial.markers.names):
        if name.startswith(prefix):
            pos[frames, k] = np.nan
    return trial.markers.replace(positions=pos)


def test_conditional_fill_is_the_conditional_gaussian(rng):
    n = 6
    A = rng.normal(size=(n, n))
    P = A @ A.T + 0.5 * np.eye(n)
    mu = rng.normal(size=n)
    X = rng.multivariate_normal(mu, P, size=5)
    det = np.ones((5, n), bool)
    det[:2, [1, 4]] = False
    det[2, 0] = False
    det[4] = False  # nothing determined: stays NaN
    Xin = np.where(det, X, np.nan)
    S = np.stack([np.diag(rng.uniform(0.01, 0.02, n)) for _ in range(5)])
    S = np.where(det[:, :, None] & det[:, None, :], S, np.nan)
    out, was, cov = conditional_fill(Xin, det, mu, P, ik_cov=S)
    for t in range(4):
        d, u = np.flatnonzero(det[t]), np.flatnonzero(~det[t])
        if not u.size:
            assert not was[t].any() and np.array_equal(out[t], X[t])
            continue
        G = P[np.ix_(u, d)] @ np.linalg.inv(P[np.ix_(d, d)])
        np.testing.assert_allclose(out[t, u], mu[u] + G @ (X[t, d] - mu[d]), atol=1e-12)
        np.testing.assert_array_equal(out[t, d], X[t, d])  # determined DoFs untouched
        cond = P[np.ix_(u, u)] - G @ P[np.ix_(d, u)]
        np.testing.assert_allclose(cov[t][np.ix_(u, u)],
                                   cond + G @ S[t][np.ix_(d, d)] @ G.T, atol=1e-12)
        assert was[t, u].all() and not was[t, d].any()
    assert np.isnan(out[4]).all() and not was[4].any()
    # limits clip the filled values only
    lo, hi = np.full(n, -0.1), np.full(n, 0.1)
    out2, _, _ = conditional_fill(Xin, det, mu, P, lower=lo, upper=hi)
    assert np.all(np.abs(out2[was]) <= 0.1 + 1e-15)
    np.testing.assert_array_equal(out2[det], Xin[det])


def test_fully_visible_data_is_not_biased_by_the_prior(ds, prior_file):
    """Every marker in every frame (0.5 mm noise): ``--prior`` changes nothing."""
    trial = ds.by_role("grasp")[0]
    subj = subject_of(ds, trial)
    rng = np.random.default_rng(7)
    pos = trial.clean + rng.normal(0.0, 0.5e-3, trial.clean.shape)
    assert np.isfinite(pos).all()  # fully visible: no gap for the prior to fill
    markers = trial.markers.replace(positions=pos)
    plain = process_markers(markers, subj)
    withp = process_markers(markers, subj, settings=replace(
        Settings(), posterior=PosteriorConfig(prior=str(prior_file))))
    # the pipeline determined every DoF in every frame, with and without the prior
    assert np.isfinite(plain.table.angles).all() and np.isfinite(withp.table.angles).all()
    assert plain.table.quality["converged"].all()
    assert withp.table.quality["prior_filled"].sum() == 0
    assert withp.summary["posterior"]["prior_filled_dof_frames"] == 0
    # determined DoFs keep their marker-only solution exactly ...
    np.testing.assert_array_equal(withp.table.angles, plain.table.angles)
    # ... so the bound (RMS < 0.1 deg) holds with room to spare
    diff = np.rad2deg(withp.table.angles - plain.table.angles)
    assert np.sqrt(np.mean(diff**2)) < 0.1


@pytest.mark.parametrize("finger,dofs", [("I", ("IA", "IM", "IP")), ("R", ("RA", "RM", "RP"))])
def test_a_finger_occluded_for_1s_is_filled_close_to_the_conditional_gaussian_oracle(
        ds, prior_file, finger, dofs):
    from mocap2joints.synergy.priors import load_prior

    prior = load_prior(prior_file)
    trial = ds.by_role("grasp")[0]
    occ = slice(int(2 * RATE), int(3 * RATE))  # 1 s during the hold
    res = process_markers(occlude(trial, finger, occ), subject_of(ds, trial),
                          settings=replace(Settings(), posterior=PosteriorConfig(
                              prior=str(prior_file))))
    names = list(res.table.dof_names)
    u = [names.index(d) for d in dofs]
    d = [i for i in range(len(names)) if i not in u]
    assert np.all(res.table.quality["prior_filled"][occ] == len(u))
    assert res.summary["posterior"]["prior_filled_dof_frames"] == len(u) * (occ.stop - occ.start)
    truth = trial.q_rel[occ]
    mu, P = prior.mean, prior.covariance
    G = P[np.ix_(u, d)] @ np.linalg.inv(P[np.ix_(d, d)])
    oracle = mu[u] + (truth[:, d] - mu[d]) @ G.T  # from the TRUE visible DoFs

    def rms(E):
        return float(np.rad2deg(np.sqrt(np.mean(E**2))))

    e_fill = rms(res.table.angles[occ][:, u] - truth[:, u])
    e_oracle = rms(oracle - truth[:, u])
    e_mean = rms(mu[u] - truth[:, u])
    # the visible DoFs carry the IK's ~0.5 deg error, amplified by the conditional's gain:
    # within 1 deg of the oracle (measured: index 2.3 vs 2.0, ring 4.5 vs 4.2), and far
    # better than the prior mean alone (~25 deg)
    assert e_fill <= e_oracle + 1.0, (e_fill, e_oracle)
    assert e_fill < 0.3 * e_mean
    # the sd of the filled DoFs covers their error (prior spread + propagated IK noise)
    sd = np.column_stack([res.table.quality[f"sd_{n}"] for n in dofs])[occ]
    inside = np.mean(np.abs(res.table.angles[occ][:, u] - truth[:, u]) <= 2 * sd)
    assert inside > 0.8, inside


def test_sd_coverage_at_half_a_millimetre_without_filter(ds):
    """2-sd intervals hold the true angle 93-97 % of the time, over all DoFs."""
    rng = np.random.default_rng(0)
    settings = replace(Settings(), filter=FilterConfig(kind="none"),
                       posterior=PosteriorConfig(uncertainty=True),
                       gaps=replace(Settings().gaps, max_gap_s=0.0))
    inside, sigmas = [], []
    for trial in ds.by_role("grasp")[:2]:
        pos = trial.clean + rng.normal(0.0, 0.5e-3, trial.clean.shape)  # known noise
        res = process_markers(trial.markers.replace(positions=pos), subject_of(ds, trial),
                              settings=settings)
        sd = np.column_stack([res.table.quality[f"sd_{n}"] for n in res.table.dof_names])
        z = np.abs(res.table.angles - trial.q_rel) / sd
        assert np.isfinite(z).mean() > 0.99
        inside.append(z[np.isfinite(z)] <= 2.0)
        sigmas.append(res.summary["posterior"]["marker_noise_mm"])
    coverage = float(np.mean(np.concatenate(inside)))
    # 8100 angle samples (strongly correlated within a frame): the target band itself
    assert 0.93 <= coverage <= 0.97, coverage
    np.testing.assert_allclose(sigmas, 0.5, rtol=0.05)  # estimated from the residuals


def test_undetermined_dofs_have_nan_sd_without_a_prior(ds):
    trial = ds.by_role("grasp")[0]
    occ = slice(60, 80)
    res = process_markers(occlude(trial, "R", occ), subject_of(ds, trial), settings=replace(
        Settings(), posterior=PosteriorConfig(uncertainty=True, marker_noise_mm=0.5)))
    assert "prior_filled" not in res.table.quality
    assert np.isnan(res.table.quality["sd_RM"][occ]).all()
    assert np.isfinite(res.table.quality["sd_IM"][occ]).all()
    assert res.summary["posterior"]["marker_noise_mm"] == 0.5


def test_cli_convert_with_prior_and_units(ds, prior_file, tmp_path, capsys):
    trial = ds.by_role("grasp")[0]
    s = ds.subjects[trial.subject]
    (tmp_path / "m.urdf").write_text(s.urdf)
    (tmp_path / "m.yaml").write_text(s.markerset.to_yaml())
    write_markers(tmp_path / "t.trc", occlude(trial, "I", slice(96, 144)))
    base = ["convert", str(tmp_path / "t.trc"), "--model", str(tmp_path / "m.urdf"),
            "--markers", str(tmp_path / "m.yaml"), "--no-plots"]
    assert main([*base, "--prior", str(prior_file), "-o", str(tmp_path / "deg.csv")]) == 0
    assert main([*base, "--prior", str(prior_file), "--units", "rad",
                 "-o", str(tmp_path / "rad.csv")]) == 0
    deg, rad = read_angle_table(tmp_path / "deg.csv"), read_angle_table(tmp_path / "rad.csv")
    np.testing.assert_allclose(deg.quality["sd_IM"], rad.quality["sd_IM"], rtol=1e-8,
                               equal_nan=True)
    text = (tmp_path / "deg.csv").read_text()
    assert '"sd_IM": "deg"' in text and '"prior_filled": "count"' in text
    import csv

    rows = list(csv.DictReader(ln for ln in text.splitlines() if not ln.startswith("#")))
    np.testing.assert_allclose([float(r["sd_IM"]) for r in rows],
                               np.rad2deg(rad.quality["sd_IM"]), rtol=1e-8)
    assert int(deg.quality["prior_filled"].sum()) == 3 * 48
    assert np.isfinite(deg.angles).all()
    # a prior over other DoFs is refused with one line, before any output
    np.savez(tmp_path / "bad.npz", dofs=np.array(["a", "b"]), mean=np.zeros(2),
             covariance=np.eye(2))
    capsys.readouterr()
    assert main([*base, "--prior", str(tmp_path / "bad.npz"), "-o", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "prior's DoFs do not match" in err and err.count("\n") == 1
    assert not (tmp_path / "x.csv").exists()


def test_default_settings_keep_the_earlier_batch_stamp():
    import hashlib
    import json

    s = Settings()
    data = {k: v for k, v in s.to_dict().items() if k in Settings.PROCESSING and k != "posterior"}
    old = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()
    assert s.digest(Settings.PROCESSING) == old
    withp = replace(s, posterior=PosteriorConfig(uncertainty=True))
    assert withp.digest(Settings.PROCESSING) != old


def test_cli_batch_with_prior(tmp_path, capsys):
    from mocap2joints.synth.writer import write_dataset

    small = synthesize(4, "sample", n_grasps=2, n_validation=0)
    write_dataset(small, tmp_path / "ds")
    X = np.array([g.q_rel[g.static_frames].mean(axis=0) for g in synthesize(
        5, "sample", n_validation=0).by_role("grasp")])
    save_prior(tmp_path / "p.npz", fit_prior(X))
    args = ["batch", str(tmp_path / "ds"), "-o", str(tmp_path / "out"), "--jobs", "0", "-q",
            "--prior", str(tmp_path / "p.npz")]
    assert main(args) == 0
    t = read_angle_table(tmp_path / "out" / "trials" / "S1_g001.csv")
    assert "prior_filled" in t.quality and "sd_TM" in t.quality
    assert np.nanmedian(np.rad2deg(t.quality["sd_IM"])) < 5
    capsys.readouterr()
    assert main(args) == 0
    assert "0 converted, 4 skipped" in capsys.readouterr().out
    save_prior(tmp_path / "p.npz", fit_prior(X[:-1]))  # the prior changed: re-converted
    assert main(args) == 0
    assert "4 converted, 0 skipped" in capsys.readouterr().out
