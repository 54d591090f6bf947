"""Compiled linear algebra of the IK kernel on the variables' tree pattern.

The normal matrix ``H = J^T W J`` has branch-induced sparsity: ``H[a, b] != 0`` only
when ``a`` and ``b`` lie on one root-to-leaf path of the variable tree ``vparent``.
It is stored in the lower triangle (``H[desc, anc]``) and factorised without fill-in
by Featherstone's LTL algorithm (RBDA, sec. 6.5).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["ltl", "ltl_solve", "sym_mv", "undetermined", "diag_max", "damping_floor",
           "damp_harder", "damp_after_accept", "RANK_TOL", "NULL_ROW_TOL", "DIAG_TOL"]

RANK_TOL = 1e-8        # eigenvalue of the unit-diagonal normal matrix below this: null direction
NULL_ROW_TOL = 1e-6    # squared share of a DoF in the null space above this: undetermined
DIAG_TOL = 1e-12       # diagonal of J^T W J below this times the largest: undetermined


@njit(cache=True)
def ltl(A, vparent):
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
def ltl_solve(A, vparent, b):
    """Solve (L^T L) x = b in place after :func:`ltl`."""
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
def sym_mv(H, vparent, x, out):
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


@njit(cache=True)
def undetermined(H, vparent, fixed, A, full_check):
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
        if ltl(A, vparent):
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


@njit(cache=True, inline="always")
def diag_max(H, n):
    """The largest of ``H[v, v]`` for ``v < n`` (0 for ``n == 0``)."""
    dmax = 0.0
    for v in range(n):
        dmax = max(dmax, H[v, v])
    return dmax


@njit(cache=True, inline="always")
def damping_floor(dmax):
    """The least damping added to a diagonal entry: ``1e-12`` of the largest, ``dmax``."""
    return 1e-12 * dmax if dmax > 0.0 else 1e-30


@njit(cache=True, inline="always")
def damp_harder(lam, nu, floor):
    """Nielsen's damping increase after a rejected step: ``(max(lam nu, floor), 2 nu)``."""
    return max(lam * nu, floor), nu * 2.0


@njit(cache=True, inline="always")
def damp_after_accept(lam, F, Ft, pred):
    """Nielsen's damping update after an accepted step from cost ``F`` to ``Ft``.

    ``pred`` is the decrease the linear model predicted; the gain ratio
    ``rho = (F - Ft) / pred`` scales ``lam`` by ``max(1/3, 1 - (2 rho - 1)^3)`` (a ratio
    of 0 when nothing was predicted).  The caller resets ``nu`` to 2.
    """
    rho = (F - Ft) / pred if pred > 0.0 else 0.0
    t = 2.0 * rho - 1.0
    return lam * max(1.0 / 3.0, 1.0 - t * t * t)
