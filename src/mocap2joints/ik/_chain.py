"""Compiled per-chain IK of a fixed-root block: every finger its own small bounded LM.

With the root (palm) pose given, ``F = 1/2 sum_k w_k ||p_k(q) - m_k||^2`` is a sum over
the chains (the child subtrees of the root) plus the constant cost of the markers on
the root, so the joints' normal matrix is block-diagonal by chain and each chain is a
least-squares problem of its own: 2-4 angles, a few markers, a dense normal matrix.
:func:`chain_frames` runs, chain by chain, the whole-tree LM of
:mod:`mocap2joints.ik._kernel` (Marquardt scaling ``H + lambda diag(H)``, Nielsen's
damping update, active-set box step, the same stopping tests), so it reaches the same
optimum; every chain stops when it has converged and a step costs that chain's
kinematics only.

The steps are small functions: :func:`_chain_lm` the LM of one chain, made of
:func:`_fk_cost` (its kinematics and cost), :func:`_normal` (its normal equations),
:func:`_determined` (the determination test at the warm start), :func:`_next_trial`
(damped steps until one is worth a trial), :func:`_box_step` and :func:`_damped_solve`
(one box-constrained step).  They take whole arrays and index ranges, never slices.

Where a step's time goes (measured on the bundled hand, 3.3 / 4.6 LM trials per chain
and frame noise-free / at 0.5 mm): the chain's kinematics, its normal equations and the
damped solve, about a third each.  So a trial takes the cosines and sines of its angles
from the accepted ones by the angle-addition formulas
(:func:`~mocap2joints.ik._kinematics.sincos_step`: one ``cos`` / ``sin`` per joint and
frame, not per trial), a joint hanging from the (identity) root skips the parent's
product, a chain of at most 4 joints sums its normal equations in scalars
(:func:`_normal_small`: no scatter through memory), and the damped system is factorised
as ``L D L^T`` (no square roots), the determination test scaling by ``1 / sqrt(H_vv)``
once per variable.
Numba reference-counts every array it binds to a name, hands to a function or reads
from a tuple (an atomic operation each, which would cost more than the arithmetic of a
3-joint chain); so :func:`chain_frames` allocates the scratch arrays and hands them
to :func:`_frames`, compiled without numba's reference counting (``_nrt=False``: it
allocates nothing, the arrays belong to the caller).  The chains' LM of one frame
(:func:`_chains_lm`) is compiled on its own, also without reference counts, and the
steps are inlined into it (``inline="always"``): numba inlines at the level of its
own IR and types the result again, so inlining it into the frame loop made the first
compile twice as long (53 s against 25 s for this module on an idle core).
One call per frame, not one per chain: each call passes every array of its bundles.

A frame it cannot settle (a missing or zero-weight marker, a chain that does not
converge, a fit that is not acceptable, a doubt about the determination of a joint at
the warm start) stops the run: the caller solves it with the whole-tree attempts (warm
start, then cold restarts) and resumes after it, so such frames get exactly the result
of the whole-tree solver.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from mocap2joints.ik._arrowhead import add_chain_block
from mocap2joints.ik._box import clamp_to_box, held_at_bound, onto_box
from mocap2joints.ik._kinematics import (
    acceptable,
    joint_column,
    joint_frame_cs,
    marker_at,
    sincos_step,
    sq_residual,
    write_solved,
)
from mocap2joints.ik._linalg import (
    DIAG_TOL,
    RANK_TOL,
    damp_after_accept,
    damp_harder,
    damping_floor,
    diag_max,
)

__all__ = ["chain_frames", "ChainWork"]

#: Scratch of :func:`chain_frames`: joint frames Rw (nj, 3, 3) / ow (nj, 3) (the root is
#: the identity and is never read: its markers sit where the model puts them), world axes
#: aw (nj, 3), markers Y (M, 3) at the trial and Ya at the
#: accepted angles q (nj,) with their cosines cq and sines sq, trial angles qt, ct, st (nj,), a
#: marker's columns Jc (depth, 3) and their variables idx (depth,), normal matrix H and factor
#: A (depth, depth), gradient g, right-hand side b, step d, held variables act, inverse pivots
#: dinv (depth,).
ChainWork = namedtuple("ChainWork", "Rw ow aw Y Ya q qt cq sq ct st Jc idx H A g b d act dinv")

LAMBDA_MAX = 1e12  # as in the whole-tree kernel
FTINY = 1e-30      # a cost this small is an exact fit

# outcome of _next_trial
TRIAL = 0          # a trial point is in qt
CONVERGED = 1      # a stopping test is met
GAVE_UP = 2        # no step (iteration limit, or no positive definite damping)


@njit(cache=True, inline="always")
def _fk_cost(j0, j1, m0, m1, ct, st, meas, w, jparent, Rp, tp, ax, mjoint, moff, cmidx, Rw, ow,
             aw, Y):
    """Cost ``0.5 sum w_k ||Y_k - m_k||^2`` of the chain's markers at the trial angles.

    The angles are given by their cosines ``ct`` and sines ``st``.  The chain's joints
    ``j0 .. j1 - 1`` get their frames (``Rw``, ``ow``, ``aw``; the root is the identity, so
    a joint hanging from it takes its placement as it is) and its markers ``cmidx[m0:m1]``
    their positions ``Y`` (markers with ``w = 0`` cost nothing).
    """
    for j in range(j0, j1):
        p = jparent[j]
        if p < 0:
            _root_joint_frame(j, ct[j], st[j], Rp, tp, ax, Rw, ow, aw)
        else:
            joint_frame_cs(j, p, ct[j], st[j], Rp, tp, ax, Rw, ow, aw)
    Ft = 0.0
    for i in range(m0, m1):
        k = cmidx[i]
        marker_at(k, mjoint[k], Rw, ow, moff, Y)
        if w[k] > 0.0:
            Ft += w[k] * sq_residual(k, Y, meas)
    return Ft * 0.5


@njit(cache=True, inline="always")
def _root_joint_frame(j, c, s, Rp, tp, ax, Rw, ow, aw):
    """Frame of joint ``j`` hanging from the identity root: ``Rp_j Rot(ax_j, q)``, ``tp_j``.

    :func:`mocap2joints.ik._kinematics.joint_frame_cs` with the parent's product left out.
    """
    x, y, z = ax[j, 0], ax[j, 1], ax[j, 2]
    v = 1.0 - c
    for a in range(3):
        m0, m1, m2 = Rp[j, a, 0], Rp[j, a, 1], Rp[j, a, 2]
        wa = m0 * x + m1 * y + m2 * z
        aw[j, a] = wa
        ow[j, a] = tp[j, a]
        Rw[j, a, 0] = c * m0 + s * (m1 * z - m2 * y) + v * wa * x
        Rw[j, a, 1] = c * m1 + s * (m2 * x - m0 * z) + v * wa * y
        Rw[j, a, 2] = c * m2 + s * (m0 * y - m1 * x) + v * wa * z


@njit(cache=True, inline="always")
def _normal(j0, n, m0, m1, meas, w, jparent, mjoint, cmidx, Y, ow, aw, Jc, idx, H, g):
    """Gauss-Newton system of the chain: ``H = J^T W J`` (dense n x n), ``g = J^T W r``.

    From the kinematics in ``Y``, ``ow``, ``aw``; variable ``v`` is joint ``j0 + v``.  A
    marker's columns are ``a_j x (y - o_j)`` for the joints from its own up to the root.
    Chains of at most 4 joints (every finger) take :func:`_normal_small`.
    """
    if n <= 4:
        _normal_small(j0, n, m0, m1, meas, w, jparent, mjoint, cmidx, Y, ow, aw, H, g)
        return
    for a in range(n):
        g[a] = 0.0
        for c in range(n):
            H[a, c] = 0.0
    for i in range(m0, m1):
        k = cmidx[i]
        wk = w[k]
        if wk <= 0.0:
            continue
        y0, y1, y2 = Y[k, 0], Y[k, 1], Y[k, 2]
        r0, r1, r2 = y0 - meas[k, 0], y1 - meas[k, 1], y2 - meas[k, 2]
        nc = 0
        j = mjoint[k]
        while j >= 0:
            Jc[nc, 0], Jc[nc, 1], Jc[nc, 2] = joint_column(j, y0, y1, y2, ow, aw)
            idx[nc] = j - j0
            nc += 1
            j = jparent[j]
        for a in range(nc):
            g[idx[a]] += wk * (Jc[a, 0] * r0 + Jc[a, 1] * r1 + Jc[a, 2] * r2)
        add_chain_block(wk, nc, Jc, idx, H)


@njit(cache=True, inline="always")
def _normal_small(j0, n, m0, m1, meas, w, jparent, mjoint, cmidx, Y, ow, aw, H, g):
    """:func:`_normal` of a chain of ``n <= 4`` joints, its sums in scalars.

    Every marker has four columns (zero for the joints that do not move it), so the ten
    entries of ``H`` and four of ``g`` are accumulated in registers, with no scatter
    through memory; the sums are those of :func:`_normal` (the same terms in the same
    order, plus exact zeros).
    """
    g0 = g1 = g2 = g3 = 0.0
    h00 = h01 = h02 = h03 = h11 = h12 = h13 = h22 = h23 = h33 = 0.0
    for i in range(m0, m1):
        k = cmidx[i]
        wk = w[k]
        if wk <= 0.0:
            continue
        y0, y1, y2 = Y[k, 0], Y[k, 1], Y[k, 2]
        r0, r1, r2 = y0 - meas[k, 0], y1 - meas[k, 1], y2 - meas[k, 2]
        a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = a30 = a31 = a32 = 0.0
        j = mjoint[k]
        while j >= 0:
            c0, c1, c2 = joint_column(j, y0, y1, y2, ow, aw)
            v = j - j0
            if v == 0:
                a00, a01, a02 = c0, c1, c2
            elif v == 1:
                a10, a11, a12 = c0, c1, c2
            elif v == 2:
                a20, a21, a22 = c0, c1, c2
            else:
                a30, a31, a32 = c0, c1, c2
            j = jparent[j]
        g0 += wk * (a00 * r0 + a01 * r1 + a02 * r2)
        g1 += wk * (a10 * r0 + a11 * r1 + a12 * r2)
        g2 += wk * (a20 * r0 + a21 * r1 + a22 * r2)
        g3 += wk * (a30 * r0 + a31 * r1 + a32 * r2)
        h00 += wk * (a00 * a00 + a01 * a01 + a02 * a02)
        h01 += wk * (a00 * a10 + a01 * a11 + a02 * a12)
        h02 += wk * (a00 * a20 + a01 * a21 + a02 * a22)
        h03 += wk * (a00 * a30 + a01 * a31 + a02 * a32)
        h11 += wk * (a10 * a10 + a11 * a11 + a12 * a12)
        h12 += wk * (a10 * a20 + a11 * a21 + a12 * a22)
        h13 += wk * (a10 * a30 + a11 * a31 + a12 * a32)
        h22 += wk * (a20 * a20 + a21 * a21 + a22 * a22)
        h23 += wk * (a20 * a30 + a21 * a31 + a22 * a32)
        h33 += wk * (a30 * a30 + a31 * a31 + a32 * a32)
    g[0] = g0
    H[0, 0] = h00
    if n > 1:
        g[1] = g1
        H[0, 1] = H[1, 0] = h01
        H[1, 1] = h11
    if n > 2:
        g[2] = g2
        H[0, 2] = H[2, 0] = h02
        H[1, 2] = H[2, 1] = h12
        H[2, 2] = h22
    if n > 3:
        g[3] = g3
        H[0, 3] = H[3, 0] = h03
        H[1, 3] = H[3, 1] = h13
        H[2, 3] = H[3, 2] = h23
        H[3, 3] = h33


@njit(cache=True, inline="always")
def _accept(j0, j1, m0, m1, cmidx, qt, ct, st, Y, q, cq, sq, Ya):
    """Take the trial: angles ``q <- qt`` (cosines, sines) and the chain's markers ``Ya <- Y``."""
    for j in range(j0, j1):
        q[j] = qt[j]
        cq[j] = ct[j]
        sq[j] = st[j]
    for i in range(m0, m1):
        k = cmidx[i]
        for a in range(3):
            Ya[k, a] = Y[k, a]


@njit(cache=True, inline="always")
def _determined(n, H, A, r, hmax, hmin):
    """Determination test of the chain at the warm start, as the whole-tree kernel decides it.

    Every diagonal of ``H`` > 0 (and, checked by the caller over all chains, > DIAG_TOL
    times the largest) and every pivot of the unit-diagonal matrix, in the tree
    factorisation's order (last variable first), >= RANK_TOL.  ``hmax`` / ``hmin`` are the
    largest / smallest diagonal so far.  Returns (determined, hmax, hmin); ``A`` and ``r``
    are scratch.
    """
    for a in range(n):
        hmax = max(hmax, H[a, a])
        hmin = min(hmin, H[a, a])
    if not hmin > 0.0:
        return False, hmax, hmin
    for a in range(n):
        r[a] = 1.0 / np.sqrt(H[a, a])
    for a in range(n):
        for c in range(n):
            A[a, c] = H[a, c] * r[a] * r[c]
    for kk in range(n - 1, -1, -1):
        piv = A[kk, kk]
        if not piv >= RANK_TOL:
            return False, hmax, hmin
        ip = 1.0 / piv
        for a in range(kk):
            f = A[a, kk] * ip
            for c in range(a + 1):
                A[a, c] -= f * A[c, kk]
                A[c, a] = A[a, c]
    return True, hmax, hmin


@njit(cache=True, inline="always")
def _damped_solve(n, H, act, lam, floor, A, dinv, b):
    """Solve ``(H + lam max(diag H, floor)) x = b`` on the free variables, in place in ``b``.

    Held variables (``act``) get the identity row (their ``b`` is 0).  Factorised as
    ``L D L^T`` (no square roots): ``A`` receives ``L`` below its diagonal and ``L D`` above
    it, ``dinv`` the inverse pivots.  Returns False when the damped free block is not
    positive definite (a pivot <= 0).
    """
    for i in range(n):
        if act[i]:
            for j in range(i):
                A[i, j] = 0.0
                A[j, i] = 0.0
            dinv[i] = 1.0
            continue
        for j in range(i):
            if act[j]:
                A[i, j] = 0.0
                A[j, i] = 0.0
                continue
            u = H[i, j]
            for kk in range(j):
                u -= A[kk, i] * A[j, kk]
            A[j, i] = u
            A[i, j] = u * dinv[j]
        dd = H[i, i] + lam * max(H[i, i], floor)
        for kk in range(i):
            dd -= A[kk, i] * A[i, kk]
        if not dd > 0.0:
            return False
        dinv[i] = 1.0 / dd
    for i in range(n):
        sv = b[i]
        for kk in range(i):
            sv -= A[i, kk] * b[kk]
        b[i] = sv
    for i in range(n - 1, -1, -1):
        sv = b[i] * dinv[i]
        for kk in range(i + 1, n):
            sv -= A[kk, i] * b[kk]
        b[i] = sv
    return True


@njit(cache=True, inline="always")
def _box_step(j0, n, q, lo, hi, H, g, lam, act, d, b, A, dinv):
    """Box-constrained damped step ``d`` of the chain (active set, clamp and re-solve).

    Variables on a bound whose gradient points outwards are held; the damped system is
    solved for the others; a variable whose step would leave its box is moved exactly
    onto the bound, held, and the rest re-solved, until the step is feasible.  Returns
    False when the damped matrix is not positive definite.
    """
    floor = damping_floor(diag_max(H, n))
    for v in range(n):
        d[v] = 0.0
        act[v] = held_at_bound(q[j0 + v], lo[j0 + v], hi[j0 + v], g[v])
    moved = False
    for _round in range(n + 1):
        for v in range(n):  # b = -g - H[:, held] d[held] (only clamped moves are nonzero)
            if act[v]:
                b[v] = 0.0
                continue
            if moved:
                d[v] = 0.0
            sv = -g[v]
            if moved:
                for u in range(n):
                    if act[u]:
                        sv -= H[v, u] * d[u]
            b[v] = sv
        if not _damped_solve(n, H, act, lam, floor, A, dinv, b):
            return False
        new = False
        for v in range(n):
            if act[v]:
                continue
            x, hit = clamp_to_box(q[j0 + v], b[v], lo[j0 + v], hi[j0 + v])
            if hit:
                act[v] = True
                new = True
            d[v] = x
        if not new:
            break
        moved = True
    return True


@njit(cache=True, inline="always")
def _predicted(n, H, g, d):
    """(largest |d_v|, decrease of the undamped model ``-(g.d + d.H.d / 2)``) of the step."""
    smax = 0.0
    pred = 0.0
    for v in range(n):
        smax = max(smax, abs(d[v]))
        hd = 0.0
        for u in range(n):
            hd += H[v, u] * d[u]
        pred -= d[v] * (g[v] + 0.5 * hd)
    return smax, pred


@njit(cache=True, inline="always")
def _next_trial(j0, n, q, qt, cq, sq, ct, st, lo, hi, H, g, F, lam, nu, it, cfg, act, d, b, A,
                dinv):
    """Damped steps from ``q`` until one is worth a trial, or a stopping test is met.

    Returns (outcome, lam, nu, pred): ``TRIAL`` with the trial angles in ``qt`` (inside
    the box, clamped moves exactly on their bound; their cosines and sines in ``ct``,
    ``st``, from ``cq``, ``sq`` by :func:`~mocap2joints.ik._kinematics.sincos_step`) and the
    model decrease ``pred``;
    ``CONVERGED`` (negligible step or gain, or no descent at any damping); ``GAVE_UP``
    (iteration limit, or no damping makes the matrix positive definite).
    """
    while it < cfg.max_iter:
        if not _box_step(j0, n, q, lo, hi, H, g, lam, act, d, b, A, dinv):
            lam, nu = damp_harder(lam, nu, 1e-3)
            if lam > LAMBDA_MAX:
                return GAVE_UP, lam, nu, 0.0
            continue
        smax, pred = _predicted(n, H, g, d)
        if smax <= cfg.tol_step or 0.0 < pred <= cfg.tol_cost * F:
            return CONVERGED, lam, nu, pred
        if not pred > 0.0:  # no model decrease (a clamped move): damp harder
            lam, nu = damp_harder(lam, nu, 1e-3)
            if lam > LAMBDA_MAX:
                return CONVERGED, lam, nu, pred
            continue
        for v in range(n):
            j = j0 + v
            qt[j] = onto_box(q[j], d[v], act[v], lo[j], hi[j])
            ct[j], st[j] = sincos_step(cq[j], sq[j], qt[j] - q[j])
        return TRIAL, lam, nu, pred
    return GAVE_UP, lam, nu, 0.0


@njit(cache=True, inline="always")
def _chain_lm(ch, meas, w, tree, mk, cfg, split, ws, hmax, hmin):
    """Bounded LM of chain ``ch`` from the angles ``q`` (updated in place).

    ``ws`` (:data:`ChainWork`) holds the angles ``q`` and receives in ``Ya`` the chain's
    markers at the solution.  Returns (settled, iterations, hmax, hmin): ``settled`` is
    False when the chain is not clearly determined at the warm start or does not
    converge; ``hmax`` / ``hmin`` as in :func:`_determined`.
    """
    jparent, Rp, tp, ax, lo, hi = tree.jparent, tree.Rp, tree.tp, tree.ax, tree.lo, tree.hi
    mjoint, moff, cmidx = mk.mjoint, mk.moff, split.cmidx
    Rw, ow, aw, Y, Ya, q, qt, cq, sq, ct, st, Jc, idx, H, A, g, b, d, act, dinv = ws
    j0, j1, m0, m1 = split.cj[ch], split.cj[ch + 1], split.cm[ch], split.cm[ch + 1]
    n = j1 - j0
    F = _fk_cost(j0, j1, m0, m1, cq, sq, meas, w, jparent, Rp, tp, ax, mjoint, moff, cmidx,
                 Rw, ow, aw, Y)
    for i in range(m0, m1):
        k = cmidx[i]
        for a in range(3):
            Ya[k, a] = Y[k, a]
    _normal(j0, n, m0, m1, meas, w, jparent, mjoint, cmidx, Y, ow, aw, Jc, idx, H, g)
    ok, hmax, hmin = _determined(n, H, A, dinv, hmax, hmin)
    if not ok:
        return False, 0, hmax, hmin
    if F <= FTINY:
        return True, 0, hmax, hmin
    lam = cfg.damping
    nu = 2.0
    it = 0
    while True:
        outcome, lam, nu, pred = _next_trial(j0, n, q, qt, cq, sq, ct, st, lo, hi, H, g, F, lam,
                                             nu, it, cfg, act, d, b, A, dinv)
        if outcome != TRIAL:
            return outcome == CONVERGED, it, hmax, hmin
        Ft = _fk_cost(j0, j1, m0, m1, ct, st, meas, w, jparent, Rp, tp, ax, mjoint, moff, cmidx,
                      Rw, ow, aw, Y)
        it += 1
        if Ft < F:  # accepted: Nielsen's damping update from the gain ratio
            lam = damp_after_accept(lam, F, Ft, pred)
            nu = 2.0
            dF = F - Ft
            Fold = F
            F = Ft
            _accept(j0, j1, m0, m1, cmidx, qt, ct, st, Y, q, cq, sq, Ya)
            if F <= FTINY or dF <= cfg.tol_cost * Fold:
                return True, it, hmax, hmin
            _normal(j0, n, m0, m1, meas, w, jparent, mjoint, cmidx, Y, ow, aw, Jc, idx, H, g)
        else:
            lam, nu = damp_harder(lam, nu, 1e-3 if lam == 0.0 else 0.0)
            if lam > LAMBDA_MAX:
                return True, it, hmax, hmin  # no descent at any step length: stationary


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _chains_lm(meas, w, tree, mk, cfg, split, ws):
    """Every chain's LM (:func:`_chain_lm`) on one frame, from the angles ``ws.q``.

    Returns (settled, iterations summed over the chains): ``settled`` is False as soon
    as a chain is not, or when the smallest diagonal of ``J^T W J`` at the warm start
    (all chains) is not clearly above the largest (:data:`DIAG_TOL`).
    """
    total = 0
    hmax = 0.0
    hmin = np.inf
    for ch in range(split.cj.shape[0] - 1):
        ok, it, hmax, hmin = _chain_lm(ch, meas, w, tree, mk, cfg, split, ws, hmax, hmin)
        total += it
        if not ok:
            return False, total
    return hmin > DIAG_TOL * hmax, total


@njit(cache=True, inline="always")
def _write_frame(t, q, meas, Ya, out):
    """Frame ``t`` of the outputs: angles, identity correction, all determined, residuals [m]."""
    write_solved(t, q, meas, Ya, out)
    for a in range(3):
        for c in range(4):
            out.C[t, a, c] = 1.0 if a == c else 0.0


@njit(cache=True)
def chain_frames(t0, frames, q_warm, tree, mk, cfg, split, out):
    """Solve frames ``t0, t0 + 1, ...`` chain by chain until one needs the whole tree.

    Parameters
    ----------
    t0 : int
        First frame.
    frames, tree, mk, cfg, out
        As in :func:`mocap2joints.ik._kernel.solve_batch` (fixed root, ``tree.r0 == 0``).
    q_warm : (nj,) warm start [rad], updated with every solved frame.
    split : KSplit
        The chains.

    Returns
    -------
    int
        The first frame not solved (``T``: all were); frames before it are written to
        ``out`` as the whole-tree solver would (angles, identity correction, residuals
        [m], iterations summed over the chains, converged, all variables determined).
    """
    nj = tree.jparent.shape[0]
    M = mk.mjoint.shape[0]
    D = split.depth
    ws = ChainWork(np.zeros((nj, 3, 3)), np.zeros((nj, 3)), np.zeros((nj, 3)),
                   np.zeros((M, 3)), np.zeros((M, 3)), np.zeros(nj), np.zeros(nj),
                   np.zeros(nj), np.zeros(nj), np.zeros(nj), np.zeros(nj),
                   np.zeros((D, 3)), np.zeros(D, np.int64), np.zeros((D, D)), np.zeros((D, D)),
                   np.zeros(D), np.zeros(D), np.zeros(D), np.zeros(D, np.bool_), np.zeros(D))
    return _frames(t0, frames, q_warm, tree, mk, cfg, split, out, ws)


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _frames(t0, frames, q_warm, tree, mk, cfg, split, out, ws):
    """:func:`chain_frames` on the scratch arrays ``ws`` (compiled without reference counts)."""
    meas_all, w_all, partial = frames.meas, frames.w, frames.partial
    Ya, q, cq, sq = ws.Ya, ws.q, ws.cq, ws.sq
    T = meas_all.shape[0]
    nj = q.shape[0]
    for k in range(Ya.shape[0]):  # markers on the root: where the model puts them, every frame
        if mk.mjoint[k] < 0:
            for a in range(3):
                Ya[k, a] = mk.moff[k, a]
    for t in range(t0, T):
        if partial[t]:
            return t
        meas = meas_all[t]
        w = w_all[t]
        for j in range(nj):
            q[j] = q_warm[j]
            cq[j] = np.cos(q[j])
            sq[j] = np.sin(q[j])
        ok, total = _chains_lm(meas, w, tree, mk, cfg, split, ws)
        if not ok:
            return t
        if not acceptable(Ya, meas, w, cfg.max_rms, cfg.max_marker):
            return t
        for j in range(nj):
            q_warm[j] = q[j]
        _write_frame(t, q, meas, Ya, out)
        out.iters[t] = total
        out.conv[t] = True
    return T
