"""Palm-frame registration: express capture-frame markers in the palm frame S_H.

For every frame, the rigid transform ``T_H_MC`` minimising

    sum_k w_k || T_H_MC @ m_k - p_k ||^2       (k over measured palm markers)

is found in closed form (Kabsch / Horn, SVD with the reflection guard), where
``m_k`` are the measured palm markers in S_MC and ``p_k`` the model's palm markers
in S_H (marker-set offsets on the root link).  Frames with fewer than 3 measured
palm markers, a degenerate (collinear) triangle, or an RMS fit residual above the
threshold are flagged (``ok = False``) and their transform is NaN: never guessed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap2joints.config import PalmConfig
from mocap2joints.errors import DimensionError
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["PalmRegistration", "kabsch", "register_palm", "apply_transform"]


@dataclass(frozen=True, eq=False)
class PalmRegistration:
    """Result of :func:`register_palm`.

    Attributes
    ----------
    T_H_MC : ndarray (T, 4, 4)
        Capture -> palm frame transforms (NaN where not ok).
    rms_mm : ndarray (T,)
        RMS palm-marker residual of the fit [mm].
    ok : ndarray (T,) bool
        Frame registered.
    reason : ndarray (T,) object
        Why a frame was flagged ("" when ok): "missing", "degenerate", "residual".
    markers : MarkerTrajectories
        All markers expressed in S_H (NaN in flagged frames).
    """

    T_H_MC: np.ndarray
    rms_mm: np.ndarray
    ok: np.ndarray
    reason: np.ndarray
    markers: MarkerTrajectories


def kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None = None):
    """Batched weighted rigid registration ``dst ~ R @ src + t``.

    Parameters
    ----------
    src, dst : ndarray (T, K, 3)
        Corresponding points; NaN rows are ignored (weight 0).
    w : ndarray (K,), optional
        Point weights.

    Returns
    -------
    R : ndarray (T, 3, 3), t : ndarray (T, 3), rms : ndarray (T,), n_used : ndarray (T,)
        Rotation, translation, weighted RMS residual [same unit as input] and the number
        of points used.  Frames with < 3 points give NaN.
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 3 or src.shape[2] != 3:
        raise DimensionError(f"kabsch needs two (T, K, 3) arrays, got {src.shape}, {dst.shape}")
    T, K, _ = src.shape
    w = np.ones(K) if w is None else np.asarray(w, float)
    valid = np.isfinite(src).all(2) & np.isfinite(dst).all(2)
    W = np.where(valid, w[None, :], 0.0)
    n_used = valid.sum(1)
    wsum = W.sum(1)
    safe = np.where(wsum > 0, wsum, 1.0)
    s0 = np.where(valid[..., None], src, 0.0)
    d0 = np.where(valid[..., None], dst, 0.0)
    cs = (W[..., None] * s0).sum(1) / safe[:, None]
    cd = (W[..., None] * d0).sum(1) / safe[:, None]
    A = s0 - cs[:, None]
    B = d0 - cd[:, None]
    Hm = np.matmul((W[..., None] * A).transpose(0, 2, 1), B)  # sum_k w_k a_k b_k^T
    U, _, Vt = np.linalg.svd(Hm)
    V = Vt.transpose(0, 2, 1)
    Ut = U.transpose(0, 2, 1)
    d = np.sign(np.linalg.det(np.matmul(V, Ut)))
    d = np.where(d == 0, 1.0, d)
    D = np.ones((T, 1, 3))
    D[:, 0, 2] = d
    R = np.matmul(V * D, Ut)  # V diag(1, 1, d) U^T
    t = cd - np.matmul(R, cs[..., None])[..., 0]
    res = np.matmul(s0, R.transpose(0, 2, 1)) + t[:, None] - d0
    rms = np.sqrt((W * (res**2).sum(2)).sum(1) / safe)
    bad = n_used < 3
    R[bad] = np.nan
    t[bad] = np.nan
    rms = np.where(bad, np.nan, rms)
    return R, t, rms, n_used


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply per-frame transforms ``T`` (T, 4, 4) to points (T, M, 3)."""
    return np.matmul(points, T[:, :3, :3].transpose(0, 2, 1)) + T[:, None, :3, 3]


def register_palm(traj: MarkerTrajectories, palm_names, palm_model_points: np.ndarray,
                  *, config: PalmConfig | None = None, weights=None) -> PalmRegistration:
    """Express all markers of ``traj`` in the palm frame.

    Parameters
    ----------
    traj : MarkerTrajectories
        Markers in the capture frame S_MC [m].
    palm_names : sequence of str
        Names (in ``traj``) of the palm markers.
    palm_model_points : ndarray (K, 3)
        The same markers in the palm frame S_H [m] (model marker offsets).
    config : PalmConfig
        Degeneracy and residual thresholds.
    """
    config = config or PalmConfig()
    palm_names = list(palm_names)
    P = np.asarray(palm_model_points, float)
    idx = [traj.index(n) for n in palm_names]
    meas = traj.positions[:, idx, :]
    Tn = traj.n_frames
    R, t, rms, n_used = kabsch(meas, np.broadcast_to(P, meas.shape), weights)
    rms_mm = rms * 1e3
    # degeneracy: area of the measured palm polygon (largest triangle of measured points)
    area = _max_triangle_area(meas) * 1e6  # mm^2
    reason = np.full(Tn, "", dtype=object)
    reason[n_used < 3] = "missing"
    reason[(n_used >= 3) & (area < config.min_area_mm2)] = "degenerate"
    reason[(reason == "") & ~(rms_mm <= config.max_rms_mm)] = "residual"
    ok = reason == ""
    T = np.full((Tn, 4, 4), np.nan)
    T[ok, :3, :3] = R[ok]
    T[ok, :3, 3] = t[ok]
    T[ok, 3] = (0, 0, 0, 1)
    # every frame at once: a flagged frame's transform is NaN, so are its markers (no
    # subset copies of the positions: one output array, transformed in place)
    pos = np.matmul(traj.positions, T[:, :3, :3].transpose(0, 2, 1))
    pos += T[:, None, :3, 3]
    markers = traj.replace(positions=pos, frame="S_H")
    return PalmRegistration(T, rms_mm, ok, reason, markers)


def _max_triangle_area(pts: np.ndarray) -> np.ndarray:
    """Largest triangle area over all triples of measured points, per frame (T,)."""
    T, K, _ = pts.shape
    best = np.zeros(T)
    for i in range(K):
        for j in range(i + 1, K):
            for k in range(j + 1, K):
                a = np.linalg.norm(np.cross(pts[:, j] - pts[:, i], pts[:, k] - pts[:, i]), axis=1)
                best = np.fmax(best, 0.5 * a)
    return np.nan_to_num(best, nan=0.0)
