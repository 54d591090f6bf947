"""Reference-pose calibration on synthetic subjects with known geometry and pose.

Noise budget (used for the tolerances): 0.5 mm white noise on 480 samples averages
to 0.5 / sqrt(480) = 0.023 mm per coordinate; the 0.2 mm, 8-12 Hz tremor averages
over about ten cycles to < 0.01 mm.  An averaged marker is therefore within about
0.15 mm (5 sd of its 3-D norm, 0.04 mm) of its mean, and the fitted model
reproduces it to about the same.  Against the truth, the palm registration adds a
tilt: the averaged palm markers (0.023 mm) over a ~50 mm triangle tilt S_H by ~5e-4
rad, ~0.06 mm (1 sd) at finger tips 0.12 m away -> 0.3 mm (5 sd).

The synthetic subjects also have their chain bases (finger MCP centres, thumb CMC)
moved: the fitted lengths and bases are compared with the truth to 0.5 mm, about
ten times the largest error seen over 40 seeds (0.14 mm; parameter sds ~0.03-0.07 mm).
"""

import io
import json
from dataclasses import replace

import numpy as np
import pytest
import yourdfpy
from scipy.spatial.transform import Rotation

from mocap2joints.calibration.fit import calibrate, write_subject
from mocap2joints.calibration.subject import Subject, load_subject
from mocap2joints.config import CalibrationConfig
from mocap2joints.errors import CalibrationError
from mocap2joints.kinematics.handparams import hand_params_to_urdf, load_hand_params
from mocap2joints.kinematics.markerset import MarkerSet, MarkerSpec, load_markerset
from mocap2joints.kinematics.model import HandModel, load_model
from mocap2joints.kinematics.parametric import ParametricView
from mocap2joints.resources import model_path
from mocap2joints.trajectories import MarkerTrajectories

RATE = 480.0
NOISE = 0.5e-3  # [m] white noise sd per coordinate
TREMOR = 0.2e-3  # [m] tremor amplitude
AVG_TOL = 0.15e-3  # [m] model vs averaged markers (see module docstring)
TRUTH_TOL = 0.3e-3  # [m] averaged markers vs truth (palm registration tilt included)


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
    return true, q, ref, calibrate(load_model(), ref)


# ------------------------------------------------------------------ recovery
def test_recovers_lengths_and_offset_angles(case):
    true, q, _, res = case
    p = {d["name"]: d for d in res.parameters}
    Lt, Lf = urdf_lengths(true.urdf_text, "palm"), urdf_lengths(res.model.urdf_text, "palm")
    assert Lt.keys() == Lf.keys() and len(Lt) == 10
    # with 3 markers per finger / 4 on the thumb every length and angle is identifiable
    assert all(p[f"{j}.length"]["identifiable"] for j in Lt)
    assert all(p[d]["identifiable"] and not p[d]["fixed"] for d in res.dof_names)
    err_len = max(abs(Lf[j] - Lt[j]) for j in Lt)
    err_ang = np.max(np.abs(res.zero_offsets - q))
    assert err_len < 0.5e-3, err_len
    assert np.rad2deg(err_ang) < 1.0, np.rad2deg(err_ang)
    # the lengths really moved: the nominal model is off by up to 10 %
    Ln = urdf_lengths(load_model().urdf_text, "palm")
    assert max(abs(Ln[j] - Lt[j]) for j in Lt) > 2e-3
    # reported sds are honest: errors within 5 sd (40 seeds: max |error| / sd = 3.1)
    for j in Lt:
        sd = p[f"{j}.length"]["sd"]
        assert 0 < sd < 0.5e-3 and abs(Lf[j] - Lt[j]) < 5 * sd
    for i, d in enumerate(res.dof_names):
        assert 0 < p[d]["sd"] < np.deg2rad(1) and abs(res.zero_offsets[i] - q[i]) < 5 * p[d]["sd"]


def test_recovers_chain_bases(case):
    """All 15 base coordinates are identifiable with the 19-marker set.

    Fingers: the MCP marker sits at along-bone fraction 0 of the proximal phalanx,
    over the MCP centre, so it does not follow the proximal length: its position
    (with its nominal dorsal height) locates the base in x, y and z, and the PIP
    marker then gives the length.  Thumb: the CMC is extrapolated from the
    metacarpal-shaft marker T1 (tied at fraction 0.5) and T2 over the MCP.
    """
    true, _, _, res = case
    p = {d["name"]: d for d in res.parameters}
    Bt, Bf = urdf_bases(true.urdf_text, "palm"), urdf_bases(res.model.urdf_text, "palm")
    Bn = urdf_bases(load_model().urdf_text, "palm")
    assert Bt.keys() == Bf.keys() == {"TR", "IA", "MM", "RA", "LA"}
    for j in Bt:
        for a, axis in enumerate("xyz"):
            d = p[f"{j}.base.{axis}"]
            assert d["kind"] == "base" and d["identifiable"] and not d["fixed"], d
            assert d["fitted"] == pytest.approx(Bf[j][a], abs=1e-12)  # written into the URDF
            err = abs(Bf[j][a] - Bt[j][a])
            assert err < 0.5e-3, (j, axis, err)
            assert 0 < d["sd"] < 0.2e-3 and err < 5 * d["sd"], (j, axis, err, d["sd"])
    # the bases really moved (up to 7 % of ~70 mm plus 3 mm): the model is off by mm
    assert max(np.max(np.abs(Bn[j] - Bt[j])) for j in Bt) > 2e-3
    # a rigid shift of a finger's markers is the joint centre's: the MCP markers' dorsal
    # heights (legitimately no longer fitted) are in the span of the base z
    for m in ("I1", "M1", "R1", "L1"):
        assert not p[f"{m}.z"]["identifiable"] and ".base.z" in p[f"{m}.z"]["reason"]


def test_non_identifiable_parameters_are_fixed_and_reported(case):
    _, _, _, res = case
    bad = [d for d in res.parameters if not d["identifiable"]]
    # lengths, bases and angles are all identifiable with the 19-marker set
    assert bad and {d["kind"] for d in bad} == {"marker_offset"}
    for d in bad:
        assert d["fixed"] and d["fitted"] == d["nominal"] and "not identifiable" in d["reason"]
    # the tip marker's offsets across the bone lie in the span of the distal angles
    assert "I3.z" in res.not_identifiable and "I3.y" in res.not_identifiable
    rep = res.report()
    assert set(rep["not_identifiable"]) == set(res.not_identifiable)
    json.dumps(rep, allow_nan=False)


def test_calibrated_model_reproduces_reference(case):
    true, q, _, res = case
    # averaging + registration recover the true palm-frame markers within noise
    assert np.max(np.linalg.norm(res.reference_markers - true.marker_positions(q), axis=1)) < TRUTH_TOL
    # Pinocchio on the new URDF + marker set at zero_offsets reproduces them
    P = res.model.marker_positions(res.zero_offsets)
    assert np.max(np.linalg.norm(P - res.reference_markers, axis=1)) < AVG_TOL
    assert np.nanmax(res.residuals_mm) < AVG_TOL * 1e3
    # ... and so does the truth at other poses (the geometry, not only the pose, is right)
    rng = np.random.default_rng(7)
    q2 = q + np.deg2rad(rng.uniform(0, 40, q.size)) * (np.array(
        [d not in ("TR", "TA", "IA", "RA", "LA") for d in res.dof_names]))
    d2 = res.model.marker_positions(q2 - q + res.zero_offsets) - true.marker_positions(q2)
    assert np.max(np.linalg.norm(d2, axis=1)) < 1.5e-3


def test_window_picks_the_still_part():
    rng = np.random.default_rng(5)
    true = synthetic_subject(rng)
    q = reference_angles(true, rng)
    Q = np.tile(q, (2 * int(RATE), 1))
    k = true.dof_names.index("RM")
    Q[: int(RATE), k] += np.deg2rad(20 * np.sin(np.linspace(0, 3 * np.pi, int(RATE))))
    res = calibrate(load_model(), lab_trial(true, q, rng, seconds=2.0, Q=Q))
    assert res.window[0] >= 0.95 and res.window[1] <= 2.0
    assert np.rad2deg(np.max(np.abs(res.zero_offsets - q))) < 1.0


# ------------------------------------------------------------------ rejections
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
    res = calibrate(load_model(), ref.replace(positions=pos))
    assert res.report()["window_outliers"] == {"M3": 1}
    # the glitch is excluded, so the fit equals the clean one to within the noise of one
    # fewer sample (0.5 mm / sqrt(480) per coordinate ~ 0.02 mm -> << 0.1 deg)
    assert np.rad2deg(np.max(np.abs(res.zero_offsets - clean.zero_offsets))) < 0.1
    assert clean.report()["window_outliers"] == {}


def test_flexed_reference_is_rejected_naming_finger_and_angle():
    rng = np.random.default_rng(12)
    true = synthetic_subject(rng)
    q = reference_angles(true, rng)
    q[true.dof_names.index("IM")] = np.deg2rad(45)
    with pytest.raises(CalibrationError, match="not extended") as ei:
        calibrate(load_model(), lab_trial(true, q, rng))
    msg = str(ei.value)
    assert "index" in msg and "IM" in msg
    angle = float(msg.split("IM ")[1].split(" deg")[0])
    assert abs(angle - 45) < 1.0
    for f in ("thumb", "middle", "ring", "little"):
        assert f not in msg
    # a looser threshold accepts the same trial
    res = calibrate(load_model(), lab_trial(true, q, rng), config=CalibrationConfig(max_flexion_deg=60))
    assert abs(np.rad2deg(res.zero_offsets[true.dof_names.index("IM")]) - 45) < 1.0


def test_wrong_marker_names_are_rejected(hand):
    traj = MarkerTrajectories(np.zeros((10, hand.n_markers, 3)),
                              tuple(f"X{i}" for i in range(hand.n_markers)), RATE)
    with pytest.raises(CalibrationError, match="match_labels"):
        calibrate(hand, traj)


# ------------------------------------------------------------------ options / missing
def test_missing_marker_fixes_its_parameters():
    rng = np.random.default_rng(13)
    true = synthetic_subject(rng)
    q = reference_angles(true, rng)
    ref = lab_trial(true, q, rng)
    pos = ref.positions.copy()
    pos[:, ref.names.index("I3")] = np.nan
    res = calibrate(load_model(), ref.replace(positions=pos))
    p = {d["name"]: d for d in res.parameters}
    assert p["I3.y"]["fixed"] and "not measured" in p["I3.y"]["reason"]
    # I3 (over the DIP) is the only marker on the middle phalanx: without it neither the
    # phalanx length nor the PIP zero angle is determined -> kept at model values, reported
    assert not p["index_distal_fixed.length"]["identifiable"]
    assert p["IP"]["fixed"] and "IP" in res.not_identifiable
    assert np.isnan(res.residuals_mm[ref.names.index("I3")])
    # the rest of the hand is unaffected
    for d in ("IM", "MP", "RP", "LP"):
        assert np.rad2deg(abs(res.zero_offsets - q)[res.dof_names.index(d)]) < 1.0


def test_parameter_groups_can_be_switched_off(case):
    _, q, ref, _ = case
    res = calibrate(load_model(), ref, config=CalibrationConfig(fit_lengths=False))
    geometry = [d for d in res.parameters if d["kind"] in ("length", "base")]
    assert len(geometry) == 10 + 15
    assert all(d["fixed"] and "fit_lengths" in d["reason"] for d in geometry)
    assert urdf_lengths(res.model.urdf_text, "palm") == urdf_lengths(load_model().urdf_text, "palm")
    Bn, Bf = urdf_bases(load_model().urdf_text, "palm"), urdf_bases(res.model.urdf_text, "palm")
    assert all(np.array_equal(Bn[j], Bf[j]) for j in Bn)


# ------------------------------------------------------------------ kinematics oracles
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


# ------------------------------------------------------------------ subject files
def test_write_load_subject_round_trip(case, tmp_path):
    _, _, _, res = case
    out = write_subject(res, tmp_path / "s01")
    assert sorted(p.name for p in out.iterdir()) == ["calibration.json", "markers.yaml", "model.urdf"]
    sub = load_subject(out)
    assert sub.name == "s01" and sub.calibrated and sub.path == out
    assert np.array_equal(sub.zero_offsets, res.zero_offsets)
    rng = np.random.default_rng(1)
    for q in res.model.lower + rng.uniform(0.1, 0.9, (5, res.model.n_dof)) * (
            res.model.upper - res.model.lower):
        assert np.max(np.abs(sub.model.marker_positions(q) - res.model.marker_positions(q))) < 1e-9
    cal = json.loads((out / "calibration.json").read_text())
    z = cal["zero_offsets"]
    for i, d in enumerate(res.dof_names):
        assert z["rad"][d] == pytest.approx(res.zero_offsets[i], abs=1e-15)
        assert z["deg"][d] == pytest.approx(np.rad2deg(res.zero_offsets[i]), abs=1e-12)
    assert cal["units"]["residuals"] == "mm" and "q - zero_offsets" in z["note"]
    assert set(cal["fixed"]) >= set(res.not_identifiable)
    assert cal["settings"]["calibration"]["window_s"] == 1.0
    # the pipeline's view of the subject: angles relative to the reference pose
    assert np.allclose(sub.relative(res.zero_offsets), 0)
    assert sub.digest != Subject.from_model(res.model).digest


def test_subject_from_model_and_missing_files(hand, tmp_path):
    s = Subject.from_model(hand)
    assert not s.calibrated and np.array_equal(s.zero_offsets, np.zeros(hand.n_dof))
    assert s.digest == Subject.from_model(hand).digest
    (tmp_path / "model.urdf").write_text(hand.urdf_text)
    with pytest.raises(CalibrationError, match="markers.yaml"):
        load_subject(tmp_path)


# ------------------------------------------------------------------ other models
def test_tipmid_marker_set():
    """Tip/mid markers: no marker over the MCP, so the MCP centres cannot be located.

    The subject keeps the model's bases (``bases=False``): with moved bases the
    fixed ones would bias lengths and angles (a limitation of this marker set).
    """
    ms = model_path("markers_tipmid.yaml")
    rng = np.random.default_rng(21)
    true = synthetic_subject(rng, ms, bases=False)
    q = reference_angles(true, rng)
    res = calibrate(load_model(None, ms), lab_trial(true, q, rng))
    # only the tip follows TM: at the straight pose TM and TI rotate it alike
    assert "TI" in res.not_identifiable and res.zero_offsets[res.dof_names.index("TI")] == 0
    # along the palm and dorsal, a finger base is in the span of the proximal length and
    # the MCP flexion: fixed at the model's value and reported
    p = {d["name"]: d for d in res.parameters}
    for j in ("IA", "MM", "RA", "LA"):
        for axis in "xz":
            d = p[f"{j}.base.{axis}"]
            assert d["fixed"] and d["fitted"] == d["nominal"] and "not identifiable" in d["reason"]
    Bt = urdf_bases(true.urdf_text, "palm")
    for d in res.parameters:
        if d["kind"] == "base" and not d["fixed"]:
            assert abs(d["fitted"] - Bt[d["joint"]]["xyz".index(d["axis"])]) < 0.5e-3, d
    P = res.model.marker_positions(res.zero_offsets)
    assert np.max(np.linalg.norm(P - res.reference_markers, axis=1)) < AVG_TOL
    ok = [i for i, d in enumerate(res.dof_names) if d not in ("TM", "TI")]
    assert np.rad2deg(np.max(np.abs(res.zero_offsets - q)[ok])) < 1.0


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


def test_tiny_inline_urdf(tmp_path):
    (tmp_path / "tiny.urdf").write_text(TINY.format(L=0.04))
    nominal = load_model(tmp_path / "tiny.urdf", tiny_markers(0.04, 0.025))
    L, a = 0.04 * 1.08, 0.025 * 0.93
    true = HandModel(TINY.format(L=L), tiny_markers(L, a))
    rng = np.random.default_rng(31)
    q = np.deg2rad([6.0, -5.0])
    res = calibrate(nominal, lab_trial(true, q, rng))
    p = {d["name"]: d for d in res.parameters}
    assert p["j2.length"]["identifiable"] and abs(p["j2.length"]["fitted"] - L) < 0.5e-3
    assert abs(p["F2.x"]["fitted"] - a) < 0.5e-3
    # no marker over j1: its base along the bone is in the span of the length (fixed);
    # across, nothing but the base moves the markers sideways (identified, true 0)
    assert p["j1.base.x"]["fixed"] and "j2.length" in p["j1.base.x"]["reason"]
    assert p["j1.base.y"]["identifiable"] and abs(p["j1.base.y"]["fitted"]) < 0.5e-3
    assert np.rad2deg(np.max(np.abs(res.zero_offsets - q))) < 1.0
    assert urdf_lengths(res.model.urdf_text, "base")["j2"] == pytest.approx(p["j2.length"]["fitted"])
    sub = load_subject(write_subject(res, tmp_path / "tiny_subject"))
    assert np.allclose(sub.model.marker_positions(q), res.model.marker_positions(q), atol=1e-9)
    # flexion check on a generic URDF: both joints are flexions of the chain
    q_flex = np.deg2rad([40.0, 5.0])
    with pytest.raises(CalibrationError, match=r"j1 40\.\d deg"):
        calibrate(nominal, lab_trial(true, q_flex, rng))
