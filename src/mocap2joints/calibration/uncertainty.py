"""Noise model of the calibration fit: data and prior sds, parameter uncertainty."""

from __future__ import annotations

import numpy as np

__all__ = ["SIGMA_DATA", "PRIOR_SD", "uncertainty"]

#: Assumed sd of an averaged reference marker [m]: weights the data against the prior
#: (the reported parameter sds use the estimated noise instead).
SIGMA_DATA = 1e-4
#: Prior sds: offset angles [rad], lengths [fraction of nominal, floor in m], marker
#: offset coordinates [m].
PRIOR_SD: dict[str, float] = {"offset_angle": 0.5, "length_rel": 0.2, "length_min": 2e-3,
                              "base": 0.010, "marker_offset": 0.010}


def uncertainty(P, J, target, free, prior, rows_m, sw, scatter):
    """Parameter sds [param units] with the palm registration as a nuisance.

    The registered markers carry the registration error of the palm frame, a small
    rigid motion ``(phi, t)`` common to all markers (``d m = -[m]x phi + t``).  It
    is estimated jointly with the free parameters from all measured markers (palm
    markers included, whose model positions do not depend on the parameters), so
    the marginal sds include it.  ``Cov = (A^T A / s^2 + diag(prior^-2, 0))^-1`` with
    ``A = [J_theta, J_pose]`` (weighted) and ``s^2`` the larger of
    ``RSS / (rows - free - 6)`` and the window-scatter variance of a marker mean.
    """
    M = len(P)
    Jm = J.reshape(M, 3, -1)[rows_m][:, :, free] * sw[rows_m, None, None]
    m = target[rows_m]
    skew = np.zeros((len(m), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -m[:, 2], m[:, 1], -m[:, 0]
    skew -= skew.transpose(0, 2, 1)
    Jp = np.concatenate([skew, -np.broadcast_to(np.eye(3), skew.shape)], axis=2)
    A = np.concatenate([Jm, Jp * sw[rows_m, None, None]], axis=2).reshape(3 * len(m), -1)
    r = ((P - target)[rows_m] * sw[rows_m, None]).ravel()
    dof = r.size - A.shape[1]
    s_scatter = float(np.mean(scatter**2)) if scatter.size else 0.0
    s_resid = float(r @ r / dof) if dof > 0 else 0.0
    if s_resid >= s_scatter and dof > 0:
        s2, source = s_resid, "residual"
    else:
        s2, source = (s_scatter, "window scatter") if scatter.size else (SIGMA_DATA**2, "assumed")
    s2 = max(s2, 1e-18)
    reg = np.concatenate([1.0 / prior[free] ** 2, np.zeros(6)])
    cov = np.linalg.pinv(A.T @ A / s2 + np.diag(reg))
    sds = np.zeros(len(free))
    sds[free] = np.sqrt(np.clip(np.diag(cov)[: int(free.sum())], 0, None))
    return s2, source, sds
