"""Prior-regularised IK: fill what the markers cannot see from the synergy prior.

In a frame where the markers determine the DoFs ``d`` but not ``u`` (an occluded
finger, missing markers), the undetermined ones are the MAP (= mean) of the prior
``N(mu, P)`` conditioned on the determined angles (paper eq. 11 with ``y = x_d``):

    ``x_u = mu_u + G (x_d - mu_d)``,  ``G = P_ud P_dd^-1``,
    ``Cov(x_u) = P_uu - G P_du + G Sigma_dd G^T``,

where ``Sigma_dd`` is the IK covariance of the determined angles
(:mod:`mocap2joints.ik.uncertainty`), so the filled DoFs' sd holds both the prior's
conditional spread and the propagated marker noise.  Determined DoFs keep their
marker-only IK solution (the prior does not bias them) and their IK sd.  When the
prior says how many postures it was fitted on, the conditional spread is widened to
a regression prediction's (:func:`conditional_fill`, ``n_postures``).  Filled
values are clipped into the joint limits.  Frames with no determined DoF at all (the
palm not registered) stay NaN: there is nothing to condition on.

The prior is in the output's angle convention (relative to the subject's reference
pose, as ``mocap2joints prior`` writes it), with the model's DoF names in any order.
Every filled DoF is counted per frame (quality column ``prior_filled``).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from mocap2joints.errors import ConfigError, FileFormatError
from mocap2joints.gaussian import condition_on
from mocap2joints.ik.uncertainty import estimate_marker_noise, frame_covariances, used_weights

__all__ = ["conditional_fill", "regularise", "BLOCK_FRAMES"]

log = logging.getLogger(__name__)

#: Frames whose covariances are held at once (15 DoFs: ~27 MB).
BLOCK_FRAMES = 15_000


def _prior_in_model_order(prior, dof_names) -> tuple[np.ndarray, np.ndarray]:
    names = tuple(dof_names)
    if set(prior.dofs) != set(names):
        missing = [d for d in names if d not in prior.dofs]
        extra = [d for d in prior.dofs if d not in names]
        raise ConfigError(f"the prior's DoFs do not match the model's: missing "
                          f"{' '.join(missing) or '-'}, extra {' '.join(extra) or '-'}")
    idx = [prior.dofs.index(d) for d in names]
    return np.asarray(prior.mean, float)[idx], np.asarray(prior.covariance, float)[
        np.ix_(idx, idx)]


def conditional_fill(angles, determined, mean, cov, /, *, lower=None, upper=None,
                     ik_cov=None, n_postures: int | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Fill undetermined DoFs with the conditional Gaussian mean (module docstring).

    Parameters
    ----------
    angles : ndarray, shape (T, n)
        Angles [rad] in the prior's convention; NaN where undetermined.
    determined : ndarray of bool, shape (T, n)
    mean, cov : ndarray, shapes (n,), (n, n)
        Prior [rad], [rad^2], same DoF order.
    lower, upper : ndarray, shape (n,), optional
        Joint limits in the same convention [rad] (filled values are clipped).
    ik_cov : ndarray, shape (T, n, n), optional
        IK covariance of the determined DoFs [rad^2] (NaN elsewhere); with it the
        returned covariance includes the propagated marker noise.
    n_postures : int, optional
        ``N`` postures the prior was fitted on.  When known (and ``N > |d| + 1``), the
        conditional spread is that of a regression *prediction* from ``N`` samples,
        ``(P_uu - G P_du) (N - 1)/(N - |d| - 1) (1 + 1/N + m / (N - 1))`` with ``m``
        the squared Mahalanobis distance of ``x_d`` under ``P_dd``: the sample
        conditional covariance alone underestimates the error of a new posture.

    Returns
    -------
    filled : ndarray, shape (T, n)
    was_filled : ndarray of bool, shape (T, n)
    covariance : ndarray, shape (T, n, n) or None
        Posterior covariance of every angle (``ik_cov`` given), else ``None``.
    """
    X = np.array(angles, float)
    det = np.asarray(determined, bool)
    T, n = X.shape
    was = np.zeros((T, n), bool)
    out_cov = None if ik_cov is None else np.array(ik_cov, float)
    need = (~det).any(axis=1) & det.any(axis=1)
    if not need.any():
        return X, was, out_cov
    patterns, inverse = np.unique(det[need], axis=0, return_inverse=True)
    rows_all = np.flatnonzero(need)
    for k, pat in enumerate(patterns):
        rows = rows_all[np.asarray(inverse).ravel() == k]
        d, u = np.flatnonzero(pat), np.flatnonzero(~pat)
        post = condition_on(cov, d)
        G = post.gain[u]  # (u, d) = P_ud P_dd^-1
        xu = mean[u] + (X[np.ix_(rows, d)] - mean[d]) @ G.T
        if lower is not None and upper is not None:
            xu = np.clip(xu, np.asarray(lower)[u], np.asarray(upper)[u])
        X[np.ix_(rows, u)] = xu
        was[np.ix_(rows, u)] = True
        if out_cov is not None:
            cond = post.covariance[np.ix_(u, u)]  # P_uu - G P_du
            factor = np.ones(len(rows))
            if n_postures is not None and n_postures > d.size + 1:
                N = float(n_postures)
                dx = X[np.ix_(rows, d)] - mean[d]
                m = post.mahalanobis_squared(dx)
                factor = (N - 1) / (N - d.size - 1) * (1 + 1 / N + m / (N - 1))
            S = out_cov[np.ix_(rows, d, d)]  # (r, d, d)
            GS = np.einsum("ij,rjk->rik", G, S)
            out_cov[np.ix_(rows, u, u)] = factor[:, None, None] * cond + np.einsum(
                "rik,jk->rij", GS, G)
            out_cov[np.ix_(rows, u, d)] = GS
            out_cov[np.ix_(rows, d, u)] = GS.transpose(0, 2, 1)
    return X, was, out_cov


def regularise(model, ik, angles, zero_offsets, config, /, *, frames_ok=None
               ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, Any]]:
    """Prior fill and/or per-frame sd for one trial (the pipeline's hook).

    Parameters
    ----------
    model : HandModel
    ik : IKResult
        Marker-only IK of the trial (absolute angles).
    angles : ndarray, shape (T, n)
        ``ik.angles - zero_offsets`` [rad] (the output convention).
    zero_offsets : ndarray, shape (n,)
    config : PosteriorConfig
    frames_ok : ndarray of bool, shape (T,), optional
        Frames pooled for the marker-noise estimate (default: ``ik.converged``).

    Returns
    -------
    angles : ndarray, shape (T, n)
        With filled DoFs (when a prior is given).
    quality : dict
        ``prior_filled`` (T,) int (with a prior) and ``sd_<DoF>`` (T,) [rad].
    summary : dict
        JSON-ready: marker noise used, DoF-frames filled, what the sd includes.
    """
    from mocap2joints.io.files import sha256_file
    from mocap2joints.synergy.priors import load_prior

    names = tuple(model.dof_names)
    T, n = angles.shape
    mean = cov = None
    n_post = None
    if config.prior is not None:
        if config.prior_sha256 is not None and sha256_file(config.prior) != config.prior_sha256:
            raise FileFormatError("the prior file changed since the run started (SHA-256 "
                                  "mismatch); re-run", path=config.prior)
        prior = load_prior(config.prior)
        n_post = prior.n_postures
        mean, cov = _prior_in_model_order(prior, names)
    want_sd = config.prior is not None or config.uncertainty or \
        config.marker_noise_mm is not None
    root = ik.root_pose
    n_vars = ik.determined.sum(axis=1) + (6 * ik.root_determined if root is not None and
                                          ik.root_determined is not None else 0)
    w_model = np.asarray(model.markerset.weights, float)
    summary: dict[str, Any] = {}
    sigma = float("nan")
    if want_sd:
        if config.marker_noise_mm is not None:
            sigma, source = float(config.marker_noise_mm) * 1e-3, "given (--marker-noise-mm)"
        else:
            ok = ik.converged if frames_ok is None else np.asarray(frames_ok, bool)
            sigma, dof = estimate_marker_noise(ik.residuals_mm, w_model, n_vars, ok)
            source = f"estimated from the residuals of the converged frames ({dof} dof)"
        summary["marker_noise_mm"] = None if not np.isfinite(sigma) else sigma * 1e3
        summary["marker_noise_source"] = source
        summary["sd"] = ("posterior sd of each angle: IK Gauss-Newton information at the "
                         "solution with the marker noise above" + (
                             " and, for DoFs filled from the prior, the prior's conditional "
                             "spread" if mean is not None else "") +
                         "; excludes model error, soft-tissue motion, marker placement, "
                         "filter correlation and wrong IK branches")
    zero = np.asarray(zero_offsets, float)
    lo, hi = model.lower - zero, model.upper - zero
    out = np.array(angles, float)
    sd = np.full((T, n), np.nan) if want_sd else None
    filled = np.zeros(T, np.int32)
    usable = want_sd and np.isfinite(sigma) and sigma > 0
    if want_sd and not usable:
        log.warning("no marker noise estimate (no converged frame with spare degrees of "
                    "freedom): sd columns are NaN; pass --marker-noise-mm")
    for s in range(0, T, BLOCK_FRAMES):
        e = min(T, s + BLOCK_FRAMES)
        det = ik.determined[s:e]
        ikc = None
        if usable:
            W = used_weights(ik.residuals_mm[s:e], w_model)
            ikc = frame_covariances(model, ik.angles[s:e], det, W, sigma,
                                    root_pose=None if root is None else root[s:e])
        if mean is not None and cov is not None:
            x, was, ikc = conditional_fill(out[s:e], det, mean, cov, lower=lo, upper=hi,
                                           ik_cov=ikc, n_postures=n_post)
            out[s:e] = x
            filled[s:e] = was.sum(axis=1)
        if sd is not None and ikc is not None:
            sd[s:e] = np.sqrt(np.clip(np.diagonal(ikc, axis1=1, axis2=2), 0.0, None))
    quality: dict[str, np.ndarray] = {}
    if mean is not None:
        quality["prior_filled"] = filled
        summary["prior"] = str(config.prior)
        summary["prior_filled_dof_frames"] = int(filled.sum())
        summary["prior_filled_frames"] = int((filled > 0).sum())
    if sd is not None:
        for j, d in enumerate(names):
            quality[f"sd_{d}"] = sd[:, j]
    return out, quality, summary
