"""Normality of a synergy prior's postures (paper section 2, and beyond it).

For every posture the squared Mahalanobis distance
``d_i = (x_i - mu_o)^T P_o^{-1} (x_i - mu_o)`` is computed.  The ordered distances
``d_(1) <= ... <= d_(N)`` are plotted against the chi-square(n) quantiles
``q_i = F^{-1}_{chi2(n)}((i - 0.5) / N)``.  Under normality the points lie on the
45-degree line ``d = q``; the fit is summarised by

    ``R^2 = 1 - SS_res / SS_tot``,  ``SS_res = sum_i (d_(i) - q_i)^2``,
    ``SS_tot = sum_i (d_(i) - mean(d))^2``,

i.e. the coefficient of determination of the *fixed* line ``d = q`` (no fitted
slope or intercept; it can be negative), adjusted for ``p = 1`` regressor:

    ``R^2_adj = 1 - (1 - R^2) (N - 1) / (N - p - 1)``.

The paper reports ``R^2_adj = 0.6`` for its 114 postures.

Beyond the paper: the exact small-sample law of the distances from the sample's own
moments, ``(N-1)^2/N Beta(n/2, (N-n-1)/2)`` (:func:`beta_quantiles`), and Mardia's
multivariate skewness/kurtosis test (:func:`mardia_test`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from mocap2joints.errors import EstimatorError

__all__ = ["mahalanobis_squared", "normality_check", "beta_quantiles", "mardia_test",
           "MardiaTest", "MARDIA_ASYMPTOTIC_N"]


def mahalanobis_squared(X, /, *, mean, covariance) -> np.ndarray:
    """Squared Mahalanobis distances ``(x_i - mean)^T covariance^{-1} (x_i - mean)``.

    Parameters
    ----------
    X : array_like, shape (N, n)
        Postures as rows [rad].
    mean : array_like, shape (n,)
    covariance : array_like, shape (n, n)
        Symmetric positive definite [rad^2] (solved by Cholesky, never inverted).

    Returns
    -------
    ndarray, shape (N,)
        Dimensionless.
    """
    from scipy.linalg import cho_factor, cho_solve

    D = np.atleast_2d(np.asarray(X, float)) - np.asarray(mean, float)
    try:
        c = cho_factor(np.asarray(covariance, float), lower=True)
    except np.linalg.LinAlgError:
        raise EstimatorError("covariance is not positive definite; cannot compute "
                             "Mahalanobis distances (use shrinkage='ledoit-wolf')") from None
    return np.einsum("ij,ji->i", D, cho_solve(c, D.T))


def normality_check(d2, /, *, n_dof: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Q-Q points and adjusted R^2 of squared Mahalanobis distances vs chi-square(n).

    Parameters
    ----------
    d2 : array_like, shape (N,)
        Squared Mahalanobis distances (any order).
    n_dof : int
        Degrees of freedom of the chi-square reference (number of DoFs n).

    Returns
    -------
    ordered : ndarray, shape (N,)
        ``np.sort(d2)``.
    quantiles : ndarray, shape (N,)
        ``chi2(n).ppf((i - 0.5) / N)``, ``i = 1..N``.
    adjusted_r2 : float
        ``1 - (1 - R^2)(N - 1)/(N - 2)`` with ``R^2 = 1 - SS_res/SS_tot`` of the fixed
        45-degree line (see the module docstring); NaN when ``N < 3`` or all
        distances are equal.
    """
    ordered = np.sort(np.asarray(d2, float))
    N = ordered.size
    quantiles = stats.chi2.ppf((np.arange(1, N + 1) - 0.5) / max(N, 1), n_dof)
    ss_tot = float(np.sum((ordered - ordered.mean()) ** 2)) if N else 0.0
    if N < 3 or ss_tot == 0.0:
        return ordered, quantiles, float("nan")
    r2 = 1.0 - float(np.sum((ordered - quantiles) ** 2)) / ss_tot
    p = 1
    return ordered, quantiles, 1.0 - (1.0 - r2) * (N - 1) / (N - p - 1)


def beta_quantiles(N: int, n_dof: int) -> np.ndarray:
    """Small-sample reference quantiles of squared Mahalanobis distances.

    For a Gaussian sample of ``N`` points in ``p = n_dof`` dimensions, distances taken
    against the sample's **own** mean and (N - 1) covariance are exactly distributed
    as ``(N - 1)^2 / N * Beta(p/2, (N - p - 1)/2)`` (Gnanadesikan & Kettenring 1972),
    bounded by ``(N - 1)^2 / N``; the chi-square(p) reference is its limit for large
    ``N``.  Quantiles at the same plotting positions ``(i - 0.5) / N`` as the paper's.

    Returns
    -------
    ndarray, shape (N,)
        Ascending; NaN when ``N <= p + 1`` (the Beta law is undefined).
    """
    if N <= n_dof + 1:
        return np.full(N, np.nan)
    u = (np.arange(1, N + 1) - 0.5) / N
    return (N - 1) ** 2 / N * stats.beta.ppf(u, n_dof / 2, (N - n_dof - 1) / 2)


def _adjusted_r2(ordered: np.ndarray, quantiles: np.ndarray) -> float:
    """Adjusted R^2 of Q-Q points against the fixed 45-degree line (module docstring)."""
    N = ordered.size
    ss_tot = float(np.sum((ordered - ordered.mean()) ** 2)) if N else 0.0
    if N < 3 or ss_tot == 0.0 or not np.all(np.isfinite(quantiles)):
        return float("nan")
    r2 = 1.0 - float(np.sum((ordered - quantiles) ** 2)) / ss_tot
    return 1.0 - (1.0 - r2) * (N - 1) / (N - 2)


@dataclass(frozen=True)
class MardiaTest:
    """Mardia's multivariate skewness and kurtosis test (:func:`mardia_test`).

    Attributes
    ----------
    skewness, kurtosis : float
        ``b_1,p`` and ``b_2,p`` (dimensionless).
    p_skewness, p_kurtosis : float
        p-values (skewness: upper tail; kurtosis: two-sided).
    p : float
        Omnibus p-value ``min(1, 2 min(p_skewness, p_kurtosis))`` (Bonferroni).
    method : str
        ``"monte-carlo"`` (exact null by simulation, small samples) or ``"asymptotic"``.
    n_sim : int
        Simulated samples (0 for asymptotic).
    """

    skewness: float
    kurtosis: float
    p_skewness: float
    p_kurtosis: float
    p: float
    method: str
    n_sim: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"skewness": self.skewness, "kurtosis": self.kurtosis,
                "p_skewness": self.p_skewness, "p_kurtosis": self.p_kurtosis, "p": self.p,
                "method": self.method, "n_sim": self.n_sim}


def _mardia_stats(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``b1, b2`` of a batch of samples ``Z`` (B, N, p) (ML covariance, 1/N)."""
    Zc = Z - Z.mean(axis=1, keepdims=True)
    N = Z.shape[1]
    S = np.einsum("bni,bnj->bij", Zc, Zc) / N
    W = np.linalg.solve(S, Zc.transpose(0, 2, 1))  # (B, p, N) = S^-1 Zc^T
    D = Zc @ W  # (B, N, N) d_ij
    b1 = np.sum(D**3, axis=(1, 2)) / N**2
    b2 = np.sum(np.diagonal(D, axis1=1, axis2=2) ** 2, axis=1) / N
    return b1, b2


@functools.lru_cache(maxsize=8)
def _mardia_null(N: int, p: int, n_sim: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Simulated null distribution of ``(b1, b2)`` for ``N`` Gaussian points in ``p`` D."""
    rng = np.random.default_rng(seed)
    batch = max(1, min(n_sim, 2_000_000 // (N * N)))
    s1, s2 = [], []
    for start in range(0, n_sim, batch):
        a1, a2 = _mardia_stats(rng.standard_normal((min(batch, n_sim - start), N, p)))
        s1.append(a1)
        s2.append(a2)
    return np.concatenate(s1), np.concatenate(s2)


#: Above this many postures Mardia's p-values are asymptotic (chi-square / normal).
MARDIA_ASYMPTOTIC_N = 100


def mardia_test(X, /, *, n_sim: int = 1000, seed: int = 0) -> MardiaTest:
    """Mardia's (1970) test of multivariate normality.

    ``b_1,p = N^-2 sum_ij d_ij^3`` and ``b_2,p = N^-1 sum_i d_ii^2`` with
    ``d_ij = (x_i - xbar)^T S^-1 (x_j - xbar)``, ``S`` the ML (1/N) covariance.
    Both are affine invariant, so their null distribution depends on ``(N, p)``
    only: up to :data:`MARDIA_ASYMPTOTIC_N` postures it is simulated from ``n_sim``
    standard Gaussian samples of the same size (seeded, so the p-values are exact up
    to Monte Carlo error ~ sqrt(p(1-p)/n_sim) and reproducible); beyond, the
    asymptotic laws ``N k b_1 / 6 ~ chi2(p(p+1)(p+2)/6)`` (Mardia's 1974 small-sample
    factor ``k = (p+1)(N+1)(N+3) / (N((N+1)(p+1) - 6))``) and
    ``(b_2 - p(p+2)(N-1)/(N+1)) / sqrt(8 p (p+2) / N) ~ N(0, 1)`` are used.  (The
    asymptotic laws are far off for 24 postures of 15 DoFs, which is why they are
    not used there.)

    Parameters
    ----------
    X : array_like, shape (N, p)
        Postures as rows, ``N >= p + 2``, no NaN.
    n_sim : int
        Simulated null samples.
    seed : int
        Seed of the simulation.

    Returns
    -------
    MardiaTest

    Raises
    ------
    EstimatorError
        Too few postures (``N < p + 2``) or a singular sample covariance.
    """
    X = np.asarray(X, float)
    N, p = X.shape
    if N < p + 2:
        raise EstimatorError(f"Mardia's test needs at least {p + 2} postures for {p} DoFs, "
                             f"got {N}")
    try:
        b1, b2 = (float(v[0]) for v in _mardia_stats(X[None]))
    except np.linalg.LinAlgError:
        raise EstimatorError("Mardia's test: the sample covariance is singular") from None
    if N > MARDIA_ASYMPTOTIC_N:
        df = p * (p + 1) * (p + 2) / 6
        k = (p + 1) * (N + 1) * (N + 3) / (N * ((N + 1) * (p + 1) - 6))
        ps = float(stats.chi2.sf(N * k * b1 / 6, df))
        z = (b2 - p * (p + 2) * (N - 1) / (N + 1)) / np.sqrt(8 * p * (p + 2) / N)
        pk = float(2 * stats.norm.sf(abs(z)))
        method, sims = "asymptotic", 0
    else:
        sim1, sim2 = _mardia_null(N, p, int(n_sim), int(seed))
        ps = float((np.sum(sim1 >= b1) + 1) / (n_sim + 1))
        lo = (np.sum(sim2 <= b2) + 1) / (n_sim + 1)
        hi = (np.sum(sim2 >= b2) + 1) / (n_sim + 1)
        pk = float(min(1.0, 2 * min(lo, hi)))
        method, sims = "monte-carlo", int(n_sim)
    return MardiaTest(skewness=b1, kurtosis=b2, p_skewness=ps, p_kurtosis=pk,
                      p=float(min(1.0, 2 * min(ps, pk))), method=method, n_sim=sims)
