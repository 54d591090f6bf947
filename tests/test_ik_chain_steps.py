"""The per-chain solver's compiled steps against NumPy oracles.

The bundled hand's chains have at most 4 joints, so the per-chain normal equations
always take the scalar path (``_normal_small``); the general path (``_normal``, chains
of 5 or more joints, e.g. a custom URDF) is checked here on random chains, both against
``sum_k w_k J_k^T J_k`` built in NumPy from the columns ``a_j x (y_k - o_j)``.
"""

import numpy as np
import pytest

from mocap2joints.ik import _chain
from mocap2joints.ik._kinematics import sincos_step


def _random_chain(rng, n, n_markers):
    """A serial chain of ``n`` joints hanging off the root, markers on random joints."""
    jparent = np.arange(-1, n - 1)
    mjoint = rng.integers(0, n, n_markers)
    Y, meas = rng.normal(0, 0.05, (n_markers, 3)), rng.normal(0, 0.05, (n_markers, 3))
    ow = rng.normal(0, 0.05, (n + 1, 3))
    aw = rng.normal(size=(n, 3))
    aw /= np.linalg.norm(aw, axis=1, keepdims=True)
    w = rng.uniform(0.5, 2.0, n_markers)
    w[0] = 0.0  # a missing marker: no share
    return jparent, mjoint, Y, meas, ow, aw, w


def _oracle(jparent, mjoint, Y, meas, ow, aw, w, n):
    H, g = np.zeros((n, n)), np.zeros(n)
    for k in range(len(Y)):
        J = np.zeros((3, n))
        j = mjoint[k]
        while j >= 0:
            J[:, j] = np.cross(aw[j], Y[k] - ow[j])
            j = jparent[j]
        H += w[k] * J.T @ J
        g += w[k] * J.T @ (Y[k] - meas[k])
    return H, g


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7])
def test_chain_normal_equations_match_numpy(n):
    rng = np.random.default_rng(n)
    M = 3 * n + 2
    jparent, mjoint, Y, meas, ow, aw, w = _random_chain(rng, n, M)
    cmidx = rng.permutation(M)  # the chain's markers, in any order
    H, g = np.full((n, n), np.nan), np.full(n, np.nan)  # every entry must be written
    Jc, idx = np.zeros((n, 3)), np.zeros(n, np.int64)
    _chain._normal(0, n, 0, M, meas, w, jparent, mjoint, cmidx, Y, ow, aw, Jc, idx, H, g)
    H0, g0 = _oracle(jparent, mjoint, Y, meas, ow, aw, w, n)
    np.testing.assert_allclose(H, H0, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(g, g0, rtol=1e-12, atol=1e-15)


def test_sincos_step_follows_the_angle_over_many_steps():
    """Accumulating small and large steps by angle addition stays on cos/sin of the sum."""
    rng = np.random.default_rng(0)
    d = np.concatenate([rng.normal(0, 0.01, 200), rng.uniform(-1, 1, 20)])
    rng.shuffle(d)
    q = 0.3
    c, s = np.cos(q), np.sin(q)
    err = 0.0
    for di in d:
        c, s = sincos_step(c, s, di)
        q += di
        err = max(err, abs(c - np.cos(q)), abs(s - np.sin(q)))
    assert err < 1e-13  # 220 steps of ~1 ulp each; a solve re-anchors on cos/sin every frame
