"""One trial end to end (pipeline + the ``convert`` command) against synthetic truth."""

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from conftest import TINY_URDF, tiny_markerset

from mocap2joints.calibration.subject import Subject
from mocap2joints.cli import main
from mocap2joints.config import FilterConfig, GapConfig, PalmConfig, RobustConfig, Settings
from mocap2joints.conventions import DOF_NAMES
from mocap2joints.io import read_angle_table, write_markers
from mocap2joints.kinematics.markerset import load_markerset
from mocap2joints.kinematics.model import HandModel, load_model
from mocap2joints.pipeline import process_markers
from mocap2joints.resources import model_path
from mocap2joints.synth import synthesize
from mocap2joints.trajectories import MarkerTrajectories


@pytest.fixture(scope="module")
def ds():
    # 480 Hz, full-length holds (>= 5 s), 0.5 mm marker noise, gaps and outliers
    return synthesize(3, "full", n_grasps=2, n_validation=0)


def true_subject(ds, name):
    s = ds.subjects[name]
    return Subject(HandModel(s.urdf, s.markerset, source=f"true {name}"), s.q_ref, name=name)


def hold_rms_deg(table, trial):
    """RMS error [deg] over the final 5 s of the hold (frames the pipeline reports)."""
    t = trial.markers.time
    sel = (t >= trial.hold_end_s - 5.0) & (t <= trial.hold_end_s)
    err = table.angles[sel] - trial.q_rel[sel]
    ok = np.isfinite(err).all(axis=1)
    assert ok.mean() > 0.95  # long gaps are never in the final 5 s
    return np.degrees(np.sqrt(np.mean(err[ok] ** 2))), np.degrees(np.sqrt(np.mean(err[ok] ** 2, 0)))


def test_static_holds_with_default_filter_within_1_deg(ds):
    """Issue target: with the default filter, static holds <= 1 deg RMS (0.5 mm noise)."""
    for trial in ds.by_role("grasp"):
        res = process_markers(trial.markers, true_subject(ds, trial.subject))
        assert res.table.meta["filter"]["kind"] == "moving_average"
        rms, per_dof = hold_rms_deg(res.table, trial)
        assert rms <= 1.0, (trial.trial, rms, per_dof.round(2))
        # without the filter the same frames are noisier (the filter is doing the work)
        raw = process_markers(trial.markers, true_subject(ds, trial.subject),
                              settings=replace(Settings(), filter=FilterConfig(kind="none")))
        assert hold_rms_deg(raw.table, trial)[0] > rms


def test_noise_free_markers_are_recovered_exactly(ds):
    """Clean markers through gaps/palm/IK: joint RMS <= 0.01 deg, max <= 0.05 deg."""
    trial = ds.by_role("grasp")[0]
    clean = trial.markers.replace(positions=trial.clean)
    settings = replace(Settings(), filter=FilterConfig(kind="none"))
    for method in ("kabsch", "joint"):
        s = replace(settings, palm=PalmConfig(method=method))
        res = process_markers(clean, true_subject(ds, trial.subject), settings=s)
        err = np.degrees(res.table.angles - trial.q_rel)
        assert np.sqrt(np.mean(err**2)) <= 0.01 and np.abs(err).max() <= 0.05, method
        assert np.nanmax(res.table.quality["rms_mm"]) < 1e-3  # < 1 um
        assert res.table.quality["converged"].all()


def test_missing_finger_is_nan_and_flagged_not_invented(ds):
    trial = ds.by_role("grasp")[0]
    pos = trial.clean.copy()  # no other gaps: only the ring finger goes missing
    gone = slice(100, 160)
    for name in ("R1", "R2", "R3"):
        pos[gone, trial.markers.names.index(name)] = np.nan
    res = process_markers(trial.markers.replace(positions=pos), true_subject(ds, trial.subject),
                          settings=replace(Settings(), gaps=replace(Settings().gaps, max_gap_s=0.0)))
    cols = [res.table.dof_names.index(d) for d in ("RA", "RM", "RP")]
    assert np.isnan(res.table.angles[gone][:, cols]).all()
    others = [i for i in range(15) if i not in cols]
    assert np.isfinite(res.table.angles[gone][:, others]).all()
    assert res.summary["undetermined_dof_frames"]["RM"] >= 60


# ------------------------------------------------------------------ the command
@pytest.fixture(scope="module")
def trial_file(ds, tmp_path_factory):
    trial = ds.by_role("grasp")[0]
    path = tmp_path_factory.mktemp("conv") / "g.trc"
    write_markers(path, trial.markers.slice_frames(0, 960))  # 2 s
    return path


def test_convert_writes_table_summary_and_plot(trial_file, tmp_path, capsys):
    out = tmp_path / "g.csv"
    assert main(["convert", str(trial_file), "--model", str(model_path("hand15.urdf")),
                 "--markers", str(model_path("markers19.yaml")), "-o", str(out)]) == 0
    text = out.read_text()
    assert "# units:" in text and '"TR": "deg"' in text and '"rms_mm": "mm"' in text
    df = pd.read_csv(out, comment="#")
    assert list(df.columns[:16]) == ["time", "TR", "TA", "TM", "TI", "IA", "IM", "IP", "MM", "MP",
                                     "RA", "RM", "RP", "LA", "LM", "LP"]
    for col in ("rms_mm", "max_mm", "converged", "filled"):
        assert col in df.columns
    assert len(df) == 960
    back = read_angle_table(out)
    assert np.nanmax(np.abs(back.angles)) < np.pi  # radians inside again
    summary = json.loads(out.with_suffix(".summary.json").read_text())
    assert summary["frames"] == 960 and summary["angle_units"] == "deg"
    assert {"converged_pct", "residual_rms_mm", "gaps_filled_samples", "timing_s"} <= set(summary)
    assert out.with_suffix(".residuals.png").stat().st_size > 1000
    assert "960 frames" in capsys.readouterr().out


def test_convert_mot_parquet_and_units(trial_file, tmp_path):
    mot = tmp_path / "g.mot"
    assert main(["convert", str(trial_file), "-o", str(mot), "--no-plots"]) == 0
    assert "inDegrees=yes" in mot.read_text()[:500]
    assert not mot.with_suffix(".residuals.png").exists()
    assert main(["convert", str(trial_file), "-o", str(tmp_path / "r.mot"), "--units", "rad"]) == 2
    assert not (tmp_path / "r.mot").exists()
    rad = tmp_path / "g.csv"  # shares g.summary.json with g.mot: replacing it needs --force
    assert main(["convert", str(trial_file), "-o", str(rad), "--units", "rad", "--no-plots",
                 "--no-filter", "--palm", "kabsch", "--force"]) == 0
    deg = tmp_path / "d.parquet"
    assert main(["convert", str(trial_file), "-o", str(deg), "--no-plots", "--no-filter",
                 "--palm", "kabsch"]) == 0
    a, b = read_angle_table(rad), read_angle_table(deg)
    np.testing.assert_allclose(a.angles, b.angles, atol=1e-9)
    assert pd.read_csv(rad, comment="#")["IM"].abs().max() < np.pi


def test_convert_bad_input_one_line_no_partial_output(trial_file, tmp_path, capsys):
    bad = tmp_path / "x.xlsx"
    assert main(["convert", str(trial_file), "-o", str(bad)]) == 2
    assert "use .csv, .parquet or .mot" in capsys.readouterr().err
    broken = tmp_path / "broken.trc"
    lines = trial_file.read_text().splitlines()
    broken.write_text("\n".join(lines[:50] + [lines[50][: len(lines[50]) // 2]] + lines[51:]) + "\n")
    out = tmp_path / "o.csv"
    assert main(["convert", str(broken), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "broken.trc" in err and "line" in err
    assert list(tmp_path.glob("o*")) == []


# ------------------------------------------------------- other marker sets / models
def test_other_marker_set_through_the_pipeline(ds, rng):
    """markers_tipmid.yaml (labels RP1, RIMID, ...) on the bundled model."""
    model = load_model(None, model_path("markers_tipmid.yaml"))
    n = 240
    q = model.neutral() + np.radians(20) * (0.5 + 0.5 * np.sin(np.linspace(0, 3, n)))[:, None]
    # only the nail marker follows TM and TI, and near a straight thumb IP the two are
    # barely separable (ill-conditioned): keep TI flexed here
    q[:, model.dof_names.index("TI")] = np.radians(50)
    q = np.clip(q, model.lower, model.upper)
    P = model.marker_positions_many(q)
    traj = MarkerTrajectories(P, load_markerset(model_path("markers_tipmid.yaml")).labels, 120.0)
    settings = replace(Settings(), filter=FilterConfig(kind="none"))
    res = process_markers(traj, Subject.from_model(model), settings=settings)
    assert res.table.dof_names == model.dof_names
    # the fingers are determined: exact
    fingers = [i for i, d in enumerate(model.dof_names) if d not in ("TR", "TA", "TM", "TI")]
    np.testing.assert_allclose(res.table.angles[:, fingers], q[:, fingers], atol=np.radians(0.01))
    # the thumb's TM/TI have a mirror twin that fits the single nail marker exactly (see
    # markers_tipmid.yaml): whichever the solver follows, it must reproduce the markers
    assert np.nanmax(res.table.quality["max_mm"]) < 1e-3


def test_inline_model_through_the_pipeline(rng):
    ms = tiny_markerset()
    model = HandModel(TINY_URDF, ms, source="tiny")
    q = np.column_stack([np.linspace(0.1, 1.2, 100), np.linspace(1.0, 0.0, 100)])
    P_H = model.marker_positions_many(q)
    # the palm moves through the lab: a fixed rotation about z and a translation
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    P = P_H @ R.T + np.array([0.2, -0.1, 0.9])
    res = process_markers(MarkerTrajectories(P, ms.names, 100.0), Subject.from_model(model),
                          settings=replace(Settings(), filter=FilterConfig(kind="none")))
    assert res.table.dof_names == ("j1", "j2")
    np.testing.assert_allclose(res.table.angles, q, atol=1e-7)


# ------------------------------------------------------------------ outliers
def _without_outliers(trial):
    """The trial's markers with the injected outlier samples set missing (the oracle)."""
    pos = trial.markers.positions.copy()
    for o in trial.outliers:
        pos[o.frame, trial.markers.names.index(o.marker)] = np.nan
    return trial.markers.replace(positions=pos)


NO_SPIKES = replace(Settings(), gaps=replace(GapConfig(), max_spike_mm=None))


@pytest.mark.parametrize("profile", ["full", "sample"])
def test_outliers_removed_filled_and_reported(ds, profile):
    """Outliers are removed before filling: the result is that of the pipeline on the
    markers with exactly the injected outlier samples missing; reported per marker."""
    data = ds if profile == "full" else synthesize(1, "sample", n_grasps=4, n_validation=2)
    trials = [t for t in data.trials if t.outliers]
    assert len(trials) >= 2
    for trial in trials:
        subject = true_subject(data, trial.subject)
        res = process_markers(trial.markers, subject)
        oracle = process_markers(_without_outliers(trial), subject, settings=NO_SPIKES)
        np.testing.assert_array_equal(res.table.angles, oracle.table.angles)
        np.testing.assert_array_equal(res.table.quality["filled"], oracle.table.quality["filled"])
        frames = [o.frame for o in trial.outliers]
        assert (res.table.quality["filled"][frames] >= 1).all()
        counts = dict.fromkeys(res.gaps.spikes.names, 0)
        for o in trial.outliers:
            counts[o.marker] += 1
        assert res.gaps.spikes.counts == counts
        assert res.summary["spikes_removed"] == len(trial.outliers)
        assert res.summary["gaps"]["totals"]["spikes_removed"] == len(trial.outliers)
        per_marker = {n: d["spikes_removed"] for n, d in res.summary["gaps"]["markers"].items()}
        assert per_marker == counts
        assert res.table.meta["spikes"] == {"max_spike_mm": 5.0,
                                            "spikes_removed": len(trial.outliers),
                                            "markers": counts}
        json.dumps(res.summary), json.dumps(res.table.meta)  # JSON-ready
        # disabled (and robust IK, which rejects them as one-frame ghosts): the outliers
        # stay in, and the pipeline says so
        off = process_markers(trial.markers, subject,
                              settings=replace(NO_SPIKES, robust=RobustConfig(
                                  repair_swaps=False, reject_outliers=False)))
        assert off.summary["spikes_removed"] == 0
        assert off.table.meta["spikes"]["max_spike_mm"] is None
        assert not np.array_equal(off.table.angles, res.table.angles, equal_nan=True)
        # the spike filter alone disabled: robust IK rejects outlier samples only
        robust_only = process_markers(trial.markers, subject, settings=NO_SPIKES)
        injected = {(o.marker, o.frame) for o in trial.outliers}
        got = {(m, f) for m, runs in robust_only.table.meta["robust_flags"]["rejected"].items()
               for a, b in runs for f in range(a, b)}
        assert got and got <= injected, (got, injected)


@pytest.mark.parametrize("profile, seeds, n_grasps, n_validation",
                         [("full", (0, 1, 2), 2, 0), ("sample", (0, 1), 4, 2)])
def test_angles_at_outlier_frames_as_good_as_neighbours(profile, seeds, n_grasps, n_validation):
    """Unfiltered (each frame stands alone), the finger DoFs of an outlier's finger at
    the outlier frame are as close to the truth as at the 10 frames either side.

    Pooled RMS over >= 40 errors (>= 12 outliers x 3-4 DoFs): if the outlier frames'
    errors are distributed like the neighbours', the ratio is within ~1.3 (chi^2, 99 %);
    1.5 leaves room for the 48 Hz fill's interpolation error (spline through 2 + 2
    samples 21 ms apart).  With detection off the 10-20 mm outliers give >= 4x.
    """
    settings = replace(Settings(), filter=FilterConfig(kind="none"))
    # detection off: no spike removal and no robust rejection (which would drop them too)
    off = replace(settings, gaps=replace(GapConfig(), max_spike_mm=None),
                  robust=RobustConfig(repair_swaps=False, reject_outliers=False))
    at_on, at_off, near = [], [], []
    for seed in seeds:
        d = synthesize(seed, profile, n_grasps=n_grasps, n_validation=n_validation)
        for trial in (t for t in d.trials if t.outliers):
            subject = true_subject(d, trial.subject)
            on = process_markers(trial.markers, subject, settings=settings).table.angles
            raw = process_markers(trial.markers, subject, settings=off).table.angles
            err_on, err_off = on - trial.q_rel, raw - trial.q_rel
            n = trial.markers.n_frames
            for o in trial.outliers:
                cols = [i for i, dof in enumerate(DOF_NAMES) if dof[0] == o.marker[0]]
                f = o.frame
                nb = np.r_[f - 10:f, f + 1:f + 11]
                nb = nb[(nb >= 0) & (nb < n)]
                at_on.append(err_on[f, cols])
                at_off.append(err_off[f, cols])
                near.append(err_on[np.ix_(nb, cols)].ravel())

    def rms(parts):
        v = np.concatenate(parts)
        assert np.isfinite(v).all()
        return float(np.sqrt(np.mean(v**2)))

    assert len(at_on) >= 12
    assert rms(at_on) <= 1.5 * rms(near), (rms(at_on), rms(near))
    assert rms(at_off) >= 3.0 * rms(near), (rms(at_off), rms(near))


def test_views_of_a_recording_keep_whole_samples_and_every_field():
    """``slice_frames`` / ``select`` (views: their samples are not checked again) hold
    what the checked constructor makes of the same arrays, and keep every other field.

    Oracle: ``MarkerTrajectories`` built from the sliced arrays with the check.
    """
    rng = np.random.default_rng(2)
    X = rng.normal(size=(50, 4, 3))
    X[rng.random((50, 4)) < 0.2, rng.integers(0, 3)] = np.nan  # partial: made whole
    t = MarkerTrajectories(X, ["a", "b", "c", "d"], 120.0, filled=rng.random((50, 4)) < 0.1,
                           frame="S_H", meta={"source": "x"})
    for v, (rows, cols) in ((t.slice_frames(7, 31), (slice(7, 31), slice(None))),
                            (t.select(["c", "a"]), (slice(None), [2, 0])),
                            (t.select(["b", "c"]), (slice(None), [1, 2]))):
        ref = MarkerTrajectories(X[rows][:, cols], np.array(t.names)[cols], t.rate_hz,
                                 time=t.time[rows], filled=t.filled[rows][:, cols],
                                 frame=t.frame, meta=t.meta)
        assert np.array_equal(v.positions, ref.positions, equal_nan=True)
        assert np.isnan(v.positions).any(axis=2).sum() == np.isnan(v.positions).all(axis=2).sum()
        assert (v.names, v.rate_hz, v.frame, v.meta) == (ref.names, ref.rate_hz, ref.frame,
                                                         ref.meta)
        assert np.array_equal(v.time, ref.time) and np.array_equal(v.filled, ref.filled)
