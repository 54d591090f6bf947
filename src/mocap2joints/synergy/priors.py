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

import json
import logging
from dataclasses import dataclass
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
    n_postures : int
        ``N``, postures used (rows without NaN).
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
    """

    dofs: tuple[str, ...]
    mean: np.ndarray
    covariance: np.ndarray
    n_postures: int
    n_excluded: int
    synergies: np.ndarray
    eigenvalues: np.ndarray
    explained_variance_ratio: np.ndarray
    shrinkage: dict[str, Any] | None
    mahalanobis: np.ndarray
    chi2_quantiles: np.ndarray
    adjusted_r2: float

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
    _, q, r2 = normality_check(d2, n_dof=n)
    return Prior(dofs=dofs, mean=mean, covariance=cov, n_postures=N, n_excluded=n_excluded,
                 synergies=V, eigenvalues=w, explained_variance_ratio=w / w.sum(),
                 shrinkage=shrink, mahalanobis=d2, chi2_quantiles=q, adjusted_r2=float(r2))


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
        "n_postures": np.array(prior.n_postures),
        "n_excluded": np.array(prior.n_excluded),
        "synergies": prior.synergies,
        "eigenvalues": prior.eigenvalues,
        "explained_variance_ratio": prior.explained_variance_ratio,
        "mahalanobis": prior.mahalanobis,
        "chi2_quantiles": prior.chi2_quantiles,
        "adjusted_r2": np.array(prior.adjusted_r2),
        "shrinkage_method": np.array(shrink.get("method", "")),
        "shrinkage_intensity": np.array(shrink.get("intensity", np.nan)),
    }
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


def load_prior(path: str | Path) -> Prior:
    """Read a prior written by :func:`save_prior` (``allow_pickle=False``).

    Raises
    ------
    FileFormatError
        Missing file, not an NPZ, or missing keys (named).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"cannot read prior: {exc}", path=path) from None
    need = ["dofs", "mean", "covariance", "n_postures", "synergies", "explained_variance_ratio"]
    missing = [k for k in need if k not in data]
    if missing:
        raise FileFormatError(f"not a prior file: missing keys {', '.join(missing)} "
                              "(write it with `mocap2joints prior`)", path=path)
    dofs = tuple(str(d) for d in data["dofs"])
    mean, cov = data["mean"].astype(float), data["covariance"].astype(float)
    n = len(dofs)
    if mean.shape != (n,) or cov.shape != (n, n):
        raise FileFormatError(f"mean {mean.shape} / covariance {cov.shape} do not match "
                              f"{n} DoFs", path=path)
    w = data.get("eigenvalues")
    if w is None:
        w, _ = _synergies(cov)
    method = str(data.get("shrinkage_method", np.array(""))) or None
    shrink = None if method is None else {"method": method,
                                          "intensity": float(data["shrinkage_intensity"])}
    d2 = data.get("mahalanobis", np.array([]))
    q = data.get("chi2_quantiles", np.array([]))
    r2 = float(data.get("adjusted_r2", np.array(np.nan)))
    return Prior(dofs=dofs, mean=mean, covariance=cov, n_postures=int(data["n_postures"]),
                 n_excluded=int(data.get("n_excluded", np.array(0))),
                 synergies=data["synergies"].astype(float), eigenvalues=np.asarray(w, float),
                 explained_variance_ratio=data["explained_variance_ratio"].astype(float),
                 shrinkage=shrink, mahalanobis=np.asarray(d2, float),
                 chi2_quantiles=np.asarray(q, float), adjusted_r2=r2)
