"""Priors from anywhere (.npz with three arrays, Matlab .mat) and the safe NPZ reader."""

import io
import tracemalloc
import zipfile

import numpy as np
import pytest
import scipy.io as sio

from mocap2joints.cli import main
from mocap2joints.conventions import DEFAULT_GLOVE_DOFS, DOF_NAMES
from mocap2joints.errors import FileFormatError
from mocap2joints.io.glove import write_readings
from mocap2joints.io.npz import read_npz
from mocap2joints.io.postures import GroundTruth, read_ground_truth, write_ground_truth
from mocap2joints.synergy.estimators import MVE
from mocap2joints.synergy.glove import selection_matrix
from mocap2joints.synergy.priors import fit_prior, load_prior, save_prior


def _fitted(rng, n_post=40):
    n = len(DOF_NAMES)
    A = rng.normal(size=(n, n))
    P = 0.05 * (A @ A.T / n + 0.05 * np.eye(n))
    return fit_prior(rng.multivariate_normal(rng.uniform(-0.2, 0.8, n), P, size=n_post))


def test_a_prior_with_only_dofs_mean_covariance_is_valid(rng, tmp_path):
    full = _fitted(rng)
    np.savez(tmp_path / "min.npz", dofs=np.array(full.dofs), mean=full.mean,
             covariance=full.covariance)
    p = load_prior(tmp_path / "min.npz")
    assert p.n_postures is None and p.dofs == full.dofs
    # derived keys computed exactly as fit_prior does (deterministic signs)
    np.testing.assert_allclose(p.synergies, full.synergies, atol=1e-12)
    np.testing.assert_allclose(p.explained_variance_ratio, full.explained_variance_ratio,
                               rtol=1e-12)
    np.testing.assert_allclose(p.eigenvalues, full.eigenvalues, rtol=1e-12)
    assert p.mahalanobis.size == 0 and np.isnan(p.adjusted_r2)
    # and it round-trips through save_prior without n_postures (no object array)
    save_prior(tmp_path / "again.npz", p)
    assert load_prior(tmp_path / "again.npz").n_postures is None
    with np.load(tmp_path / "again.npz", allow_pickle=False) as z:
        assert "n_postures" not in z.files


@pytest.mark.parametrize("names", [("mean", "covariance"), ("mu_o", "P_o")])
def test_a_matlab_prior_with_our_or_the_papers_names(rng, tmp_path, names):
    full = _fitted(rng)
    cell = np.empty((1, len(full.dofs)), dtype=object)
    cell[0, :] = list(full.dofs)
    sio.savemat(tmp_path / "p.mat", {"dofs": cell, names[0]: full.mean.reshape(-1, 1),
                                     names[1]: full.covariance, "n_postures": 40.0})
    p = load_prior(tmp_path / "p.mat")
    assert p.dofs == full.dofs and p.n_postures == 40
    np.testing.assert_array_equal(p.mean, full.mean)
    np.testing.assert_allclose(p.covariance, full.covariance, rtol=0, atol=0)
    np.testing.assert_allclose(p.synergies, full.synergies, atol=1e-12)
    # a char-matrix dofs (Matlab ['TR';'TA';...] pads with blanks) works too
    sio.savemat(tmp_path / "q.mat", {"dofs": np.array([f"{d:<3}" for d in full.dofs]),
                                     names[0]: full.mean, names[1]: full.covariance})
    assert load_prior(tmp_path / "q.mat").dofs == full.dofs


def test_matlab_prior_errors_are_one_line(rng, tmp_path):
    full = _fitted(rng)
    sio.savemat(tmp_path / "nodofs.mat", {"mu_o": full.mean, "P_o": full.covariance})
    with pytest.raises(FileFormatError, match="missing keys dofs.*mu_o / P_o"):
        load_prior(tmp_path / "nodofs.mat")
    sio.savemat(tmp_path / "both.mat", {"dofs": np.array(full.dofs), "mu_o": full.mean,
                                        "mean": full.mean, "P_o": full.covariance})
    with pytest.raises(FileFormatError, match="both"):
        load_prior(tmp_path / "both.mat")
    (tmp_path / "junk.mat").write_bytes(b"MATLAB 5.0 garbage" * 3)
    with pytest.raises(FileFormatError, match="junk.mat"):
        load_prior(tmp_path / "junk.mat")


def test_invalid_prior_contents_are_refused(rng, tmp_path):
    full = _fitted(rng)
    d = np.array(full.dofs)
    cases = {
        "str_mean": dict(dofs=d, mean=np.array(["a"] * 15), covariance=full.covariance),
        "zero_cov": dict(dofs=d, mean=full.mean, covariance=np.zeros((15, 15))),
        "asym": dict(dofs=d, mean=full.mean, covariance=full.covariance + np.triu(
            np.ones((15, 15)), 1)),
        "nan": dict(dofs=d, mean=full.mean * np.nan, covariance=full.covariance),
        "shape": dict(dofs=d[:14], mean=full.mean, covariance=full.covariance),
    }
    expect = {"str_mean": "holds <U1 values, expected numbers", "zero_cov": "not positive "
              "definite", "asym": "not symmetric", "nan": "NaN", "shape": "do not match"}
    for name, arrays in cases.items():
        np.savez(tmp_path / f"{name}.npz", **arrays)
        with pytest.raises(FileFormatError, match=expect[name]):
            load_prior(tmp_path / f"{name}.npz")


def test_cli_estimate_and_evaluate_accept_a_minimal_prior(rng, tmp_path, capsys):
    full = _fitted(rng)
    save_prior(tmp_path / "full.npz", full)
    cell = np.empty((1, 15), dtype=object)
    cell[0, :] = list(full.dofs)
    sio.savemat(tmp_path / "paper.mat", {"dofs": cell, "mu_o": full.mean, "P_o": full.covariance})
    X = rng.multivariate_normal(full.mean, full.covariance, size=12)
    H = selection_matrix(DEFAULT_GLOVE_DOFS)
    write_readings(tmp_path / "Y.csv", X @ H.T, sensors=DEFAULT_GLOVE_DOFS, comments=["units: rad"])
    spec = "selection:" + ",".join(DEFAULT_GLOVE_DOFS)
    for name in ("full.npz", "paper.mat"):
        assert main(["estimate", str(tmp_path / "Y.csv"), "--prior", str(tmp_path / name),
                     "--H", spec, "--noise-sd", "0.01", "--units", "rad",
                     "-o", str(tmp_path / f"{name}.csv")]) == 0
    a, b = ((tmp_path / f"{n}.csv").read_text().splitlines() for n in ("full.npz", "paper.mat"))
    assert [r for r in a if not r.startswith("#")] == [r for r in b if not r.startswith("#")]
    ref = MVE(H, 0.01**2 * np.eye(5)).fit(full).predict(X @ H.T)
    from mocap2joints.io.postures import read_estimates

    np.testing.assert_allclose(read_estimates(tmp_path / "paper.mat.csv").X, ref, atol=1e-9)
    write_ground_truth(tmp_path / "gt.npz", GroundTruth(postures=X, dofs=full.dofs,
                                                          ids=np.arange(12).astype(str)))
    assert main(["evaluate", "--truth", str(tmp_path / "gt.npz"), "--estimate",
                 f"mve={tmp_path / 'paper.mat.csv'}", "--prior", str(tmp_path / "paper.mat"),
                 "--no-figures", "-o", str(tmp_path / "ev")]) == 0
    assert "no normality check" in (tmp_path / "ev" / "report.md").read_text()


# ------------------------------------------------------------------ the safe reader
def _npy_bytes(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=True)
    return buf.getvalue()


def test_read_npz_round_trip_and_fortran_order(tmp_path):
    a = np.arange(12.0).reshape(3, 4)
    np.savez_compressed(tmp_path / "a.npz", a=a, f=np.asfortranarray(a), s=np.array(["x", "yz"]),
                        e=np.zeros((0, 3)))
    d = read_npz(tmp_path / "a.npz", what="test")
    np.testing.assert_array_equal(d["a"], a)
    np.testing.assert_array_equal(d["f"], a)
    assert list(d["s"]) == ["x", "yz"] and d["e"].shape == (0, 3)


def test_corrupt_npz_files_are_one_line_errors(tmp_path):
    np.save(tmp_path / "renamed.npy", np.zeros(3))
    (tmp_path / "renamed.npy").rename(tmp_path / "renamed.npz")
    (tmp_path / "badzip.npz").write_bytes(b"PK\x03\x04 this is not a zip")
    np.savez(tmp_path / "good.npz", X=np.zeros((15, 4)))
    raw = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    flipped = bytearray(raw)
    flipped[len(raw) // 3] ^= 0xFF  # inside the stored member: CRC mismatch
    (tmp_path / "flipped.npz").write_bytes(bytes(flipped))
    with zipfile.ZipFile(tmp_path / "pickle.npz", "w") as zf:
        zf.writestr("X.npy", _npy_bytes(np.array([{"a": 1}], dtype=object)))
    with zipfile.ZipFile(tmp_path / "notnpy.npz", "w") as zf:
        zf.writestr("X.txt", b"hello")
    expect = {"renamed": "single .npy array", "badzip": "not an .npz", "truncated": "not an .npz",
              "flipped": "corrupt", "pickle": "Python objects", "notnpy": "not a .npy array"}
    for name, msg in expect.items():
        with pytest.raises(FileFormatError, match=msg) as exc:
            read_npz(tmp_path / f"{name}.npz", what="ground truth")
        assert "\n" not in str(exc.value) and f"{name}.npz" in str(exc.value)
    with pytest.raises(FileFormatError, match="No such file"):
        read_npz(tmp_path / "absent.npz", what="prior")


def test_a_zip_bomb_is_refused_before_anything_is_allocated(tmp_path):
    # a member whose .npy header claims 60000 x 60000 float64 (27 GiB) over ~200 kB of
    # compressed zeros: refused from the header, never allocated
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (60000, 60000)})
    payload = header.getvalue() + bytes(200 * 2**20)
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w", compression=zipfile.ZIP_DEFLATED,
                         compresslevel=9) as zf:
        zf.writestr("X.npy", payload)
    assert (tmp_path / "bomb.npz").stat().st_size < 400_000
    tracemalloc.start()
    try:
        with pytest.raises(FileFormatError, match="declares"):
            read_npz(tmp_path / "bomb.npz", what="ground truth")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * 2**20
    # the declared uncompressed size alone is checked too (before opening the member)
    np.savez(tmp_path / "big.npz", X=np.zeros(10_000))
    with pytest.raises(FileFormatError, match="declares 80128 bytes uncompressed"):
        read_npz(tmp_path / "big.npz", what="x", max_bytes=50_000)
    with pytest.raises(FileFormatError, match="add up"):
        np.savez(tmp_path / "many.npz", **{f"a{i}": np.zeros(1000) for i in range(10)})
        read_npz(tmp_path / "many.npz", what="x", max_bytes=10_000, max_total_bytes=20_000)


def test_ground_truth_uses_the_safe_reader_and_the_cli_exits_2(rng, tmp_path, capsys):
    np.savez(tmp_path / "strX.npz", X=np.array([["a"] * 3] * 15), dofs=np.array(DOF_NAMES))
    with pytest.raises(FileFormatError, match="'X' holds"):
        read_ground_truth(tmp_path / "strX.npz")
    np.save(tmp_path / "gt.npy", np.zeros((15, 3)))
    (tmp_path / "gt.npy").rename(tmp_path / "gt.npz")
    (tmp_path / "e.csv").write_text("# units: deg\n" + ",".join(DOF_NAMES) + "\n"
                                    + ",".join(["0"] * 15) + "\n")
    for gt in ("strX.npz", "gt.npz"):
        capsys.readouterr()
        code = main(["evaluate", "--truth", str(tmp_path / gt), "--estimate",
                     f"a={tmp_path / 'e.csv'}", "--no-figures", "-o", str(tmp_path / "ev")])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and gt in err
    np.savez(tmp_path / "strprior.npz", dofs=np.array(DOF_NAMES), mean=np.array(["x"] * 15),
             covariance=np.eye(15))
    write_readings(tmp_path / "Y.csv", np.zeros((2, 5)), sensors=DEFAULT_GLOVE_DOFS)
    capsys.readouterr()
    assert main(["estimate", str(tmp_path / "Y.csv"), "--prior", str(tmp_path / "strprior.npz"),
                 "--H", "selection:" + ",".join(DEFAULT_GLOVE_DOFS),
                 "-o", str(tmp_path / "o.csv")]) == 2
    assert "expected numbers" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()
