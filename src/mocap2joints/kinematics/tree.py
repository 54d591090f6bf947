"""The one description of a hand model's kinematic tree, built once from Pinocchio.

:class:`KinematicTree` is immutable and holds numbers only (no workspace): the
compiled IK kernel packs its moving-joint arrays (:func:`mocap2joints.ik._packing.pack_tree`)
and calibration's parametric view (:class:`~mocap2joints.kinematics.parametric.ParametricView`)
reads its joint table and ancestor masks.  Every number comes from the Pinocchio
model (joint placements, axes, frame placements); the URDF contributes only the
file order of its joints (the order of calibration parameters) and their kinds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pinocchio as pin

__all__ = ["KinematicTree", "build_tree"]


@dataclass(frozen=True, eq=False)
class KinematicTree:
    """Flat arrays describing the model's kinematics.

    Moving joints are listed in Pinocchio's (topological) order, ``j = 0 .. n_dof-1``;
    the joint table lists every URDF joint (revolute and fixed) in file order, and
    links are numbered ``0`` (the root) then the child link of every URDF joint.

    Attributes
    ----------
    parent : ndarray (n_dof,) int
        Parent moving joint of each moving joint (-1: the root link).
    placement : ndarray (n_dof, 4, 4)
        ``T_parent_joint`` at zero angle: joint frame in its parent joint frame [m].
    axis : ndarray (n_dof, 3)
        Unit rotation axis in the joint frame.
    dof : ndarray (n_dof,) int
        Column of this joint in the model's DoF order.
    marker_joint : ndarray (M,) int
        Moving joint carrying each marker (-1: root link).
    marker_offset : ndarray (M, 3)
        Marker position in that joint's frame [m].
    links : tuple of str
        Link names: the root, then the child of every URDF joint (file order).
    joint_names : tuple of str
        Every URDF joint, file order (index ``i`` below).
    joint_parent, joint_child : ndarray (nJ,) int
        Parent and child link of joint ``i`` (indices into ``links``).
    joint_origin : ndarray (nJ, 4, 4)
        ``T_parentlink_joint`` at zero angle [m] (the URDF ``<origin>``).
    joint_dof : ndarray (nJ,) int
        DoF column of a revolute joint, -1 for a fixed joint.
    marker_link : ndarray (M,) int
        Link carrying each marker (index into ``links``).
    """

    parent: np.ndarray
    placement: np.ndarray
    axis: np.ndarray
    dof: np.ndarray
    marker_joint: np.ndarray
    marker_offset: np.ndarray
    links: tuple[str, ...]
    joint_names: tuple[str, ...]
    joint_parent: np.ndarray
    joint_child: np.ndarray
    joint_origin: np.ndarray
    joint_dof: np.ndarray
    marker_link: np.ndarray

    def __post_init__(self):
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, np.ndarray):
                value.flags.writeable = False  # the description is immutable

    @property
    def n_links(self) -> int:
        """Number of links (root included)."""
        return len(self.links)

    @cached_property
    def link_joints(self) -> np.ndarray:
        """(n_links, nJ) bool: joint ``i`` lies on the path from the root to link ``l``."""
        mask = np.zeros((self.n_links, len(self.joint_names)), bool)
        incoming = {int(c): i for i, c in enumerate(self.joint_child)}
        for link in range(self.n_links):
            k = link
            while k in incoming:
                mask[link, incoming[k]] = True
                k = int(self.joint_parent[incoming[k]])
        return _frozen(mask)

    @cached_property
    def incoming(self) -> np.ndarray:
        """(n_links,) int: the joint whose child is the link (-1 for the root)."""
        out = np.full(self.n_links, -1, int)
        out[self.joint_child] = np.arange(len(self.joint_child))
        return _frozen(out)

    @cached_property
    def chain_joint(self) -> np.ndarray:
        """(n_links,) int: the first joint below the root on the link's path (-1: root).

        That joint starts the link's chain (a finger, the thumb).
        """
        out = np.full(self.n_links, -1, int)
        for link in range(self.n_links):
            on = np.flatnonzero(self.link_joints[link] & (self.joint_parent == 0))
            if on.size:
                out[link] = on[0]
        return _frozen(out)

    @cached_property
    def dof_joint(self) -> np.ndarray:
        """(n_dof,) int: joint-table index of each DoF column."""
        out = np.empty(len(self.dof), int)
        moving = np.flatnonzero(self.joint_dof >= 0)
        out[self.joint_dof[moving]] = moving
        return _frozen(out)

    @cached_property
    def dof_axis(self) -> np.ndarray:
        """(n_dof, 3): unit joint axis of each DoF column, in its joint frame."""
        out = np.empty_like(self.axis)
        out[self.dof] = self.axis
        return _frozen(out)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def build_tree(model: pin.Model, q_index: np.ndarray, marker_frames: Sequence[int],
               marker_links: Sequence[str], joint_names: Sequence[str],
               root_link: str) -> KinematicTree:
    """Build the :class:`KinematicTree` of a Pinocchio model.

    Parameters
    ----------
    model : pinocchio.Model
        Built from a URDF whose revolute joints are all 1-DoF (checked by the caller).
    q_index : ndarray (n_dof,) int
        Configuration index of each DoF column.
    marker_frames : sequence of int
        Pinocchio frame of each marker.
    marker_links : sequence of str
        Link carrying each marker.
    joint_names : sequence of str
        Every URDF joint (revolute and fixed) in file order.
    root_link : str
        The URDF's root link.
    """
    n = model.njoints - 1
    data = model.createData()
    pin.computeJointJacobians(model, data, pin.neutral(model))
    parent = np.array([model.parents[i] - 1 for i in range(1, n + 1)], int)
    placement = np.array([model.jointPlacements[i].homogeneous for i in range(1, n + 1)])
    axis = np.zeros((n, 3))
    for i in range(1, n + 1):
        J = pin.getJointJacobian(model, data, i, pin.LOCAL)
        axis[i - 1] = J[3:, model.joints[i].idx_v]
    dof_of_q = {int(qi): d for d, qi in enumerate(q_index)}
    dof = np.array([dof_of_q[model.joints[i].idx_q] for i in range(1, n + 1)], int)
    mj = np.array([model.frames[f].parentJoint - 1 for f in marker_frames], int)
    mo = np.array([model.frames[f].placement.translation for f in marker_frames]).reshape(-1, 3)

    links = [root_link]
    jp, jc, origin, jdof = [], [], [], []
    for name in joint_names:
        if model.existJointName(name):
            jid = model.getJointId(name)
            fid = model.getFrameId(name, pin.FrameType.JOINT)
            place = model.jointPlacements[jid]
            jdof.append(dof_of_q[model.joints[jid].idx_q])
        else:
            fid = model.getFrameId(name, pin.FrameType.FIXED_JOINT)
            place = model.frames[fid].placement
            jdof.append(-1)
        parent_body = model.frames[model.frames[fid].parentFrame]
        child = next(f for f in model.frames
                     if f.type == pin.FrameType.BODY and f.parentFrame == fid)
        # both placements are expressed in the frame of the parent link's joint
        origin.append((parent_body.placement.inverse() * place).homogeneous)
        jp.append(parent_body.name)
        jc.append(child.name)
        links.append(child.name)
    index = {k: i for i, k in enumerate(links)}
    return KinematicTree(
        parent, placement, axis, dof, mj, mo, tuple(links), tuple(joint_names),
        np.array([index[k] for k in jp], int), np.array([index[k] for k in jc], int),
        np.array(origin).reshape(-1, 4, 4), np.array(jdof, int),
        np.array([index[k] for k in marker_links], int))
