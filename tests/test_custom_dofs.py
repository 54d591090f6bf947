"""A custom model's joint names flow through the files, the CLI and the Python API.

The names are those a URDF with its own joints gets (``DofConvention.for_joints``:
not the canonical hand, file order kept); nothing may fall back to the 15
canonical DoFs.
"""

import warnings

import numpy as np
import pytest

from mocap2joints.cli import main
from mocap2joints.conventions import CANONICAL_HAND, DofConvention, default_dofs, dofs_of_columns
from mocap2joints.errors import DimensionError
from mocap2joints.evaluation.statistics import evaluate_methods
from mocap2joints.io.glove import read_H, write_readings
from mocap2joints.io.postures import (
    GroundTruth,
    read_estimates,
    read_ground_truth,
    read_postures,
    write_estimates,
    write_ground_truth,
    write_postures,
)
from mocap2joints.synergy.estimators import MVE
from mocap2joints.synergy.glove import selection_matrix, simulate_selection_glove
from mocap2joints.synergy.priors import fit_prior, load_prior

NAMES = DofConvention.for_joints(("J2", "JB", "J1")).names  # a custom URDF's joints
SENSORS = ("g1", "g2")


def test_the_canonical_hand_is_the_default_only_without_names():
    assert default_dofs() == CANONICAL_HAND.names
    assert default_dofs(NAMES) == NAMES
    assert dofs_of_columns(["TA", "TR"]) == CANONICAL_HAND.names  # canonical -> canonical order
    assert dofs_of_columns(NAMES) == NAMES == ("J2", "JB", "J1")  # custom -> file order
    np.testing.assert_array_equal(selection_matrix(["J1"], NAMES), [[0.0, 0.0, 1.0]])
    with pytest.raises(DimensionError, match="unknown DoFs J1"):
        selection_matrix(["J1"])  # no names given: the canonical hand, which has no J1


def test_custom_names_flow_from_postures_to_the_evaluation(tmp_path):
    rng = np.random.default_rng(81)
    N = 24
    A = rng.normal(size=(3, 3))
    X = rng.multivariate_normal([0.2, -0.1, 0.4], 0.05 * (A @ A.T + np.eye(3)), size=N)  # rad
    ids = np.array([f"t{i:02d}" for i in range(N)])
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        # postures table -> prior: the header's names, in file order
        write_postures(tmp_path / "postures.csv", X, dofs=NAMES, ids=ids)
        Xr, _, meta = read_postures(tmp_path / "postures.csv")
        assert meta["dofs"] == NAMES
        assert main(["prior", str(tmp_path / "postures.csv"), "-o", str(tmp_path / "p.npz")]) == 0
        prior = load_prior(tmp_path / "p.npz")
        assert prior.dofs == NAMES
        ref_prior = fit_prior(Xr, dofs=meta["dofs"])
        np.testing.assert_allclose(prior.covariance, ref_prior.covariance, rtol=1e-12)

        # ground truth with a glove -> calibrate-glove: H.csv is named by the custom joints
        H = rng.normal(size=(2, 3))
        Y = X @ H.T + 0.3
        write_ground_truth(tmp_path / "GT.npz", GroundTruth(postures=X, dofs=NAMES, ids=ids,
                                                            readings=Y, sensors=SENSORS))
        assert read_ground_truth(tmp_path / "GT.npz").dofs == NAMES
        assert main(["calibrate-glove", str(tmp_path / "GT.npz"), "--offset", "-o",
                     str(tmp_path / "H.csv")]) == 0
        Hf, sensors, offset = read_H(tmp_path / "H.csv")  # no dofs: the file's own columns
        assert sensors == SENSORS
        np.testing.assert_allclose(Hf, H, atol=1e-9)
        np.testing.assert_allclose(offset, 0.3, atol=1e-9)

        # estimate with H.csv and with a selection of a custom joint, then evaluate
        write_readings(tmp_path / "Y.csv", Y, sensors=SENSORS, ids=ids)
        assert main(["estimate", str(tmp_path / "Y.csv"), "--prior", str(tmp_path / "p.npz"),
                     "--H", str(tmp_path / "H.csv"), "--noise-sd", "0.01", "--units", "rad",
                     "-o", str(tmp_path / "mve.csv")]) == 0
        est = read_estimates(tmp_path / "mve.csv")  # no dofs: the header's
        assert est.dofs == NAMES
        oracle = MVE(Hf, 0.01**2 * np.eye(2)).fit(prior).predict(Y - offset)
        np.testing.assert_allclose(est.X, oracle, atol=1e-9)
        write_readings(tmp_path / "Ys.csv", simulate_selection_glove(X, dofs=NAMES,
                                                                     measured=["JB"]),
                       sensors=("JB",), ids=ids, comments=["units: rad"])
        assert main(["estimate", str(tmp_path / "Ys.csv"), "--prior", str(tmp_path / "p.npz"),
                     "--H", "selection:JB", "--noise-sd", "0", "--units", "rad",
                     "-o", str(tmp_path / "sel.csv")]) == 0
        sel = read_estimates(tmp_path / "sel.csv")
        np.testing.assert_allclose(sel.X[:, 1], X[:, 1], atol=1e-9)  # JB is measured exactly
        assert main(["evaluate", "--truth", str(tmp_path / "GT.npz"), "--estimate",
                     f"mve={tmp_path / 'mve.csv'}", "--estimate", f"sel={tmp_path / 'sel.csv'}",
                     "--measured", "JB", "--no-figures", "-o", str(tmp_path / "ev")]) == 0
        per_dof = (tmp_path / "ev" / "report.md").read_text()
        assert "JB*" in per_dof and "J2" in per_dof and "TR" not in per_dof
        ev = evaluate_methods(X, {"mve": est.X, "sel": sel.X}, dofs=NAMES, measured=["JB"])
        assert ev.dofs == NAMES and set(ev.per_dof.dof) == set(NAMES)


def test_estimates_keep_a_custom_order_and_refuse_a_partial_canonical_file(tmp_path):
    X = np.arange(6.0).reshape(2, 3) / 10
    write_estimates(tmp_path / "e.csv", X, dofs=NAMES, units="rad")
    e = read_estimates(tmp_path / "e.csv")
    assert e.dofs == NAMES
    np.testing.assert_allclose(e.X, X, atol=1e-12)
    write_estimates(tmp_path / "c.csv", X, dofs=("TA", "TR", "TM"), units="rad")
    with pytest.raises(DimensionError, match="missing"):  # canonical names: all 15 are required
        read_estimates(tmp_path / "c.csv")
