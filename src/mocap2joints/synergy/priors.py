"""Synergy priors: mean posture, covariance and postural synergies (paper section 2).

A prior summarises ``N`` static grasp postures of ``n`` DoFs as a Gaussian
``x ~ N(mu_o, P_o)``.  The eigenvectors of ``P_o`` are the *postural synergies*.

Orientation
-----------
The library stores postures as **rows**: ``X`` has shape ``(N, n)``.  The paper
writes the transpose, ``X in R^{n x N}`` (one posture per column), so its

    ``P_o = (X - xbar)(X - xbar)^T / (N - 1)``

is ``np.cov(X, rowvar=False)`` here.  Angles are radians, covariances rad^2.

The normality statistics of a prior (Q-Q adjusted R^2 against chi-square and Beta
references, Mardia's test) live in :mod:`mocap2joints.synergy.normality`;
they are re-exported here.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.config import PriorConfig
from mocap2joints.conventions import default_dofs
from mocap2joints.errors import DimensionError, EstimatorError, FileFormatError
from mocap2joints.io.atomic import atomic_path, atomic_write_text
from mocap2joints.io.priorfile import SINGULAR_RCOND
from mocap2joints.synergy.normality import (
    MardiaTest,
    _adjusted_r2,
    beta_quantiles,
    mahalanobis_squared,
    mardia_test,
    normality_check,
)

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


def fit_prior(X, /, *, dofs: Sequence[str] | None = None,
              config: PriorConfig | None = None) -> Prior:
    """Fit the Gaussian prior ``N(mu_o, P_o)`` to static postures.

    Parameters
    ----------
    X : array_like, shape (N, n)
        One posture per row [rad] (the transpose of the paper's ``n x N`` ``X``).
        Rows containing NaN (failed postures) are excluded and counted.
    dofs : sequence of str, optional
        Column names, length n (a model's ``convention.names``, a postures table's
        ``meta["dofs"]``); default: the canonical hand
        (:func:`~mocap2joints.conventions.default_dofs`).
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
    dofs = default_dofs(dofs)
    X, n_excluded = _usable_postures(X, dofs)
    N, n = X.shape
    hint = "; collect more postures or use --shrinkage ledoit-wolf"
    if config.shrinkage is None and N < n + 1:
        raise EstimatorError(f"{N} usable postures for {n} DoFs: need at least {n + 1} for "
                             f"a non-singular covariance{hint}")
    if N < 2:
        raise EstimatorError(f"{N} usable postures: need at least 2 to estimate a covariance")
    mean = X.mean(axis=0)
    cov, shrink, w, V = _covariance(X, dofs, config, hint)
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


def _usable_postures(X, dofs: tuple[str, ...]) -> tuple[np.ndarray, int]:
    """The rows of ``X`` without NaN (N, n) [rad] and how many were excluded (logged).

    Raises :class:`DimensionError` for a shape that does not fit ``dofs`` and
    :class:`EstimatorError` for infinite values.
    """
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
    return X, n_excluded


def _covariance(X: np.ndarray, dofs: tuple[str, ...], config: PriorConfig, hint: str
                ) -> tuple[np.ndarray, dict[str, Any] | None, np.ndarray, np.ndarray]:
    """The symmetrised covariance [rad^2], its shrinkage, eigenvalues and synergies.

    Raises :class:`EstimatorError` naming the DoFs that never vary when the
    covariance is singular (``hint``: what to do, given without shrinkage).
    """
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
    return cov, shrink, w, V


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
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **_prior_arrays(prior))
    side = sidecar_path(path)
    atomic_write_text(side, json.dumps(_prior_meta(prior, path, provenance), indent=2,
                                       default=str) + "\n")
    return side


def _prior_arrays(prior: Prior) -> dict[str, Any]:
    """The arrays :func:`save_prior` writes to the ``.npz`` (its docstring lists the keys)."""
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
    return arrays


def _prior_meta(prior: Prior, path: Path, provenance: dict[str, Any] | None) -> dict[str, Any]:
    """The JSON sidecar's record of ``prior`` saved at ``path``."""
    return {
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


def load_prior(path: str | Path) -> Prior:
    """Read a prior: an ``.npz`` from :func:`save_prior` or any file with its three arrays.

    A valid prior needs only ``dofs`` (names, in the order of the arrays), ``mean``
    (n,) [rad] and ``covariance`` (n, n) [rad^2]; in a Matlab ``.mat`` file (v4-v7)
    the mean and covariance may be named as in the paper, ``mu_o`` and ``P_o``, and
    ``dofs`` is a cell array of names (:func:`mocap2joints.io.priorfile.read_prior_arrays`).
    The synergies, eigenvalues and explained variance are computed when absent;
    ``n_postures`` is optional (``None``); the normality check is absent (empty)
    unless the file holds it.  NPZ files are read by
    :func:`mocap2joints.io.npz.read_npz` (no pickles, bounded size).

    Raises
    ------
    FileFormatError
        A file that :func:`~mocap2joints.io.priorfile.read_prior_arrays` refuses, or
        optional arrays whose shapes do not match the DoFs.
    """
    from mocap2joints.io.npz import float_array
    from mocap2joints.io.priorfile import read_n_postures, read_prior_arrays

    path = Path(path)
    dofs, mean, cov, data = read_prior_arrays(path)
    n = len(dofs)
    what = "prior"
    w, V = _synergies(cov)

    def opt(key: str, default):
        return float_array(data, key, path=path, what=what) if key in data else default

    method = str(data["shrinkage_method"]) if "shrinkage_method" in data else ""
    shrink = None if not method else {"method": method,
                                      "intensity": float(opt("shrinkage_intensity",
                                                             np.array(np.nan)))}
    n_post = read_n_postures(data, path)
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
