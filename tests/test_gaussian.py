"""The one posterior helper (mocap2joints.gaussian) against the explicit-inverse formulas."""

import numpy as np
import pytest

from mocap2joints.gaussian import condition_on, linear_update, whiten


def _spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.5 * np.eye(n)


def test_linear_update_is_the_mve_posterior(rng):
    P, H = _spd(rng, 6), rng.normal(size=(3, 6))
    R = np.diag(rng.uniform(0.1, 0.3, 3))
    up = linear_update(P, H, R)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)  # oracle: eq. 15 / 13 with explicit inverses
    np.testing.assert_allclose(up.gain, K, atol=1e-12)
    np.testing.assert_allclose(up.covariance, P - K @ H @ P, atol=1e-12)
    np.testing.assert_array_equal(up.covariance, up.covariance.T)
    r = rng.normal(size=(4, 3))
    np.testing.assert_allclose(up.mahalanobis_squared(r),
                               np.einsum("ij,jk,ik->i", r, np.linalg.inv(S), r), rtol=1e-10)


@pytest.mark.parametrize("noise_var", [0.0, 0.05])
def test_condition_on_is_the_conditional_gaussian(rng, noise_var):
    P = _spd(rng, 7)
    d, u = [5, 1, 3], [0, 2, 4, 6]
    up = condition_on(P, d, noise_var=noise_var)
    A = np.linalg.inv(P[np.ix_(d, d)] + noise_var * np.eye(3))
    np.testing.assert_allclose(up.gain[u], P[np.ix_(u, d)] @ A, atol=1e-12)
    np.testing.assert_allclose(up.covariance, P - P[:, d] @ A @ P[d, :], atol=1e-12)
    if noise_var == 0.0:  # exact readings: the observed DoFs are known
        np.testing.assert_allclose(up.gain[d], np.eye(3), atol=1e-12)
        np.testing.assert_allclose(up.covariance[np.ix_(d, d)], 0.0, atol=1e-12)


def test_whiten_stacks_match_one_by_one(rng):
    S = np.stack([_spd(rng, 4) for _ in range(5)])
    B = rng.normal(size=(5, 4, 6))
    L, W = whiten(S, B)
    for k in range(5):
        Lk, Wk = whiten(S[k], B[k])
        np.testing.assert_allclose(L[k], Lk, atol=1e-12)
        np.testing.assert_allclose(W[k], Wk, atol=1e-10)
        np.testing.assert_allclose(Lk @ Wk, B[k], atol=1e-10)
    with pytest.raises(np.linalg.LinAlgError):
        whiten(-np.eye(3), np.ones((3, 1)))
