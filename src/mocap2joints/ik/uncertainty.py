"""Per-frame uncertainty of IK angles from the Gauss-Newton information at the solution.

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
"""

from __future__ import annotations

import numpy as np

from mocap2joints.errors import ConfigError

__all__ = ["estimate_marker_noise", "frame_covariances", "used_weights"]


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
