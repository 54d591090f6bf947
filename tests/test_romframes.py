"""Held-out ROM frames: spread over the diversity order, never more than a quarter."""

import numpy as np
import pytest

from mocap2joints.calibration.romframes import split_held_out


@pytest.mark.parametrize("n_pool, n_fit, n_held, expect_held", [
    (510, 500, 10, 10), (40, 30, 10, 10), (15, 500, 10, 3), (3, 500, 10, 0), (100, 30, 0, 0),
])
def test_split_held_out_counts_disjoint_and_spread(n_pool, n_fit, n_held, expect_held):
    order = np.random.default_rng(n_pool).permutation(1000)[:n_pool]
    fit, held = split_held_out(order, n_fit, n_held)
    assert len(held) == expect_held == min(n_held, n_pool // 4)
    assert len(fit) == min(n_fit, n_pool - len(held))
    assert not set(fit) & set(held) and set(fit) | set(held) <= set(order)
    pos = np.flatnonzero(np.isin(order, held))  # where the held-out frames sit in the order
    if len(held) > 1:  # spread: evenly spaced from the second frame on
        assert pos[0] == 1 and len(set(np.diff(pos))) == 1
        assert pos[-1] >= n_pool * (len(held) - 1) // len(held) - n_pool // len(held)
    np.testing.assert_array_equal(fit, [i for i in order if i not in set(held)][:n_fit])
