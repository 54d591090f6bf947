"""The one kinematic tree (kinematics/tree.py) and URDF text (kinematics/urdf.py).

Oracles: the URDF parsed independently (yourdfpy directly, not through the package),
link frames from Pinocchio forward kinematics, and round trips through the writer.
"""

import io

import numpy as np
import pytest
import yourdfpy
from conftest import random_postures

from mocap2joints.conventions import CANONICAL_HAND, DOF_NAMES, DofConvention
from mocap2joints.errors import ModelError
from mocap2joints.kinematics.markerset import MarkerSet, MarkerSpec
from mocap2joints.kinematics.model import HandModel
from mocap2joints.kinematics.urdf import parse_urdf, with_joint_translations, write_urdf

ROUND = 1e-15  # rpy -> quaternion -> matrix (urdfdom) vs rpy -> matrix (yourdfpy)

#: A chain whose joints are listed leaf first, with a fixed joint between two revolute
#: joints and a second branch: file order != Pinocchio's depth-first order.
BRANCHED_URDF = """<?xml version="1.0"?>
<robot name="branched">
  <link name="base"/><link name="a1"/><link name="a1x"/><link name="a2"/><link name="b1"/>
  <joint name="J2" type="revolute"><parent link="a1x"/><child link="a2"/>
    <origin xyz="0.02 0 0.001" rpy="0 0.1 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="F" type="fixed"><parent link="a1"/><child link="a1x"/>
    <origin xyz="0.03 0.002 0" rpy="0.2 0 0.3"/></joint>
  <joint name="JB" type="revolute"><parent link="base"/><child link="b1"/>
    <origin xyz="0.01 -0.02 0" rpy="0 0 -0.4"/><axis xyz="0 0.6 0.8"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="J1" type="revolute"><parent link="base"/><child link="a1"/>
    <origin xyz="0.01 0.02 0" rpy="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


def branched_model():
    ms = MarkerSet(("P1", "P2", "P3"), (
        MarkerSpec("P1", "base", (0.0, 0.01, 0.0)), MarkerSpec("P2", "base", (0.0, -0.01, 0.0)),
        MarkerSpec("P3", "base", (-0.01, 0.0, 0.01)), MarkerSpec("A", "a1", (0.01, 0.0, 0.004)),
        MarkerSpec("X", "a1x", (0.01, 0.0, 0.002)), MarkerSpec("B", "a2", (0.02, 0.0, 0.003)),
        MarkerSpec("C", "b1", (0.02, 0.004, 0.0)), MarkerSpec("D", "b1", (0.01, -0.004, 0.003)),
    ))
    return HandModel(BRANCHED_URDF, ms, source="<branched>")


def _independent(text):
    r = yourdfpy.URDF.load(io.BytesIO(text.encode()), build_scene_graph=False, load_meshes=False)
    return list(r.robot.joints)


@pytest.mark.parametrize("which", ["hand", "branched"])
def test_joint_table_matches_the_urdf(hand, which):
    model = hand if which == "hand" else branched_model()
    tree = model.tree
    joints = _independent(model.urdf_text)
    assert tree.joint_names == tuple(j.name for j in joints)  # file order
    for i, j in enumerate(joints):
        assert tree.links[tree.joint_parent[i]] == j.parent
        assert tree.links[tree.joint_child[i]] == j.child
        origin = np.eye(4) if j.origin is None else j.origin
        np.testing.assert_allclose(tree.joint_origin[i], origin, rtol=0, atol=ROUND)
        if j.type == "fixed":
            assert tree.joint_dof[i] == -1
        else:
            d = tree.joint_dof[i]
            assert model.dof_names[d] == j.name and tree.dof_joint[d] == i
            axis = np.asarray(j.axis, float) / np.linalg.norm(j.axis)
            np.testing.assert_allclose(tree.dof_axis[d], axis, rtol=0, atol=ROUND)
    assert tree.links[0] == model.root_link
    assert [tree.links[k] for k in tree.marker_link] == [m.link for m in model.markerset.markers]


@pytest.mark.parametrize("which", ["hand", "branched"])
def test_ancestor_masks_and_chains(hand, which):
    model = hand if which == "hand" else branched_model()
    tree = model.tree
    joints = _independent(model.urdf_text)
    by_child = {j.child: j for j in joints}
    names = [j.name for j in joints]
    for link, name in enumerate(tree.links):
        path = []
        while name in by_child:  # walk up to the root
            path.append(by_child[name].name)
            name = by_child[name].parent
        assert {names[i] for i in np.flatnonzero(tree.link_joints[link])} == set(path)
        assert tree.chain_joint[link] == (names.index(path[-1]) if path else -1)


def test_joint_table_composes_to_pinocchio_link_frames(rng):
    """Chaining the table's origins and joint rotations gives Pinocchio's link frames."""
    from scipy.spatial.transform import Rotation

    model = branched_model()
    tree = model.tree
    for q in random_postures(model, 5, rng):
        frames = {0: np.eye(4)}
        order = sorted(range(len(tree.joint_names)), key=lambda i: tree.link_joints[
            tree.joint_child[i]].sum())  # parents first
        for i in order:
            T = frames[int(tree.joint_parent[i])] @ tree.joint_origin[i]
            d = tree.joint_dof[i]
            if d >= 0:
                R = np.eye(4)
                R[:3, :3] = Rotation.from_rotvec(tree.dof_axis[d] * q[d]).as_matrix()
                T = T @ R
            frames[int(tree.joint_child[i])] = T
        pin_frames = model.link_transforms(q)
        for k, name in enumerate(tree.links):
            np.testing.assert_allclose(frames[k], pin_frames[name], rtol=0, atol=1e-14)


def test_urdf_translation_edit_round_trip(hand):
    moved = {"IA": np.array([0.0812345678901234, 0.021, -0.0033]), "index_distal_fixed":
             np.array([0.0251, 0.0, 0.0])}
    text = with_joint_translations(hand.urdf_text, moved)
    before = {j.name: j for j in _independent(hand.urdf_text)}
    after = {j.name: j for j in _independent(text)}
    assert list(before) == list(after)
    for name, j in after.items():
        if name in moved:
            np.testing.assert_allclose(j.origin[:3, 3], np.round(moved[name], 12), rtol=0,
                                       atol=0)
            np.testing.assert_allclose(j.origin[:3, :3], before[name].origin[:3, :3], atol=1e-12)
        else:
            np.testing.assert_allclose(j.origin if j.origin is not None else np.eye(4),
                                       before[name].origin if before[name].origin is not None
                                       else np.eye(4), atol=1e-12)
        assert j.type == before[name].type
    # parse + write keeps every number (rpy is re-derived from the matrix: last-digit noise)
    again = {j.name: j for j in _independent(write_urdf(parse_urdf(text)))}
    for name, j in after.items():
        if j.origin is not None:
            np.testing.assert_allclose(again[name].origin, j.origin, rtol=0, atol=1e-12)
    edited = HandModel(text, hand.markerset)
    assert edited.dof_names == hand.dof_names


def test_unparsable_urdf_names_its_source():
    with pytest.raises(ModelError, match="my.urdf: yourdfpy cannot parse"):
        parse_urdf("<robot><link/>", source="my.urdf")


def test_dof_convention_travels_with_the_model(hand):
    assert hand.convention is CANONICAL_HAND and hand.dof_names == DOF_NAMES
    assert hand.convention.finger_of("RP") == "ring" and "IM" in hand.convention.flexion
    custom = branched_model()
    conv = custom.convention
    assert not conv.canonical and conv.fingers == {} and conv.flexion == ()
    assert custom.dof_names == conv.names == ("J2", "JB", "J1")  # the URDF's file order
    assert conv.finger_of("J1") is None
    # the canonical joints listed in another order are still the canonical hand
    assert DofConvention.for_joints(reversed(DOF_NAMES)) is CANONICAL_HAND
    assert DofConvention.for_joints(DOF_NAMES[:-1]).names == DOF_NAMES[:-1]


def test_tree_is_immutable(hand):
    tree = hand.tree
    for arr in (tree.joint_origin, tree.placement, tree.marker_offset, tree.link_joints,
                tree.dof_axis):
        with pytest.raises(ValueError, match="read-only"):
            arr.flat[0] = 1.0
