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

It is one function over the frames of a block: numba reference-counts every array
handed to a call or read from a tuple (an atomic operation per array), which would
cost more than the arithmetic of a 3-joint chain.  A frame it cannot settle (a missing
or zero-weight marker, a chain that does not converge, a fit that is not acceptable,
a doubt about the determination of a joint at the warm start) stops the run: the
caller solves it with the whole-tree attempts (warm start, then cold restarts) and
resumes after it, so such frames get exactly the result of the whole-tree solver.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mocap2joints.ik._kinematics import joint_frame
from mocap2joints.ik._linalg import DIAG_TOL, RANK_TOL

__all__ = ["chain_frames"]

LAMBDA_MAX = 1e12  # as in the whole-tree kernel
BOUND_EPS = 1e-12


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
    meas_all, w_all, partial = frames.meas, frames.w, frames.partial
    jparent, Rp, tp, ax, lo, hi = tree.jparent, tree.Rp, tree.tp, tree.ax, tree.lo, tree.hi
    mjoint, moff = mk.mjoint, mk.moff
    cj, cm, cmidx = split.cj, split.cm, split.cmidx
    Q, Cout, resid, iters, conv, det = out.Q, out.C, out.resid, out.iters, out.conv, out.det
    max_iter, tol_step, tol_cost = cfg.max_iter, cfg.tol_step, cfg.tol_cost
    max_rms, max_marker = cfg.max_rms, cfg.max_marker
    T = meas_all.shape[0]
    nj = jparent.shape[0]
    M = mjoint.shape[0]
    C = cj.shape[0] - 1
    D = split.depth
    Rw = np.zeros((nj + 1, 3, 3))
    ow = np.zeros((nj + 1, 3))
    aw = np.zeros((nj, 3))
    Y = np.zeros((M, 3))
    Ya = np.zeros((M, 3))  # markers at the accepted angles
    q = np.zeros(nj)
    qt = np.zeros(nj)
    Jc = np.zeros((D, 3))
    idx = np.zeros(D, np.int64)
    H = np.zeros((D, D))
    A = np.zeros((D, D))
    g = np.zeros(D)
    b = np.zeros(D)
    d = np.zeros(D)
    act = np.zeros(D, np.bool_)
    for a in range(3):
        for c in range(3):
            Rw[nj, a, c] = 1.0 if a == c else 0.0
    for k in range(M):  # markers on the root: where the model puts them, every frame
        if mjoint[k] < 0:
            for a in range(3):
                Ya[k, a] = moff[k, a]
    ftiny = 1e-30
    for t in range(t0, T):
        if partial[t]:
            return t
        meas = meas_all[t]
        w = w_all[t]
        for j in range(nj):
            q[j] = q_warm[j]
        total = 0
        hmax = 0.0   # largest diagonal of J^T W J at the warm start (all chains)
        hmin = np.inf
        for ch in range(C):
            j0 = cj[ch]
            j1 = cj[ch + 1]
            n = j1 - j0
            m0 = cm[ch]
            m1 = cm[ch + 1]
            for j in range(j0, j1):
                qt[j] = q[j]
            F = 0.0
            lam = cfg.damping
            nu = 2.0
            it = 0
            converged = False
            start = True
            pred = 0.0
            while True:
                # ---- forward kinematics and cost at qt (this chain)
                for j in range(j0, j1):
                    p = jparent[j]
                    if p < 0:
                        p = nj
                    joint_frame(j, p, qt[j], Rp, tp, ax, Rw, ow, aw)
                Ft = 0.0
                for i in range(m0, m1):
                    k = cmidx[i]
                    j = mjoint[k]
                    for a in range(3):
                        Y[k, a] = (Rw[j, a, 0] * moff[k, 0] + Rw[j, a, 1] * moff[k, 1]
                                   + Rw[j, a, 2] * moff[k, 2] + ow[j, a])
                    if w[k] > 0.0:
                        d0 = Y[k, 0] - meas[k, 0]
                        d1 = Y[k, 1] - meas[k, 1]
                        d2 = Y[k, 2] - meas[k, 2]
                        Ft += w[k] * (d0 * d0 + d1 * d1 + d2 * d2)
                Ft *= 0.5
                # ---- accept or reject the trial (the start point is accepted)
                if start:
                    accept = True
                    F = Ft
                else:
                    it += 1
                    accept = Ft < F
                    if accept:
                        rho = (F - Ft) / pred
                        tt = 2.0 * rho - 1.0
                        lam *= max(1.0 / 3.0, 1.0 - tt * tt * tt)
                        nu = 2.0
                        dF = F - Ft
                        Fold = F
                        F = Ft
                    else:
                        lam, nu = max(lam * nu, 1e-3 if lam == 0.0 else 0.0), nu * 2.0
                if accept:
                    for j in range(j0, j1):
                        q[j] = qt[j]
                    for i in range(m0, m1):
                        k = cmidx[i]
                        for a in range(3):
                            Ya[k, a] = Y[k, a]
                    # normal equations at q (the kinematics just computed)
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
                            e0, e1, e2 = y0 - ow[j, 0], y1 - ow[j, 1], y2 - ow[j, 2]
                            Jc[nc, 0] = aw[j, 1] * e2 - aw[j, 2] * e1
                            Jc[nc, 1] = aw[j, 2] * e0 - aw[j, 0] * e2
                            Jc[nc, 2] = aw[j, 0] * e1 - aw[j, 1] * e0
                            idx[nc] = j - j0
                            nc += 1
                            j = jparent[j]
                        for a in range(nc):
                            va = idx[a]
                            g[va] += wk * (Jc[a, 0] * r0 + Jc[a, 1] * r1 + Jc[a, 2] * r2)
                            for c in range(a, nc):
                                h = wk * (Jc[a, 0] * Jc[c, 0] + Jc[a, 1] * Jc[c, 1]
                                          + Jc[a, 2] * Jc[c, 2])
                                vb = idx[c]
                                H[va, vb] += h
                                if vb != va:
                                    H[vb, va] += h
                if start:
                    start = False
                    # determination at the warm start, as the whole-tree kernel decides
                    # it: every diagonal > DIAG_TOL * the largest (checked over all
                    # chains below) and every pivot of the unit-diagonal matrix, in the
                    # tree factorisation's order (last variable first), >= RANK_TOL
                    for a in range(n):
                        hmax = max(hmax, H[a, a])
                        hmin = min(hmin, H[a, a])
                    if not hmin > 0.0:
                        return t
                    for a in range(n):
                        for c in range(n):
                            A[a, c] = H[a, c] / np.sqrt(H[a, a] * H[c, c])
                    for kk in range(n - 1, -1, -1):
                        piv = A[kk, kk]
                        if not piv >= RANK_TOL:
                            return t
                        for a in range(kk):
                            f = A[a, kk] / piv
                            for c in range(a + 1):
                                A[a, c] -= f * A[c, kk]
                                A[c, a] = A[a, c]
                    if F <= ftiny:
                        converged = True
                        break
                elif accept:
                    if F <= ftiny or dF <= tol_cost * Fold:
                        converged = True
                        break
                elif lam > LAMBDA_MAX:
                    converged = True  # no descent at any step length: stationary
                    break
                # ---- damped steps until one is worth a trial (or a stopping test is met)
                trial = False
                while it < max_iter:
                    hd_max = 0.0
                    for v in range(n):
                        hd_max = max(hd_max, H[v, v])
                    floor = 1e-12 * hd_max if hd_max > 0.0 else 1e-30
                    for v in range(n):
                        d[v] = 0.0
                        act[v] = False
                        qv = q[j0 + v]
                        if qv - lo[j0 + v] <= BOUND_EPS and g[v] > 0.0:
                            act[v] = True
                        elif hi[j0 + v] - qv <= BOUND_EPS and g[v] < 0.0:
                            act[v] = True
                    moved = False
                    spd = True
                    for _round in range(n + 1):
                        for v in range(n):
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
                        for i in range(n):  # Cholesky A = L L^T of the damped free block
                            for j in range(i + 1):
                                if act[i] or act[j]:
                                    A[i, j] = 1.0 if i == j else 0.0
                                    continue
                                sv = H[i, j]
                                if i == j:
                                    sv += lam * max(H[i, i], floor)
                                for kk in range(j):
                                    sv -= A[i, kk] * A[j, kk]
                                if i == j:
                                    if not sv > 0.0:
                                        spd = False
                                        break
                                    A[i, i] = np.sqrt(sv)
                                else:
                                    A[i, j] = sv / A[j, j]
                            if not spd:
                                break
                        if not spd:
                            break
                        for i in range(n):
                            sv = b[i]
                            for kk in range(i):
                                sv -= A[i, kk] * b[kk]
                            b[i] = sv / A[i, i]
                        for i in range(n - 1, -1, -1):
                            sv = b[i]
                            for kk in range(i + 1, n):
                                sv -= A[kk, i] * b[kk]
                            b[i] = sv / A[i, i]
                        new = False
                        for v in range(n):
                            if act[v]:
                                continue
                            x = b[v]
                            qv = q[j0 + v]
                            if qv + x > hi[j0 + v]:
                                x = hi[j0 + v] - qv
                                act[v] = True
                                new = True
                            elif qv + x < lo[j0 + v]:
                                x = lo[j0 + v] - qv
                                act[v] = True
                                new = True
                            d[v] = x
                        if not new:
                            break
                        moved = True
                    if not spd:
                        lam, nu = max(lam * nu, 1e-3), nu * 2.0
                        if lam > LAMBDA_MAX:
                            break
                        continue
                    smax = 0.0
                    pred = 0.0
                    for v in range(n):
                        smax = max(smax, abs(d[v]))
                        hd = 0.0
                        for u in range(n):
                            hd += H[v, u] * d[u]
                        pred -= d[v] * (g[v] + 0.5 * hd)
                    if smax <= tol_step or 0.0 < pred <= tol_cost * F:
                        converged = True
                        break
                    if not pred > 0.0:
                        lam, nu = max(lam * nu, 1e-3), nu * 2.0
                        if lam > LAMBDA_MAX:
                            converged = True
                            break
                        continue
                    for v in range(n):
                        j = j0 + v
                        x = q[j] + d[v]
                        if act[v] and d[v] != 0.0:  # clamped onto a bound: exactly there
                            x = hi[j] if d[v] > 0.0 else lo[j]
                        qt[j] = min(max(x, lo[j]), hi[j])
                    trial = True
                    break
                if not trial:
                    break
            total += it
            if not converged:
                return t
        if not hmin > DIAG_TOL * hmax:
            return t
        # acceptance of the whole frame: RMS and largest residual over the used markers
        ssum = 0.0
        dmax = 0.0
        used = 0
        for k in range(M):
            e = 0.0
            for a in range(3):
                e += (Ya[k, a] - meas[k, a]) ** 2
            if w[k] > 0.0:
                ssum += e
                dmax = max(dmax, e)
                used += 1
        if used == 0 or not (np.sqrt(ssum / used) <= max_rms and np.sqrt(dmax) <= max_marker):
            return t
        for j in range(nj):
            Q[t, j] = q[j]
            q_warm[j] = q[j]
        for v in range(det.shape[1]):
            det[t, v] = True
        for a in range(3):
            for c in range(4):
                Cout[t, a, c] = 1.0 if a == c else 0.0
        for k in range(M):
            e = 0.0
            for a in range(3):
                e += (Ya[k, a] - meas[k, a]) ** 2
            resid[t, k] = np.sqrt(e)
        iters[t] = total
        conv[t] = True
    return T
