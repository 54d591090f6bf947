"""The compiled exact parser of plain decimal cells (io._numparse) and lean imports.

Oracle: Python's ``float`` of every stripped cell (bit for bit, sign of zero
included); where the parser declines, the block goes to pandas (the previous fast
path), so a file reads the same values either way.
"""

import subprocess
import sys

import numpy as np
import pytest

import mocap2joints.io._numparse as numparse
from mocap2joints.io._common import NA_TOKENS
from mocap2joints.io._numparse import parse_block


def _parse(lines, ucols, sep=","):
    text = ("\n".join(lines) + "\n").encode()
    buf = np.frombuffer(text, np.uint8)
    nl = np.flatnonzero(buf == 10)
    starts = np.r_[0, nl[:-1] + 1]
    return parse_block(buf, starts, nl, sep, ucols, NA_TOKENS)


def _same(a, b):
    return np.array_equal(np.asarray(a, float).view(np.int64), np.asarray(b, float).view(np.int64)
                          ) or (np.isnan(a) and np.isnan(b))


def test_cells_equal_python_float_bit_for_bit():
    rng = np.random.default_rng(12)
    cells = []
    for _ in range(4000):
        v = rng.normal() * 10.0 ** int(rng.integers(-6, 9))
        k = int(rng.integers(5))
        cells.append(f"{v:.{int(rng.integers(0, 7))}f}" if k == 0 else
                     f"{v:.{int(rng.integers(0, 14))}e}" if k == 1 else
                     f" {v:+.6f} " if k == 2 else
                     str(int(rng.integers(-10**15, 10**15))) if k == 3 else
                     str(rng.choice(["", "nan", "NA", "-0.000", "+.5", "1.", "0e999", "1e22",
                                     "9007199254740992", "4.35", "0.1", "NULL"])))
    lines = [",".join(cells[i:i + 4]) for i in range(0, len(cells), 4)]
    got = _parse(lines, [0, 1, 2, 3])
    assert got is not None  # every cell above is on the exact path
    want = [[np.nan if c.strip() in NA_TOKENS else float(c) for c in ln.split(",")]
            for ln in lines]
    bad = [(c, g) for ln, row, grow in zip(lines, want, got, strict=True)
           for c, w, g in zip(ln.split(","), row, grow, strict=True) if not _same(w, g)]
    assert not bad


@pytest.mark.parametrize("cell", [
    "-5.", "-.5", ".5", "5.", "-0", "-0.0", "0.000", "00012.50", "-00.001", "-123.456e2",
    "-1.5e-3", "-1.5 ", " -1.5", "+1.5", "-9007199254740992", "900719925474099.2",
    "-1234567890123456e-5",
])
def test_signs_and_edges_in_every_position(cell):
    """The common cell ``[-]digits[.digits]`` is read by the hot loop, the others by the
    full cell parser: both give Python's ``float`` bit for bit, first, middle or last in
    a line (the last ends at the line feed)."""
    for line, col in ((f"{cell},2.5,3", 0), (f"1,{cell},3", 1), (f"1,2.5,{cell}", 2)):
        got = _parse([line], [0, 1, 2])
        assert got is not None and _same(got[0, col], float(cell)), (line, got)


@pytest.mark.parametrize("cell", [
    "9999999999999999999.5",  # 20 digits: wraps int64 if accumulated blindly
    "9.385935106431014807e-01",  # 19 digits
    "9007199254740993",  # > 2**53: not exactly representable, needs correct rounding
    "1e23", "1.5e-30", "inf", "-inf", "1e", ".", "-", "1.2.3", "0x10", "1_000", "abc",
    "-999999999999999999", "123456789012345678.0e-10", "1.000000000000000000", "--1", "-.",
])
def test_declines_what_it_cannot_answer_exactly(cell):
    assert _parse([f"1.0,{cell},2.0"], [0, 1, 2]) is None
    assert _parse([f"1.0,{cell},2.0"], [0, 2]) is not None  # an unread cell is not looked at


def test_only_requested_cells_and_short_lines():
    got = _parse(["1,2,3,4", "5,6,7,8"], [1, 3])
    np.testing.assert_array_equal(got, [[2, 4], [6, 8]])
    assert _parse(["1,2,3,4", "5,6"], [1, 3]) is None  # a short line: the caller decides
    tab = _parse(["1\t 2.5 \t\t3"], [1, 2, 3], sep="\t")
    assert tab[0, 0] == 2.5 and np.isnan(tab[0, 1]) and tab[0, 2] == 3.0


def test_file_reads_the_same_as_with_pandas(tmp_path, monkeypatch):
    """A TRC with gaps: the compiled parser and the pandas fast path give the same bits."""
    from mocap2joints.io import read_markers, write_markers
    from mocap2joints.trajectories import MarkerTrajectories

    rng = np.random.default_rng(3)
    X = rng.normal(0.0, 0.2, (3000, 5, 3))
    X[100:140, 2] = np.nan
    path = tmp_path / "t.trc"
    write_markers(path, MarkerTrajectories(X, ("A", "B", "C", "D", "E"), 200.0))
    ours = read_markers(path).positions
    monkeypatch.setattr(numparse, "parse_block", lambda *a, **k: None)
    theirs = read_markers(path).positions
    assert np.array_equal(ours.view(np.int64), theirs.view(np.int64))
    assert np.isnan(ours[100:140, 2]).all()


def test_convert_imports_no_heavy_optional_module(tmp_path):
    """A TRC -> CSV convert without the PNG imports neither pandas, matplotlib, scipy's
    signal/interpolate/optimize, nor yourdfpy/trimesh (start-up time and memory)."""
    from mocap2joints.io import write_markers
    from mocap2joints.kinematics.model import load_model
    from mocap2joints.trajectories import MarkerTrajectories

    model = load_model()
    P = model.marker_positions_many(np.zeros((40, model.n_dof)))
    trc = tmp_path / "tiny.trc"
    write_markers(trc, MarkerTrajectories(P + [0.3, 0.1, 1.0], model.markerset.labels, 100.0))
    code = ("import sys; from mocap2joints.cli import main; "
            f"rc = main(['convert', {str(trc)!r}, '-o', {str(tmp_path / 'a.csv')!r}, "
            "'--no-plots']); "
            "heavy = ('pandas', 'matplotlib', 'scipy.signal', 'scipy.interpolate', "
            "'scipy.optimize', 'yourdfpy', 'trimesh'); "
            "print('LOADED', [m for m in heavy if m in sys.modules]); sys.exit(rc)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    assert "LOADED []" in proc.stdout, proc.stdout


def test_read_only_process_loads_no_numba(tmp_path):
    """Reading alone (``inspect``) parses with pandas: numba's import costs more there."""
    from mocap2joints.io import write_markers
    from mocap2joints.trajectories import MarkerTrajectories

    trc = tmp_path / "r.trc"
    write_markers(trc, MarkerTrajectories(np.ones((50, 2, 3)), ("A", "B"), 100.0))
    code = ("import sys; from mocap2joints.io import read_markers; "
            f"x = read_markers({str(trc)!r}).positions; "
            "print('NUMBA', 'numba' in sys.modules, float(x.sum()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert "NUMBA False 300.0" in out, out
