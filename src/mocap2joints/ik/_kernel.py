"""Compiled (numba) inner loop of the inverse kinematics: bounded LM with restarts, per frame.

Everything here works on the typed bundles of :mod:`mocap2joints.ik._bundles`, packed
from :attr:`HandModel.tree` by :func:`~mocap2joints.ik._packing.pack_tree`; nothing
calls Pinocchio.  The kinematics live in :mod:`mocap2joints.ik._kinematics`, the
tree-pattern linear algebra in :mod:`mocap2joints.ik._linalg`.  Conventions:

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

import numpy as np
from numba import njit

from mocap2joints.ik._box import clamp_to_box, held_at_bound, onto_box
from mocap2joints.ik._bundles import (
    KFrames,
    KMarkers,
    KOut,
    KSettings,
    KSplit,
    KTrace,
    KTree,
    empty_trace,
)
from mocap2joints.ik._chain import chain_frames
from mocap2joints.ik._kinematics import (
    acceptable,
    cost,
    exp_left,
    eye,
    fk,
    fk_arrays,
    markers,
    markers_arrays,
    normal_arrays,
    sq_residual,
    workspace,
)
from mocap2joints.ik._linalg import (
    damp_after_accept,
    damp_harder,
    damping_floor,
    diag_max,
    ltl,
    ltl_solve,
    sym_mv,
    undetermined,
)
from mocap2joints.ik._packing import PackedTree, pack_tree
from mocap2joints.ik._palm import palm_frames

__all__ = ["PackedTree", "pack_tree", "solve_batch", "KFrames", "KMarkers", "KOut", "KSettings",
           "KSplit", "KTrace", "KTree", "empty_trace"]

LAMBDA_MAX = 1e12      # damping this large without a descent step: stationary (stop)
FTINY = 1e-30          # a cost this small [m^2] is an exact fit

# outcome of _next_trial
TRIAL = 0              # a trial pose is in ws.qt, ws.Rt, ws.tt
CONVERGED = 1          # a stopping test is met
GAVE_UP = 2            # no step (iteration limit, or no positive definite damping)


# ---------------------------------------------------------------- LM pieces
@njit(cache=True)
def step(q, lam, fixed, tree, ws):
    """Box-constrained damped Gauss-Newton step (active set, clamp and re-solve).

    Variables on a bound whose gradient points outwards are held (delta = 0).  The
    damped system ``(H + lam diag(H)) delta = -g`` (``ws.H``, ``ws.g``) is solved for the
    others; any variable whose step would leave its box is moved exactly onto the
    bound, held, and the rest re-solved with that move accounted for, until the step
    is feasible.

    Parameters
    ----------
    q, lam : ndarray, float
        The joint angles (nj,) [rad]; the damping.
    fixed : (nv,) bool ndarray
        Variables not determined by the frame's markers (held).
    tree, ws : KTree, KWork
        The kinematic tree; the workspace (the step goes to ``ws.delta``, the held
        variables to ``ws.act``).

    Returns
    -------
    bool
        False: the damped matrix is not positive definite.
    """
    return _step(q, ws.H, ws.g, lam, fixed, tree.lo, tree.hi, tree.r0, tree.vparent, ws.act,
                 ws.delta, ws.A, ws.rhs, ws.tmp)


@njit(cache=True, inline="always")
def _step_system(H, g, lam, floor, moved, vparent, act, delta, A, rhs, tmp):
    """The damped system of a step on the free variables: matrix ``A`` and ``rhs``.

    Parameters
    ----------
    H, g, lam, floor
        Normal equations (nv, nv), (nv,); damping ``lam max(diag H, floor)``.
    moved : bool
        Some variables were clamped onto a bound (their ``delta`` is the move, held).
    vparent, act, delta : (nv,) ndarray
        The variable tree, the held variables, the step (its free part is zeroed).
    A, rhs, tmp : ndarray
        Receive the damped matrix (held: identity rows, no coupling) and ``-g -
        H[:, held] delta[held]`` (held: 0); ``tmp`` is scratch.
    """
    n = vparent.shape[0]
    if moved:
        for v in range(n):
            if not act[v]:
                delta[v] = 0.0
        sym_mv(H, vparent, delta, tmp)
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


@njit(cache=True)
def _step(q, H, g, lam, fixed, lo, hi, r0, vparent, act, delta, A, rhs, tmp):
    """:func:`step` on the arrays.

    Parameters
    ----------
    q, H, g, lam, fixed
        The joint angles (nj,) [rad], the normal equations (nv, nv), (nv,), the damping,
        the variables held (nv,).
    lo, hi, r0, vparent
        The fields of :class:`KTree`: bounds per variable, first joint variable, tree.
    act, delta, A, rhs, tmp : ndarray
        Receive the held variables and the step (nv,); the factor and the rest scratch.

    Returns
    -------
    bool
        False: the damped matrix is not positive definite.
    """
    n = vparent.shape[0]
    floor = damping_floor(diag_max(H, n))
    for v in range(n):
        delta[v] = 0.0
        act[v] = fixed[v] or (v >= r0 and held_at_bound(q[v - r0], lo[v], hi[v], g[v]))
    for _round in range(n + 1):
        _step_system(H, g, lam, floor, _round > 0, vparent, act, delta, A, rhs, tmp)
        if not ltl(A, vparent):
            return False
        ltl_solve(A, vparent, rhs)
        new = False
        for v in range(n):
            if act[v]:
                continue
            d = rhs[v]
            if v >= r0:
                d, hit = clamp_to_box(q[v - r0], d, lo[v], hi[v])
                act[v] = hit
                new = new or hit
            delta[v] = d
        if not new:
            break
    return True


@njit(cache=True)
def _record(trace, i, F, q, accepted):
    """Entry ``i`` of the LM trace (the caller checks that it has room).

    Parameters
    ----------
    trace, i : KTrace, int
        The trace (written in place) and the entry (0: the start, then the trials).
    F, q, accepted : float, ndarray, bool
        The cost [m^2], the joint angles (nj,) [rad], the trial was accepted.
    """
    trace.cost[i] = F
    trace.q[i, :] = q
    trace.acc[i] = 1 if accepted else 0


@njit(cache=True, inline="always")
def _trial_point(q, Rc, tc, delta, act, lo, hi, r0, qt, Rt, tt, S):
    """Trial pose (qt, Rt, tt) of the step ``delta``, inside the box.

    Parameters
    ----------
    q, Rc, tc, delta, act, lo, hi, r0
        The pose (see :func:`_lm`), the step, held variables and bounds (nv,), the
        first joint variable.
    qt, Rt, tt, S : ndarray
        Receive the trial pose; ``S`` (2, 3, 3) is scratch.
    """
    for j in range(q.shape[0]):
        v = r0 + j
        qt[j] = onto_box(q[j], delta[v], act[v], lo[v], hi[v])
    if r0 > 0:
        exp_left(delta, Rc, tc, Rt, tt, S)
    else:
        Rt[:, :] = Rc
        tt[:] = tc


@njit(cache=True, inline="always")
def _predicted(H, g, delta, tmp, vparent):
    """(largest |step|, decrease of the undamped model) of the step ``delta``.

    Parameters
    ----------
    H, g, delta, tmp, vparent : ndarray
        Normal equations, the step, scratch (nv,), the variable tree.

    Returns
    -------
    tuple
        (``max |delta|``, ``-(g.delta + delta.H.delta / 2)``).
    """
    n = vparent.shape[0]
    dmax = 0.0
    for v in range(n):
        dmax = max(dmax, abs(delta[v]))
    sym_mv(H, vparent, delta, tmp)
    pred = 0.0
    for v in range(n):
        pred -= delta[v] * (g[v] + 0.5 * tmp[v])
    return dmax, pred


@njit(cache=True, inline="always")
def _next_trial(q, Rc, tc, F, lam, nu, it, fixed, tree, cfg, ws):
    """Damped steps from the pose until one is worth a trial, or a stopping test is met.

    Parameters
    ----------
    q, Rc, tc, F : ndarray, float
        The pose (see :func:`_lm`) and its cost [m^2].
    lam, nu, it : float, float, int
        Damping, its growth factor, the trials so far.
    fixed, tree, cfg, ws
        As in :func:`_lm` (``ws`` holds ``H``, ``g`` at the pose; the trial pose goes
        to ``qt``, ``Rt``, ``tt``).

    Returns
    -------
    tuple
        (outcome, lam, nu, pred): ``TRIAL`` (the trial pose in ``ws``, its model decrease
        ``pred``), ``CONVERGED`` (negligible step or gain, or no descent at any damping),
        ``GAVE_UP`` (iteration limit, or no damping makes the matrix positive definite).
    """
    lo, hi, r0, vparent = tree.lo, tree.hi, tree.r0, tree.vparent
    H, g, act, delta, tmp = ws.H, ws.g, ws.act, ws.delta, ws.tmp
    while it < cfg.max_iter:
        if not _step(q, H, g, lam, fixed, lo, hi, r0, vparent, act, delta, ws.A, ws.rhs, tmp):
            lam, nu = damp_harder(lam, nu, 1e-3)
            if lam > LAMBDA_MAX:
                return GAVE_UP, lam, nu, 0.0
            continue
        dmax, pred = _predicted(H, g, delta, tmp, vparent)
        if dmax <= cfg.tol_step or 0.0 < pred <= cfg.tol_cost * F:
            return CONVERGED, lam, nu, pred  # the step, or the gain it promises, is negligible
        if not pred > 0.0:  # no model decrease (a clamped move): damp harder
            lam, nu = damp_harder(lam, nu, 1e-3)
            if lam > LAMBDA_MAX:
                return CONVERGED, lam, nu, pred
            continue
        _trial_point(q, Rc, tc, delta, act, lo, hi, r0, ws.qt, ws.Rt, ws.tt, ws.S)
        return TRIAL, lam, nu, pred
    return GAVE_UP, lam, nu, 0.0


@njit(cache=True, inline="always")
def _pose_cost(q, Rc, tc, meas, w, jparent, Rp, tp, ax, mjoint, moff, Rw, ow, aw, Y):
    """Kinematics (``Rw``, ``ow``, ``aw``), markers ``Y`` and cost of the pose (q, Rc, tc).

    Parameters
    ----------
    q, Rc, tc, meas, w
        The pose and the frame (see :func:`_lm`).
    jparent, Rp, tp, ax, mjoint, moff
        The fields of :class:`KTree` and :class:`KMarkers`.
    Rw, ow, aw, Y : ndarray
        Receive the joint frames and the markers [m].

    Returns
    -------
    float
        ``1/2 sum_k w_k ||Y_k - meas_k||^2`` [m^2].
    """
    fk_arrays(q, Rc, tc, jparent, Rp, tp, ax, Rw, ow, aw)
    markers_arrays(Rw, ow, mjoint, moff, Y)
    return cost(Y, meas, w)


@njit(cache=True)
def _lm(q, Rc, tc, meas, w, fixed, tree, mk, cfg, ws, trace, fresh):
    """Bounded LM on one frame from the pose (q, Rc, tc), updated in place.

    Parameters
    ----------
    q, Rc, tc, meas, w, fixed : ndarray
        The pose: joint angles (nj,) [rad], palm correction (3, 3), (3,) [m]; the frame's
        markers (M, 3) [m] and weights (M,); the variables held (nv,).
    tree, mk, cfg, ws, trace, fresh
        The bundles; the workspace (it holds the kinematics at the returned point); a
        trace recording trials while it has room (entry 0 = start); the workspace
        already holds the kinematics and normal equations at the start.

    Returns
    -------
    tuple
        (cost [m^2], iterations, converged).
    """
    jparent, Rp, tp, ax, r0, vparent = tree[:6]
    mjoint, moff, chain, chain_len = mk
    Rw, ow, aw, Y, Jc, H, g = ws.Rw, ws.ow, ws.aw, ws.Y, ws.Jc, ws.H, ws.g
    qt, Rt, tt = ws.qt, ws.Rt, ws.tt
    n_rec = trace.cost.shape[0]
    F = (cost(Y, meas, w) if fresh
         else _pose_cost(q, Rc, tc, meas, w, jparent, Rp, tp, ax, mjoint, moff, Rw, ow, aw, Y))
    if n_rec > 0:
        _record(trace, 0, F, q, True)
    if not fresh:
        normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g)
    if F <= FTINY:
        return F, 0, True
    lam, nu, it, stale = cfg.damping, 2.0, 0, False  # stale: ws at a rejected trial
    while True:
        outcome, lam, nu, pred = _next_trial(q, Rc, tc, F, lam, nu, it, fixed, tree, cfg, ws)
        if outcome != TRIAL:
            break
        Ft = _pose_cost(qt, Rt, tt, meas, w, jparent, Rp, tp, ax, mjoint, moff, Rw, ow, aw, Y)
        it += 1
        if it < n_rec:
            _record(trace, it, Ft, qt, Ft < F)
        stale = not Ft < F
        if stale:
            lam, nu = damp_harder(lam, nu, 1e-3 if lam == 0.0 else 0.0)
            if lam > LAMBDA_MAX:
                outcome = CONVERGED  # no descent from here at any step length: stationary
                break
            continue
        small = F - Ft <= cfg.tol_cost * F  # the actual decrease is negligible
        lam, nu, F = damp_after_accept(lam, F, Ft, pred), 2.0, Ft
        q[:] = qt
        Rc[:, :] = Rt
        tc[:] = tt
        if F <= FTINY or small:
            outcome = CONVERGED
            break
        normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g)
    if stale:
        fk_arrays(q, Rc, tc, jparent, Rp, tp, ax, Rw, ow, aw)
        markers_arrays(Rw, ow, mjoint, moff, Y)
    return F, it, outcome == CONVERGED


# ---------------------------------------------------------------- frames
@njit(cache=True)
def _attempts(meas, w, q_warm, starts, tree, mk, cfg, ws, trace, no_trace):
    """Warm start, then cold restarts until an attempt converges; the pose (ws.q, Rc, tc) is the best.

    The first converged attempt is kept, else the one with the lowest cost; the
    workspace holds the kinematics at the kept pose.

    Parameters
    ----------
    meas, w, q_warm, starts
        The frame (see :func:`_lm`), the warm start (nj,) [rad], cold starts (S, nj).
    tree, mk, cfg, ws
        As in :func:`_lm` (``ws.fixed``: the variables held).
    trace, no_trace : KTrace
        The trace of the first attempt, and an empty one for the others.

    Returns
    -------
    tuple
        (iterations over all attempts, converged).
    """
    q, Rc, tc, fixed, r0 = ws.q, ws.Rc, ws.tc, ws.fixed, tree.r0
    qbest, Rbest, tbest, Y = ws.qbest, ws.Rbest, ws.tbest, ws.Y
    best = np.inf
    best_conv = False
    total = 0
    n_att = 1 + min(cfg.restarts, starts.shape[0])
    for att in range(n_att):
        if att == 0:
            q[:] = q_warm
        else:
            for j in range(q.shape[0]):
                q[j] = q_warm[j] if fixed[r0 + j] else starts[att - 1, j]
        eye(Rc)
        tc[:] = 0.0
        F, it, ok = _lm(q, Rc, tc, meas, w, fixed, tree, mk, cfg, ws,
                        trace if att == 0 else no_trace, att == 0)
        total += it
        ok = ok and acceptable(Y, meas, w, cfg.max_rms, cfg.max_marker)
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
        fk(q, Rc, tc, tree, ws)
        markers(ws, mk)
    return total, best_conv


@njit(cache=True, inline="always")
def _write_frame(t, Q, C, det, resid, q, Rc, tc, fixed, meas, valid, Y):
    """Frame ``t`` of the outputs: angles, correction, determination, residuals [m].

    Parameters
    ----------
    t, Q, C, det, resid
        The frame and the outputs (:class:`KOut`), written in place.
    q, Rc, tc, fixed
        The solution (see :func:`_lm`) and the variables not determined.
    meas, valid, Y : ndarray
        The frame's markers (M, 3) [m], which were measured, the markers at the solution.
    """
    for v in range(fixed.shape[0]):
        det[t, v] = not fixed[v]
    Q[t, :] = q
    for a in range(3):
        C[t, a, 3] = tc[a]
        for b in range(3):
            C[t, a, b] = Rc[a, b]
    for k in range(Y.shape[0]):
        if valid[k]:
            resid[t, k] = np.sqrt(sq_residual(k, Y, meas))


@njit(cache=True, inline="always")
def _any_positive(w):
    """Some marker of the frame has a positive weight.

    Parameters
    ----------
    w : (M,) ndarray
        The frame's weights.
    """
    for k in range(w.shape[0]):
        if w[k] > 0.0:
            return True
    return False


@njit(cache=True, inline="always")
def _reset_frame(t, out):
    """Frame ``t`` of ``out`` before its solve: no iterations, not converged, NaN residuals.

    Parameters
    ----------
    t, out : int, KOut
        The frame and the outputs (nothing determined yet).
    """
    out.iters[t] = 0
    out.conv[t] = False
    for v in range(out.det.shape[1]):
        out.det[t, v] = False
    for k in range(out.resid.shape[1]):
        out.resid[t, k] = np.nan


@njit(cache=True)
def _solve_frame(t, frames, q_warm, starts, tree, mk, cfg, out, ws, trace, no_trace):
    """Frame ``t`` by the whole-tree attempts, from the warm start (then updated).

    Variables the markers do not determine at the warm start are held at it (and, for
    a frame with a missing marker, re-checked at the solution).  A frame without any
    positive weight keeps the warm start and a NaN correction.

    Parameters
    ----------
    t : int
        The frame.
    frames, q_warm, starts, tree, mk, cfg, out
        As in :func:`solve_batch`.
    ws : KWork
        The workspace.
    trace, no_trace : KTrace
        The trace of the frame's first attempt, and an empty one.
    """
    jparent, Rp, tp, ax, r0, vparent = tree[:6]
    mjoint, moff, chain, chain_len = mk
    meas, w = frames.meas[t], frames.w[t]
    Rw, ow, aw, Y, Jc, H, g, A = ws.Rw, ws.ow, ws.aw, ws.Y, ws.Jc, ws.H, ws.g, ws.A
    q, Rc, tc, fixed, fixed2 = ws.q, ws.Rc, ws.tc, ws.fixed, ws.fixed2
    _reset_frame(t, out)
    if not _any_positive(w):
        out.Q[t, :] = q_warm
        out.C[t, :, :] = np.nan
        return
    q[:] = q_warm  # determination at the warm start
    eye(Rc)
    tc[:] = 0.0
    fk_arrays(q, Rc, tc, jparent, Rp, tp, ax, Rw, ow, aw)
    markers_arrays(Rw, ow, mjoint, moff, Y)
    normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g)
    n = vparent.shape[0]
    if undetermined(H, vparent, fixed, A, False) < n:
        total, ok = _attempts(meas, w, q_warm, starts, tree, mk, cfg, ws, trace, no_trace)
        if frames.partial[t]:  # re-check at the solution
            normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g)
            undetermined(H, vparent, fixed2, A, True)
            for v in range(n):
                fixed[v] = fixed[v] or fixed2[v]
        out.iters[t] = total
        out.conv[t] = ok
        q_warm[:] = q
    _write_frame(t, out.Q, out.C, out.det, out.resid, q, Rc, tc, fixed, meas, frames.valid[t], Y)


@njit(cache=True)
def solve_batch(frames, q_warm, starts, tree, mk, cfg, out, trace, split):
    """Solve every frame; warm start from the previous frame, cold restarts if needed.

    With ``split.on`` runs of frames are solved by the split solvers: with a fixed root
    chain by chain (:func:`mocap2joints.ik._chain.chain_frames`), with a free root by the
    whole-tree LM on the arrowhead normal matrix (:func:`mocap2joints.ik._palm.palm_frames`,
    Schur complement on the palm).  A frame they cannot settle goes through the
    whole-tree attempts (:func:`_solve_frame`: warm start, then cold restarts), as
    without them.

    Parameters
    ----------
    frames : KFrames
        The block's markers (zeros where missing) [m], weights, valid and partial masks.
    q_warm : (nj,) ndarray
        First warm start (packed joint order) [rad], updated.
    starts : (S, nj) ndarray
        Cold-restart poses [rad].
    tree, mk, cfg : KTree, KMarkers, KSettings
        The kinematic tree, the marker set, the solver settings.
    out : KOut
        Written in place: ``Q`` (warm value for undetermined joints), ``C`` root
        correction, ``resid`` [m] (NaN where missing), ``iters``, ``conv``, ``det``.
    trace : KTrace
        Debug trace of frame 0's first attempt (empty arrays: off; on: frame 0 is
        solved by the whole tree).
    split : KSplit
        The chains of the tree.
    """
    T = frames.meas.shape[0]
    ws = workspace(tree, mk)
    no_trace = KTrace(np.zeros(0), np.zeros((0, q_warm.shape[0])), np.zeros(0, np.int8))
    t = 0
    while t < T:
        if split.on and not frames.partial[t] and not (t == 0 and trace.cost.shape[0] > 0):
            if tree.r0 == 0:
                t = chain_frames(t, frames, q_warm, tree, mk, cfg, split, out)
            else:
                t = palm_frames(t, frames, q_warm, tree, mk, cfg, split, out)
            if t >= T:
                break
        _solve_frame(t, frames, q_warm, starts, tree, mk, cfg, out, ws,
                     trace if t == 0 else no_trace, no_trace)
        t += 1
