"""The IK stage's posterior: per-frame uncertainty and prior-regularised IK.

Two steps after the marker-only IK (the pipeline's ``--uncertainty`` / ``--prior``
hook, :func:`regularise`): the covariance of each frame's angles from the
Gauss-Newton information, then, with a synergy prior, the DoFs the markers cannot
see filled from the prior conditioned on those they can.  The conditional Gaussian
is :func:`mocap2joints.gaussian.condition_on`; the prior file is read by
:func:`mocap2joints.io.priorfile.read_prior_arrays` (both upstream of this stage).

Per-frame uncertainty
---------------------
IK minimises ``F(q) = 1/2 sum_k w_k ||p_k(q) - m_k||^2`` (:mod:`mocap2joints.ik.solver`).
If every measured coordinate carries independent Gaussian noise of variance
``sigma^2 / w_k``, the least-squares solution has (to first order) covariance

    ``Sigma = (J^T W J / sigma^2)^-1``,

with ``J`` the marker Jacobian (3M x variables) at the solution and ``W`` the marker
weights repeated per coordinate (0 for a missing marker).  The variables are the
frame's *determined* DoFs and, with the joint palm (``free_root``), the six palm
correction DoFs, which are nuisance parameters: their uncertainty is propagated
into the angles' marginal covariance.  Undetermined DoFs get NaN.

``J`` is the model's own Jacobian (:meth:`HandModel.jacobian`, Pinocchio, in the
model's root frame), rotated by the palm correction ``C`` when there is one; the
palm-correction columns are the left-perturbed rigid motion ``[I, -[C p_k]x]``.

``sigma`` [m] is either given (``--marker-noise-mm``) or estimated from the trial
(:func:`estimate_marker_noise`): the pooled weighted residual sum of squares of the
converged frames over their degrees of freedom ``3 M_used - n_variables``.

What the sd does **not** include: model error (segment lengths, marker offsets,
the missing DIP joint), soft-tissue motion and marker-placement error (they are not
white noise: they bias the angles, and in the residuals they only inflate the
estimated ``sigma``), the palm registration error of ``--palm kabsch`` (the palm is
then taken as known), the time correlation a filter introduces, and the error of a
wrong IK branch (e.g. the thumb's TM/TI ambiguity with a single nail marker).

Prior fill
----------
In a frame where the markers determine the DoFs ``d`` but not ``u`` (an occluded
finger, missing markers), the undetermined ones are the MAP (= mean) of the prior
``N(mu, P)`` conditioned on the determined angles (paper eq. 11 with ``y = x_d``):

    ``x_u = mu_u + G (x_d - mu_d)``,  ``G = P_ud P_dd^-1``,
    ``Cov(x_u) = P_uu - G P_du + G Sigma_dd G^T``,

where ``Sigma_dd`` is the IK covariance of the determined angles
(above), so the filled DoFs' sd holds both the prior's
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

__all__ = ["estimate_marker_noise", "frame_covariances", "used_weights", "conditional_fill",
           "regularise", "BLOCK_FRAMES"]


def used_weights(residuals_mm: np.ndarray, weights: np.ndarray, /) -> np.ndarray:
    """Weights (T, M) of the markers a frame's IK used (0 where the residual is NaN)."""
    w = np.broadcast_to(np.asarray(weights, float), residuals_mm.shape)
    return np.where(np.isfinite(residuals_mm), w, 0.0)


def estimate_marker_noise(residuals_mm: np.ndarray, weights: np.ndarray, n_variables: np.ndarray,
                          frames: np.ndarray, /) -> tuple[float, int]:
    """Pooled marker noise sd [m] from IK residuals.

    Parameters
    ----------
    residuals_mm : ndarray, shape (T, M)
        Residual norms ``||p_k(q) - m_k||`` [mm], NaN for unused markers.
    weights : ndarray, shape (M,) or (T, M)
        Marker weights.
    n_variables : ndarray, shape (T,)
        Solver variables determined in each frame (DoFs + palm DoFs).
    frames : ndarray of bool, shape (T,)
        Frames to pool (e.g. the converged ones).

    Returns
    -------
    sigma : float
        ``sqrt(sum_t RSS_t / sum_t dof_t)`` [m] with ``RSS_t = sum_k w_k r_tk^2`` and
        ``dof_t = 3 M_used,t - n_variables,t``; NaN when no degrees of freedom.
    dof : int
        Degrees of freedom pooled.
    """
    W = used_weights(residuals_mm, weights)
    r2 = np.where(W > 0, np.nan_to_num(residuals_mm) * 1e-3, 0.0) ** 2
    rss = np.sum(W * r2, axis=1)
    dof = 3 * np.sum(W > 0, axis=1) - np.asarray(n_variables)
    sel = np.asarray(frames, bool) & (dof > 0) & np.isfinite(rss)
    total = int(dof[sel].sum())
    if total <= 0:
        return float("nan"), 0
    return float(np.sqrt(rss[sel].sum() / total)), total


def _skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` for a batch of vectors (M, 3) -> (M, 3, 3)."""
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def frame_covariances(model, angles: np.ndarray, determined: np.ndarray, weights: np.ndarray,
                      sigma_m: float, /, *, root_pose: np.ndarray | None = None,
                      fill: np.ndarray | None = None, max_condition: float = 1e12
                      ) -> np.ndarray:
    """Covariance of the IK angles of each frame, ``(J^T W J / sigma^2)^-1`` marginalised.

    Parameters
    ----------
    model : HandModel
        The model the IK used (absolute angles, root frame).
    angles : ndarray, shape (B, n)
        IK solution [rad], model convention (absolute), NaN where undetermined.
    determined : ndarray of bool, shape (B, n)
        DoFs determined in each frame.
    weights : ndarray, shape (B, M)
        Weights of the markers used (0: missing), see :func:`used_weights`.
    sigma_m : float
        Marker noise sd per coordinate for weight 1 [m].
    root_pose : ndarray, shape (B, 4, 4), optional
        Palm correction ``C`` of the joint palm (NaN rows: not determined, then the
        palm is taken as known).
    fill : ndarray, shape (B, n), optional
        Angles [rad] to evaluate the Jacobian at for undetermined DoFs (default: the
        model's neutral pose); they do not enter the covariance.
    max_condition : float
        Frames whose information matrix is worse conditioned get NaN.

    Returns
    -------
    ndarray, shape (B, n, n)
        [rad^2]; rows and columns of undetermined DoFs are NaN.
    """
    if not (np.isfinite(sigma_m) and sigma_m > 0):
        raise ConfigError(f"marker noise sd must be positive, got {sigma_m!r} m")
    B, n = angles.shape
    out = np.full((B, n, n), np.nan)
    neutral = np.asarray(model.neutral(), float)
    for t in range(B):
        d = np.flatnonzero(determined[t])
        if d.size == 0:
            continue
        base = neutral if fill is None else np.asarray(fill[t], float)
        q = np.where(determined[t], angles[t], base)
        q = np.where(np.isfinite(q), q, neutral)
        J = model.jacobian(q).reshape(-1, 3, n)  # (M, 3, n), root frame
        cols = J[:, :, d]
        if root_pose is not None and np.all(np.isfinite(root_pose[t])):
            R, tc = root_pose[t, :3, :3], root_pose[t, :3, 3]
            p = model.marker_positions(q) @ R.T + tc  # C p_k, input frame
            cols = np.einsum("ij,mjk->mik", R, cols)
            rigid = np.concatenate([np.broadcast_to(np.eye(3), p.shape[:1] + (3, 3)),
                                    -_skew(p)], axis=2)  # (M, 3, 6)
            cols = np.concatenate([cols, rigid], axis=2)
        A = cols.reshape(-1, cols.shape[2])
        w3 = np.repeat(weights[t], 3)
        info = (A.T * w3) @ A / sigma_m**2
        evals, evecs = np.linalg.eigh(info)
        if evals[0] <= 0 or evals[-1] > max_condition * evals[0]:
            continue
        cov = (evecs / evals) @ evecs.T
        out[t][np.ix_(d, d)] = cov[:d.size, :d.size]
    return out


log = logging.getLogger(__name__)

#: Frames whose covariances are held at once (15 DoFs: ~27 MB).
BLOCK_FRAMES = 15_000


def _prior_in_model_order(dofs, mean, cov, dof_names) -> tuple[np.ndarray, np.ndarray]:
    names, dofs = tuple(dof_names), tuple(dofs)
    if set(dofs) != set(names):
        missing = [d for d in names if d not in dofs]
        extra = [d for d in dofs if d not in names]
        raise ConfigError(f"the prior's DoFs do not match the model's: missing "
                          f"{' '.join(missing) or '-'}, extra {' '.join(extra) or '-'}")
    idx = [dofs.index(d) for d in names]
    return np.asarray(mean, float)[idx], np.asarray(cov, float)[np.ix_(idx, idx)]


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
    names = tuple(model.dof_names)
    T, n = angles.shape
    mean, cov, n_post = _read_prior(config, names)
    want_sd = config.prior is not None or config.uncertainty or \
        config.marker_noise_mm is not None
    summary: dict[str, Any] = {}
    sigma = float("nan")
    if want_sd:
        sigma = _marker_noise(model, ik, config, frames_ok, summary,
                              with_prior=mean is not None)
    zero = np.asarray(zero_offsets, float)
    lo, hi = model.lower - zero, model.upper - zero
    out = np.array(angles, float)
    sd = np.full((T, n), np.nan) if want_sd else None
    filled = np.zeros(T, np.int32)
    usable = want_sd and np.isfinite(sigma) and sigma > 0
    if want_sd and not usable:
        log.warning("no marker noise estimate (no converged frame with spare degrees of "
                    "freedom): sd columns are NaN; pass --marker-noise-mm")
    prior = (mean, cov, n_post) if mean is not None and cov is not None else None
    for s in range(0, T, BLOCK_FRAMES):
        e = min(T, s + BLOCK_FRAMES)
        _regularise_block(model, ik, slice(s, e), out, filled, sd, sigma=sigma if usable
                          else None, prior=prior, lower=lo, upper=hi)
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


def _read_prior(config, names: tuple[str, ...]
                ) -> tuple[np.ndarray | None, np.ndarray | None, int | None]:
    """Mean, covariance (in ``names`` order) and posture count of ``config.prior``, if any."""
    from mocap2joints.io.files import sha256_file
    from mocap2joints.io.priorfile import read_n_postures, read_prior_arrays

    if config.prior is None:
        return None, None, None
    if config.prior_sha256 is not None and sha256_file(config.prior) != config.prior_sha256:
        raise FileFormatError("the prior file changed since the run started (SHA-256 "
                              "mismatch); re-run", path=config.prior)
    dofs, p_mean, p_cov, data = read_prior_arrays(config.prior)
    n_post = read_n_postures(data, config.prior)
    mean, cov = _prior_in_model_order(dofs, p_mean, p_cov, names)
    return mean, cov, n_post


def _marker_noise(model, ik, config, frames_ok, summary: dict[str, Any], *,
                  with_prior: bool) -> float:
    """Marker noise sd [m] (given or estimated); what it is goes into ``summary``."""
    if config.marker_noise_mm is not None:
        sigma, source = float(config.marker_noise_mm) * 1e-3, "given (--marker-noise-mm)"
    else:
        root = ik.root_pose
        n_vars = ik.determined.sum(axis=1) + (6 * ik.root_determined if root is not None and
                                              ik.root_determined is not None else 0)
        w_model = np.asarray(model.markerset.weights, float)
        ok = ik.converged if frames_ok is None else np.asarray(frames_ok, bool)
        sigma, dof = estimate_marker_noise(ik.residuals_mm, w_model, n_vars, ok)
        source = f"estimated from the residuals of the converged frames ({dof} dof)"
    summary["marker_noise_mm"] = None if not np.isfinite(sigma) else sigma * 1e3
    summary["marker_noise_source"] = source
    summary["sd"] = ("posterior sd of each angle: IK Gauss-Newton information at the "
                     "solution with the marker noise above" + (
                         " and, for DoFs filled from the prior, the prior's conditional "
                         "spread" if with_prior else "") +
                     "; excludes model error, soft-tissue motion, marker placement, "
                     "filter correlation and wrong IK branches")
    return sigma


def _regularise_block(model, ik, frames: slice, out: np.ndarray, filled: np.ndarray,
                      sd: np.ndarray | None, *, sigma: float | None, prior: tuple | None,
                      lower: np.ndarray, upper: np.ndarray) -> None:
    """Fill (with a ``prior``) and sd (with a usable ``sigma``) of one block of frames, in place."""
    det = ik.determined[frames]
    root = ik.root_pose
    ikc = None
    if sigma is not None:
        W = used_weights(ik.residuals_mm[frames], np.asarray(model.markerset.weights, float))
        ikc = frame_covariances(model, ik.angles[frames], det, W, sigma,
                                root_pose=None if root is None else root[frames])
    if prior is not None:
        mean, cov, n_post = prior
        x, was, ikc = conditional_fill(out[frames], det, mean, cov, lower=lower, upper=upper,
                                       ik_cov=ikc, n_postures=n_post)
        out[frames] = x
        filled[frames] = was.sum(axis=1)
    if sd is not None and ikc is not None:
        sd[frames] = np.sqrt(np.clip(np.diagonal(ikc, axis1=1, axis2=2), 0.0, None))
