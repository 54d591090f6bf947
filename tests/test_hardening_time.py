"""Time column vs stated rate: a wrong DataRate, a gap, a deleted row, Time=inf are errors.

Each file is written by the package's own writer at 48 Hz, then edited as a user
or a broken exporter would; the reader must refuse it naming the line, except a
file that merely lacks its final newline, which stays valid.
"""

import numpy as np
import pytest

from mocap2joints.cli import main
from mocap2joints.errors import FileFormatError
from mocap2joints.io import read_markers, write_markers
from mocap2joints.trajectories import MarkerTrajectories

RATE = 48.0


def _traj(rng, n=40):
    pos = rng.normal(size=(n, 3, 3)) * 0.05
    return MarkerTrajectories(positions=pos, names=("A", "B", "C"), rate_hz=RATE,
                              time=np.arange(n) / RATE)


def _lines(path):
    return path.read_text().split("\n")


def _data_start(lines, fmt):
    first = {"trc": lambda ln: ln[:1].isdigit(), "csv": lambda ln: ln[:1].isdigit(),
             "qualisys": lambda ln: ln[:1].isdigit()}[fmt]
    return next(i for i, ln in enumerate(lines) if first(ln) and i > 2)


@pytest.fixture
def trc(tmp_path, rng):
    f = tmp_path / "t.trc"
    write_markers(f, _traj(rng), units="mm")
    return f


def test_intact_and_without_final_newline(trc):
    n = read_markers(trc).n_frames
    trc.write_text(trc.read_text().rstrip("\n"))
    t = read_markers(trc)
    assert t.n_frames == n and t.rate_hz == RATE


def test_datarate_ten_times_the_time_column(trc):
    lines = _lines(trc)
    k = next(i for i, ln in enumerate(lines) if ln.startswith("DataRate"))
    vals = lines[k + 1].split("\t")
    vals[0] = vals[1] = "480.0"
    lines[k + 1] = "\t".join(vals)
    trc.write_text("\n".join(lines))
    with pytest.raises(FileFormatError, match=r"DataRate says 480 Hz but the Time column "
                                              r"advances by 0.0208333 s per row \(48 Hz\)"):
        read_markers(trc)


def test_deleted_row_with_a_consistent_numframes(trc):
    lines = _lines(trc)
    k = next(i for i, ln in enumerate(lines) if ln.startswith("DataRate"))
    vals = lines[k + 1].split("\t")
    vals[2] = str(int(vals[2]) - 1)
    lines[k + 1] = "\t".join(vals)
    d = _data_start(lines, "trc")
    del lines[d + 10]
    trc.write_text("\n".join(lines))
    with pytest.raises(FileFormatError, match="a gap of 1 frames") as ei:
        read_markers(trc)
    assert f"line {d + 11}" in str(ei.value)


@pytest.mark.parametrize(("edit", "words"), [("inf", "not a finite number"),
                                             ("gap", "a gap of")])
def test_time_inf_and_gap(trc, edit, words):
    lines = _lines(trc)
    d = _data_start(lines, "trc")
    rows = [i for i in range(d, len(lines)) if lines[i]]
    for i in (rows[-1:] if edit == "inf" else rows[20:]):
        cells = lines[i].split("\t")
        cells[1] = "inf" if edit == "inf" else f"{float(cells[1]) + 0.5:.9f}"
        lines[i] = "\t".join(cells)
    trc.write_text("\n".join(lines))
    with pytest.raises(FileFormatError, match=words):
        read_markers(trc)


def test_datarate_1e300_is_one_line_exit_2(trc, capsys):
    lines = _lines(trc)
    k = next(i for i, ln in enumerate(lines) if ln.startswith("DataRate"))
    vals = lines[k + 1].split("\t")
    vals[0] = "1e300"
    lines[k + 1] = "\t".join(vals)
    trc.write_text("\n".join(lines))
    assert main(["inspect", str(trc)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a plausible capture rate" in err


def test_csv_with_rate_comment_and_a_deleted_row(tmp_path, rng):
    f = tmp_path / "t.csv"
    write_markers(f, _traj(rng), units="mm")
    lines = _lines(f)
    d = _data_start(lines, "csv")
    del lines[d + 5]
    assert any(ln.startswith("# rate_hz") for ln in lines)  # the writer states the rate
    f.write_text("\n".join(lines))
    with pytest.raises(FileFormatError, match="a gap of 1 frames"):
        read_markers(f)
    lines2 = [ln for ln in lines if not ln.startswith("# rate_hz")]
    (tmp_path / "u.csv").write_text("\n".join(lines2))  # without the comment: from the times
    with pytest.raises(FileFormatError, match="not uniform"):
        read_markers(tmp_path / "u.csv")


def test_qualisys_time_column_vs_frequency(tmp_path, rng):
    f = tmp_path / "t.tsv"
    write_markers(f, _traj(rng))
    text = f.read_text()
    if "\tTime\t" not in text and "Time\t" not in text:
        pytest.skip("this writer emits no Time column")
    f.write_text(text.replace("FREQUENCY\t48.0", "FREQUENCY\t480.0"))
    with pytest.raises(FileFormatError, match="FREQUENCY says 480 Hz"):
        read_markers(f)
