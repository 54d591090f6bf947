"""Synergy priors: mean posture, covariance and postural synergies (paper section 2).

A prior summarises ``N`` static grasp postures of ``n`` DoFs as a Gaussian
``x ~ N(mu_o, P_o)``.  The eigenvectors of ``P_o`` are the *postural synergies*.

Orientation
-----------
The library stores postures as **rows**: ``X`` has shape ``(N, n)``.  The paper
writes the transpose, ``X in R^{n x N}`` (one posture per column), so its

    ``P_o = (X - xbar)(X - xbar)^T / (N - 1)``

is ``np.cov(X, rowvar=False)`` here.  Angles are radians, covariances rad^2.

Normality check
---------------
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
"""

from __future__ import annotations

import functools
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from mocap2joints.config import PriorConfig
from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import DimensionError, EstimatorError, FileFormatError
from mocap2joints.io.atomic import atomic_path, atomic_write_text

__all__ = [
    "Prior",
    "fit_prior",
    "ledoit_wolf",
    "mahalanobis_squared",
    "normality_check",
    "beta_quantiles",
    "mardia_test",
    "MardiaTest",
    "save_prior",
    "load_prior",
]

log = logging.getLogger(__name__)

#: A covariance whose smallest/largest eigenvalue ratio is below this is singular.
SINGULAR_RCOND = 1e-12
_FORMAT = "mocap2joints-prior-1"


@dataclass(frozen=True, eq=False)
class Prior:
    """Gaussian prior over hand postures.

    Attributes
    ----------
    dofs : tuple of str
        DoF names, length n (column order of every array).
    mean : ndarray, shape (n,)
        ``mu_o`` [rad].
    covariance : ndarray, shape (n, n)
        ``P_o`` [rad^2], sample covariance with ``N - 1`` normalisation (shrunk
        when ``shrinkage`` is set).
    n_postures : int or None
        ``N``, postures used (rows without NaN); ``None`` for a prior read from a
        file that does not say (built elsewhere, see :func:`load_prior`).
    n_excluded : int
        Rows dropped because they contained NaN.
    synergies : ndarray, shape (n, n)
        Eigenvectors of ``covariance`` as columns, by descending eigenvalue; each
        column's largest-magnitude component is positive (deterministic sign).
    eigenvalues : ndarray, shape (n,)
        Descending [rad^2].
    explained_variance_ratio : ndarray, shape (n,)
        ``eigenvalues / eigenvalues.sum()``.
    shrinkage : dict or None
        ``None`` or ``{"method": "ledoit-wolf", "intensity": float}``.
    mahalanobis : ndarray, shape (N,)
        Squared Mahalanobis distance of each used posture from ``mean`` under
        ``covariance`` (input row order).
    chi2_quantiles : ndarray, shape (N,)
        Ascending chi-square(n) quantiles at ``(i - 0.5) / N``; pair them with
        ``np.sort(mahalanobis)`` for the Q-Q plot.
    adjusted_r2 : float
        Adjusted R^2 of the Q-Q points against the 45-degree line (module docstring).
    beta_quantiles : ndarray, shape (N,)
        The small-sample reference (:func:`beta_quantiles`), ascending; empty when
        unknown.
    beta_adjusted_r2 : float
        Adjusted R^2 of ``np.sort(mahalanobis)`` against ``beta_quantiles``.
    mardia : MardiaTest or None
        Mardia's multivariate normality test of the postures (:func:`mardia_test`);
        ``None`` when not computable (too few postures) or unknown.
    """

    dofs: tuple[str, ...]
    mean: np.ndarray
    covariance: np.ndarray
    n_postures: int | None
    n_excluded: int
    synergies: np.ndarray
    eigenvalues: np.ndarray
    explained_variance_ratio: np.ndarray
    shrinkage: dict[str, Any] | None
    mahalanobis: np.ndarray
    chi2_quantiles: np.ndarray
    adjusted_r2: float
    beta_quantiles: np.ndarray = field(default_factory=lambda: np.zeros(0))
    beta_adjusted_r2: float = float("nan")
    mardia: MardiaTest | None = None

    @property
    def n_dof(self) -> int:
        """Number of DoFs n."""
        return len(self.dofs)

    @property
    def sd(self) -> np.ndarray:
        """Prior standard deviation of each DoF, shape (n,) [rad]."""
        return np.sqrt(np.diag(self.covariance))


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


def ledoit_wolf(X, /) -> tuple[np.ndarray, float]:
    """Ledoit-Wolf (2004) shrinkage of the sample covariance towards a scaled identity.

    The intensity is the Ledoit-Wolf estimate ``delta = min(b^2, d^2) / d^2`` with
    ``S = Xc^T Xc / N`` (maximum-likelihood covariance), ``m = tr(S)/n``,
    ``d^2 = ||S - m I||^2``, ``b^2 = N^-2 sum_k ||x_k x_k^T - S||^2`` and the
    normalised Frobenius norm ``||A||^2 = tr(A A^T)/n``.  It is applied to the
    unbiased (``N - 1``) sample covariance ``P`` so that the prior keeps the paper's
    normalisation: ``P_shrunk = (1 - delta) P + delta (tr(P)/n) I``.

    Parameters
    ----------
    X : array_like, shape (N, n)
        Postures as rows, N >= 2, no NaN.

    Returns
    -------
    covariance : ndarray, shape (n, n)
    intensity : float
        ``delta`` in [0, 1].
    """
    X = np.asarray(X, float)
    N, n = X.shape
    Xc = X - X.mean(axis=0)
    S = Xc.T @ Xc / N
    m = np.trace(S) / n
    d2 = (np.sum(S**2) - 2 * m * np.trace(S) + n * m**2) / n
    # sum_k ||x_k x_k^T - S||_F^2 = sum_k ||x_k||^4 - N ||S||_F^2
    b2_bar = (np.sum(np.sum(Xc**2, axis=1) ** 2) / N - np.sum(S**2)) / (n * N)
    b2 = min(b2_bar, d2)
    delta = 0.0 if d2 == 0 else float(b2 / d2)
    P = Xc.T @ Xc / (N - 1)
    return (1 - delta) * P + delta * (np.trace(P) / n) * np.eye(n), delta


def _synergies(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w, V = np.linalg.eigh(cov)
    order = np.argsort(w)[::-1]
    w, V = w[order], V[:, order]
    big = np.argmax(np.abs(V), axis=0)
    signs = np.sign(V[big, np.arange(V.shape[1])])
    signs[signs == 0] = 1.0
    return np.clip(w, 0.0, None), V * signs


def fit_prior(X, /, *, dofs=DOF_NAMES, config: PriorConfig | None = None) -> Prior:
    """Fit the Gaussian prior ``N(mu_o, P_o)`` to static postures.

    Parameters
    ----------
    X : array_like, shape (N, n)
        One posture per row [rad] (the transpose of the paper's ``n x N`` ``X``).
        Rows containing NaN (failed postures) are excluded and counted.
    dofs : sequence of str
        Column names, length n.
    config : PriorConfig, optional
        ``shrinkage=None`` (default): ``P_o = np.cov(X, rowvar=False)`` (N - 1);
        ``"ledoit-wolf"``: see :func:`ledoit_wolf`.

    Returns
    -------
    Prior

    Raises
    ------
    DimensionError
        ``X`` is not 2-D with ``len(dofs)`` columns.
    EstimatorError
        Fewer than ``n + 1`` usable postures or a singular covariance without
        shrinkage (the message suggests ``--shrinkage ledoit-wolf``).
    """
    config = config or PriorConfig()
    dofs = tuple(dofs)
    X = np.asarray(X, float)
    if X.ndim != 2 or X.shape[1] != len(dofs):
        raise DimensionError(f"postures have shape {X.shape}, expected (N, {len(dofs)}) "
                             f"with columns {' '.join(dofs)}")
    keep = ~np.isnan(X).any(axis=1)
    n_excluded = int(np.sum(~keep))
    if n_excluded:
        log.warning("prior: %d of %d postures contain NaN and are excluded",
                    n_excluded, X.shape[0])
    X = X[keep]
    if not np.all(np.isfinite(X)):
        raise EstimatorError("postures contain infinite values; fix the input table")
    N, n = X.shape
    hint = "; collect more postures or use --shrinkage ledoit-wolf"
    if config.shrinkage is None and N < n + 1:
        raise EstimatorError(f"{N} usable postures for {n} DoFs: need at least {n + 1} for "
                             f"a non-singular covariance{hint}")
    if N < 2:
        raise EstimatorError(f"{N} usable postures: need at least 2 to estimate a covariance")
    mean = X.mean(axis=0)
    shrink: dict[str, Any] | None = None
    if config.shrinkage == "ledoit-wolf":
        cov, intensity = ledoit_wolf(X)
        shrink = {"method": "ledoit-wolf", "intensity": intensity}
    else:
        cov = np.cov(X, rowvar=False)
    cov = 0.5 * (cov + cov.T)
    w, V = _synergies(cov)
    if w[0] <= 0 or w[-1] <= SINGULAR_RCOND * w[0]:
        var = np.diag(cov)
        flat = [d for d, s in zip(dofs, var, strict=True) if s <= SINGULAR_RCOND * var.max()]
        detail = f" (DoFs {', '.join(flat)} never vary)" if flat else ""
        raise EstimatorError(f"the posture covariance is singular: eigenvalue ratio "
                             f"{w[-1] / max(w[0], 1e-300):.2e} <= {SINGULAR_RCOND:g}"
                             f"{detail}{hint if shrink is None else ''}")
    d2 = mahalanobis_squared(X, mean=mean, covariance=cov)
    ordered, q, r2 = normality_check(d2, n_dof=n)
    qb = beta_quantiles(N, n)
    mardia = None
    if N >= n + 2:
        try:
            mardia = mardia_test(X)
        except EstimatorError as exc:  # singular ML covariance: no test, say why
            log.warning("prior: %s", exc)
    return Prior(dofs=dofs, mean=mean, covariance=cov, n_postures=N, n_excluded=n_excluded,
                 synergies=V, eigenvalues=w, explained_variance_ratio=w / w.sum(),
                 shrinkage=shrink, mahalanobis=d2, chi2_quantiles=q, adjusted_r2=float(r2),
                 beta_quantiles=qb, beta_adjusted_r2=_adjusted_r2(ordered, qb),
                 mardia=mardia)


def sidecar_path(path: str | Path) -> Path:
    """The JSON sidecar of a prior file: ``PRIOR.npz`` -> ``PRIOR.json``."""
    return Path(path).with_suffix(".json")


def save_prior(path: str | Path, prior: Prior, provenance: dict[str, Any] | None = None) -> Path:
    """Write ``PRIOR.npz`` (arrays) and ``PRIOR.json`` (scalars, units, provenance).

    Both are written atomically.  NPZ keys: ``dofs`` (unicode), ``mean`` [rad],
    ``covariance`` [rad^2], ``n_postures``, ``n_excluded``, ``synergies``,
    ``eigenvalues`` [rad^2], ``explained_variance_ratio``, ``mahalanobis``,
    ``chi2_quantiles``, ``adjusted_r2``, ``shrinkage_method`` ("" for none),
    ``shrinkage_intensity`` (NaN for none), ``format``.

    Parameters
    ----------
    path : path-like
        Target ``.npz`` file.
    prior : Prior
    provenance : dict, optional
        JSON-serialisable description of the input (files, settings, versions).

    Returns
    -------
    Path
        The sidecar JSON path.
    """
    path = Path(path)
    shrink = prior.shrinkage or {}
    # Any, not ndarray: mypy would match **arrays against savez's `allow_pickle: bool`.
    arrays: dict[str, Any] = {
        "format": np.array(_FORMAT),
        "dofs": np.array(prior.dofs, dtype=np.str_),
        "mean": prior.mean,
        "covariance": prior.covariance,
        "n_excluded": np.array(prior.n_excluded),
        "synergies": prior.synergies,
        "eigenvalues": prior.eigenvalues,
        "explained_variance_ratio": prior.explained_variance_ratio,
        "mahalanobis": prior.mahalanobis,
        "chi2_quantiles": prior.chi2_quantiles,
        "adjusted_r2": np.array(prior.adjusted_r2),
        "beta_quantiles": prior.beta_quantiles,
        "beta_adjusted_r2": np.array(prior.beta_adjusted_r2),
        "shrinkage_method": np.array(shrink.get("method", "")),
        "shrinkage_intensity": np.array(shrink.get("intensity", np.nan)),
    }
    if prior.mardia is not None:
        for k, v in prior.mardia.to_dict().items():
            arrays[f"mardia_{k}"] = np.array(v)
    if prior.n_postures is not None:  # (unknown for a prior built elsewhere: omitted)
        arrays["n_postures"] = np.array(prior.n_postures)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    meta = {
        "format": _FORMAT,
        "file": path.name,
        "dofs": list(prior.dofs),
        "n_postures": prior.n_postures,
        "n_excluded": prior.n_excluded,
        "shrinkage": prior.shrinkage,
        "adjusted_r2": None if np.isnan(prior.adjusted_r2) else prior.adjusted_r2,
        "beta_adjusted_r2": None if np.isnan(prior.beta_adjusted_r2) else
        prior.beta_adjusted_r2,
        "mardia": None if prior.mardia is None else prior.mardia.to_dict(),
        "explained_variance_ratio": [float(v) for v in prior.explained_variance_ratio],
        "mean_deg": {d: float(np.rad2deg(v)) for d, v in zip(prior.dofs, prior.mean,
                                                              strict=True)},
        "sd_deg": {d: float(np.rad2deg(v)) for d, v in zip(prior.dofs, prior.sd, strict=True)},
        "units": {"mean": "rad", "covariance": "rad^2", "eigenvalues": "rad^2",
                  "synergies": "unit vectors (columns)", "mahalanobis": "dimensionless",
                  "mean_deg": "deg", "sd_deg": "deg"},
        "provenance": provenance or {},
    }
    side = sidecar_path(path)
    atomic_write_text(side, json.dumps(meta, indent=2, default=str) + "\n")
    return side


#: Matlab variable names accepted for the mean and covariance (ours, then the paper's).
MAT_ALIASES = {"mean": ("mean", "mu_o"), "covariance": ("covariance", "P_o")}


def _read_mat(path: Path) -> dict[str, np.ndarray]:
    """The variables of a Matlab ``.mat`` prior (v4-v7; shapes checked before loading)."""
    from scipy import io as sio

    from mocap2joints.io.npz import MAX_MEMBER_BYTES

    wanted = {"dofs", "n_postures", *MAT_ALIASES["mean"], *MAT_ALIASES["covariance"]}
    try:
        listing = sio.whosmat(str(path))
    except Exception as exc:  # noqa: BLE001 - scipy's parser raises anything (IndexError, ...)
        hint = " (Matlab v7.3 / HDF5 files: save with -v7)" if "HDF" in str(exc) else ""
        raise FileFormatError(f"cannot read prior: not a Matlab .mat file ({exc}){hint}",
                              path=path) from None
    names = []
    for name, shape, _cls in listing:
        if name not in wanted:
            continue
        if int(np.prod(shape, dtype=object)) * 8 > MAX_MEMBER_BYTES:
            raise FileFormatError(f"cannot read prior: variable {name!r} has shape {shape} "
                                  "(too large for a prior)", path=path)
        names.append(name)
    try:
        raw = sio.loadmat(str(path), variable_names=names, squeeze_me=True,
                          chars_as_strings=True)
    except Exception as exc:  # noqa: BLE001 - as above: a corrupt file is bad input
        raise FileFormatError(f"cannot read prior: corrupt .mat file ({exc})",
                              path=path) from None
    data: dict[str, np.ndarray] = {}
    for key, aliases in MAT_ALIASES.items():
        found = [a for a in aliases if a in raw]
        if len(found) > 1:
            raise FileFormatError(f"prior: both {found[0]!r} and {found[1]!r} are given; keep "
                                  "one", path=path)
        if found:
            data[key] = np.asarray(raw[found[0]])
    if "dofs" in raw:
        d = raw["dofs"]  # cellstr -> object array of str; char matrix -> str array
        d = np.atleast_1d(d)
        if d.dtype == object:
            if not all(isinstance(v, str) for v in d.ravel()):
                raise FileFormatError("prior: 'dofs' must be a cell array of DoF names",
                                      path=path)
            d = d.astype(np.str_)
        data["dofs"] = np.char.strip(d.astype(np.str_))
    if "n_postures" in raw:
        data["n_postures"] = np.asarray(raw["n_postures"])
    return data


def load_prior(path: str | Path) -> Prior:
    """Read a prior: an ``.npz`` from :func:`save_prior` or any file with its three arrays.

    A valid prior needs only ``dofs`` (names, in the order of the arrays), ``mean``
    (n,) [rad] and ``covariance`` (n, n) [rad^2]; in a Matlab ``.mat`` file (v4-v7)
    the mean and covariance may be named as in the paper, ``mu_o`` and ``P_o``, and
    ``dofs`` is a cell array of names.  The synergies, eigenvalues and explained
    variance are computed when absent; ``n_postures`` is optional (``None``); the
    normality check is absent (empty) unless the file holds it.  NPZ files are
    read by :func:`mocap2joints.io.npz.read_npz` (no pickles, bounded size).

    Raises
    ------
    FileFormatError
        Missing or corrupt file, missing keys (named), non-numeric arrays, shapes
        that do not match the DoFs, or a covariance that is not symmetric positive
        definite.
    """
    from mocap2joints.io.npz import float_array, read_npz, str_array

    path = Path(path)
    if path.suffix.lower() == ".mat":
        data = _read_mat(path)
    else:
        data = read_npz(path, what="prior")
    need = ["dofs", "mean", "covariance"]
    missing = [k for k in need if k not in data]
    if missing:
        alias = " (or the paper's mu_o / P_o in a .mat file)" if path.suffix.lower() == ".mat" \
            else ""
        raise FileFormatError(f"not a prior file: missing keys {', '.join(missing)}; a prior needs "
                              f"dofs (names), mean [rad] and covariance [rad^2]{alias} "
                              "(or write one with `mocap2joints prior`)", path=path)
    what = "prior"
    dofs = tuple(str(d) for d in str_array(data, "dofs", path=path, what=what))
    mean = float_array(data, "mean", path=path, what=what)
    cov = float_array(data, "covariance", path=path, what=what)
    n = len(dofs)
    if mean.shape != (n,) or cov.shape != (n, n):
        raise FileFormatError(f"mean {mean.shape} / covariance {cov.shape} do not match "
                              f"{n} DoFs ({' '.join(dofs)})", path=path)
    if len(set(dofs)) != n:
        raise FileFormatError(f"duplicate DoF names in dofs: {' '.join(dofs)}", path=path)
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise FileFormatError("mean or covariance contains NaN/inf", path=path)
    scale = max(float(np.abs(cov).max()), 1e-300)
    if not np.allclose(cov, cov.T, rtol=0, atol=1e-9 * scale):
        raise FileFormatError("covariance is not symmetric", path=path)
    cov = 0.5 * (cov + cov.T)
    w, V = _synergies(cov)
    if w[0] <= 0 or w[-1] <= SINGULAR_RCOND * w[0]:
        raise FileFormatError(f"covariance is not positive definite (eigenvalues "
                              f"{w[-1]:.3g} .. {w[0]:.3g} rad^2); refit it with shrinkage "
                              "(`mocap2joints prior --shrinkage ledoit-wolf`)", path=path)

    def opt(key: str, default):
        return float_array(data, key, path=path, what=what) if key in data else default

    method = str(data["shrinkage_method"]) if "shrinkage_method" in data else ""
    shrink = None if not method else {"method": method,
                                      "intensity": float(opt("shrinkage_intensity",
                                                             np.array(np.nan)))}
    n_post = opt("n_postures", None)
    if n_post is not None:
        if n_post.size != 1 or not float(n_post) >= 0 or float(n_post) != int(n_post):
            raise FileFormatError(f"n_postures must be a count, got {n_post!r}", path=path)
        n_post = int(n_post)
    syn = opt("synergies", V)
    evr = opt("explained_variance_ratio", w / w.sum())
    if syn.shape != (n, n) or evr.shape != (n,):
        raise FileFormatError(f"synergies {syn.shape} / explained_variance_ratio {evr.shape} "
                              f"do not match {n} DoFs", path=path)
    eig = opt("eigenvalues", w)
    return Prior(dofs=dofs, mean=mean, covariance=cov, n_postures=n_post,
                 n_excluded=int(opt("n_excluded", np.array(0))),
                 synergies=syn, eigenvalues=np.asarray(eig, float),
                 explained_variance_ratio=evr, shrinkage=shrink,
                 mahalanobis=np.asarray(opt("mahalanobis", np.array([])), float).ravel(),
                 chi2_quantiles=np.asarray(opt("chi2_quantiles", np.array([])), float).ravel(),
                 adjusted_r2=float(opt("adjusted_r2", np.array(np.nan))),
                 beta_quantiles=np.asarray(opt("beta_quantiles", np.array([])), float).ravel(),
                 beta_adjusted_r2=float(opt("beta_adjusted_r2", np.array(np.nan))),
                 mardia=_mardia_from(data, path))


def _mardia_from(data: dict[str, np.ndarray], path: Path) -> MardiaTest | None:
    """The Mardia test stored by :func:`save_prior` (``mardia_*`` keys), if any."""
    keys = ("skewness", "kurtosis", "p_skewness", "p_kurtosis", "p", "method", "n_sim")
    if not all(f"mardia_{k}" in data for k in keys):
        return None
    from mocap2joints.io.npz import float_array

    v = {k: float(float_array(data, f"mardia_{k}", path=path, what="prior"))
         for k in keys if k != "method"}
    return MardiaTest(skewness=v["skewness"], kurtosis=v["kurtosis"],
                      p_skewness=v["p_skewness"], p_kurtosis=v["p_kurtosis"], p=v["p"],
                      method=str(data["mardia_method"]), n_sim=int(v["n_sim"]))
