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
(:mod:`mocap2joints.synergy.design`) and the demo's oracle.  Also here: the pooled
noise covariance of repeated readings (:func:`estimate_noise_covariance`, used by
the dataset stage and the glove models).  This module depends on numpy, scipy and
:mod:`mocap2joints.errors` only, so every stage may import it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from mocap2joints.errors import DimensionError, EstimatorError

__all__ = ["GaussianUpdate", "linear_update", "condition_on", "whiten",
           "estimate_noise_covariance"]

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
        from scipy.linalg import solve_triangular  # (lazy: the CLI's --help stays instant)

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
        from scipy.linalg import solve_triangular

        Z = solve_triangular(self.factor, np.asarray(residuals, float).T, lower=True)
        return np.einsum("ij,ij->j", Z, Z)


def _update(cov: np.ndarray, HP: np.ndarray, S: np.ndarray,
            cholesky: Cholesky | None) -> GaussianUpdate:
    from scipy.linalg import solve_triangular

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


def estimate_noise_covariance(readings_list, /) -> np.ndarray:
    """Pooled noise covariance ``R`` from repeated readings of static postures.

    ``R = sum_k sum_t (y_kt - ybar_k)(y_kt - ybar_k)^T / sum_k (T_k - 1)``: the
    fluctuations about each posture's own mean, pooled with ``T_k - 1`` degrees of
    freedom per posture (paper section 5.1).

    Parameters
    ----------
    readings_list : sequence of array_like, each shape (T_k, m)
        Readings of posture k, one row per sample [reading units].  Rows with NaN
        are dropped.

    Returns
    -------
    ndarray, shape (m, m)
        [reading units^2].

    Raises
    ------
    DimensionError
        Postures with different numbers of sensors.
    EstimatorError
        No posture with at least 2 samples.
    """
    blocks = [np.atleast_2d(np.asarray(r, float)) for r in readings_list]
    if not blocks:
        raise EstimatorError("no readings given to estimate the noise covariance")
    m = blocks[0].shape[1]
    bad = [k for k, b in enumerate(blocks) if b.ndim != 2 or b.shape[1] != m]
    if bad:
        raise DimensionError(f"postures {bad} do not have {m} sensor columns like posture 0")
    S = np.zeros((m, m))
    dof = 0
    for b in blocks:
        b = b[~np.isnan(b).any(axis=1)]
        if b.shape[0] < 2:
            continue
        D = b - b.mean(axis=0)
        S += D.T @ D
        dof += b.shape[0] - 1
    if dof == 0:
        raise EstimatorError("every posture has fewer than 2 valid samples; the noise "
                             "covariance needs repeated readings of the same posture")
    R = S / dof
    return 0.5 * (R + R.T)
