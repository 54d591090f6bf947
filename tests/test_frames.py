"""Palm-frame registration (preprocess/frames.py) against known rigid motions.

Oracle: points moved by a random rotation (scipy's uniform ``Rotation.random``) and
translation; exact data must be recovered to rounding (1e-12), noisy data to the
noise level.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap2joints.config import PalmConfig
from mocap2joints.errors import DimensionError
from mocap2joints.preprocess.frames import apply_transform, kabsch, register_palm
from mocap2joints.trajectories import MarkerTrajectories

EXACT = 1e-12  # rotations/translations of ~0.1 m points from exact correspondences


def _motion(rng, T):
    R = Rotation.random(T, random_state=int(rng.integers(2**31))).as_matrix()
    t = rng.uniform(-1, 1, (T, 3))
    return R, t


def _palm_points(rng, K=4):
    return rng.uniform(-0.05, 0.05, (K, 3))


def test_kabsch_recovers_a_known_motion(rng):
    T = 20
    src = np.stack([_palm_points(rng, 5) for _ in range(T)])
    R, t = _motion(rng, T)
    dst = np.einsum("tij,tkj->tki", R, src) + t[:, None]
    Rh, th, rms, n = kabsch(src, dst)
    np.testing.assert_allclose(Rh, R, atol=EXACT)
    np.testing.assert_allclose(th, t, atol=EXACT)
    assert np.all(rms < EXACT) and np.all(n == 5)
    np.testing.assert_allclose(np.linalg.det(Rh), 1.0, atol=EXACT)


def test_kabsch_is_never_a_reflection(rng):
    src = _palm_points(rng, 4)[None]
    mirrored = src * np.array([1.0, 1.0, -1.0])  # best orthogonal fit is a reflection
    R, _, rms, _ = kabsch(src, mirrored)
    np.testing.assert_allclose(np.linalg.det(R[0]), 1.0, atol=EXACT)
    assert rms[0] > 1e-3  # a proper rotation cannot fit a mirror image


def test_kabsch_weights_nan_and_too_few_points(rng):
    src = _palm_points(rng, 5)[None].repeat(3, axis=0)
    R, t = _motion(rng, 3)
    dst = np.einsum("tij,tkj->tki", R, src) + t[:, None]
    dst[0, 4] += 0.02  # an outlier ...
    w = np.array([1.0, 1.0, 1.0, 1.0, 0.0])  # ... with weight 0 is ignored
    dst[1, 0] = np.nan  # a missing point is ignored
    dst[2, 2:] = np.nan  # two points left: no registration
    Rh, th, rms, n = kabsch(src, dst, w)
    np.testing.assert_allclose(Rh[:2], R[:2], atol=EXACT)
    np.testing.assert_allclose(th[:2], t[:2], atol=EXACT)
    assert list(n) == [5, 4, 2]
    assert np.isnan(Rh[2]).all() and np.isnan(th[2]).all() and np.isnan(rms[2])
    with pytest.raises(DimensionError, match="kabsch"):
        kabsch(src[:, :3], dst)


def test_apply_transform_matches_matrix_product(rng):
    R, t = _motion(rng, 4)
    T = np.zeros((4, 4, 4))
    T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = R, t, 1.0
    P = rng.normal(size=(4, 6, 3))
    homog = np.concatenate([P, np.ones((4, 6, 1))], axis=2)
    np.testing.assert_allclose(apply_transform(T, P), np.einsum("tij,tkj->tki", T, homog)[..., :3],
                               atol=EXACT)


def test_register_palm_expresses_markers_in_the_palm_frame_and_flags_bad_frames(rng):
    T = 6
    palm = _palm_points(rng, 3) * 2  # three palm markers, a triangle of a few cm
    finger = rng.uniform(-0.1, 0.1, (2, 3))
    local = np.vstack([palm, finger])  # markers in S_H
    R, t = _motion(rng, T)  # T_MC_H per frame
    pos = np.einsum("tij,kj->tki", R, local) + t[:, None]
    pos[1, 0] = np.nan  # frame 1: a palm marker missing -> 2 left
    pos[2, :3] = pos[2, 0] + np.outer(np.arange(3), [1e-3, 0, 0])  # frame 2: collinear palm
    c = pos[3, :3].mean(axis=0)
    pos[3, :3] = c + 1.5 * (pos[3, :3] - c)  # frame 3: palm 50 % larger -> residual >> 5 mm
    names = ("P1", "P2", "P3", "F1", "F2")
    traj = MarkerTrajectories(pos, names, 100.0)
    reg = register_palm(traj, names[:3], palm, config=PalmConfig(max_rms_mm=5.0))
    assert list(reg.ok) == [True, False, False, False, True, True]
    assert list(reg.reason) == ["", "missing", "degenerate", "residual", "", ""]
    good = reg.ok
    # T_H_MC is the inverse of the known motion; all markers come back to S_H
    np.testing.assert_allclose(reg.T_H_MC[good, :3, :3], R[good].transpose(0, 2, 1), atol=EXACT)
    np.testing.assert_allclose(reg.markers.positions[good], np.broadcast_to(local, (3, 5, 3)),
                               atol=EXACT)
    assert np.isnan(reg.T_H_MC[~good]).all() and np.isnan(reg.markers.positions[~good]).all()
    assert reg.markers.frame == "S_H"
    assert reg.rms_mm[3] > 5.0 and np.all(reg.rms_mm[good] < 1e-9)


def test_register_palm_noisy_residual_matches_noise(rng):
    """Noise sd s per coordinate: the RMS of the 3-D residual is ~ s sqrt(3 (K - 2) / K)."""
    T, s = 400, 0.5e-3
    palm = np.array([[0.0, 0.0, 0.0], [0.08, 0.0, 0.0], [0.0, 0.06, 0.0], [0.07, 0.05, 0.01]])
    R, t = _motion(rng, T)
    pos = np.einsum("tij,kj->tki", R, palm) + t[:, None] + rng.normal(0, s, (T, 4, 3))
    traj = MarkerTrajectories(pos, ("A", "B", "C", "D"), 100.0)
    reg = register_palm(traj, ("A", "B", "C", "D"), palm)
    assert reg.ok.all()
    # 4 points x 3 coords - 6 rigid DoF = 6 residual degrees of freedom out of 12
    expected_mm = s * 1e3 * np.sqrt(6 / 4)
    assert abs(np.sqrt(np.mean(reg.rms_mm**2)) - expected_mm) < 0.05 * expected_mm
