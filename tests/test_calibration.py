"""Subject calibration: MAP fit of reference window + ROM frames on synthetic subjects.

Two kinds of synthetic subject:

* ``synthetic_subject`` (below): the bundled hand with segments scaled U(0.9, 1.1), bases
  moved, a reference pose near straight, 480 Hz reference trials with 0.5 mm noise and
  0.2 mm tremor (the mean of 480 samples: 0.023 mm per coordinate) -- window, stillness
  and outlier handling;
* :mod:`mocap2joints.synth.subjects` (the issue's realistic subjects): hands 0.85-1.15x,
  bases +-3 mm, every marker (palm included) misplaced U(-2, 2) mm per coordinate, a
  natural rest pose (thumb TM 30-50 deg, finger MCPs 0-35 deg), noise-free markers so
  that the angle error is model error.  The tolerances are the issue's targets; the
  measured figures over two seeds are in the comments (20 seeds:
  benchmarks/bench_calibration.py).
"""

import io
import json
import logging
from dataclasses import replace

import numpy as np
import pytest
import yourdfpy
from scipy.spatial.transform import Rotation

from mocap2joints.calibration.bundle import Geometry
from mocap2joints.calibration.fit import calibrate, write_subject
from mocap2joints.calibration.subject import Subject, load_subject
from mocap2joints.config import CalibrationConfig, PalmConfig
from mocap2joints.errors import CalibrationError
from mocap2joints.ik.solver import solve_ik
from mocap2joints.kinematics.handparams import hand_params_to_urdf, load_hand_params
from mocap2joints.kinematics.markerset import MarkerSet, MarkerSpec, load_markerset
from mocap2joints.kinematics.model import HandModel, load_model
from mocap2joints.kinematics.parametric import ParametricView
from mocap2joints.preprocess.frames import register_palm
from mocap2joints.synth.subjects import (
    posture_frames,
    realistic_subject,
    reference_trial,
    rom_trial,
    true_parameters,
)
from mocap2joints.trajectories import MarkerTrajectories

EXT = CalibrationConfig(reference="extended")
#: Small frame counts keep the tests fast (the defaults are 500 + 10).
FAST = dict(rom_frames=20, holdout_frames=4)

RATE = 480.0
NOISE = 0.5e-3  # [m] white noise sd per coordinate
TREMOR = 0.2e-3  # [m] tremor amplitude


# ------------------------------------------------------------------ synthetic subject
BASE_FACTOR = (0.93, 1.07)  # per-chain factor on the base translation
BASE_SHIFT = 3e-3  # [m] half-range of the extra lateral (y) / vertical (z) base shift


def synthetic_subject(rng, markers=None, *, bases=True):
    """True model: bundled hand with every segment scaled by U(0.9, 1.1).

    With ``bases``, every chain base (the origin of the joint attached to the palm)
    is scaled by U(0.93, 1.07) and shifted by U(-3, 3) mm in ``y`` and in ``z`` (as
    ``synth/hands.py`` scales bases, plus an off-axis part).  Markers keep their
    fraction of the segment along the bone (x in the link frame); perpendicular
    offsets and the palm markers are unchanged.
    """
    hp = load_hand_params()
    ms = load_markerset(markers)
    scale = {}
    for c in hp.chains:
        f = {s: rng.uniform(0.9, 1.1) for s in c.lengths}
        base = np.asarray(c.base_xyz, float)
        if bases:
            base = base * rng.uniform(*BASE_FACTOR) + np.r_[0.0, rng.uniform(-1, 1, 2) * BASE_SHIFT]
        hp = hp.with_chain(replace(c, lengths={s: v * f[s] for s, v in c.lengths.items()},
                                   base_xyz=tuple(float(v) for v in base)))
        scale.update({f"{c.name}_{s}": f[s] for s in c.lengths})
    offs = {m.name: (m.offset[0] * scale[m.link], m.offset[1], m.offset[2])
            for m in ms.markers if m.link in scale}
    return HandModel(hand_params_to_urdf(hp), ms.with_offsets(offs), source="truth")


def reference_angles(model, rng):
    """Flexions within +-8 deg, abductions within +-5 deg, thumb within +-10 deg."""
    q = np.zeros(model.n_dof)
    for i, d in enumerate(model.dof_names):
        lim = 10 if d.startswith("T") else 5 if d.endswith("A") else 8
        q[i] = np.deg2rad(rng.uniform(-lim, lim))
    return q


def lab_trial(model, q, rng, *, seconds=1.0, Q=None):
    """Markers of ``model`` at ``q`` (or per-frame ``Q``) in a random lab pose, noisy."""
    T = int(round(seconds * RATE))
    P = (model.marker_positions_many(Q) if Q is not None
         else np.broadcast_to(model.marker_positions(q), (T, model.n_markers, 3)))
    t = np.arange(T) / RATE
    d = rng.normal(size=(model.n_markers, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, model.n_markers)
    tremor = TREMOR * np.sin(2 * np.pi * rng.uniform(8, 12) * t[:, None] + phase)[..., None] * d
    P = P + tremor + rng.normal(0, NOISE, P.shape)
    R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    return MarkerTrajectories(P @ R.T + rng.uniform(-1, 1, 3), model.marker_names, RATE)


def urdf_lengths(text, root):
    """|origin translation| of every joint below the root (independent of calibration.py)."""
    r = yourdfpy.URDF.load(io.BytesIO(text.encode()), build_scene_graph=False, load_meshes=False)
    return {j.name: float(np.linalg.norm(j.origin[:3, 3])) for j in r.robot.joints
            if j.parent != root and np.linalg.norm(j.origin[:3, 3]) > 1e-9}


def urdf_bases(text, root):
    """Origin translation (3,) [m] of every joint attached to the root (independent oracle)."""
    r = yourdfpy.URDF.load(io.BytesIO(text.encode()), build_scene_graph=False, load_meshes=False)
    return {j.name: np.asarray(j.origin, float)[:3, 3] for j in r.robot.joints if j.parent == root}


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(2024)
    true = synthetic_subject(rng)
    q = reference_angles(true, rng)
    ref = lab_trial(true, q, rng)
    return true, q, ref, calibrate(load_model(), ref, config=EXT)


# ------------------------------------------------------------------ realistic subjects
def pipeline_angles(model, zero, traj):
    """Angles relative to the reference pose as the pipeline computes them."""
    ms = model.markerset
    reg = register_palm(traj, ms.palm, ms.offsets[ms.palm_indices],
                        config=PalmConfig(max_rms_mm=50.0))
    return solve_ik(model, reg.markers.positions).angles - zero


def rms_deg(a, b):
    return float(np.rad2deg(np.sqrt(np.mean((a - b) ** 2))))



@pytest.fixture(scope="module")
def realistic():
    """Two realistic subjects calibrated with and without a ROM trial."""
    out = []
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        subj = realistic_subject(rng)
        ref = reference_trial(subj, rng)
        rom = rom_trial(subj, rng, rate_hz=20.0)
        post, q_rel = posture_frames(subj, rng, 25)
        with_rom = calibrate(load_model(), ref, rom=[rom], config=CalibrationConfig(**FAST))
        ref_only = calibrate(load_model(), ref)
        out.append((subj, post, q_rel, with_rom, ref_only))
    return out


def test_rom_calibration_reaches_one_degree_and_locates_lengths(realistic):
    # measured (seeds 0-1, 20 ROM frames): 0.05-0.15 deg; locatable lengths within 0.16 mm
    # (0.16-0.23 deg and 0.75 mm when the synthetic thumb flexed its MCP and IP in phase)
    for subj, post, q_rel, res, _ in realistic:
        err = rms_deg(pipeline_angles(res.model, res.zero_offsets, post), q_rel)
        assert err < 1.0, err
        truth = true_parameters(subj)
        for p in res.parameters:
            # the distal phalanx rides on the middle one: its length is not located
            if p["kind"] == "length" and "distal" not in p["name"]:
                assert abs(p["fitted"] - truth[p["name"]]) < 1e-3, p["name"]
        assert res.report()["held_out"]["n_frames"] == 4
        assert res.report()["held_out"]["rms_mm"] < 0.5  # noise-free: model error only


def test_reference_only_reaches_two_degrees_and_beats_uncalibrated(realistic):
    # measured (seeds 0-1): 1.24-1.83 deg calibrated, 16-22 deg uncalibrated
    nominal = load_model()
    for _, post, q_rel, _, res in realistic:
        err = rms_deg(pipeline_angles(res.model, res.zero_offsets, post), q_rel)
        unc = rms_deg(pipeline_angles(nominal, np.zeros(nominal.n_dof), post), q_rel)
        assert err < 2.0 and err < unc, (err, unc)


def test_flexed_reference_warns_naming_joints_not_refused(realistic, caplog):
    subj = realistic[0][0]
    rng = np.random.default_rng(5)
    with caplog.at_level(logging.WARNING, logger="mocap2joints.calibration.fit"):
        res = calibrate(load_model(), reference_trial(subj, rng))
    tm = np.rad2deg(subj.q_ref[res.dof_names.index("TM")])
    assert tm > 25  # the subject's thumb rests flexed
    msg = " ".join(res.warnings)
    assert "flexed" in msg and "TM" in msg and "thumb" in msg
    got = float(msg.split("TM ")[1].split(" deg")[0])
    assert abs(got - tm) < 5.0  # reference-only TM error measured < 3 deg
    assert any("flexed" in r.message for r in caplog.records)


def test_extended_reference_with_exact_markers(tmp_path):
    # measured (seeds 3-4): 0.09-0.62 deg vs 12-16 deg uncalibrated
    nominal = load_model()
    for seed in (3, 4):
        rng = np.random.default_rng(seed)
        subj = realistic_subject(rng, misplacement_m=0.0, natural=False)
        subj = replace(subj, q_ref=np.deg2rad(rng.uniform(-4, 4, 15)))
        post, q_rel = posture_frames(subj, rng, 25)
        res = calibrate(nominal, reference_trial(subj, rng),
                        config=CalibrationConfig(reference="extended", marker_sd_mm=0.3))
        err = rms_deg(pipeline_angles(res.model, res.zero_offsets, post), q_rel)
        unc = rms_deg(pipeline_angles(nominal, np.zeros(15), post), q_rel)
        assert err < 1.0 and 3 * err < unc, (err, unc)


def test_parameter_sds_cover_the_truth(realistic):
    """2-sd intervals of the Laplace posterior contain the true parameters.

    Measured over seeds 0-1: 99 % (target 90-98 %; the benchmark sweeps 20 seeds); the
    bounds here (85-100 %) fail an overconfident posterior such as the earlier one-pose
    fit (44-72 %).
    """
    inside = []
    for subj, _, _, res, _ in realistic:
        truth = true_parameters(subj)
        for p in res.parameters:
            tv = (subj.q_ref[res.dof_names.index(p["name"])] if p["kind"] == "offset_angle"
                  else truth[p["name"]])
            inside.append(abs(p["fitted"] - tv) <= 2 * p["sd"])
    assert 0.85 <= np.mean(inside) <= 1.0


def test_weak_parameters_stay_near_prior_with_large_sd(realistic):
    """Nothing is frozen: a weakly determined parameter keeps its prior sd, not 0."""
    res = realistic[0][4]  # reference only: many weak parameters
    rep = res.report()
    weak = [p for p in rep["parameters"] if p["data_share"] < 0.2]
    assert weak and all(not p["fixed"] and p["sd"] > 0.8 * p["prior"]["sd"] for p in weak)
    strong = [p for p in rep["parameters"] if p["data_share"] > 0.9]
    assert strong and all(p["sd"] < 0.32 * p["prior"]["sd"] for p in strong)
    assert rep["hand_scale"] == pytest.approx(res.scale)
    assert set(rep["reference_angles"]["sd_deg"]) == set(res.dof_names)


def test_parameter_at_a_bound_is_flagged(realistic):
    """A reference angle at its joint limit is flagged in the report and the summary."""
    subj = realistic[1][0]
    hp = subj.params
    lo = subj.model.lower[subj.model.dof_names.index("TR")]
    q = subj.q_ref.copy()
    q[subj.model.dof_names.index("TR")] = lo
    res = calibrate(load_model(), reference_trial(replace(subj, q_ref=q, params=hp),
                                                  np.random.default_rng(1)))
    tr = next(p for p in res.parameters if p["name"] == "TR")
    assert tr["bound"] in ("lower", "at lower")
    assert "TR" in res.report()["flagged"] and "TR (" in res.summary()


def test_bundle_geometry_jacobian_matches_finite_differences(hand):
    g = Geometry(ParametricView(hand, tie_along=False), ParametricView(hand, tie_along=True))
    rng = np.random.default_rng(8)
    s = g.nominal() + rng.normal(0, 1e-3, g.p)
    q = hand.neutral() + rng.uniform(0.1, 0.4, hand.n_dof)
    P, Jq, Js = g.evaluate(s, q, jac=True)
    h = 1e-7
    for j in range(g.p):
        e = np.zeros(g.p)
        e[j] = h
        fd = (g.evaluate(s + e, q) - g.evaluate(s - e, q)).ravel() / (2 * h)
        assert np.allclose(fd, Js[:, j], atol=1e-6), j
    for i in range(hand.n_dof):
        e = np.zeros(hand.n_dof)
        e[i] = h
        fd = (g.evaluate(s, q + e) - g.evaluate(s, q - e)).ravel() / (2 * h)
        assert np.allclose(fd, Jq[:, i], atol=1e-6), i
    # the offsets and URDF written from s reproduce g.evaluate through Pinocchio
    from mocap2joints.calibration.fit import _calibrated_model
    m = _calibrated_model(hand, g, s)
    assert np.allclose(m.marker_positions(q), P, atol=1e-8)


def test_write_load_subject_round_trip(realistic, tmp_path):
    res = realistic[0][3]
    out = write_subject(res, tmp_path / "s01")
    assert sorted(p.name for p in out.iterdir()) == ["calibration.json", "markers.yaml", "model.urdf"]
    sub = load_subject(out)
    assert sub.name == "s01" and sub.calibrated and sub.path == out
    assert np.array_equal(sub.zero_offsets, res.zero_offsets)
    q = res.model.neutral() + 0.2
    assert np.max(np.abs(sub.model.marker_positions(q) - res.model.marker_positions(q))) < 1e-8
    cal = json.loads((out / "calibration.json").read_text())
    z = cal["zero_offsets"]
    for i, d in enumerate(res.dof_names):
        assert z["rad"][d] == pytest.approx(res.zero_offsets[i], abs=1e-15)
    assert cal["units"]["residuals"] == "mm" and "q - zero_offsets" in z["note"]
    assert cal["settings"]["calibration"]["reference"] == "natural"
    assert cal["settings"]["calibration"]["marker_sd_mm"] == 2.0
    assert len(cal["frames"]["used"]) == 20 and len(cal["frames"]["held_out"]) == 4
    p = cal["parameters"][0]
    assert {"prior", "fitted", "sd", "bound", "data_share"} <= set(p)
    # palm markers are fitted too (the palm frame stays the palm link's)
    assert any(q.get("palm") for q in cal["parameters"])
    assert np.allclose(sub.relative(res.zero_offsets), 0)


def test_window_picks_the_still_part():
    rng = np.random.default_rng(5)
    true = synthetic_subject(rng)
    q = reference_angles(true, rng)
    Q = np.tile(q, (2 * int(RATE), 1))
    k = true.dof_names.index("RM")
    Q[: int(RATE), k] += np.deg2rad(20 * np.sin(np.linspace(0, 3 * np.pi, int(RATE))))
    trial = lab_trial(true, q, rng, seconds=2.0, Q=Q)
    res = calibrate(load_model(), trial, config=EXT)
    assert res.window[0] >= 0.95 and res.window[1] <= 2.0
    # the same as calibrating on the still second alone (same samples: to round-off)
    still = MarkerTrajectories(trial.positions[int(RATE):], trial.names, RATE)
    alone = calibrate(load_model(), still, config=EXT)
    assert np.rad2deg(np.max(np.abs(res.zero_offsets - alone.zero_offsets))) < 0.05
    # an explicit window: the moving first second is refused, the still one accepted
    with pytest.raises(CalibrationError, match="not still"):
        calibrate(load_model(), trial, window=(0.0, 0.9), config=EXT)
    given = calibrate(load_model(), trial, window=(1.0, 2.0), config=EXT)
    assert given.window[0] >= 1.0 and given.window[1] <= 2.0
    with pytest.raises(CalibrationError, match="START:END"):
        calibrate(load_model(), trial, window=(5.0, 6.0))


def test_moving_trial_is_rejected_naming_finger_and_markers():
    rng = np.random.default_rng(11)
    true = synthetic_subject(rng)
    q = reference_angles(true, rng)
    Q = np.tile(q, (int(RATE), 1))
    Q[:, true.dof_names.index("IM")] += np.deg2rad(np.linspace(0, 30, int(RATE)))
    with pytest.raises(CalibrationError, match="not still") as ei:
        calibrate(load_model(), lab_trial(true, q, rng, Q=Q))
    msg = str(ei.value)
    # I1 sits over the MCP axis and barely moves when the MCP flexes
    assert "index" in msg and all(m in msg for m in ("I2", "I3"))
    assert "M1" not in msg and "P1" not in msg


def test_single_frame_glitches_are_ignored_and_reported(case):
    """A 15 mm one-frame jump (ghost marker) must not reject a still trial or bias it."""
    true, q, ref, clean = case
    pos = ref.positions.copy()
    k = ref.names.index("M3")
    pos[len(pos) // 2, k] += [0.015, 0.0, 0.0]
    res = calibrate(load_model(), ref.replace(positions=pos), config=EXT)
    assert res.report()["window_outliers"] == {"M3": 1}
    # the glitch is excluded, so the fit equals the clean one to within the noise of one
    # fewer sample (0.5 mm / sqrt(480) per coordinate ~ 0.02 mm -> << 0.1 deg)
    assert np.rad2deg(np.max(np.abs(res.zero_offsets - clean.zero_offsets))) < 0.1
    assert clean.report()["window_outliers"] == {}


def test_wrong_marker_names_are_rejected(hand):
    traj = MarkerTrajectories(np.zeros((10, hand.n_markers, 3)),
                              tuple(f"X{i}" for i in range(hand.n_markers)), RATE)
    with pytest.raises(CalibrationError, match="match_labels"):
        calibrate(hand, traj)


def test_geometry_jacobian_matches_finite_differences(hand):
    rng = np.random.default_rng(3)
    g = ParametricView(hand, tie_along=True)
    th = g.nominal(hand.neutral() + rng.uniform(0.1, 0.4, hand.n_dof))
    th[g.n:] += rng.normal(0, 2e-3, g.size - g.n)
    _, J = g.evaluate(th, jac=True)
    h = 1e-7
    Jn = np.column_stack([(g.evaluate(th + h * e) - g.evaluate(th - h * e)).ravel() / (2 * h)
                          for e in np.eye(g.size)])
    assert np.max(np.abs(J - Jn)) < 1e-6


def test_geometry_matches_pinocchio_on_edited_urdf(hand):
    rng = np.random.default_rng(4)
    g = ParametricView(hand, tie_along=True)
    q = hand.neutral() + rng.uniform(0.1, 0.5, hand.n_dof)
    th = g.nominal(q)
    th[g.n:g.n + g.nL] *= rng.uniform(0.9, 1.1, g.nL)
    th[g.n + g.nL:g.c0] += rng.normal(0, 3e-3, g.nB)
    th[g.c0:] += rng.normal(0, 2e-3, g.nC)
    offs = g.offsets(th)
    ms = hand.markerset.with_offsets({m.name: offs[k] for k, m in enumerate(hand.markerset.markers)})
    edited = HandModel(g.urdf_text(g.lengths(th), g.bases(th)), ms)
    assert np.allclose(edited.marker_positions(q), g.evaluate(th), atol=1e-11)
    # the bases written are the parameters, read back independently
    B = urdf_bases(edited.urdf_text, "palm")
    assert g.base_joint == ["TR", "IA", "MM", "RA", "LA"]
    assert np.allclose(np.array([B[j] for j in g.base_joint]), g.bases(th), atol=1e-12)


def test_subject_from_model_and_missing_files(hand, tmp_path):
    s = Subject.from_model(hand)
    assert not s.calibrated and np.array_equal(s.zero_offsets, np.zeros(hand.n_dof))
    assert s.digest == Subject.from_model(hand).digest
    (tmp_path / "model.urdf").write_text(hand.urdf_text)
    with pytest.raises(CalibrationError, match="markers.yaml"):
        load_subject(tmp_path)
TINY = """<?xml version="1.0"?>
<robot name="tiny">
  <link name="base"/><link name="l1"/><link name="l2"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.05 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit effort="1" velocity="1" lower="-0.5" upper="1.5"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="{L} 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit effort="1" velocity="1" lower="-0.5" upper="1.5"/></joint>
</robot>
"""


def tiny_markers(L, a):
    return MarkerSet(("B1", "B2", "B3"), (
        MarkerSpec("B1", "base", (0.04, 0.02, 0.01)), MarkerSpec("B2", "base", (0.04, -0.02, 0.01)),
        MarkerSpec("B3", "base", (0.0, 0.0, 0.012)),
        MarkerSpec("F1", "l1", (L, 0.0, 0.008)), MarkerSpec("F2", "l2", (a, 0.0, 0.007))))


def test_tiny_inline_urdf_flexed_reference_and_rom(tmp_path, caplog):
    """A generic two-joint URDF: lengths and offsets from a flexed rest pose plus a ROM.

    Noise: 0.5 mm per coordinate on every sample (the ROM frames are single samples).
    """
    (tmp_path / "tiny.urdf").write_text(TINY.format(L=0.04))
    nominal = load_model(tmp_path / "tiny.urdf", tiny_markers(0.04, 0.025))
    L, a = 0.04 * 1.08, 0.025 * 0.93
    true = HandModel(TINY.format(L=L), tiny_markers(L, a))
    rng = np.random.default_rng(31)
    q = np.deg2rad([40.0, 5.0])
    t = np.linspace(0, 1, int(RATE))
    Q = np.column_stack([0.7 + 0.7 * np.sin(2 * np.pi * t), 0.5 + 0.9 * np.sin(4 * np.pi * t)])
    rom = lab_trial(true, q, rng, Q=Q)
    with caplog.at_level(logging.WARNING, logger="mocap2joints.calibration.fit"):
        res = calibrate(nominal, lab_trial(true, q, rng), rom=[rom],
                        config=CalibrationConfig(**FAST))
    p = {d["name"]: d for d in res.parameters}
    # one marker per link: the length rests on 0.5 mm single-sample ROM frames, so it
    # is checked against its own posterior sd (measured: errors 0.1-1.6 sd for 20-200
    # frames, sds 1.0-0.4 mm); the data must have narrowed the 8 % (3.5 mm) prior
    for name, truth_v in (("j2.length", L), ("F2.x", a)):
        d = p[name]
        assert abs(d["fitted"] - truth_v) < 3 * d["sd"], name
        assert d["sd"] < 0.5 * d["prior"]["sd"] and d["data_share"] > 0.7, name
    # a link with one marker trades the marker's dorsal offset against its zero angle:
    # the zero angles rest partly on the prior, checked against their sds
    assert np.all(np.abs(res.zero_offsets - q) < 3 * res.zero_sd)
    # both joints are flexions of the chain (generic rule): j1 at 40 deg is named
    msg = " ".join(res.warnings)
    got = float(msg.split("j1 ")[1].split(" deg")[0])
    assert abs(np.deg2rad(got) - res.zero_offsets[0]) < 1e-3 and "flexed" in caplog.text
    assert urdf_lengths(res.model.urdf_text, "base")["j2"] == pytest.approx(p["j2.length"]["fitted"])
    sub = load_subject(write_subject(res, tmp_path / "tiny_subject"))
    assert np.allclose(sub.model.marker_positions(q), res.model.marker_positions(q), atol=1e-9)


def test_reference_only_leave_one_marker_out_residuals_match_refits(realistic):
    """Without ROM frames, each marker's residual is predicted as if left out (PRESS).

    Oracle: calibrate again without that marker and predict it from the refitted model
    at the refitted reference pose (aligned on the other markers).  PRESS is exact for
    a linear model; the calibration is mildly nonlinear (measured, seed 0: 4.72 / 4.84,
    2.25 / 2.24, 7.66 / 7.72 mm for T1, M1, L3).
    """
    subj, _, _, with_rom, ref_only = realistic[0]
    assert with_rom.heldout_rms_mm["n_frames"] == 4 and "method" not in with_rom.heldout_rms_mm
    ho = ref_only.heldout_rms_mm
    assert ho["method"].startswith("leave-one-marker-out") and ho["rms_mm"] > 1.0
    # the fitted residuals of one pose say nothing (parameters ~ measurements) ...
    assert np.nanmax(ref_only.residuals_mm) < 0.05
    assert "predicted for each marker left out" in ref_only.summary()
    rng = np.random.default_rng(0)
    realistic_subject(rng)
    ref = reference_trial(subj, rng)
    nominal = load_model()
    for name in ("T1", "M1", "L3"):
        k = nominal.marker_names.index(name)
        pos = ref.positions.copy()
        pos[:, k] = np.nan
        rk = calibrate(nominal, ref.replace(positions=pos))
        P, X = rk.model.marker_positions(rk.zero_offsets), ref_only.reference_markers
        keep = np.arange(len(X)) != k
        a, b = P[keep] - P[keep].mean(0), X[keep] - X[keep].mean(0)
        U, _, Vt = np.linalg.svd(a.T @ b)
        R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
        pred = (P[k] - P[keep].mean(0)) @ R.T + X[keep].mean(0)
        refit_mm = np.linalg.norm(pred - X[k]) * 1e3
        # ... the left-out prediction does (misplacements of ~2 mm), within 10 %
        assert ho["per_marker_mm"][name] == pytest.approx(refit_mm, rel=0.1), name


def test_rom_frames_are_chosen_in_turn_per_chain():
    """A chain with small excursions still gets its share of the frames."""
    from mocap2joints.calibration.romframes import farthest_points as _farthest_points

    rng = np.random.default_rng(5)
    n = 40
    big = np.zeros((2 * n, 3))  # chain A: 30-60 mm excursions in its frames
    small = np.zeros((2 * n, 3))  # chain B: 2-4 mm in the others
    big[:n] = rng.uniform(0.03, 0.06, (n, 3))
    small[n:] = rng.uniform(0.002, 0.004, (n, 3))
    order = _farthest_points([big, small], [np.zeros(3), np.zeros(3)], 10)
    assert len(order) == 10 and len(set(order.tolist())) == 10
    assert np.sum(order >= n) == 5  # one order over all markers would give B none
    # a chain that never moves gives up its turns
    still = _farthest_points([big, np.zeros((2 * n, 3))], [np.zeros(3), np.zeros(3)], 10)
    assert len(still) == 10 and np.all(still < n)
