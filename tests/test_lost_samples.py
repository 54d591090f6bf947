"""Lost samples written as positions (exact 0,0,0, absurd coordinates) and the unit check."""

import json

import numpy as np
import pytest

from mocap2joints.calibration.subject import Subject
from mocap2joints.cli import main
from mocap2joints.config import GapConfig, RobustConfig, Settings
from mocap2joints.errors import UnitsError
from mocap2joints.io import read_markers, write_markers
from mocap2joints.kinematics.model import HandModel
from mocap2joints.pipeline import process_trial
from mocap2joints.synth import synthesize


@pytest.fixture(scope="module")
def ds():
    # short trials at 100 Hz: 0.5 mm noise, a few gaps and outliers
    return synthesize(7, "full", rate_hz=100.0, n_grasps=1, n_validation=0)


def true_subject(ds, name):
    s = ds.subjects[name]
    return Subject(HandModel(s.urdf, s.markerset, source=f"true {name}"), s.q_ref, name=name)


def _grasp(ds):
    return ds.by_role("grasp")[0]


@pytest.mark.parametrize("ext", [".trc", ".csv", ".c3d"])
def test_zero_triples_and_far_samples_are_lost_and_counted(tmp_path, ds, ext):
    traj = _grasp(ds).markers
    pos = traj.positions.copy()
    names = traj.names
    pos[100:110, 5] = 1e27  # 1e30 mm, ten frames (issue 11)
    pos[200:207, 8] = 0.0   # Vicon's lost sample
    path = tmp_path / f"t{ext}"
    write_markers(path, traj.replace(positions=pos))
    back = read_markers(path)
    lost = back.meta["lost_samples"]
    assert lost["out_of_range"] == {names[5]: 10}
    assert lost["zero"] == {names[8]: 7}
    assert np.isnan(back.positions[100:110, 5]).all() and np.isnan(back.positions[200:207, 8]).all()
    assert np.isfinite(back.positions[:100, 5]).sum() == np.isfinite(pos[:100, 5]).sum()
    kept = read_markers(path, keep_zeros=True)
    assert kept.meta["lost_samples"]["zero"] == {}
    np.testing.assert_array_equal(kept.positions[200:207, 8], 0.0)
    assert np.isnan(kept.positions[100:110, 5]).all()  # out-of-range samples are always lost


def test_trial_with_lost_samples_converts_and_reports_them(tmp_path, ds):
    trial = _grasp(ds)
    pos = trial.markers.positions.copy()
    pos[100:110, 5] = 1e27
    pos[300:303, 8] = 0.0
    path = tmp_path / "t.trc"
    write_markers(path, trial.markers.replace(positions=pos))
    subject = true_subject(ds, trial.subject)
    res = process_trial(path, subject)
    s = res.summary
    name5, name8 = subject.model.marker_names[5], subject.model.marker_names[8]
    assert s["lost_samples"]["out_of_range"] == {name5: 10}
    assert s["lost_samples"]["zero"] == {name8: 3}
    # the 3 zero samples (30 ms) are filled, the 10 far ones (0.1 s) stay missing
    conv = res.table.quality["converged"]
    assert conv.mean() > 0.95, conv.mean()
    assert s["residual_rms_mm"]["p95"] < 5.0
    # read as positions (and no robust repair), the zero triples are 100s of mm off: those
    # frames do not converge
    kept = process_trial(path, subject, settings=Settings(
        gaps=GapConfig(keep_zeros=True),
        robust=RobustConfig(repair_swaps=False, reject_outliers=False)))
    assert not kept.table.quality["converged"][300:303].any()
    assert kept.table.quality["max_mm"][300:303].min() > 50.0


@pytest.mark.parametrize(("written", "read_as"), [("cm", "mm"), ("m", "mm"), ("mm", "m")])
def test_wrong_unit_is_an_error_naming_the_probable_unit(tmp_path, ds, written, read_as):
    trial = _grasp(ds)
    path = tmp_path / "t.trc"
    write_markers(path, trial.markers, units=written)
    with pytest.raises(UnitsError, match=f"probably uses {written}; pass --input-units {written}"):
        process_trial(path, true_subject(ds, trial.subject), input_units=read_as)


def test_cli_keep_zeros_and_inspect_counts(tmp_path, ds, capsys):
    trial = _grasp(ds)
    pos = trial.markers.positions.copy()
    pos[50:54, 6] = 0.0
    path = tmp_path / "t.trc"
    write_markers(path, trial.markers.replace(positions=pos))
    assert main(["inspect", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    label = trial.markers.names[6]
    assert info["lost_samples"]["zero"] == {label: 4}
    assert info["missing_fraction"][label] >= 4 / trial.markers.n_frames
    assert main(["inspect", str(path), "--json", "--keep-zeros"]) == 0
    assert json.loads(capsys.readouterr().out)["lost_samples"]["total"] == 0
    assert main(["inspect", str(path)]) == 0
    assert "4 (4 exact 0,0,0" in capsys.readouterr().out


@pytest.mark.parametrize("keep_zeros", [False, True])
def test_lost_samples_match_their_plain_definition(keep_zeros):
    """Per coordinate, as the module docstring defines them: every coordinate exactly 0
    (``-0.0`` too), or some coordinate beyond the bound; a coordinate *at* the bound, a
    single zero coordinate, a tiny one and a missing sample are not lost.

    Oracle: the definition written out on the whole array, over several blocks.
    """
    from mocap2joints.io.lost import MAX_COORDINATE_M, mark_lost_samples
    from mocap2joints.trajectories import MarkerTrajectories

    rng = np.random.default_rng(3)
    T, M, bound = 5000, 7, MAX_COORDINATE_M
    X = rng.normal(0.0, 0.5, (T, M, 3))
    X[rng.random((T, M)) < 0.02] = 0.0
    X[rng.random((T, M)) < 0.02] = np.nan
    X[rng.random((T, M)) < 0.01] = (-0.0, 0.0, -0.0)
    X[rng.random((T, M)) < 0.01, 1] = 0.0  # one zero coordinate: a position
    X[rng.random((T, M)) < 0.01, 2] = bound * rng.choice([-1.5, 1.5, -1.0, 1.0])
    X[rng.random((T, M)) < 0.005, 0] = np.inf  # the container makes it missing
    X[11, 2] = (0.0, 0.0, 5e-324)
    traj = MarkerTrajectories(X, [f"m{i}" for i in range(M)], 100.0)
    P = traj.positions.copy()
    zero = (P == 0.0).all(axis=2) if not keep_zeros else np.zeros((T, M), bool)
    far = (np.abs(P) > bound).any(axis=2)
    out = mark_lost_samples(traj.replace(positions=P.copy()), keep_zeros=keep_zeros)
    want = P.copy()
    want[zero | far] = np.nan
    assert np.array_equal(out.positions, want, equal_nan=True)
    rep = out.meta["lost_samples"]
    assert rep["zero"] == {f"m{i}": int(n) for i, n in enumerate(zero.sum(axis=0)) if n}
    assert rep["out_of_range"] == {f"m{i}": int(n) for i, n in enumerate((far & ~zero).sum(axis=0))
                                   if n}
    assert (zero.sum() > 100 or keep_zeros) and far.sum() > 20  # the cases occur
