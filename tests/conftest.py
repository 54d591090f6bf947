import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def hand():
    """The bundled 15-DoF hand with the default 19-marker set."""
    from mocap2joints.model import load_model

    return load_model()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_postures(model, n, rng, margin=0.1):
    """Random joint angles inside the limits (shrunk by ``margin`` of each range)."""
    lo, hi = model.lower, model.upper
    span = hi - lo
    return lo + span * (margin + (1 - 2 * margin) * rng.random((n, model.n_dof)))
