"""Readers for OptiTrack Motive CSV, Vicon Nexus CSV and comma-separated TRC.

The hand-made files follow the exporters' layouts as found in real exports (Motive
1.1 / 1.23 / 1.24 headers, keyword-less and keyword label rows, TimeCode column,
rigid bodies and unlabelled markers; Nexus Devices / Trajectories / Model Outputs
blocks).  Text tolerances as in test_io_markers: half a unit of the last written
decimal.
"""

import json

import numpy as np
import pytest

from mocap2joints.cli import main
from mocap2joints.errors import FileFormatError, UnitsError
from mocap2joints.io import detect_format, read_markers, write_markers
from mocap2joints.io.motive import write_motive
from mocap2joints.io.nexus import write_nexus
from mocap2joints.io.trc import write_trc
from mocap2joints.trajectories import MarkerTrajectories

TEXT_TOL_M = 5e-10 * (1 + 1e-6)  # 6 decimals in mm


def random_traj(rng, n_frames=60, names=("P1", "P2", "T3", "I1"), rate=240.0):
    pos = rng.normal(size=(n_frames, len(names), 3)) * 0.3 + 0.5
    pos[10:14, 1] = np.nan
    pos[30, 3] = np.nan
    return MarkerTrajectories(pos, names, rate)


MOTIVE_123 = """\
Format Version,1.23,Take Name,Take 001,Take Notes,,Capture Frame Rate,120.000000,\
Export Frame Rate,120.000000,Capture Start Time,2024-05-02 03.14.07.120 PM,Capture Start Frame,\
0,Total Frames in Take,3,Total Exported Frames,3,Rotation Type,Quaternion,Length Units,\
Millimeters,Coordinate Space,Global

,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,\
Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,Marker,Marker,Marker,Marker,Marker,Marker,\
Marker,Marker,Marker
,Name,hand,hand,hand,hand,hand,hand,hand,hand,hand:Marker1,hand:Marker1,hand:Marker1,hand:P1,\
hand:P1,hand:P1,hand:I1,hand:I1,hand:I1,Unlabeled 1016,Unlabeled 1016,Unlabeled 1016
,ID,1,1,1,1,1,1,1,1,1:1,1:1,1:1,2,2,2,3,3,3,4,4,4
,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,Position,\
Position,Position,Position,Position,Position,Position,Position,Position,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z,X,Y,Z,X,Y,Z,X,Y,Z
0,0.000000,0.1,0.2,0.3,0.9,10,20,30,0.2,11,21,31,100.5,200.25,300,110,210,310,,,
1,0.008333,0.1,0.2,0.3,0.9,10,20,30,0.2,11,21,31,101.5,201.25,301,,,,5,5,5
2,0.016667,0.1,0.2,0.3,0.9,10,20,30,0.2,11,21,31,0,0,0,112,212,312,,,
"""


def test_motive_123_labelled_markers_only(tmp_path):
    p = tmp_path / "take.csv"
    p.write_text(MOTIVE_123)
    assert detect_format(p) == "motive"
    tr = read_markers(p)
    assert tr.names == ("hand:P1", "hand:I1")
    assert tr.meta["format"] == "motive" and tr.meta["format_version"] == "1.23"
    assert tr.meta["units"] == "mm" and tr.rate_hz == 120.0
    np.testing.assert_allclose(tr.positions[0, 0], [0.1005, 0.20025, 0.3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.positions[1, 0], [0.1015, 0.20125, 0.301], rtol=0, atol=1e-12)
    assert np.isnan(tr.positions[1, 1]).all()            # empty cells
    assert np.isnan(tr.positions[2, 0]).all()            # 0,0,0: a lost sample
    assert tr.meta["lost_samples"]["zero"] == {"hand:P1": 1}
    np.testing.assert_allclose(tr.time, [0.0, 0.008333, 0.016667])
    ign = tr.meta["ignored"]
    assert ign["unlabelled markers"] == ["Unlabeled 1016"]
    assert ign["rigid body marker positions"] == ["hand:Marker1"]
    assert ign["rigid body positions"] == ["hand"]


MOTIVE_11 = """\
Format Version,1.1,Take Name,Take 2016,Capture Frame Rate,100.000000,Export Frame Rate,\
100.000000,Capture Start Time,2016-01-01 10.00.00.000 AM,Total Frames,2,Rotation Type,Quaternion

,,Marker,Marker,Marker,Marker,Marker,Marker
,,Hand:P1,Hand:P1,Hand:P1,Hand:P2,Hand:P2,Hand:P2
,,1,1,1,2,2,2
,,Position,Position,Position,Position,Position,Position
Frame,Time,X,Y,Z,X,Y,Z
0,0.00,0.1,0.2,0.3,0.4,0.5,0.6
1,0.01,0.1,0.2,0.3,,,
"""


def test_motive_11_needs_input_units(tmp_path):
    p = tmp_path / "old.csv"
    p.write_text(MOTIVE_11)
    with pytest.raises(UnitsError, match="--input-units"):
        read_markers(p)
    tr = read_markers(p, units="m")
    assert tr.names == ("Hand:P1", "Hand:P2") and tr.meta["units"] is None
    np.testing.assert_allclose(tr.positions[0, 1], [0.4, 0.5, 0.6])
    assert np.isnan(tr.positions[1, 1]).all() and tr.rate_hz == 100.0


MOTIVE_124_TIMECODE = """\
Format Version,1.24,Take Name,slow2,Capture Frame Rate,120.000000,Export Frame Rate,60.000000,\
Total Exported Frames,2,Length Units,Centimeters,Coordinate Space,Global

Type,,,Marker,Marker,Marker
Name,,,Kit:Tip,Kit:Tip,Kit:Tip
ID,,,4CF0B31A,4CF0B31A,4CF0B31A
,,,Position,Position,Position
Frame,Time (Seconds),TimeCode,X,Y,Z
0,0.000000,15:26:46:12.02,-9.2,31.1,13.4
1,0.016667,15:26:46:13.02,-9.3,31.2,13.5
"""


def test_motive_keyword_in_first_cell_and_timecode(tmp_path):
    p = tmp_path / "tc.csv"
    p.write_text(MOTIVE_124_TIMECODE)
    tr = read_markers(p)
    assert tr.names == ("Kit:Tip",) and tr.rate_hz == 60.0 and tr.meta["units"] == "cm"
    np.testing.assert_allclose(tr.positions[1, 0], [-0.093, 0.312, 0.135])


def test_motive_without_labelled_markers_says_what_it_found(tmp_path):
    text = MOTIVE_123.replace(",Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker",
                              ",Bone,Bone,Bone,Bone,Bone,Bone,Marker,Marker,Marker")
    p = tmp_path / "rb.csv"
    p.write_text(text)
    with pytest.raises(FileFormatError, match="no labelled marker positions.*unlabelled markers"):
        read_markers(p)


def test_motive_truncated_is_an_error(tmp_path):
    p = tmp_path / "cut.csv"
    p.write_text(MOTIVE_123.rsplit("\n", 2)[0] + "\n")
    with pytest.raises(FileFormatError, match="Total Exported Frames says 3"):
        read_markers(p)


@pytest.mark.parametrize(("version", "units"), [("1.23", "mm"), ("1.21", "m"), ("1.1", None)])
def test_motive_round_trip(tmp_path, rng, version, units):
    traj = random_traj(rng)
    p = tmp_path / "w.csv"
    write_motive(p, traj, units=units or "mm", version=version, rigid_body=True, unlabelled=1)
    back = read_markers(p, units=None if units else "mm")
    assert back.names == tuple(f"hand:{n}" for n in traj.names)
    np.testing.assert_array_equal(back.missing, traj.missing)
    ok = ~traj.missing
    assert np.max(np.abs(back.positions[ok] - traj.positions[ok])) <= TEXT_TOL_M
    assert back.rate_hz == traj.rate_hz
    assert np.max(np.abs(back.time - traj.time)) <= 5e-7 * (1 + 1e-6)  # 6 decimals [s]


NEXUS = """\
Devices
1000
,,Force Plate 1 - Force,,,
Frame,Sub Frame,Fx,Fy,Fz
,,N,N,N
1,0,0.1,0.2,9.8
1,1,0.1,0.2,9.7

Trajectories
200
,,Sub01:P1,,,Sub01:I1,,,
Frame,Sub Frame,X,Y,Z,X,Y,Z
,,mm,mm,mm,mm,mm,mm
1,0,10.5,20,30,40,50,60
2,0,11.5,21,31,,,
3,0,0,0,0,42,52,62

Model Outputs
200
,,Sub01:LWristAngles,,
Frame,Sub Frame,X,Y,Z
,,deg,deg,deg
1,0,1,2,3
"""


def test_nexus_trajectories_block_only(tmp_path):
    p = tmp_path / "nexus.csv"
    p.write_text(NEXUS)
    assert detect_format(p) == "nexus"
    tr = read_markers(p)
    assert tr.names == ("Sub01:P1", "Sub01:I1") and tr.rate_hz == 200.0
    assert tr.meta["blocks"] == ["Devices", "Trajectories", "Model Outputs"]
    np.testing.assert_allclose(tr.positions[0], [[0.0105, 0.02, 0.03], [0.04, 0.05, 0.06]])
    assert np.isnan(tr.positions[1, 1]).all() and np.isnan(tr.positions[2, 0]).all()
    assert tr.meta["lost_samples"]["zero"] == {"Sub01:P1": 1}
    np.testing.assert_allclose(tr.time, [0.0, 0.005, 0.01])


def test_nexus_without_trajectories_block(tmp_path):
    p = tmp_path / "dev.csv"
    p.write_text(NEXUS.split("\n\nTrajectories")[0] + "\n")
    with pytest.raises(FileFormatError, match="without a 'Trajectories' block.*Devices"):
        read_markers(p)


def test_nexus_bad_cell_names_line_and_column(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text(NEXUS.replace("2,0,11.5,21,31", "2,0,11.5,x21,31"))
    msg = r"bad\.csv, line 15, column 4: not a number: 'x21' \(Sub01:P1 Y\)"
    with pytest.raises(FileFormatError, match=msg):
        read_markers(p)


def test_nexus_round_trip(tmp_path, rng):
    traj = random_traj(rng, rate=480.0)
    p = tmp_path / "n.csv"
    write_nexus(p, traj, units="mm", devices=True)
    back = read_markers(p)
    assert back.names == tuple(f"S1:{n}" for n in traj.names)
    np.testing.assert_array_equal(back.missing, traj.missing)
    ok = ~traj.missing
    assert np.max(np.abs(back.positions[ok] - traj.positions[ok])) <= TEXT_TOL_M
    np.testing.assert_allclose(back.time, traj.time, rtol=0, atol=1e-12)


@pytest.mark.parametrize("ext", [".trc", ".csv"])
def test_comma_separated_trc(tmp_path, rng, ext):
    traj = random_traj(rng)
    p = tmp_path / f"c{ext}"
    write_trc(p, traj, sep=",")
    assert "\t" not in p.read_text()
    assert detect_format(p) == "trc"
    back = read_markers(p)
    assert back.meta["separator"] == "comma" and back.names == traj.names
    ok = ~traj.missing
    np.testing.assert_array_equal(back.missing, traj.missing)
    assert np.max(np.abs(back.positions[ok] - traj.positions[ok])) <= TEXT_TOL_M


def test_unrecognised_csv_lists_the_understood_exporters(tmp_path, capsys):
    p = tmp_path / "what.csv"
    p.write_text("sample,value\n1,2\n")
    assert main(["inspect", str(p)]) == 2
    err = capsys.readouterr().err
    assert "Motive" in err and "Nexus" in err and "TRC" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(("writer", "fmt"), [(write_motive, "motive"), (write_nexus, "nexus")])
def test_inspect_names_the_format(tmp_path, rng, capsys, writer, fmt):
    p = tmp_path / "x.csv"
    writer(p, random_traj(rng))
    assert main(["inspect", str(p), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == fmt and len(info["markers"]) == 4


def test_write_markers_by_format_name(tmp_path, rng):
    traj = random_traj(rng)
    for fmt in ("motive", "nexus", "csv"):
        p = tmp_path / f"{fmt}.csv"
        write_markers(p, traj, fmt=fmt)
        assert detect_format(p) == fmt


def test_inspect_lists_what_motive_columns_were_ignored(tmp_path, capsys):
    p = tmp_path / "take.csv"
    p.write_text(MOTIVE_123)
    assert main(["inspect", str(p)]) == 0
    out = capsys.readouterr().out
    assert "format" in out and "motive" in out
    assert "unlabelled markers: Unlabeled 1016" in out and "rigid body positions: hand" in out
