"""Regressions found in review: broken pipe, format choices, lost samples, guards, messages."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

import mocap2joints
from mocap2joints.io import write_markers
from mocap2joints.trajectories import MarkerTrajectories

SRC = str(Path(mocap2joints.__file__).resolve().parents[1])


def _trial(tmp_path, rng, name="trial.trc", n=40):
    names = ("A", "B", "C")
    traj = MarkerTrajectories(rng.normal(size=(n, 3, 3)) * 0.1, names, 100.0)
    path = tmp_path / name
    write_markers(path, traj, units="mm")
    return path


def test_reader_leaving_the_pipe_is_not_an_error(tmp_path, rng):
    # `mocap2joints inspect FILE | head`: the reader closes the pipe before we write
    path = _trial(tmp_path, rng)
    env = {**os.environ, "PYTHONPATH": SRC}
    proc = subprocess.Popen([sys.executable, "-m", "mocap2joints", "inspect", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before the interpreter has even imported numpy
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0, err
    assert err == ""
