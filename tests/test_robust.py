"""Robust IK against synthetic truth: label swaps repaired, ghosts rejected, isolation.

Oracles: the same trial converted without the artefacts (same noise, gaps and
outliers: the artefacts are drawn from their own generator) and the true angles.
Tolerances: the issue's (1 deg of the artefact-free angles for repaired frames, 10 deg
of the truth for converged frames); marker noise is 0.5 mm.
"""

import json
from dataclasses import replace

import numpy as np
import pytest

from mocap2joints.calibration.subject import Subject
from mocap2joints.cli import main
from mocap2joints.config import RobustConfig, Settings
from mocap2joints.io import read_markers
from mocap2joints.io.lost import mark_lost_samples
from mocap2joints.kinematics.model import HandModel
from mocap2joints.pipeline import process_markers
from mocap2joints.synth import synthesize, write_dataset
from mocap2joints.synth.dataset import PROFILES

RATE = 120.0
NO_REPAIR = replace(Settings(), robust=RobustConfig(repair_swaps=False, reject_outliers=False))


def subject_of(ds, name):
    s = ds.subjects[name]
    return Subject(HandModel(s.urdf, s.markerset, source=f"true {name}"), s.q_ref, name=name)


@pytest.fixture(scope="module")
def plain():
    return synthesize(21, "full", rate_hz=RATE, n_grasps=1, n_validation=0)


def _diff_deg(a, b):
    """|a - b| [deg], 0 where both are NaN (the same undetermined DoF)."""
    d = np.degrees(np.abs(a - b))
    return np.where(np.isnan(a) & np.isnan(b), 0.0, np.nan_to_num(d, nan=np.inf))


@pytest.mark.parametrize("pair", [("I2", "I3"), ("I3", "M3"), ("T4", "I1"), ("R1", "L1")])
def test_swap_is_repaired_and_reported(plain, pair):
    t = plain.by_role("grasp")[0]
    sub = subject_of(plain, t.subject)
    names = sub.model.marker_names
    i, j = names.index(pair[0]), names.index(pair[1])
    n = t.markers.n_frames
    a, length = int(0.8 * n), int(0.6 * RATE)  # 0.6 s inside the hold
    pos = t.markers.positions.copy()
    pos[a:a + length, [i, j]] = pos[a:a + length, [j, i]]
    swapped = t.markers.replace(positions=pos)
    clean = process_markers(t.markers, sub)
    res = process_markers(swapped, sub)
    span = slice(a, a + length)
    d = _diff_deg(res.table.angles, clean.table.angles)
    assert (d[span].max(axis=1) <= 1.0).mean() >= 0.95
    assert res.table.quality["swapped"][span].mean() >= 0.95
    assert res.table.quality["swapped"][: a - 30].sum() == 0  # no false repairs
    spans = res.summary["robust"]["swaps"]
    assert spans and all(sorted(sp["markers"]) == sorted(pair) for sp in spans)
    assert abs(spans[0]["frames"][0] - a) <= 2 and abs(spans[-1]["frames"][1] - (a + length)) <= 2
    # without the repair the same frames are far off (the test can fail)
    off = process_markers(swapped, sub, settings=NO_REPAIR)
    assert _diff_deg(off.table.angles, clean.table.angles)[span].max() > 5.0


@pytest.mark.parametrize(("marker", "frames", "mm"),
                         [("R3", 2, 40.0), ("R3", 4, 25.0), ("R3", 10, 10.0), ("R3", 10, 40.0),
                          ("L3", 9, 13.0), ("M2", 4, 25.0)])
def test_ghost_is_rejected_and_isolated(plain, marker, frames, mm):
    """A ghost on a finger marker: rejected; the palm and the other fingers within 1 deg.

    (One-frame ghosts are removed earlier, by the spike filter of the gap step.)  A
    10 mm ghost leaves a residual below the outlier threshold (5-6 mm, the threshold
    is 6 mm) and a 13 mm one on a fingertip is followed by the finger bending: both are
    found by their jumps off the marker's trajectory and back (ghost segments).  The
    ghost's own finger is compared where its rejected samples were filled
    (interpolated over up to 4 frames at 120 Hz, flagged: up to 2.9 deg measured on a
    4-frame ghost, bound 4 deg) or left undetermined (the middle of a 10-frame ghost).
    """
    t = plain.by_role("grasp")[0]
    sub = subject_of(plain, t.subject)
    names = sub.model.marker_names
    m = names.index(marker)
    a = int(0.85 * t.markers.n_frames)
    pos = t.markers.positions.copy()
    d = np.array([0.3, -0.8, 0.5])
    pos[a:a + frames, m] += d / np.linalg.norm(d) * mm * 1e-3
    clean = process_markers(t.markers, sub)
    res = process_markers(t.markers.replace(positions=pos), sub)
    assert res.table.quality["rejected"][a:a + frames].min() >= 1
    assert res.summary["robust"]["rejected_samples"].get(marker, 0) >= frames
    near = slice(a - 20, a + frames + 20)
    assert res.table.quality["converged"][near].all()
    diff = _diff_deg(res.table.angles, clean.table.angles)[near]
    others = [k for k, dof in enumerate(res.table.dof_names) if dof[0] != marker[0]]
    assert diff[:, others].max() <= 1.0
    # palm pose (joint palm correction) within 1 deg of the artefact-free one
    Ra, Rc = res.ik.root_pose[near, :3, :3], clean.ik.root_pose[near, :3, :3]
    cosang = (np.einsum("tij,tij->t", Ra, Rc) - 1.0) / 2.0
    assert np.degrees(np.arccos(np.clip(cosang, -1, 1))).max() <= 1.0
    own = [k for k, dof in enumerate(res.table.dof_names) if dof[0] == marker[0]]
    got = res.table.angles[near][:, own]  # the ghost's finger itself, where determined
    ok = np.isfinite(got)
    assert ok.mean() > 0.5
    assert _diff_deg(got, clean.table.angles[near][:, own])[ok].max() <= 4.0
    # without the robust step the ghost moves its finger (the test can fail)
    off = process_markers(t.markers.replace(positions=pos), sub, settings=NO_REPAIR)
    assert _diff_deg(off.table.angles, clean.table.angles)[near][:, own].max() > 2.0


def _lost(traj):
    """What read_markers does to a recording: exact 0,0,0 triples become missing."""
    return mark_lost_samples(traj.replace(positions=traj.positions.copy(), meta=dict(traj.meta)))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_realistic_profile_against_truth(seed):
    """Swaps, multi-frame ghosts, occlusion bursts and 0,0,0 samples on several seeds."""
    prof = PROFILES["realistic"]
    ds = synthesize(seed, prof, rate_hz=RATE, n_grasps=2, n_validation=1)
    ref = synthesize(seed, replace(prof, name="plain"), rate_hz=RATE, n_grasps=2, n_validation=1)
    n_sw = n_ok = 0
    for t, tc in zip(ds.trials, ref.trials, strict=True):
        if t.role == "reference":
            assert t.artefacts is None
            continue
        sub = subject_of(ds, t.subject)
        res = process_markers(_lost(t.markers), sub)
        clean = process_markers(tc.markers, sub)
        # an undetermined DoF is NaN (flagged, not a value): it is never "off"
        err = np.nan_to_num(np.degrees(np.abs(res.table.angles - t.q_rel)), nan=0.0)
        err_clean = np.nan_to_num(np.degrees(np.abs(clean.table.angles - t.q_rel)), nan=0.0)
        conv = res.table.quality["converged"]
        # no converged frame > 10 deg off that the artefact-free conversion gets right
        new_bad = conv & (err.max(axis=1) > 10.0) & (err_clean.max(axis=1) <= 10.0)
        assert not new_bad.any(), (t.trial, np.flatnonzero(new_bad))
        sw = np.zeros(t.markers.n_frames, bool)
        for s in t.artefacts["swaps"]:
            sw[s["start_frame"]:s["start_frame"] + s["length_frames"]] = True
        d = _diff_deg(res.table.angles, clean.table.angles)
        n_sw += int(sw.sum())
        n_ok += int((d[sw].max(axis=1) <= 1.0).sum())
        # every injected 0,0,0 sample counted as lost, on its marker, and nothing else
        zeros: dict[str, int] = {}
        for z in t.artefacts["zeros"]:
            zeros[z["marker"]] = zeros.get(z["marker"], 0) + z["length_frames"]
        assert res.summary["status"] == "ok"
        assert res.summary["lost_samples"]["zero"] == zeros
        assert res.summary["lost_samples"]["out_of_range"] == {}
        assert res.summary["lost_samples"]["total"] == sum(zeros.values())
    assert n_sw > 0 and n_ok / n_sw >= 0.95, (n_ok, n_sw)


def test_realistic_dataset_files_truth_and_batch(tmp_path, capsys):
    ds = synthesize(5, "realistic", rate_hz=100.0, n_grasps=2, n_validation=1)
    root = tmp_path / "ds"
    write_dataset(ds, root)
    fmts = {t.trial: t.fmt for t in ds.trials}
    assert {"motive", "nexus", "trc_comma"} <= set(fmts.values())
    truth = json.loads((root / "truth" / "trials.json").read_text())
    for t in ds.trials:
        rec = truth[t.trial]
        assert ("artefacts" in rec) == (t.role != "reference")
        tr = read_markers(root / t.file)
        want = {"motive": "motive", "nexus": "nexus", "trc_comma": "trc"}.get(t.fmt, t.fmt)
        assert tr.meta["format"] == want
        if t.role != "reference":
            n_zero = sum(z["length_frames"] for z in rec["artefacts"]["zeros"])
            assert tr.meta["lost_samples"]["total"] >= n_zero
    out = tmp_path / "out"
    assert main(["batch", str(root), "-o", str(out), "--jobs", "0", "-q"]) == 0
    err = capsys.readouterr().err
    assert "POOR" not in err and "FAILED" not in err
    for t in ds.trials:
        rec = json.loads((out / "trials" / f"{t.trial}.json").read_text())
        assert rec["status"] == "ok" and rec["quality"] == "ok"
        if t.role != "reference" and t.artefacts["swaps"]:
            assert rec["summary"]["robust"]["swaps"]


def _smooth_markers(rng, n_frames, rate, n_markers=6):
    """Fast smooth marker motion [m]: 40 mm sweeps at up to 2 Hz, 0.5 mm noise."""
    t = np.arange(n_frames) / rate
    f = rng.uniform(0.5, 2.0, (n_markers, 3))
    ph = rng.uniform(0, 2 * np.pi, (n_markers, 3))
    X = 0.04 * np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None])
    return X + rng.normal(0.0, 0.5e-3, X.shape)


def test_ghost_segments_find_injected_ghosts_and_nothing_else():
    """Oracle: the injected segments; a fast smooth motion, a step and a long swap have none.

    Noise 0.5 mm per coordinate: a jump's noise is ~0.8 mm per coordinate, so the
    distance off the trajectory is the injected magnitude within 4 mm.
    """
    from mocap2joints.ik.robust import ghost_segments

    rng = np.random.default_rng(7)
    fingers = np.array([-1, 0, 0, 1, 1, 2])
    X = _smooth_markers(rng, 4000, 240.0)  # 40 mm at 2 Hz: up to 2 mm per sample
    off, jumps = ghost_segments(X, fingers, jump_mm=6.0, max_frames=20)
    assert not off.any() and jumps.size == 0
    truth = np.zeros(off.shape)
    for m, (a, n, mm) in enumerate([(0, 0, 0), (500, 1, 30.0), (900, 10, 8.0), (1500, 20, 12.0),
                                    (2000, 4, 40.0), (2500, 7, 15.0)]):
        if n:
            d = rng.standard_normal(3)
            X[a:a + n, m] += d / np.linalg.norm(d) * mm * 1e-3
            truth[a:a + n, m] = mm
    X[3000:, 4] += 0.02  # a step that never comes back: not a ghost
    X[3300:3330, [1, 2]] = X[3300:3330, [2, 1]]  # a 30-frame swap: longer than max_frames
    X[100, 0] += 0.05  # the palm marker (chain -1) is never looked at
    off, jumps = ghost_segments(X, fingers, jump_mm=6.0, max_frames=20)
    np.testing.assert_array_equal(off > 0, truth > 0)
    assert np.abs(off - truth)[truth > 0].max() < 4.0
    assert {3000, 3300, 3330} <= set(jumps.tolist())
    # a short swap between two fingers makes a segment on both of its markers
    Y = _smooth_markers(np.random.default_rng(8), 600, 2400.0)  # slow: the pair stays apart
    assert np.linalg.norm(Y[200:212, 2] - Y[200:212, 3], axis=1).min() > 0.02
    Y[200:212, [2, 3]] = Y[200:212, [3, 2]]
    # a whole finger jumping out and back (held postures) is a motion, not a ghost
    Y[400:410, [3, 4]] += np.array([0.02, 0.0, 0.0])
    off, _ = ghost_segments(Y, fingers, jump_mm=6.0, max_frames=20)
    assert set(np.flatnonzero(off.any(axis=1))) == set(range(200, 212))
    assert set(np.flatnonzero(off.any(axis=0))) == {2, 3}


def test_no_false_positives_on_a_clean_fast_motion():
    """A clean 480 Hz trial with every DoF sweeping 70 % of its range: nothing repaired.

    With the palm fixed, the palm markers' 0.5 mm noise puts 2-3 mm of frame-to-frame
    jitter on the fingertips in the palm frame (the jumps are judged in the capture
    frame) and detection residuals up to 6 mm on a fingertip (a sample is dropped only
    on temporal evidence or twice the threshold).  Measured before these rules: 5-10
    samples rejected on this motion.
    """
    from mocap2joints.kinematics.model import load_model
    from mocap2joints.trajectories import MarkerTrajectories

    model = load_model()
    rng = np.random.default_rng(3)
    rate, n = 480.0, 9600
    t = np.arange(n) / rate
    mid, amp = 0.5 * (model.lower + model.upper), 0.35 * (model.upper - model.lower)
    Q = mid + amp * np.sin(2 * np.pi * rng.uniform(0.1, 0.6, model.n_dof) * t[:, None]
                           + rng.uniform(0, 2 * np.pi, model.n_dof))
    P = model.marker_positions_many(Q) + np.array([0.3, 0.05, 1.0])
    P += rng.normal(0.0, 0.5e-3, P.shape)
    res = process_markers(MarkerTrajectories(P, model.markerset.labels, rate),
                          Subject.from_model(model))
    q = res.table.quality
    assert q["rejected"].sum() == 0 and q["swapped"].sum() == 0
    assert q["converged"].all()


def test_refill_rejected_fills_in_the_capture_frame():
    """Oracle: a smooth capture-frame trajectory; the palm pose jitters 0.6 deg per frame.

    In the palm frame the jitter puts ~1.5 mm per coordinate on a marker 150 mm from
    the palm: a cubic fill through it is off by several mm; in the capture frame the
    fill of a 10-frame gap follows the smooth motion within 0.5 mm.
    """
    from scipy.spatial.transform import Rotation

    from mocap2joints.config import GapConfig
    from mocap2joints.ik.robust import refill_rejected
    from mocap2joints.trajectories import MarkerTrajectories

    rng = np.random.default_rng(11)
    T, rate = 240, 240.0
    t = np.arange(T) / rate
    cap = np.stack([0.15 + 0.02 * np.sin(2 * np.pi * t), 0.01 * np.cos(2 * np.pi * t),
                    0.002 * t], axis=1)[:, None, :]  # (T, 1, 3) [m]
    pose = np.tile(np.eye(4), (T, 1, 1))
    pose[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(0.6), (T, 3))).as_matrix()
    palm = np.einsum("tij,tmj->tmi", pose[:, :3, :3], cap)
    rejected = np.zeros((T, 1), bool)
    rejected[100:110] = True
    holed = palm.copy()
    holed[rejected] = np.nan
    traj = MarkerTrajectories(holed, ("I3",), rate)
    cfg = GapConfig(max_gap_s=0.05)
    got = refill_rejected(traj, rejected, T_H_MC=pose, config=cfg)
    assert got.filled[rejected].all() and not got.filled[~rejected].any()
    err = np.linalg.norm(got.positions[100:110, 0] - palm[100:110, 0], axis=1) * 1e3
    assert err.max() < 0.5
    np.testing.assert_array_equal(got.positions[~rejected], palm[~rejected])
    naive = refill_rejected(traj, rejected, config=cfg)  # the palm frame: jitter in the fit
    assert (np.linalg.norm(naive.positions[100:110, 0] - palm[100:110, 0], axis=1) * 1e3).max() > 2.0


def test_thresholds_and_jumps_match_their_plain_definitions(rng):
    """The buffered NumPy forms against direct oracles: nanmedian, and a stacked median.

    Thresholds: ``max(outlier_mm, outlier_factor * nanmedian of the finger residuals)``
    (0 for a frame without any); jumps: each step minus the per-coordinate median of the
    two steps either side (edges: their own first / last step), 0 next to a gap.
    Thresholds are compared for exact equality (the same floating-point operations per
    element); jumps to 1e-18, below the rounding of their ~1e-3 steps.
    """
    from mocap2joints.ik.evidence import jumps
    from mocap2joints.ik.robust import _thresholds

    cfg = RobustConfig()
    fm = np.r_[np.zeros(3, bool), np.ones(16, bool)]
    for frac in (0.0, 0.3, 0.9, 1.0):
        res = rng.gamma(2.0, 0.5, (200, 19)) * rng.choice([1.0, 20.0], (200, 19), p=[0.9, 0.1])
        res[rng.random(res.shape) < frac] = np.nan
        fin = res[:, fm]
        has = np.isfinite(fin).any(axis=1)
        med = np.zeros(200)
        if has.any():
            med[has] = np.nanmedian(fin[has], axis=1)
        want = np.maximum(cfg.outlier_mm, cfg.outlier_factor * med)
        np.testing.assert_array_equal(_thresholds(res, fm, cfg), want)
    X = np.cumsum(rng.normal(0.0, 1e-3, (300, 19, 3)), axis=0)
    X[rng.random((300, 19)) < 0.03] = np.nan
    for cols in (np.arange(3, 19), np.array([4, 2, 9, 17])):  # contiguous (a view) or not
        d = np.diff(X[:, cols], axis=0)
        dp = np.concatenate([d[:1], d[:1], d, d[-1:], d[-1:]])
        n = d.shape[0]
        v = np.median(np.stack([dp[0:n], dp[1:n + 1], dp[3:n + 3], dp[4:n + 4]]), axis=0)
        want = np.zeros((300, cols.size, 3))
        want[1:] = np.nan_to_num(d - v, nan=0.0)
        np.testing.assert_allclose(jumps(X, cols), want, rtol=0, atol=1e-18)
        assert np.isfinite(jumps(X, cols)).all()


def test_detection_tolerance_changes_no_repair(monkeypatch):
    """The detection solves stop at ``DETECT_TOL``: the same repairs, hence the same
    angles bit for bit, as detection solved to the final solve's tolerance.

    Oracle: the same trials converted with the detection at the final tolerance
    (``DETECT_TOL = (0, 0)``); the realistic profile has swaps, ghosts and 0,0,0 runs.
    """
    import mocap2joints.ik.robust as robust

    ds = synthesize(1, PROFILES["realistic"], rate_hz=RATE, n_grasps=2, n_validation=0)
    n_repaired = 0
    for t in ds.by_role("grasp"):
        sub = subject_of(ds, t.subject)
        loose = process_markers(_lost(t.markers), sub)
        with monkeypatch.context() as m:
            m.setattr(robust, "DETECT_TOL", (0.0, 0.0))
            tight = process_markers(_lost(t.markers), sub)
        for k in ("rejected", "swapped", "filled", "converged"):
            assert np.array_equal(loose.table.quality[k], tight.table.quality[k]), k
        assert np.array_equal(loose.table.angles, tight.table.angles, equal_nan=True)
        n_repaired += int(loose.table.quality["swapped"].sum()
                          + (loose.table.quality["rejected"] > 0).sum())
    assert n_repaired > 0  # the trials do exercise the repairs
