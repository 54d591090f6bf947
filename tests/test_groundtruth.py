import json

import numpy as np
import pytest

from mocap2joints.conventions import DOF_NAMES
from mocap2joints.dataset.groundtruth import build_ground_truth, write_ground_truth_files
from mocap2joints.errors import DatasetError, DimensionError, FileFormatError

SENSORS = ("G1", "G2", "G3")


def _fmt(v):
    return "" if not np.isfinite(v) else repr(float(v))


def _batch_dir(tmp_path, rng, *, n=6, glove_missing=(), nan_posture=(), shuffle_cols=True,
               units="deg", noise=True):
    """A fake batch output: postures [deg] with shuffled DoF columns and extra columns."""
    ids = [f"V{i:02d}" for i in range(n)]
    X_deg = rng.uniform(-20, 80, (n, 15))
    for i in nan_posture:
        X_deg[i, 4] = np.nan
    cols = list(DOF_NAMES)
    if shuffle_cols:
        cols = list(rng.permutation(cols))
    scale = 1.0 if units == "deg" else np.pi / 180
    lines = [f"# units: {units}", "# a comment", "trial,subject,object," + ",".join(cols) + ",n_used"]
    for i, tid in enumerate(ids):
        vals = [X_deg[i, DOF_NAMES.index(c)] * scale for c in cols]
        lines.append(f"{tid},S2,obj {i}," + ",".join(map(_fmt, vals)) + ",50")
    (tmp_path / "validation_postures.csv").write_text("\n".join(lines) + "\n")
    Y = rng.normal(1.0, 0.3, (n, len(SENSORS)))
    order = list(rng.permutation(n))  # glove rows in another order than the postures
    g = ["# units: V", "trial," + ",".join(SENSORS)]
    g += [f"{ids[i]}," + ",".join(map(_fmt, Y[i])) for i in order if i not in glove_missing]
    (tmp_path / "glove_static.csv").write_text("\n".join(g) + "\n")
    if noise:
        A = rng.normal(size=(3, 3))
        R = A @ A.T * 1e-3
        r = ["# units: (V)^2", "sensor," + ",".join(SENSORS)]
        r += [f"{s}," + ",".join(map(_fmt, R[k])) for k, s in enumerate(SENSORS)]
        (tmp_path / "glove_noise.csv").write_text("\n".join(r) + "\n")
    else:
        R = None
    return ids, np.deg2rad(X_deg), Y, R


def test_pairs_columns_by_trial(tmp_path, rng):
    ids, X, Y, R = _batch_dir(tmp_path, rng)
    gt = build_ground_truth(tmp_path)
    assert gt.postures.shape == (6, 15) and gt.readings.shape == (6, 3)
    assert gt.R.shape == (3, 3)
    assert gt.ids == tuple(ids) and gt.dofs == DOF_NAMES and gt.sensors == SENSORS
    np.testing.assert_allclose(gt.postures, X, rtol=1e-14)
    np.testing.assert_allclose(gt.readings, Y, rtol=1e-14)
    np.testing.assert_allclose(gt.R, R, rtol=1e-14)
    assert gt.excluded == ()
    assert gt.meta["units"]["X"] == "rad" and gt.meta["units"]["Y"] == "V"


def test_radian_tables_and_no_glove(tmp_path, rng):
    ids, X, _, _ = _batch_dir(tmp_path, rng, units="rad", noise=False)
    (tmp_path / "glove_static.csv").unlink()
    gt = build_ground_truth(tmp_path)
    np.testing.assert_allclose(gt.postures, X, rtol=1e-12)
    assert gt.readings is None and gt.R is None and gt.sensors is None
    npz, side = write_ground_truth_files(gt, tmp_path / "gt_out")
    assert (npz.name, side.name) == ("gt_out.npz", "gt_out.json")
    with np.load(npz, allow_pickle=False) as z:
        assert set(z.files) == {"X", "dofs", "ids"}
        np.testing.assert_array_equal(z["X"], gt.postures.T)  # the file: one per column


def test_unpaired_postures_excluded_and_reported(tmp_path, rng):
    ids, X, Y, _ = _batch_dir(tmp_path, rng, glove_missing=(1, 4), nan_posture=(2,))
    gt = build_ground_truth(tmp_path)
    keep = [0, 3, 5]
    assert gt.ids == tuple(ids[i] for i in keep)
    np.testing.assert_allclose(gt.postures, X[keep], rtol=1e-14)
    np.testing.assert_allclose(gt.readings, Y[keep], rtol=1e-14)
    reasons = dict(gt.excluded)
    assert set(reasons) == {ids[1], ids[2], ids[4]}
    assert "no glove reading" in reasons[ids[1]] and "IA" in reasons[ids[2]]
    with pytest.raises(DatasetError) as ei:
        build_ground_truth(tmp_path, strict=True)
    assert len(ei.value.problems) == 3


def test_cli_writes_npz_and_sidecar(tmp_path, rng, capsys):
    from mocap2joints.cli import main
    from mocap2joints.io.postures import read_ground_truth

    ids, X, Y, R = _batch_dir(tmp_path, rng, glove_missing=(0,))
    assert main(["groundtruth", str(tmp_path), "-o", str(tmp_path / "gt" / "GT.npz")]) == 0
    assert "excluded V00" in capsys.readouterr().out
    back = read_ground_truth(tmp_path / "gt" / "GT.npz")
    np.testing.assert_allclose(back.postures, X[1:], rtol=1e-14)
    np.testing.assert_allclose(back.readings, Y[1:], rtol=1e-14)
    assert tuple(back.ids) == tuple(ids[1:])
    with np.load(tmp_path / "gt" / "GT.npz", allow_pickle=False) as z:
        np.testing.assert_allclose(z["R"], R)
    side = json.loads((tmp_path / "gt" / "GT.json").read_text())
    assert side["shapes"] == {"X": [15, 5], "Y": [3, 5], "R": [3, 3]}
    assert side["excluded"][0]["trial"] == "V00"
    assert len(side["provenance"]["validation_postures_sha256"]) == 64
    assert [p.name for p in (tmp_path / "gt").iterdir()] and not [
        p for p in (tmp_path / "gt").iterdir() if p.name.startswith(".")]


def test_bad_inputs(tmp_path, rng):
    with pytest.raises(DatasetError, match="validation_postures.csv not found"):
        build_ground_truth(tmp_path)
    _batch_dir(tmp_path, rng)
    p = tmp_path / "validation_postures.csv"
    p.write_text("# units: deg\ntrial,TR\nV00,1.0\n")
    with pytest.raises(DimensionError, match="missing TA"):
        build_ground_truth(tmp_path)
    p.write_text("# units: deg\ntrial," + ",".join(DOF_NAMES) + "\n")
    with pytest.raises(DatasetError, match="no validation postures"):
        build_ground_truth(tmp_path)
    p.write_text("# units: deg\ntrial," + ",".join(DOF_NAMES) + "\nV00" + ",1" * 15 + "\n")
    (tmp_path / "glove_static.csv").write_text("# units: V\nsensor,G1\nV00,1.0\n")
    with pytest.raises(FileFormatError, match="first column must be 'trial'"):
        build_ground_truth(tmp_path)


def test_the_file_keeps_columns_and_the_api_holds_rows(tmp_path, rng):
    from mocap2joints.io.postures import GroundTruth, read_ground_truth, write_ground_truth

    # N == n == m: orientation can not be told from the shapes, only from the names
    X, Y = rng.normal(size=(15, 15)), rng.normal(size=(15, 15))
    ids = np.array([f"p{i}" for i in range(15)])
    sensors = tuple(f"g{i}" for i in range(15))
    write_ground_truth(tmp_path / "GT.npz", GroundTruth(postures=X, dofs=DOF_NAMES, ids=ids,
                                                        readings=Y, sensors=sensors))
    with np.load(tmp_path / "GT.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["X"], X.T)  # file: one posture per column
        np.testing.assert_array_equal(z["Y"], Y.T)
    back = read_ground_truth(tmp_path / "GT.npz")
    np.testing.assert_array_equal(back.postures, X)
    np.testing.assert_array_equal(back.readings, Y)


def test_deprecated_column_aliases_of_ground_truth_still_work_and_warn(tmp_path, rng):
    from dataclasses import replace

    from mocap2joints.dataset.groundtruth import GroundTruthSet
    from mocap2joints.io.postures import GroundTruth, read_ground_truth, write_ground_truth

    X, Y = rng.normal(size=(7, 15)), rng.normal(size=(7, 3))  # rows = postures
    ids = np.array([f"p{i}" for i in range(7)])
    new = GroundTruth(postures=X, dofs=DOF_NAMES, ids=ids, readings=Y, sensors=SENSORS)
    with pytest.warns(DeprecationWarning, match=r"GroundTruth\(postures=, readings="):
        old = GroundTruth(X=X.T, dofs=DOF_NAMES, ids=ids, Y=Y.T, sensors=SENSORS)
    np.testing.assert_array_equal(old.postures, new.postures)
    np.testing.assert_array_equal(old.readings, new.readings)
    with pytest.warns(DeprecationWarning, match="positional"):
        pos = GroundTruth(X.T, DOF_NAMES, ids, Y.T, SENSORS)
    np.testing.assert_array_equal(pos.postures, X)
    with pytest.warns(DeprecationWarning, match=r"GroundTruth\.postures"):
        np.testing.assert_array_equal(new.X, X.T)
    with pytest.warns(DeprecationWarning, match=r"GroundTruth\.readings"):
        np.testing.assert_array_equal(new.Y, Y.T)
    with pytest.raises(TypeError, match="not both"), pytest.warns(DeprecationWarning):
        GroundTruth(X=X.T, postures=X, dofs=DOF_NAMES, ids=ids)
    with pytest.raises(TypeError, match="needs postures"):
        GroundTruth(dofs=DOF_NAMES, ids=ids)
    write_ground_truth(tmp_path / "GT.npz", old)  # the deprecated object writes the same file
    np.testing.assert_array_equal(read_ground_truth(tmp_path / "GT.npz").postures, X)
    assert replace(new, ids=ids[::-1]).ids[0] == "p6"  # dataclasses.replace keeps working

    gs = GroundTruthSet(postures=X, dofs=DOF_NAMES, ids=tuple(ids), readings=Y, sensors=SENSORS)
    with pytest.warns(DeprecationWarning, match=r"GroundTruthSet\.postures"):
        np.testing.assert_array_equal(gs.X, X.T)
    with pytest.warns(DeprecationWarning, match=r"GroundTruthSet\.readings"):
        np.testing.assert_array_equal(gs.Y, Y.T)
    with pytest.warns(DeprecationWarning, match=r"GroundTruthSet\(postures=, readings="):
        gs_old = GroundTruthSet(X=X.T, dofs=DOF_NAMES, ids=tuple(ids), Y=Y.T, sensors=SENSORS)
    np.testing.assert_array_equal(gs_old.readings, Y)
    assert gs_old.excluded == () and gs_old.meta == {}


def test_building_and_writing_never_uses_the_deprecated_aliases(tmp_path, rng):
    import warnings

    from mocap2joints.cli import main

    _batch_dir(tmp_path, rng, n=20)  # 20 postures: enough for H of 15 DoFs
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        gt = build_ground_truth(tmp_path)
        write_ground_truth_files(gt, tmp_path / "GT.npz")
        assert main(["groundtruth", str(tmp_path), "-o", str(tmp_path / "cli.npz")]) == 0
        assert main(["calibrate-glove", str(tmp_path / "cli.npz"), "-o",
                     str(tmp_path / "H.csv")]) == 0
        assert main(["calibrate-glove", str(tmp_path / "cli.npz"), "--offset", "-o",
                     str(tmp_path / "H1.csv")]) == 0



def test_deprecation_warnings_point_at_the_callers_line(rng):
    """Python shows a DeprecationWarning by default only when it is attributed to the
    user's code (``__main__``): every deprecated spelling must name the caller's file."""
    from mocap2joints.dataset.groundtruth import GroundTruthSet
    from mocap2joints.io.postures import GroundTruth
    from mocap2joints.synergy.glove import calibrate_glove

    X, Y = rng.normal(size=(20, 15)), rng.normal(size=(20, 3))
    ids = np.array([f"p{i}" for i in range(20)])
    gt = GroundTruth(postures=X, dofs=DOF_NAMES, ids=ids, readings=Y, sensors=SENSORS)
    gs = GroundTruthSet(postures=X, dofs=DOF_NAMES, ids=tuple(ids), readings=Y, sensors=SENSORS)
    cal = calibrate_glove(postures=X, readings=Y)
    uses = {
        "GroundTruth.X": lambda: gt.X,
        "GroundTruth.Y": lambda: gt.Y,
        "GroundTruthSet.X": lambda: gs.X,
        "GroundTruthSet.Y": lambda: gs.Y,
        "GloveCalibration.residuals": lambda: cal.residuals,
        "GroundTruth(X=...)": lambda: GroundTruth(X=X.T, dofs=DOF_NAMES, ids=ids),
        "GroundTruthSet(X=...)": lambda: GroundTruthSet(X=X.T, dofs=DOF_NAMES, ids=tuple(ids)),
        "calibrate_glove(X, Y)": lambda: calibrate_glove(X.T, Y.T),
    }
    for what, use in uses.items():
        with pytest.warns(DeprecationWarning) as rec:
            use()
        assert [w.filename for w in rec] == [__file__], what
