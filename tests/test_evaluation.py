import numpy as np
import pandas as pd
import pytest
from scipy import stats

from mocap2joints.config import EvaluationConfig
from mocap2joints.conventions import DEFAULT_GLOVE_DOFS, DOF_NAMES
from mocap2joints.errors import DimensionError
from mocap2joints.evaluation.statistics import compare, dof_errors, evaluate_methods, mse, pose_errors
from mocap2joints.io.postures import GroundTruth, write_estimates, write_ground_truth
from mocap2joints.synergy.estimators import MVE, Pinv
from mocap2joints.synergy.glove import selection_matrix, simulate_selection_glove
from mocap2joints.synergy.priors import fit_prior, save_prior

N_DOF = len(DOF_NAMES)
H_S = selection_matrix(DEFAULT_GLOVE_DOFS)


def normal_sample(n, loc, scale, rng):
    """Exactly normal-looking sample: the normal quantiles at (i - 0.5)/n, shuffled."""
    return rng.permutation(stats.norm.ppf((np.arange(n) + 0.5) / n, loc, scale))


def test_error_measures_against_explicit_loops(rng):
    X = rng.normal(size=(40, N_DOF))
    Xh = X + rng.normal(scale=0.1, size=X.shape)
    e = pose_errors(X, Xh)
    np.testing.assert_allclose(e, [np.mean([abs(a - b) for a, b in zip(x, y, strict=True)])
                                   for x, y in zip(X, Xh, strict=True)])
    d = dof_errors(X, Xh)
    for j in range(N_DOF):
        col = [abs(X[i, j] - Xh[i, j]) for i in range(40)]
        assert d["mean"][j] == pytest.approx(np.mean(col))
        assert d["sd"][j] == pytest.approx(stats.tstd(col))
        assert d["max"][j] == max(col)
    assert mse(X, Xh) == pytest.approx(np.mean([np.dot(x - y, x - y)
                                                for x, y in zip(X, Xh, strict=True)]))
    with pytest.raises(DimensionError):
        pose_errors(X, Xh[:, :3])


def test_compare_picks_T_eq_for_normal_samples_with_equal_variances(rng):
    a, b = normal_sample(60, 5.0, 2.0, rng), normal_sample(60, 6.0, 2.0, rng)
    c = compare(a, b)
    assert c.test == "T_eq" and c.symbol == "◊"
    ref = stats.ttest_ind(a, b, equal_var=True)
    assert c.p == pytest.approx(ref.pvalue, rel=1e-12)
    assert c.statistic == pytest.approx(ref.statistic, rel=1e-12)
    assert c.significant == (ref.pvalue < 0.05)


def test_compare_picks_welch_for_normal_samples_with_unequal_variances(rng):
    a, b = normal_sample(60, 5.0, 1.0, rng), normal_sample(80, 5.5, 4.0, rng)
    c = compare(a, b)
    assert c.test == "T_neq" and c.symbol == "‡"
    assert stats.levene(a, b, center="mean").pvalue < 0.05
    assert c.p == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue, rel=1e-12)


def test_compare_picks_mann_whitney_for_heavy_tails(rng):
    a = rng.permutation(stats.t.ppf((np.arange(60) + 0.5) / 60, df=1.2))
    b = normal_sample(60, 0.5, 1.0, rng)
    c = compare(a, b)
    assert c.test == "U" and c.symbol == ""
    assert c.p == pytest.approx(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue,
                                rel=1e-12)
    assert c.normality_p[0] < 0.05 <= c.normality_p[1]


def test_p_floor_and_identical_samples(rng):
    a, b = normal_sample(80, 5.0, 1.0, rng), normal_sample(80, 9.0, 1.0, rng)
    c = compare(a, b)
    assert 0 < c.p < 1e-4 and c.p_reported == 0 and c.p_text == "0 ◊"
    c = compare(a, b, p_floor=0.0)
    assert c.p_reported == c.p and c.p_text.startswith("0.0000")
    z = np.zeros(30)
    c = compare(z, z + 1e-13)
    assert c.test == "none" and c.p_text == "–" and c.significant is None
    c = compare(z, rng.exponential(size=30))  # a constant sample is not normal -> U
    assert c.test == "U" and np.isnan(c.normality_p[0])
    with pytest.raises(DimensionError, match="at least 4"):
        compare(a[:3], b[:3])


@pytest.fixture
def simulated(rng):
    A = rng.normal(size=(N_DOF, N_DOF))
    P = 0.09 * (A @ A.T / N_DOF + 0.02 * np.eye(N_DOF))
    mu = rng.uniform(-0.2, 0.9, N_DOF)
    prior = fit_prior(rng.multivariate_normal(mu, P, size=114))
    X = rng.multivariate_normal(mu, P, size=54)
    Y = simulate_selection_glove(X, measured=DEFAULT_GLOVE_DOFS)
    est = {"mve": MVE(H_S).fit(prior).predict(Y), "pinv": Pinv(H_S).fit().predict(Y)}
    return prior, X, est


def test_evaluate_methods_tables_match_direct_computation(simulated):
    _, X, est = simulated
    ev = evaluate_methods(X, est, measured=DEFAULT_GLOVE_DOFS)
    assert ev.reference == "mve" and ev.methods == ("mve", "pinv")
    assert len(ev.per_dof) == 2 * N_DOF and len(ev.dof_tests) == N_DOF
    Xd = np.rad2deg(X)
    for m, E in est.items():
        d = dof_errors(Xd, np.rad2deg(E))
        sub = ev.per_dof[ev.per_dof.method == m].set_index("dof").loc[list(DOF_NAMES)]
        np.testing.assert_allclose(sub.mean_deg, d["mean"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sub.max_deg, d["max"], rtol=1e-12, atol=1e-12)
        s = ev.summary.set_index("method").loc[m]
        e = pose_errors(Xd, np.rad2deg(E))
        assert s.mean_deg == pytest.approx(e.mean()) and s.max_deg == pytest.approx(e.max())
        assert s.mse_deg2 == pytest.approx(mse(Xd, np.rad2deg(E)))
        np.testing.assert_allclose(ev.pose_errors[m], e)
    # measured DoFs, noise free: both methods return the reading -> untested '–'
    t = ev.dof_tests.set_index("dof")
    for d in DOF_NAMES:
        if d in DEFAULT_GLOVE_DOFS:
            assert t.at[d, "p_text"] == "–" and bool(t.at[d, "measured"])
        else:
            j = DOF_NAMES.index(d)
            c = compare(np.abs(Xd - np.rad2deg(est["mve"]))[:, j],
                        np.abs(Xd - np.rad2deg(est["pinv"]))[:, j])
            assert (t.at[d, "test"], t.at[d, "p"]) == (c.test, c.p)
    pt = ev.pose_tests.iloc[0]
    c = compare(ev.pose_errors.mve, ev.pose_errors.pinv)
    assert (pt.test, pt.p) == (c.test, c.p)
    table = ev.paper_table()
    assert list(table.DoF) == [f"{d}*" if d in DEFAULT_GLOVE_DOFS else d for d in DOF_NAMES]
    assert list(table.columns) == ["DoF", "mve mean±sd", "pinv mean±sd", "mve max", "pinv max",
                                   "p (mve vs pinv)"]


def test_evaluate_methods_excludes_nan_poses_and_checks_inputs(simulated):
    _, X, est = simulated
    bad = {k: v.copy() for k, v in est.items()}
    bad["pinv"][4, 2] = np.nan
    ev = evaluate_methods(X, bad, ids=[f"p{i}" for i in range(54)],
                          config=EvaluationConfig(alpha=0.01))
    assert ev.n_excluded == 1 and "p4" not in ev.pose_errors.index
    assert int(ev.summary.n_poses.iloc[0]) == 53 and ev.meta["alpha"] == 0.01
    with pytest.raises(DimensionError, match="unknown"):
        evaluate_methods(X, est, measured=["XX"])
    with pytest.raises(DimensionError, match="shape"):
        evaluate_methods(X, {"mve": est["mve"][:10]})
    with pytest.raises(DimensionError, match="reference"):
        evaluate_methods(X, est, reference="kalman")


def test_cli_evaluate_end_to_end(simulated, tmp_path):
    from mocap2joints.cli import main

    prior, X, est = simulated
    ids = np.array([f"g{i}" for i in range(54)])
    write_ground_truth(tmp_path / "GT.npz", GroundTruth(postures=X, dofs=DOF_NAMES, ids=ids))
    save_prior(tmp_path / "PRIOR.npz", prior)
    order = np.arange(54)[::-1]  # rows shuffled: aligned back by id
    for m, E in est.items():
        write_estimates(tmp_path / f"{m}.csv", E[order], ids=ids[order], method=m)
    out = tmp_path / "eval"
    code = main(["evaluate", "--truth", str(tmp_path / "GT.npz"),
                 "--estimate", f"mve={tmp_path / 'mve.csv'}",
                 "--estimate", f"pinv={tmp_path / 'pinv.csv'}",
                 "--prior", str(tmp_path / "PRIOR.npz"),
                 "--measured", ",".join(DEFAULT_GLOVE_DOFS), "-o", str(out)])
    assert code == 0
    ref = evaluate_methods(X, est, measured=DEFAULT_GLOVE_DOFS, ids=ids)
    summary = pd.read_csv(out / "pose_summary.csv", comment="#")
    np.testing.assert_allclose(summary.mean_deg, ref.summary.mean_deg, rtol=1e-9)
    np.testing.assert_allclose(summary.mse_deg2, ref.summary.mse_deg2, rtol=1e-9)
    per_dof = pd.read_csv(out / "per_dof.csv", comment="#")
    np.testing.assert_allclose(per_dof.sd_deg, ref.per_dof.sd_deg, rtol=1e-9, atol=1e-9)
    report = (out / "report.md").read_text()
    for fig in ("dof_errors.png", "prior_qq.png", "hands.png"):
        assert (out / fig).read_bytes()[:4] == b"\x89PNG"
        assert f"]({fig})" in report
    assert "TM*" in (out / "tables.md").read_text()
    # a file with an unknown id, and a malformed NAME=FILE, are bad input
    write_estimates(tmp_path / "odd.csv", est["mve"][:3], ids=["g0", "g1", "zz"])
    assert main(["evaluate", "--truth", str(tmp_path / "GT.npz"), "--estimate",
                 f"x={tmp_path / 'odd.csv'}", "-o", str(out)]) == 2
    assert main(["evaluate", "--truth", str(tmp_path / "GT.npz"), "--estimate",
                 str(tmp_path / "mve.csv"), "-o", str(out)]) == 2
