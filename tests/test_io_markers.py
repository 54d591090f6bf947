"""Marker readers/writers: round trips, units, format quirks, errors, label matching.

Tolerances come from what each format stores:

* text formats (TRC, Qualisys TSV, CSV) write >= 6 decimals in mm (9 in m), so each
  coordinate is rounded by at most half a unit of the last digit, 0.5e-6 mm = 5e-10 m;
  times are written with 9 decimals (<= 5e-10 s).
* C3D stores float32: relative rounding <= 2**-24 (~6e-8) of the stored value, i.e.
  ~0.06 um at 1 m; we allow 2**-23 relative.
"""

import os

import ezc3d
import numpy as np
import pytest

from mocap2joints.errors import (
    ConfigError,
    FileFormatError,
    MarkerSetError,
    MissingMarkersError,
    UnitsError,
)
from mocap2joints.io import detect_format, read_markers, write_markers
from mocap2joints.io.c3d import trajectories_from_ezc3d
from mocap2joints.kinematics.markerset import load_markerset, match_labels
from mocap2joints.trajectories import MarkerTrajectories

TEXT_TOL_M = 5e-10 * (1 + 1e-6)  # half a unit of the 6th decimal in mm
TIME_TOL_S = 5e-10 * (1 + 1e-6)  # half a unit of the 9th decimal in s
C3D_RTOL = 2.0**-23  # float32 storage

EXT = {"c3d": ".c3d", "trc": ".trc", "qualisys": ".tsv", "csv": ".csv"}


def random_traj(rng, n_frames=80, names=("P1", "P2", "Subj:T3", "I 1", "M_2"), rate=480.0):
    """Random positions (~0.3 m spread, up to ~1.5 m) with random NaN gaps."""
    m = len(names)
    pos = rng.normal(size=(n_frames, m, 3)) * 0.3 + rng.uniform(-1, 1, size=(1, m, 3))
    for j in range(m):
        for _ in range(2):
            a = int(rng.integers(0, n_frames - 5))
            pos[a:a + int(rng.integers(1, 6)), j] = np.nan
    return MarkerTrajectories(pos, names, rate)


def assert_same(a, b, fmt):
    assert a.names == b.names
    np.testing.assert_array_equal(a.missing, b.missing)
    ok = ~a.missing
    if fmt == "c3d":
        np.testing.assert_allclose(b.positions[ok], a.positions[ok], rtol=C3D_RTOL, atol=0)
    else:
        assert np.max(np.abs(b.positions[ok] - a.positions[ok])) <= TEXT_TOL_M
    assert b.rate_hz == a.rate_hz
    assert np.max(np.abs(b.time - a.time)) <= TIME_TOL_S


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("fmt", ["c3d", "trc", "qualisys", "csv"])
def test_round_trip_every_format(tmp_path, rng, fmt):
    traj = random_traj(rng)
    path = tmp_path / f"trial{EXT[fmt]}"
    write_markers(path, traj)
    back = read_markers(path)
    assert_same(traj, back, fmt)
    assert back.meta["format"] == fmt
    assert back.meta["units"] == "mm"
    assert back.meta["source"] == str(path)
    assert back.meta["n_frames"] == traj.n_frames
    # no temporary files left beside the target
    assert sorted(os.listdir(tmp_path)) == [path.name]


@pytest.mark.parametrize("fmt", ["c3d", "trc", "csv"])
@pytest.mark.parametrize("units", ["m", "cm", "in"])
def test_round_trip_other_units(tmp_path, rng, fmt, units):
    traj = random_traj(rng, n_frames=30)
    path = tmp_path / f"trial{EXT[fmt]}"
    write_markers(path, traj, units=units)
    back = read_markers(path)
    assert back.meta["units"] == units
    assert_same(traj, back, fmt)


def test_c3d_precision_is_float32_not_better(tmp_path, rng):
    # documents the ~1e-7 relative precision: the error is nonzero but within 2**-24
    traj = random_traj(rng, n_frames=200)
    path = tmp_path / "t.c3d"
    write_markers(path, traj)
    back = read_markers(path)
    ok = ~traj.missing
    rel = np.abs(back.positions[ok] - traj.positions[ok]) / np.abs(traj.positions[ok])
    assert 0 < rel.max() <= 2.0**-24 * (1 + 1e-9)


def test_input_units_override_scales(tmp_path, rng):
    traj = random_traj(rng, n_frames=20)
    path = tmp_path / "t.trc"
    write_markers(path, traj, units="mm")
    as_m = read_markers(path, units="m")  # the file's mm numbers read as metres
    ok = ~traj.missing
    np.testing.assert_allclose(as_m.positions[ok], 1000 * traj.positions[ok], atol=1e3 * 1e-9)
    assert as_m.meta["units"] == "mm" and as_m.meta["units_used"] == "m"


def test_write_unknown_units_leaves_no_file(tmp_path, rng):
    path = tmp_path / "t.trc"
    with pytest.raises(UnitsError, match="furlong"):
        write_markers(path, random_traj(rng), units="furlong")
    assert not path.exists()


def test_failed_c3d_write_keeps_old_file(tmp_path, rng, monkeypatch):
    path = tmp_path / "t.c3d"
    write_markers(path, random_traj(rng))
    before = path.read_bytes()

    def boom(self, *a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(ezc3d.c3d, "write", boom)
    with pytest.raises(OSError):
        write_markers(path, random_traj(rng))
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["t.c3d"]


# ------------------------------------------------------------------ TRC quirks
def trc_text(values, names, *, first_frame=1, rate=100.0, n_frames=None, units="mm",
             extra_header=(), trailing_tab=False):
    """Hand-written TRC in Cortex style (values in file units, NaN -> empty cell)."""
    t_n, m = values.shape[:2]
    lines = ["PathFileType\t4\t(X/Y/Z)\tquirky.trc", *extra_header,
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t"
             "OrigDataStartFrame\tOrigNumFrames",
             f"{rate}\t{rate}\t{n_frames or t_n}\t{m}\t{units}\t{rate}\t{first_frame}\t{t_n}",
             "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
             "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1)), ""]
    for i in range(t_n):
        cells = ["" if np.isnan(v) else f"{v:.5f}" for v in values[i].ravel()]
        lines.append("\t".join([str(first_frame + i), f"{i / rate:.5f}", *cells])
                     + ("\t" if trailing_tab else ""))
    return "\n".join(lines) + "\n"


def test_trc_quirks(tmp_path, rng):
    vals = np.round(rng.uniform(-500, 500, size=(12, 3, 3)), 5)
    vals[3:5, 1] = np.nan
    vals[11, 2] = np.nan  # last marker missing in the last row: trailing empty cells
    path = tmp_path / "q.trc"
    path.write_text(trc_text(vals, ["A", "B", "C"], first_frame=57,
                             extra_header=("Comment\tcaptured with Cortex",),
                             trailing_tab=True))
    traj = read_markers(path)
    assert traj.names == ("A", "B", "C")
    assert traj.meta["first_frame"] == 57
    np.testing.assert_array_equal(traj.missing, np.isnan(vals[:, :, 0]))
    np.testing.assert_allclose(traj.positions, vals * 1e-3, atol=1e-15, rtol=1e-12)
    np.testing.assert_allclose(traj.time, np.arange(12) / 100.0, atol=5e-6)


def test_trc_numframes_mismatch_names_line(tmp_path, rng):
    vals = rng.uniform(-1, 1, size=(5, 2, 3))
    path = tmp_path / "bad.trc"
    path.write_text(trc_text(vals, ["A", "B"], n_frames=7))
    with pytest.raises(FileFormatError, match="NumFrames") as ei:
        read_markers(path)
    assert ei.value.line == 3 and ei.value.column == 3
    assert str(path) in str(ei.value) and "line 3" in str(ei.value)


def test_trc_truncated_row(tmp_path, rng):
    vals = rng.uniform(-1, 1, size=(6, 2, 3))
    path = tmp_path / "trunc.trc"
    text = trc_text(vals, ["A", "B"])
    path.write_text(text[: text.rstrip("\n").rfind("\t")])  # cut the last row mid-way
    with pytest.raises(FileFormatError, match="truncated") as ei:
        read_markers(path)
    n_lines = len(path.read_text().splitlines())
    assert ei.value.line == n_lines and ei.value.column == 8
    assert str(path) in str(ei.value)


def test_trc_bad_cell_names_line_and_column(tmp_path, rng):
    vals = rng.uniform(-1, 1, size=(6, 2, 3))
    lines = trc_text(vals, ["A", "B"]).splitlines()
    cells = lines[9].split("\t")
    cells[4] = "1.2.3"  # 4th data row (line 10), 5th cell = A Z
    lines[9] = "\t".join(cells)
    path = tmp_path / "cell.trc"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match=r"not a number: '1\.2\.3' \(A Z\)") as ei:
        read_markers(path)
    assert (ei.value.line, ei.value.column) == (10, 5)


def test_trc_numbers_of_markers_disagree(tmp_path, rng):
    text = trc_text(rng.uniform(size=(3, 2, 3)), ["A", "B"]).replace("\t2\tmm", "\t3\tmm")
    path = tmp_path / "n.trc"
    path.write_text(text)
    with pytest.raises(FileFormatError, match="NumMarkers") as ei:
        read_markers(path)
    assert ei.value.line == 4


def test_trc_unknown_units(tmp_path, rng):
    path = tmp_path / "u.trc"
    path.write_text(trc_text(rng.uniform(size=(3, 2, 3)), ["A", "B"], units="furlong"))
    with pytest.raises(UnitsError, match="furlong") as ei:
        read_markers(path)
    assert ei.value.path == path and ei.value.line == 3
    assert read_markers(path, units="cm").meta["units_used"] == "cm"


# ------------------------------------------------------------------ Qualisys
def qtm_text(values, names, *, header_row=True, types=None, zero_missing=True):
    t_n, m = values.shape[:2]
    lines = ["FILE_VERSION\t2", f"NO_OF_FRAMES\t{t_n}", "NO_OF_CAMERAS\t8",
             f"NO_OF_MARKERS\t{m}", "FREQUENCY\t200", "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0",
             "DESCRIPTION\t--", "TIME_STAMP\t2021-03-04, 10:11:12.345\t5573.1",
             "DATA_INCLUDED\t3D", "EVENT\tgrasp\t3\t0.010", "EVENT\trelease\t9\t0.040",
             "MARKER_NAMES\t" + "\t".join(names)]
    if types:
        lines.append("TRAJECTORY_TYPES\t" + "\t".join(types))
    if header_row:
        lines.append("\t".join(["Frame", "Time"] + [f"{n} {a}" for n in names for a in "XYZ"]))
    for i in range(t_n):
        cells = []
        for j in range(m):
            if np.isnan(values[i, j, 0]):
                cells += ["0.000"] * 3 if zero_missing else ["null"] * 3
            else:
                cells += [f"{v:.3f}" for v in values[i, j]]
        lines.append("\t".join(([str(i + 1), f"{i / 200:.5f}"]) + cells))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("header_row", [True, False])
@pytest.mark.parametrize("zero_missing", [True, False])
def test_qualisys_quirks(tmp_path, rng, header_row, zero_missing):
    vals = np.round(rng.uniform(-800, 800, size=(10, 3, 3)), 3)
    vals[2:4, 0] = np.nan
    vals[7, 2] = np.nan
    path = tmp_path / "q.tsv"
    path.write_text(qtm_text(vals, ["RP1", "R IDX", "RTHB"], header_row=header_row,
                             types=["Measured", "Mixed", "Gap-filled"],
                             zero_missing=zero_missing))
    traj = read_markers(path)
    assert traj.names == ("RP1", "R IDX", "RTHB")
    assert traj.rate_hz == 200.0
    np.testing.assert_array_equal(traj.missing, np.isnan(vals[:, :, 0]))
    np.testing.assert_allclose(traj.positions, vals * 1e-3, rtol=1e-12, atol=1e-15)
    assert traj.meta["trajectory_types"] == {"RP1": "Measured", "R IDX": "Mixed",
                                             "RTHB": "Gap-filled"}
    assert [e[0] for e in traj.meta["events"]] == ["grasp", "release"]
    assert traj.meta["units"] == "mm"


def test_qualisys_mislabelled_column_header(tmp_path, rng):
    text = qtm_text(rng.uniform(size=(4, 2, 3)), ["A", "B"]).replace("B Y", "C Y")
    path = tmp_path / "m.tsv"
    path.write_text(text)
    with pytest.raises(FileFormatError, match="'B Y'") as ei:
        read_markers(path)
    # 13 header lines, then the column header; 'C Y' is its 7th cell
    assert (ei.value.line, ei.value.column) == (14, 7)
    assert str(path) in str(ei.value)


def test_qualisys_truncated(tmp_path, rng):
    lines = qtm_text(rng.uniform(size=(6, 2, 3)), ["A", "B"]).splitlines()[:-2]
    path = tmp_path / "t.tsv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match="NO_OF_FRAMES") as ei:
        read_markers(path)
    assert (ei.value.line, ei.value.column) == (2, 2)


def test_qualisys_mixed_types_written(tmp_path, rng):
    traj = random_traj(rng, n_frames=20, names=("A", "B"))
    filled = np.zeros((20, 2), bool)
    filled[~traj.missing[:, 0], 0] = True
    filled[np.flatnonzero(~traj.missing[:, 1])[:3], 1] = True
    path = tmp_path / "w.tsv"
    write_markers(path, traj.replace(filled=filled))
    assert read_markers(path).meta["trajectory_types"] == {"A": "Gap-filled", "B": "Mixed"}


# ------------------------------------------------------------------ C3D quirks
def _c3d_object(points_mm, labels, residuals, units="mm"):
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [250.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    if units is not None:
        c.add_parameter("POINT", "UNITS", [units])
    pts = np.ones((4, *points_mm.shape[1::-1]))
    pts[:3] = points_mm.transpose(2, 1, 0)
    c["data"]["points"] = pts
    c["data"]["meta_points"] = {"residuals": residuals.T[None]}
    return c


def test_c3d_zeros_with_negative_residual_are_missing(rng):
    pts = rng.uniform(-500, 500, size=(8, 2, 3))
    res = np.zeros((8, 2))
    pts[2, 0] = 0.0
    res[2, 0] = -1.0  # invalid point
    pts[5, 1] = 0.0  # a genuine (0, 0, 0) sample with a valid residual stays
    traj = trajectories_from_ezc3d(_c3d_object(pts, ["A", "B"], res), "mem.c3d")
    expected = np.zeros((8, 2), bool)
    expected[2, 0] = True
    np.testing.assert_array_equal(traj.missing, expected)
    np.testing.assert_allclose(traj.positions[5, 1], 0.0)
    assert traj.rate_hz == 250.0


def test_c3d_without_units_needs_units(tmp_path, rng):
    c = _c3d_object(rng.uniform(size=(3, 1, 3)), ["A"], np.zeros((3, 1)), units=None)
    with pytest.raises(UnitsError, match="units"):
        trajectories_from_ezc3d(c, "x.c3d")
    assert trajectories_from_ezc3d(c, "x.c3d", units="m").meta["units_used"] == "m"


def test_c3d_truncated_and_garbage(tmp_path, rng):
    path = tmp_path / "t.c3d"
    write_markers(path, random_traj(rng, n_frames=300))
    data = path.read_bytes()
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(data[: len(data) - 3000])
    with pytest.raises(FileFormatError, match="truncated") as ei:
        read_markers(cut)
    assert ei.value.path == cut
    junk = tmp_path / "junk.c3d"
    junk.write_bytes(b"hello, not a c3d\n")
    with pytest.raises(FileFormatError, match="C3D") as ei:
        read_markers(junk)
    assert str(junk) in str(ei.value)


# ------------------------------------------------------------------ CSV
def test_csv_space_style_columns_and_rate_from_time(tmp_path, rng):
    vals = rng.uniform(-1, 1, size=(50, 2, 3))
    t = np.arange(50) / 120.0
    lines = ["# exported by hand", "# units: m", "frame,time,A X,A Y,A Z,B X,B Y,B Z,note"]
    for i in range(50):
        lines.append(",".join([str(i), f"{t[i]:.4f}", *(f"{v:.9f}" for v in vals[i].ravel()),
                               "x"]))
    path = tmp_path / "s.csv"
    path.write_text("\n".join(lines) + "\n")
    traj = read_markers(path)
    assert traj.names == ("A", "B")
    assert traj.meta["ignored_columns"] == ["note"]
    np.testing.assert_allclose(traj.positions, vals, atol=5e-10)
    # times rounded to 4 decimals (5e-5 s): the least-squares rate is far better than that
    assert abs(traj.rate_hz - 120.0) < 1e-3


def test_csv_non_uniform_time_is_an_error(tmp_path, rng):
    t = np.arange(20) / 100.0
    t[12:] += 0.01  # a dropped frame
    lines = ["# units: mm", "time,A_x,A_y,A_z"] + [f"{x:.6f},1,2,3" for x in t]
    path = tmp_path / "j.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match="not uniform") as ei:
        read_markers(path)
    assert ei.value.line is not None and ei.value.column == 1
    assert read_markers(path, rate_hz=100.0).rate_hz == 100.0


def test_csv_units_required_never_guessed(tmp_path):
    path = tmp_path / "n.csv"
    path.write_text("time,A_x,A_y,A_z\n0,1,2,3\n0.01,1,2,3\n")
    with pytest.raises(UnitsError, match="units") as ei:
        read_markers(path)
    assert ei.value.path == path
    traj = read_markers(path, units="cm")
    np.testing.assert_allclose(traj.positions[0, 0], [0.01, 0.02, 0.03])
    assert traj.meta["units"] is None


@pytest.mark.parametrize("header, message", [
    ("time,A_x,A_y,B_z", "lacks"),
    ("time,A_x,A_y,A_z,A_x", "repeats"),
    ("time,foo,bar", "no marker columns"),
])
def test_csv_mislabelled_header(tmp_path, header, message):
    path = tmp_path / "h.csv"
    path.write_text(f"# units: mm\n{header}\n0,1,2,3,4\n")
    with pytest.raises(FileFormatError, match=message) as ei:
        read_markers(path)
    assert ei.value.line == 2 and str(path) in str(ei.value)


def test_csv_malformed_and_truncated_rows(tmp_path):
    path = tmp_path / "b.csv"
    path.write_text("# units: mm\ntime,A_x,A_y,A_z\n0,1,2,3\n0.01,1,abc,3\n")
    with pytest.raises(FileFormatError, match="abc") as ei:
        read_markers(path)
    assert (ei.value.line, ei.value.column) == (4, 3)
    path.write_text("# units: mm\ntime,A_x,A_y,A_z\n0,1,2,3\n0.01,1\n")
    with pytest.raises(FileFormatError, match="truncated") as ei:
        read_markers(path)
    assert (ei.value.line, ei.value.column) == (4, 3)
    path.write_text("# units: mm\ntime,A_x,A_y,A_z\n0,1,2,3\n,1,2,3\n")
    with pytest.raises(FileFormatError, match="missing value") as ei:
        read_markers(path)
    assert (ei.value.line, ei.value.column) == (4, 1)


def test_csv_without_time_needs_rate(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("# units: mm\nA_x,A_y,A_z\n1,2,3\n4,5,6\n")
    with pytest.raises(FileFormatError, match="rate_hz"):
        read_markers(path)
    traj = read_markers(path, rate_hz=50)
    np.testing.assert_allclose(traj.time, [0.0, 0.02])


# ------------------------------------------------------------------ dispatcher
def test_detect_format_by_content(tmp_path, rng):
    traj = random_traj(rng, n_frames=12)
    for fmt in ("c3d", "trc", "qualisys"):
        p = tmp_path / f"x{EXT[fmt]}"
        write_markers(p, traj)
        q = tmp_path / f"{fmt}.dat"
        q.write_bytes(p.read_bytes())
        assert detect_format(q) == fmt
        assert read_markers(q).names == traj.names
    odd = tmp_path / "x.dat"
    odd.write_text("hello\n")
    with pytest.raises(FileFormatError, match="fmt="):
        read_markers(odd)
    with pytest.raises(ConfigError, match="valid"):
        read_markers(odd, fmt="xls")
    with pytest.raises(FileFormatError, match="no such file"):
        read_markers(tmp_path / "absent.trc")


# ------------------------------------------------------------------ label matching
def test_match_labels_prefix_case_order_extras(rng):
    ms = load_markerset()
    names = list(ms.names)
    order = rng.permutation(len(names))
    file_labels = []
    for k, j in enumerate(order):
        lab = names[j]
        file_labels.append(f"Subject01:{lab}" if k % 3 == 0 else lab.lower() if k % 3 == 1
                           else lab)
    file_labels += ["RELB", "OBJ1"]
    rng_pos = rng.normal(size=(7, len(file_labels), 3))
    traj = MarkerTrajectories(rng_pos, file_labels, 100.0, meta={"source": "trial.c3d"})
    matched, extras = match_labels(ms, traj)
    assert matched.names == ms.names
    assert extras == ("RELB", "OBJ1")
    for i, name in enumerate(ms.names):
        col = file_labels.index(matched.meta["file_labels"][name])
        assert order[col] == names.index(name)
        np.testing.assert_array_equal(matched.positions[:, i], rng_pos[:, col])


def test_match_labels_missing_lists_all(rng):
    ms = load_markerset()
    drop = {"T2", "I3", "L1"}
    labels = [n for n in ms.names if n not in drop]
    traj = MarkerTrajectories(np.zeros((2, len(labels), 3)), labels, 100.0,
                              meta={"source": "/data/s01/t03.trc"})
    with pytest.raises(MissingMarkersError) as ei:
        match_labels(ms, traj)
    assert set(ei.value.missing) == drop
    msg = str(ei.value)
    assert "/data/s01/t03.trc" in msg and all(d in msg for d in drop)
    assert str(ei.value.path) == "/data/s01/t03.trc"


def test_match_labels_exact_beats_case_and_ambiguity(rng):
    ms = load_markerset()
    labels = list(ms.names) + ["p1"]  # exact P1 wins over p1, p1 is an extra
    traj = MarkerTrajectories(rng.normal(size=(2, len(labels), 3)), labels, 100.0)
    matched, extras = match_labels(ms, traj)
    assert matched.meta["file_labels"]["P1"] == "P1" and extras == ("p1",)
    two = ["A:" + n for n in ms.names] + ["B:P1"]
    traj2 = MarkerTrajectories(rng.normal(size=(2, len(two), 3)), two, 100.0)
    with pytest.raises(MarkerSetError, match="several"):
        match_labels(ms, traj2)


def test_c3d_writer_refuses_more_frames_than_the_format_holds(tmp_path):
    """ezc3d would silently keep only the first 65535 frames: refuse instead."""
    from mocap2joints.io.c3d import C3D_MAX_FRAMES

    n = C3D_MAX_FRAMES + 1
    traj = MarkerTrajectories(np.zeros((n, 1, 3)), ("A",), 480.0)
    target = tmp_path / "long.c3d"
    with pytest.raises(FileFormatError, match="at most 65535 frames"):
        write_markers(target, traj)
    assert not target.exists()


def test_atomic_outputs_get_umask_permissions(tmp_path):
    import stat

    from mocap2joints.io.atomic import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o644
