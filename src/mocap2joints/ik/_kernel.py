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
    workspace,
)
from mocap2joints.ik._linalg import (
    damp_after_accept,
    damp_harder,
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
BOUND_EPS = 1e-12      # a joint this close to a bound [rad] is on it


# ---------------------------------------------------------------- LM pieces
@njit(cache=True)
def step(q, lam, fixed, tree, ws):
    """Box-constrained damped Gauss-Newton step (active set, clamp and re-solve).

    Variables on a bound whose gradient points outwards are held (delta = 0).  The
    damped system ``(H + lam diag(H)) delta = -g`` (``ws.H``, ``ws.g``) is solved for the
    others; any variable whose step would leave its box is moved exactly onto the
    bound, held, and the rest re-solved with that move accounted for, until the step
    is feasible.  The step is left in ``ws.delta``, the held variables in ``ws.act``.
    Returns False when the damped matrix is not positive definite.
    """
    return _step(q, ws.H, ws.g, lam, fixed, tree.lo, tree.hi, tree.r0, tree.vparent, ws.act,
                 ws.delta, ws.A, ws.rhs, ws.tmp)


@njit(cache=True)
def _step(q, H, g, lam, fixed, lo, hi, r0, vparent, act, delta, A, rhs, tmp):
    """:func:`step` on the arrays."""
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
        if not ltl(A, vparent):
            return False
        ltl_solve(A, vparent, rhs)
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
def _record(trace, i, F, q, accepted):
    """Entry ``i`` of the LM trace (the caller checks that it has room)."""
    trace.cost[i] = F
    trace.q[i, :] = q
    trace.acc[i] = 1 if accepted else 0


@njit(cache=True, inline="always")
def _trial_point(q, Rc, tc, delta, act, lo, hi, r0, qt, Rt, tt, S):
    """Trial pose (qt, Rt, tt) of the step ``delta``, inside the box."""
    for j in range(q.shape[0]):
        v = r0 + j
        x = q[j] + delta[v]
        if act[v] and delta[v] != 0.0:  # clamped onto a bound: exactly there
            x = hi[v] if delta[v] > 0.0 else lo[v]
        qt[j] = min(max(x, lo[v]), hi[v])
    if r0 > 0:
        exp_left(delta, Rc, tc, Rt, tt, S)
    else:
        Rt[:, :] = Rc
        tt[:] = tc


@njit(cache=True, inline="always")
def _predicted(H, g, delta, tmp, vparent):
    """(largest |step|, decrease of the undamped model) of the step ``delta``."""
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
def _lm(q, Rc, tc, meas, w, fixed, tree, mk, cfg, ws, trace, fresh):
    """Bounded LM on one frame from (q, Rc, tc), updated in place.

    Returns (cost, iterations, converged).  The workspace holds the kinematics at the
    returned point.  ``fresh``: the workspace already holds the kinematics and normal
    equations at the start point.  When ``trace`` has room, trial costs, trial joint
    angles and acceptance flags are recorded (entry 0 = start).

    The bundles are unpacked once, here: the iterations call the array-level helpers
    (extracting arrays from a bundle inside the loop costs reference counting on every
    call, a third of the kernel's speed).
    """
    jparent, Rp, tp, ax, r0, vparent, lo, hi = tree
    mjoint, moff, chain, chain_len = mk
    Rw, ow, aw, Y, Jc, H, g = ws.Rw, ws.ow, ws.aw, ws.Y, ws.Jc, ws.H, ws.g
    A, rhs, tmp, act, delta = ws.A, ws.rhs, ws.tmp, ws.act, ws.delta
    qt, Rt, tt, S = ws.qt, ws.Rt, ws.tt, ws.S
    n_rec = trace.cost.shape[0]
    if not fresh:
        fk_arrays(q, Rc, tc, jparent, Rp, tp, ax, Rw, ow, aw)
        markers_arrays(Rw, ow, mjoint, moff, Y)
    F = cost(Y, meas, w)
    if n_rec > 0:
        _record(trace, 0, F, q, True)
    if not fresh:
        normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g)
    lam = cfg.damping
    nu = 2.0
    it = 0
    converged = False
    stale = False
    ftiny = 1e-30
    if F <= ftiny:
        return F, it, True
    while it < cfg.max_iter:
        if not _step(q, H, g, lam, fixed, lo, hi, r0, vparent, act, delta, A, rhs, tmp):
            lam, nu = damp_harder(lam, nu, 1e-3)
            if lam > LAMBDA_MAX:
                break
            continue
        dmax, pred = _predicted(H, g, delta, tmp, vparent)
        if dmax <= cfg.tol_step or 0.0 < pred <= cfg.tol_cost * F:
            converged = True  # the step, or the gain it promises, is negligible
            break
        if not pred > 0.0:  # no model decrease (a clamped move): damp harder
            lam, nu = damp_harder(lam, nu, 1e-3)
            if lam > LAMBDA_MAX:
                converged = True
                break
            continue
        _trial_point(q, Rc, tc, delta, act, lo, hi, r0, qt, Rt, tt, S)
        fk_arrays(qt, Rt, tt, jparent, Rp, tp, ax, Rw, ow, aw)
        markers_arrays(Rw, ow, mjoint, moff, Y)
        Ft = cost(Y, meas, w)
        it += 1
        accept = Ft < F
        if it < n_rec:
            _record(trace, it, Ft, qt, accept)
        if accept:
            lam = damp_after_accept(lam, F, Ft, pred)
            nu = 2.0
            dF = F - Ft
            Fold = F
            F = Ft
            q[:] = qt
            Rc[:, :] = Rt
            tc[:] = tt
            stale = False
            if F <= ftiny or dF <= cfg.tol_cost * Fold:
                converged = True
                break
            normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g)
        else:
            stale = True
            lam, nu = damp_harder(lam, nu, 1e-3 if lam == 0.0 else 0.0)
            if lam > LAMBDA_MAX:
                converged = True  # no descent from here at any step length: stationary
                break
    if stale:
        fk_arrays(q, Rc, tc, jparent, Rp, tp, ax, Rw, ow, aw)
        markers_arrays(Rw, ow, mjoint, moff, Y)
    return F, it, converged


# ---------------------------------------------------------------- frames
@njit(cache=True, inline="always")
def _attempts(meas, w, q_warm, starts, tree, mk, cfg, ws, trace, no_trace):
    """Warm start, then cold restarts until an attempt converges; the pose (ws.q, Rc, tc) is the best.

    The first converged attempt is kept, else the one with the lowest cost; the
    workspace holds the kinematics at the kept pose.  Returns (iterations, converged).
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
    """Frame ``t`` of the outputs: angles, correction, determination, residuals [m]."""
    for v in range(fixed.shape[0]):
        det[t, v] = not fixed[v]
    Q[t, :] = q
    for a in range(3):
        C[t, a, 3] = tc[a]
        for b in range(3):
            C[t, a, b] = Rc[a, b]
    for k in range(Y.shape[0]):
        if valid[k]:
            d = 0.0
            for a in range(3):
                d += (Y[k, a] - meas[k, a]) ** 2
            resid[t, k] = np.sqrt(d)


@njit(cache=True, inline="always")
def _any_positive(w):
    """Some marker of the frame has a positive weight."""
    for k in range(w.shape[0]):
        if w[k] > 0.0:
            return True
    return False


@njit(cache=True)
def solve_batch(frames, q_warm, starts, tree, mk, cfg, out, trace, split):
    """Solve every frame; warm start from the previous frame, cold restarts if needed.

    With ``split.on`` runs of frames are solved by the split solvers: with a fixed root
    chain by chain (:func:`mocap2joints.ik._chain.chain_frames`), with a free root by the
    whole-tree LM on the arrowhead normal matrix (:func:`mocap2joints.ik._palm.palm_frames`,
    Schur complement on the palm).  A frame they cannot settle goes through the
    whole-tree attempts (warm start, then cold restarts), as without them.

    Parameters
    ----------
    frames : KFrames
        The block's markers (zeros where missing) [m], weights, valid and partial masks.
    q_warm : (nj,) first warm start (packed joint order) [rad], updated
    starts : (S, nj) cold-restart poses
    tree, mk, cfg : KTree, KMarkers, KSettings
    out : KOut
        Written in place: ``Q`` (warm value for undetermined joints), ``C`` root
        correction, ``resid`` [m] (NaN where missing), ``iters``, ``conv``, ``det``.
    trace : KTrace
        Debug trace of frame 0's first attempt (empty arrays: off; on: frame 0 is
        solved by the whole tree).
    split : KSplit
        The chains of the tree.

    The bundles are unpacked once per block (see :func:`_lm`).
    """
    meas_all, w_all, valid, partial = frames
    Q, C, resid, iters, conv, det = out
    jparent, Rp, tp, ax, r0, vparent = tree[:6]
    mjoint, moff, chain, chain_len = mk
    T = meas_all.shape[0]
    nj = q_warm.shape[0]
    n = vparent.shape[0]
    ws = workspace(tree, mk)
    Rw, ow, aw, Y, Jc, H, g, A = ws.Rw, ws.ow, ws.aw, ws.Y, ws.Jc, ws.H, ws.g, ws.A
    q, Rc, tc, fixed, fixed2 = ws.q, ws.Rc, ws.tc, ws.fixed, ws.fixed2
    no_trace = KTrace(np.zeros(0), np.zeros((0, nj)), np.zeros(0, np.int8))
    t = 0
    while t < T:
        if split.on and not partial[t] and not (t == 0 and trace.cost.shape[0] > 0):
            if r0 == 0:
                t = chain_frames(t, frames, q_warm, tree, mk, cfg, split, out)
            else:
                t = palm_frames(t, frames, q_warm, tree, mk, cfg, split, out)
            if t >= T:
                break
        meas, w = meas_all[t], w_all[t]
        iters[t] = 0
        conv[t] = False
        for v in range(n):
            det[t, v] = False
        for k in range(resid.shape[1]):
            resid[t, k] = np.nan
        if not _any_positive(w):
            Q[t, :] = q_warm
            C[t, :, :] = np.nan
            t += 1
            continue
        # determination at the warm start
        q[:] = q_warm
        eye(Rc)
        tc[:] = 0.0
        fk_arrays(q, Rc, tc, jparent, Rp, tp, ax, Rw, ow, aw)
        markers_arrays(Rw, ow, mjoint, moff, Y)
        normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g)
        if undetermined(H, vparent, fixed, A, False) < n:
            total, ok = _attempts(meas, w, q_warm, starts, tree, mk, cfg, ws,
                                  trace if t == 0 else no_trace, no_trace)
            if partial[t]:  # re-check at the solution
                normal_arrays(Y, meas, w, ow, aw, chain, chain_len, r0, vparent, Jc, H, g)
                undetermined(H, vparent, fixed2, A, True)
                for v in range(n):
                    fixed[v] = fixed[v] or fixed2[v]
            iters[t] = total
            conv[t] = ok
            q_warm[:] = q
        _write_frame(t, Q, C, det, resid, q, Rc, tc, fixed, meas, valid[t], Y)
        t += 1
