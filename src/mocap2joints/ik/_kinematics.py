"""Compiled kinematics of the IK kernel: forward kinematics, sparse Jacobian, normal equations.

Joint ``j`` rotates by ``q_j`` about ``axis_j`` (joint frame):
``T_j = T_parent(j) @ placement_j @ Rot(axis_j, q_j)``; the position Jacobian of a
marker ``y`` downstream of ``j`` is ``a_j x (y - o_j)`` with ``a_j`` the world axis
and ``o_j`` the joint origin.  The palm correction ``C`` (``Rc``, ``tc``) maps the
model palm frame to the frame the markers are given in; its twist ``xi = (v, omega)``
has the Jacobian columns ``[I3, -[y]_x]`` at a point ``y``.

Functions take the bundles of :mod:`mocap2joints.ik._bundles` (tree, markers,
workspace); :func:`workspace` allocates the scratch arrays of one solve.  Each has a
twin ``*_arrays`` on the arrays themselves, for the LM loop, which unpacks its bundles
once: extracting arrays from a bundle inside the loop costs reference counting on
every call (a third of the kernel's speed).  The array twins that inline the small
helpers (:func:`fk_joints`, :func:`marker_at`, :func:`sq_residual`; the last two are
shared with the per-chain solver, which builds its chains' frames from cached cosines)
are compiled without numba's reference counting (``_nrt=False``: they
allocate nothing), so inlining binds no reference-counted names.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mocap2joints.ik._bundles import KWork

__all__ = ["acceptable", "workspace", "fk", "fk_arrays", "fk_joints", "markers", "markers_arrays",
           "marker_at", "sq_residual", "cost", "column",
           "dense_jacobian", "dense_jacobian_arrays", "normal", "normal_arrays", "eye", "exp_left",
           "joint_frame", "joint_frame_cs", "sincos_step", "write_solved"]


@njit(cache=True)
def workspace(tree, mk):
    """Scratch arrays (:class:`~mocap2joints.ik._bundles.KWork`) for ``tree`` and ``mk``."""
    nj = tree.jparent.shape[0]
    n = tree.vparent.shape[0]
    M = mk.mjoint.shape[0]
    return KWork(np.zeros((nj + 1, 3, 3)), np.zeros((nj + 1, 3)), np.zeros((nj, 3)),
                 np.zeros((M, 3)), np.zeros((mk.chain.shape[1], 3)), np.zeros((n, n)),
                 np.zeros(n), np.zeros((n, n)), np.zeros(n), np.zeros(n), np.zeros(n, np.bool_),
                 np.zeros(n), np.zeros(nj), np.eye(3), np.zeros(3), np.zeros((2, 3, 3)),
                 np.zeros(n, np.bool_), np.zeros(n, np.bool_), np.zeros(nj), np.eye(3),
                 np.zeros(3), np.zeros(nj), np.eye(3), np.zeros(3))


@njit(cache=True, inline="always")
def joint_frame(j, p, qj, Rp, tp, ax, Rw, ow, aw):
    """Frame of joint ``j`` at angle ``qj`` from its parent's frame ``p`` (world axis too).

    Writes ``Rw[j]``, ``ow[j]``, ``aw[j]`` (the whole-tree FK and the split solvers call
    it or :func:`joint_frame_cs`, inlined by numba; the per-chain solver's joints hung
    on the root, whose parent frame is the identity, skip the parent product in
    ``_chain._root_joint_frame``).
    """
    joint_frame_cs(j, p, np.cos(qj), np.sin(qj), Rp, tp, ax, Rw, ow, aw)


@njit(cache=True, inline="always")
def sincos_step(c, s, d):
    """``(cos(q + d), sin(q + d))`` from ``c = cos q``, ``s = sin q``: no libm call for |d| <= 0.05.

    The Taylor series of ``cos d`` and ``sin d`` to the ninth power leave an error below
    ``0.05^10 / 10! ~ 3e-20`` there, far under the double's rounding; larger steps call
    ``cos`` and ``sin`` of ``q + d`` through the angle-addition formulas all the same.
    """
    if abs(d) <= 0.05:
        d2 = d * d
        cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 * (1.0 / 40320.0))))
        sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0
                                                                   - d2 * (1.0 / 362880.0)))))
    else:
        cd = np.cos(d)
        sd = np.sin(d)
    return c * cd - s * sd, s * cd + c * sd


@njit(cache=True, inline="always")
def joint_frame_cs(j, p, c, s, Rp, tp, ax, Rw, ow, aw):
    """:func:`joint_frame` given ``c = cos(qj)``, ``s = sin(qj)``."""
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
def fk(q, Rc, tc, tree, ws):
    """Joint frames in the marker frame: ws.Rw/ow (nj+1) (slot nj = root ``C``), world axes."""
    fk_arrays(q, Rc, tc, tree.jparent, tree.Rp, tree.tp, tree.ax, ws.Rw, ws.ow, ws.aw)


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def fk_arrays(q, Rc, tc, jparent, Rp, tp, ax, Rw, ow, aw):
    """:func:`fk` on the arrays (called only through it)."""
    nj = q.shape[0]
    for a in range(3):
        ow[nj, a] = tc[a]
        for b in range(3):
            Rw[nj, a, b] = Rc[a, b]
    fk_joints(0, nj, q, jparent, Rp, tp, ax, Rw, ow, aw)


@njit(cache=True, inline="always")
def fk_joints(j0, j1, q, jparent, Rp, tp, ax, Rw, ow, aw):
    """Frames of joints ``j0 .. j1 - 1`` at the angles ``q`` (their parents' frames first).

    A joint without a parent hangs from the root, slot ``nj`` of ``Rw`` / ``ow``.
    """
    nj = jparent.shape[0]
    for j in range(j0, j1):
        p = jparent[j]
        if p < 0:
            p = nj
        joint_frame(j, p, q[j], Rp, tp, ax, Rw, ow, aw)


@njit(cache=True)
def markers(ws, mk):
    """Marker positions ws.Y (M, 3) from the joint frames."""
    markers_arrays(ws.Rw, ws.ow, mk.mjoint, mk.moff, ws.Y)


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def markers_arrays(Rw, ow, mjoint, moff, Y):
    """:func:`markers` on the arrays (called only through it)."""
    nj = Rw.shape[0] - 1
    for k in range(mjoint.shape[0]):
        j = mjoint[k]
        if j < 0:
            j = nj
        marker_at(k, j, Rw, ow, moff, Y)


@njit(cache=True, inline="always")
def marker_at(k, j, Rw, ow, moff, Y):
    """Position ``Y[k] = Rw[j] @ moff[k] + ow[j]`` of marker ``k`` carried by frame ``j``."""
    for a in range(3):
        Y[k, a] = (Rw[j, a, 0] * moff[k, 0] + Rw[j, a, 1] * moff[k, 1]
                   + Rw[j, a, 2] * moff[k, 2] + ow[j, a])


@njit(cache=True, inline="always")
def sq_residual(k, Y, meas):
    """Squared distance ``||Y_k - m_k||^2`` of marker ``k`` to its measurement."""
    d0 = Y[k, 0] - meas[k, 0]
    d1 = Y[k, 1] - meas[k, 1]
    d2 = Y[k, 2] - meas[k, 2]
    return d0 * d0 + d1 * d1 + d2 * d2


@njit(cache=True, inline="always")
def write_solved(t, q, meas, Ya, out):
    """Frame ``t`` of the outputs ``out`` (KOut), all but the root correction.

    Angles ``q``, every variable determined, residuals [m] of the markers ``Ya`` at the
    solution.
    """
    for j in range(q.shape[0]):
        out.Q[t, j] = q[j]
    for v in range(out.det.shape[1]):
        out.det[t, v] = True
    for k in range(Ya.shape[0]):
        out.resid[t, k] = np.sqrt(sq_residual(k, Ya, meas))


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def cost(Y, meas, w):
    """0.5 * sum_k w_k ||Y_k - m_k||^2 (markers with w_k = 0 are skipped)."""
    F = 0.0
    for k in range(Y.shape[0]):
        if w[k] > 0.0:
            F += w[k] * sq_residual(k, Y, meas)
    return 0.5 * F


@njit(cache=True, inline="always")
def joint_column(j, y0, y1, y2, ow, aw):
    """Jacobian column (3 floats) of revolute joint j at the point (y0, y1, y2).

    ``aw[j] x (y - ow[j])``: the joint's world axis crossed with the lever arm from
    its world origin [m / rad].
    """
    e0, e1, e2 = y0 - ow[j, 0], y1 - ow[j, 1], y2 - ow[j, 2]
    return (aw[j, 1] * e2 - aw[j, 2] * e1, aw[j, 2] * e0 - aw[j, 0] * e2,
            aw[j, 0] * e1 - aw[j, 1] * e0)


@njit(cache=True, inline="always")
def column(v, r0, y0, y1, y2, ow, aw):
    """Jacobian column (3 floats) of variable v at the marker position (y0, y1, y2)."""
    if v >= r0:
        return joint_column(v - r0, y0, y1, y2, ow, aw)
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
def dense_jacobian(ws, mk, r0, J):
    """Dense (3M, nv) Jacobian (tests and diagnostics only)."""
    dense_jacobian_arrays(ws.Y, ws.ow, ws.aw, mk.chain, mk.chain_len, r0, J)


@njit(cache=True)
def dense_jacobian_arrays(Y, ow, aw, chain, chain_len, r0, J):
    """:func:`dense_jacobian` on the arrays."""
    for k in range(Y.shape[0]):
        for a in range(chain_len[k]):
            v = chain[k, a]
            c0, c1, c2 = column(v, r0, Y[k, 0], Y[k, 1], Y[k, 2], ow, aw)
            J[3 * k, v] = c0
            J[3 * k + 1, v] = c1
            J[3 * k + 2, v] = c2


@njit(cache=True)
def normal(meas, w, tree, mk, ws):
    """Gauss-Newton system: H = J^T W J (lower, tree pattern), g = J^T W r (gradient of F)."""
    normal_arrays(ws.Y, meas, w, ws.ow, ws.aw, mk.chain, mk.chain_len, tree.r0, tree.vparent, ws.Jc,
            ws.H, ws.g)


@njit(cache=True)
def normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g):
    """:func:`normal` on the arrays (called only through it)."""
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
            c0, c1, c2 = column(chain[k, a], r0, y0, y1, y2, ow, aw)
            Jc[a, 0] = c0
            Jc[a, 1] = c1
            Jc[a, 2] = c2
        for a in range(c):
            va = chain[k, a]
            ja0, ja1, ja2 = Jc[a, 0], Jc[a, 1], Jc[a, 2]
            g[va] += wk * (ja0 * r0_ + ja1 * r1_ + ja2 * r2_)
            for b in range(a, c):
                H[va, chain[k, b]] += wk * (ja0 * Jc[b, 0] + ja1 * Jc[b, 1] + ja2 * Jc[b, 2])


@njit(cache=True)
def eye(R):
    """R <- I3."""
    for a in range(3):
        for b in range(3):
            R[a, b] = 1.0 if a == b else 0.0


@njit(cache=True, inline="always")
def exp_left(xi, Rc, tc, Rout, tout, S):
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


@njit(cache=True, inline="always")
def acceptable(Y, meas, w, max_rms, max_marker):
    """RMS residual <= max_rms and every marker residual <= max_marker [m] (used markers).

    False when no marker is used (``w > 0`` nowhere).
    """
    ssum = 0.0
    dmax = 0.0
    used = 0
    for k in range(Y.shape[0]):
        if w[k] > 0.0:
            e = 0.0
            for a in range(3):
                e += (Y[k, a] - meas[k, a]) ** 2
            ssum += e
            dmax = max(dmax, e)
            used += 1
    return used > 0 and np.sqrt(ssum / used) <= max_rms and np.sqrt(dmax) <= max_marker
