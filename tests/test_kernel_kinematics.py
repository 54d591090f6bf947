"""The compiled IK kernel's kinematics against Pinocchio (HandModel) and finite differences."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import random_postures
from scipy.spatial.transform import Rotation

from mocap2joints.ik import _kernel as K
from mocap2joints.kinematics.markerset import MarkerSet, MarkerSpec
from mocap2joints.kinematics.model import HandModel, load_model
from mocap2joints.resources import model_path

# FK is a chain of <= 5 rigid transforms of ~0.1 m: double rounding is ~1e-16 m; 1e-12 m
# leaves four orders of magnitude and still catches any wrong term.
FK_TOL = 1e-12
JAC_TOL = 1e-12
# central differences, h = 1e-6 rad: truncation h^2/6 |p'''| ~ 2e-14 m, rounding
# eps |p| / h ~ 2e-11 m; 1e-8 is far above both and far below a wrong column (~1e-2).
FD_H = 1e-6
FD_TOL = 1e-8

PLANAR_URDF = """<?xml version="1.0"?>
<robot name="planar3">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.01 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.2" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.04 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.3" upper="1.8" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.03 0 0" rpy="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-0.3" upper="1.6" effort="1" velocity="1"/></joint>
</robot>
"""


def planar_model():
    ms = MarkerSet(("P1", "P2", "P3"), (
        MarkerSpec("P1", "base", (0.0, 0.01, 0.0)),
        MarkerSpec("P2", "base", (0.0, -0.01, 0.0)),
        MarkerSpec("P3", "base", (-0.01, 0.0, 0.01)),
        MarkerSpec("A", "l1", (0.02, 0.005, 0.0)),
        MarkerSpec("B", "l2", (0.015, 0.005, 0.0)),
        MarkerSpec("C", "l3", (0.02, 0.0, 0.0)),
    ))
    return HandModel(PLANAR_URDF, ms, source="<planar3>")


def _models(hand):
    return {"hand19": hand,
            "tipmid": load_model(markers=model_path("markers_tipmid.yaml")),
            "planar3": planar_model()}


@pytest.fixture(scope="module")
def models(hand):
    return _models(hand)


@pytest.mark.parametrize("name", ["hand19", "tipmid", "planar3"])
def test_fk_matches_pinocchio(models, name, rng):
    model = models[name]
    pk = K.pack_tree(model.tree, model.lower, model.upper, free_root=False)
    for q in random_postures(model, 40, rng, margin=0.0):
        np.testing.assert_allclose(pk.marker_positions(q), model.marker_positions(q),
                                   rtol=0, atol=FK_TOL)


@pytest.mark.parametrize("name", ["hand19", "tipmid", "planar3"])
def test_jacobian_matches_pinocchio_and_finite_differences(models, name, rng):
    model = models[name]
    pk = K.pack_tree(model.tree, model.lower, model.upper, free_root=False)
    for q in random_postures(model, 15, rng, margin=0.0):
        J = pk.jacobian(q)
        np.testing.assert_allclose(J, model.jacobian(q), rtol=0, atol=JAC_TOL)
        fd = np.empty_like(J)
        for i in range(model.n_dof):
            dq = np.zeros(model.n_dof)
            dq[i] = FD_H
            fd[:, i] = (model.marker_positions(q + dq)
                        - model.marker_positions(q - dq)).ravel() / (2 * FD_H)
        np.testing.assert_allclose(J, fd, rtol=0, atol=FD_TOL)


def test_free_root_fk_and_twist_jacobian(hand, rng):
    pk = K.pack_tree(hand.tree, hand.lower, hand.upper, free_root=True)
    S = np.zeros((2, 3, 3))
    for q in random_postures(hand, 5, rng):
        Rc = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
        tc = rng.normal(0, 0.02, 3)
        # prediction = C @ p(q), with p(q) from Pinocchio
        np.testing.assert_allclose(pk.marker_positions(q, Rc, tc),
                                   hand.marker_positions(q) @ Rc.T + tc, rtol=0, atol=FK_TOL)
        J = pk.jacobian(q, Rc, tc)
        assert J.shape == (3 * hand.n_markers, 6 + hand.n_dof)
        # joint columns: C's rotation applied to Pinocchio's palm-frame Jacobian
        Jp = hand.jacobian(q).reshape(hand.n_markers, 3, -1)
        np.testing.assert_allclose(J[:, 6:], np.einsum("ij,mjn->min", Rc, Jp).reshape(
            3 * hand.n_markers, -1), rtol=0, atol=JAC_TOL)
        # twist columns: central differences of the left-perturbed exp map
        Rt, tt = np.zeros((3, 3)), np.zeros(3)
        for i in range(6):
            xi = np.zeros(6)
            xi[i] = FD_H
            K.exp_left(xi, Rc, tc, Rt, tt, S)
            yp = hand.marker_positions(q) @ Rt.T + tt
            xi[i] = -FD_H
            K.exp_left(xi, Rc, tc, Rt, tt, S)
            ym = hand.marker_positions(q) @ Rt.T + tt
            np.testing.assert_allclose(J[:, i], (yp - ym).ravel() / (2 * FD_H), rtol=0,
                                       atol=FD_TOL)


def test_exp_map_is_a_rigid_motion(rng):
    S = np.zeros((2, 3, 3))
    Rt, tt = np.zeros((3, 3)), np.zeros(3)
    for scale in (1e-9, 1e-3, 0.5, 2.0):
        xi = rng.normal(0, scale, 6)
        K.exp_left(xi, np.eye(3), np.zeros(3), Rt, tt, S)
        np.testing.assert_allclose(Rt, Rotation.from_rotvec(xi[3:]).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(Rt @ Rt.T, np.eye(3), atol=1e-14)


def test_generic_joint_order(hand, rng):
    """A tree given in a non-topological joint order packs to the same kinematics."""
    tr = hand.tree
    n = len(tr.parent)
    perm = rng.permutation(n)  # new index i holds old joint perm[i]
    inv = np.empty(n, int)
    inv[perm] = np.arange(n)
    shuffled = replace(
        tr, parent=np.array([inv[tr.parent[p]] if tr.parent[p] >= 0 else -1 for p in perm]),
        placement=tr.placement[perm], axis=tr.axis[perm], dof=tr.dof[perm],
        marker_joint=np.array([inv[j] if j >= 0 else -1 for j in tr.marker_joint]))
    assert any(shuffled.parent[i] > i for i in range(n))  # really out of order
    pk = K.pack_tree(shuffled, hand.lower, hand.upper, free_root=False)
    assert all(pk.jparent[j] < j for j in range(n))
    for q in random_postures(hand, 5, rng):
        np.testing.assert_allclose(pk.marker_positions(q), hand.marker_positions(q), atol=FK_TOL)
        np.testing.assert_allclose(pk.jacobian(q), hand.jacobian(q), atol=JAC_TOL)


@pytest.mark.parametrize("free_root", [False, True])
def test_tree_cholesky_solves_like_numpy(hand, rng, free_root):
    pk = K.pack_tree(hand.tree, hand.lower, hand.upper, free_root=free_root)
    vp = pk.vparent
    n = len(vp)
    # a random SPD matrix with the branch-induced pattern: J^T J of random "chain" rows
    J = np.zeros((60, n))
    for r in range(60):
        v = rng.integers(n)
        while v >= 0:
            J[r, v] = rng.normal()
            v = vp[v]
    Hfull = J.T @ J + 1e-3 * np.eye(n)
    b = rng.normal(size=n)
    A = np.tril(Hfull)
    assert K.ltl(A, vp)
    x = b.copy()
    K.ltl_solve(A, vp, x)
    np.testing.assert_allclose(x, np.linalg.solve(Hfull, b), rtol=1e-9)
    Hbad = Hfull.copy()
    Hbad[n - 1, n - 1] = -1.0
    assert not K.ltl(np.tril(Hbad), vp)
