"""Packing of a :class:`~mocap2joints.kinematics.tree.KinematicTree` into the kernel's arrays.

:func:`pack_tree` renumbers the moving joints topologically, builds the tree over the
solver variables (with a free root: the six twist variables first) and the chain of
variables moving each marker; :class:`PackedTree` holds the result (immutable) and
hands the kernel its :class:`~mocap2joints.ik._bundles.KTree` and
:class:`~mocap2joints.ik._bundles.KMarkers` bundles.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from mocap2joints.ik import _kinematics as _kin
from mocap2joints.ik._bundles import KMarkers, KSplit, KTree

__all__ = ["PackedTree", "pack_tree"]


@dataclass(frozen=True, eq=False)
class PackedTree:
    """Flat arrays of a kinematic tree in topological joint order (see module docstring).

    Attributes
    ----------
    jparent : ndarray (nj,) int
        Parent joint (-1: root), ``jparent[j] < j``.
    Rp, tp : ndarray (nj, 3, 3), (nj, 3)
        Joint placement in its parent at zero angle.
    ax : ndarray (nj, 3)
        Unit joint axis in the joint frame.
    dof_of_joint : ndarray (nj,) int
        Model DoF column of each (renumbered) joint.
    mjoint, moff : ndarray (M,) int, (M, 3)
        Joint carrying each marker (-1: root) and the marker offset in it [m].
    r0 : int
        Number of root variables (6 with a free root, else 0).
    vparent : ndarray (nv,) int
        Parent of each solver variable (-1: none).
    chain, chain_len : ndarray (M, depth) int, (M,) int
        Variables moving each marker, deepest first.
    lo, hi : ndarray (nv,)
        Variable bounds (+-inf for the root twist).
    """

    jparent: np.ndarray
    Rp: np.ndarray
    tp: np.ndarray
    ax: np.ndarray
    dof_of_joint: np.ndarray
    mjoint: np.ndarray
    moff: np.ndarray
    r0: int
    vparent: np.ndarray
    chain: np.ndarray
    chain_len: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def kernel_tree(self) -> KTree:
        """The kernel's :class:`KTree` bundle."""
        return KTree(self.jparent, self.Rp, self.tp, self.ax, self.r0, self.vparent, self.lo,
                     self.hi)

    @property
    def kernel_markers(self) -> KMarkers:
        """The kernel's :class:`KMarkers` bundle."""
        return KMarkers(self.mjoint, self.moff, self.chain, self.chain_len)

    @property
    def n_joints(self) -> int:
        """Number of joints nj."""
        return len(self.jparent)

    @property
    def n_vars(self) -> int:
        """Number of solver variables nv = r0 + nj."""
        return self.r0 + len(self.jparent)

    @cached_property
    def split(self) -> KSplit:
        """The kernel's :class:`KSplit`: the child subtrees of the root (the fingers).

        Joints are in depth-first order, so every subtree is a contiguous joint range
        starting at a joint whose parent is the root.  With the root pose given, the
        cost is a sum over the chains (markers on the root add a constant), so the
        normal matrix of the joints is block-diagonal by chain; with a free root it is
        an arrowhead (the palm coupled to every chain, chains not to each other).
        """
        nj = self.n_joints
        cj = np.array([int(j) for j in np.flatnonzero(self.jparent < 0)] + [nj], np.int64)
        groups = [np.flatnonzero((self.mjoint >= a) & (self.mjoint < b))
                  for a, b in zip(cj[:-1], cj[1:], strict=True)]
        cm = np.concatenate([[0], np.cumsum([len(g) for g in groups])]).astype(np.int64)
        cmidx = (np.concatenate(groups) if groups else np.zeros(0)).astype(np.int64)
        depth = int(np.diff(cj).max()) if len(cj) > 1 else 1
        return KSplit(nj > 0, cj, cm, cmidx, depth)

    def to_joint(self, q_dof: np.ndarray) -> np.ndarray:
        """Angles (..., n_dof) in model DoF order -> (..., nj) in packed joint order."""
        return np.ascontiguousarray(np.asarray(q_dof, float)[..., self.dof_of_joint])

    def to_dof(self, q_joint: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_joint`."""
        out = np.empty_like(q_joint)
        out[..., self.dof_of_joint] = q_joint
        return out

    def marker_positions(self, q_dof, Rc=None, tc=None) -> np.ndarray:
        """Kernel forward kinematics: markers (M, 3) [m], predicted as ``C @ p(q)``."""
        return self._kinematics(q_dof, Rc, tc)[0].Y.copy()

    def jacobian(self, q_dof, Rc=None, tc=None) -> np.ndarray:
        """Kernel Jacobian (3M, nv): root twist columns first, then joints in DoF order."""
        ws, mk = self._kinematics(q_dof, Rc, tc)
        J = np.zeros((3 * len(self.mjoint), self.n_vars))
        _kin.dense_jacobian(ws, mk, self.r0, J)
        out = J.copy()
        out[:, self.r0 + self.dof_of_joint] = J[:, self.r0:]
        return out

    def _kinematics(self, q_dof, Rc, tc):
        """Workspace holding the kernel FK at ``q_dof`` (and the marker bundle)."""
        Rc = np.eye(3) if Rc is None else np.ascontiguousarray(Rc, float)
        tc = np.zeros(3) if tc is None else np.ascontiguousarray(tc, float)
        tree, mk = self.kernel_tree, self.kernel_markers
        ws = _kin.workspace(tree, mk)
        _kin.fk(self.to_joint(q_dof), Rc, tc, tree, ws)
        _kin.markers(ws, mk)
        return ws, mk


def pack_tree(tree, lower: np.ndarray, upper: np.ndarray, *, free_root: bool) -> PackedTree:
    """Pack a :class:`~mocap2joints.kinematics.model.KinematicTree` for the kernel.

    Parameters
    ----------
    tree : KinematicTree
        Moving joints in any order with a valid parent array (a forest rooted at -1).
    lower, upper : ndarray (n_dof,)
        Joint limits [rad] in model DoF order.
    free_root : bool
        Add the six root-twist variables.
    """
    parent = np.asarray(tree.parent, int)
    nj = len(parent)
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parent):
        children.setdefault(int(p), []).append(j)
    order: list[int] = []
    stack = list(reversed(children.get(-1, [])))
    while stack:  # depth first: parents before children, subtrees contiguous
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children.get(j, [])))
    if len(order) != nj:
        raise ValueError("kinematic tree parent array has a cycle or a dangling parent")
    new = np.empty(nj, int)
    new[order] = np.arange(nj)
    jparent = np.array([new[parent[j]] if parent[j] >= 0 else -1 for j in order], np.int64)
    pl = np.asarray(tree.placement, float)[order]
    ax = np.asarray(tree.axis, float)[order]
    norms = np.linalg.norm(ax, axis=1)
    if np.any(norms < 1e-9):
        raise ValueError("kinematic tree has a joint with a zero axis")
    ax = ax / norms[:, None]
    dof = np.asarray(tree.dof, np.int64)[order]
    mj = np.asarray(tree.marker_joint, int)
    mjoint = np.array([new[j] if j >= 0 else -1 for j in mj], np.int64)
    r0 = 6 if free_root else 0
    nv = r0 + nj
    vparent = np.empty(nv, np.int64)
    for v in range(r0):
        vparent[v] = v - 1
    for j in range(nj):
        vparent[r0 + j] = r0 + jparent[j] if jparent[j] >= 0 else r0 - 1
    chains = []
    for k in range(len(mjoint)):
        v = r0 + mjoint[k] if mjoint[k] >= 0 else r0 - 1
        c = []
        while v >= 0:
            c.append(v)
            v = vparent[v]
        chains.append(c)
    depth = max([len(c) for c in chains] + [1])
    chain = np.full((len(mjoint), depth), -1, np.int64)
    for k, c in enumerate(chains):
        chain[k, :len(c)] = c
    lo = np.concatenate([np.full(r0, -np.inf), np.asarray(lower, float)[dof]])
    hi = np.concatenate([np.full(r0, np.inf), np.asarray(upper, float)[dof]])
    return PackedTree(jparent, np.ascontiguousarray(pl[:, :3, :3]),
                      np.ascontiguousarray(pl[:, :3, 3]), np.ascontiguousarray(ax), dof,
                      mjoint, np.array(tree.marker_offset, float, order="C"),
                      r0, vparent, chain, np.array([len(c) for c in chains], np.int64), lo, hi)

