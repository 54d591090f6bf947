import json

import numpy as np
import pytest

from mocap2joints.conventions import DEFAULT_GLOVE_DOFS, DOF_NAMES
from mocap2joints.errors import DimensionError, EstimatorError, FileFormatError
from mocap2joints.io.glove import read_H, read_R, read_readings, write_H, write_R, write_readings
from mocap2joints.io.postures import GroundTruth, write_ground_truth
from mocap2joints.synergy.glove import (
    calibrate_glove,
    estimate_noise_covariance,
    parse_H_spec,
    selection_indices,
    selection_matrix,
    simulate_selection_glove,
)

N_DOF = len(DOF_NAMES)


def test_selection_matrix_reads_the_named_dofs(rng):
    H = selection_matrix(DEFAULT_GLOVE_DOFS)
    x = rng.normal(size=N_DOF)
    np.testing.assert_array_equal(H @ x, [x[DOF_NAMES.index(d)] for d in DEFAULT_GLOVE_DOFS])
    H2, sensors = parse_H_spec("selection: TM, IM,MM ,RM,LM")
    np.testing.assert_array_equal(H2, H)
    assert sensors == DEFAULT_GLOVE_DOFS
    np.testing.assert_array_equal(selection_indices(H), [DOF_NAMES.index(d)
                                                         for d in DEFAULT_GLOVE_DOFS])
    assert selection_indices(0.5 * H) is None
    assert selection_indices(np.vstack([H, H[:1]])) is None
    with pytest.raises(DimensionError, match="unknown DoFs XX"):
        selection_matrix(["TM", "XX"])
    with pytest.raises(DimensionError, match="twice: TM"):
        selection_matrix(["TM", "TM"])
    with pytest.raises(DimensionError, match="selection:"):
        parse_H_spec("identity:TM")


def test_calibration_recovers_a_known_H_exactly_without_noise(rng):
    H = rng.normal(size=(5, N_DOF))
    for N in (N_DOF, 54):
        X = rng.uniform(-0.3, 1.2, size=(N_DOF, N)).T  # one posture per row
        cal = calibrate_glove(postures=X, readings=X @ H.T)
        np.testing.assert_allclose(cal.H, H, atol=1e-9 * cal.condition)
        assert cal.rank == N_DOF and cal.n_postures == N
        assert np.max(cal.rms) < 1e-9


def test_calibration_with_noise_is_within_the_least_squares_uncertainty(rng):
    H = rng.normal(size=(5, N_DOF))
    N, sigma = 200, 0.05
    X = rng.uniform(-0.3, 1.2, size=(N_DOF, N)).T  # rows = postures
    Y = X @ H.T + rng.normal(0, sigma, size=(5, N)).T
    cal = calibrate_glove(postures=X, readings=Y)
    # oracle: ordinary least squares Y = X H^T
    np.testing.assert_allclose(cal.H, np.linalg.lstsq(X, Y, rcond=None)[0].T, atol=1e-10)
    # each row of H_hat ~ N(h, sigma^2 (X^T X)^-1): 5-sigma per element
    se = sigma * np.sqrt(np.diag(np.linalg.inv(X.T @ X)))
    assert np.max(np.abs(cal.H - H) / se) < 5
    # residual variance ~ sigma^2 chi2(N - n)/(N - n); rms over N: compare with 5 sd
    dof = N - N_DOF
    assert cal.reading_residuals.shape == (N, 5)
    np.testing.assert_allclose(cal.reading_residuals, Y - X @ cal.H.T, atol=1e-12)
    s2 = np.sum(cal.reading_residuals**2, axis=0) / dof
    assert np.all(np.abs(s2 / sigma**2 - 1) < 5 * np.sqrt(2 / dof))


def test_calibration_with_offset_recovers_H_and_the_offset(rng):
    H = rng.normal(size=(5, N_DOF))
    b = rng.uniform(0.5, 1.5, 5)
    X = rng.uniform(-0.3, 1.2, size=(N_DOF, 40)).T
    Y = X @ H.T + b
    cal = calibrate_glove(postures=X, readings=Y, offset=True)
    np.testing.assert_allclose(cal.H, H, atol=1e-9 * cal.condition)
    np.testing.assert_allclose(cal.offset, b, atol=1e-9 * cal.condition)
    # without the offset the paper's model cannot explain such readings
    assert np.min(calibrate_glove(postures=X, readings=Y).rms) > 1e-3
    with pytest.raises(EstimatorError, match="at least 16 postures"):
        calibrate_glove(postures=X[:15], readings=Y[:15], offset=True)


def test_calibration_needs_enough_varied_postures(rng):
    X = rng.normal(size=(14, N_DOF))
    with pytest.raises(EstimatorError, match="at least 15 postures.*N = 14"):
        calibrate_glove(postures=X, readings=rng.normal(size=(14, 5)))
    X = rng.normal(size=(30, N_DOF))
    X[:, 3] = X[:, 2]  # two DoFs always move together: H not identifiable
    with pytest.raises(EstimatorError, match="span only 14 of 15"):
        calibrate_glove(postures=X, readings=rng.normal(size=(30, 5)))
    with pytest.raises(DimensionError):
        calibrate_glove(postures=X, readings=rng.normal(size=(29, 5)))
    with pytest.raises(TypeError, match="needs postures"):
        calibrate_glove(postures=X)


def test_deprecated_column_oriented_calibration_still_works_and_warns(rng):
    H = rng.normal(size=(5, N_DOF))
    X = rng.uniform(-0.3, 1.2, size=(30, N_DOF))
    Y = X @ H.T + rng.normal(0, 0.01, size=(30, 5))
    new = calibrate_glove(postures=X, readings=Y, offset=True)
    with pytest.warns(DeprecationWarning, match=r"calibrate_glove\(postures=X.T"):
        old = calibrate_glove(X.T, Y.T, offset=True)  # the old orientation: columns
    np.testing.assert_array_equal(old.H, new.H)
    np.testing.assert_array_equal(old.offset, new.offset)
    with pytest.warns(DeprecationWarning, match="reading_residuals"):
        np.testing.assert_array_equal(old.residuals, new.reading_residuals.T)
    with pytest.raises(TypeError, match="not both"):
        calibrate_glove(X.T, Y.T, postures=X)


def test_noise_covariance_is_the_pooled_within_posture_covariance(rng):
    A = rng.normal(size=(4, 4))
    R = 0.01 * (A @ A.T + np.eye(4))
    sizes = rng.integers(20, 60, size=30)
    blocks = [rng.normal(size=4) * 3 + rng.multivariate_normal(np.zeros(4), R, size=t)
              for t in sizes]
    blocks[0][5] = np.nan  # a dropped sample
    est = estimate_noise_covariance(blocks)
    # oracle: deviations from each posture's mean stacked, divided by sum(T_k - 1)
    clean = [b[~np.isnan(b).any(axis=1)] for b in blocks]
    D = np.vstack([b - b.mean(axis=0) for b in clean])
    dof = sum(len(b) - 1 for b in clean)
    np.testing.assert_allclose(est, D.T @ D / dof, rtol=1e-12)
    # sampling error of a pooled (Wishart) estimate: Var(R_ij) = (R_ij^2 + R_ii R_jj)/dof
    sd = np.sqrt((R**2 + np.outer(np.diag(R), np.diag(R))) / dof)
    assert np.max(np.abs(est - R) / sd) < 5
    with pytest.raises(EstimatorError, match="at least 2|fewer than 2"):
        estimate_noise_covariance([np.ones((1, 4))])
    with pytest.raises(DimensionError):
        estimate_noise_covariance([np.ones((3, 4)), np.ones((3, 5))])


def test_simulated_glove_reads_the_dofs_plus_white_noise(rng):
    X = rng.normal(size=(5000, N_DOF))
    Y0 = simulate_selection_glove(X, measured=DEFAULT_GLOVE_DOFS)
    np.testing.assert_array_equal(Y0, X[:, [DOF_NAMES.index(d) for d in DEFAULT_GLOVE_DOFS]])
    sd = np.deg2rad(7)
    Y = simulate_selection_glove(X, measured=DEFAULT_GLOVE_DOFS, noise_sd_rad=sd, rng=rng)
    v = (Y - Y0).ravel()
    # sample variance of 25000 normal values: relative sd sqrt(2/N)
    assert abs(v.var(ddof=1) / sd**2 - 1) < 5 * np.sqrt(2 / v.size)
    with pytest.raises(EstimatorError, match="rng"):
        simulate_selection_glove(X, measured=DEFAULT_GLOVE_DOFS, noise_sd_rad=sd)


def test_matrix_files_round_trip_and_name_mismatches(rng, tmp_path):
    sensors = ("s1", "s2", "s3")
    H = rng.normal(size=(3, N_DOF))
    write_H(tmp_path / "H.csv", H, sensors=sensors)
    H2, s2, b2 = read_H(tmp_path / "H.csv")
    np.testing.assert_array_equal(H2, H)
    assert s2 == sensors and np.all(b2 == 0)
    write_H(tmp_path / "Ho.csv", H, sensors=sensors, offset=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(read_H(tmp_path / "Ho.csv")[2], [1.0, 2.0, 3.0])
    # reordered columns come back in canonical order; a missing DoF is named
    text = (tmp_path / "H.csv").read_text().splitlines()
    rows = [line.split(",") for line in text if not line.startswith("#")]
    perm = [0, *range(N_DOF, 0, -1)]
    (tmp_path / "Hp.csv").write_text("\n".join(",".join(r[i] for i in perm) for r in rows))
    np.testing.assert_array_equal(read_H(tmp_path / "Hp.csv")[0], H)
    (tmp_path / "Hm.csv").write_text("\n".join(",".join(r[:-1]) for r in rows))
    with pytest.raises(DimensionError, match="missing LP"):
        read_H(tmp_path / "Hm.csv")
    bad = list(text)
    cells = bad[2].split(",")  # line 3: the first sensor row (after comment and header)
    bad[2] = ",".join([*cells[:3], "abc", *cells[4:]])
    (tmp_path / "Hb.csv").write_text("\n".join(bad))
    with pytest.raises(FileFormatError, match="line 3, column TM: 'abc' is not a number"):
        read_H(tmp_path / "Hb.csv")
    R = np.cov(rng.normal(size=(3, 10)))
    write_R(tmp_path / "R.csv", R, sensors=sensors)
    np.testing.assert_array_equal(read_R(tmp_path / "R.csv", sensors=sensors)[0], R)
    R_rev, order = read_R(tmp_path / "R.csv", sensors=sensors[::-1])
    np.testing.assert_array_equal(R_rev, R[::-1, ::-1])
    with pytest.raises(DimensionError, match="missing s4"):
        read_R(tmp_path / "R.csv", sensors=("s1", "s2", "s4"))
    Y = rng.normal(size=(7, 3))
    write_readings(tmp_path / "Y.csv", Y, sensors=sensors, ids=list("abcdefg"))
    Y2, ids, _ = read_readings(tmp_path / "Y.csv", sensors=sensors)
    np.testing.assert_array_equal(Y2, Y)
    assert list(ids) == list("abcdefg")
    with pytest.raises(DimensionError, match="unexpected s3"):
        read_readings(tmp_path / "Y.csv", sensors=sensors[:2])


def test_cli_calibrate_glove(rng, tmp_path):
    from mocap2joints.cli import main

    H = rng.normal(size=(5, N_DOF))
    X = rng.uniform(-0.3, 1.2, size=(N_DOF, 20)).T  # rows = postures
    sensors = tuple(f"g{i}" for i in range(5))
    ids = np.array([f"p{i}" for i in range(20)])
    write_ground_truth(tmp_path / "GT.npz", GroundTruth(postures=X, dofs=DOF_NAMES, ids=ids,
                                                        readings=X @ H.T, sensors=sensors))
    assert main(["calibrate-glove", str(tmp_path / "GT.npz"), "-o", str(tmp_path / "H.csv")]) == 0
    H2, s2, b2 = read_H(tmp_path / "H.csv")
    np.testing.assert_allclose(H2, H, atol=1e-8)
    assert s2 == sensors and np.all(b2 == 0)
    rep = json.loads((tmp_path / "H.json").read_text())
    assert rep["n_postures"] == 20 and set(rep["rms"]) == set(sensors)
    assert set(rep["residuals"]["g0"]) == set(ids)
    write_ground_truth(tmp_path / "off.npz", GroundTruth(postures=X, dofs=DOF_NAMES, ids=ids,
                                                         readings=X @ H.T + 0.7,
                                                         sensors=sensors))
    assert main(["calibrate-glove", str(tmp_path / "off.npz"), "--offset", "-o",
                 str(tmp_path / "Hoff.csv")]) == 0
    H3, _, b3 = read_H(tmp_path / "Hoff.csv")
    np.testing.assert_allclose(H3, H, atol=1e-8)
    np.testing.assert_allclose(b3, 0.7, atol=1e-8)
    write_ground_truth(tmp_path / "few.npz", GroundTruth(postures=X[:10], dofs=DOF_NAMES,
                                                         ids=ids[:10], readings=(X @ H.T)[:10],
                                                         sensors=sensors))
    assert main(["calibrate-glove", str(tmp_path / "few.npz"), "-o",
                 str(tmp_path / "H2.csv")]) == 2
    assert not (tmp_path / "H2.csv").exists()
