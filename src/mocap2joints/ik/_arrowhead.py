"""Block-arrowhead linear algebra of the joint-palm IK (:mod:`mocap2joints.ik._palm`).

With a free root the solver's variables are the palm twist ``xi`` (6: translation [m],
rotation [rad]) and the 15 joint angles [rad].  A marker moves with the palm and with
the joints of its own chain only (a finger: the child subtree of the root, 2-4 joints),
so the normal matrix ``H = J^T W J`` has the *arrowhead* pattern

    H = [[Hpp, Hp1, Hp2, ...],
         [H1p, H11,  0,  ...],
         [H2p,  0,  H22, ...],
         ...]

a dense 6x6 palm block ``Hpp``, one small dense block ``Hcc`` per chain and the
couplings ``Hpc`` (6 x n_c) of the palm with each chain; two chains are never coupled.
The damped system ``(H + lam diag(H)) delta = b`` (``b = (bp, b1, b2, ...)``) is
solved by the Schur complement on the six palm DoFs:

    S = App - sum_c Hpc Acc^-1 Hcp,   S dp = bp - sum_c Hpc Acc^-1 bc,
    dc = Acc^-1 (bc - Hcp dp)

(``App``, ``Acc`` the damped diagonal blocks): one 2-4 joint factorisation per chain
and a 6x6 one at the end, instead of a 21x21 one.

Storage (all arrays belong to the caller, nothing is allocated here): ``H`` (nj, nj)
holds the chains' blocks (both triangles; entries across chains are never read),
``Hpj`` (6, nj) the couplings, ``Hpp`` (6, 6) the palm block; chain ``c`` is joints
``cj[c] .. cj[c+1] - 1``.  Vectors are ordered palm first: ``x[0:6]`` the twist,
``x[6 + j]`` joint ``j``.  Joints held on a bound (``act``) are dropped from the system
(identity row, no coupling).

Factorisations are ``A = U D U^T`` (``U`` unit upper) eliminating the *last*
variable first: the order of the tree factorisation of :mod:`mocap2joints.ik._linalg`
(chains' joints first, then the palm), so the pivots that decide whether every
variable is determined are the same ones as the whole tree's.  The factorisation of
:func:`eliminate_chains` (``A``, ``Z[0:6]``, ``S``) can be reused by
:func:`solve_factored` for another right-hand side.

:func:`arrow_normal` forms the blocks from the markers.  The palm columns of the
Jacobian at a marker ``y`` are ``[I3, -[y]x]``, so ``Hpp`` comes from the weighted
moments ``sum w``, ``sum w y``, ``sum w y y^T`` and the couplings from ``sum w J_j``
and ``sum w y x J_j``, instead of pairs of columns.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mocap2joints.ik._kinematics import joint_column

__all__ = ["add_chain_block", "arrow_gradient", "arrow_mv", "arrow_normal", "back_substitute",
           "eliminate_chains", "solve_factored"]


# ------------------------------------------------------------ factorisation and solves
@njit(cache=True, inline="always")
def _udu(A, o, n, dg):
    """In place ``A[o:o+n, o:o+n] = U D U^T``, the last variable eliminated first.

    Parameters
    ----------
    A : (N, N) ndarray
        Reads the block's lower triangle; ``U`` goes to its strict upper triangle, ``D``
        to its diagonal.
    o, n : int
        The block's first row and size.
    dg : (N,) ndarray
        ``dg[o:o+n]`` receives the diagonal the block started from.

    Returns
    -------
    float
        The smallest pivot over its starting diagonal entry, i.e. the smallest pivot of
        the unit-diagonal matrix (<= 0: not positive definite; the factorisation stops).
    """
    for k in range(n):
        dg[o + k] = A[o + k, o + k]
    rmin = np.inf
    for k in range(n - 1, -1, -1):
        kk = o + k
        d = A[kk, kk]
        if not d > 0.0:
            return min(rmin, d)
        rmin = min(rmin, d / dg[kk])
        for i in range(k):
            A[o + i, kk] = A[kk, o + i] / d
        for i in range(k):
            u = A[o + i, kk] * d
            for j in range(i + 1):
                A[o + i, o + j] -= u * A[o + j, kk]
    return rmin


@njit(cache=True, inline="always")
def _u_solve(A, o, n, B, r0, r1):
    """``B[r, o:o+n] <- U^-1 B[r, o:o+n]`` for ``r0 <= r < r1``.

    Parameters
    ----------
    A : (N, N) ndarray
        The factorisation of :func:`_udu` (block ``o``, ``n``).
    o, n : int
        The block's first row and size.
    B : (R, N) ndarray
        Rows ``r0 .. r1 - 1`` are solved in place.
    r0, r1 : int
        The rows.
    """
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            u = A[o + i, o + k]
            for r in range(r0, r1):
                B[r, o + i] -= u * B[r, o + k]


@njit(cache=True, inline="always")
def _ut_solve(A, o, n, B, r):
    """``B[r, o:o+n] <- U^-T B[r, o:o+n]`` (no row view is made).

    Parameters
    ----------
    A, o, n, B
        As in :func:`_u_solve`.
    r : int
        The one row of ``B`` solved in place.
    """
    for i in range(n):
        s = B[r, o + i]
        for k in range(i):
            s -= A[o + k, o + i] * B[r, o + k]
        B[r, o + i] = s


@njit(cache=True, inline="always")
def arrow_mv(H, Hpj, Hpp, cj, x, out):
    """``out = H x`` for the arrowhead matrix (palm first, then the joints).

    Parameters
    ----------
    H, Hpj, Hpp, cj
        The arrowhead blocks (nj, nj), (6, nj), (6, 6) and the chains (C+1,).
    x : (6 + nj,) ndarray
        The vector.
    out : (6 + nj,) ndarray
        Receives ``H x``.
    """
    nj = Hpj.shape[1]
    for a in range(6):
        s = 0.0
        for c in range(6):
            s += Hpp[a, c] * x[c]
        for j in range(nj):
            s += Hpj[a, j] * x[6 + j]
        out[a] = s
    for ch in range(cj.shape[0] - 1):
        for i in range(cj[ch], cj[ch + 1]):
            s = 0.0
            for c in range(6):
                s += Hpj[c, i] * x[c]
            for j in range(cj[ch], cj[ch + 1]):
                s += H[i, j] * x[6 + j]
            out[6 + i] = s


@njit(cache=True, inline="always")
def eliminate_chains(H, Hpj, Hpp, cj, act, lam, floor, rhs, A, Z, S, dg):
    """Damped Schur complement on the palm: ``S`` (factorised) and its right-hand side.

    Per chain ``c`` (damped block ``A_c = U D U^T``): rows ``Z[0:6]`` <- ``U^-1 Hcp``, row
    ``Z[6]`` <- ``U^-1 bc`` (``bc`` the chain's part of ``rhs``), so that ``Hpc A_c^-1 Hcp
    = Z^T D^-1 Z``; then ``S = App - sum_c Hpc A_c^-1 Hcp`` (factorised in place) and
    ``Z[7, :6] = bp - sum_c Hpc A_c^-1 bc``; :func:`back_substitute` finishes the solve.

    Parameters
    ----------
    H, Hpj, Hpp, cj, act
        The arrowhead blocks (nj, nj), (6, nj), (6, 6), the chains (C+1,), held joints.
    lam, floor, rhs
        Damping ``lam max(diag H, floor)`` on the diagonal; the right-hand side ``b``.
    A, Z, S, dg : ndarray
        Receive the chains' factors ``A`` (nj, nj), ``Z`` (8, max(nj, 6)), the factorised
        Schur complement ``S`` (6, 6); ``dg`` (max(nj, 6),) is scratch.

    Returns
    -------
    float
        The smallest pivot of the unit-diagonal matrix (> 0: positive definite).
    """
    nj = Hpj.shape[1]
    for a in range(6):
        Z[7, a] = rhs[a]
        for c in range(a + 1):
            S[a, c] = Hpp[a, c]
        S[a, a] += lam * max(Hpp[a, a], floor)
    rmin = np.inf
    for ch in range(cj.shape[0] - 1):
        j0 = cj[ch]
        n = cj[ch + 1] - j0
        for i in range(j0, j0 + n):
            held = act[i]
            for j in range(j0, i):
                A[i, j] = 0.0 if held or act[j] else H[i, j]
            A[i, i] = 1.0 if held else H[i, i] + lam * max(H[i, i], floor)
            for c in range(6):
                Z[c, i] = 0.0 if held else Hpj[c, i]
            Z[6, i] = 0.0 if held else rhs[6 + i]
        rmin = min(rmin, _udu(A, j0, n, dg))
        if not rmin > 0.0:
            return rmin
        _u_solve(A, j0, n, Z, 0, 7)
    for j in range(nj):
        if act[j]:
            continue
        dinv = 1.0 / A[j, j]
        for a in range(6):
            h = Z[a, j] * dinv
            Z[7, a] -= h * Z[6, j]
            for c in range(a + 1):
                S[a, c] -= h * Z[c, j]
    return min(rmin, _udu(S, 0, 6, dg))


@njit(cache=True, inline="always")
def back_substitute(A, Z, S, cj, act, delta):
    """``delta`` (palm first) from the forward half in ``Z[6]``, ``Z[7, :6]`` (held joints: 0).

    ``dp = S^-1 Z[7, :6]``, then ``dc = U^-T D^-1 (U^-1 bc - U^-1 Hcp dp)`` chain by chain.

    Parameters
    ----------
    A, Z, S
        The factorisation of :func:`eliminate_chains` (``Z[6:8]`` overwritten).
    cj, act
        The chains (C+1,) and the held joints (nj,).
    delta : (6 + nj,) ndarray
        Receives the solution.
    """
    nj = act.shape[0]
    for i in range(5, -1, -1):  # the palm: dp = S^-1 Z[7, :6] (row 7 of Z)
        x = Z[7, i]
        for k in range(i + 1, 6):
            x -= S[i, k] * Z[7, k]
        Z[7, i] = x
    for a in range(6):
        Z[7, a] /= S[a, a]
    _ut_solve(S, 0, 6, Z, 7)
    for a in range(6):
        delta[a] = Z[7, a]
    for j in range(nj):
        x = 0.0
        if not act[j]:
            x = Z[6, j]
            for c in range(6):
                x -= Z[c, j] * Z[7, c]
            x /= A[j, j]
        Z[6, j] = x
    for ch in range(cj.shape[0] - 1):
        _ut_solve(A, cj[ch], cj[ch + 1] - cj[ch], Z, 6)
    for j in range(nj):
        delta[6 + j] = Z[6, j]


@njit(cache=True, inline="always")
def solve_factored(A, Z, S, cj, act, rhs, delta):
    """``delta`` for another ``rhs`` with the factorisation :func:`eliminate_chains` left.

    The forward half of that function without the factorisation (``A``, ``Z[0:6]``,
    ``S`` are read, not changed), then :func:`back_substitute`.

    Parameters
    ----------
    A, Z, S
        The factorisation of :func:`eliminate_chains` (``Z[6:8]`` overwritten).
    cj, act
        The chains (C+1,) and the held joints (nj,) of that factorisation.
    rhs : (6 + nj,) ndarray
        The right-hand side.
    delta : (6 + nj,) ndarray
        Receives the solution.
    """
    nj = act.shape[0]
    for j in range(nj):
        Z[6, j] = 0.0 if act[j] else rhs[6 + j]
    for ch in range(cj.shape[0] - 1):
        _u_solve(A, cj[ch], cj[ch + 1] - cj[ch], Z, 6, 7)
    for a in range(6):
        Z[7, a] = rhs[a]
    for j in range(nj):
        if act[j]:
            continue
        x = Z[6, j] / A[j, j]
        for a in range(6):
            Z[7, a] -= Z[a, j] * x
    back_substitute(A, Z, S, cj, act, delta)


# ------------------------------------------------------------ the normal equations
@njit(cache=True, inline="always")
def _clear_normal(cj, H, Hpj, g, mom):
    """Zero the chains' blocks of ``H``, the couplings ``Hpj``, ``g`` and the moments ``mom``.

    Parameters
    ----------
    cj : (C+1,) int ndarray
        The chains.
    H, Hpj, g, mom : ndarray
        Blocks (nj, nj), (6, nj), gradient (6 + nj,), palm moments (10,).
    """
    for ch in range(cj.shape[0] - 1):
        for j in range(cj[ch], cj[ch + 1]):
            for i in range(cj[ch], cj[ch + 1]):
                H[j, i] = 0.0
            for a in range(6):
                Hpj[a, j] = 0.0
    for v in range(g.shape[0]):
        g[v] = 0.0
    for i in range(10):
        mom[i] = 0.0


@njit(cache=True, inline="always")
def _add_palm(wk, y0, y1, y2, r0, r1, r2, mom, g):
    """Add a marker's share of the palm moments and of the palm's gradient ``g[0:6]``.

    Parameters
    ----------
    wk, y0, y1, y2, r0, r1, r2 : float
        The marker's weight, predicted position ``y`` [m], residual ``r = y - meas`` [m].
    mom : (10,) ndarray
        ``sum w``, ``sum w y`` (3), ``sum w y y^T`` (xx, xy, xz, yy, yz, zz), added to.
    g : (6 + nj,) ndarray
        The gradient, added to: ``J_v = I``, ``J_omega = -[y]x`` give ``g_v += w r``,
        ``g_omega += w y x r``.
    """
    mom[0] += wk
    mom[1] += wk * y0
    mom[2] += wk * y1
    mom[3] += wk * y2
    mom[4] += wk * y0 * y0
    mom[5] += wk * y0 * y1
    mom[6] += wk * y0 * y2
    mom[7] += wk * y1 * y1
    mom[8] += wk * y1 * y2
    mom[9] += wk * y2 * y2
    g[0] += wk * r0
    g[1] += wk * r1
    g[2] += wk * r2
    g[3] += wk * (y1 * r2 - y2 * r1)
    g[4] += wk * (y2 * r0 - y0 * r2)
    g[5] += wk * (y0 * r1 - y1 * r0)


@njit(cache=True, inline="always")
def _add_joint_columns(k, wk, y0, y1, y2, r0, r1, r2, jparent, mjoint, ow, aw, g, Hpj, Jc,
                       idx):
    """Add marker ``k``'s share of the joints' gradient and couplings; its columns to ``Jc``.

    Parameters
    ----------
    k : int
        The marker.
    wk, y0, y1, y2, r0, r1, r2 : float
        Its weight, position [m] and residual [m] (as :func:`_add_palm`).
    jparent, mjoint : int ndarray
        Parent of each joint (nj,) (-1: the root), joint carrying each marker (M,).
    ow, aw : ndarray
        Joint origins (nj+1, 3) [m] and world axes (nj, 3).
    g, Hpj : ndarray
        Gradient (6 + nj,) and couplings (6, nj), added to.
    Jc, idx : ndarray
        Receive the marker's columns ``a_j x (y - o_j)`` (depth, 3) and joints (depth,).

    Returns
    -------
    int
        The number of columns (the joints from the marker's own up to the root).
    """
    nc = 0
    j = mjoint[k]
    while j >= 0:
        c0, c1, c2 = joint_column(j, y0, y1, y2, ow, aw)
        Jc[nc, 0] = c0
        Jc[nc, 1] = c1
        Jc[nc, 2] = c2
        idx[nc] = j
        nc += 1
        g[6 + j] += wk * (c0 * r0 + c1 * r1 + c2 * r2)
        Hpj[0, j] += wk * c0
        Hpj[1, j] += wk * c1
        Hpj[2, j] += wk * c2
        Hpj[3, j] += wk * (y1 * c2 - y2 * c1)
        Hpj[4, j] += wk * (y2 * c0 - y0 * c2)
        Hpj[5, j] += wk * (y0 * c1 - y1 * c0)
        j = jparent[j]
    return nc


@njit(cache=True, inline="always")
def add_chain_block(wk, nc, Jc, idx, H):
    """Add ``wk Jc^T Jc`` (a marker's ``nc`` columns) to its chain's block of ``H``.

    Parameters
    ----------
    wk : float
        The marker's weight.
    nc : int
        Its number of columns.
    Jc, idx : ndarray
        The columns (depth, 3) and their rows of ``H`` (depth,) (:func:`_add_joint_columns`;
        the per-chain solver indexes within its chain).
    H : ndarray
        The joints' normal matrix (both triangles), added to.
    """
    for a in range(nc):
        ja = idx[a]
        for c in range(a, nc):
            h = wk * (Jc[a, 0] * Jc[c, 0] + Jc[a, 1] * Jc[c, 1] + Jc[a, 2] * Jc[c, 2])
            jb = idx[c]
            H[ja, jb] += h
            if jb != ja:
                H[jb, ja] += h


@njit(cache=True, inline="always")
def _palm_block(mom, Hpp):
    """The palm block ``Hpp = [[s0 I, -[s1]x], [[s1]x, tr(S2) I - S2]]`` from the moments.

    Parameters
    ----------
    mom : (10,) ndarray
        ``s0 = sum w``, ``s1 = sum w y``, ``S2 = sum w y y^T`` (see :func:`_add_palm`).
    Hpp : (6, 6) ndarray
        Receives the block (translation first, then rotation).
    """
    s0, s1x, s1y, s1z = mom[0], mom[1], mom[2], mom[3]
    sxx, sxy, sxz, syy, syz, szz = mom[4], mom[5], mom[6], mom[7], mom[8], mom[9]
    tr = sxx + syy + szz
    for a in range(6):
        for c in range(6):
            Hpp[a, c] = 0.0
    Hpp[0, 0] = Hpp[1, 1] = Hpp[2, 2] = s0
    Hpp[0, 4] = Hpp[4, 0] = s1z
    Hpp[0, 5] = Hpp[5, 0] = -s1y
    Hpp[1, 3] = Hpp[3, 1] = -s1z
    Hpp[1, 5] = Hpp[5, 1] = s1x
    Hpp[2, 3] = Hpp[3, 2] = s1y
    Hpp[2, 4] = Hpp[4, 2] = -s1x
    Hpp[3, 3] = tr - sxx
    Hpp[4, 4] = tr - syy
    Hpp[5, 5] = tr - szz
    Hpp[3, 4] = Hpp[4, 3] = -sxy
    Hpp[3, 5] = Hpp[5, 3] = -sxz
    Hpp[4, 5] = Hpp[5, 4] = -syz


@njit(cache=True, inline="always")
def arrow_normal(Y, meas, w, ow, aw, jparent, mjoint, cj, H, Hpj, Hpp, g, Jc, idx, mom):
    """Arrowhead normal equations ``J^T W J`` (``Hpp``, ``Hpj``, ``H``) and ``g = J^T W r``.

    Parameters
    ----------
    Y, meas, w : ndarray
        Predicted (M, 3) and measured (M, 3) markers [m], weights (M,).
    ow, aw, jparent, mjoint
        As in :func:`_add_joint_columns`.
    cj : (C+1,) int ndarray
        The chains.
    H, Hpj, Hpp, g : ndarray
        Receive the blocks (nj, nj: both triangles, entries across chains never
        written), (6, nj), (6, 6) and the gradient (6 + nj,), palm first.
    Jc, idx, mom : ndarray
        Scratch (depth, 3), (depth,), (10,).
    """
    _clear_normal(cj, H, Hpj, g, mom)
    for k in range(Y.shape[0]):
        wk = w[k]
        y0, y1, y2 = Y[k, 0], Y[k, 1], Y[k, 2]
        r0, r1, r2 = y0 - meas[k, 0], y1 - meas[k, 1], y2 - meas[k, 2]
        _add_palm(wk, y0, y1, y2, r0, r1, r2, mom, g)
        nc = _add_joint_columns(k, wk, y0, y1, y2, r0, r1, r2, jparent, mjoint, ow, aw, g, Hpj,
                                Jc, idx)
        add_chain_block(wk, nc, Jc, idx, H)
    _palm_block(mom, Hpp)


@njit(cache=True, inline="always")
def arrow_gradient(Y, meas, w, ow, aw, jparent, mjoint, g):
    """The gradient ``g = J^T W r`` (palm first) alone, as :func:`arrow_normal` computes it.

    Parameters
    ----------
    Y, meas, w, ow, aw, jparent, mjoint
        As in :func:`arrow_normal`.
    g : (6 + nj,) ndarray
        Receives the gradient.
    """
    for v in range(g.shape[0]):
        g[v] = 0.0
    for k in range(Y.shape[0]):
        wk = w[k]
        y0, y1, y2 = Y[k, 0], Y[k, 1], Y[k, 2]
        r0, r1, r2 = wk * (y0 - meas[k, 0]), wk * (y1 - meas[k, 1]), wk * (y2 - meas[k, 2])
        g[0] += r0
        g[1] += r1
        g[2] += r2
        g[3] += y1 * r2 - y2 * r1
        g[4] += y2 * r0 - y0 * r2
        g[5] += y0 * r1 - y1 * r0
        j = mjoint[k]
        while j >= 0:
            c0, c1, c2 = joint_column(j, y0, y1, y2, ow, aw)
            g[6 + j] += c0 * r0 + c1 * r1 + c2 * r2
            j = jparent[j]
