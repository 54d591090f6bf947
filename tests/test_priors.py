import json

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.distance import mahalanobis

from mocap2joints.config import PriorConfig
from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import DimensionError, EstimatorError, FileFormatError
from mocap2joints.io.postures import write_postures
from mocap2joints.synergy.priors import (
    fit_prior,
    ledoit_wolf,
    load_prior,
    mahalanobis_squared,
    normality_check,
    save_prior,
)

N_DOF = len(DOF_NAMES)


def known_gaussian(rng, n=N_DOF, scale=0.3):
    A = rng.normal(size=(n, n))
    P = scale**2 * (A @ A.T / n + 0.05 * np.eye(n))
    mu = rng.uniform(-0.5, 1.0, n)
    return mu, P


def test_prior_is_numpy_mean_and_cov_and_the_population_within_sampling_error(rng):
    mu, P = known_gaussian(rng)
    N = 4000
    X = rng.multivariate_normal(mu, P, size=N)
    prior = fit_prior(X, dofs=DOF_NAMES, config=PriorConfig())
    # exact: the definitions (N - 1 normalisation)
    np.testing.assert_allclose(prior.mean, X.mean(axis=0), rtol=0, atol=1e-14)
    np.testing.assert_allclose(prior.covariance, np.cov(X, rowvar=False), rtol=1e-12, atol=1e-15)
    assert prior.n_postures == N and prior.n_excluded == 0 and prior.shrinkage is None
    # sampling error: mean ~ N(mu, P/N); Var(S_ij) = (P_ij^2 + P_ii P_jj) / (N - 1)
    z_mean = (prior.mean - mu) / np.sqrt(np.diag(P) / N)
    assert np.max(np.abs(z_mean)) < 5
    sd_cov = np.sqrt((P**2 + np.outer(np.diag(P), np.diag(P))) / (N - 1))
    assert np.max(np.abs(prior.covariance - P) / sd_cov) < 5.5


def test_synergies_are_sorted_orthonormal_with_deterministic_sign(rng):
    mu, P = known_gaussian(rng)
    X = rng.multivariate_normal(mu, P, size=300)
    prior = fit_prior(X)
    V, w = prior.synergies, prior.eigenvalues
    np.testing.assert_allclose(V.T @ V, np.eye(N_DOF), atol=1e-12)
    np.testing.assert_allclose(V @ np.diag(w) @ V.T, prior.covariance, atol=1e-12)
    np.testing.assert_allclose(w, np.sort(np.linalg.eigvalsh(prior.covariance))[::-1],
                               rtol=1e-10)
    assert np.all(np.diff(w) <= 0)
    big = V[np.argmax(np.abs(V), axis=0), np.arange(N_DOF)]
    assert np.all(big > 0)
    np.testing.assert_allclose(prior.explained_variance_ratio.sum(), 1.0)
    # flipping the data's sign convention does not flip the synergies
    prior2 = fit_prior(2 * mu - X)
    np.testing.assert_allclose(prior2.synergies, V, atol=1e-10)


def test_nan_rows_are_excluded_and_counted(rng):
    mu, P = known_gaussian(rng)
    X = rng.multivariate_normal(mu, P, size=60)
    Xn = X.copy()
    Xn[[3, 17], [0, 9]] = np.nan
    prior = fit_prior(Xn)
    ref = fit_prior(np.delete(X, [3, 17], axis=0))
    assert prior.n_excluded == 2 and prior.n_postures == 58
    np.testing.assert_array_equal(prior.mean, ref.mean)
    np.testing.assert_array_equal(prior.covariance, ref.covariance)


def test_too_few_postures_or_singular_covariance_suggest_shrinkage(rng):
    mu, P = known_gaussian(rng)
    with pytest.raises(EstimatorError, match="ledoit-wolf"):
        fit_prior(rng.multivariate_normal(mu, P, size=N_DOF))
    X = rng.multivariate_normal(mu, P, size=50)
    X[:, DOF_NAMES.index("MM")] = 0.2  # a DoF that never moves
    with pytest.raises(EstimatorError, match="singular.*MM.*ledoit-wolf"):
        fit_prior(X)
    with pytest.raises(DimensionError, match="expected"):
        fit_prior(X[:, :5])


def _ledoit_wolf_oracle(X):
    """Ledoit & Wolf (2004), lemma 3.2-3.4, written out term by term."""
    N, n = X.shape
    Xc = X - X.mean(axis=0)
    S = Xc.T @ Xc / N

    def nrm2(A):
        return np.trace(A @ A.T) / n

    m = np.trace(S) / n
    d2 = nrm2(S - m * np.eye(n))
    b2_bar = sum(nrm2(np.outer(x, x) - S) for x in Xc) / N**2
    return min(b2_bar, d2) / d2


def test_ledoit_wolf_matches_the_paper_formula_and_is_positive_definite(rng):
    mu, P = known_gaussian(rng)
    X = rng.multivariate_normal(mu, P, size=10)  # fewer postures than DoFs
    cov, delta = ledoit_wolf(X)
    assert delta == pytest.approx(_ledoit_wolf_oracle(X), rel=1e-10)
    assert 0 < delta <= 1
    S = np.cov(X, rowvar=False)
    np.testing.assert_allclose(cov, (1 - delta) * S + delta * np.trace(S) / N_DOF * np.eye(N_DOF),
                               atol=1e-14)
    prior = fit_prior(X, config=PriorConfig(shrinkage="ledoit-wolf"))
    assert prior.shrinkage == {"method": "ledoit-wolf", "intensity": delta}
    assert np.linalg.eigvalsh(prior.covariance)[0] > 0
    # many postures: little shrinkage needed
    _, delta_big = ledoit_wolf(rng.multivariate_normal(mu, P, size=5000))
    assert delta_big < delta and delta_big < 0.05


def test_mahalanobis_and_adjusted_r2_against_independent_computation(rng):
    mu, P = known_gaussian(rng)
    X = rng.multivariate_normal(mu, P, size=200)
    prior = fit_prior(X)
    VI = np.linalg.inv(prior.covariance)
    ref = np.array([mahalanobis(x, prior.mean, VI) ** 2 for x in X])
    np.testing.assert_allclose(prior.mahalanobis, ref, rtol=1e-9)
    np.testing.assert_allclose(mahalanobis_squared(X, mean=prior.mean,
                                                   covariance=prior.covariance), ref, rtol=1e-9)
    d = np.sort(ref)
    N = d.size
    q = stats.chi2(N_DOF).ppf((np.arange(N) + 0.5) / N)
    np.testing.assert_allclose(prior.chi2_quantiles, q, rtol=1e-12)
    r2 = 1 - np.mean((d - q) ** 2) / np.var(d)
    assert prior.adjusted_r2 == pytest.approx(1 - (1 - r2) * (N - 1) / (N - 2), rel=1e-10)
    # Gaussian data sit near the 45-degree line; heavy tails (multivariate t, 3 dof) do not
    assert prior.adjusted_r2 > 0.8
    g = rng.chisquare(3, size=(200, 1)) / 3
    T = mu + (rng.multivariate_normal(np.zeros(N_DOF), P, size=200) / np.sqrt(g))
    assert fit_prior(T).adjusted_r2 < prior.adjusted_r2 - 0.2
    assert np.isnan(normality_check([1.0, 1.0, 1.0], n_dof=3)[2])


def test_save_load_round_trip_is_identical(rng, tmp_path):
    mu, P = known_gaussian(rng)
    for shrink in (None, "ledoit-wolf"):
        prior = fit_prior(rng.multivariate_normal(mu, P, size=40),
                          config=PriorConfig(shrinkage=shrink))
        path = tmp_path / f"PRIOR_{shrink}.npz"
        side = save_prior(path, prior, provenance={"postures": "x.csv"})
        back = load_prior(path)
        for name in ("mean", "covariance", "synergies", "eigenvalues",
                     "explained_variance_ratio", "mahalanobis", "chi2_quantiles"):
            np.testing.assert_array_equal(getattr(back, name), getattr(prior, name))
        assert back.dofs == prior.dofs and isinstance(back.dofs[0], str)
        assert (back.n_postures, back.n_excluded) == (prior.n_postures, prior.n_excluded)
        assert back.shrinkage == prior.shrinkage and back.adjusted_r2 == prior.adjusted_r2
        with np.load(path, allow_pickle=False) as z:
            assert {"dofs", "mean", "covariance", "n_postures", "synergies",
                    "explained_variance_ratio"} <= set(z.files)
            assert z["dofs"].dtype.kind == "U"
        meta = json.loads(side.read_text())
        assert meta["units"]["covariance"] == "rad^2"
        assert meta["provenance"] == {"postures": "x.csv"}
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(FileFormatError):
        load_prior(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", mean=np.zeros(3))
    with pytest.raises(FileFormatError, match="missing keys"):
        load_prior(tmp_path / "other.npz")


def test_cli_prior_from_file_and_directory(rng, tmp_path):
    from mocap2joints.cli import main

    mu, P = known_gaussian(rng)
    X = rng.multivariate_normal(mu, P, size=50)
    (tmp_path / "batch").mkdir()
    write_postures(tmp_path / "batch" / "postures.csv", X, ids=[f"t{i}" for i in range(50)])
    out = tmp_path / "out" / "PRIOR.npz"
    assert main(["prior", str(tmp_path / "batch"), "-o", str(out)]) == 0
    prior = load_prior(out)
    # written in degrees with 17 significant digits: radians recovered to rounding
    np.testing.assert_allclose(prior.mean, X.mean(axis=0), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(prior.covariance, np.cov(X, rowvar=False), rtol=1e-9)
    assert (tmp_path / "out" / "PRIOR.json").exists()
    assert (tmp_path / "out" / "PRIOR_qq.png").read_bytes()[:4] == b"\x89PNG"
    # a radian table without a units comment, read with --units rad
    csv = tmp_path / "rad.csv"
    csv.write_text(",".join(DOF_NAMES) + "\n" + "\n".join(",".join(map(str, r.tolist())) for r in X))
    assert main(["prior", str(csv), "--units", "rad", "-o", str(tmp_path / "P2.npz")]) == 0
    np.testing.assert_allclose(load_prior(tmp_path / "P2.npz").mean, X.mean(axis=0), rtol=1e-13)
    # the batch runner's layout: trial, subject, object, DoFs..., n_used
    lines = ["# units: deg", ",".join(["trial", "subject", "object", *DOF_NAMES, "n_used"])]
    lines += [",".join([f"t{i}", "S1", "mug", *map(str, np.rad2deg(r).tolist()), "50"])
              for i, r in enumerate(X)]
    (tmp_path / "batch_layout.csv").write_text("\n".join(lines) + "\n")
    assert main(["prior", str(tmp_path / "batch_layout.csv"), "-o", str(tmp_path / "P5.npz")]) == 0
    np.testing.assert_allclose(load_prior(tmp_path / "P5.npz").mean, X.mean(axis=0), rtol=1e-12)
    (tmp_path / "extra.csv").write_text("\n".join(
        [lines[0], lines[1] + ",XX", *[r + ",1" for r in lines[2:]]]) + "\n")
    assert main(["prior", str(tmp_path / "extra.csv"), "-o", str(tmp_path / "P6.npz")]) == 2
    # contradicting units and too few postures are exit code 2
    assert main(["prior", str(tmp_path / "batch"), "--units", "rad", "-o",
                 str(tmp_path / "P3.npz")]) == 2
    write_postures(tmp_path / "few.csv", X[:8])
    assert main(["prior", str(tmp_path / "few.csv"), "-o", str(tmp_path / "P4.npz")]) == 2
    assert main(["prior", str(tmp_path / "few.csv"), "--shrinkage", "ledoit-wolf", "-o",
                 str(tmp_path / "P4.npz")]) == 0


def test_postures_without_a_units_comment_need_units(rng, tmp_path, capsys):
    """Angle units of a postures table are never guessed (no '# units:' -> error)."""
    from mocap2joints.cli import main
    from mocap2joints.errors import UnitsError
    from mocap2joints.io.postures import read_postures

    mu, P = known_gaussian(rng)
    X = rng.multivariate_normal(mu, P, size=40)
    bare = tmp_path / "bare.csv"
    bare.write_text(",".join(DOF_NAMES) + "\n"
                    + "\n".join(",".join(map(repr, np.rad2deg(r).tolist())) for r in X) + "\n")
    with pytest.raises(UnitsError, match=r"bare\.csv.*pass --units deg\|rad"):
        read_postures(bare)
    Xd, _, meta = read_postures(bare, units="deg")
    np.testing.assert_allclose(Xd, X, rtol=1e-13, atol=1e-15)
    assert meta["units"] == "deg"
    Xr, _, _ = read_postures(bare, units="rad")  # the caller's word: taken as radians
    np.testing.assert_allclose(Xr, np.rad2deg(X), rtol=1e-15)
    # what the batch writes states its units and reads back without units=
    write_postures(tmp_path / "batch.csv", X, ids=[f"t{i}" for i in range(40)])
    assert "# units: deg" in (tmp_path / "batch.csv").read_text()
    np.testing.assert_allclose(read_postures(tmp_path / "batch.csv")[0], X, rtol=1e-13,
                               atol=1e-15)
    # the CLI: exit 2 with a one-line message, nothing written; --units deg works
    capsys.readouterr()
    assert main(["prior", str(bare), "-o", str(tmp_path / "P.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bare.csv" in err and "--units deg|rad" in err
    assert not (tmp_path / "P.npz").exists()
    assert main(["prior", str(bare), "--units", "deg", "-o", str(tmp_path / "P.npz")]) == 0
    np.testing.assert_allclose(load_prior(tmp_path / "P.npz").mean, X.mean(axis=0),
                               rtol=1e-12, atol=1e-14)


def test_cli_prior_units_option_defaults_to_the_file(capsys):
    from mocap2joints.cli import build_parser, main

    assert build_parser().parse_args(["prior", "x.csv", "-o", "p.npz"]).units is None
    with pytest.raises(SystemExit) as exc:
        main(["prior", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    assert "default None = from its '# units:' comment" in text
    assert "required when the table has none" in text


def test_prior_command_takes_the_dofs_of_a_custom_model(tmp_path):
    """A batch of a custom URDF writes its own joint names: the prior follows the header."""
    from mocap2joints.cli import main
    from mocap2joints.synergy.priors import load_prior

    rng = np.random.default_rng(8)
    X = rng.normal(10.0, 5.0, (12, 3))  # deg
    lines = ["# units: deg", "trial,j_b,j_a,j_c"] + [
        f"t{i}," + ",".join(f"{v:.6f}" for v in row) for i, row in enumerate(X)]
    (tmp_path / "postures.csv").write_text("\n".join(lines) + "\n")
    assert main(["prior", str(tmp_path / "postures.csv"), "-o", str(tmp_path / "p.npz")]) == 0
    prior = load_prior(tmp_path / "p.npz")
    assert prior.dofs == ("j_b", "j_a", "j_c")  # file order for a non-canonical set
    Xw = np.deg2rad(np.round(X, 6))  # the values as written
    np.testing.assert_allclose(prior.mean, Xw.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(prior.covariance, np.cov(Xw, rowvar=False), atol=1e-12)
