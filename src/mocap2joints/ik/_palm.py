"""Compiled joint-palm IK of a block: the whole-tree LM on the arrowhead normal matrix.

With a free root the variables are the palm twist ``xi`` (6) and the joints; every
marker of a finger depends on the palm and on its own chain only, so the normal matrix
``H = J^T W J`` is an *arrowhead*: a dense 6x6 palm block ``Hpp``, one small dense block
``Hcc`` per chain (2-4 joints) and the couplings ``Hpc`` of the palm with each chain;
chains are not coupled with each other.  The damped system is solved by the Schur
complement on the six palm DoFs (:mod:`mocap2joints.ik._arrowhead`, which also forms
the blocks from the markers).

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

The steps are small functions (:func:`_warm_start`, :func:`_clearly_determined`,
:func:`_lm`, :func:`_next_trial`, :func:`_step`, :func:`_chord_step`, ...).  As in
:mod:`mocap2joints.ik._chain`, :func:`palm_frames` allocates the scratch (:data:`PalmWork`)
for :func:`_frames`, compiled without numba's reference counting (``_nrt=False``: it
allocates nothing).  The steps a frame or an LM iteration calls once
(:func:`_warm_start`, :func:`_clearly_determined`, :func:`_lm`, :func:`_write_frame`,
:func:`_normal`, :func:`_fk_cost`, :func:`_step`, :func:`_chord_step`) are compiled on
their own, without reference counts; the small ones inside them are inlined.  Numba
inlines at the level of its own IR and types the result again, and inlining every
step into the frame loop made the first compile 10x longer (205 s against 21 s for
this module on an idle core) for 4-8 % of this loop's speed.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from mocap2joints.ik._arrowhead import (
    arrow_gradient,
    arrow_mv,
    arrow_normal,
    back_substitute,
    eliminate_chains,
    solve_factored,
)
from mocap2joints.ik._box import clamp_to_box, held_at_bound, onto_box
from mocap2joints.ik._kinematics import (
    acceptable,
    exp_left,
    joint_frame_cs,
    sincos_step,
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


# ------------------------------------------------------------ kinematics and normal equations
@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _fk_cost(cq, sq, Rc, tc, meas, w, tree, mk, ws):
    """Whole-tree FK (root = the palm correction ``C``), markers ``ws.Y`` and the cost.

    Parameters
    ----------
    cq, sq, Rc, tc : ndarray
        The pose: cosines and sines of the joint angles (nj,), ``C`` (3, 3), (3,) [m].
    meas, w, tree, mk
        The frame's markers [m] and weights, the bundles of :func:`palm_frames`.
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


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _normal(meas, w, tree, mk, split, ws):
    """Normal equations at ``ws.Y`` (:func:`mocap2joints.ik._arrowhead.arrow_normal`).

    Parameters
    ----------
    meas, w, tree, mk, split, ws
        The frame's markers [m] and weights, the bundles of :func:`palm_frames`, the scratch.
    """
    arrow_normal(ws.Y, meas, w, ws.ow, ws.aw, tree.jparent, mk.mjoint, split.cj, ws.H, ws.Hpj,
                 ws.Hpp, ws.g, ws.Jc, ws.idx, ws.mom)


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
        Writes ``rhs`` (after clamps 0 for held joints; without, ``-g`` everywhere, the
        elimination masks held joints) and, after clamps, zeros the free part of ``delta``.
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


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _step(lam, cj, ws):
    """Box-constrained damped Gauss-Newton step, as the whole-tree ``_kernel._step``.

    Joints on a bound whose gradient points outwards are held; ``(H + lam diag(H))
    delta = -g`` is solved for the others by the Schur complement; a joint whose step
    would leave its box is moved exactly onto the bound, held, and the rest re-solved.

    Parameters
    ----------
    lam : float
        The damping.
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        The step goes to ``delta`` (palm first), the held joints to ``act``, the
        factorisation of the last solve to ``A``, ``X[0:6]``, ``S``.

    Returns
    -------
    bool
        False: the damped matrix is not positive definite.
    """
    q, lo, hi, g, act, delta, tmp = ws.q, ws.lo, ws.hi, ws.g, ws.act, ws.delta, ws.tmp
    H, Hpp = ws.H, ws.Hpp
    nj = act.shape[0]
    floor = damping_floor(max(diag_max(Hpp, 6), diag_max(H, nj)))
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


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _chord_step(cj, ws):
    """The step ``-(H0 + lam0 diag(H0))^-1 g`` with a factorisation kept from an earlier point.

    Parameters
    ----------
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        ``A``, ``X[0:6]``, ``S``: the factorisation of a step with no joint held
        (:func:`_step`); the step goes to ``delta``.

    Returns
    -------
    bool
        False (``delta`` undefined) when the box has a say: a joint on a bound whose
        gradient points outwards, or a step leaving the box (then the full step).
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


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _clearly_determined(cj, ws):
    """Every variable determined at the warm start, with a margin (see ``MARGIN``).

    The whole tree's test (``_linalg.undetermined``): every diagonal of ``J^T W J`` >
    DIAG_TOL times the largest, and every pivot of the unit-diagonal matrix, in the
    tree's order (every chain's joints, then the palm's Schur complement), >= RANK_TOL.

    Parameters
    ----------
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        Reads the normal equations; clears ``act``; the factorisation is scratch.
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
def _predicted(cj, ws):
    """(largest |step|, model decrease ``-(g.d + d.H.d / 2)``) of the step ``d = ws.delta``.

    Parameters
    ----------
    cj : (C+1,) int ndarray
        The chains.
    ws : PalmWork
        Reads the normal equations and ``delta``; ``tmp`` is scratch.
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
    """The trial pose of the step ``ws.delta`` into ``qt`` (in the box), ``ct``, ``st``, ``Rt``, ``tt``.

    Parameters
    ----------
    ws : PalmWork
        Reads the pose ``q``, ``cq``, ``sq``, ``Rc``, ``tc``, the step and ``act``.
    """
    q, qt, delta, act, lo, hi = ws.q, ws.qt, ws.delta, ws.act, ws.lo, ws.hi
    ct, st, cq, sq = ws.ct, ws.st, ws.cq, ws.sq
    for j in range(q.shape[0]):
        qt[j] = onto_box(q[j], delta[6 + j], act[j], lo[j], hi[j])
        ct[j], st[j] = sincos_step(cq[j], sq[j], qt[j] - q[j])
    exp_left(delta, ws.Rc, ws.tc, ws.Rt, ws.tt, ws.Sx)


@njit(cache=True, inline="always")
def _accept(ws):
    """Take the trial pose in the scratch ``ws``: ``q, cq, sq, Rc, tc <- qt, ct, st, Rt, tt``, ``Ya <- Y``.

    Parameters
    ----------
    ws : PalmWork
    """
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
    F, lam, nu, it : float, float, float, int
        The cost at ``q`` [m^2], the damping and its growth factor, the trials so far.
    fresh, keep : bool
        The normal equations are at ``q`` (else kept from an earlier point; ``g`` is
        always at ``q``); ``A``, ``X[0:6]``, ``S`` factorise a step with no joint held.
    meas, w, tree, mk, cfg, split, ws
        The frame's markers [m] and weights, the bundles of :func:`palm_frames`, the scratch.

    Returns
    -------
    tuple
        (outcome, lam, nu, fresh, keep, smax, pred): ``TRIAL`` (the trial pose in ``ws``,
        its largest step and model decrease), ``CONVERGED`` (negligible step or gain, or
        no descent at any damping), ``GAVE_UP`` (iteration limit, or no damping makes the
        matrix positive definite).
    """
    cj = split.cj
    while it < cfg.max_iter:
        if fresh:
            if not _step(lam, cj, ws):
                lam, nu = damp_harder(lam, nu, 1e-3)
                if lam > LAMBDA_MAX:
                    return GAVE_UP, lam, nu, fresh, keep, 0.0, 0.0
                continue
            keep = True
            for j in range(ws.act.shape[0]):
                keep = keep and not ws.act[j]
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


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _lm(F, meas, w, tree, mk, cfg, split, ws):
    """The whole-tree LM (``_kernel._lm``) from the warm start, with chord steps.

    Parameters
    ----------
    F : float
        The cost at the warm start [m^2] (:func:`_warm_start`).
    meas, w, tree, mk, cfg, split, ws
        The frame's markers [m] and weights, the bundles of :func:`palm_frames`, the scratch.  The pose in
        ``ws`` is updated in place, ``Ya`` receives its markers.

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
                arrow_gradient(ws.Y, meas, w, ws.ow, ws.aw, tree.jparent, mk.mjoint, ws.g)
        elif fresh:
            lam, nu = damp_harder(lam, nu, 1e-3 if lam == 0.0 else 0.0)
            if lam > LAMBDA_MAX:
                return True, it  # no descent at any step length: stationary
        else:  # a chord step that does not descend: the full step from q
            _fk_cost(ws.cq, ws.sq, ws.Rc, ws.tc, meas, w, tree, mk, ws)
            _normal(meas, w, tree, mk, split, ws)
            fresh = True


# ------------------------------------------------------------ frames
@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _warm_start(q_warm, meas, w, tree, mk, split, ws):
    """Start a frame at ``q = q_warm``, ``C = I``: its markers (also ``Ya``), cost, normal equations.

    Parameters
    ----------
    q_warm, meas, w, tree, mk, split, ws
        The frame's markers [m] and weights, the bundles of :func:`palm_frames`, the scratch.

    Returns
    -------
    float
        The cost at the warm start [m^2].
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


@njit(cache=True, _nrt=False)  # type: ignore[call-overload]  # numba option, not in its stubs
def _write_frame(t, it, meas, ws, out):
    """Frame ``t`` of ``out``: angles, correction, all determined, residuals [m], converged.

    Parameters
    ----------
    t, it : int
        The frame and its iterations.
    meas, ws, out
        The frame's markers [m], the scratch (holding the solution), the outputs.
    """
    Rc, tc = ws.Rc, ws.tc
    write_solved(t, ws.q, meas, ws.Ya, out)
    for a in range(3):
        out.C[t, a, 3] = tc[a]
        for c in range(3):
            out.C[t, a, c] = Rc[a, c]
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
    """Run :func:`palm_frames` on the scratch arrays ``ws`` (compiled without reference counts).

    Parameters
    ----------
    t0, frames, q_warm, tree, mk, cfg, split, out
        As in :func:`palm_frames`.
    ws : PalmWork
        The scratch arrays (belonging to the caller).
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
