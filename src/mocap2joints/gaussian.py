"""Linear-Gaussian conditioning: one helper for every posterior in the package.

For a Gaussian ``x ~ N(mu, P)`` (n DoFs) observed through ``y = H x + v``,
``v ~ N(0, R)`` (m readings), the posterior (paper eqs. 13-15) is

    ``E[x | y] = mu + K (y - H mu)``,  ``K = P H^T S^-1``,  ``S = H P H^T + R``,
    ``Cov(x | y) = P - K H P = P - W^T W``,  ``W = L^-1 H P``,  ``S = L L^T``.

A selection of DoFs ``d`` (``H`` = rows ``d`` of the identity, ``R = r I``) is the
conditional Gaussian of eq. 11 when ``r = 0``: the gain rows of the other DoFs ``u``
are ``G = P_ud P_dd^-1`` and their covariance ``P_uu - G P_du``.  ``S`` is factorised
by Cholesky and only triangular solves follow; nothing is explicitly inverted.

Used by the estimators (:mod:`mocap2joints.synergy.estimators`), the prior fill of
the IK stage (:mod:`mocap2joints.ik.posterior`), the glove design
(:mod:`mocap2joints.synergy.design`) and the demo's oracle.  This module depends on
numpy and scipy only, so every stage may import it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

__all__ = ["GaussianUpdate", "linear_update", "condition_on", "whiten"]

Cholesky = Callable[[np.ndarray], np.ndarray]


def whiten(S, B, /, *, cholesky: Cholesky | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Lower Cholesky factor ``L`` of ``S`` and ``W = L^-1 B``.

    Parameters
    ----------
    S : array_like, shape (..., m, m)
        Symmetric positive definite (a stack is factorised matrix by matrix).
    B : array_like, shape (..., m, k)
    cholesky : callable, optional
        ``S -> L`` (2-D only; e.g. one that checks the condition number first).
        Default :func:`numpy.linalg.cholesky`.

    Returns
    -------
    L : ndarray, shape (..., m, m)
    W : ndarray, shape (..., m, k)

    Raises
    ------
    numpy.linalg.LinAlgError
        ``S`` is not positive definite (default ``cholesky``).
    """
    S = np.asarray(S, float)
    B = np.asarray(B, float)
    L = (cholesky or np.linalg.cholesky)(S)
    if S.ndim == 2:
        return L, solve_triangular(L, B, lower=True)
    return L, np.linalg.solve(L, B)  # stacked: batched solve of the triangular factors


@dataclass(frozen=True, eq=False)
class GaussianUpdate:
    """The posterior of ``N(mu, P)`` after a linear-Gaussian observation (module docstring).

    Attributes
    ----------
    gain : ndarray, shape (n, m)
        ``K = P H^T S^-1`` [x units / reading units].
    covariance : ndarray, shape (n, n)
        ``P - W^T W`` (symmetrised) [x units^2].
    factor : ndarray, shape (m, m)
        Lower Cholesky factor ``L`` of ``S = H P H^T + R``.
    whitened : ndarray, shape (m, n)
        ``W = L^-1 H P``.
    """

    gain: np.ndarray
    covariance: np.ndarray
    factor: np.ndarray
    whitened: np.ndarray

    def mahalanobis_squared(self, residuals, /) -> np.ndarray:
        """``r^T S^-1 r`` for each row ``r`` of ``residuals`` (N, m) (e.g. ``y - H mu``)."""
        Z = solve_triangular(self.factor, np.asarray(residuals, float).T, lower=True)
        return np.einsum("ij,ij->j", Z, Z)


def _update(cov: np.ndarray, HP: np.ndarray, S: np.ndarray,
            cholesky: Cholesky | None) -> GaussianUpdate:
    L, W = whiten(0.5 * (S + S.T), HP, cholesky=cholesky)
    KT = solve_triangular(L.T, W, lower=False)  # S^-1 H P = K^T
    post = cov - W.T @ W
    return GaussianUpdate(gain=KT.T, covariance=0.5 * (post + post.T), factor=L, whitened=W)


def linear_update(cov, H, R=None, /, *, cholesky: Cholesky | None = None) -> GaussianUpdate:
    """Posterior of ``N(mu, P)`` observed as ``y = H x + v``, ``v ~ N(0, R)``.

    Parameters
    ----------
    cov : array_like, shape (n, n)
        Prior covariance ``P``.
    H : array_like, shape (m, n)
    R : array_like, shape (m, m), optional
        Noise covariance (default 0).
    cholesky : callable, optional
        Factorises ``S = H P H^T + R`` (see :func:`whiten`).

    Returns
    -------
    GaussianUpdate
    """
    P = np.asarray(cov, float)
    H = np.asarray(H, float)
    HP = H @ P
    S = HP @ H.T
    if R is not None:
        S = S + np.asarray(R, float)
    return _update(P, HP, S, cholesky)


def condition_on(cov, observed: Sequence[int] | np.ndarray, /, *, noise_var: float = 0.0,
                 cholesky: Cholesky | None = None) -> GaussianUpdate:
    """Posterior of ``N(mu, P)`` after reading the DoFs ``observed`` with noise ``r I``.

    Parameters
    ----------
    cov : array_like, shape (n, n)
    observed : sequence of int
        Indices ``d`` of the observed DoFs (the rows of a selection ``H``).
    noise_var : float
        ``r`` (0: exact readings, the conditional Gaussian of eq. 11).
    cholesky : callable, optional
        Factorises ``P_dd + r I`` (see :func:`whiten`).

    Returns
    -------
    GaussianUpdate
        ``gain`` (n, |d|): rows of the unobserved DoFs ``u`` are ``P_ud (P_dd + rI)^-1``;
        ``covariance`` (n, n): its ``(u, u)`` block is ``P_uu - G P_du``.
    """
    P = np.asarray(cov, float)
    d = np.asarray(observed, dtype=np.intp)
    S = P[np.ix_(d, d)]
    if noise_var:
        S = S + float(noise_var) * np.eye(d.size)
    return _update(P, P[d, :], S, cholesky)
