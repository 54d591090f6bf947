"""Marker kinematics as a function of the model's geometry: the view calibration fits.

:class:`ParametricView` is derived from a model's
:class:`~mocap2joints.kinematics.tree.KinematicTree` (its joint table and ancestor
masks); it neither parses nor writes URDF itself (the calibrated URDF is written by
:func:`mocap2joints.kinematics.urdf.with_joint_translations`).

Parameters ``theta = [q (n_dof), L (n_len), b (n_base), c (n_coef)]``:

* ``q`` — joint angles [rad], model DoF order;
* ``L`` — for every joint (revolute or fixed) whose parent is not the root link and
  whose origin translation ``t_j`` is not zero: ``L_j = |t_j|`` [m], the length of the
  parent segment (the direction ``u_j = t_j / L_j`` is kept);
* ``b`` — the origin translation [m] (root frame, ``x y z``) of every joint attached
  to the root link (the chain bases); a change moves the joint's subtree rigidly;
* ``c`` — free marker-offset coordinates [m] in a per-link basis ``(u, v1, v2)``:
  ``u`` along the bone (the link's single child translation; for a terminal link the
  incoming translation; else ``x``).  With ``tie_along`` the along-bone coordinate of
  a marker on a link with a bone length is tied to it, ``a = f L`` (nominal fraction
  ``f``), and only the two perpendicular coordinates are parameters.

Marker positions are in the root (palm) frame; the angles act through the model's
Pinocchio forward kinematics, lengths and bases as the rigid translations they are.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from mocap2joints.kinematics.urdf import with_joint_translations

__all__ = ["ParametricView", "EPS_LEN"]

EPS_LEN = 1e-9  #: [m] a joint origin translation shorter than this is zero


def _basis(u: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns ``u, v1, v2``), ``v1`` from the axis least aligned with u."""
    u = u / np.linalg.norm(u)
    a = np.eye(3)[int(np.argmin(np.abs(u) + 1e-9 * np.arange(3)))]
    v1 = a - (a @ u) * u
    v1 /= np.linalg.norm(v1)
    return np.column_stack([u, v1, np.cross(u, v1)])


def axis_label(b: np.ndarray, d: int) -> str:
    """Name of basis direction ``b`` (``x``, ``-y``, ...; else along / perp1 / perp2)."""
    k = int(np.argmax(np.abs(b)))
    if abs(b[k]) > 1 - 1e-9:
        return ("-" if b[k] < 0 else "") + "xyz"[k]
    return ("along", "perp1", "perp2")[d]


class ParametricView:
    """Parameterised marker kinematics of a :class:`~mocap2joints.kinematics.model.HandModel`.

    Parameters
    ----------
    model : HandModel
        The model (not modified).
    tie_along : bool
        Tie along-bone marker coordinates to the bone length (see the module docstring).

    Attributes
    ----------
    n, nL, nB, nC : int
        Numbers of angles, lengths, base coordinates and free marker coordinates.
    c0 : int
        Index of the first marker coordinate in ``theta``.
    len_joint, base_joint : list of str
        Joints whose translation is a length / a base (URDF file order).
    """

    def __init__(self, model, *, tie_along: bool):
        self.model = model
        tree = model.tree
        root = 0
        self.links = list(tree.links)
        origin = tree.joint_origin
        trans = origin[:, :3, 3]
        norm = np.linalg.norm(trans, axis=1)
        names = tree.joint_names
        # lengths
        is_len = (tree.joint_parent != root) & (norm > EPS_LEN)
        len_idx = np.flatnonzero(is_len)
        self.len_joint = [names[i] for i in len_idx]
        self.len_parent = [int(tree.joint_parent[i]) for i in len_idx]
        self.len_segment = [self.links[p] for p in self.len_parent]
        self.len_u = (trans[len_idx] / norm[len_idx, None]).reshape(-1, 3)
        self.L0 = np.array([float(norm[i]) for i in len_idx], float)
        # bases: translations of the joints attached to the root link
        base_idx = np.flatnonzero(tree.joint_parent == root)
        self.base_joint = [names[i] for i in base_idx]
        self.B0 = trans[base_idx].reshape(-1, 3).copy()
        self.A_link_base = tree.chain_joint[:, None] == base_idx[None, :]
        self.A_link_len = tree.link_joints[:, len_idx]
        # angles
        self.dof_child = tree.joint_child[tree.dof_joint]
        ax = tree.dof_axis
        self.dof_axis = ax / np.linalg.norm(ax, axis=1, keepdims=True)
        # chains: the first joint below the root starts a chain (named by its child link)
        self.link_chain: dict[str, str | None] = {
            k: (self.links[tree.joint_child[c]] if c >= 0 else None)
            for k, c in zip(self.links, tree.chain_joint, strict=True)}
        self.dof_chain = [self.link_chain[self.links[c]] for c in self.dof_child]
        # markers
        self.m_link = tree.marker_link
        self.A_m_dof = tree.link_joints[self.m_link][:, tree.dof_joint]
        self.A_m_len = self.A_link_len[self.m_link]
        self.A_m_base = self.A_link_base[self.m_link]
        self._marker_basis(model.markerset, tree, is_len, tie_along)
        self.n, self.nL, self.nC = model.n_dof, len(self.len_joint), len(self.coef_index)
        self.nB = 3 * len(self.base_joint)
        self.c0 = self.n + self.nL + self.nB  # first marker-coordinate index

    def _marker_basis(self, ms, tree, is_len: np.ndarray, tie_along: bool) -> None:
        """Per-marker basis, nominal coordinates, along-bone ties and free coordinates."""
        trans = tree.joint_origin[:, :3, 3]
        moves = np.linalg.norm(trans, axis=1) > EPS_LEN
        len_of = np.cumsum(is_len) - 1  # joint index -> length index (where is_len)
        M = len(ms.markers)
        palm = set(ms.palm)
        self.basis = np.zeros((M, 3, 3))
        self.coef0 = np.zeros((M, 3))
        self.tie = np.full(M, -1, int)
        self.frac = np.zeros(M)
        self.coef_index: list[tuple[int, int]] = []  # free coordinates (marker, axis)
        self.coef_label: list[str] = []
        for m, spec in enumerate(ms.markers):
            link = int(tree.marker_link[m])
            kids = np.flatnonzero((tree.joint_parent == link) & moves)
            tie = -1
            if link == 0:
                u = np.array([1.0, 0, 0])
            elif len(kids) == 1 and is_len[kids[0]]:
                t = trans[kids[0]]
                u = t / np.linalg.norm(t)
                tie = int(len_of[kids[0]]) if tie_along else -1
            else:
                inc = tree.joint_origin[tree.incoming[link]]
                t = inc[:3, :3].T @ inc[:3, 3]
                u = t / np.linalg.norm(t) if np.linalg.norm(t) > EPS_LEN else np.array([1.0, 0, 0])
            B = _basis(u)
            self.basis[m] = B
            c = B.T @ np.asarray(spec.offset, float)
            self.coef0[m] = c
            if spec.name in palm:
                continue
            if tie >= 0:
                self.tie[m] = tie
                self.frac[m] = c[0] / self.L0[tie]
            for d in range(3):
                if d == 0 and tie >= 0:
                    continue
                self.coef_index.append((m, d))
                self.coef_label.append(f"{spec.name}.{axis_label(B[:, d], d)}")

    @property
    def size(self) -> int:
        """Number of parameters."""
        return self.c0 + self.nC

    def nominal(self, q: np.ndarray | None = None) -> np.ndarray:
        """Nominal parameter vector (angles ``q``, default the model's neutral pose)."""
        q = self.model.neutral() if q is None else q
        c = np.array([self.coef0[m, d] for m, d in self.coef_index])
        return np.concatenate([q, self.L0, self.B0.ravel(), c])

    def lengths(self, theta: np.ndarray) -> np.ndarray:
        """Lengths (n_len,) [m] of ``theta``."""
        return theta[self.n:self.n + self.nL]

    def bases(self, theta: np.ndarray) -> np.ndarray:
        """Base translations (n_root_joints, 3) [m] of ``theta``, root frame."""
        return theta[self.n + self.nL:self.c0].reshape(-1, 3)

    def offsets(self, theta: np.ndarray) -> np.ndarray:
        """Marker offsets (M, 3) [m] in their link frames."""
        L = theta[self.n:self.n + self.nL]
        C = self.coef0.copy()
        for (m, d), v in zip(self.coef_index, theta[self.c0:], strict=True):
            C[m, d] = v
        tied = self.tie >= 0
        C[tied, 0] = self.frac[tied] * L[self.tie[tied]]
        return np.einsum("mij,mj->mi", self.basis, C)

    def evaluate(self, theta: np.ndarray, *, jac: bool = False):
        """Marker positions (M, 3) [m] in the palm frame; with ``jac`` also (3M, size).

        One frame, through the model's Pinocchio forward kinematics (the reference of
        :meth:`evaluate_many`, which computes the same for many frames at once).
        """
        T = self.model.link_transforms(theta[:self.n])
        Tl = np.stack([T[k] for k in self.links])[None]
        out = self._markers(theta[self.n:], Tl[..., :3, :3], Tl[..., :3, 3], jac)
        return (out[0][0], out[1][0]) if jac else out[0][0]

    def evaluate_many(self, Q: np.ndarray, rest: np.ndarray, *, jac: bool = False):
        """Markers of many frames sharing the geometry: vectorised :meth:`evaluate`.

        Parameters
        ----------
        Q : ndarray (F, n_dof)
            Angles [rad] of each frame.
        rest : ndarray (size - n_dof,)
            The non-angle part of ``theta`` (lengths, bases, marker coordinates).
        jac : bool
            Also return the Jacobians.

        Returns
        -------
        P : ndarray (F, M, 3)
            Marker positions [m] in the palm frame.
        J : ndarray (F, 3M, size), only with ``jac``
            ``dP/dtheta`` of each frame.
        """
        R, o = self.link_frames(Q)
        P, J = self._markers(np.asarray(rest, float), R, o, jac)
        return (P, J) if jac else P

    @cached_property
    def _masks(self) -> tuple[np.ndarray, ...]:
        """Ancestor masks as floats: marker-DoF, marker-length, marker-base, link-length, link-base."""
        return tuple(a.astype(float) for a in (self.A_m_dof, self.A_m_len, self.A_m_base,
                                               self.A_link_len, self.A_link_base))

    @cached_property
    def _fk_plan(self):
        """Joints in topological order with their parent / child links, origins and DoFs."""
        tree = self.model.tree
        order: list[int] = []
        todo = list(range(len(tree.joint_names)))
        done = {0}
        while todo:  # parents before children (the file order need not be topological)
            ready = [i for i in todo if int(tree.joint_parent[i]) in done]
            if not ready:  # pragma: no cover - the URDF check rejects cycles and forests
                raise ValueError("kinematic tree has a cycle")
            for i in ready:
                order.append(i)
                done.add(int(tree.joint_child[i]))
            todo = [i for i in todo if i not in ready]
        dof = tree.joint_dof
        axis = np.zeros((len(tree.joint_names), 3))
        axis[dof >= 0] = self.dof_axis[dof[dof >= 0]]
        return order, tree.joint_parent, tree.joint_child, tree.joint_origin, dof, axis

    def link_frames(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Link rotations (F, n_links, 3, 3) and origins (F, n_links, 3) [m], root frame.

        Forward kinematics of the joint table for angles ``Q`` (F, n_dof) [rad]: a
        child link's frame is its parent's, times the joint origin, times the rotation
        about the joint axis (Rodrigues); the root link is the identity.
        """
        Q = np.atleast_2d(np.asarray(Q, float))
        F = len(Q)
        order, jpar, jchild, origin, dof, axis = self._fk_plan
        R = np.zeros((F, len(self.links), 3, 3))
        o = np.zeros((F, len(self.links), 3))
        R[:, 0] = np.eye(3)
        for i in order:
            p, c = int(jpar[i]), int(jchild[i])
            Rp = R[:, p]
            o[:, c] = o[:, p] + Rp @ origin[i, :3, 3]
            Ro = Rp @ origin[i, :3, :3]
            if dof[i] >= 0:
                a = axis[i]
                K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                th = Q[:, dof[i]]
                rot = (np.eye(3) + np.sin(th)[:, None, None] * K
                       + (1 - np.cos(th))[:, None, None] * (K @ K))
                Ro = Ro @ rot
            R[:, c] = Ro
        return R, o

    def _markers(self, rest: np.ndarray, R: np.ndarray, o: np.ndarray, jac: bool):
        """Markers (F, M, 3) and, with ``jac``, ``dP/dtheta`` (F, 3M, size) from link frames."""
        n, nL = self.n, self.nL
        theta0 = np.concatenate([np.zeros(n), rest])
        L = rest[:nL]
        o = o.copy()
        F = len(R)
        step = (np.einsum("flij,lj->fli", R[:, self.len_parent], self.len_u) if nL
                else np.zeros((F, 0, 3)))
        o += np.einsum("kl,flj->fkj", self._masks[3], step * (L - self.L0)[:, None])
        R0 = R[:, 0]  # root link: a base translation moves its subtree by R0 db
        db = (self.bases(theta0) - self.B0)
        o += np.einsum("kb,fja,ba->fkj", self._masks[4], R0, db)
        local = self.offsets(theta0)
        Rm = R[:, self.m_link]
        P = o[:, self.m_link] + np.einsum("fmij,mj->fmi", Rm, local)
        if not jac:
            return P, None
        return P, self._jacobian(R, o, P, step)

    def _jacobian(self, R, o, P, step) -> np.ndarray:
        """Jacobians dP/dtheta (F, 3M, size) from the link frames of :meth:`_markers`."""
        n, nL = self.n, self.nL
        F, M = P.shape[:2]
        Rm = R[:, self.m_link]
        R0 = R[:, 0]
        J = np.zeros((F, M, 3, self.size))
        w = np.einsum("fdij,dj->fdi", R[:, self.dof_child], self.dof_axis)  # (F, n, 3)
        arm = P[:, :, None, :] - o[:, None, self.dof_child]  # (F, M, n, 3)
        mask = self._masks[0][None]  # (1, M, n): the DoF moves the marker
        for i, (j, k) in enumerate(((1, 2), (2, 0), (0, 1))):  # (w x arm)_i
            J[:, :, i, :n] = mask * (w[:, None, :, j] * arm[..., k] - w[:, None, :, k] * arm[..., j])
        if nL:
            J[:, :, :, n:n + nL] = np.einsum("mk,fki->fmik", self._masks[1], step)
        for mt in np.flatnonzero(self.tie >= 0):
            J[:, mt, :, n + self.tie[mt]] += self.frac[mt] * (Rm[:, mt] @ self.basis[mt, :, 0])
        nb = len(self.base_joint)
        if nb:
            Jb = np.einsum("mb,fia->fmiba", self._masks[2], R0)
            J[:, :, :, n + nL:n + nL + 3 * nb] = Jb.reshape(F, M, 3, 3 * nb)
        if self.nC:
            mc = np.array([m for m, _ in self.coef_index], int)
            dc = np.array([d for _, d in self.coef_index], int)
            cols = np.einsum("fcij,cj->fci", Rm[:, mc], self.basis[mc, :, dc])  # (F, nC, 3)
            J[:, mc, :, self.c0 + np.arange(self.nC)] = cols.transpose(1, 0, 2)
        return J.reshape(F, 3 * M, -1)

    def urdf_text(self, L: np.ndarray, bases: np.ndarray | None = None) -> str:
        """The model's URDF with translations ``u_j L_j`` and ``bases``.

        Parameters
        ----------
        L : ndarray (n_len,)
            Segment lengths [m].
        bases : ndarray (n_root_joints, 3), optional
            Origin translations [m] of the root-attached joints (root frame); default
            the model's.
        """
        moved = {j: self.len_u[k] * L[k] for k, j in enumerate(self.len_joint)}
        if bases is not None:
            moved.update({j: np.asarray(bases[b], float) for b, j in enumerate(self.base_joint)})
        return with_joint_translations(self.model.urdf_text, moved, source=self.model.source)
