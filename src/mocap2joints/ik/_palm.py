"""Compiled joint-palm IK of a block: the whole-tree LM on the arrowhead normal matrix.

With a free root the variables are the palm twist ``xi`` (6) and the joints; every
marker of a finger depends on the palm and on its own chain only, so the normal matrix
``H = J^T W J`` is an *arrowhead*: a dense 6x6 palm block ``Hpp``, one small dense block
``Hcc`` per chain (2-4 joints) and the couplings ``Hpc`` of the palm with each chain;
chains are not coupled with each other.  The damped system is solved by the Schur
complement on the six palm DoFs (:mod:`mocap2joints.ik._arrowhead`).  The palm columns
of the Jacobian at a marker ``y`` are ``[I3, -[y]x]``, so ``Hpp`` is formed from the
weighted moments ``sum w``, ``sum w y``, ``sum w y y^T`` and the couplings from
``sum w J_j`` and ``sum w y x J_j``, instead of pairs of columns.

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

The steps are small functions: :func:`_warm_start` (the frame's start),
:func:`_clearly_determined` (the determination test), :func:`_lm` (the iteration),
made of :func:`_next_trial` (steps until one is worth a trial: :func:`_step` the full
box-constrained step, :func:`_chord_step` the chord step, :func:`_predicted` the
model decrease, :func:`_trial_pose`), :func:`_fk_cost` (kinematics and cost),
:func:`_normal` / :func:`_gradient` (the normal equations) and :func:`_accept`.  As in
:mod:`mocap2joints.ik._chain`, :func:`palm_frames` allocates the scratch arrays
(:data:`PalmWork`) and hands them to :func:`_frames`, compiled without numba's reference
counting (``_nrt=False``: it allocates nothing), into which every step is inlined.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from mocap2joints.ik._arrowhead import arrow_mv, back_substitute, eliminate_chains, solve_factored
from mocap2joints.ik._box import clamp_to_box, held_at_bound, onto_box
from mocap2joints.ik._kinematics import acceptable, exp_left, joint_frame_cs, sincos_step
from mocap2joints.ik._linalg import DIAG_TOL, RANK_TOL, damp_after_accept, damp_harder

__all__ = ["palm_frames", "PalmWork"]

#: Scratch of :func:`palm_frames` (nj joints, M markers, n = 6 + nj variables, palm
#: first): joint frames Rw (nj+1, 3, 3) / ow (nj+1, 3) (slot nj = the palm correction),
#: world axes aw (nj, 3), markers Y (M, 3) at the last evaluated pose and Ya at the
#: accepted one; angles q, their cosines cq and sines sq, trial angles qt, ct, st (nj,);
#: the correction Rc (3, 3), tc (3,), its trial Rt, tt, exp scratch Sx (2, 3, 3); a
#: marker's joint columns Jc (depth, 3) and their joints idx (depth,); the arrowhead
#: blocks H (nj, nj), Hpj (6, nj), Hpp (6, 6), the palm moments mom (10,), gradient g
#: (n,); the factorisation A (nj, nj), X (8, max(nj, 6)), S (6, 6), dg (max(nj, 6),);
#: right-hand side rhs, tmp, step delta (n,); held joints act (nj,); the joint limits
#: lo, hi (nj,) [rad].
PalmWork = namedtuple("PalmWork", "Rw ow aw Y Ya q cq sq qt ct st Rc tc Rt tt Sx Jc idx "
                                  "H Hpj Hpp mom g A X S dg rhs tmp delta act lo hi")

LAMBDA_MAX = 1e12  # as in the whole-tree kernel
FTINY = 1e-30      # a cost this small is an exact fit
#: The fast path decides "determined" only with this margin over the whole tree's
#: tolerances; nearer to them the frame goes to the whole tree, which decides exactly.
MARGIN = 4.0
#: After an accepted step this small [rad, m] the next steps reuse its factorisation.
CHORD_STEP = 1e-2

# outcome of _next_trial
TRIAL = 0          # a trial pose is in qt, ct, st, Rt, tt
CONVERGED = 1      # a stopping test is met
GAVE_UP = 2        # no step (iteration limit, or no positive definite damping)


# ------------------------------------------------------------ kinematics and cost
@njit(cache=True, inline="always")
def _fk_cost(cq, sq, Rc, tc, meas, w, tree, mk, ws):
    """Whole-tree FK (root = the palm correction ``C``), markers ``ws.Y`` and the cost.

    Parameters
    ----------
    cq, sq : (nj,) ndarray
        Cosines and sines of the joint angles.
    Rc, tc : (3, 3), (3,) ndarray
        The palm correction ``C`` (rotation, translation [m]).
    meas, w : (M, 3), (M,) ndarray
        The frame's markers [m] and weights.
    tree, mk : KTree, KMarkers
        The kinematic tree and the marker set.
    ws : PalmWork
        Receives the joint frames ``Rw``, ``ow``, ``aw`` and the markers ``Y``.

    Returns
    -------
    float
        ``F = 1/2 sum_k w_k ||Y_k - meas_k||^2`` [m^2].
    """
    jparent, Rw, ow, aw, Y = tree.jparent, ws.Rw, ws.ow, ws.aw, ws.Y
    nj = cq.shape[0]
    for a in range(3):
        ow[nj, a] = tc[a]
        for b in range(3):
            Rw[nj, a, b] = Rc[a, b]
    for j in range(nj):
        p = jparent[j]
        joint_frame_cs(j, p if p >= 0 else nj, cq[j], sq[j], tree.Rp, tree.tp, tree.ax, Rw, ow,
                       aw)
    F = 0.0
    for k in range(mk.mjoint.shape[0]):
        j = mk.mjoint[k]
        if j < 0:
            j = nj
        for a in range(3):
            Y[k, a] = (Rw[j, a, 0] * mk.moff[k, 0] + Rw[j, a, 1] * mk.moff[k, 1]
                       + Rw[j, a, 2] * mk.moff[k, 2] + ow[j, a])
        d0 = Y[k, 0] - meas[k, 0]
        d1 = Y[k, 1] - meas[k, 1]
        d2 = Y[k, 2] - meas[k, 2]
        F += w[k] * (d0 * d0 + d1 * d1 + d2 * d2)
    return 0.5 * F


# ------------------------------------------------------------ normal equations
@njit(cache=True, inline="always")
def _clear_normal(cj, H, Hpj, g, mom):
    """Zero the chains' blocks of ``H``, the couplings ``Hpj``, ``g`` and the moments.

    Parameters
    ----------
    cj : (C+1,) int ndarray
        Chain ``c`` is joints ``cj[c] .. cj[c+1] - 1``.
    H, Hpj, g, mom : ndarray
        The arrowhead blocks (nj, nj), (6, nj), the gradient (6 + nj,), the palm moments (10,).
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
    wk : float
        The marker's weight.
    y0, y1, y2 : float
        Its predicted position ``y`` [m].
    r0, r1, r2 : float
        Its residual ``r = y - meas`` [m].
    mom : (10,) ndarray
        ``sum w``, ``sum w y`` (3), ``sum w y y^T`` (xx, xy, xz, yy, yz, zz).
    g : (6 + nj,) ndarray
        The gradient: palm columns ``J_v = I``, ``J_omega = -[y]x``, so ``g_v += w r``,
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
        Its weight, predicted position [m] and residual [m] (as :func:`_add_palm`).
    jparent, mjoint : (nj,), (M,) int ndarray
        Parent of each joint (-1: the root), joint carrying each marker.
    ow, aw : (nj+1, 3), (nj, 3) ndarray
        Joint origins [m] and world axes.
    g, Hpj : (6 + nj,), (6, nj) ndarray
        The gradient and the palm-joint couplings, added to.
    Jc, idx : (depth, 3) ndarray, (depth,) int ndarray
        Receive the marker's columns ``a_j x (y - o_j)`` and their joints.

    Returns
    -------
    int
        The number of columns (the joints from the marker's own up to the root).
    """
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
    return nc


@njit(cache=True, inline="always")
def _add_chain_block(wk, nc, Jc, idx, H):
    """Add ``wk Jc^T Jc`` (a marker's ``nc`` columns) to its chain's block of ``H``.

    Parameters
    ----------
    wk : float
        The marker's weight.
    nc : int
        Its number of columns.
    Jc, idx : (depth, 3) ndarray, (depth,) int ndarray
        The columns and their joints (:func:`_add_joint_columns`).
    H : (nj, nj) ndarray
        The chains' blocks (both triangles), added to.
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
def _normal(meas, w, tree, mk, split, ws):
    """Arrowhead normal equations at the markers ``ws.Y``: ``Hpp``, ``Hpj``, ``H``, ``g``.

    Parameters
    ----------
    meas, w : (M, 3), (M,) ndarray
        The frame's markers [m] and weights.
    tree, mk, split : KTree, KMarkers, KSplit
        The kinematic tree, the marker set, the chains.
    ws : PalmWork
        Reads ``Y``, ``ow``, ``aw`` (from :func:`_fk_cost`); receives ``Hpp`` (6, 6),
        ``Hpj`` (6, nj), ``H`` (nj, nj: the chains' blocks, both triangles; entries
        across chains are never read) and ``g`` (6 + nj: ``J^T W r``, palm first).
    """
    Y, g, mom, Jc, idx = ws.Y, ws.g, ws.mom, ws.Jc, ws.idx
    _clear_normal(split.cj, ws.H, ws.Hpj, g, mom)
    for k in range(Y.shape[0]):
        wk = w[k]
        y0, y1, y2 = Y[k, 0], Y[k, 1], Y[k, 2]
        r0, r1, r2 = y0 - meas[k, 0], y1 - meas[k, 1], y2 - meas[k, 2]
        _add_palm(wk, y0, y1, y2, r0, r1, r2, mom, g)
        nc = _add_joint_columns(k, wk, y0, y1, y2, r0, r1, r2, tree.jparent, mk.mjoint, ws.ow,
                                ws.aw, g, ws.Hpj, Jc, idx)
        _add_chain_block(wk, nc, Jc, idx, ws.H)
    _palm_block(mom, ws.Hpp)


@njit(cache=True, inline="always")
def _gradient(meas, w, tree, mk, ws):
    """The gradient ``ws.g = J^T W r`` (palm first) alone, as :func:`_normal` computes it.

    Parameters
    ----------
    meas, w : (M, 3), (M,) ndarray
        The frame's markers [m] and weights.
    tree, mk : KTree, KMarkers
        The kinematic tree and the marker set.
    ws : PalmWork
        Reads ``Y``, ``ow``, ``aw``; receives ``g``.
    """
    Y, ow, aw, g, jparent = ws.Y, ws.ow, ws.aw, ws.g, tree.jparent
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
        j = mk.mjoint[k]
        while j >= 0:
            e0, e1, e2 = y0 - ow[j, 0], y1 - ow[j, 1], y2 - ow[j, 2]
            g[6 + j] += ((aw[j, 1] * e2 - aw[j, 2] * e1) * r0
                         + (aw[j, 2] * e0 - aw[j, 0] * e2) * r1
                         + (aw[j, 0] * e1 - aw[j, 1] * e0) * r2)
            j = jparent[j]


# ------------------------------------------------------------ the damped step
@njit(cache=True, inline="always")
def _step_rhs(moved, cj, ws):
    """Right-hand side of a step: ``-g``, or ``-g - H[:, held] delta[held]`` after clamps.

    Parameters
    ----------
    moved : bool
        Some joints were clamped onto a bound (their ``ws.delta`` is the move, held).
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        Reads ``g``, ``act``, the arrowhead blocks; writes ``rhs`` (0 for held joints),
        zeros the free part of ``delta``; ``tmp`` is scratch.
    """
    g, act, delta, rhs, tmp = ws.g, ws.act, ws.delta, ws.rhs, ws.tmp
    nj = act.shape[0]
    if not moved:
        for v in range(g.shape[0]):
            rhs[v] = -g[v]
        return
    for a in range(6):
        delta[a] = 0.0
    for j in range(nj):
        if not act[j]:
            delta[6 + j] = 0.0
    arrow_mv(ws.H, ws.Hpj, ws.Hpp, cj, delta, tmp)
    for a in range(6):
        rhs[a] = -g[a] - tmp[a]
    for j in range(nj):
        rhs[6 + j] = 0.0 if act[j] else -g[6 + j] - tmp[6 + j]


@njit(cache=True, inline="always")
def _step(lam, cj, ws):
    """Box-constrained damped Gauss-Newton step, as the whole-tree ``_kernel._step``.

    Joints on a bound whose gradient points outwards are held; the damped system
    ``(H + lam diag(H)) delta = -g`` is solved for the others by the Schur complement;
    a joint whose step would leave its box is moved exactly onto the bound, held, and
    the rest re-solved with that move accounted for.

    Parameters
    ----------
    lam : float
        The damping.
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        Reads the angles ``q``, limits, arrowhead blocks and ``g``; the step is left in
        ``delta`` (palm first), the held joints in ``act``, the factorisation of the last
        solve in ``A``, ``X[0:6]``, ``S``.

    Returns
    -------
    bool
        False: the damped matrix is not positive definite.
    """
    q, lo, hi, g, act, delta, tmp = ws.q, ws.lo, ws.hi, ws.g, ws.act, ws.delta, ws.tmp
    H, Hpp = ws.H, ws.Hpp
    nj = act.shape[0]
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
        act[j] = held_at_bound(q[j], lo[j], hi[j], g[6 + j])
    for _round in range(nj + 1):
        _step_rhs(_round > 0, cj, ws)
        if not eliminate_chains(H, ws.Hpj, Hpp, cj, act, lam, floor, ws.rhs, ws.A, ws.X, ws.S,
                                ws.dg) > 0.0:
            return False
        back_substitute(ws.A, ws.X, ws.S, cj, act, tmp)
        new = False
        for j in range(nj):
            if not act[j]:
                d, hit = clamp_to_box(q[j], tmp[6 + j], lo[j], hi[j])
                delta[6 + j] = d
                act[j] = hit
                new = new or hit
        for a in range(6):
            delta[a] = tmp[a]
        if not new:
            break
    return True


@njit(cache=True, inline="always")
def _chord_step(cj, ws):
    """The step ``-(H0 + lam0 diag(H0))^-1 g`` with a factorisation kept from an earlier point.

    Parameters
    ----------
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        ``A``, ``X[0:6]``, ``S`` hold the factorisation of a step with no joint held (see
        :func:`_step`); reads ``q``, ``g``, the limits; the step goes to ``delta``.

    Returns
    -------
    bool
        False, ``delta`` undefined, when the box has a say here: a joint on a bound
        whose gradient points outwards, or a step leaving the box (the caller then
        takes the full :func:`_step`).
    """
    q, lo, hi, g, rhs, delta = ws.q, ws.lo, ws.hi, ws.g, ws.rhs, ws.delta
    nj = q.shape[0]
    for j in range(nj):
        if held_at_bound(q[j], lo[j], hi[j], g[6 + j]):
            return False
    for v in range(6 + nj):
        rhs[v] = -g[v]
    solve_factored(ws.A, ws.X, ws.S, cj, ws.act, rhs, delta)
    for j in range(nj):
        x = q[j] + delta[6 + j]
        if x > hi[j] or x < lo[j]:
            return False
    return True


@njit(cache=True, inline="always")
def _clearly_determined(cj, ws):
    """Every variable determined at the warm start, with a margin (see ``MARGIN``).

    The whole tree's test (``_linalg.undetermined``): every diagonal of ``J^T W J`` >
    DIAG_TOL times the largest, and every pivot of the unit-diagonal matrix, in the
    tree's order (last variable first: every chain's joints, then the palm's Schur
    complement), >= RANK_TOL.

    Parameters
    ----------
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        Reads the arrowhead blocks (:func:`_normal`); ``act`` is cleared, the
        factorisation arrays are scratch.

    Returns
    -------
    bool
        Both tests passed with the margin.
    """
    H, Hpp, act = ws.H, ws.Hpp, ws.act
    nj = act.shape[0]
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
    return eliminate_chains(H, ws.Hpj, Hpp, cj, act, 0.0, 0.0, ws.rhs, ws.A, ws.X, ws.S,
                            ws.dg) >= MARGIN * RANK_TOL


# ------------------------------------------------------------ the iteration
@njit(cache=True, inline="always")
def _none_held(act):
    """No joint is held (``act`` all False)."""
    for j in range(act.shape[0]):
        if act[j]:
            return False
    return True


@njit(cache=True, inline="always")
def _predicted(cj, ws):
    """(largest |step|, decrease of the undamped model ``-(g.d + d.H.d / 2)``) of ``ws.delta``.

    Parameters
    ----------
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        Reads the arrowhead blocks, ``g`` and ``delta``; ``tmp`` is scratch.
    """
    delta, g, tmp = ws.delta, ws.g, ws.tmp
    n = delta.shape[0]
    smax = 0.0
    for v in range(n):
        smax = max(smax, abs(delta[v]))
    arrow_mv(ws.H, ws.Hpj, ws.Hpp, cj, delta, tmp)
    pred = 0.0
    for v in range(n):
        pred -= delta[v] * (g[v] + 0.5 * tmp[v])
    return smax, pred


@njit(cache=True, inline="always")
def _trial_pose(ws):
    """The trial pose of the step ``ws.delta``: angles ``qt`` (in the box), ``ct``, ``st``, ``Rt``, ``tt``.

    Parameters
    ----------
    ws : PalmWork
        Reads ``q``, ``cq``, ``sq``, ``Rc``, ``tc``, ``delta``, ``act``, the limits.
    """
    q, qt, delta, act, lo, hi = ws.q, ws.qt, ws.delta, ws.act, ws.lo, ws.hi
    ct, st, cq, sq = ws.ct, ws.st, ws.cq, ws.sq
    for j in range(q.shape[0]):
        qt[j] = onto_box(q[j], delta[6 + j], act[j], lo[j], hi[j])
        ct[j], st[j] = sincos_step(cq[j], sq[j], qt[j] - q[j])
    exp_left(delta, ws.Rc, ws.tc, ws.Rt, ws.tt, ws.Sx)


@njit(cache=True, inline="always")
def _accept(ws):
    """Take the trial pose: ``q, cq, sq, Rc, tc <- qt, ct, st, Rt, tt`` and ``Ya <- Y``."""
    q, cq, sq, qt, ct, st = ws.q, ws.cq, ws.sq, ws.qt, ws.ct, ws.st
    Rc, tc, Rt, tt, Y, Ya = ws.Rc, ws.tc, ws.Rt, ws.tt, ws.Y, ws.Ya
    for j in range(q.shape[0]):
        q[j] = qt[j]
        cq[j] = ct[j]
        sq[j] = st[j]
    for a in range(3):
        tc[a] = tt[a]
        for c in range(3):
            Rc[a, c] = Rt[a, c]
    for k in range(Y.shape[0]):
        for a in range(3):
            Ya[k, a] = Y[k, a]


@njit(cache=True, inline="always")
def _next_trial(F, lam, nu, it, fresh, keep, meas, w, tree, mk, cfg, split, ws):
    """Steps from the pose ``q`` until one is worth a trial, or a stopping test is met.

    Parameters
    ----------
    F : float
        The cost at ``q``.
    lam, nu : float
        Damping and its growth factor.
    it : int
        Trials so far.
    fresh : bool
        The arrowhead blocks are at ``q`` (else kept from an earlier point; ``g`` is
        always at ``q``).
    keep : bool
        ``A``, ``X[0:6]``, ``S`` hold a factorisation with no joint held.
    meas, w, tree, mk, cfg, split
        As in :func:`palm_frames`.
    ws : PalmWork
        The scratch.

    Returns
    -------
    tuple
        (outcome, lam, nu, fresh, keep, smax, pred): ``TRIAL`` with the trial pose in
        ``ws`` (:func:`_trial_pose`), its largest step ``smax`` and model decrease
        ``pred``; ``CONVERGED`` (negligible step or gain, or no descent at any damping);
        ``GAVE_UP`` (iteration limit, or no damping makes the matrix positive definite).
    """
    cj = split.cj
    while it < cfg.max_iter:
        if fresh:
            if not _step(lam, cj, ws):
                lam, nu = damp_harder(lam, nu, 1e-3)
                if lam > LAMBDA_MAX:
                    return GAVE_UP, lam, nu, fresh, keep, 0.0, 0.0
                continue
            keep = _none_held(ws.act)
        elif not _chord_step(cj, ws):
            _normal(meas, w, tree, mk, split, ws)
            fresh = True  # the box has a say: the full step (Y, ow, aw are at q)
            continue
        smax, pred = _predicted(cj, ws)
        if smax <= cfg.tol_step or 0.0 < pred <= cfg.tol_cost * F:
            return CONVERGED, lam, nu, fresh, keep, smax, pred
        if not pred > 0.0:
            if not fresh:
                _normal(meas, w, tree, mk, split, ws)
                fresh = True
                continue
            lam, nu = damp_harder(lam, nu, 1e-3)
            if lam > LAMBDA_MAX:
                return CONVERGED, lam, nu, fresh, keep, smax, pred
            continue
        _trial_pose(ws)
        return TRIAL, lam, nu, fresh, keep, smax, pred
    return GAVE_UP, lam, nu, fresh, keep, 0.0, 0.0


@njit(cache=True, inline="always")
def _lm(F, meas, w, tree, mk, cfg, split, ws):
    """The whole-tree LM (``_kernel._lm``) from the warm start, with chord steps.

    Parameters
    ----------
    F : float
        The cost at the warm start (:func:`_warm_start`).
    meas, w, tree, mk, cfg, split
        As in :func:`palm_frames`.
    ws : PalmWork
        The pose ``q``, ``cq``, ``sq``, ``Rc``, ``tc`` (updated in place) with its normal
        equations; ``Ya`` receives the markers at the returned pose.

    Returns
    -------
    tuple
        (converged, iterations).
    """
    if F <= FTINY:
        return True, 0
    lam = cfg.damping
    nu = 2.0
    it = 0
    fresh = True  # the arrowhead blocks at q
    keep = False  # a factorisation with no joint held
    while True:
        outcome, lam, nu, fresh, keep, smax, pred = _next_trial(F, lam, nu, it, fresh, keep,
                                                                meas, w, tree, mk, cfg, split, ws)
        if outcome != TRIAL:
            return outcome == CONVERGED, it
        Ft = _fk_cost(ws.ct, ws.st, ws.Rt, ws.tt, meas, w, tree, mk, ws)
        it += 1
        if Ft < F:
            lam = damp_after_accept(lam, F, Ft, pred)
            nu = 2.0
            dF = F - Ft
            Fold = F
            F = Ft
            _accept(ws)
            if F <= FTINY or dF <= cfg.tol_cost * Fold:
                return True, it
            fresh = not (keep and smax <= CHORD_STEP)
            if fresh:
                _normal(meas, w, tree, mk, split, ws)
            else:
                _gradient(meas, w, tree, mk, ws)
        elif fresh:
            lam, nu = damp_harder(lam, nu, 1e-3 if lam == 0.0 else 0.0)
            if lam > LAMBDA_MAX:
                return True, it  # no descent at any step length: stationary
        else:  # a chord step that does not descend: the full step from q
            _fk_cost(ws.cq, ws.sq, ws.Rc, ws.tc, meas, w, tree, mk, ws)
            _normal(meas, w, tree, mk, split, ws)
            fresh = True


# ------------------------------------------------------------ frames
@njit(cache=True, inline="always")
def _warm_start(q_warm, meas, w, tree, mk, split, ws):
    """Start a frame at ``q = q_warm``, ``C = I``: its markers (also ``Ya``), cost, normal equations.

    Parameters
    ----------
    q_warm : (nj,) ndarray
        The warm start [rad].
    meas, w, tree, mk, split
        As in :func:`palm_frames`.
    ws : PalmWork
        Receives the pose, its kinematics and its normal equations.

    Returns
    -------
    float
        The cost at the warm start.
    """
    q, cq, sq, Rc, tc, Y, Ya = ws.q, ws.cq, ws.sq, ws.Rc, ws.tc, ws.Y, ws.Ya
    for j in range(q.shape[0]):
        q[j] = q_warm[j]
        cq[j] = np.cos(q[j])
        sq[j] = np.sin(q[j])
    for a in range(3):
        tc[a] = 0.0
        for c in range(3):
            Rc[a, c] = 1.0 if a == c else 0.0
    F = _fk_cost(cq, sq, Rc, tc, meas, w, tree, mk, ws)
    for k in range(Y.shape[0]):
        for a in range(3):
            Ya[k, a] = Y[k, a]
    _normal(meas, w, tree, mk, split, ws)
    return F


@njit(cache=True, inline="always")
def _write_frame(t, it, meas, ws, out):
    """Frame ``t`` of the outputs: angles, correction, all determined, residuals [m], converged.

    Parameters
    ----------
    t, it : int
        The frame and its iterations.
    meas : (M, 3) ndarray
        The frame's markers [m].
    ws : PalmWork
        The solution ``q``, ``Rc``, ``tc`` and its markers ``Ya``.
    out : KOut
        Written in place.
    """
    q, Rc, tc, Ya = ws.q, ws.Rc, ws.tc, ws.Ya
    Q, Cout, resid, det = out.Q, out.C, out.resid, out.det
    for j in range(q.shape[0]):
        Q[t, j] = q[j]
    for v in range(det.shape[1]):
        det[t, v] = True
    for a in range(3):
        Cout[t, a, 3] = tc[a]
        for c in range(3):
            Cout[t, a, c] = Rc[a, c]
    for k in range(Ya.shape[0]):
        e = 0.0
        for a in range(3):
            e += (Ya[k, a] - meas[k, a]) ** 2
        resid[t, k] = np.sqrt(e)
    out.iters[t] = it
    out.conv[t] = True


@njit(cache=True)
def palm_frames(t0, frames, q_warm, tree, mk, cfg, split, out):
    """Solve frames ``t0, t0 + 1, ...`` (free root) until one needs the whole-tree attempts.

    Parameters
    ----------
    t0 : int
        First frame.
    frames, tree, mk, cfg, out
        As in :func:`mocap2joints.ik._kernel.solve_batch` (free root, ``tree.r0 == 6``).
    q_warm : (nj,) ndarray
        Warm start [rad], updated with every solved frame.
    split : KSplit
        The chains (child subtrees of the root).

    Returns
    -------
    int
        The first frame not solved (``T``: all were); frames before it are written to
        ``out`` as the whole-tree solver would (angles, palm correction, residuals [m],
        iterations, converged, all variables determined).
    """
    nj = tree.jparent.shape[0]
    M = mk.mjoint.shape[0]
    depth = mk.chain.shape[1]
    n = 6 + nj
    ws = PalmWork(np.zeros((nj + 1, 3, 3)), np.zeros((nj + 1, 3)), np.zeros((nj, 3)),
                  np.zeros((M, 3)), np.zeros((M, 3)),
                  np.zeros(nj), np.zeros(nj), np.zeros(nj), np.zeros(nj), np.zeros(nj),
                  np.zeros(nj), np.eye(3), np.zeros(3), np.eye(3), np.zeros(3),
                  np.zeros((2, 3, 3)), np.zeros((depth, 3)), np.zeros(depth, np.int64),
                  np.zeros((nj, nj)), np.zeros((6, nj)), np.zeros((6, 6)), np.zeros(10),
                  np.zeros(n), np.zeros((nj, nj)), np.zeros((8, max(nj, 6))), np.zeros((6, 6)),
                  np.zeros(max(nj, 6)), np.zeros(n), np.zeros(n), np.zeros(n),
                  np.zeros(nj, np.bool_), np.ascontiguousarray(tree.lo[6:]),
                  np.ascontiguousarray(tree.hi[6:]))
    return _frames(t0, frames, q_warm, tree, mk, cfg, split, out, ws)


@njit(cache=True, _nrt=False,  # type: ignore[call-overload]  # numba option, not in its stubs
      fastmath={"reassoc", "contract"})
def _frames(t0, frames, q_warm, tree, mk, cfg, split, out, ws):
    """:func:`palm_frames` on the scratch arrays ``ws`` (compiled without reference counts).

    Parameters
    ----------
    t0, frames, q_warm, tree, mk, cfg, split, out
        As in :func:`palm_frames`.
    ws : PalmWork
        The scratch arrays (belonging to the caller).

    Returns
    -------
    int
        The first frame not solved, as :func:`palm_frames`.
    """
    meas_all, w_all, partial = frames.meas, frames.w, frames.partial
    T = meas_all.shape[0]
    q = ws.q
    for t in range(t0, T):
        if partial[t]:
            return t
        meas = meas_all[t]
        w = w_all[t]
        F = _warm_start(q_warm, meas, w, tree, mk, split, ws)
        if not _clearly_determined(split.cj, ws):
            return t
        converged, it = _lm(F, meas, w, tree, mk, cfg, split, ws)
        if not converged or not acceptable(ws.Ya, meas, w, cfg.max_rms, cfg.max_marker):
            return t
        for j in range(q.shape[0]):
            q_warm[j] = q[j]
        _write_frame(t, it, meas, ws, out)
    return T
