"""Hand-pose estimators from few glove readings (paper section 2).

Every estimator is affine in the readings, so fitting precomputes a gain ``K``
(n x m) and an offset ``c = mu_o - K H mu_o`` once; :meth:`predict` is then one
matrix product for any number of readings: ``X_hat = c + Y K^T``.

=============== ====== ============================================== ==============
class           paper  gain ``K``                                     posterior cov
=============== ====== ============================================== ==============
``Pinv``        eq. 3  ``H^T (H H^T)^-1`` (no prior, ``c = 0``)        --
``PdfMax``      eq. 9  ``P_o H^T (H P_o H^T)^-1``                      eq. 16
``Conditional`` eq. 11 ``[I; P_o21 P_o11^-1]`` (selection ``H`` only)   conditional
``MVE``         eq. 15 ``P_o H^T (H P_o H^T + R)^-1``                  eq. 13
=============== ====== ============================================== ==============

``PdfMax`` is ``MVE`` with ``R = 0``; ``Conditional`` equals ``PdfMax`` for a
selection matrix.  The ``m x m`` matrices are factorised by Cholesky; nothing is
explicitly inverted.  A factorised matrix whose 2-norm condition number exceeds
``max_condition`` raises :class:`~mocap2joints.errors.EstimatorError` unless
``regularisation`` (``lambda``, reading units^2) is given, which adds
``lambda I`` to it (equivalent to extra white sensor noise of variance ``lambda``).

Shapes: ``H`` (m, n); ``R`` (m, m) [reading units^2]; readings ``Y`` (N, m), one
reading per row; estimates (N, n) [rad].
"""

from __future__ import annotations

import logging

import numpy as np

from mocap2joints.errors import ConfigError, DimensionError, EstimatorError, NotFittedError
from mocap2joints.gaussian import condition_on, linear_update
from mocap2joints.synergy.glove import selection_indices

__all__ = ["Pinv", "PdfMax", "Conditional", "MVE", "make_estimator", "ESTIMATORS"]

log = logging.getLogger(__name__)

DEFAULT_MAX_CONDITION = 1e12


def _as_H(H) -> np.ndarray:
    H = np.asarray(H, float)
    if H.ndim != 2 or H.shape[0] < 1 or H.shape[0] > H.shape[1]:
        raise DimensionError(f"H must be (m, n) with 1 <= m <= n, got shape {H.shape}")
    if not np.all(np.isfinite(H)):
        raise EstimatorError("H contains NaN/inf")
    return H


def _as_R(R, m: int) -> np.ndarray:
    if R is None:
        return np.zeros((m, m))
    R = np.asarray(R, float)
    if R.ndim == 0:
        R = float(R) * np.eye(m)
    elif R.ndim == 1:
        R = np.diag(R)
    if R.shape != (m, m):
        raise DimensionError(f"R has shape {R.shape}, expected ({m}, {m}) for {m} sensors")
    if not np.all(np.isfinite(R)):
        raise EstimatorError("R contains NaN/inf")
    scale = max(float(np.abs(R).max()), 1e-300)
    if not np.allclose(R, R.T, rtol=0, atol=1e-10 * scale):
        raise EstimatorError("R is not symmetric")
    R = 0.5 * (R + R.T)
    if np.linalg.eigvalsh(R)[0] < -1e-10 * scale:
        raise EstimatorError("R is not positive semi-definite (a noise covariance must be)")
    return R


def _chol(S: np.ndarray, *, what: str, regularisation: float | None,
          max_condition: float) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of the symmetric ``S`` (+ regularisation) and its condition."""
    if regularisation is not None:
        if regularisation < 0:
            raise ConfigError(f"regularisation must be >= 0, got {regularisation}")
        S = S + regularisation * np.eye(S.shape[0])
    cond = float(np.linalg.cond(S)) if np.all(np.isfinite(S)) else float("inf")
    if not np.isfinite(cond) or (regularisation is None and cond > max_condition):
        raise EstimatorError(f"{what} is ill-conditioned (condition number {cond:.3g} > "
                             f"{max_condition:g}): the readings do not determine independent "
                             "directions of the prior; check H, or pass regularisation=")
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        raise EstimatorError(f"{what} is not positive definite (condition number "
                             f"{cond:.3g}); check H and R, or pass regularisation=") from None
    return L, cond


class _Affine:
    """Shared fit/predict machinery: ``x_hat = offset_ + K y``."""

    needs_prior = True

    def __init__(self, H, *, regularisation: float | None = None,
                 max_condition: float = DEFAULT_MAX_CONDITION):
        self.H = H
        self.regularisation = regularisation
        self.max_condition = max_condition

    # --------------------------------------------------------------- fitting
    def fit(self, prior=None, /):
        """Learn the gain from a :class:`~mocap2joints.synergy.priors.Prior` (returns self).

        Parameters
        ----------
        prior : Prior
            Provides ``mean`` (n,) [rad], ``covariance`` (n, n) [rad^2], ``dofs``.
        """
        if prior is None:
            if self.needs_prior:
                raise EstimatorError(f"{type(self).__name__} needs a prior: "
                                     "fit(prior) or fit_from(mean, cov)")
            H = _as_H(self.H)
            return self._fit(None, None, H)
        self.dofs_ = tuple(prior.dofs)
        return self.fit_from(prior.mean, prior.covariance)

    def fit_from(self, mean, cov, /):
        """Learn the gain from a prior mean (n,) [rad] and covariance (n, n) [rad^2]."""
        H = _as_H(self.H)
        n = H.shape[1]
        mean = np.asarray(mean, float)
        cov = np.asarray(cov, float)
        if mean.shape != (n,) or cov.shape != (n, n):
            raise DimensionError(f"prior mean {mean.shape} / covariance {cov.shape} do not "
                                 f"match H with n = {n} columns")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            raise EstimatorError("prior mean or covariance contains NaN/inf")
        scale = max(float(np.abs(cov).max()), 1e-300)
        if not np.allclose(cov, cov.T, rtol=0, atol=1e-10 * scale):
            raise EstimatorError("prior covariance is not symmetric")
        return self._fit(mean, 0.5 * (cov + cov.T), H)

    def _fit(self, mean, cov, H):
        raise NotImplementedError

    def _cholesky(self, what: str):
        """``S -> L`` for :mod:`mocap2joints.gaussian`: checked (:func:`_chol`), condition kept."""
        def factor(S: np.ndarray) -> np.ndarray:
            L, self.condition_number_ = _chol(S, what=what, regularisation=self.regularisation,
                                              max_condition=self.max_condition)
            return L
        return factor

    def _set(self, H, mean, gain, posterior_cov):
        n, m = H.shape[1], H.shape[0]
        self.H_ = H
        self.n_features_in_ = m
        self.n_dof_ = n
        self.mean_ = np.zeros(n) if mean is None else mean
        self.gain_ = np.ascontiguousarray(gain)
        self.offset_ = self.mean_ - gain @ (H @ self.mean_)
        self._gain_T = np.ascontiguousarray(gain.T)
        if posterior_cov is not None:
            self.posterior_cov_ = posterior_cov
            self.posterior_sd_ = np.sqrt(np.clip(np.diag(posterior_cov), 0.0, None))
        return self

    # ------------------------------------------------------------ prediction
    def predict(self, Y, /, *, out: np.ndarray | None = None) -> np.ndarray:
        """Estimate postures from readings.

        Parameters
        ----------
        Y : array_like, shape (N, m) or (m,)
            One reading per row [reading units].  NaN propagates to that row.
        out : ndarray, shape (N, n) or (n,), optional
            Preallocated float64 output (written in place and returned): one GEMM into
            it, no temporary.

        Returns
        -------
        ndarray, shape (N, n) or (n,)
            Estimated joint angles [rad].
        """
        if not hasattr(self, "gain_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit(prior) first")
        Y = np.asarray(Y, dtype=float)
        if Y.shape[-1:] != (self.n_features_in_,) or Y.ndim > 2:
            raise DimensionError(f"readings have shape {Y.shape}, expected (N, "
                                 f"{self.n_features_in_}) (one reading per row)")
        if out is not None:
            shape = Y.shape[:-1] + (self._gain_T.shape[1],)
            if out.shape != shape or out.dtype != np.float64:
                raise DimensionError(f"out has shape {out.shape} and dtype {out.dtype}, "
                                     f"expected {shape} float64")
            np.matmul(Y, self._gain_T, out=out)
        else:
            out = Y @ self._gain_T
        out += self.offset_
        return out

    def __repr__(self) -> str:
        H = np.asarray(self.H)
        extra = "" if self.regularisation is None else f", regularisation={self.regularisation}"
        return f"{type(self).__name__}(H={H.shape[0]}x{H.shape[1]}{extra})"


class Pinv(_Affine):
    """Minimum-norm solution ``x = H^+ y``, ``H^+ = H^T (H H^T)^-1`` (paper eq. 3).

    The prior is not used (``fit()`` may be called without one).  ``regularisation``
    gives the damped pseudo-inverse ``H^T (H H^T + lambda I)^-1``.
    """

    needs_prior = False

    def _fit(self, mean, cov, H):
        from scipy.linalg import solve_triangular  # (lazy: the CLI's --help stays instant)

        L, self.condition_number_ = _chol(H @ H.T, what="H H^T",
                                          regularisation=self.regularisation,
                                          max_condition=self.max_condition)
        # K^T = (H H^T)^-1 H
        KT = solve_triangular(L.T, solve_triangular(L, H, lower=True), lower=False)
        return self._set(H, None, KT.T, None)


class MVE(_Affine):
    """Minimum-variance estimate ``E[x | y]`` (paper eq. 15).

    ``x = mu_o - P_o H^T (H P_o H^T + R)^-1 (H mu_o - y)`` and posterior covariance
    ``P_p = P_o - P_o H^T (H P_o H^T + R)^-1 H P_o`` (eq. 13).  ``R = 0`` (or
    ``None``) is allowed and gives :class:`PdfMax` (eqs. 9 and 16).  ``P_o`` need
    not be invertible, only ``H P_o H^T + R``.

    Parameters
    ----------
    H : array_like, shape (m, n)
        Measurement matrix [reading units / rad].
    R : array_like, shape (m, m) or (m,) or scalar, optional
        Noise covariance [reading units^2] (1-D: variances; scalar: ``r I``).
    regularisation : float, optional
        ``lambda`` added to the diagonal of ``H P_o H^T + R``.
    max_condition : float
        Condition-number threshold of ``H P_o H^T + R`` (default 1e12).

    Attributes
    ----------
    gain_ : ndarray (n, m)
    offset_ : ndarray (n,)
        ``mu_o - gain_ H mu_o`` [rad].
    posterior_cov_ : ndarray (n, n)
        ``P_p`` [rad^2], symmetric positive semi-definite, ``P_p <= P_o``.
    posterior_sd_ : ndarray (n,)
        ``sqrt(diag(P_p))`` [rad].
    condition_number_ : float
        Of ``H P_o H^T + R`` (after regularisation).
    """

    def __init__(self, H, R=None, *, regularisation: float | None = None,
                 max_condition: float = DEFAULT_MAX_CONDITION):
        super().__init__(H, regularisation=regularisation, max_condition=max_condition)
        self.R = R

    def _fit(self, mean, cov, H):
        R = _as_R(self.R, H.shape[0])
        self.R_ = R
        up = linear_update(cov, H, R, cholesky=self._cholesky("H P_o H^T + R"))
        return self._set(H, mean, up.gain, up.covariance)

    def __repr__(self) -> str:
        r = "0" if self.R is None else "R"
        return super().__repr__()[:-1] + f", R={r})"


class PdfMax(MVE):
    """Noise-free pdf maximisation (paper eq. 9), posterior covariance eq. 16.

    ``x = mu_o - P_o H^T (H P_o H^T)^-1 (H mu_o - y)``: the most likely posture that
    reproduces the readings exactly; identical to :class:`MVE` with ``R = 0``.
    """

    def __init__(self, H, *, regularisation: float | None = None,
                 max_condition: float = DEFAULT_MAX_CONDITION):
        super().__init__(H, None, regularisation=regularisation, max_condition=max_condition)

    def __repr__(self) -> str:
        return _Affine.__repr__(self)


class Conditional(_Affine):
    """Conditional Gaussian for a selection ``H`` (paper eq. 11).

    With measured components ``x_1 = y`` (in the row order of ``H``) the others are
    ``x_2 = mu_o2 + P_o21 P_o11^-1 (y - mu_o1)``; the returned posture is the full
    ``x`` with ``x_1 = y``.  The posterior covariance is ``P_o22 - P_o21 P_o11^-1
    P_o12`` on the unmeasured block and 0 elsewhere.

    Raises
    ------
    EstimatorError
        At fit, when ``H`` is not a selection matrix.
    """

    def _fit(self, mean, cov, H):
        idx = selection_indices(H)
        if idx is None:
            raise EstimatorError("the conditional estimator needs a selection matrix H (rows "
                                 "of the identity); use --method mve for a calibrated glove")
        n, m = H.shape[1], H.shape[0]
        rest = np.setdiff1d(np.arange(n), idx)
        up = condition_on(cov, idx, cholesky=self._cholesky(
            "P_o11 (prior covariance of the measured DoFs)"))
        K = np.zeros((n, m))
        K[idx, np.arange(m)] = 1.0
        K[rest] = up.gain[rest]  # P_o21 P_o11^-1
        P_p = np.zeros((n, n))
        P_p[np.ix_(rest, rest)] = up.covariance[np.ix_(rest, rest)]
        return self._set(H, mean, K, P_p)


#: The estimators by name: :func:`make_estimator` and the ``--method`` choices of
#: ``mocap2joints estimate`` are built from it.
ESTIMATORS: dict[str, type[_Affine]] = {
    "mve": MVE,
    "pdfmax": PdfMax,
    "conditional": Conditional,
    "pinv": Pinv,
}


def make_estimator(name: str, H, R=None, *, regularisation: float | None = None,
                   max_condition: float = DEFAULT_MAX_CONDITION):
    """Build an (unfitted) estimator by name.

    Parameters
    ----------
    name : str
        A key of :data:`ESTIMATORS`: ``"mve"``, ``"pdfmax"``, ``"conditional"``,
        ``"pinv"`` (case and surrounding blanks ignored).
    H : array_like, shape (m, n)
    R : array_like, optional
        Noise covariance [reading units^2]; only ``mve`` takes it.

    Raises
    ------
    ConfigError
        Unknown name (the message lists the valid ones), or ``R`` given with a
        method that has no noise model (``pdfmax``, ``conditional``, ``pinv``).
    """
    key = name.strip().lower()
    if key not in ESTIMATORS:
        raise ConfigError(f"unknown estimator {name!r} (valid: {', '.join(ESTIMATORS)})")
    if key == "mve":
        return MVE(H, R, regularisation=regularisation, max_condition=max_condition)
    if R is not None:
        raise ConfigError(f"estimator {key!r} has no noise model and cannot use the noise "
                          "covariance R (--R/--noise-sd); use mve, or drop R")
    return ESTIMATORS[key](H, regularisation=regularisation, max_condition=max_condition)
