"""Synergy priors: mean posture, covariance and postural synergies (paper section 2).

A prior summarises ``N`` static grasp postures of ``n`` DoFs as a Gaussian
``x ~ N(mu_o, P_o)``.  The eigenvectors of ``P_o`` are the *postural synergies*.

Orientation
-----------
The library stores postures as **rows**: ``X`` has shape ``(N, n)``.  The paper
writes the transpose, ``X in R^{n x N}`` (one posture per column), so its

    ``P_o = (X - xbar)(X - xbar)^T / (N - 1)``

is ``np.cov(X, rowvar=False)`` here.  Angles are radians, covariances rad^2.

Normality check (SPEC section 6)
--------------------------------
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
                 adjusted_r2=float(opt("adjusted_r2", np.array(np.nan))))
