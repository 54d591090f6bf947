"""``view``: the data behind the page (against synthetic truth) and the command's errors."""

import base64
import json
import re
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("plotly", reason="the [viz] extra (plotly) is not installed")

from view_fixtures import INDEX_GONE, PALM_GONE, make_artefact_trial  # noqa: E402

from mocap2joints.cli import main  # noqa: E402
from mocap2joints.config import PalmConfig, Settings  # noqa: E402
from mocap2joints.evaluation import view as V  # noqa: E402
from mocap2joints.evaluation import view_page as VP  # noqa: E402
from mocap2joints.evaluation import view_skeleton as VS  # noqa: E402
from mocap2joints.evaluation import view_trial as VT  # noqa: E402
from mocap2joints.io import read_angle_table, write_angle_table  # noqa: E402
from mocap2joints.pipeline import process_markers  # noqa: E402


@pytest.fixture(scope="module")
def artefact_trial(tmp_path_factory):
    """A synthetic trial with gaps, a spike, a lost finger and a lost palm, on disk."""
    return make_artefact_trial(tmp_path_factory.mktemp("artefacts"))


@pytest.fixture(scope="module")
def built(artefact_trial):
    """The view at the default fps (every 48 Hz frame is within 1/30 s of a shown one)."""
    return V.build_view(artefact_trial["path"], artefact_trial["subject"])


def test_decimation_closed_form():
    idx = V.decimate(270, 48.0, 30.0)  # frame k of the page = round(k * 1.6)
    k = np.arange(idx.size - 1)
    assert np.array_equal(idx[:-1], np.round(k * 1.6).astype(int))
    assert idx[-1] == 269 and np.all(np.diff(idx) >= 1)
    assert np.array_equal(V.decimate(10, 48.0, 100.0), np.arange(10))  # fps >= rate: all
    assert V.decimate(480 * 600, 480.0, 30.0).size == 30 * 600 + 1  # 10 min at 30 fps
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(V.ConfigError):
            V.decimate(10, 48.0, bad)


def test_model_drawn_where_the_true_markers_are(built, artefact_trial):
    """Lab frame: T_lab_palm @ (model markers) lands on the noise-free markers.

    0.5 mm marker noise and a 50 ms filter leave the fitted model markers ~1 mm from the
    truth; a wrong transform (frame, inverse, palm correction) would be off by tens of mm.
    """
    trial, v = artefact_trial["trial"], built
    ok = np.isfinite(v.T_lab_palm[:, 0, 0])
    lab = V.apply_transform(v.T_lab_palm[ok], v.model_markers[ok])
    err_mm = 1e3 * np.linalg.norm(lab - trial.clean[v.frames[ok]], axis=2)
    assert np.nanmedian(err_mm) < 1.5 and np.nanpercentile(err_mm, 99) < 5.0, \
        (np.nanmedian(err_mm), np.nanpercentile(err_mm, 99))
    # the bones start at the palm origin, which is the true wrist: truth T_MC_H
    wrist = v.model_points[ok, v.point_names.index(artefact_trial["subject"].model.root_link)]
    lab_wrist = V.apply_transform(v.T_lab_palm[ok], wrist[:, None, :])[:, 0]
    true_wrist = trial.T_MC_H[v.frames[ok], :3, 3]
    assert np.median(1e3 * np.linalg.norm(lab_wrist - true_wrist, axis=1)) < 2.0
    # measured markers are the recording's (filled where filled), in the lab frame
    meas = v.measured[v.state == V.STATE_CODES["measured"]]
    raw = artefact_trial["positions"][v.frames][v.state == V.STATE_CODES["measured"]]
    assert np.allclose(meas, raw, atol=1e-9)


def test_flags_match_the_pipeline(built, artefact_trial):
    """Filled / spike / missing per sample agree with what the pipeline reports."""
    v, trial = built, artefact_trial["trial"]
    res = process_markers(trial.markers.replace(positions=artefact_trial["positions"]),
                          artefact_trial["subject"])
    assert v.info["samples_filled"] == res.summary["gaps_filled_samples"]
    assert v.info["spikes_removed"] == res.summary["spikes_removed"] >= 1
    names = v.marker_names
    # the injected short gaps are filled samples at the frames shown
    shown = {int(f): k for k, f in enumerate(v.frames)}
    n_checked = 0
    for g in trial.gaps:
        for f in range(g.start, g.start + g.length):
            if f in shown and g.kind == "short":
                assert v.state[shown[f], names.index(g.marker)] == V.STATE_CODES["filled"]
                n_checked += 1
    assert n_checked >= 1
    # the lost finger and palm are missing (0.5 s: longer than the 50 ms filled)
    k_idx = [shown[f] for f in range(INDEX_GONE.start, INDEX_GONE.stop) if f in shown]
    assert (v.state[k_idx][:, [names.index(n) for n in ("I1", "I2", "I3")]]
            == V.STATE_CODES["missing"]).all()
    # every removed spike is shown, with its raw sample, and in the flag strip
    assert len(v.rejected_index) == v.info["spikes_removed"] == len(v.events["spike_t"])
    for o in trial.outliers:  # the injected outliers are among them
        assert any(v.frames[k] == o.frame and v.marker_names[m] == o.marker
                   for k, m, _f in v.rejected_index), o
    for k, m, f in v.rejected_index:
        assert v.frames[k] == f and v.state[k, m] in (V.STATE_CODES["spike_filled"],
                                                       V.STATE_CODES["missing"])
    # residuals are the pipeline's own (here solved from the in-memory markers, which
    # the TRC file rounds to ~1e-6 mm)
    r, ref = v.residual_mm, res.ik.residuals_mm[v.frames]
    assert np.array_equal(np.isnan(r), np.isnan(ref)) and np.nanmax(np.abs(r - ref)) < 1e-4


def test_undetermined_dofs_and_unregistered_palm_are_not_drawn(built):
    v = built
    shown = {int(f): k for k, f in enumerate(v.frames)}
    dofs = [v.dof_names.index(d) for d in ("IA", "IM", "IP")]
    k_idx = [shown[f] for f in range(INDEX_GONE.start + 3, INDEX_GONE.stop - 3) if f in shown]
    assert np.isnan(v.angles[np.ix_(k_idx, dofs)]).all()
    index_m = [v.marker_names.index(n) for n in ("I1", "I2", "I3")]
    other_m = [v.marker_names.index(n) for n in ("M1", "M2", "M3", "R3", "L3")]
    assert np.isnan(v.model_markers[k_idx][:, index_m]).all()  # not invented
    assert np.isfinite(v.model_markers[k_idx][:, other_m]).all()  # the rest is drawn
    assert np.isnan(v.model_points[k_idx]).any(axis=(0, 2)).sum() >= 3  # index bones gone
    # palm lost: no palm frame, not converged, inside a band of the page
    k_palm = [shown[f] for f in range(PALM_GONE.start, PALM_GONE.stop) if f in shown]
    assert np.isnan(v.T_lab_palm[k_palm]).all() and not v.converged[k_palm].any()
    bands = V.page_payload(v)["bands"]
    for k in k_palm:
        assert any(a <= v.time[k] < b for a, b in bands)
    ok = [k for k in range(v.n_frames) if v.converged[k]]
    assert not any(a <= v.time[k] < b for k in ok for a, b in bands)


def test_angles_table_gives_the_same_view(artefact_trial, tmp_path):
    """``--angles`` (the convert table) draws what solving on the fly draws."""
    subject = artefact_trial["subject"]
    path = artefact_trial["path"]
    trial = artefact_trial["trial"]
    traj = trial.markers.replace(positions=artefact_trial["positions"])
    for method in ("kabsch", "joint"):
        s = replace(Settings(), palm=PalmConfig(method=method))
        res = process_markers(traj, subject, settings=s)
        write_angle_table(tmp_path / f"{method}.csv", res.table)
        table = read_angle_table(tmp_path / f"{method}.csv")
        solved = V.build_view(path, subject, settings=s)
        given = V.build_view(path, subject, settings=s, angles=table, angles_source="x.csv")
        a, b = solved.model_markers, given.model_markers
        assert np.array_equal(np.isnan(a), np.isnan(b))
        # The CSV keeps angles to 1e-6 deg (~1e-9 m at the finger tips).  kabsch: no
        # palm correction; joint: the correction is refitted rigidly to the filtered
        # palm-frame markers at the table's angles, which is the joint optimum's own
        # condition, so only the IK's stopping tolerance separates them.
        err = np.nanmax(np.linalg.norm(a - b, axis=2))
        assert err < 1e-7, (method, err)
        r, ref = given.residual_mm, solved.residual_mm
        assert np.array_equal(np.isnan(r), np.isnan(ref)) and np.nanmax(np.abs(r - ref)) < 1e-4
        assert np.array_equal(solved.converged, given.converged)
    table = read_angle_table(tmp_path / "joint.csv")
    with pytest.raises(V.DimensionError, match="frames"):
        V.build_view(path, subject, angles=table.replace(
            angles=table.angles[:-1], time=table.time[:-1],
            quality={k: c[:-1] for k, c in table.quality.items()}))


def _decode_i16(a):
    v = np.frombuffer(base64.b64decode(a["data"]), dtype="<i2").reshape(a["shape"])
    return np.where(v == -32768, np.nan, v * a["scale"])


def test_payload_round_trip(built, rng):
    p = V.page_payload(built)
    for key, src in (("model_markers", 1e3 * built.model_markers),
                     ("angles", np.rad2deg(built.angles)), ("residual", built.residual_mm)):
        back = _decode_i16(p[key])
        assert np.array_equal(np.isnan(back), np.isnan(src)), key
        assert np.nanmax(np.abs(back - src)) <= p[key]["scale"] / 2 + 1e-12, key
    meas = _decode_i16(p["measured"]) + np.array(p["lab_centre_mm"])
    assert np.nanmax(np.abs(meas - 1e3 * built.measured)) <= p["measured"]["scale"] / 2 + 1e-9
    # a range beyond int16 at 0.05 mm gets a coarser scale, never wraps around
    big = rng.normal(0, 1, (50, 3)) * 1e4
    enc = VP.encode_i16(big, resolution=0.05)
    assert enc["scale"] > 0.05 and np.abs(_decode_i16(enc) - big).max() <= enc["scale"] / 2 + 1e-9


def test_bands_merge_beyond_the_limit():
    t = np.arange(100) / 10.0
    conv = np.ones(100, bool)
    conv[[3, 4, 10, 50, 51, 52]] = False
    bands, gap = VT.time_bands(t, conv)
    assert bands == [[0.3, 0.5], [1.0, 1.1], [5.0, 5.3]] and gap == 0.0
    bands, gap = VT.time_bands(t, conv, limit=2)  # the two closest runs merge
    assert bands == [[0.3, 1.1], [5.0, 5.3]] and gap == pytest.approx(0.5)


# ------------------------------------------------------------------- command line
def _args(a, out, *extra):
    return ["view", str(a["path"]), "--model", str(a["dir"] / "model.urdf"),
            "--markers", str(a["dir"] / "markers.yaml"), *extra, "-o", str(out)]


def test_cli_writes_an_offline_page(artefact_trial, tmp_path, capsys):
    out = tmp_path / "v.html"
    assert main(_args(artefact_trial, out, "--fps", "12")) == 0
    html = out.read_text()
    assert "Plotly" in html and 'id="m2j-data"' in html
    # nothing to fetch: no external script, stylesheet, image or font
    assert not re.search(r"""<(script|link|img)[^>]+(src|href)=["']?(https?:)?//""", html)
    data = json.loads(re.search(r'id="m2j-data">(.*?)</script>', html, re.S).group(1)
                      .replace("<\\/", "</"))
    shown = V.decimate(270, 48.0, 12.0).size  # plus the frames of removed spikes
    assert shown <= data["n_frames"] <= shown + len(data["events"]["spike_t"])
    assert data["dofs"] == list(artefact_trial["subject"].model.dof_names)
    line = capsys.readouterr().out
    assert "shown at 12 fps" in line and "MB" in line
    assert [p.name for p in tmp_path.iterdir()] == ["v.html"]  # no temporaries left


@pytest.mark.parametrize("extra, out_name, message", [
    ((), "v.png", "HTML"),
    (("--fps", "0"), "v.html", "--fps"),
    (("--fps", "-3"), "v.html", "--fps"),
    (("--angles", "MISSING.csv"), "v.html", "no such file"),
    (("--angles", "angles.txt"), "v.html", "table"),
])
def test_cli_errors_are_one_line_and_write_nothing(artefact_trial, tmp_path, capsys, extra,
                                                   out_name, message):
    out = tmp_path / out_name
    extra = tuple(str(tmp_path / e) if e.endswith((".csv", ".txt")) else e for e in extra)
    assert main(_args(artefact_trial, out, *extra)) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err and err.startswith("mocap2joints view: error:")
    assert list(tmp_path.iterdir()) == []


def test_cli_wrong_angle_table_keeps_the_old_page(artefact_trial, tmp_path, capsys):
    """A table of another trial is refused before anything is written (atomic)."""
    from mocap2joints.angles import JointAngleTable

    dofs = artefact_trial["subject"].model.dof_names
    write_angle_table(tmp_path / "other.csv",
                      JointAngleTable(np.zeros((5, len(dofs))), dofs, np.arange(5) / 48.0))
    out = tmp_path / "v.html"
    out.write_text("old page")
    assert main(_args(artefact_trial, out, "--angles", str(tmp_path / "other.csv"),
                     "--force")) == 2
    err = capsys.readouterr().err.strip()
    assert "5 frames" in err and "270" in err and "\n" not in err
    assert out.read_text() == "old page"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.csv", "v.html"]


def test_cli_without_plotly_says_how_to_install(artefact_trial, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(V, "plotly_available", lambda: False)
    assert main(_args(artefact_trial, tmp_path / "v.html")) == 2
    assert "pip install 'mocap2joints[viz]'" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_cli_missing_trial_is_a_one_line_error(artefact_trial, tmp_path, capsys):
    a = dict(artefact_trial, path=tmp_path / "nope.c3d")
    assert main(_args(a, tmp_path / "v.html")) == 2
    err = capsys.readouterr().err.strip()
    assert "nope.c3d" in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_view_of_a_mot_table(artefact_trial, tmp_path):
    """OpenSim .mot (degrees, no quality columns): drawn at the same pose, no band."""
    subject, path = artefact_trial["subject"], artefact_trial["path"]
    s = replace(Settings(), palm=PalmConfig(method="kabsch"))
    solved = V.build_view(path, subject, settings=s)
    res = process_markers(artefact_trial["trial"].markers.replace(
        positions=artefact_trial["positions"]), subject, settings=s)
    write_angle_table(tmp_path / "a.mot", res.table)
    given = V.build_view(path, subject, settings=s, angles=read_angle_table(tmp_path / "a.mot"))
    # the solved view also shows the frames of samples robust IK rejected (a .mot table
    # does not record them): compare at the frames both show
    both, ks, kg = np.intersect1d(solved.frames, given.frames, return_indices=True)
    assert np.array_equal(both, given.frames)
    err = np.nanmax(np.linalg.norm(solved.model_markers[ks] - given.model_markers[kg], axis=2))
    assert err < 1e-5, err  # .mot keeps fewer decimals
    assert given.converged.all() and V.page_payload(given)["bands"] == []


def test_forward_kinematics_is_the_models_and_masks_undetermined_chains(hand, rng):
    from conftest import random_postures

    links, tips, _bones, point_dofs, marker_dofs = VS.skeleton(hand)
    Q = random_postures(hand, 20, rng)
    markers, points = VS.forward(hand, Q, links, tips, point_dofs, marker_dofs)
    np.testing.assert_allclose(markers, hand.marker_positions_many(Q), atol=1e-12)
    ip = hand.dof_names.index("IP")
    Q[5:, ip] = np.nan
    m2, p2 = VS.forward(hand, Q, links, tips, point_dofs, marker_dofs)
    below_ip = [i for i, s in enumerate(hand.markerset.markers)
                if s.link in ("index_middle", "index_distal")]
    assert below_ip and np.isnan(m2[5:, below_ip]).all()
    rest = [i for i in range(hand.n_markers) if i not in below_ip]
    np.testing.assert_allclose(m2[:, rest], markers[:, rest], atol=1e-12)
    np.testing.assert_allclose(m2[:5], markers[:5], atol=1e-12)
    gone = [i for i, deps in enumerate(point_dofs) if ip in deps]
    assert np.isnan(p2[5:, gone]).all() and np.isfinite(p2[5:, [0]]).all()


def test_angles_of_another_subject_or_model_are_refused(artefact_trial, tmp_path):
    """A table converted with another zero or model would be drawn wrongly: an error."""
    from mocap2joints.calibration.subject import Subject
    from mocap2joints.kinematics.model import load_model

    subject, path = artefact_trial["subject"], artefact_trial["path"]
    traj = artefact_trial["trial"].markers.replace(positions=artefact_trial["positions"])
    res = process_markers(traj, subject)
    write_angle_table(tmp_path / "a.csv", res.table)
    table = read_angle_table(tmp_path / "a.csv")
    uncal = Subject(subject.model, np.zeros(subject.model.n_dof), name="zero")
    with pytest.raises(V.ConfigError, match="another reference pose"):
        V.build_view(path, uncal, angles=table)
    with pytest.raises(V.ConfigError, match="another model"):
        V.build_view(path, Subject(load_model(), subject.zero_offsets), angles=table)


def test_angles_of_another_trial_are_refused(artefact_trial, tmp_path):
    """Same frame count, model and subject, but converted from another file: an error."""
    import shutil

    subject, path = artefact_trial["subject"], artefact_trial["path"]
    from mocap2joints.pipeline import process_trial

    write_angle_table(tmp_path / "a.csv", process_trial(path, subject).table)  # as convert
    other = tmp_path / "other.trc"
    shutil.copy(path, other)  # identical frames: only the recorded source tells them apart
    table = read_angle_table(tmp_path / "a.csv")
    assert table.meta["source"] is not None
    with pytest.raises(V.ConfigError, match="converted from trial.trc, not from other.trc"):
        V.build_view(other, subject, angles=table)


def test_zero_triples_are_missing_unless_kept(artefact_trial, tmp_path):
    """The view reads like convert: exact 0,0,0 samples are lost unless --keep-zeros."""
    from mocap2joints.io import write_markers

    trial, subject = artefact_trial["trial"], artefact_trial["subject"]
    pos = artefact_trial["positions"].copy()
    k = trial.markers.names.index("M3")
    pos[10:13, k] = 0.0  # Vicon's lost-sample triple, three frames of one fingertip
    path = tmp_path / "zeros.trc"
    write_markers(path, trial.markers.replace(positions=pos))
    fr = [int(np.argmin(np.abs(V.decimate(pos.shape[0], trial.markers.rate_hz, 1000) - f)))
          for f in (10, 11, 12)]
    lost = V.build_view(path, subject, fps=1000).state[fr, k]
    kept = V.build_view(path, subject, fps=1000, settings=replace(
        Settings(), gaps=replace(Settings().gaps, keep_zeros=True))).state[fr, k]
    # lost: filled (or missing); kept: read as positions at the lab origin, which robust IK
    # then rejects as far off the hand
    assert np.isin(lost, [V.STATE_CODES["filled"], V.STATE_CODES["missing"]]).all(), lost
    assert (kept == V.STATE_CODES["rejected"]).all(), kept


def test_a_trial_with_no_usable_frame_is_an_error(artefact_trial, tmp_path):
    """As convert: no frame converged, nothing to draw (an error, not an empty page)."""
    from mocap2joints.errors import NoUsableFramesError
    from mocap2joints.io import write_markers

    trial, subject = artefact_trial["trial"], artefact_trial["subject"]
    pos = artefact_trial["positions"].copy()
    pos[:] = np.nan  # every marker lost in every frame
    path = tmp_path / "all_lost.trc"
    write_markers(path, trial.markers.replace(positions=pos))
    with pytest.raises(NoUsableFramesError):
        V.build_view(path, subject)
