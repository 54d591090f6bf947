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
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["arrow_mv", "back_substitute", "eliminate_chains", "solve_factored"]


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



@njit(cache=True, inline="always")
def arrow_mv(H, Hpj, Hpp, cj, x, out):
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



@njit(cache=True, inline="always")
def eliminate_chains(H, Hpj, Hpp, cj, act, lam, floor, rhs, A, Z, S, dg):
    """Damped Schur complement on the palm: ``S`` (factorised) and its right-hand side.

    Per chain ``c`` (damped block ``A_c = U D U^T``): rows ``Z[0:6]`` <- ``U^-1 Hcp``, row
    ``Z[6]`` <- ``U^-1 bc`` (``bc`` the chain's part of ``rhs``), so that ``Hpc A_c^-1 Hcp
    = Z^T D^-1 Z``; then ``S = App - sum_c Hpc A_c^-1 Hcp`` (factorised in place) and
    ``Z[7, :6] = bp - sum_c Hpc A_c^-1 bc``.  Held joints (``act``) are dropped
    (identity rows, no coupling); :func:`back_substitute` finishes the solve and
    :func:`solve_factored` solves again with the factorisation for another ``rhs``.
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
def back_substitute(A, Z, S, cj, act, delta):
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
def solve_factored(A, Z, S, cj, act, rhs, delta):
    """``delta`` for another ``rhs`` with the factorisation :func:`eliminate_chains` left.

    The forward half of that function without the factorisation (``A``, ``Z[0:6]``,
    ``S`` are read, not changed), then :func:`back_substitute`.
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

