"""Compiled joint-palm IK of a block: the whole-tree LM on the arrowhead normal matrix.

With a free root the variables are the palm twist ``xi`` (6) and the joints; every
marker of a finger depends on the palm and on its own chain only, so the normal matrix
``H = J^T W J`` is an *arrowhead*: a dense 6x6 palm block ``Hpp``, one small dense block
``Hcc`` per chain (2-4 joints) and the couplings ``Hpc`` of the palm with each chain;
chains are not coupled with each other.  The damped system is solved by the Schur
complement on the six palm DoFs:

    (Hpp - sum_c Hpc Hcc^-1 Hcp) dp = bp - sum_c Hpc Hcc^-1 bc,   dc = Hcc^-1 (bc - Hcp dp)

(every ``Hcc`` damped, a 2-4 joint factorisation per chain, one 6x6 at the end).  The
palm columns of the Jacobian at a marker ``y`` are ``[I3, -[y]x]``, so ``Hpp`` is
formed from the weighted moments ``sum w``, ``sum w y``, ``sum w y y^T`` and the
couplings from ``sum w J_j`` and ``sum w y x J_j``, instead of pairs of columns.

The iteration is the whole-tree LM of :mod:`mocap2joints.ik._kernel` (Marquardt
scaling ``H + lambda diag(H)``, Nielsen's damping update, the active-set box step, the
same stopping tests), with one change: after an accepted step smaller than
``CHORD_STEP`` the next steps are *chord* steps, ``-(H0 + lambda0 diag(H0))^-1 g`` with
the gradient ``g`` at the new point but the normal matrix and its factorisation kept
from the point of that step (only the forward kinematics and the gradient are
recomputed: no normal matrix, no factorisation).  Near the optimum the normal matrix
barely moves, so the convergence rate is hardly changed (it is linear anyway with
noisy markers: the Gauss-Newton matrix lacks the residual's curvature) while a step
costs much less.  A chord step that does not descend, meets the box, or needs a held
joint is replaced by the full step at the same point.  The stopping tests (step,
predicted and actual decrease) are the whole tree's, but they are applied to chord
steps too, so the iterates differ from the whole tree's and the two stop at different
points of the region those tests allow: about 3e-8 rad from the optimum at 0.5 mm
noise for both (angles 3e-8 rad apart, palm pose 3e-9), far inside 1e-6 rad.  As
:mod:`mocap2joints.ik._chain`, a frame it cannot settle (a missing or zero-weight
marker, a doubt about the determination of a variable at the warm start, no
convergence, a fit that is not acceptable) stops the run: the caller solves it with
the whole-tree attempts and resumes after it.

Factorisations eliminate the *last* variable first (``A = U D U^T``, ``U`` unit upper):
the order of the tree factorisation of :mod:`mocap2joints.ik._linalg`, so the pivots
that decide the determination are the same ones.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mocap2joints.ik._kinematics import acceptable, exp_left, joint_frame_cs, sincos_step
from mocap2joints.ik._linalg import DIAG_TOL, RANK_TOL, damp_after_accept, damp_harder

__all__ = ["palm_frames"]

LAMBDA_MAX = 1e12  # as in the whole-tree kernel
BOUND_EPS = 1e-12
#: The fast path decides "determined" only with this margin over the whole tree's
#: tolerances; nearer to them the frame goes to the whole tree, which decides exactly.
MARGIN = 4.0
#: After an accepted step this small [rad, m] the next steps reuse its factorisation.
CHORD_STEP = 1e-2


# ------------------------------------------------------------ small dense algebra
@njit(cache=True, inline="always")
def _udu(A, o, n, dg):
    """In place ``A[o:o+n, o:o+n] = U D U^T``, the last variable eliminated first.

    Reads the lower triangle; ``U`` goes to the strict upper triangle, ``D`` to the
    diagonal (``dg[o:o+n]`` keeps the diagonal it started from).  Returns the smallest
    pivot over its starting diagonal entry, i.e. the smallest pivot of the
    unit-diagonal matrix (<= 0: not positive definite; the factorisation stops there).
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
    """``B[r, o:o+n] <- U^-1 B[r, o:o+n]`` for ``r0 <= r < r1`` (``U`` of :func:`_udu`)."""
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            u = A[o + i, o + k]
            for r in range(r0, r1):
                B[r, o + i] -= u * B[r, o + k]


@njit(cache=True, inline="always")
def _ut_solve(A, o, n, B, r):
    """``B[r, o:o+n] <- U^-T B[r, o:o+n]`` (``U`` of :func:`_udu`; no row view is made)."""
    for i in range(n):
        s = B[r, o + i]
        for k in range(i):
            s -= A[o + k, o + i] * B[r, o + k]
        B[r, o + i] = s


# ------------------------------------------------------------ kinematics and cost
@njit(cache=True, inline="always")
def _fk_cost(cq, sq, Rc, tc, meas, w, jparent, Rp, tp, ax, mjoint, moff, Rw, ow, aw, Y):
    """Whole-tree FK (root = the palm correction ``C``), markers ``Y`` and the cost F.

    The joint angles are given by their cosines ``cq`` and sines ``sq``.
    """
    nj = cq.shape[0]
    for a in range(3):
        ow[nj, a] = tc[a]
        for b in range(3):
            Rw[nj, a, b] = Rc[a, b]
    for j in range(nj):
        p = jparent[j]
        joint_frame_cs(j, p if p >= 0 else nj, cq[j], sq[j], Rp, tp, ax, Rw, ow, aw)
    F = 0.0
    for k in range(mjoint.shape[0]):
        j = mjoint[k]
        if j < 0:
            j = nj
        for a in range(3):
            Y[k, a] = (Rw[j, a, 0] * moff[k, 0] + Rw[j, a, 1] * moff[k, 1]
                       + Rw[j, a, 2] * moff[k, 2] + ow[j, a])
        d0 = Y[k, 0] - meas[k, 0]
        d1 = Y[k, 1] - meas[k, 1]
        d2 = Y[k, 2] - meas[k, 2]
        F += w[k] * (d0 * d0 + d1 * d1 + d2 * d2)
    return 0.5 * F


@njit(cache=True, inline="always")
def _normal(Y, meas, w, ow, aw, jparent, mjoint, cj, H, Hpj, Hpp, g, Jc, idx):
    """Arrowhead normal equations at the markers ``Y``: ``Hpp`` (6, 6), ``Hpj`` (6, nj), H, g.

    ``H`` (nj, nj) holds the chains' blocks (both triangles; entries across chains
    are never read), ``g`` (6 + nj) the gradient ``J^T W r`` (palm first).
    """
    nj = jparent.shape[0]
    for ch in range(cj.shape[0] - 1):
        for j in range(cj[ch], cj[ch + 1]):
            for i in range(cj[ch], cj[ch + 1]):
                H[j, i] = 0.0
            for a in range(6):
                Hpj[a, j] = 0.0
    for v in range(6 + nj):
        g[v] = 0.0
    s0 = 0.0
    s1x = s1y = s1z = 0.0
    sxx = sxy = sxz = syy = syz = szz = 0.0
    for k in range(Y.shape[0]):
        wk = w[k]
        y0, y1, y2 = Y[k, 0], Y[k, 1], Y[k, 2]
        r0, r1, r2 = y0 - meas[k, 0], y1 - meas[k, 1], y2 - meas[k, 2]
        # palm: J_v = I, J_omega = -[y]x  ->  g_v += w r, g_omega += w y x r
        s0 += wk
        s1x += wk * y0
        s1y += wk * y1
        s1z += wk * y2
        sxx += wk * y0 * y0
        sxy += wk * y0 * y1
        sxz += wk * y0 * y2
        syy += wk * y1 * y1
        syz += wk * y1 * y2
        szz += wk * y2 * y2
        g[0] += wk * r0
        g[1] += wk * r1
        g[2] += wk * r2
        g[3] += wk * (y1 * r2 - y2 * r1)
        g[4] += wk * (y2 * r0 - y0 * r2)
        g[5] += wk * (y0 * r1 - y1 * r0)
        nc = 0
        j = mjoint[k]
        while j >= 0:
            e0, e1, e2 = y0 - ow[j, 0], y1 - ow[j, 1], y2 - ow[j, 2]
            c0 = aw[j, 1] * e2 - aw[j, 2] * e1
            c1 = aw[j, 2] * e0 - aw[j, 0] * e2
            c2 = aw[j, 0] * e1 - aw[j, 1] * e0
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
        for a in range(nc):
            ja = idx[a]
            for c in range(a, nc):
                h = wk * (Jc[a, 0] * Jc[c, 0] + Jc[a, 1] * Jc[c, 1] + Jc[a, 2] * Jc[c, 2])
                jb = idx[c]
                H[ja, jb] += h
                if jb != ja:
                    H[jb, ja] += h
    # Hpp = [[s0 I, -[s1]x], [[s1]x, tr(S2) I - S2]]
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
def _gradient(Y, meas, w, ow, aw, jparent, mjoint, g):
    """The gradient ``g = J^T W r`` (palm first) alone, as :func:`_normal` computes it."""
    nj = jparent.shape[0]
    for v in range(6 + nj):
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
            e0, e1, e2 = y0 - ow[j, 0], y1 - ow[j, 1], y2 - ow[j, 2]
            g[6 + j] += ((aw[j, 1] * e2 - aw[j, 2] * e1) * r0
                         + (aw[j, 2] * e0 - aw[j, 0] * e2) * r1
                         + (aw[j, 0] * e1 - aw[j, 1] * e0) * r2)
            j = jparent[j]


@njit(cache=True, inline="always")
def _arrow_mv(H, Hpj, Hpp, cj, x, out):
    """``out = H x`` for the arrowhead matrix (palm first, then the joints)."""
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


# ------------------------------------------------------------ the damped step
@njit(cache=True, inline="always")
def _eliminate_chains(H, Hpj, Hpp, cj, act, lam, floor, rhs, A, Z, S, dg):
    """Damped Schur complement on the palm: ``S`` (factorised) and its right-hand side.

    Per chain ``c`` (damped block ``A_c = U D U^T``): rows ``Z[0:6]`` <- ``U^-1 Hcp``, row
    ``Z[6]`` <- ``U^-1 bc`` (``bc`` the chain's part of ``rhs``), so that ``Hpc A_c^-1 Hcp
    = Z^T D^-1 Z``; then ``S = App - sum_c Hpc A_c^-1 Hcp`` (factorised in place) and
    ``Z[7, :6] = bp - sum_c Hpc A_c^-1 bc``.  Held joints (``act``) are dropped
    (identity rows, no coupling); :func:`_back_substitute` finishes the solve and
    :func:`_solve_factored` solves again with the factorisation for another ``rhs``.
    Returns the smallest pivot of the unit-diagonal matrix over the chains and the
    palm (> 0: positive definite).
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
def _back_substitute(A, Z, S, cj, act, delta):
    """``delta`` (palm first) from the forward half in ``Z[6]``, ``Z[7, :6]`` (held joints: 0).

    ``dp = S^-1 Z[7, :6]``, then ``dc = U^-T D^-1 (U^-1 bc - U^-1 Hcp dp)`` chain by chain.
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
def _solve_factored(A, Z, S, cj, act, rhs, delta):
    """``delta`` for another ``rhs`` with the factorisation :func:`_eliminate_chains` left.

    The forward half of that function without the factorisation (``A``, ``Z[0:6]``,
    ``S`` are read, not changed), then :func:`_back_substitute`.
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
    _back_substitute(A, Z, S, cj, act, delta)


@njit(cache=True, inline="always")
def _step(q, H, Hpj, Hpp, g, lam, lo, hi, cj, act, delta, rhs, tmp, A, Z, S, dg):
    """Box-constrained damped Gauss-Newton step, as the whole-tree ``_kernel._step``.

    Joints on a bound whose gradient points outwards are held; the damped system
    ``(H + lam diag(H)) delta = -g`` is solved for the others by the Schur complement;
    a joint whose step would leave its box is moved exactly onto the bound, held, and
    the rest re-solved with that move accounted for.  The step is left in ``delta``
    (palm first), the held joints in ``act``, the factorisation of the last solve in
    ``A``, ``Z[0:6]``, ``S``.  False: not positive definite.
    """
    nj = Hpj.shape[1]
    dmax = 0.0
    for a in range(6):
        dmax = max(dmax, Hpp[a, a])
    for j in range(nj):
        dmax = max(dmax, H[j, j])
    floor = 1e-12 * dmax if dmax > 0.0 else 1e-30
    for a in range(6):
        delta[a] = 0.0
    for j in range(nj):
        delta[6 + j] = 0.0
        act[j] = ((q[j] - lo[j] <= BOUND_EPS and g[6 + j] > 0.0)
                  or (hi[j] - q[j] <= BOUND_EPS and g[6 + j] < 0.0))
    moved = False
    for _round in range(nj + 1):
        if moved:  # rhs = -g - H[:, held] delta[held]
            for a in range(6):
                delta[a] = 0.0
            for j in range(nj):
                if not act[j]:
                    delta[6 + j] = 0.0
            _arrow_mv(H, Hpj, Hpp, cj, delta, tmp)
            for a in range(6):
                rhs[a] = -g[a] - tmp[a]
            for j in range(nj):
                rhs[6 + j] = 0.0 if act[j] else -g[6 + j] - tmp[6 + j]
        else:
            for v in range(6 + nj):
                rhs[v] = -g[v]
        if not _eliminate_chains(H, Hpj, Hpp, cj, act, lam, floor, rhs, A, Z, S, dg) > 0.0:
            return False
        _back_substitute(A, Z, S, cj, act, tmp)
        new = False
        for j in range(nj):
            if act[j]:
                continue
            d = tmp[6 + j]
            if q[j] + d > hi[j]:
                d = hi[j] - q[j]
                act[j] = True
                new = True
            elif q[j] + d < lo[j]:
                d = lo[j] - q[j]
                act[j] = True
                new = True
            delta[6 + j] = d
        for a in range(6):
            delta[a] = tmp[a]
        if not new:
            break
        moved = True
    return True


@njit(cache=True, inline="always")
def _chord_step(q, g, lo, hi, cj, act, delta, rhs, A, Z, S):
    """The step ``-(H0 + lam0 diag(H0))^-1 g`` with a factorisation kept from an earlier point.

    ``A``, ``Z[0:6]``, ``S`` hold the factorisation of a step with no joint held (see
    :func:`_step`).  False, ``delta`` undefined, when the box has a say here: a joint on
    a bound whose gradient points outwards, or a step leaving the box (the caller then
    takes the full :func:`_step`).
    """
    nj = act.shape[0]
    for j in range(nj):
        if ((q[j] - lo[j] <= BOUND_EPS and g[6 + j] > 0.0)
                or (hi[j] - q[j] <= BOUND_EPS and g[6 + j] < 0.0)):
            return False
    for v in range(6 + nj):
        rhs[v] = -g[v]
    _solve_factored(A, Z, S, cj, act, rhs, delta)
    for j in range(nj):
        x = q[j] + delta[6 + j]
        if x > hi[j] or x < lo[j]:
            return False
    return True


@njit(cache=True, inline="always")
def _clearly_determined(H, Hpj, Hpp, act, cj, rhs, A, X, S, dg):
    """Every variable determined at the warm start, with a margin (see ``MARGIN``).

    The whole tree's test (``_linalg.undetermined``): every diagonal of ``J^T W J`` >
    DIAG_TOL times the largest, and every pivot of the unit-diagonal matrix, in the
    tree's order (last variable first: every chain's joints, then the palm's Schur
    complement), >= RANK_TOL.
    """
    nj = Hpj.shape[1]
    dmax = 0.0
    dmin = np.inf
    for a in range(6):
        dmax = max(dmax, Hpp[a, a])
        dmin = min(dmin, Hpp[a, a])
    for j in range(nj):
        dmax = max(dmax, H[j, j])
        dmin = min(dmin, H[j, j])
        act[j] = False
    if not dmin > MARGIN * DIAG_TOL * dmax:
        return False
    return _eliminate_chains(H, Hpj, Hpp, cj, act, 0.0, 0.0, rhs, A, X, S, dg) >= MARGIN * RANK_TOL


# ------------------------------------------------------------ frames
@njit(cache=True, fastmath={"reassoc", "contract"})
def palm_frames(t0, frames, q_warm, tree, mk, cfg, split, out):
    """Solve frames ``t0, t0 + 1, ...`` (free root) until one needs the whole-tree attempts.

    Parameters
    ----------
    t0 : int
        First frame.
    frames, tree, mk, cfg, out
        As in :func:`mocap2joints.ik._kernel.solve_batch` (free root, ``tree.r0 == 6``).
    q_warm : (nj,) warm start [rad], updated with every solved frame.
    split : KSplit
        The chains (child subtrees of the root).

    Returns
    -------
    int
        The first frame not solved (``T``: all were); frames before it are written to
        ``out`` as the whole-tree solver would (angles, palm correction, residuals [m],
        iterations, converged, all variables determined).
    """
    meas_all, w_all, partial = frames.meas, frames.w, frames.partial
    jparent, Rp, tp, ax = tree.jparent, tree.Rp, tree.tp, tree.ax
    nj = jparent.shape[0]
    lo = np.ascontiguousarray(tree.lo[6:])
    hi = np.ascontiguousarray(tree.hi[6:])
    mjoint, moff = mk.mjoint, mk.moff
    cj = split.cj
    Q, Cout, resid, iters, conv, det = out.Q, out.C, out.resid, out.iters, out.conv, out.det
    max_iter, tol_step, tol_cost, damping = cfg.max_iter, cfg.tol_step, cfg.tol_cost, cfg.damping
    max_rms, max_marker = cfg.max_rms, cfg.max_marker
    T = meas_all.shape[0]
    M = mjoint.shape[0]
    n = 6 + nj
    Rw = np.zeros((nj + 1, 3, 3))
    ow = np.zeros((nj + 1, 3))
    aw = np.zeros((nj, 3))
    Y = np.zeros((M, 3))
    Ya = np.zeros((M, 3))  # markers at the accepted pose
    q = np.zeros(nj)
    qt = np.zeros(nj)
    cq = np.zeros(nj)  # cos and sin of q, then of the trial qt (sincos_step)
    sq = np.zeros(nj)
    ct = np.zeros(nj)
    st = np.zeros(nj)
    Rc = np.eye(3)
    tc = np.zeros(3)
    Rt = np.eye(3)
    tt = np.zeros(3)
    Sx = np.zeros((2, 3, 3))
    depth = mk.chain.shape[1]
    Jc = np.zeros((depth, 3))
    idx = np.zeros(depth, np.int64)
    H = np.zeros((nj, nj))
    Hpj = np.zeros((6, nj))
    Hpp = np.zeros((6, 6))
    g = np.zeros(n)
    A = np.zeros((nj, nj))
    X = np.zeros((8, max(nj, 6)))  # the Schur complement's scratch (_eliminate_chains)
    S = np.zeros((6, 6))
    dg = np.zeros(max(nj, 6))
    rhs = np.zeros(n)
    tmp = np.zeros(n)
    delta = np.zeros(n)
    act = np.zeros(nj, np.bool_)
    ftiny = 1e-30
    for t in range(t0, T):
        if partial[t]:
            return t
        meas = meas_all[t]
        w = w_all[t]
        for j in range(nj):
            q[j] = q_warm[j]
            cq[j] = np.cos(q[j])
            sq[j] = np.sin(q[j])
        for a in range(3):
            tc[a] = 0.0
            for c in range(3):
                Rc[a, c] = 1.0 if a == c else 0.0
        F = _fk_cost(cq, sq, Rc, tc, meas, w, jparent, Rp, tp, ax, mjoint, moff, Rw, ow, aw, Y)
        for k in range(M):
            for a in range(3):
                Ya[k, a] = Y[k, a]
        _normal(Y, meas, w, ow, aw, jparent, mjoint, cj, H, Hpj, Hpp, g, Jc, idx)
        if not _clearly_determined(H, Hpj, Hpp, act, cj, rhs, A, X, S, dg):
            return t
        # ---- the whole-tree LM (_kernel._lm), on the arrowhead, with chord steps
        lam = damping
        nu = 2.0
        it = 0
        converged = F <= ftiny
        fresh = True  # H, Hpj, Hpp at q; else kept from an earlier point (g is always at q)
        keep = False  # A, X[0:6], S: a factorisation with no joint held
        while not converged and it < max_iter:
            if fresh:
                if not _step(q, H, Hpj, Hpp, g, lam, lo, hi, cj, act, delta, rhs, tmp, A, X, S,
                             dg):
                    lam, nu = damp_harder(lam, nu, 1e-3)
                    if lam > LAMBDA_MAX:
                        break
                    continue
                keep = True
                for j in range(nj):
                    keep = keep and not act[j]
            elif not _chord_step(q, g, lo, hi, cj, act, delta, rhs, A, X, S):
                _normal(Y, meas, w, ow, aw, jparent, mjoint, cj, H, Hpj, Hpp, g, Jc, idx)
                fresh = True  # the box has a say: the full step (Y, ow, aw are at q)
                continue
            smax = 0.0
            for v in range(n):
                smax = max(smax, abs(delta[v]))
            _arrow_mv(H, Hpj, Hpp, cj, delta, tmp)
            pred = 0.0
            for v in range(n):
                pred -= delta[v] * (g[v] + 0.5 * tmp[v])
            if smax <= tol_step or 0.0 < pred <= tol_cost * F:
                converged = True
                break
            if not pred > 0.0:
                if not fresh:
                    _normal(Y, meas, w, ow, aw, jparent, mjoint, cj, H, Hpj, Hpp, g, Jc, idx)
                    fresh = True
                    continue
                lam, nu = damp_harder(lam, nu, 1e-3)
                if lam > LAMBDA_MAX:
                    converged = True
                    break
                continue
            for j in range(nj):
                x = q[j] + delta[6 + j]
                if act[j] and delta[6 + j] != 0.0:  # clamped onto a bound: exactly there
                    x = hi[j] if delta[6 + j] > 0.0 else lo[j]
                qt[j] = min(max(x, lo[j]), hi[j])
                ct[j], st[j] = sincos_step(cq[j], sq[j], qt[j] - q[j])
            exp_left(delta, Rc, tc, Rt, tt, Sx)
            Ft = _fk_cost(ct, st, Rt, tt, meas, w, jparent, Rp, tp, ax, mjoint, moff, Rw, ow, aw,
                          Y)
            it += 1
            if Ft < F:
                lam = damp_after_accept(lam, F, Ft, pred)
                nu = 2.0
                dF = F - Ft
                Fold = F
                F = Ft
                for j in range(nj):
                    q[j] = qt[j]
                    cq[j] = ct[j]
                    sq[j] = st[j]
                for a in range(3):
                    tc[a] = tt[a]
                    for c in range(3):
                        Rc[a, c] = Rt[a, c]
                for k in range(M):
                    for a in range(3):
                        Ya[k, a] = Y[k, a]
                if F <= ftiny or dF <= tol_cost * Fold:
                    converged = True
                    break
                fresh = not (keep and smax <= CHORD_STEP)
                if fresh:
                    _normal(Y, meas, w, ow, aw, jparent, mjoint, cj, H, Hpj, Hpp, g, Jc, idx)
                else:
                    _gradient(Y, meas, w, ow, aw, jparent, mjoint, g)
            elif fresh:
                lam, nu = damp_harder(lam, nu, 1e-3 if lam == 0.0 else 0.0)
                if lam > LAMBDA_MAX:
                    converged = True  # no descent at any step length: stationary
                    break
            else:  # a chord step that does not descend: the full step from q
                _fk_cost(cq, sq, Rc, tc, meas, w, jparent, Rp, tp, ax, mjoint, moff, Rw, ow, aw,
                         Y)
                _normal(Y, meas, w, ow, aw, jparent, mjoint, cj, H, Hpj, Hpp, g, Jc, idx)
                fresh = True
        if not converged or not acceptable(Ya, meas, w, max_rms, max_marker):
            return t
        for j in range(nj):
            Q[t, j] = q[j]
            q_warm[j] = q[j]
        for v in range(det.shape[1]):
            det[t, v] = True
        for a in range(3):
            Cout[t, a, 3] = tc[a]
            for c in range(3):
                Cout[t, a, c] = Rc[a, c]
        for k in range(M):
            e = 0.0
            for a in range(3):
                e += (Ya[k, a] - meas[k, a]) ** 2
            resid[t, k] = np.sqrt(e)
        iters[t] = it
        conv[t] = True
    return T
