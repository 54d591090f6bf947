"""Statistics beyond the paper: paired tests, Holm, bootstrap CIs, small-sample normality."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from mocap2joints.cli import main
from mocap2joints.conventions import DOF_NAMES
from mocap2joints.evaluation.statistics import (
    bootstrap_ci,
    compare,
    compare_paired,
    evaluate_methods,
    holm,
)
from mocap2joints.io.postures import GroundTruth, write_estimates, write_ground_truth
from mocap2joints.synergy.priors import beta_quantiles, fit_prior, mahalanobis_squared, mardia_test


def test_paired_t_for_normal_differences_wilcoxon_otherwise(rng):
    base = rng.gamma(2.0, 3.0, 40)  # errors vary a lot between poses
    shift = stats.norm.ppf((np.arange(40) + 0.5) / 40, 0.8, 0.3)  # normal differences
    c = compare_paired(base + rng.permutation(shift), base)
    ref = stats.ttest_rel(base + rng.permutation(shift), base)
    assert c.test == "T_paired" and c.symbol == "†"
    a = base + np.sort(shift)
    c, ref = compare_paired(a, base), stats.ttest_rel(a, base)
    assert c.p == pytest.approx(ref.pvalue, rel=1e-12)
    assert c.statistic == pytest.approx(ref.statistic, rel=1e-12)
    heavy = rng.standard_t(1.5, 40) + 0.5  # Cauchy-like differences fail Lilliefors
    c = compare_paired(base + heavy, base)
    assert c.test == "W"
    assert c.p == pytest.approx(stats.wilcoxon(base + heavy, base).pvalue, rel=1e-12)
    assert compare_paired(base, base).test == "none"


def test_pairing_finds_a_consistent_shift_the_unpaired_test_misses(rng):
    base = rng.gamma(2.0, 3.0, 30)  # sd ~4 deg between poses
    a = base + 0.5 + rng.normal(0, 0.2, 30)  # method a: 0.5 deg worse on every pose
    assert compare(a, base).significant is False
    assert compare_paired(a, base).significant is True


def test_holm_against_statsmodels_and_nan_is_ignored(rng):
    from statsmodels.stats.multitest import multipletests

    p = rng.uniform(0, 0.1, 12)
    np.testing.assert_allclose(holm(p), multipletests(p, method="holm")[1], rtol=1e-12)
    q = np.concatenate([p[:5], [np.nan], p[5:]])
    out = holm(q)
    assert np.isnan(out[5])
    np.testing.assert_allclose(np.delete(out, 5), multipletests(p, method="holm")[1])


def test_bootstrap_ci_is_seeded_and_matches_the_t_interval_for_normal_errors():
    rng = np.random.default_rng(3)
    a, b = rng.normal(5.0, 1.0, 400), rng.normal(8.0, 2.0, 400)
    t1 = bootstrap_ci({"a": a, "b": b}, reference="a", n_boot=4000, seed=1)
    assert t1.equals(bootstrap_ci({"a": a, "b": b}, reference="a", n_boot=4000, seed=1))
    for q, x in (("mean a", a), ("a - b", a - b)):
        row = t1.set_index("quantity").loc[q]
        half = 1.96 * x.std(ddof=1) / np.sqrt(len(x))
        assert row.estimate_deg == pytest.approx(x.mean())
        # percentile bootstrap vs normal-theory half width: MC error of the 2.5/97.5 %
        # quantiles over 4000 resamples is a few %: 10 %
        assert row.ci_high_deg - row.ci_low_deg == pytest.approx(2 * half, rel=0.10)
    # coverage over seeds: 95 % intervals of a mean known to be 5 (60 draws each)
    hits = 0
    for s in range(100):
        x = np.random.default_rng(100 + s).normal(5.0, 1.0, 60)
        r = bootstrap_ci({"x": x}, reference="x", n_boot=1000, seed=s).iloc[0]
        hits += r.ci_low_deg <= 5.0 <= r.ci_high_deg
    assert 88 <= hits <= 100  # binomial(100, 0.95): 88 is 3 sd below; bootstrap is ~94 %


def _pair_of_methods(rng, n_pose=30):
    X = rng.normal(0, 0.3, (n_pose, len(DOF_NAMES)))
    good = X + rng.normal(0, 0.02, X.shape)
    bad = X + rng.normal(0, 0.03, X.shape)
    return X, {"mve": good, "pinv": bad}


def test_evaluate_paired_with_holm(rng):
    X, est = _pair_of_methods(rng)
    ev = evaluate_methods(X, est, paired=True, correction="holm")
    assert set(ev.dof_tests.test) <= {"T_paired", "W"}
    np.testing.assert_allclose(ev.dof_tests.p_adjusted, holm(ev.dof_tests.p))
    assert list(ev.dof_tests.significant) == list(ev.dof_tests.p_adjusted < 0.05)
    assert ev.meta["paired"] and ev.meta["correction"] == "holm"
    assert list(ev.bootstrap.quantity) == ["mean mve", "mean pinv", "mve - pinv"]
    diff = ev.bootstrap.set_index("quantity").loc["mve - pinv"]
    assert diff.ci_high_deg < 0  # mve's errors are smaller on every DoF by construction
    # the default stays the paper's procedure, without the new columns
    ev0 = evaluate_methods(X, est)
    assert set(ev0.dof_tests.test) <= {"T_eq", "T_neq", "U"} and "p_adjusted" not in \
        ev0.dof_tests and ev0.bootstrap.empty


def test_cli_evaluate_paired(rng, tmp_path, capsys):
    X, est = _pair_of_methods(rng)
    ids = [f"p{i}" for i in range(len(X))]
    write_ground_truth(tmp_path / "gt.npz", GroundTruth(postures=X, dofs=DOF_NAMES,
                                                          ids=np.array(ids)))
    args = ["evaluate", "--truth", str(tmp_path / "gt.npz"), "--no-figures"]
    for name, E in est.items():
        write_estimates(tmp_path / f"{name}.csv", E, ids=ids)
        args += ["--estimate", f"{name}={tmp_path / f'{name}.csv'}"]
    assert main([*args, "--paired", "--correction", "holm", "--bootstrap", "2000",
                 "-o", str(tmp_path / "ev")]) == 0
    assert "mve - pinv" in capsys.readouterr().out
    ci = pd.read_csv(tmp_path / "ev" / "bootstrap_ci.csv", comment="#")
    assert list(ci.quantity) == ["mean mve", "mean pinv", "mve - pinv"]
    tests = pd.read_csv(tmp_path / "ev" / "dof_tests.csv", comment="#")
    assert "p_adjusted" in tests.columns
    md = (tmp_path / "ev" / "report.md").read_text()
    assert "Bootstrap confidence intervals" in md and "holm-adjusted" in md
    assert main([*args, "--paired", "--bootstrap", "5", "-o", str(tmp_path / "x")]) == 2
    assert main([*args, "-o", str(tmp_path / "plain")]) == 0
    assert not (tmp_path / "plain" / "bootstrap_ci.csv").exists()


# ------------------------------------------------------------------ prior normality
N_POST, P = 24, 15


def test_beta_reference_is_the_law_of_distances_from_the_samples_own_moments():
    d2 = []
    for s in range(150):
        X = np.random.default_rng(s).normal(size=(N_POST, P))
        d2.append(mahalanobis_squared(X, mean=X.mean(0), covariance=np.cov(X, rowvar=False)))
    d2 = np.concatenate(d2)
    scale = (N_POST - 1) ** 2 / N_POST
    beta = stats.beta(P / 2, (N_POST - P - 1) / 2, scale=scale)
    assert stats.kstest(d2, beta.cdf).pvalue > 0.01
    assert stats.kstest(d2, stats.chi2(P).cdf).pvalue < 1e-6  # the large-N limit is wrong
    q = beta_quantiles(N_POST, P)
    np.testing.assert_allclose(q, beta.ppf((np.arange(1, N_POST + 1) - 0.5) / N_POST))
    assert np.all(np.isnan(beta_quantiles(16, 15)))


def test_24_gaussian_postures_no_longer_read_as_non_normal():
    chi_r2, beta_r2, rejected = [], [], 0
    n_seeds = 60
    for s in range(n_seeds):
        X = np.random.default_rng(500 + s).normal(size=(N_POST, P)) @ np.diag(
            np.linspace(0.05, 0.4, P))
        prior = fit_prior(X)
        chi_r2.append(prior.adjusted_r2)
        beta_r2.append(prior.beta_adjusted_r2)
        rejected += prior.mardia.p < 0.05
    assert np.median(chi_r2) < 0.5  # the paper's check: Gaussian data look non-normal
    assert np.median(beta_r2) > 0.85
    # Mardia with its simulated null holds its level: at a true 5 % level the rejections are
    # binomial(60, 0.05) (mean 3); P(>= 10) = 0.0007, so <= 9 is the 99.9 % upper bound
    # (a true level of 10 % would exceed it with probability 0.07; measured: 2 of 60)
    assert stats.binom(n_seeds, 0.05).sf(9) < 1e-3
    assert rejected <= 9


def test_mardia_detects_heavy_tails():
    rejected = sum(mardia_test(np.random.default_rng(s).standard_t(2, size=(N_POST, P))).p
                   < 0.05 for s in range(20))
    assert rejected >= 15
    big = mardia_test(np.random.default_rng(0).normal(size=(150, 4)))
    assert big.method == "asymptotic" and big.p > 0.01
