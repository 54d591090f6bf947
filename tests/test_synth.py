"""Synthetic dataset generator: determinism, truths against independent oracles, files."""

import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import ConfigError
from mocap2joints.kinematics.handparams import load_hand_params
from mocap2joints.kinematics.markerset import load_markerset
from mocap2joints.kinematics.model import HandModel
from mocap2joints.synth import OBJECTS, synthesize, write_dataset
from mocap2joints.synth.hands import SEGMENT_FACTOR_RANGE
from mocap2joints.synth.trials import LONG_GAP_S, OUTLIER_MM, REACH_M, SHORT_GAP_S, TURN_DEG

NOISE_M = 0.5e-3
RATE = 48.0


@pytest.fixture(scope="module")
def ds():
    return synthesize(5, "sample", n_grasps=5, n_validation=4)


@pytest.fixture(scope="module")
def written(ds, tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "data"
    write_dataset(ds, out, command="test-command")
    return out


def _arrays(d):
    out = []
    for t in d.trials:
        out += [t.q, t.T_MC_H, t.clean, t.markers.positions]
        if t.glove is not None:
            out.append(t.glove)
    return out


def test_same_seed_identical_different_seed_differs(ds):
    again = synthesize(5, "sample", n_grasps=5, n_validation=4)
    for a, b in zip(_arrays(ds), _arrays(again), strict=True):
        np.testing.assert_array_equal(a, b)  # NaN == NaN in assert_array_equal
    other = synthesize(6, "sample", n_grasps=5, n_validation=4)
    assert not np.allclose(ds.trials[1].q, other.trials[1].q)
    assert not np.allclose(ds.subjects["S1"].q_ref, other.subjects["S1"].q_ref)


def test_trial_does_not_depend_on_the_number_of_trials(ds):
    small = synthesize(5, "sample", n_grasps=2, n_validation=1)
    np.testing.assert_array_equal(small.trial("S1_g002").markers.positions,
                                  ds.trial("S1_g002").markers.positions)
    np.testing.assert_array_equal(small.trial("S2_v001").glove, ds.trial("S2_v001").glove)


def test_profile_shape_and_ids(ds):
    assert ds.profile.rate_hz == RATE
    ids = [t.trial for t in ds.trials]
    assert len(ids) == len(set(ids)) == 2 + 5 + 4
    assert [t.role for t in ds.trials].count("reference") == 2
    assert [t.object for t in ds.by_role("grasp")] == list(OBJECTS[:5])
    assert {t.fmt for t in ds.trials} == {"c3d", "trc"}
    assert ds.trial("S1_ref").fmt == ds.trial("S2_ref").fmt == "trc"
    g = ds.trial("S1_g001")
    assert g.markers.n_frames == round((0.6 + 5.0) * RATE) + 1
    assert g.hold_start_s == pytest.approx(0.6)
    full = synthesize(0, "full", n_grasps=1, n_validation=0)
    assert full.profile.rate_hz == 480 and full.trial("S1_g001").hold_end_s - \
        full.trial("S1_g001").hold_start_s >= 5.0


def test_bad_settings_raise_config_error():
    with pytest.raises(ConfigError, match="profile"):
        synthesize(0, "tiny")
    with pytest.raises(ConfigError, match=">= 0"):
        synthesize(0, "sample", n_grasps=-1)
    with pytest.raises(ConfigError, match="30 Hz"):
        synthesize(0, "sample", rate_hz=10)


def test_subjects_scaled_with_marker_fractions_kept(ds):
    nominal = load_hand_params()
    ms0 = load_markerset()
    s1, s2 = ds.subjects["S1"], ds.subjects["S2"]
    assert s1.size_factor != s2.size_factor
    for s in (s1, s2):
        for c0 in nominal.chains:
            c = s.params.chain(c0.name)
            for seg, L0 in c0.lengths.items():
                f = c.lengths[seg] / (L0 * s.size_factor)
                assert SEGMENT_FACTOR_RANGE[0] <= f <= SEGMENT_FACTOR_RANGE[1]
        for m0 in ms0.markers:
            m = s.markerset[m0.name]
            if m0.link == "palm":
                np.testing.assert_allclose(m.offset[:2], np.array(m0.offset[:2]) * s.size_factor)
                continue
            chain, seg = m0.link.split("_", 1)
            frac0 = m0.offset[0] / nominal.chain(chain).lengths[seg]
            frac = m.offset[0] / s.params.chain(chain).lengths[seg]
            assert frac == pytest.approx(frac0, rel=1e-12)
            assert m.offset[1:] == pytest.approx(m0.offset[1:])
        ref = np.rad2deg(s.q_ref)
        for d, v in zip(DOF_NAMES, ref, strict=True):
            bound = 10 if d.startswith("T") else 5 if d in ("IA", "RA", "LA") else 8
            assert abs(v) <= bound


def test_clean_markers_equal_pinocchio_fk_in_the_capture_frame(ds, rng):
    for t in ds.trials[::3]:
        s = ds.subjects[t.subject]
        model = HandModel(s.urdf, s.markerset)  # Pinocchio, independent of synth's NumPy FK
        for f in rng.choice(t.markers.n_frames, 5, replace=False):
            p_H = model.marker_positions(t.q[f])
            T = t.T_MC_H[f]
            np.testing.assert_allclose(t.clean[f], p_H @ T[:3, :3].T + T[:3, 3], atol=1e-10)


def test_palm_motion_magnitudes(ds):
    for t in ds.trials:
        i = int(round(t.hold_start_s * RATE))
        T0, T1 = t.T_MC_H[0], t.T_MC_H[i]
        np.testing.assert_allclose(T1[:3, :3] @ T1[:3, :3].T, np.eye(3), atol=1e-12)
        dist = np.linalg.norm(T1[:3, 3] - T0[:3, 3])
        ang = np.rad2deg(Rotation.from_matrix(T0[:3, :3].T @ T1[:3, :3]).magnitude())
        # reach/turn plus drift (<= 2 * 3 mm * sqrt(3), <= 2 * 0.6 deg * sqrt(3))
        assert REACH_M[0] - 0.011 <= dist <= REACH_M[1] + 0.011
        assert TURN_DEG[0] - 2.1 <= ang <= TURN_DEG[1] + 2.1
        hold = np.linalg.norm(t.T_MC_H[i:, :3, 3] - T1[:3, 3], axis=1).max()
        assert hold < 0.021  # slow drift only during the hold


def _noise_samples(t):
    r = t.markers.positions - t.clean
    keep = ~np.isnan(r[..., 0])
    for o in t.outliers:
        keep[o.frame, t.markers.names.index(o.marker)] = False
    return r, keep


def test_marker_noise_sd_is_half_a_millimetre(ds):
    palm = list(ds.subjects["S1"].markerset.palm_indices)
    res_palm, res_all = [], []
    for t in ds.trials:
        r, keep = _noise_samples(t)
        res_all.append(r[keep])
        res_palm.append(r[:, palm][keep[:, palm]])
    for res in (np.concatenate(res_all).ravel(), np.concatenate(res_palm).ravel()):
        n = res.size
        # sd of a Gaussian sample sd: sigma / sqrt(2 n); allow 5 of them
        assert abs(res.std() - NOISE_M) < 5 * NOISE_M / np.sqrt(2 * n)
        assert abs(res.mean()) < 5 * NOISE_M / np.sqrt(n)


def test_postures_inside_joint_limits(ds):
    for t in ds.trials:
        s = ds.subjects[t.subject]
        model = s.model
        assert np.all(t.q >= model.lower) and np.all(t.q <= model.upper), t.trial
        np.testing.assert_allclose(t.q - s.q_ref, t.q_rel, atol=1e-12)


def test_static_hold_is_still_and_window_is_the_papers(ds):
    for t in ds.trials:
        fr = t.static_frames
        assert len(fr) == 50
        np.testing.assert_allclose(t.time[fr], np.linspace(t.time[-1] - 5.0, t.time[-1], 50)
                                   if t.role != "reference" else np.linspace(0, t.time[-1], 50),
                                   atol=0.5 / RATE)
        if t.role != "reference":
            assert t.time[fr[0]] >= t.hold_start_s - 1e-9
            hold = np.rad2deg(t.q_rel[fr])
            # tremor sd 0.3 deg: no sample of the window is more than ~7 sd from the mean
            assert np.abs(hold - hold.mean(0)).max() < 2.0
            np.testing.assert_allclose(t.static_posture, t.q_rel[fr].mean(0))


def test_latent_structure_dominates_static_postures():
    big = synthesize(11, "sample", n_grasps=60, n_validation=40, rate_hz=30)
    X = np.vstack([big.static_postures("grasp"), big.static_postures("validation")])
    Xc = X - X.mean(0)
    w, v = np.linalg.eigh(Xc.T @ Xc / (len(X) - 1))
    w, v = w[::-1], v[:, ::-1]
    share = np.cumsum(w) / w.sum()
    assert share[2] > 0.7 and share[3] > 0.9
    # the first principal direction is the "power closing" synergy
    u1 = big.latent.directions[:, 0]
    assert abs(v[:, 0] @ u1) > 0.9
    # the remaining 11 eigenvalues are residual-sized (2.5 deg): within a factor 2.5
    tail = np.sqrt(w[4:])
    assert np.all(tail < 2.5 * big.latent.residual_sd) and np.all(
        tail > big.latent.residual_sd / 2.5)


def test_gaps_and_outliers_as_recorded(ds):
    s = ds.subjects["S1"].markerset
    palm = set(s.palm)
    for t in ds.trials:
        names = t.markers.names
        expect = np.zeros((t.markers.n_frames, len(names)), bool)
        for g in t.gaps:
            assert g.marker not in palm
            lo, hi = SHORT_GAP_S if g.kind == "short" else LONG_GAP_S
            assert max(1, round(lo * RATE)) <= g.length <= round(hi * RATE)
            assert g.start >= 1 and g.start + g.length <= t.markers.n_frames - 1
            if g.kind == "long":
                assert t.role != "reference"
                assert g.start + g.length <= t.static_frames[0]  # never in the final 5 s
            expect[g.start:g.start + g.length, names.index(g.marker)] = True
        np.testing.assert_array_equal(t.markers.missing, expect)
        r, keep = _noise_samples(t)
        err = np.linalg.norm(r, axis=2)
        assert np.nanmax(np.where(keep, err, np.nan)) < 6 * NOISE_M  # no unrecorded jumps
        for o in t.outliers:
            j = names.index(o.marker)
            assert o.marker not in palm
            assert OUTLIER_MM[0] <= np.linalg.norm(o.displacement) * 1e3 <= OUTLIER_MM[1]
            np.testing.assert_allclose(r[o.frame, j], o.displacement, atol=6 * NOISE_M)
    n_long = sum(g.kind == "long" for t in ds.trials for g in t.gaps)
    n_out = sum(len(t.outliers) for t in ds.trials)
    assert n_long > 0 and n_out > 0


def _play(u, b):
    """Independent scalar backlash: output moves only when the input leaves the band."""
    out, p = [], u[0]
    for x in u:
        if x > p + b:
            p = x - b
        elif x < p - b:
            p = x + b
        out.append(p)
    return np.array(out)


def test_glove_readings_follow_the_stated_model(ds):
    glove = ds.subjects["S2"].glove
    assert ds.subjects["S1"].glove is None
    np.testing.assert_allclose(glove.H, glove.gain[:, None] * glove.weights)
    amp = glove.gain * np.abs(glove.weights).sum(1) * np.deg2rad(60)
    np.testing.assert_allclose(glove.noise_sd, 0.05 * amp)
    assert np.rad2deg(2 * glove.play_half_width_rad) == pytest.approx(2.0)
    # dominant weight of each sensor on its MCP
    for k, dof in enumerate(("TM", "IM", "MM", "RM", "LM")):
        assert np.argmax(glove.weights[k]) == DOF_NAMES.index(dof)
    resid = []
    for t in ds.trials:
        if t.subject != "S2":
            assert t.glove is None
            continue
        u = t.q_rel @ glove.weights.T
        s = glove.saturation_rad
        for k in range(5):
            expect = glove.offset[k] + glove.gain[k] * s * np.tanh(
                _play(u[:, k], glove.play_half_width_rad) / s)
            np.testing.assert_allclose(t.glove_clean[:, k], expect, atol=1e-12)
        resid.append(t.glove - t.glove_clean)
    resid = np.concatenate(resid)
    n = len(resid)
    np.testing.assert_allclose(resid.std(0), glove.noise_sd,
                               atol=float(5 * glove.noise_sd.max() / np.sqrt(2 * n)))


def test_written_dataset_reads_back(ds, written):
    from mocap2joints.dataset.manifest import load_dataset
    from mocap2joints.io import read_markers

    man = pd.read_csv(written / "manifest.csv", keep_default_na=False)
    assert list(man.columns) == ["subject", "trial", "file", "role", "object", "glove",
                                 "markerset", "model"]
    assert list(man.trial) == [t.trial for t in ds.trials]
    dset = load_dataset(written)  # the project's own manifest validation
    assert len(dset.trials) == len(ds.trials)
    for row in man.itertuples():
        t = ds.trial(row.trial)
        assert row.role == t.role and row.object == t.object
        assert (row.glove != "") == (t.subject == "S2")
        rec = read_markers(written / row.file)
        assert rec.names == t.markers.names == ds.subjects[t.subject].markerset.labels
        assert rec.rate_hz == RATE and rec.meta["units"] == "mm"
        np.testing.assert_array_equal(rec.missing, t.markers.missing)
        np.testing.assert_allclose(rec.positions, t.markers.positions, atol=1e-6,
                                   equal_nan=True)
        truth_path = written / "truth" / f"{row.trial}.csv"
        assert truth_path.read_text().splitlines()[0] == "# units: deg"
        truth = pd.read_csv(truth_path, comment="#")
        assert list(truth.columns) == ["time", *DOF_NAMES]
        np.testing.assert_allclose(truth[list(DOF_NAMES)].to_numpy(), np.rad2deg(t.q_rel),
                                   atol=0.0051)
        if row.glove:
            gpath = written / row.glove
            assert gpath.read_text().startswith("# synthetic glove, units: arbitrary (V)")
            g = pd.read_csv(gpath, comment="#")
            assert list(g.columns) == ["time", "G1", "G2", "G3", "G4", "G5"]
            np.testing.assert_allclose(g.iloc[:, 1:].to_numpy(), t.glove, atol=6e-6)
    readme = (written / "README.md").read_text()
    assert "SYNTHETIC" in readme and "test-command" in readme and "seed: 5" in readme
    assert "48 Hz" in readme and "480 Hz" in readme


def test_written_truth_matches_files_independently(ds, written):
    from mocap2joints.io import read_markers
    from mocap2joints.preprocess.frames import register_palm

    trials = json.loads((written / "truth" / "trials.json").read_text())
    assert set(trials) == {t.trial for t in ds.trials}
    for name in ("S1_g001", "S2_v002"):
        info = trials[name]
        t = ds.trial(name)
        subj = written / "truth" / "subjects" / info["subject"]
        sj = json.loads((subj / "truth.json").read_text())
        model = HandModel((subj / "model.urdf").read_text(), load_markerset(subj / "markers.yaml"))
        truth = pd.read_csv(written / info["truth_csv"], comment="#")
        q_ref = np.array([sj["reference_angles_rad"][d] for d in DOF_NAMES])
        q = q_ref + np.deg2rad(truth[list(DOF_NAMES)].to_numpy())
        # static posture = mean over the recorded frames (0.005 deg table rounding)
        static = truth[list(DOF_NAMES)].to_numpy()[info["static_window"]["frames"]].mean(0)
        np.testing.assert_allclose(static, [info["static_posture_deg"][d] for d in DOF_NAMES],
                                   atol=0.0051)
        assert info["hold_start_s"] == pytest.approx(t.hold_start_s)
        assert info["hold_end_s"] - info["hold_start_s"] >= 5.0 - 1e-9
        # measured markers, registered on the palm, vs FK of the file truth: noise-sized
        rec = read_markers(written / info["file"])
        reg = register_palm(rec, model.markerset.palm,
                            model.markerset.offsets[model.markerset.palm_indices])
        fk = model.marker_positions_many(q)
        err = np.linalg.norm(reg.markers.positions - fk, axis=2) * 1e3  # mm
        assert np.nanmedian(err) < 2.0
        gap_rows = [(g["start_frame"], g["marker"]) for g in info["gaps"]]
        for f, m in gap_rows:
            assert np.isnan(rec.positions[f, rec.index(m)]).all()
        for o in info["outliers"]:
            j = rec.index(o["marker"])
            assert err[o["frame"], j] > 5.0
        if info["glove"]:
            np.testing.assert_allclose(info["glove_H_V_per_rad"], ds.subjects["S2"].glove.H,
                                       atol=1e-8)


def test_cli_writes_refuses_non_empty_and_force(tmp_path, capsys):
    from mocap2joints.cli import main

    out = tmp_path / "d"
    args = ["synth", str(out), "--seed", "3", "--profile", "sample", "--n-grasps", "1",
            "--n-validation", "1", "--rate", "40"]
    assert main(args) == 0
    assert "SYNTHETIC" in capsys.readouterr().out
    readme = (out / "README.md").read_text()
    assert "mocap2joints synth" in readme and "--seed 3" in readme and "--rate 40" in readme
    assert "40 Hz" in readme and "REDUCED" in readme
    meta = json.loads((out / "truth" / "dataset.json").read_text())
    assert meta["seed"] == 3 and meta["synthetic"] is True and meta["profile"]["rate_hz"] == 40
    before = (out / "trials" / "S1_g001.c3d").read_bytes()
    assert main(args) == 2
    assert "not empty" in capsys.readouterr().err
    stale = out / "trials" / "S1_g099.c3d"
    stale.write_bytes(b"x")
    assert main([*args, "--force"]) == 0
    assert not stale.exists()
    assert (out / "trials" / "S1_g001.c3d").read_bytes() == before  # deterministic
    assert main(["synth", str(tmp_path / "e"), "--n-grasps", "-2"]) == 2


def test_force_refuses_to_overwrite_a_real_dataset(tmp_path):
    """--force only ever cleans a folder synth wrote itself (truth/dataset.json synthetic)."""
    from mocap2joints.cli import main

    real = tmp_path / "lab"
    (real / "trials").mkdir(parents=True)
    (real / "trials" / "subject1.c3d").write_bytes(b"precious")
    (real / "manifest.csv").write_text("subject,trial,file,role\n")
    assert main(["synth", str(real), "--profile", "sample", "--n-grasps", "2",
                 "--n-validation", "1", "--force"]) == 2
    assert (real / "trials" / "subject1.c3d").read_bytes() == b"precious"


@pytest.mark.slow
def test_committed_sample_is_reproduced_by_its_command(tmp_path):
    """data/README.md promises that `synth --seed 7 --profile sample` remakes the sample."""
    import filecmp

    from mocap2joints.cli import main
    from mocap2joints.resources import sample_data_dir

    out = tmp_path / "sample"
    assert main(["synth", str(out), "--seed", "7", "--profile", "sample"]) == 0
    committed = sample_data_dir()
    files = sorted(p.relative_to(committed) for p in committed.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    # README.md and dataset.json name the output folder of the command; all else is equal
    differ = [str(f) for f in files
              if not filecmp.cmp(committed / f, out / f, shallow=False)]
    assert sorted(differ) == ["README.md", "truth/dataset.json"]


def test_rom_thumb_flexes_mcp_and_ip_out_of_phase_over_most_of_their_range():
    """The ROM trial's thumb part flexes TM and TI apart (so both centres are located)."""
    from mocap2joints.synth.hands import NATURAL_REST_DEG, draw_natural_reference, rom_angles

    rng = np.random.default_rng(4)
    q_ref = draw_natural_reference(rng)
    lo = np.deg2rad(np.array([NATURAL_REST_DEG[d][0] for d in DOF_NAMES])) - 1.0
    hi = q_ref + 1.5
    t = np.linspace(0.0, 10.0, 1001)
    q = rom_angles(q_ref, lo, hi, t)
    thumb = t >= 8.0  # the last of the five parts
    i, j = DOF_NAMES.index("TM"), DOF_NAMES.index("TI")
    a, b = q[thumb, i] - q_ref[i], q[thumb, j] - q_ref[j]
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.3  # in phase (the old trial) it was 1
    for k, x in ((i, a), (j, b)):  # 85 % of the way to the upper limit, within 1 %
        assert 0.84 * (hi[k] - q_ref[k]) <= x.max() <= 0.86 * (hi[k] - q_ref[k])
    # each joint also spends time flexed while the other is near its reference
    assert np.any((a > 0.5 * a.max()) & (b < 0.1 * b.max()))
    assert np.any((b > 0.5 * b.max()) & (a < 0.1 * a.max()))
