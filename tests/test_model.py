"""The bundled hand model: generator round trip, Pinocchio vs yourdfpy, marker sets."""

import io

import numpy as np
import pytest
import yourdfpy
from conftest import TINY_URDF, random_postures, tiny_markerset

from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import MarkerSetError, ModelError
from mocap2joints.kinematics.handparams import hand_params_to_urdf, load_hand_params
from mocap2joints.kinematics.markerset import MarkerSet, MarkerSpec, load_markerset
from mocap2joints.kinematics.model import HandModel, load_model
from mocap2joints.resources import model_path


def test_committed_urdf_is_generator_output():
    text = hand_params_to_urdf(load_hand_params())
    assert model_path("hand15.urdf").read_text() == text


def test_model_cli_regenerates(tmp_path):
    from mocap2joints.cli import main

    out = tmp_path / "h.urdf"
    assert main(["model", "-o", str(out)]) == 0
    assert out.read_text() == model_path("hand15.urdf").read_text()


def test_bundled_model_has_canonical_dofs(hand):
    assert hand.model.nq == 15
    assert hand.dof_names == DOF_NAMES
    # mapping is explicit: each DoF name -> the Pinocchio joint of that name
    for i, name in enumerate(hand.dof_names):
        jid = hand.model.getJointId(name)
        assert hand.model.joints[jid].idx_q == hand.q_index[i]
    assert sorted(hand.q_index) == list(range(15))
    assert np.all(hand.lower < 0) and np.all(hand.upper > 0)
    assert hand.n_markers == 19


def test_pinocchio_and_yourdfpy_agree(hand, rng):
    urdf = yourdfpy.URDF.load(io.BytesIO(hand.urdf_text.encode()), load_meshes=False)
    names = urdf.actuated_joint_names
    for q in random_postures(hand, 20, rng, margin=0.0):
        cfg = np.array([q[hand.dof_names.index(n)] for n in names])
        urdf.update_cfg(cfg)
        ours = hand.marker_positions(q)
        for k, spec in enumerate(hand.markerset.markers):
            T = urdf.get_transform(frame_to=spec.link, frame_from=urdf.base_link)
            p = T[:3, :3] @ np.asarray(spec.offset) + T[:3, 3]
            np.testing.assert_allclose(ours[k], p, atol=1e-9, rtol=0)


def test_jacobian_matches_finite_differences(hand, rng):
    q = random_postures(hand, 1, rng)[0]
    J = hand.jacobian(q)
    eps = 1e-6
    Jfd = np.zeros_like(J)
    for j in range(hand.n_dof):
        dq = np.zeros(hand.n_dof)
        dq[j] = eps
        Jfd[:, j] = (hand.marker_positions(q + dq) - hand.marker_positions(q - dq)).ravel() / (2 * eps)
    np.testing.assert_allclose(J, Jfd, atol=1e-8)


def test_positive_flexion_moves_fingertip_palmar(hand):
    q0 = hand.neutral()
    tip = hand.marker_names.index("I3")
    q = q0.copy()
    q[DOF_NAMES.index("IM")] = 0.5
    assert hand.marker_positions(q)[tip, 2] < hand.marker_positions(q0)[tip, 2] - 0.01


def test_parameter_limits_are_the_loaded_models(hand):
    """``HandParams.limits`` (parameter file) equals Pinocchio's limits of the generated URDF."""
    lo, hi = load_hand_params().limits(hand.dof_names[::-1])
    np.testing.assert_allclose(lo[::-1], hand.lower, rtol=0, atol=1e-12)
    np.testing.assert_allclose(hi[::-1], hand.upper, rtol=0, atol=1e-12)
    with pytest.raises(ModelError, match="no joint 'XX'"):
        load_hand_params().limits(["XX"])


def test_second_markerset_and_tiny_model():
    alt = load_model(None, model_path("markers_tipmid.yaml"))
    assert alt.n_markers == 13 and alt.dof_names == DOF_NAMES
    tiny = HandModel(TINY_URDF, tiny_markerset(), source="tiny")
    assert tiny.dof_names == ("j1", "j2") and tiny.root_link == "base"
    p = tiny.marker_positions([0.0, 0.0])
    np.testing.assert_allclose(p[3], [0.09, 0.0, 0.008])
    np.testing.assert_allclose(p[4], [0.12, 0.0, 0.006])
    # j1 = 90 deg flexion about +y: x -> -z
    p = tiny.marker_positions([np.pi / 2, 0.0])
    np.testing.assert_allclose(p[4], [0.05 + 0.006, 0.0, -0.07], atol=1e-12)


def test_undetermined_joint_is_named():
    with pytest.raises(MarkerSetError, match="j2"):
        HandModel(TINY_URDF, tiny_markerset(with_l2=False), source="tiny")


def test_unknown_link_is_named():
    ms = MarkerSet(("A", "B", "C"), tiny_markerset().markers[:3] + (MarkerSpec("Z", "nolink", (0, 0, 0)),))
    with pytest.raises(MarkerSetError, match="Z.*nolink"):
        HandModel(TINY_URDF, ms, source="tiny")


def test_markerset_validation(tmp_path):
    base = tiny_markerset().markers
    with pytest.raises(MarkerSetError, match="duplicate"):
        MarkerSet(("A", "B", "C"), base + (base[0],))
    with pytest.raises(MarkerSetError, match=">= 3"):
        MarkerSet(("A", "B"), base)
    collinear = (MarkerSpec("A", "base", (0, 0, 0)), MarkerSpec("B", "base", (0.01, 0, 0)),
                 MarkerSpec("C", "base", (0.02, 0, 0)))
    with pytest.raises(MarkerSetError, match="collinear"):
        MarkerSet(("A", "B", "C"), collinear)
    f = tmp_path / "bad.yaml"
    f.write_text("palm: [A, B, C]\nmarkers:\n  A: {link: base, offset: [0, 0]}\n")
    with pytest.raises(MarkerSetError, match=r"bad.yaml.*A.*offset"):
        load_markerset(f)
    f.write_text("palm: [A, B, C]\nmarkers:\n  A: {link: base, offset: [0, 0, 0], colour: red}\n")
    with pytest.raises(MarkerSetError, match="unknown keys colour"):
        load_markerset(f)


def test_markerset_yaml_round_trip(tmp_path):
    ms = load_markerset()
    f = tmp_path / "m.yaml"
    f.write_text(ms.to_yaml())
    back = load_markerset(f)
    assert back.names == ms.names and back.palm == ms.palm
    np.testing.assert_array_equal(back.offsets, ms.offsets)


def test_palm_markers_must_be_on_root():
    ms = tiny_markerset().markers
    with pytest.raises(MarkerSetError, match="root link"):
        MarkerSet(("A", "B", "D"), ms)
    # all on one link, but not the model's root
    on_l1 = tuple(MarkerSpec(n, "l1", o) for n, o in
                  [("A", (0, 0.02, 0.01)), ("B", (0.03, -0.02, 0.01)), ("C", (0, -0.01, 0.01))])
    with pytest.raises(MarkerSetError, match="must be on the root link 'base'"):
        HandModel(TINY_URDF, MarkerSet(("A", "B", "C"), on_l1 + ms[3:]), source="tiny")


def test_bad_urdf_errors(tmp_path):
    with pytest.raises(ModelError, match="cannot read URDF"):
        load_model(tmp_path / "none.urdf")
    cont = TINY_URDF.replace('type="revolute"', 'type="continuous"', 1)
    with pytest.raises(ModelError, match="j1"):
        HandModel(cont, tiny_markerset(), source="cont")
