import os

import numpy as np
import pytest

from mocap2joints.kinematics.markerset import MarkerSet, MarkerSpec

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def hand():
    """The bundled 15-DoF hand with the default 19-marker set."""
    from mocap2joints.kinematics.model import load_model

    return load_model()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_postures(model, n, rng, margin=0.1):
    """Random joint angles inside the limits (shrunk by ``margin`` of each range)."""
    lo, hi = model.lower, model.upper
    span = hi - lo
    return lo + span * (margin + (1 - 2 * margin) * rng.random((n, model.n_dof)))


# A tiny inline model: a 2-joint planar finger on a palm (tests use it to show that any
# URDF + marker set works, not only the bundled hand).
TINY_URDF = """<?xml version="1.0"?>
<robot name="tiny">
  <link name="base"/><link name="l1"/><link name="l2"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.05 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.04 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.2" upper="1.8" effort="1" velocity="1"/></joint>
</robot>
"""


def tiny_markerset(with_l2=True):
    """Three palm markers, one on each phalanx (``with_l2=False``: none on the last)."""
    ms = [MarkerSpec("A", "base", (0.0, 0.02, 0.01)), MarkerSpec("B", "base", (0.03, -0.02, 0.01)),
          MarkerSpec("C", "base", (0.0, -0.01, 0.01)), MarkerSpec("D", "l1", (0.04, 0.0, 0.008))]
    if with_l2:
        ms.append(MarkerSpec("E", "l2", (0.03, 0.0, 0.006)))
    return MarkerSet(("A", "B", "C"), tuple(ms))




@pytest.fixture
def one_line_exit(capsys):
    """Run the CLI in-process: ``one_line_exit(argv, code=2)`` checks the exit code and that
    stderr is a single line, and returns that line."""
    from mocap2joints.cli import main

    def run(argv, code=2):
        rc = main([str(a) for a in argv])
        err = capsys.readouterr().err.strip()
        assert rc == code, err
        assert len(err.splitlines()) == 1, err
        return err

    return run


def distinct_rom_frames(path) -> int:
    """Distinct frames of a noise-free synthetic ROM trial file, but its first one.

    :func:`~mocap2joints.synth.subjects.rom_trial` starts at the subject's rest pose,
    the reference pose of these tests, and calibration's frame pick skips frames at the
    reference.  The palm never moves in the lab, so two frames register to the same
    hand pose exactly when their rows in the file are equal, and distinct rows differ by
    at least the file's rounding (1e-6 mm), far above the 1e-12 m below which the pick
    treats two frames as one.  With fewer than the 500 + 10 frames the default asks
    for, calibration uses (or holds out) every one of them.
    """
    from mocap2joints.io.markers import read_markers

    X = read_markers(path).positions
    assert np.isfinite(X).all()  # complete: every frame is usable
    rows = X.reshape(len(X), -1)
    return len(np.unique(rows[np.any(rows != rows[0], axis=1)], axis=0))
