"""The IK covariance against a Monte Carlo of the solver itself (independent oracle)."""

import numpy as np
import pytest
from conftest import random_postures

from mocap2joints.ik.posterior import estimate_marker_noise, frame_covariances, used_weights
from mocap2joints.ik.solver import solve_ik


@pytest.mark.parametrize("free_root", [False, True])
def test_predicted_sd_matches_the_spread_of_ik_over_noise_draws(hand, free_root):
    rng = np.random.default_rng(11)
    q = random_postures(hand, 1, rng, margin=0.25)[0]
    clean = hand.marker_positions(q)
    sigma = 0.5e-3
    n = 400
    noisy = clean[None] + rng.normal(0, sigma, (n, *clean.shape))
    res = solve_ik(hand, noisy, q0=q, free_root=free_root)
    assert res.determined.all() and res.converged.all()
    W = used_weights(res.residuals_mm, hand.markerset.weights)
    cov = frame_covariances(hand, res.angles[:1], res.determined[:1], W[:1], sigma,
                            root_pose=None if res.root_pose is None else res.root_pose[:1])
    predicted = np.sqrt(np.diag(cov[0]))
    empirical = res.angles.std(axis=0, ddof=1)
    # sd of a sample sd over 400 draws: 3.5 %; first-order (Gauss-Newton) vs the true
    # nonlinear spread at 0.5 mm: a few %: within 15 % on every DoF
    np.testing.assert_allclose(empirical / predicted, 1.0, atol=0.15)
    # the pooled noise estimate recovers sigma (dof = 57 - 15 (- 6) per frame)
    n_vars = res.determined.sum(axis=1) + (6 if free_root else 0)
    est, dof = estimate_marker_noise(res.residuals_mm, hand.markerset.weights, n_vars,
                                     res.converged)
    assert dof == n * (3 * hand.n_markers - n_vars[0])
    assert est == pytest.approx(sigma, rel=0.03)
