"""Streamed marker readers (block-wise fast parser) and chunked table writers.

The fast path parses blocks with the compiled exact parser (io._numparse; pandas' C
parser for a block it declines) after a vectorised structure check;
anything it cannot vouch for is re-parsed cell by cell.  Oracles: Python ``float`` of
every generated token (values must be bit-identical), and the same file read with the
fast path disabled (same values, same errors, same line numbers).
"""

import tracemalloc

import numpy as np
import pytest

import mocap2joints.io.stream as common
import mocap2joints.io.tables as tables
from mocap2joints.angles import JointAngleTable
from mocap2joints.errors import FileFormatError
from mocap2joints.io import read_angle_table, read_markers, write_angle_table
from mocap2joints.trajectories import MarkerTrajectories

NA = ["", "nan", "NaN", "NAN", "null", "NULL", "NA"]


@pytest.fixture
def counted(monkeypatch):
    """Count blocks taken by the fast parser and by the cell-by-cell one."""
    calls = {"fast": 0, "precise": 0}
    fast = common._fast_block

    def f(*a, **k):
        r = fast(*a, **k)
        calls["fast" if r is not None else "precise"] += 1
        return r

    monkeypatch.setattr(common, "_fast_block", f)
    return calls


def no_fast(monkeypatch):
    monkeypatch.setattr(common, "_fast_block", lambda *a, **k: None)


def token(rng, v):
    """A random spelling of ``v`` (NaN: a random missing-value token)."""
    if np.isnan(v):
        return NA[int(rng.integers(len(NA)))]
    k = int(rng.integers(6))
    if k == 0:
        return repr(float(v))
    if k == 1:
        return f"{v:.{int(rng.integers(0, 12))}f}"
    if k == 2:
        return f"{v:.{int(rng.integers(0, 17))}e}"
    if k == 3:
        return f"{v:+.6f}"
    if k == 4:
        return f" {v:.5f} "  # blanks around the number
    return f"{v:.17g}"


def oracle(tokens: np.ndarray) -> np.ndarray:
    """float() of every stripped token, NA tokens as NaN."""
    f = np.vectorize(lambda s: np.nan if s.strip() in NA else float(s), otypes=[float])
    return f(tokens)


def random_cells(rng, n, m, p_nan=0.05):
    vals = rng.normal(0, 300, (n, m, 3))
    vals[rng.random((n, m)) < p_nan] = np.nan
    part = rng.random((n, m)) < 0.01  # a single missing coordinate: the sample is missing
    vals[part, 1] = np.nan
    tok = np.array([[token(rng, v) for v in row] for row in vals.reshape(n, 3 * m)])
    return tok


def trc_lines(tok, names, *, rate=480.0, first=1, trailing="", n_frames=None):
    n = tok.shape[0]
    m = len(names)
    lines = ["PathFileType\t4\t(X/Y/Z)\tx.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate",
             f"{rate}\t{rate}\t{n if n_frames is None else n_frames}\t{m}\tmm\t{rate}",
             "Frame#\tTime\t" + "\t\t\t".join(names),
             "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1)), ""]
    for i in range(n):
        lines.append("\t".join([str(first + i), f"{i / rate:.9f}", *tok[i]]) + trailing)
    return lines


def expected_positions(tok, m, scale=1e-3):
    v = oracle(tok).reshape(len(tok), m, 3)
    v[np.isnan(v).any(axis=2)] = np.nan
    return v * scale


def assert_bitwise(a, b):
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_array_equal(np.nan_to_num(a), np.nan_to_num(b))


@pytest.mark.parametrize("seed", range(4))
def test_trc_fast_equals_precise_and_float(tmp_path, monkeypatch, counted, seed):
    rng = np.random.default_rng(seed)
    names = ["P1", "P2", "Händ", "I 1"]  # a non-ASCII name in the header
    n = 3000
    tok = random_cells(rng, n, len(names))
    lines = trc_lines(tok, names, first=57, trailing="\t" if seed % 2 else "")
    for k in sorted(rng.choice(np.arange(10, len(lines)), 5, replace=False))[::-1]:
        lines.insert(int(k), "  \t " if seed % 2 else "")  # blank lines in the body
    eol = "\r\n" if seed == 3 else "\n"
    path = tmp_path / "r.trc"
    path.write_bytes((eol.join(lines) + eol).encode("utf-8"))
    monkeypatch.setattr(common, "BLOCK_BYTES", 20_000)  # many blocks, cut anywhere
    monkeypatch.setattr(common.read_body, "__kwdefaults__",
                        {**common.read_body.__kwdefaults__, "block_bytes": 20_000})
    fast = read_markers(path)
    assert counted["fast"] > 20 and counted["precise"] == 0  # the fast path did the work
    assert fast.names == tuple(names) and fast.meta["first_frame"] == 57
    assert_bitwise(fast.positions, expected_positions(tok, len(names)))
    np.testing.assert_array_equal(fast.time, np.array([f"{i / 480.0:.9f}" for i in range(n)],
                                                      dtype=float))
    no_fast(monkeypatch)
    slow = read_markers(path)
    assert_bitwise(fast.positions, slow.positions)
    np.testing.assert_array_equal(fast.time, slow.time)


@pytest.mark.parametrize("seed", range(3))
def test_csv_and_qualisys_fast_equal_precise(tmp_path, monkeypatch, counted, seed):
    rng = np.random.default_rng(100 + seed)
    names = ["A", "B", "C"]
    n = 2000
    tok = random_cells(rng, n, 3)
    # CSV: comment lines inside the body, an ignored text column, rate from the time
    hdr = "time,A_x,A_y,A_z,note,B_x,B_y,B_z,C_x,C_y,C_z"
    rows = [",".join([f"{i / 120:.6f}", *tok[i, :3], "txt", *tok[i, 3:]]) for i in range(n)]
    rows.insert(700, "# a comment in the data")
    csv = tmp_path / "r.csv"
    csv.write_text("# units: mm\n" + hdr + "\n" + "\n".join(rows) + "\n")
    # Qualisys: 0 0 0 triples are missing samples
    qt = np.where(np.char.strip(tok) == "", "0.000", tok)
    q_lines = [f"NO_OF_FRAMES\t{n}", "NO_OF_CAMERAS\t8", "NO_OF_MARKERS\t3",
               "FREQUENCY\t200", "DATA_INCLUDED\t3D", "MARKER_NAMES\tA\tB\tC",
               "Frame\tTime\t" + "\t".join(f"{m} {a}" for m in names for a in "XYZ")]
    q_lines += ["\t".join([str(i + 1), f"{i / 200:.5f}", *qt[i]]) for i in range(n)]
    tsv = tmp_path / "r.tsv"
    tsv.write_text("\n".join(q_lines) + "\n")
    monkeypatch.setattr(common.read_body, "__kwdefaults__",
                        {**common.read_body.__kwdefaults__, "block_bytes": 15_000})
    fast_csv, fast_tsv = read_markers(csv), read_markers(tsv)
    assert counted["fast"] > 10 and counted["precise"] == 1  # the block with the comment
    exp = expected_positions(tok, 3)
    assert_bitwise(fast_csv.positions, exp)
    assert fast_csv.rate_hz == pytest.approx(120.0, rel=1e-9)
    assert fast_csv.meta["ignored_columns"] == ["note"]
    q = oracle(qt).reshape(n, 3, 3)
    q[(q == 0).all(axis=2) | np.isnan(q).any(axis=2)] = np.nan
    assert_bitwise(fast_tsv.positions, q * 1e-3)
    no_fast(monkeypatch)
    assert_bitwise(fast_csv.positions, read_markers(csv).positions)
    assert_bitwise(fast_tsv.positions, read_markers(tsv).positions)
    assert read_markers(csv).rate_hz == fast_csv.rate_hz


def big_trc(tmp_path, n=40_000, m=3):
    rng = np.random.default_rng(7)
    tok = np.char.mod("%.6f", rng.normal(0, 300, (n, 3 * m)))
    return trc_lines(tok, [f"M{j}" for j in range(m)])


@pytest.mark.parametrize("fast", [True, False])
def test_short_row_in_a_big_trc_is_located(tmp_path, monkeypatch, fast):
    lines = big_trc(tmp_path)
    k = 6 + 23_456  # a data line in the middle of the file (0-based)
    cells = lines[k].split("\t")
    lines[k] = "\t".join(cells[:7])
    path = tmp_path / "short.trc"
    path.write_text("\n".join(lines) + "\n")
    if not fast:
        no_fast(monkeypatch)
    with pytest.raises(FileFormatError, match="truncated") as ei:
        read_markers(path)
    assert (ei.value.line, ei.value.column) == (k + 1, 8)


def test_bad_cells_in_a_big_trc_are_located(tmp_path):
    lines = big_trc(tmp_path)
    path = tmp_path / "bad.trc"
    for bad, col, msg in [("1.2.3", 5, "not a number"), ("True", 9, "not a number"),
                          ("1,5", 4, "not a number"), ('"7"', 3, "not a number")]:
        k = 6 + 31_000 + col
        cells = lines[k].split("\t")
        cells[col - 1] = bad
        text = list(lines)
        text[k] = "\t".join(cells)
        path.write_text("\n".join(text) + "\n")
        with pytest.raises(FileFormatError, match=msg) as ei:
            read_markers(path)
        assert (ei.value.line, ei.value.column) == (k + 1, col), bad
    # a value after the last column (trailing blank cells are fine)
    text = list(lines)
    text[20_000] += "\t\t9"
    text[20_001] += "\t \t"
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(FileFormatError, match="after the last column") as ei:
        read_markers(path)
    assert ei.value.line == 20_001
    # missing time (required) and NumFrames disagreeing
    text = list(lines)
    cells = text[30_000].split("\t")
    cells[1] = ""
    text[30_000] = "\t".join(cells)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(FileFormatError, match="missing value") as ei:
        read_markers(path)
    assert (ei.value.line, ei.value.column) == (30_001, 2)
    path.write_text("\n".join(lines[:-5]) + "\n")
    with pytest.raises(FileFormatError, match="NumFrames says 40000 but the file holds 39995"):
        read_markers(path)


def test_line_numbers_after_blank_lines(tmp_path):
    """Time going backwards after blank lines: the error names the right line."""
    lines = big_trc(tmp_path, n=30_000)
    k = 6 + 25_000
    lines[k] = lines[k].replace(lines[k].split("\t")[1], "0.000000001", 1)
    for j in (20_000, 10_000, 9_999, 100):
        lines.insert(j, "")
    path = tmp_path / "t.trc"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match="Time does not increase") as ei:
        read_markers(path)
    assert ei.value.line == k + 4 + 1 and ei.value.column == 2


def test_reading_needs_about_the_array_not_objects_per_cell(tmp_path, monkeypatch):
    """Python-side peak while reading ~ the positions array + one block, not ~100 B/cell."""
    n, m = 40_000, 19
    rng = np.random.default_rng(3)
    tok = np.char.mod("%.6f", rng.normal(0, 300, (n, 3 * m)))
    path = tmp_path / "mem.trc"
    path.write_text("\n".join(trc_lines(tok, [f"M{j}" for j in range(m)])) + "\n")
    monkeypatch.setattr(common, "_MAP_MIN_BYTES", 1 << 62)  # numpy arrays (traced)
    read_markers(path)  # imports and caches (pandas) outside the measurement
    block = 1 << 18
    monkeypatch.setattr(common.read_body, "__kwdefaults__",
                        {**common.read_body.__kwdefaults__, "block_bytes": block})
    tracemalloc.start()
    try:
        traj = read_markers(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    array = traj.positions.nbytes
    # the array, the time / frame columns, the filled mask and one block's temporaries;
    # cell-by-cell parsing needs > 5x the array
    assert peak < 1.3 * array, (peak / 2**20, array / 2**20)


def test_utf8_bom_and_latin1_headers(tmp_path):
    tok = np.char.mod("%.3f", np.arange(60.0).reshape(5, 12))
    lines = trc_lines(tok, ["Ä1", "B", "C", "D"])
    for enc, prefix in (("utf-8", b"\xef\xbb\xbf"), ("latin-1", b"")):
        path = tmp_path / f"{enc}.trc"
        path.write_bytes(prefix + ("\n".join(lines) + "\n").encode(enc))
        traj = read_markers(path)
        assert traj.names[0] == "Ä1"
        np.testing.assert_array_equal(traj.positions.reshape(5, 12), oracle(tok) * 1e-3)


# ----------------------------------------------------------------- containers
def test_trajectories_share_arrays_unless_a_sample_is_incomplete(rng):
    pos = rng.normal(size=(50, 4, 3))
    pos[3, 1] = np.nan
    t = MarkerTrajectories(pos, ("a", "b", "c", "d"), 100.0)
    assert t.positions is pos  # complete NaN samples: no copy
    assert np.shares_memory(t.select(["b", "c"]).positions, pos)  # contiguous: a view
    assert not np.shares_memory(t.select(["c", "a"]).positions, pos)
    pos2 = pos.copy()
    pos2[5, 2, 0] = np.nan
    pos2[6, 0, 2] = np.inf
    t2 = MarkerTrajectories(pos2, ("a", "b", "c", "d"), 100.0)
    assert t2.positions is not pos2 and not np.isnan(pos2[5, 2, 1])  # input untouched
    assert np.isnan(t2.positions[5, 2]).all() and np.isnan(t2.positions[6, 0]).all()


# ----------------------------------------------------------------- writers
def _table(rng, n=1000):
    ang = rng.normal(size=(n, 3))
    ang[rng.random((n, 3)) < 0.05] = np.nan
    q = {"rms_mm": rng.random(n), "max_mm": rng.random(n), "converged": rng.random(n) > 0.1,
         "filled": rng.integers(0, 4, n).astype(np.int32), "palm_ok": rng.random(n) > 0.05,
         "worst_marker": rng.integers(-1, 19, n), "pose": rng.normal(size=(n, 2, 2))}
    return JointAngleTable(ang, ("a", "b", "c"), np.arange(n) / 480.0, q, {"source": "x"})


@pytest.mark.parametrize("ext", [".csv", ".parquet", ".mot"])
def test_chunked_writers_equal_one_piece(tmp_path, rng, monkeypatch, ext):
    tab = _table(rng)
    one = tmp_path / f"one{ext}"
    write_angle_table(one, tab)
    monkeypatch.setattr(tables, "WRITE_ROWS", 97)  # 11 pieces
    monkeypatch.setattr(tables, "CSV_ROWS", 97)
    many = tmp_path / f"many{ext}"
    write_angle_table(many, tab)
    if ext != ".parquet":
        assert one.read_bytes().replace(b"one", b"many") == many.read_bytes()
    else:
        import pyarrow.parquet as pq

        assert pq.ParquetFile(many).metadata.num_row_groups == 11
        assert pq.ParquetFile(one).schema_arrow == pq.ParquetFile(many).schema_arrow
    a, b = read_angle_table(one), read_angle_table(many)
    np.testing.assert_array_equal(a.angles, b.angles)
    for k in a.quality:
        np.testing.assert_array_equal(a.quality[k], b.quality[k])
    np.testing.assert_allclose(b.angles, tab.angles, atol=1e-9, equal_nan=True)
    if ext == ".parquet":
        np.testing.assert_array_equal(b.quality["pose"], tab.quality["pose"])


def test_parquet_writer_builds_no_full_size_copies(tmp_path, rng, monkeypatch):
    """Peak Python memory while writing ~ a few row groups, not the whole table again."""
    tab = _table(rng, n=600_000)
    size = sum(v.nbytes for v in tab.quality.values()) + tab.angles.nbytes + tab.time.nbytes
    write_angle_table(tmp_path / "warm.parquet", tab.replace(angles=tab.angles[:10],
                      time=tab.time[:10], quality={k: v[:10] for k, v in tab.quality.items()}))
    tracemalloc.start()
    try:
        write_angle_table(tmp_path / "big.parquet", tab)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 0.2 * size, (peak / 2**20, size / 2**20)


def test_more_rows_than_line_feeds_grows_the_output(tmp_path, counted):
    """Rows separated by other line breaks (str.splitlines: \\x1e) still all count."""
    tok = np.char.mod("%.4f", np.arange(36.0).reshape(6, 6))
    lines = trc_lines(tok, ["A", "B"])
    body = ["\x1e".join(lines[6 + i:8 + i]) for i in (0, 2, 4)]  # 2 rows per line feed
    path = tmp_path / "rs.trc"
    path.write_text("\n".join(lines[:6] + body) + "\n")
    traj = read_markers(path)
    assert counted["precise"] >= 1
    np.testing.assert_array_equal(traj.positions.reshape(6, 6), oracle(tok) * 1e-3)


@pytest.mark.parametrize("stated, counted", [(29_000, False), (31_000, False), (10**15, True),
                                             (0, False)])
def test_trc_allocated_for_its_numframes_still_checks_it(tmp_path, monkeypatch, stated,
                                                          counted):
    """The body is allocated for the header's ``NumFrames`` (no counting pass): a file
    holding more rows (the array grows), fewer, or an absurd count (not trusted: the
    lines are counted) is still the one-line ``NumFrames`` error, and the correct count
    reads the values bit for bit without counting.

    Oracle: Python ``float`` of every token.
    """
    passes = []
    count = common._count_lines
    monkeypatch.setattr(common, "_count_lines", lambda *a: passes.append(a) or count(*a))
    n, m = 30_000, 3
    tok = np.char.mod("%.6f", np.random.default_rng(5).normal(0, 300, (n, 3 * m)))
    path = tmp_path / "t.trc"
    path.write_text("\n".join(trc_lines(tok, [f"M{j}" for j in range(m)], n_frames=stated))
                    + "\n")
    with pytest.raises(FileFormatError, match=f"NumFrames says {stated} but the file holds "
                                              f"{n} data rows"):
        read_markers(path)
    assert bool(passes) == counted
    passes.clear()
    path.write_text("\n".join(trc_lines(tok, [f"M{j}" for j in range(m)])) + "\n")
    assert_bitwise(read_markers(path).positions, expected_positions(tok, m))
    assert not passes
