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


def _with_gaps(rng, n=40):
    import numpy as np

    pos = rng.normal(size=(n, 3, 3)) * 0.1
    lost = {"A": 0, "B": 3, "C": 7}
    for j, k in enumerate(lost.values()):
        pos[rng.permutation(n)[:k], j] = np.nan
    return MarkerTrajectories(pos, ("A", "B", "C"), 100.0), {m: k for m, k in lost.items() if k}


def test_qualisys_zeros_are_counted_and_keep_zeros_keeps_them(tmp_path, rng):
    import numpy as np

    from mocap2joints.io import read_markers

    traj, lost = _with_gaps(rng)
    path = tmp_path / "t.tsv"
    write_markers(path, traj)  # QTM writes a missing sample as 0, 0, 0
    got = read_markers(path)
    assert got.meta["lost_samples"]["zero"] == lost
    assert got.meta["lost_samples"]["total"] == sum(lost.values())
    np.testing.assert_array_equal(np.isnan(got.positions), np.isnan(traj.positions))
    kept = read_markers(path, keep_zeros=True)
    assert kept.meta["lost_samples"]["total"] == 0
    assert not np.isnan(kept.positions).any()
    np.testing.assert_array_equal(kept.positions[np.isnan(traj.positions)], 0.0)


def test_c3d_negative_residuals_are_lost_samples_even_with_keep_zeros(tmp_path, rng):
    import numpy as np

    from mocap2joints.io import read_markers

    traj, lost = _with_gaps(rng)
    path = tmp_path / "t.c3d"
    write_markers(path, traj)  # missing: zero coordinates with residual -1
    for keep in (False, True):
        got = read_markers(path, keep_zeros=keep)
        assert got.meta["lost_samples"]["invalid"] == lost
        assert got.meta["lost_samples"]["zero"] == {}
        assert got.meta["lost_samples"]["total"] == sum(lost.values())
        np.testing.assert_array_equal(np.isnan(got.positions), np.isnan(traj.positions))


def test_design_glove_and_view_never_replace_an_existing_output_without_force(tmp_path, rng,
                                                                               capsys):
    from test_design import prior_of, synergy_gaussian

    from mocap2joints.cli import main
    from mocap2joints.synergy.priors import save_prior

    save_prior(tmp_path / "p.npz", prior_of(rng, *synergy_gaussian(rng), n=200))
    argv = ["design-glove", "--prior", str(tmp_path / "p.npz"), "--sensors", "2", "-o",
            str(tmp_path / "H.csv")]
    assert main(argv) == 0
    first = (tmp_path / "H.json").read_bytes()
    (tmp_path / "H.json").write_text("mine")
    capsys.readouterr()
    assert main(argv) == 2
    assert "exists" in capsys.readouterr().err and (tmp_path / "H.json").read_text() == "mine"
    assert main([*argv, "--force"]) == 0 and (tmp_path / "H.json").read_bytes() == first
    page = tmp_path / "view.html"
    page.write_text("mine")
    trial = _trial(tmp_path, rng)
    assert main(["view", str(trial), "-o", str(page)]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "--force" in err and page.read_text() == "mine"


def test_bad_manifest_lists_one_problem_per_line(tmp_path, capsys):
    from fuzzing import Outcome, _judge

    from mocap2joints.cli import main

    data = tmp_path / "data"
    data.mkdir()
    (data / "r.c3d").write_text("placeholder\n")
    (data / "manifest.csv").write_text("subject,trial,file,role\nS,S_r,r.c3d,reference\n"
                                       "S,S_g,gone.c3d,grasp\nS,S_h,also gone.c3d,grip\n")
    assert main(["batch", str(data), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert lines[0].startswith("mocap2joints batch: error: ") and lines[0].endswith(
        f"{len(lines) - 1} problems:")
    assert len(lines) == 4  # gone.c3d (line 3), also gone.c3d and the role 'grip' (line 4)
    assert lines[1].startswith("  line 3:") and "gone.c3d" in lines[1]
    assert all(ln.startswith("  line 4:") for ln in lines[2:])
    assert not (tmp_path / "out").exists()
    # the fuzz judge takes this form, and only this one, as a clean refusal
    ok = Outcome("manifest", 2, err)
    _judge(ok, {}, [], None)
    assert ok.problems == []
    for bad in (err.replace(" 3 problems:", " 2 problems:"), "a\nb\n",
                lines[0] + "\nnot indented\n"):
        res = Outcome("other", 2, bad)
        _judge(res, {}, [], None)
        assert res.problems, bad


def test_conflicting_options_are_refused_in_one_line(tmp_path, capsys):
    from mocap2joints.cli import main

    data = tmp_path / "data"
    data.mkdir()
    out = tmp_path / "out"
    cases = [
        (["batch", data, "-o", out, "--jobs", "0", "--timeout", "5"], "--timeout"),
        (["batch", data, "-o", out, "--scheduler", "tcp://127.0.0.1:1", "--timeout", "5"],
         "--timeout"),
        (["batch", data, "-o", out, "--no-filter", "--window", "0.1"], "--no-filter"),
        (["batch", data, "-o", out, "--no-filter", "--filter", "butterworth"], "--no-filter"),
        (["convert", tmp_path / "t.trc", "-o", out / "t.csv", "--no-filter", "--window", "0.1"],
         "--no-filter"),
        (["evaluate", "--truth", tmp_path / "gt.npz", "--estimate", f"a={tmp_path / 'a.csv'}",
          "--bootstrap", "500", "-o", out], "--paired"),
        (["evaluate", "--truth", tmp_path / "gt.npz", "--estimate", f"a={tmp_path / 'a.csv'}",
          "--seed", "3", "-o", out], "--paired"),
    ]
    for argv, word in cases:
        assert main([str(a) for a in argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "ConfigError" not in err, err
        assert word in err and "error:" in err, (argv, err)
        assert not out.exists()


def test_internal_error_is_one_line(monkeypatch, tmp_path, rng, capsys):
    from mocap2joints.cli import inspect_cmd, main

    def broken(*a, **k):
        raise RuntimeError("first\n  second\tthird")

    monkeypatch.setattr(inspect_cmd, "summary", broken)
    assert main(["inspect", str(_trial(tmp_path, rng))]) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "RuntimeError: first second third" in err


def test_uncalibrated_prior_warning_is_printed_once(tmp_path, rng, capsys, caplog):
    from test_design import prior_of, synergy_gaussian

    from mocap2joints.cli import main
    from mocap2joints.kinematics.model import load_model
    from mocap2joints.synergy.priors import save_prior
    from mocap2joints.synth import synthesize

    prior = prior_of(rng, *synergy_gaussian(rng), n=200)
    assert prior.dofs == load_model().dof_names
    save_prior(tmp_path / "p.npz", prior)
    trial = synthesize(3, "sample").by_role("grasp")[0]
    path = tmp_path / "g.trc"
    m = trial.markers
    write_markers(path, MarkerTrajectories(m.positions[:60], m.names, m.rate_hz))
    assert main(["convert", str(path), "--prior", str(tmp_path / "p.npz"), "--no-plots",
                 "-o", str(tmp_path / "g.csv")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    warned = [ln for ln in err if "uncalibrated" in ln]
    # the library's log record would reach the logging handlers (stderr outside pytest)
    assert not [r for r in caplog.records if "uncalibrated" in r.getMessage()]
    assert len(warned) == 1, err
    assert warned[0].startswith("mocap2joints convert: warning:") and "--prior" in warned[0]


def test_demo_view_skipped_is_not_reported_by_the_library(monkeypatch, tmp_path, caplog):
    from mocap2joints import demo
    from mocap2joints.config import Settings
    from mocap2joints.evaluation import view

    monkeypatch.setattr(view, "plotly_available", lambda: False)
    with caplog.at_level("DEBUG"):
        path, (title, text, _) = demo._view_section(tmp_path, tmp_path, Settings())
    assert path is None and "Skipped" in text  # the report says so, the CLI prints it once
    assert not [r for r in caplog.records if "skipped" in r.getMessage()]


def test_readme_names_the_poor_line_as_batch_prints_it():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    src = (Path(__file__).resolve().parents[1] / "src/mocap2joints/cli/batch_cmd.py").read_text()
    assert 'print(f"POOR {trial}: {why}"' in src
    assert "`POOR <trial>: <reasons>`" in readme


def test_one_line_is_the_cli_form_for_every_kind_of_error():
    from mocap2joints.errors import ConfigError, one_line

    assert one_line(ConfigError("bad\n  value")) == "bad value"
    assert one_line(PermissionError(13, "Permission denied", "/x/t.csv")) == (
        "/x/t.csv: Permission denied (check the folder's permissions or choose another output)")
    assert one_line(OSError(28, "No space left on device", "o.csv")).endswith(
        "(free some space and re-run)")
    assert one_line(ValueError("a\nb")) == "ValueError: a b"
    assert one_line(KeyError()) == "KeyError"


def test_library_writers_invent_no_devices_rigid_bodies_or_unlabelled_markers(tmp_path, rng):
    from mocap2joints.io import read_markers

    traj = MarkerTrajectories(rng.normal(size=(20, 3, 3)) * 0.1, ("A", "B", "C"), 100.0)
    for fmt in ("motive", "nexus"):
        path = tmp_path / f"{fmt}.csv"
        write_markers(path, traj, fmt=fmt)
        text = path.read_text()
        assert "Devices" not in text and "Force Plate" not in text
        assert "Rigid Body" not in text and "Unlabeled" not in text
        back = read_markers(path)
        assert not back.meta.get("ignored") and back.n_markers == 3
