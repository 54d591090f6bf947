"""Subject folders (calibration/subject.py): write -> load round trip and the load errors.

The calibration result is built directly (no fit), so the round trip is checked
against known values: the zero offsets must come back exactly (JSON keeps a float's
17 significant digits), the model must predict the same markers (to rounding), and
the subject digest must be reproduced.
"""

import json

import numpy as np
import pytest
from conftest import random_postures

from mocap2joints.calibration.result import CalibrationResult
from mocap2joints.calibration.subject import (
    CALIBRATION_FILE,
    MARKERS_FILE,
    MODEL_FILE,
    Subject,
    load_subject,
    write_subject,
)
from mocap2joints.errors import CalibrationError
from mocap2joints.kinematics.parametric import ParametricView


def _result(hand, rng, *, scale=1.05):
    """A calibration result whose model has every segment ``scale`` times longer."""
    geom = ParametricView(hand, tie_along=True)
    theta = geom.nominal()
    theta[geom.n:geom.n + geom.nL] *= scale
    model = type(hand)(geom.urdf_text(geom.lengths(theta)), hand.markerset, source="scaled")
    M = hand.n_markers
    return CalibrationResult(
        model=model, zero_offsets=rng.uniform(-0.1, 0.1, hand.n_dof), parameters=[],
        residuals_mm=rng.uniform(0, 0.2, M), window=(0.5, 1.5),
        reference_markers=model.marker_positions(model.neutral()),
        motion_mm=rng.uniform(0, 0.3, M), noise_sd_mm=0.02, sd_source="window scatter",
        nominal_model=hand, n_frames=480, outliers=np.zeros(M, int))


def test_write_load_round_trip(hand, rng, tmp_path):
    res = _result(hand, rng)
    out = write_subject(res, tmp_path / "S07", name="subject seven")
    assert out == tmp_path / "S07"
    assert sorted(p.name for p in out.iterdir()) == sorted([MODEL_FILE, MARKERS_FILE,
                                                            CALIBRATION_FILE])
    sub = load_subject(out)
    assert sub.name == "subject seven" and sub.path == out and sub.calibrated
    assert sub.model.dof_names == res.model.dof_names
    assert sub.model.marker_names == res.model.marker_names
    np.testing.assert_array_equal(sub.zero_offsets, res.zero_offsets)
    for q in random_postures(hand, 5, rng):
        np.testing.assert_allclose(sub.model.marker_positions(q), res.model.marker_positions(q),
                                   rtol=0, atol=1e-12)
    # the longer segments really are in the written URDF (not the nominal model)
    tip = hand.marker_names.index(hand.marker_names[-1])
    q = hand.neutral()
    assert np.linalg.norm(sub.model.marker_positions(q)[tip]
                          - hand.marker_positions(q)[tip]) > 1e-3
    assert sub.model.digest == res.model.digest
    assert sub.digest == Subject(res.model, res.zero_offsets).digest
    rep = json.loads((out / CALIBRATION_FILE).read_text())
    assert rep["subject"] == "subject seven"
    assert rep["files"] == {"model": MODEL_FILE, "markers": MARKERS_FILE}
    assert rep["zero_offsets"]["deg"][hand.dof_names[0]] == pytest.approx(
        np.rad2deg(res.zero_offsets[0]), abs=1e-12)


def test_subject_relative_angles_and_uncalibrated(hand, rng):
    z = rng.uniform(-0.1, 0.1, hand.n_dof)
    sub = Subject(hand, z, name="s")
    q = rng.uniform(-1, 1, (4, hand.n_dof))
    np.testing.assert_allclose(sub.relative(q), q - z, rtol=0, atol=0)
    plain = Subject.from_model(hand)
    assert not plain.calibrated and np.all(plain.zero_offsets == 0)
    assert plain.digest != sub.digest
    with pytest.raises(CalibrationError, match=f"for a model with {hand.n_dof} DoF"):
        Subject(hand, np.zeros(hand.n_dof - 1))


def test_load_errors_name_the_file(hand, rng, tmp_path):
    out = write_subject(_result(hand, rng, scale=1.0), tmp_path / "S01")
    cal = out / CALIBRATION_FILE
    good = json.loads(cal.read_text())
    # a DoF missing from zero_offsets
    bad = json.loads(cal.read_text())
    del bad["zero_offsets"]["rad"][hand.dof_names[3]]
    cal.write_text(json.dumps(bad))
    with pytest.raises(CalibrationError, match=f"lack DoFs {hand.dof_names[3]}"):
        load_subject(out)
    # not a calibration file
    cal.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(CalibrationError, match="not a calibration file"):
        load_subject(out)
    cal.write_text(json.dumps(good))
    assert load_subject(out).name == "S01"  # the folder name by default
    # a missing file
    (out / MARKERS_FILE).unlink()
    with pytest.raises(CalibrationError, match=f"lacks {MARKERS_FILE}"):
        load_subject(out)
