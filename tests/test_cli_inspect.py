"""``mocap2joints inspect``: JSON keys, values against the injected data, exit codes."""

import json

import numpy as np
import pytest

from mocap2joints.cli import main
from mocap2joints.io import write_markers
from mocap2joints.trajectories import MarkerTrajectories

KEYS = ["format", "rate_hz", "n_frames", "units", "markers", "missing_fraction", "lost_samples"]


@pytest.fixture
def recording(tmp_path, rng):
    n, names = 50, ("RP1", "RP2", "Subj:RIMID", "OBJ")
    pos = rng.normal(size=(n, len(names), 3)) * 0.1
    gaps = {"RP1": 0, "RP2": 5, "Subj:RIMID": 12, "OBJ": 50}  # missing samples per marker
    for j, name in enumerate(names):
        pos[rng.permutation(n)[: gaps[name]], j] = np.nan
    traj = MarkerTrajectories(pos, names, 240.0)
    path = tmp_path / "trial.trc"
    write_markers(path, traj, units="cm")
    return path, traj, {k: v / n for k, v in gaps.items()}


def test_inspect_json(recording, capsys):
    path, traj, frac = recording
    assert main(["inspect", str(path), "--json"]) == 0
    out = capsys.readouterr().out
    info = json.loads(out)
    assert list(info) == KEYS
    assert info["format"] == "trc"
    assert info["rate_hz"] == 240.0
    assert info["n_frames"] == traj.n_frames
    assert info["units"] == "cm"
    assert info["markers"] == list(traj.names)
    assert info["missing_fraction"] == pytest.approx(frac, abs=1e-12)
    assert out.count("\n") == 1  # one JSON object, one line


def test_inspect_human(recording, capsys):
    path, traj, frac = recording
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    for word in ("format", "rate_hz", "n_frames", "units", "trc", "240", "cm", *traj.names):
        assert word in out
    line = next(ln for ln in out.splitlines() if "Subj:RIMID" in ln)
    assert f"{100 * frac['Subj:RIMID']:.2f} %" in line


def test_inspect_describes_a_csv_without_units(tmp_path, capsys):
    path = tmp_path / "nounits.csv"
    path.write_text("time,A_x,A_y,A_z,B_x,B_y,B_z\n0,1,2,3,,,\n0.01,,,,4,5,6\n0.02,1,2,3,4,5,6\n")
    for extra in ([], ["--input-units", "mm"]):
        assert main(["inspect", str(path), "--json", *extra]) == 0
        info = json.loads(capsys.readouterr().out)
        assert list(info) == KEYS
        assert info["units"] is None  # as found in the file: not stated
        assert info["format"] == "csv" and info["n_frames"] == 3
        assert info["rate_hz"] == pytest.approx(100.0, rel=1e-9)
        assert info["markers"] == ["A", "B"]
        assert info["missing_fraction"] == {"A": pytest.approx(1 / 3), "B": pytest.approx(1 / 3)}
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("units"))
    assert "not stated in the file" in line and "read as" not in line
    assert main(["inspect", str(path), "--input-units", "mm"]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("units"))
    assert "not stated in the file" in line and "read as mm" in line


def test_inspect_help_lists_the_accepted_length_units(capsys):
    from mocap2joints.conventions import LENGTH_UNITS

    with pytest.raises(SystemExit) as exc:
        main(["inspect", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    assert f"({', '.join(LENGTH_UNITS)})" in text


@pytest.mark.parametrize("setup, needle", [
    ("absent", "no such file"),
    ("malformed", "line 8"),
    ("badunits", "furlong"),
])
def test_inspect_errors_exit_2_one_line(recording, tmp_path, capsys, setup, needle):
    path, _, _ = recording
    args = ["inspect"]
    if setup == "absent":
        args.append(str(tmp_path / "absent.trc"))
    elif setup == "malformed":
        lines = path.read_text().splitlines()
        lines[7] = lines[7].replace("\t", "\tx", 1)  # second data row, time cell
        bad = tmp_path / "bad.trc"
        bad.write_text("\n".join(lines) + "\n")
        args.append(str(bad))
    else:
        args += [str(path), "--input-units", "furlong"]
    assert main(args) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    assert cap.err.count("\n") == 1 and needle in cap.err
    assert cap.err.startswith("mocap2joints inspect: error:")
