"""Regressions found in review: broken pipe, format choices, lost samples, guards, messages."""

import os
import subprocess
import sys
from pathlib import Path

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


def test_every_reader_can_be_named_on_the_command_line(tmp_path, rng, capsys):
    import json

    from mocap2joints.cli import build_parser, main
    from mocap2joints.io.markers import ALIASES, FORMATS

    parser = build_parser()
    for cmd in ("inspect", "convert", "calibrate"):
        sub = parser._subparsers._group_actions[0].choices[cmd]  # type: ignore[union-attr]
        action = sub._option_string_actions["--input-format"]
        assert set(action.choices) == set(FORMATS) | set(ALIASES), cmd
        assert sub._option_string_actions["--keep-zeros"] is not None
    traj = MarkerTrajectories(rng.normal(size=(30, 3, 3)) * 0.1, ("A", "B", "C"), 100.0)
    for fmt in ("motive", "nexus", "vicon", "optitrack"):
        path = tmp_path / f"{fmt}.export"  # an extension that tells nothing
        write_markers(path, traj, fmt=fmt)
        assert main(["inspect", str(path), "--input-format", fmt, "--json"]) == 0
        info = json.loads(capsys.readouterr().out)
        assert info["format"] == ALIASES.get(fmt, fmt)
        assert info["n_frames"] == 30
