"""Glove design: exhaustive vs brute-force oracle, greedy + swaps, held-out Monte Carlo."""

import itertools
import json

import numpy as np
import pytest

from mocap2joints.cli import main
from mocap2joints.conventions import DEFAULT_GLOVE_DOFS, DOF_NAMES
from mocap2joints.errors import ConfigError, DimensionError
from mocap2joints.io.glove import read_H
from mocap2joints.synergy.design import design_glove, selection_criterion
from mocap2joints.synergy.estimators import MVE
from mocap2joints.synergy.glove import selection_matrix
from mocap2joints.synergy.priors import fit_prior, save_prior


def synergy_gaussian(rng, n_latent=4):
    """A low-rank-plus-noise covariance like a synergy prior [rad^2]."""
    A = rng.normal(size=(15, n_latent)) * 0.2
    P = A @ A.T + np.diag(rng.uniform(0.02, 0.08, 15) ** 2)
    return rng.uniform(-0.2, 0.8, 15), P


def prior_of(rng, mu, P, n=3000):
    return fit_prior(rng.multivariate_normal(mu, P, size=n))


@pytest.mark.parametrize("criterion,noise", [("trace", 0.0), ("trace", 5.0), ("logdet", 5.0)])
def test_exhaustive_search_is_the_brute_force_optimum_of_the_mve_posterior(rng, criterion,
                                                                           noise):
    prior = prior_of(rng, *synergy_gaussian(rng), n=200)
    r = np.deg2rad(noise) ** 2
    cand = DOF_NAMES[2:12]  # 10 candidates: C(10, 3) = 120 subsets
    oracle = {}
    for S in itertools.combinations(range(2, 12), 3):  # independent: the MVE class, eq. 13
        Pp = MVE(selection_matrix([DOF_NAMES[i] for i in S]), r * np.eye(3)).fit(
            prior).posterior_cov_
        oracle[S] = np.trace(Pp) if criterion == "trace" else np.linalg.slogdet(Pp)[1]
    d = design_glove(prior, sensors=3, noise_deg=noise, criterion=criterion, candidates=cand)
    best = min(oracle, key=oracle.get)
    assert d.search == "exhaustive" and d.n_evaluated == len(oracle) == 120
    assert d.sensors == tuple(DOF_NAMES[i] for i in best)
    assert d.value == pytest.approx(oracle[best], rel=1e-9, abs=1e-12)
    second = sorted(oracle.values())[1]
    assert d.runners_up[1][1] == pytest.approx(second, rel=1e-9, abs=1e-12)
    assert [v for _, v in d.runners_up] == sorted(v for _, v in d.runners_up)
    Pp = MVE(d.H, r * np.eye(3)).fit(prior).posterior_cov_
    np.testing.assert_allclose(d.posterior_sd**2, np.clip(np.diag(Pp), 0, None), atol=1e-14)


def test_greedy_with_swaps_reaches_a_swap_local_optimum_near_the_exhaustive_one():
    for seed in range(5):
        rng = np.random.default_rng(seed)
        prior = prior_of(rng, *synergy_gaussian(rng), n=200)
        ex = design_glove(prior, sensors=5)
        gr = design_glove(prior, sensors=5, max_subsets=10)
        assert gr.search == "greedy+swap" and gr.n_evaluated < ex.n_evaluated
        assert gr.value <= 1.001 * ex.value  # (equal on these seeds; not guaranteed)
        # no single exchange improves it (checked independently of the search)
        S = [DOF_NAMES.index(s) for s in gr.sensors]
        for a, b in itertools.product(S, set(range(15)) - set(S)):
            T = sorted(set(S) - {a} | {b})
            assert selection_criterion(prior.covariance, T) >= gr.value - 1e-15


def test_designed_glove_on_held_out_postures_matches_its_prediction_and_beats_H_s():
    rng = np.random.default_rng(7)
    mu, P = synergy_gaussian(rng)
    prior = prior_of(rng, mu, P)  # fitted on 3000 training postures
    noise = 3.0
    r = np.deg2rad(noise) ** 2
    d = design_glove(prior, sensors=5, noise_deg=noise)
    X = rng.multivariate_normal(mu, P, size=20000)  # held out, from the same Gaussian
    results = {}
    for name, H in (("designed", d.H), ("H_s", selection_matrix(DEFAULT_GLOVE_DOFS))):
        Y = X @ H.T + rng.normal(0, np.sqrt(r), (len(X), 5))
        est = MVE(H, r * np.eye(5)).fit(prior)
        mse = float(np.mean(np.sum((est.predict(Y) - X) ** 2, axis=1)))
        results[name] = (mse, float(np.trace(est.posterior_cov_)))
    mse, predicted = results["designed"]
    assert predicted == pytest.approx(d.value, rel=1e-9)
    # MC sd of the mean of ||e||^2 over 20000 draws is < 1 %; the prior is estimated from
    # 3000 postures (a few % on the posterior): 5 %
    assert mse == pytest.approx(predicted, rel=0.05)
    assert d.value < results["H_s"][1] and mse < results["H_s"][0]


def test_design_input_errors(rng):
    prior = prior_of(rng, *synergy_gaussian(rng), n=200)
    with pytest.raises(ConfigError, match="logdet needs --noise-deg"):
        design_glove(prior, sensors=5, criterion="logdet")
    for bad in (0, 16, True):
        with pytest.raises(ConfigError, match="--sensors"):
            design_glove(prior, sensors=bad)
    with pytest.raises(ConfigError, match="--noise-deg"):
        design_glove(prior, sensors=2, noise_deg=-1.0)
    with pytest.raises(DimensionError, match="unknown DoFs XX"):
        design_glove(prior, sensors=2, candidates=["TM", "XX"])
    with pytest.raises(ConfigError, match="1..3"):
        design_glove(prior, sensors=4, candidates=["TM", "IM", "MM"])
    d = design_glove(prior, sensors=2, candidates=["TM", "IM", "MM"])
    assert set(d.sensors) <= {"TM", "IM", "MM"} and d.n_evaluated == 3


def test_cli_design_glove_writes_a_selection_H_and_the_ranking(rng, tmp_path, capsys):
    prior = prior_of(rng, *synergy_gaussian(rng), n=200)
    save_prior(tmp_path / "p.npz", prior)
    out = tmp_path / "H.csv"
    assert main(["design-glove", "--prior", str(tmp_path / "p.npz"), "--sensors", "5",
                 "--noise-deg", "2", "-o", str(out)]) == 0
    H, sensors, offset = read_H(out)
    assert np.array_equal(H, selection_matrix(sensors)) and not offset.any()
    assert "# units: rad" in out.read_text()
    rec = json.loads(out.with_suffix(".json").read_text())
    d = design_glove(prior, sensors=5, noise_deg=2.0)
    assert rec["sensors"] == list(d.sensors) == list(sensors)
    assert rec["expected_sd_deg"]["TR"] == pytest.approx(np.rad2deg(d.posterior_sd[0]))
    assert len(rec["runners_up"]) == 10 and rec["runners_up"][0]["sensors"] == rec["sensors"]
    assert rec["paper_H_s"]["value"] >= rec["value"]
    assert "paper's H_s" in capsys.readouterr().out
    # an estimate with the designed H.csv runs (readings are the joint angles in rad)
    for argv, msg in ((["--criterion", "logdet"], "needs --noise-deg"),
                      (["--candidates", "TM,QQ"], "unknown DoFs QQ")):
        capsys.readouterr()
        assert main(["design-glove", "--prior", str(tmp_path / "p.npz"), "--sensors", "2",
                     *argv, "-o", str(tmp_path / "bad.csv")]) == 2
        assert msg in capsys.readouterr().err
        assert not (tmp_path / "bad.csv").exists()
    before = (tmp_path / "p.json").read_bytes()
    assert main(["design-glove", "--prior", str(tmp_path / "p.npz"), "--sensors", "2",
                 "-o", str(tmp_path / "p.csv")]) == 2  # p.json is the prior's sidecar
    assert (tmp_path / "p.json").read_bytes() == before and not (tmp_path / "p.csv").exists()
