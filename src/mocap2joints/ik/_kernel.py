"""Compiled (numba) inner loop of the inverse kinematics: FK, sparse Jacobian, bounded LM.

Everything here works on flat arrays packed from :attr:`HandModel.tree` by
:func:`pack_tree`; nothing calls Pinocchio.  Conventions:

* Joints are renumbered in a topological order (``jparent[j] < j``).
* Solver variables ``v``: with a free root the first six are the twist
  ``xi = (v, omega)`` of the palm correction (translation [m], rotation [rad]),
  then ``r0 + j`` is joint ``j``; with a fixed root ``r0 = 0``.  ``vparent`` is a
  tree over the variables (root twist = a chain of six), so the normal matrix has
  branch-induced sparsity: ``H[a, b] != 0`` only when ``a`` and ``b`` lie on one
  root-to-leaf path.  It is stored in the lower triangle (``H[desc, anc]``) and
  factorised without fill-in by Featherstone's LTL algorithm (RBDA, sec. 6.5).
* The palm correction ``C`` (3x3 ``Rc``, 3 ``tc``) maps the model palm frame to the
  frame the markers are given in; markers are predicted as ``C @ p_k(q)``.  It is
  updated by a *left* perturbation ``C <- exp(xi^) C``; the Jacobian columns of
  ``xi`` at a point ``y`` are ``[I3, -[y]_x]``.

Joint ``j`` rotates by ``q_j`` about ``axis_j`` (joint frame):
``T_j = T_parent(j) @ placement_j @ Rot(axis_j, q_j)``; the position Jacobian of a
marker ``y`` downstream of ``j`` is ``a_j x (y - o_j)`` with ``a_j`` the world axis
and ``o_j`` the joint origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["PackedTree", "pack_tree", "solve_batch"]

RANK_TOL = 1e-8        # eigenvalue of the unit-diagonal normal matrix below this: null direction
NULL_ROW_TOL = 1e-6    # squared share of a DoF in the null space above this: undetermined
DIAG_TOL = 1e-12       # diagonal of J^T W J below this times the largest: undetermined
LAMBDA_MAX = 1e12      # damping this large without a descent step: stationary (stop)
BOUND_EPS = 1e-12      # a joint this close to a bound [rad] is on it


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
    def n_joints(self) -> int:
        """Number of joints nj."""
        return len(self.jparent)

    @property
    def n_vars(self) -> int:
        """Number of solver variables nv = r0 + nj."""
        return self.r0 + len(self.jparent)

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
        Rc = np.eye(3) if Rc is None else np.ascontiguousarray(Rc, float)
        tc = np.zeros(3) if tc is None else np.ascontiguousarray(tc, float)
        nj = self.n_joints
        Rw = np.zeros((nj + 1, 3, 3))
        ow = np.zeros((nj + 1, 3))
        aw = np.zeros((nj, 3))
        Y = np.zeros((len(self.mjoint), 3))
        _fk(self.to_joint(q_dof), Rc, tc, self.jparent, self.Rp, self.tp, self.ax, Rw, ow, aw)
        _markers(Rw, ow, self.mjoint, self.moff, Y)
        return Y

    def jacobian(self, q_dof, Rc=None, tc=None) -> np.ndarray:
        """Kernel Jacobian (3M, nv): root twist columns first, then joints in DoF order."""
        Rc = np.eye(3) if Rc is None else np.ascontiguousarray(Rc, float)
        tc = np.zeros(3) if tc is None else np.ascontiguousarray(tc, float)
        nj, M = self.n_joints, len(self.mjoint)
        Rw = np.zeros((nj + 1, 3, 3))
        ow = np.zeros((nj + 1, 3))
        aw = np.zeros((nj, 3))
        Y = np.zeros((M, 3))
        _fk(self.to_joint(q_dof), Rc, tc, self.jparent, self.Rp, self.tp, self.ax, Rw, ow, aw)
        _markers(Rw, ow, self.mjoint, self.moff, Y)
        J = np.zeros((3 * M, self.n_vars))
        _dense_jacobian(Y, ow, aw, self.chain, self.chain_len, self.r0, J)
        out = J.copy()
        out[:, self.r0 + self.dof_of_joint] = J[:, self.r0:]
        return out


def pack_tree(tree, lower: np.ndarray, upper: np.ndarray, *, free_root: bool) -> PackedTree:
    """Pack a :class:`~mocap2joints.kinematics.model.KinematicTree` for the kernel.

    Parameters
    ----------
    tree : KinematicTree
        Joints in any order with a valid parent array (a forest rooted at -1).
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
                      mjoint, np.ascontiguousarray(np.asarray(tree.marker_offset, float)),
                      r0, vparent, chain, np.array([len(c) for c in chains], np.int64), lo, hi)


# ---------------------------------------------------------------- kinematics
@njit(cache=True)
def _fk(q, Rc, tc, jparent, Rp, tp, ax, Rw, ow, aw):
    """Joint frames in the marker frame: Rw/ow (nj+1) (slot nj = root ``C``), world axes."""
    nj = q.shape[0]
    for a in range(3):
        ow[nj, a] = tc[a]
        for b in range(3):
            Rw[nj, a, b] = Rc[a, b]
    for j in range(nj):
        p = jparent[j]
        if p < 0:
            p = nj
        # M = R_parent @ Rp_j ; o_j = R_parent @ tp_j + o_parent
        m00 = Rw[p, 0, 0] * Rp[j, 0, 0] + Rw[p, 0, 1] * Rp[j, 1, 0] + Rw[p, 0, 2] * Rp[j, 2, 0]
        m01 = Rw[p, 0, 0] * Rp[j, 0, 1] + Rw[p, 0, 1] * Rp[j, 1, 1] + Rw[p, 0, 2] * Rp[j, 2, 1]
        m02 = Rw[p, 0, 0] * Rp[j, 0, 2] + Rw[p, 0, 1] * Rp[j, 1, 2] + Rw[p, 0, 2] * Rp[j, 2, 2]
        m10 = Rw[p, 1, 0] * Rp[j, 0, 0] + Rw[p, 1, 1] * Rp[j, 1, 0] + Rw[p, 1, 2] * Rp[j, 2, 0]
        m11 = Rw[p, 1, 0] * Rp[j, 0, 1] + Rw[p, 1, 1] * Rp[j, 1, 1] + Rw[p, 1, 2] * Rp[j, 2, 1]
        m12 = Rw[p, 1, 0] * Rp[j, 0, 2] + Rw[p, 1, 1] * Rp[j, 1, 2] + Rw[p, 1, 2] * Rp[j, 2, 2]
        m20 = Rw[p, 2, 0] * Rp[j, 0, 0] + Rw[p, 2, 1] * Rp[j, 1, 0] + Rw[p, 2, 2] * Rp[j, 2, 0]
        m21 = Rw[p, 2, 0] * Rp[j, 0, 1] + Rw[p, 2, 1] * Rp[j, 1, 1] + Rw[p, 2, 2] * Rp[j, 2, 1]
        m22 = Rw[p, 2, 0] * Rp[j, 0, 2] + Rw[p, 2, 1] * Rp[j, 1, 2] + Rw[p, 2, 2] * Rp[j, 2, 2]
        for a in range(3):
            ow[j, a] = (Rw[p, a, 0] * tp[j, 0] + Rw[p, a, 1] * tp[j, 1] + Rw[p, a, 2] * tp[j, 2]
                        + ow[p, a])
        x, y, z = ax[j, 0], ax[j, 1], ax[j, 2]
        w0 = m00 * x + m01 * y + m02 * z
        w1 = m10 * x + m11 * y + m12 * z
        w2 = m20 * x + m21 * y + m22 * z
        aw[j, 0] = w0
        aw[j, 1] = w1
        aw[j, 2] = w2
        c = np.cos(q[j])
        s = np.sin(q[j])
        v = 1.0 - c
        # R_j = M Rot(a, q) = c M + s (rows m_i x a) + (1 - c) (M a) a^T
        Rw[j, 0, 0] = c * m00 + s * (m01 * z - m02 * y) + v * w0 * x
        Rw[j, 0, 1] = c * m01 + s * (m02 * x - m00 * z) + v * w0 * y
        Rw[j, 0, 2] = c * m02 + s * (m00 * y - m01 * x) + v * w0 * z
        Rw[j, 1, 0] = c * m10 + s * (m11 * z - m12 * y) + v * w1 * x
        Rw[j, 1, 1] = c * m11 + s * (m12 * x - m10 * z) + v * w1 * y
        Rw[j, 1, 2] = c * m12 + s * (m10 * y - m11 * x) + v * w1 * z
        Rw[j, 2, 0] = c * m20 + s * (m21 * z - m22 * y) + v * w2 * x
        Rw[j, 2, 1] = c * m21 + s * (m22 * x - m20 * z) + v * w2 * y
        Rw[j, 2, 2] = c * m22 + s * (m20 * y - m21 * x) + v * w2 * z


@njit(cache=True)
def _markers(Rw, ow, mjoint, moff, Y):
    """Marker positions Y (M, 3) from the joint frames."""
    nj = Rw.shape[0] - 1
    for k in range(mjoint.shape[0]):
        j = mjoint[k]
        if j < 0:
            j = nj
        for a in range(3):
            Y[k, a] = (Rw[j, a, 0] * moff[k, 0] + Rw[j, a, 1] * moff[k, 1]
                       + Rw[j, a, 2] * moff[k, 2] + ow[j, a])


@njit(cache=True)
def _cost(Y, meas, w):
    """0.5 * sum_k w_k ||Y_k - m_k||^2 (markers with w_k = 0 are skipped)."""
    F = 0.0
    for k in range(Y.shape[0]):
        if w[k] > 0.0:
            d0 = Y[k, 0] - meas[k, 0]
            d1 = Y[k, 1] - meas[k, 1]
            d2 = Y[k, 2] - meas[k, 2]
            F += w[k] * (d0 * d0 + d1 * d1 + d2 * d2)
    return 0.5 * F


@njit(cache=True, inline="always")
def _column(v, r0, y0, y1, y2, ow, aw):
    """Jacobian column (3 floats) of variable v at the marker position (y0, y1, y2)."""
    if v >= r0:
        j = v - r0
        d0 = y0 - ow[j, 0]
        d1 = y1 - ow[j, 1]
        d2 = y2 - ow[j, 2]
        return (aw[j, 1] * d2 - aw[j, 2] * d1, aw[j, 2] * d0 - aw[j, 0] * d2,
                aw[j, 0] * d1 - aw[j, 1] * d0)
    if v == 0:
        return 1.0, 0.0, 0.0
    if v == 1:
        return 0.0, 1.0, 0.0
    if v == 2:
        return 0.0, 0.0, 1.0
    if v == 3:  # e_i x y
        return 0.0, -y2, y1
    if v == 4:
        return y2, 0.0, -y0
    return -y1, y0, 0.0


@njit(cache=True)
def _dense_jacobian(Y, ow, aw, chain, chain_len, r0, J):
    """Dense (3M, nv) Jacobian (tests and diagnostics only)."""
    for k in range(Y.shape[0]):
        for a in range(chain_len[k]):
            v = chain[k, a]
            c0, c1, c2 = _column(v, r0, Y[k, 0], Y[k, 1], Y[k, 2], ow, aw)
            J[3 * k, v] = c0
            J[3 * k + 1, v] = c1
            J[3 * k + 2, v] = c2


@njit(cache=True)
def _normal(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g):
    """Gauss-Newton system: H = J^T W J (lower, tree pattern), g = J^T W r (gradient of F)."""
    nv = vparent.shape[0]
    for v in range(nv):
        g[v] = 0.0
        u = v
        while u >= 0:
            H[v, u] = 0.0
            u = vparent[u]
    for k in range(Y.shape[0]):
        wk = w[k]
        c = chain_len[k]
        if wk <= 0.0 or c == 0:
            continue
        r0_ = Y[k, 0] - meas[k, 0]
        r1_ = Y[k, 1] - meas[k, 1]
        r2_ = Y[k, 2] - meas[k, 2]
        y0, y1, y2 = Y[k, 0], Y[k, 1], Y[k, 2]
        for a in range(c):
            c0, c1, c2 = _column(chain[k, a], r0, y0, y1, y2, ow, aw)
            Jc[a, 0] = c0
            Jc[a, 1] = c1
            Jc[a, 2] = c2
        for a in range(c):
            va = chain[k, a]
            ja0, ja1, ja2 = Jc[a, 0], Jc[a, 1], Jc[a, 2]
            g[va] += wk * (ja0 * r0_ + ja1 * r1_ + ja2 * r2_)
            for b in range(a, c):
                H[va, chain[k, b]] += wk * (ja0 * Jc[b, 0] + ja1 * Jc[b, 1] + ja2 * Jc[b, 2])


# ------------------------------------------------------- sparse Cholesky (LTL)
@njit(cache=True)
def _ltl(A, vparent):
    """In-place A = L^T L (L lower, tree pattern, no fill-in).  False if not SPD.

    The strict lower triangle receives L; the diagonal receives ``1 / L_kk``.
    """
    n = vparent.shape[0]
    for k in range(n - 1, -1, -1):
        d = A[k, k]
        if not d > 0.0:
            return False
        inv = 1.0 / np.sqrt(d)
        A[k, k] = inv  # the reciprocal of L's diagonal is stored
        i = vparent[k]
        while i >= 0:
            A[k, i] *= inv
            i = vparent[i]
        i = vparent[k]
        while i >= 0:
            aki = A[k, i]
            j = i
            while j >= 0:
                A[i, j] -= aki * A[k, j]
                j = vparent[j]
            i = vparent[i]
    return True


@njit(cache=True)
def _ltl_solve(A, vparent, b):
    """Solve (L^T L) x = b in place after :func:`_ltl`."""
    n = vparent.shape[0]
    for i in range(n - 1, -1, -1):
        b[i] *= A[i, i]
        j = vparent[i]
        while j >= 0:
            b[j] -= A[i, j] * b[i]
            j = vparent[j]
    for i in range(n):
        j = vparent[i]
        while j >= 0:
            b[i] -= A[i, j] * b[j]
            j = vparent[j]
        b[i] *= A[i, i]


@njit(cache=True)
def _sym_mv(H, vparent, x, out):
    """Product ``out = H x``, H symmetric with its tree pattern in the lower triangle."""
    n = vparent.shape[0]
    for k in range(n):
        out[k] = H[k, k] * x[k]
    for k in range(n):
        i = vparent[k]
        while i >= 0:
            out[k] += H[k, i] * x[i]
            out[i] += H[k, i] * x[k]
            i = vparent[i]


# ------------------------------------------------------------ determination
@njit(cache=True)
def _undetermined(H, vparent, fixed, A, full_check):
    """Flag in ``fixed`` the variables the data cannot determine; return how many.

    A variable with a ~zero diagonal of J^T W J is undetermined.  Otherwise the
    unit-diagonal normal matrix is factorised; when ``full_check`` is set or a pivot
    is tiny, its null space (eigenvalues < RANK_TOL) is computed and every variable
    with a share > NULL_ROW_TOL in it is flagged.
    """
    n = vparent.shape[0]
    dmax = 0.0
    for v in range(n):
        dmax = max(dmax, H[v, v])
    count = 0
    for v in range(n):
        fixed[v] = not H[v, v] > DIAG_TOL * dmax
        if fixed[v]:
            count += 1
    if count == n:
        return count
    # unit-diagonal (correlation) matrix, flagged variables -> identity
    for k in range(n):
        A[k, k] = 1.0
        i = vparent[k]
        while i >= 0:
            if fixed[k] or fixed[i]:
                A[k, i] = 0.0
            else:
                A[k, i] = H[k, i] / np.sqrt(H[k, k] * H[i, i])
            i = vparent[i]
    need = full_check
    if not need:
        if _ltl(A, vparent):
            for k in range(n):
                if A[k, k] * A[k, k] * RANK_TOL > 1.0:  # pivot^2 < RANK_TOL
                    need = True
        else:
            need = True
    if not need:
        return count
    C = np.zeros((n, n))
    for k in range(n):
        C[k, k] = 1.0
        i = vparent[k]
        while i >= 0:
            if not (fixed[k] or fixed[i]):
                c = H[k, i] / np.sqrt(H[k, k] * H[i, i])
                C[k, i] = c
                C[i, k] = c
            i = vparent[i]
    vals, vecs = np.linalg.eigh(C)
    for v in range(n):
        if fixed[v]:
            continue
        share = 0.0
        for e in range(n):
            if vals[e] < RANK_TOL:
                share += vecs[v, e] * vecs[v, e]
        if share > NULL_ROW_TOL:
            fixed[v] = True
            count += 1
    return count


# ---------------------------------------------------------------- LM pieces
@njit(cache=True)
def _step(q, H, g, lam, fixed, lo, hi, r0, vparent, act, delta, A, rhs, tmp):
    """Box-constrained damped Gauss-Newton step (active set, clamp and re-solve).

    Variables on a bound whose gradient points outwards are held (delta = 0).  The
    damped system ``(H + lam diag(H)) delta = -g`` is solved for the others; any
    variable whose step would leave its box is moved exactly onto the bound, held,
    and the rest re-solved with that move accounted for, until the step is feasible.
    Returns False when the damped matrix is not positive definite.
    """
    n = vparent.shape[0]
    dmax = 0.0
    for v in range(n):
        dmax = max(dmax, H[v, v])
    floor = 1e-12 * dmax if dmax > 0.0 else 1e-30
    for v in range(n):
        delta[v] = 0.0
        act[v] = fixed[v]
        if v >= r0 and not fixed[v]:
            j = v - r0
            if q[j] - lo[v] <= BOUND_EPS and g[v] > 0.0:
                act[v] = True
            elif hi[v] - q[j] <= BOUND_EPS and g[v] < 0.0:
                act[v] = True
    moved = False
    for _round in range(n + 1):
        # rhs = -g - H[:, held] delta[held]  (only clamped variables have delta != 0)
        if moved:
            for v in range(n):
                if not act[v]:
                    delta[v] = 0.0
            _sym_mv(H, vparent, delta, tmp)
            for v in range(n):
                rhs[v] = 0.0 if act[v] else -g[v] - tmp[v]
        else:
            for v in range(n):
                rhs[v] = 0.0 if act[v] else -g[v]
        for k in range(n):
            if act[k]:
                A[k, k] = 1.0
            else:
                A[k, k] = H[k, k] + lam * max(H[k, k], floor)
            i = vparent[k]
            while i >= 0:
                A[k, i] = 0.0 if (act[k] or act[i]) else H[k, i]
                i = vparent[i]
        if not _ltl(A, vparent):
            return False
        _ltl_solve(A, vparent, rhs)
        new = False
        for v in range(n):
            if act[v]:
                continue
            d = rhs[v]
            if v >= r0:
                j = v - r0
                if q[j] + d > hi[v]:
                    d = hi[v] - q[j]
                    act[v] = True
                    new = True
                elif q[j] + d < lo[v]:
                    d = lo[v] - q[j]
                    act[v] = True
                    new = True
            delta[v] = d
        if not new:
            break
        moved = True
    return True


@njit(cache=True)
def _eye(R):
    """R <- I3."""
    for a in range(3):
        for b in range(3):
            R[a, b] = 1.0 if a == b else 0.0


@njit(cache=True)
def _exp_left(xi, Rc, tc, Rout, tout, S):
    """(Rout, tout) = exp(xi^) (Rc, tc), xi = (v, omega); S (2, 3, 3) scratch."""
    wx, wy, wz = xi[3], xi[4], xi[5]
    th2 = wx * wx + wy * wy + wz * wz
    th = np.sqrt(th2)
    if th < 1e-6:
        A = 1.0 - th2 / 6.0
        B = 0.5 - th2 / 24.0
        Cc = 1.0 / 6.0 - th2 / 120.0
    else:
        A = np.sin(th) / th
        B = (1.0 - np.cos(th)) / th2
        Cc = (th - np.sin(th)) / (th2 * th)
    # R = I + A [w] + B [w]^2,  V = I + B [w] + Cc [w]^2,  [w]^2 = w w^T - th2 I
    w = (wx, wy, wz)
    W = ((0.0, -wz, wy), (wz, 0.0, -wx), (-wy, wx, 0.0))
    R = S[0]
    V = S[1]
    for a in range(3):
        for b in range(3):
            w2 = w[a] * w[b] - (th2 if a == b else 0.0)
            e = 1.0 if a == b else 0.0
            R[a, b] = e + A * W[a][b] + B * w2
            V[a, b] = e + B * W[a][b] + Cc * w2
    for a in range(3):
        tout[a] = (R[a, 0] * tc[0] + R[a, 1] * tc[1] + R[a, 2] * tc[2]
                   + V[a, 0] * xi[0] + V[a, 1] * xi[1] + V[a, 2] * xi[2])
        for b in range(3):
            Rout[a, b] = R[a, 0] * Rc[0, b] + R[a, 1] * Rc[1, b] + R[a, 2] * Rc[2, b]


@njit(cache=True)
def _lm(q, Rc, tc, meas, w, fixed, jparent, Rp, tp, ax, mjoint, moff, r0, vparent, chain,
        chain_len, lo, hi, max_iter, tol_step, tol_cost, damping, ws_R, ws_o, ws_a, Y, Jc,
        H, g, A, rhs, tmp, act, delta, qt, Rt, tt, S, hcost, hq, hacc, fresh):
    """Bounded LM on one frame from (q, Rc, tc), updated in place.

    Returns (cost, iterations, converged).  The workspace (ws_*, Y) holds the kinematics
    at the returned point.  ``fresh``: the workspace and (H, g) already hold the
    kinematics and normal equations at the start point.  When ``hcost`` has room,
    trial costs, trial joint angles and acceptance flags are recorded (entry 0 = start).
    """
    nj = q.shape[0]
    n = vparent.shape[0]
    rec = hcost.shape[0] > 0
    if not fresh:
        _fk(q, Rc, tc, jparent, Rp, tp, ax, ws_R, ws_o, ws_a)
        _markers(ws_R, ws_o, mjoint, moff, Y)
    F = _cost(Y, meas, w)
    if rec:
        hcost[0] = F
        hq[0, :] = q
        hacc[0] = 1
    if not fresh:
        _normal(Y, meas, w, ws_o, ws_a, chain, chain_len, r0, vparent, Jc, H, g)
    lam = damping
    nu = 2.0
    it = 0
    converged = False
    stale = False
    ftiny = 1e-30
    if F <= ftiny:
        return F, it, True
    while it < max_iter:
        if not _step(q, H, g, lam, fixed, lo, hi, r0, vparent, act, delta, A, rhs, tmp):
            lam = max(lam * nu, 1e-3)
            nu *= 2.0
            if lam > LAMBDA_MAX:
                break
            continue
        dmax = 0.0
        for v in range(n):
            dmax = max(dmax, abs(delta[v]))
        # predicted decrease of the undamped model
        _sym_mv(H, vparent, delta, tmp)
        pred = 0.0
        for v in range(n):
            pred -= delta[v] * (g[v] + 0.5 * tmp[v])
        if dmax <= tol_step or 0.0 < pred <= tol_cost * F:
            converged = True  # the step, or the gain it promises, is negligible
            break
        if not pred > 0.0:  # no model decrease (a clamped move): damp harder
            lam = max(lam * nu, 1e-3)
            nu *= 2.0
            if lam > LAMBDA_MAX:
                converged = True
                break
            continue
        for j in range(nj):
            v = r0 + j
            x = q[j] + delta[v]
            if act[v] and delta[v] != 0.0:  # clamped onto a bound: exactly there
                x = hi[v] if delta[v] > 0.0 else lo[v]
            qt[j] = min(max(x, lo[v]), hi[v])
        if r0 > 0:
            _exp_left(delta, Rc, tc, Rt, tt, S)
        else:
            Rt[:, :] = Rc
            tt[:] = tc
        _fk(qt, Rt, tt, jparent, Rp, tp, ax, ws_R, ws_o, ws_a)
        _markers(ws_R, ws_o, mjoint, moff, Y)
        Ft = _cost(Y, meas, w)
        it += 1
        accept = Ft < F
        if rec and it < hcost.shape[0]:
            hcost[it] = Ft
            hq[it, :] = qt
            hacc[it] = 1 if accept else 0
        if accept:
            rho = (F - Ft) / pred if pred > 0.0 else 0.0
            t = 2.0 * rho - 1.0
            lam *= max(1.0 / 3.0, 1.0 - t * t * t)
            nu = 2.0
            dF = F - Ft
            Fold = F
            F = Ft
            q[:] = qt
            Rc[:, :] = Rt
            tc[:] = tt
            stale = False
            if F <= ftiny or dF <= tol_cost * Fold:
                converged = True
                break
            _normal(Y, meas, w, ws_o, ws_a, chain, chain_len, r0, vparent, Jc, H, g)
        else:
            stale = True
            lam = max(lam * nu, 1e-3 if lam == 0.0 else 0.0)
            nu *= 2.0
            if lam > LAMBDA_MAX:
                converged = True  # no descent from here at any step length: stationary
                break
    if stale:
        _fk(q, Rc, tc, jparent, Rp, tp, ax, ws_R, ws_o, ws_a)
        _markers(ws_R, ws_o, mjoint, moff, Y)
    return F, it, converged


@njit(cache=True)
def solve_batch(meas_all, w_all, valid, partial, q_warm, starts, jparent, Rp, tp, ax, mjoint, moff,
                r0, vparent, chain, chain_len, lo, hi, max_iter, tol_step, tol_cost, damping,
                restarts, max_rms, max_marker, Q, C, resid, iters, conv, det, hcost, hq, hacc):
    """Solve every frame; warm start from the previous frame, cold restarts if needed.

    Parameters
    ----------
    meas_all : (T, M, 3) markers (zeros where missing) [m]
    w_all : (T, M) weights (0 where missing)
    valid : (T, M) bool, marker measured (residual reported even when its weight is 0)
    partial : (T,) bool, some marker of the set missing in that frame (full rank check)
    q_warm : (nj,) first warm start (packed joint order) [rad], updated
    starts : (S, nj) cold-restart poses
    max_rms : float, converged frames must have an RMS residual <= this [m]
    max_marker : float, ... and every marker residual <= this [m] (else: restart)
    Q : (T, nj) out, internal solution (warm value for undetermined joints)
    C : (T, 3, 4) out, root correction [R | t]
    resid : (T, M) out, marker residual norms [m] (NaN where missing)
    iters, conv, det : (T,), (T,), (T, nv) out
    hcost, hq, hacc : debug trace of frame 0's first attempt (empty arrays: off)
    """
    T, M, _ = meas_all.shape
    nj = q_warm.shape[0]
    n = vparent.shape[0]
    depth = chain.shape[1]
    ws_R = np.zeros((nj + 1, 3, 3))
    ws_o = np.zeros((nj + 1, 3))
    ws_a = np.zeros((nj, 3))
    Y = np.zeros((M, 3))
    Jc = np.zeros((depth, 3))
    H = np.zeros((n, n))
    g = np.zeros(n)
    A = np.zeros((n, n))
    rhs = np.zeros(n)
    tmp = np.zeros(n)
    delta = np.zeros(n)
    act = np.zeros(n, np.bool_)
    fixed = np.zeros(n, np.bool_)
    fixed2 = np.zeros(n, np.bool_)
    q = np.zeros(nj)
    qt = np.zeros(nj)
    qbest = np.zeros(nj)
    Rc = np.eye(3)
    tc = np.zeros(3)
    Rt = np.eye(3)
    tt = np.zeros(3)
    S = np.zeros((2, 3, 3))
    Rbest = np.eye(3)
    tbest = np.zeros(3)
    empty_c = np.zeros(0)
    empty_q = np.zeros((0, nj))
    empty_a = np.zeros(0, np.int8)
    for t in range(T):
        meas = meas_all[t]
        w = w_all[t]
        nmeas = 0
        for k in range(M):
            if w[k] > 0.0:
                nmeas += 1
        iters[t] = 0
        conv[t] = False
        for v in range(n):
            det[t, v] = False
        for k in range(M):
            resid[t, k] = np.nan
        if nmeas == 0:
            Q[t, :] = q_warm
            C[t, :, :] = np.nan
            continue
        # determination at the warm start
        q[:] = q_warm
        _eye(Rc)
        tc[:] = 0.0
        _fk(q, Rc, tc, jparent, Rp, tp, ax, ws_R, ws_o, ws_a)
        _markers(ws_R, ws_o, mjoint, moff, Y)
        _normal(Y, meas, w, ws_o, ws_a, chain, chain_len, r0, vparent, Jc, H, g)
        nfix = _undetermined(H, vparent, fixed, A, False)
        if nfix < n:
            best = np.inf
            best_conv = False
            total = 0
            n_att = 1 + min(restarts, starts.shape[0])
            for att in range(n_att):
                if att == 0:
                    q[:] = q_warm
                else:
                    for j in range(nj):
                        q[j] = q_warm[j] if fixed[r0 + j] else starts[att - 1, j]
                _eye(Rc)
                tc[:] = 0.0
                if t == 0 and att == 0:
                    h_c, h_q, h_a = hcost, hq, hacc
                else:
                    h_c, h_q, h_a = empty_c, empty_q, empty_a
                F, it, ok = _lm(q, Rc, tc, meas, w, fixed, jparent, Rp, tp, ax, mjoint, moff,
                                r0, vparent, chain, chain_len, lo, hi, max_iter, tol_step,
                                tol_cost, damping, ws_R, ws_o, ws_a, Y, Jc, H, g, A, rhs, tmp,
                                act, delta, qt, Rt, tt, S, h_c, h_q, h_a, att == 0)
                total += it
                ssum = 0.0
                dmax = 0.0
                wsum = 0
                for k in range(M):
                    if w[k] > 0.0:
                        d = 0.0
                        for a in range(3):
                            d += (Y[k, a] - meas[k, a]) ** 2
                        ssum += d
                        dmax = max(dmax, d)
                        wsum += 1
                ok = ok and np.sqrt(ssum / wsum) <= max_rms and np.sqrt(dmax) <= max_marker
                if (ok and not best_conv) or (ok == best_conv and F < best):
                    best = F
                    best_conv = ok
                    qbest[:] = q
                    Rbest[:, :] = Rc
                    tbest[:] = tc
                if ok:
                    break
            if att > 0:  # the workspace holds the last attempt, not necessarily the best
                q[:] = qbest
                Rc[:, :] = Rbest
                tc[:] = tbest
                _fk(q, Rc, tc, jparent, Rp, tp, ax, ws_R, ws_o, ws_a)
                _markers(ws_R, ws_o, mjoint, moff, Y)
            if partial[t]:  # re-check at the solution
                _normal(Y, meas, w, ws_o, ws_a, chain, chain_len, r0, vparent, Jc, H, g)
                _undetermined(H, vparent, fixed2, A, True)
                for v in range(n):
                    fixed[v] = fixed[v] or fixed2[v]
            iters[t] = total
            conv[t] = best_conv
            q_warm[:] = q
        for v in range(n):
            det[t, v] = not fixed[v]
        Q[t, :] = q
        for a in range(3):
            C[t, a, 3] = tc[a]
            for b in range(3):
                C[t, a, b] = Rc[a, b]
        for k in range(M):
            if valid[t, k]:
                d = 0.0
                for a in range(3):
                    d += (Y[k, a] - meas[k, a]) ** 2
                resid[t, k] = np.sqrt(d)
