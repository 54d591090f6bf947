"""Joint-angle tables: CSV / Parquet / .mot round trips, units on disk, errors.

Angles are written with 9 decimals in degrees: rounding <= 5e-10 deg = 8.7e-12 rad,
so round trips are compared to 1e-11 rad; times with 9 decimals (<= 5e-10 s).  Float
quality columns use 10 significant digits (relative rounding <= 5e-10).  Parquet
stores float64: exact up to the deg <-> rad conversion (a few ulp).
"""

import json
import sys

import numpy as np
import pandas as pd
import pytest

from mocap2joints.angles import JointAngleTable
from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import ConfigError, FileFormatError, UnitsError
from mocap2joints.io import read_angle_table, write_angle_table

ANGLE_TOL_RAD = np.deg2rad(5e-10) * 1.2
QUALITY_RTOL = 5e-10 * 1.2
TIME_TOL_S = 5e-10 * 1.01  # times written with 9 decimals


def random_table(rng, n=40):
    ang = rng.uniform(-0.5, 1.6, size=(n, 15))
    ang[rng.random(ang.shape) < 0.05] = np.nan
    quality = {
        "iterations": rng.integers(1, 50, n),
        "rms_mm": rng.gamma(2.0, 0.5, n),
        "max_mm": rng.gamma(2.0, 1.0, n),
        "converged": rng.random(n) > 0.1,
        "filled": rng.integers(0, 4, n),
        "per_marker_mm": rng.gamma(2.0, 1.0, (n, 4)),
        "worst_label": np.array([f"M{k}" for k in rng.integers(0, 19, n)]),
    }
    meta = {"model": "hand15 (sha 1a2b)", "markerset": "markers19.yaml",
            "zero": "reference pose of trial s01/ref", "settings": {"ik": {"tol": 1e-6}}}
    return JointAngleTable(ang, DOF_NAMES, np.arange(n) / 480.0, quality, meta)


def assert_tables_equal(a, b, *, angle_tol, exact_quality=False):
    assert b.dof_names == a.dof_names
    np.testing.assert_array_equal(np.isnan(b.angles), np.isnan(a.angles))
    ok = ~np.isnan(a.angles)
    assert np.max(np.abs(b.angles[ok] - a.angles[ok])) <= angle_tol
    assert np.max(np.abs(b.time - a.time)) <= TIME_TOL_S
    assert list(b.quality) == ["rms_mm", "max_mm", "converged", "filled", "iterations",
                               "per_marker_mm", "worst_label"]
    for k, v in a.quality.items():
        w = b.quality[k]
        assert w.shape == v.shape and w.dtype.kind == v.dtype.kind, k
        if v.dtype.kind == "f" and not exact_quality:
            np.testing.assert_allclose(w, v, rtol=QUALITY_RTOL, atol=0)
        else:
            np.testing.assert_array_equal(w, v)
    assert b.meta == a.meta


def test_csv_round_trip(tmp_path, rng):
    table = random_table(rng)
    path = tmp_path / "angles.csv"
    write_angle_table(path, table)
    assert_tables_equal(table, read_angle_table(path), angle_tol=ANGLE_TOL_RAD)


def test_parquet_round_trip(tmp_path, rng):
    table = random_table(rng)
    path = tmp_path / "angles.parquet"
    write_angle_table(path, table)
    back = read_angle_table(path)
    assert_tables_equal(table, back, angle_tol=1e-14, exact_quality=True)


def test_csv_layout_is_readable_by_pandas_in_degrees(tmp_path, rng):
    table = random_table(rng)
    path = tmp_path / "a.csv"
    write_angle_table(path, table)
    text = path.read_text().splitlines()
    comments = [ln for ln in text if ln.startswith("#")]
    assert any("model: hand15 (sha 1a2b)" in c for c in comments)
    assert any("markerset: markers19.yaml" in c for c in comments)
    assert any("zero: reference pose" in c for c in comments)
    units = json.loads(next(c for c in comments if c.startswith("# units:"))[9:])
    assert units["time"] == "s" and all(units[d] == "deg" for d in DOF_NAMES)
    assert units["rms_mm"] == "mm" and units["converged"] == "bool"
    df = pd.read_csv(path, comment="#")
    assert list(df.columns[:20]) == ["time", *DOF_NAMES, "rms_mm", "max_mm", "converged",
                                     "filled"]
    np.testing.assert_allclose(df[list(DOF_NAMES)].to_numpy(), np.rad2deg(table.angles),
                               atol=5e-10 * 1.01, rtol=0)
    assert df["converged"].dtype == bool


def test_csv_in_radians(tmp_path, rng):
    table = random_table(rng)
    path = tmp_path / "r.csv"
    write_angle_table(path, table, units="rad")
    df = pd.read_csv(path, comment="#")
    np.testing.assert_allclose(df[list(DOF_NAMES)].to_numpy(), table.angles, atol=5e-10 * 1.01)
    assert_tables_equal(table, read_angle_table(path), angle_tol=5e-10 * 1.01)
    # an unknown angle unit is a UnitsError wherever it is found (tables, H/readings files)
    with pytest.raises(UnitsError, match="unknown angle unit 'grad'"):
        write_angle_table(tmp_path / "g.csv", table, units="grad")
    assert not (tmp_path / "g.csv").exists()


def test_parquet_metadata(tmp_path, rng):
    import pyarrow.parquet as pq

    table = random_table(rng)
    path = tmp_path / "a.parquet"
    write_angle_table(path, table)
    tab = pq.read_table(path)
    info = json.loads(tab.schema.metadata[b"mocap2joints"])
    assert info["units"]["TR"] == "deg" and info["meta"]["model"] == table.meta["model"]
    assert tab.schema.field("IM").metadata[b"unit"] == b"deg"
    np.testing.assert_allclose(tab.column("IM").to_numpy(), np.rad2deg(table.column("IM")),
                               rtol=1e-15)


def test_parquet_missing_pyarrow_is_a_clear_error(tmp_path, rng, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    path = tmp_path / "a.parquet"
    with pytest.raises(ConfigError, match=r"pip install mocap2joints\[parquet\]"):
        write_angle_table(path, random_table(rng))
    assert not path.exists()


def test_mot_header_and_degrees(tmp_path, rng):
    table = random_table(rng, n=25)
    path = tmp_path / "trial.mot"
    write_angle_table(path, table)
    lines = path.read_text().splitlines()
    end = lines.index("endheader")
    assert lines[0] == "trial"
    header = dict(ln.split("=") for ln in lines[1:end])
    assert header == {"version": "1", "nRows": "25", "nColumns": "16", "inDegrees": "yes"}
    assert lines[end + 1].split("\t") == ["time", *DOF_NAMES]
    body = np.array([[float(x) for x in ln.split("\t")] for ln in lines[end + 2:]])
    assert body.shape == (25, 16)
    np.testing.assert_allclose(body[:, 1:], np.rad2deg(table.angles), atol=5e-10 * 1.01)
    back = read_angle_table(path)
    ok = ~np.isnan(table.angles)
    assert np.max(np.abs(back.angles[ok] - table.angles[ok])) <= ANGLE_TOL_RAD
    with pytest.raises(ConfigError, match="degrees"):
        write_angle_table(tmp_path / "r.mot", table, units="rad")


def test_bad_extension(tmp_path, rng):
    with pytest.raises(ConfigError, match=".xlsx"):
        write_angle_table(tmp_path / "a.xlsx", random_table(rng))
    with pytest.raises(ConfigError, match=".xlsx"):
        read_angle_table(tmp_path / "a.xlsx")


def test_csv_malformed_cells_name_line_and_column(tmp_path, rng):
    table = random_table(rng, n=6)
    path = tmp_path / "a.csv"
    write_angle_table(path, table)
    lines = path.read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if not ln.startswith("#")) + 1  # data row
    bad = lines[first + 2].split(",")
    bad[3] = "oops"  # column 4 = TM (time, TR, TA, TM)
    lines[first + 2] = ",".join(bad)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match=r"'oops' \(TM\)") as ei:
        read_angle_table(path)
    assert (ei.value.line, ei.value.column) == (first + 3, 4)
    assert str(path) in str(ei.value)
    # a string quality column is not read as a number: a bad bool is reported there
    bad = lines[first + 2].split(",")
    bad[3] = "0.5"
    ci = lines[first - 1].split(",").index("converged")
    bad[ci] = "maybe"
    lines[first + 2] = ",".join(bad)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match="boolean") as ei:
        read_angle_table(path)
    assert (ei.value.line, ei.value.column) == (first + 3, ci + 1)


def test_csv_truncated_and_headerless(tmp_path, rng):
    path = tmp_path / "a.csv"
    write_angle_table(path, random_table(rng, n=5))
    text = path.read_text()
    path.write_text(text[: text.rstrip("\n").rfind(",")])
    with pytest.raises(FileFormatError, match="truncated") as ei:
        read_angle_table(path)
    assert ei.value.line == len(path.read_text().splitlines())
    plain = tmp_path / "plain.csv"
    plain.write_text("time,TR\n0,1\n")
    with pytest.raises(FileFormatError, match="not a mocap2joints angle table"):
        read_angle_table(plain)


def _per_cell_csv_rows(table, scale=180.0 / np.pi):
    """Oracle: the data rows as the per-cell writer wrote them (csv module, % per cell)."""
    import csv
    import io

    cols = [("%.9f", table.time)] + [("%.9f", table.angles[:, j] * scale)
                                     for j in range(table.angles.shape[1])]
    order = ["rms_mm", "max_mm", "converged", "filled"]
    order += [k for k in table.quality if k not in order]
    for k in order:
        v = table.quality[k]
        flat = v.reshape(len(v), -1) if v.ndim > 1 else v[:, None]
        cols += [("%.10g", flat[:, j]) for j in range(flat.shape[1])]

    def cell(fmt, x):
        if isinstance(x, (bool, np.bool_)):
            return "True" if x else "False"
        if isinstance(x, (int, np.integer)):
            return str(int(x))
        if isinstance(x, str):
            return x
        return "" if np.isnan(x) else fmt % float(x)

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for i in range(len(table.time)):
        w.writerow([cell(fmt, v[i].item() if hasattr(v[i], "item") else v[i])
                    for fmt, v in cols])
    return buf.getvalue()


def test_csv_rows_are_byte_identical_to_a_per_cell_writer(tmp_path, rng):
    # mixed columns (NaN angles, an all-NaN DoF, ints, bools, a 2-D quality, text that
    # needs quoting, extreme floats) written a row at a time must give the bytes of
    # the csv module writing each '%'-formatted cell
    table = random_table(rng, n=300)
    table.angles[:, 4] = np.nan
    table.quality["rms_mm"][:3] = [1e-300, 123456789012.5, -0.0]
    table.quality["worst_label"][:3] = ['a,b', 'say "x"', "plain"]
    table.quality["sd_TR_mm"] = rng.normal(0, 1, 300)  # a column added by another stage
    path = tmp_path / "angles.csv"
    write_angle_table(path, table)
    body = path.read_text().split("\n", 8)  # 7 comment lines + header, then rows
    assert not body[7].startswith("#") and body[7].startswith("time,")
    assert body[8] == _per_cell_csv_rows(table)


@pytest.mark.parametrize("compiled", [True, False])
def test_csv_rows_without_text_columns_equal_the_per_cell_writer(tmp_path, rng, monkeypatch,
                                                                 compiled):
    # the compiled formatter (a process that has loaded numba) and the Python one
    from mocap2joints.io import _csvformat, tables

    monkeypatch.setattr(tables, "_compiled_rows", lambda: compiled)
    answered = []  # chunks the compiled formatter wrote (not declined)
    fmt_rows = _csvformat.format_rows
    monkeypatch.setattr(_csvformat, "format_rows",
                        lambda *a, **k: answered.append(r := fmt_rows(*a, **k)) or r)
    table = random_table(rng, n=300)
    del table.quality["worst_label"]
    table.angles[:, 4] = np.nan
    table.quality["rms_mm"][:4] = [1e-17, 123456789012.5, -0.0, 0.0]
    table.quality["sd_TR_mm"] = rng.normal(0, 1, 300)
    path = tmp_path / "angles.csv"
    write_angle_table(path, table)
    body = path.read_text().split("\n", 8)
    assert body[8] == _per_cell_csv_rows(table)
    assert (len(answered) > 0 and all(r is not None for r in answered)) == compiled
