import numpy as np
import pytest
from scipy.linalg import null_space

from mocap2joints.conventions import DEFAULT_GLOVE_DOFS, DOF_NAMES
from mocap2joints.errors import ConfigError, DimensionError, EstimatorError, NotFittedError
from mocap2joints.io.glove import write_H, write_R, write_readings
from mocap2joints.io.postures import GroundTruth, read_estimates, write_ground_truth
from mocap2joints.synergy.estimators import (
    ESTIMATORS,
    MVE,
    Conditional,
    PdfMax,
    Pinv,
    make_estimator,
)
from mocap2joints.synergy.glove import selection_matrix, simulate_selection_glove
from mocap2joints.synergy.priors import fit_prior, save_prior

N_DOF = len(DOF_NAMES)
H_S = selection_matrix(DEFAULT_GLOVE_DOFS)


def random_prior(rng, n=N_DOF):
    A = rng.normal(size=(n, n))
    P = 0.09 * (A @ A.T / n + 0.02 * np.eye(n))
    return rng.uniform(-0.3, 1.0, n), P


def random_H(rng, m=5):
    return rng.normal(size=(m, N_DOF))


def eq7_null_space(mu, P, H, Y):
    """Paper eq. 7: constrained pdf maximum written with the null space of H."""
    Hp = np.linalg.pinv(H)
    N = null_space(H)
    Pi = np.linalg.inv(P)
    G = N @ np.linalg.solve(N.T @ Pi @ N, N.T @ Pi)
    return ((np.eye(len(mu)) - G) @ Hp @ Y.T).T + G @ mu


def eq12_information_form(mu, P, H, R, Y):
    """Paper eq. 12 with explicit inverses (valid for R > 0)."""
    Ri = np.linalg.inv(R)
    Pp = np.linalg.inv(np.linalg.inv(P) + H.T @ Ri @ H)
    return (Pp @ (H.T @ Ri @ Y.T + (np.linalg.inv(P) @ mu)[:, None])).T, Pp


@pytest.mark.parametrize("selection", [True, False])
def test_pdfmax_eq9_equals_the_null_space_form_eq7(rng, selection):
    mu, P = random_prior(rng)
    H = H_S if selection else random_H(rng)
    Y = rng.normal(size=(50, H.shape[0]))
    X = PdfMax(H).fit_from(mu, P).predict(Y)
    np.testing.assert_allclose(X, eq7_null_space(mu, P, H, Y), atol=1e-9)
    np.testing.assert_allclose(X @ H.T, Y, atol=1e-10)  # reproduces the readings exactly
    np.testing.assert_allclose(MVE(H, np.zeros((H.shape[0],) * 2)).fit_from(mu, P).predict(Y), X,
                               atol=1e-12)


def test_mve_eq15_equals_the_information_form_eq12(rng):
    mu, P = random_prior(rng)
    H = random_H(rng)
    A = rng.normal(size=(5, 5))
    R = 0.01 * (A @ A.T + 0.1 * np.eye(5))
    Y = rng.normal(size=(40, 5))
    est = MVE(H, R).fit_from(mu, P)
    X12, Pp12 = eq12_information_form(mu, P, H, R, Y)
    np.testing.assert_allclose(est.predict(Y), X12, atol=1e-9)
    np.testing.assert_allclose(est.posterior_cov_, Pp12, atol=1e-11)
    np.testing.assert_allclose(est.posterior_sd_, np.sqrt(np.diag(Pp12)), atol=1e-10)
    # scalar and diagonal forms of R
    d = np.full(5, 0.02)
    np.testing.assert_allclose(MVE(H, d).fit_from(mu, P).predict(Y),
                               MVE(H, 0.02).fit_from(mu, P).predict(Y), atol=0)
    np.testing.assert_allclose(MVE(H, d).fit_from(mu, P).predict(Y),
                               eq12_information_form(mu, P, H, np.diag(d), Y)[0], atol=1e-9)


def test_conditional_eq11_equals_pdfmax_for_a_selection_matrix(rng):
    mu, P = random_prior(rng)
    Y = rng.normal(size=(30, 5))
    cond = Conditional(H_S).fit_from(mu, P)
    pdf = PdfMax(H_S).fit_from(mu, P)
    X = cond.predict(Y)
    np.testing.assert_allclose(X, pdf.predict(Y), atol=1e-10)
    idx = [DOF_NAMES.index(d) for d in DEFAULT_GLOVE_DOFS]
    np.testing.assert_array_equal(X[:, idx], Y)  # measured components are the readings
    # textbook conditional Gaussian with explicit blocks
    rest = [i for i in range(N_DOF) if i not in idx]
    x2 = mu[rest] + (P[np.ix_(rest, idx)] @ np.linalg.inv(P[np.ix_(idx, idx)])
                     @ (Y - mu[idx]).T).T
    np.testing.assert_allclose(X[:, rest], x2, atol=1e-10)
    np.testing.assert_allclose(cond.posterior_cov_, pdf.posterior_cov_, atol=1e-10)
    with pytest.raises(EstimatorError, match="selection matrix"):
        Conditional(random_H(rng)).fit_from(mu, P)


@pytest.mark.parametrize("R_scale", [0.0, 1e-4, 1e-1])
def test_posterior_covariance_is_symmetric_psd_and_below_the_prior(rng, R_scale):
    mu, P = random_prior(rng)
    H = random_H(rng)
    est = MVE(H, R_scale * np.eye(5)).fit_from(mu, P)
    Pp = est.posterior_cov_
    scale = np.abs(P).max()
    np.testing.assert_array_equal(Pp, Pp.T)
    assert np.linalg.eigvalsh(Pp)[0] > -1e-12 * scale
    assert np.linalg.eigvalsh(P - Pp)[0] > -1e-12 * scale
    if R_scale == 0:  # eq. 16: no uncertainty left along the measured directions
        np.testing.assert_allclose(H @ Pp @ H.T, 0, atol=1e-11 * scale)
        assert np.sum(np.linalg.eigvalsh(Pp) > 1e-9 * scale) == N_DOF - 5


def test_mve_is_continuous_as_R_goes_to_zero(rng):
    mu, P = random_prior(rng)
    H = random_H(rng)
    Y = rng.normal(size=(20, 5))
    X0 = PdfMax(H).fit_from(mu, P).predict(Y)
    gaps = [np.abs(MVE(H, eps * np.eye(5)).fit_from(mu, P).predict(Y) - X0).max()
            for eps in (1e-2, 1e-4, 1e-6, 1e-8)]
    assert all(b < a / 50 for a, b in zip(gaps, gaps[1:], strict=False))  # O(eps)
    assert gaps[-1] < 1e-6


def test_monte_carlo_mse_of_mve_is_trace_of_posterior_and_beats_pinv(rng):
    mu, P = random_prior(rng)
    N = 20000
    X = rng.multivariate_normal(mu, P, size=N)
    sd = np.deg2rad(7)
    Y = simulate_selection_glove(X, measured=DEFAULT_GLOVE_DOFS, noise_sd_rad=sd, rng=rng)
    mve = MVE(H_S, sd**2 * np.eye(5)).fit_from(mu, P)
    e_mve = np.sum((mve.predict(Y) - X) ** 2, axis=1)
    e_pinv = np.sum((Pinv(H_S).fit().predict(Y) - X) ** 2, axis=1)
    assert e_mve.mean() < e_pinv.mean()
    # x - x_hat ~ N(0, P_p) exactly, so ||e||^2 has mean tr(P_p) and variance 2 tr(P_p^2):
    # the Monte-Carlo MSE is within 5 standard errors sqrt(2 tr(P_p^2) / N).
    Pp = mve.posterior_cov_
    se = np.sqrt(2 * np.trace(Pp @ Pp) / N)
    assert abs(e_mve.mean() - np.trace(Pp)) < 5 * se
    # and each DoF's error variance matches diag(P_p): (N-1) s^2 / sigma^2 ~ chi2(N-1)
    s2 = (mve.predict(Y) - X).var(axis=0, ddof=1)
    assert np.max(np.abs(s2 / np.diag(Pp) - 1)) < 5 * np.sqrt(2 / (N - 1))


def test_pinv_is_the_moore_penrose_solution(rng):
    H = random_H(rng)
    Y = rng.normal(size=(10, 5))
    est = Pinv(H).fit()
    np.testing.assert_allclose(est.predict(Y), Y @ np.linalg.pinv(H).T, atol=1e-12)
    np.testing.assert_array_equal(Pinv(H_S).fit().predict(Y), Y @ H_S)  # H_s^+ = H_s^T
    assert not hasattr(est, "posterior_sd_")


def test_ill_conditioned_measurements_name_the_condition_number(rng):
    mu, P = random_prior(rng)
    H = random_H(rng)
    H[4] = H[3]  # two identical sensors, noise-free
    with pytest.raises(EstimatorError, match="condition number"):
        MVE(H).fit_from(mu, P)
    with pytest.raises(EstimatorError, match="condition number"):
        Pinv(H).fit()
    est = MVE(H, regularisation=1e-6).fit_from(mu, P)
    assert np.all(np.isfinite(est.predict(rng.normal(size=(3, 5)))))
    with pytest.raises(EstimatorError, match="not symmetric"):
        MVE(H_S, np.triu(np.ones((5, 5)))).fit_from(mu, P)


def test_predict_is_vectorised_and_checks_shapes(rng):
    mu, P = random_prior(rng)
    Y = rng.normal(size=(100, 5))
    for name in ("mve", "pdfmax", "conditional", "pinv"):
        est = make_estimator(name, H_S, 0.01 * np.eye(5) if name == "mve" else None)
        with pytest.raises(NotFittedError, match="not fitted") as exc:
            est.predict(Y)
        assert isinstance(exc.value, EstimatorError)  # the estimator error family
        est.fit_from(mu, P)
        X = est.predict(Y)
        assert X.shape == (100, N_DOF)
        np.testing.assert_allclose(np.array([est.predict(y) for y in Y]), X, atol=1e-14)
        np.testing.assert_allclose(X, est.offset_ + Y @ est.gain_.T, atol=1e-14)
        with pytest.raises(DimensionError, match=r"expected \(N, 5\)"):
            est.predict(Y[:, :4])
        buf = np.full((100, N_DOF), np.nan)  # preallocated output: the same numbers in it
        assert est.predict(Y, out=buf) is buf
        np.testing.assert_array_equal(buf, X)
        with pytest.raises(DimensionError, match="out has shape"):
            est.predict(Y, out=np.empty((99, N_DOF)))
    with pytest.raises(ConfigError, match="valid: mve, pdfmax, conditional, pinv"):
        make_estimator("kalman", H_S)
    with pytest.raises(DimensionError, match="n = 15"):
        MVE(H_S).fit_from(mu[:10], P[:10, :10])
    with pytest.raises(EstimatorError, match="needs a prior"):
        MVE(H_S).fit()


def test_fit_with_a_prior_object(rng):
    mu, P = random_prior(rng)
    prior = fit_prior(rng.multivariate_normal(mu, P, size=200))
    est = MVE(H_S, 0.01).fit(prior)
    assert est.dofs_ == DOF_NAMES
    ref = MVE(H_S, 0.01).fit_from(prior.mean, prior.covariance)
    np.testing.assert_array_equal(est.gain_, ref.gain_)


def _cli_setup(rng, tmp_path):
    mu, P = random_prior(rng)
    prior = fit_prior(rng.multivariate_normal(mu, P, size=300))
    save_prior(tmp_path / "PRIOR.npz", prior)
    X = rng.multivariate_normal(mu, P, size=30)
    return prior, X


def test_cli_estimate_with_a_selection_glove(rng, tmp_path):
    from mocap2joints.cli import main

    prior, X = _cli_setup(rng, tmp_path)
    sd = np.deg2rad(7)
    Y = simulate_selection_glove(X, measured=DEFAULT_GLOVE_DOFS, noise_sd_rad=sd, rng=rng)
    ids = [f"p{i}" for i in range(30)]
    write_readings(tmp_path / "Y.csv", Y, sensors=DEFAULT_GLOVE_DOFS, ids=ids)
    write_readings(tmp_path / "Ydeg.csv", np.rad2deg(Y), sensors=DEFAULT_GLOVE_DOFS, ids=ids)
    spec = "selection:" + ",".join(DEFAULT_GLOVE_DOFS)
    ref = MVE(H_S, sd**2 * np.eye(5)).fit(prior)
    assert main(["estimate", str(tmp_path / "Y.csv"), "--prior", str(tmp_path / "PRIOR.npz"),
                 "--H", spec, "--noise-sd", str(sd), "--readings-units", "rad",
                 "-o", str(tmp_path / "mve.csv")]) == 0
    assert main(["estimate", str(tmp_path / "Ydeg.csv"), "--prior",
                 str(tmp_path / "PRIOR.npz"), "--H", spec, "--readings-units", "deg",
                 "--noise-sd", "7", "--units", "rad", "-o", str(tmp_path / "mve2.csv")]) == 0
    for out in ("mve.csv", "mve2.csv"):
        e = read_estimates(tmp_path / out)
        np.testing.assert_allclose(e.X, ref.predict(Y), atol=1e-12)
        np.testing.assert_allclose(e.sd, np.broadcast_to(ref.posterior_sd_, e.X.shape),
                                   atol=1e-12)
        assert list(e.ids) == ids
    assert read_estimates(tmp_path / "mve.csv").units == "deg"
    assert "# units: deg" in (tmp_path / "mve.csv").read_text()
    assert main(["estimate", str(tmp_path / "Y.csv"), "--prior", str(tmp_path / "PRIOR.npz"),
                 "--H", spec, "--method", "pinv", "--readings-units", "rad",
                 "-o", str(tmp_path / "pinv.csv")]) == 0
    e = read_estimates(tmp_path / "pinv.csv")
    np.testing.assert_allclose(e.X, Y @ H_S, atol=1e-12)
    assert e.sd is None


def test_cli_estimate_with_a_calibrated_glove(rng, tmp_path):
    from mocap2joints.cli import main

    prior, X = _cli_setup(rng, tmp_path)
    H = random_H(rng, 4)
    sensors = ("a", "b", "c", "d")
    R = 0.001 * np.eye(4)
    b = np.array([0.5, 1.0, 1.5, 2.0])
    write_H(tmp_path / "H.csv", H, sensors=sensors, offset=b)
    write_R(tmp_path / "R.csv", R, sensors=sensors)
    Y = X @ H.T + b  # readings with a constant offset per sensor
    write_readings(tmp_path / "Y.csv", Y, sensors=sensors)
    args = ["estimate", str(tmp_path / "Y.csv"), "--prior", str(tmp_path / "PRIOR.npz"),
            "--H", str(tmp_path / "H.csv"), "--R", str(tmp_path / "R.csv")]
    assert main([*args, "-o", str(tmp_path / "out.csv")]) == 0
    np.testing.assert_allclose(read_estimates(tmp_path / "out.csv").X,
                               MVE(H, R).fit(prior).predict(Y - b), atol=1e-12)
    # readings-units makes no sense for a calibrated H; conditional needs a selection H
    assert main([*args, "--readings-units", "deg", "-o", str(tmp_path / "x.csv")]) == 2
    assert main([*args[:-2], "--method", "conditional", "-o", str(tmp_path / "x.csv")]) == 2
    write_readings(tmp_path / "Ybad.csv", Y[:, :3], sensors=sensors[:3])
    args[1] = str(tmp_path / "Ybad.csv")
    assert main([*args, "-o", str(tmp_path / "x.csv")]) == 2
    assert not (tmp_path / "x.csv").exists()
    # ground truth written for the evaluation stage reads back
    write_ground_truth(tmp_path / "GT.npz", GroundTruth(postures=X, dofs=DOF_NAMES,
                                                        ids=np.arange(30).astype(str)))


@pytest.mark.parametrize("name", ["pdfmax", "conditional", "pinv"])
def test_make_estimator_rejects_R_for_noise_free_methods(name):
    with pytest.raises(ConfigError, match=f"'{name}' has no noise model"):
        make_estimator(name, H_S, 0.01 * np.eye(5))
    assert type(make_estimator(name, H_S)) is ESTIMATORS[name]  # fine without R


@pytest.mark.parametrize("name", ["pdfmax", "conditional", "pinv"])
def test_cli_estimate_rejects_noise_for_noise_free_methods(rng, tmp_path, capsys, name):
    from mocap2joints.cli import main

    _cli_setup(rng, tmp_path)
    write_readings(tmp_path / "Y.csv", rng.normal(size=(4, 5)), sensors=DEFAULT_GLOVE_DOFS)
    write_R(tmp_path / "R.csv", 0.01 * np.eye(5), sensors=DEFAULT_GLOVE_DOFS)
    spec = "selection:" + ",".join(DEFAULT_GLOVE_DOFS)
    base = ["estimate", str(tmp_path / "Y.csv"), "--prior", str(tmp_path / "PRIOR.npz"),
            "--H", spec, "--method", name, "--readings-units", "rad", "-o", str(tmp_path / "x.csv")]
    for noise in (["--noise-sd", "0.1"], ["--R", str(tmp_path / "R.csv")]):
        capsys.readouterr()
        assert main([*base, *noise]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and noise[0] in err and "mve" in err
        assert not (tmp_path / "x.csv").exists()
    assert main(base) == 0  # the same call without a noise model works


def test_cli_estimate_takes_the_readings_units_from_the_file(rng, tmp_path, capsys):
    """A '# units: deg' READINGS.csv is converted; a contradicting option is an error."""
    from mocap2joints.cli import main

    prior, X = _cli_setup(rng, tmp_path)
    sd = np.deg2rad(7)
    Y = simulate_selection_glove(X, measured=DEFAULT_GLOVE_DOFS, noise_sd_rad=sd, rng=rng)
    write_readings(tmp_path / "Yrad.csv", Y, sensors=DEFAULT_GLOVE_DOFS, comments=["units: rad"])
    write_readings(tmp_path / "Ydeg.csv", np.rad2deg(Y), sensors=DEFAULT_GLOVE_DOFS,
                   comments=["units: deg", "some other note"])
    spec = "selection:" + ",".join(DEFAULT_GLOVE_DOFS)
    prior_args = ["--prior", str(tmp_path / "PRIOR.npz"), "--H", spec]
    # the noise sd is in the readings' units, so the same physical noise in each file
    assert main(["estimate", str(tmp_path / "Yrad.csv"), *prior_args, "--noise-sd", str(sd),
                 "-o", str(tmp_path / "rad.csv")]) == 0
    assert main(["estimate", str(tmp_path / "Ydeg.csv"), *prior_args, "--noise-sd", "7",
                 "-o", str(tmp_path / "deg.csv")]) == 0
    assert main(["estimate", str(tmp_path / "Ydeg.csv"), *prior_args, "--noise-sd", "7",
                 "--readings-units", "deg", "-o", str(tmp_path / "deg2.csv")]) == 0
    ref = MVE(H_S, sd**2 * np.eye(5)).fit(prior).predict(Y)
    for out in ("rad.csv", "deg.csv", "deg2.csv"):
        e = read_estimates(tmp_path / out)
        np.testing.assert_allclose(e.X, ref, atol=1e-12)  # deg <-> rad rounding only
    capsys.readouterr()
    assert main(["estimate", str(tmp_path / "Ydeg.csv"), *prior_args, "--readings-units",
                 "rad", "-o", str(tmp_path / "bad.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "units: deg" in err and "--readings-units rad" in err
    assert "Ydeg.csv" in err and not (tmp_path / "bad.csv").exists()
    # a comment naming no angle unit cannot be a selection glove's readings
    write_readings(tmp_path / "Yv.csv", Y, sensors=DEFAULT_GLOVE_DOFS, comments=["units: V"])
    assert main(["estimate", str(tmp_path / "Yv.csv"), *prior_args,
                 "-o", str(tmp_path / "bad.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'V'" in err and not (tmp_path / "bad.csv").exists()
