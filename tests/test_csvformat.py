"""The compiled row formatter (io._csvformat) and the table writers that use it.

Oracle: Python's own ``'%.9f' % x`` / ``'%.10g' % x`` (correctly rounded, ties to
even on the exact binary value) on seeded random values of every kind that is hard to
get right: half-way points and their neighbours, exact binary ties, carries into the
next digit, every decade of the range, arbitrary bit patterns; and whole tables
written with the compiled formatter against the Python one (the same bytes).
"""

import numpy as np
import pytest

from mocap2joints.angles import JointAngleTable
from mocap2joints.io import _csvformat as cf
from mocap2joints.io import tables
from mocap2joints.io.tables import write_angle_table

FORMATS = [(cf.FIXED9, "%.9f"), (cf.SIG10, "%.10g")]


def _cell(fmt, x, nan=""):
    return nan if x != x else fmt % x


def _python(fmt, values, nan=""):
    return "".join(_cell(fmt, x, nan) + "\n" for x in values.tolist())


def _neighbours(x, k=2):
    out, up, down = [x], x, x
    for _ in range(k):
        up, down = np.nextafter(up, np.inf), np.nextafter(down, -np.inf)
        out += [up, down]
    return np.concatenate(out)


def _hard_values(rng, n):
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    k = rng.integers(-10**12, 10**12, n)
    ties9 = (rng.integers(-2**40, 2**40, n) * 2 + 1) / 1024.0  # 10 decimals ending in 5
    # r / 2**d with r odd and r * 5**d of 11 digits: exact %.10g ties
    d = rng.integers(1, 16, n)
    lo, hi = -(-10**10 // 5**d), 10**11 // 5**d
    ties10 = (rng.integers(lo, hi) | 1) / 2.0**d
    x10 = rng.integers(-18, 19, n)
    half10 = sign * (rng.integers(10**9, 10**10, n) + 0.5) * 10.0 ** (x10 - 9)
    return {
        "uniform": rng.uniform(-1e3, 1e3, n),
        "log-uniform": sign * 10.0 ** rng.uniform(-18, 18.9, n),
        "k/1e9 + 0.5e-9": _neighbours(k / 1e9 + 0.5e-9),
        "exact %.9f ties": _neighbours(ties9),
        "exact %.10g ties": _neighbours(np.concatenate([ties10, -ties10])),
        "10-digit half-way": _neighbours(half10),
        "integers": rng.integers(-2**53, 2**53, n).astype(float),
        "11-digit integers ending in 5": (rng.integers(10**9, 10**10, n) * 10 + 5).astype(float),
        "large": sign * np.floor(10.0 ** rng.uniform(10, 18.9, n)),
        "carries": _neighbours(np.array([9999999999.5, 999999999.95, 0.99999999995, 0.9999999995,
                                         9.9999999995e-5, 99999.9999999995, 9.9999999995e17,
                                         0.0009999999995, 1e-4, 1e10, 1e-5, 1.0, 0.5, 2.5])),
        "bits": rng.integers(0, 2**63, n, dtype=np.int64).view(np.float64) * sign,
    }


def _in_range(code, v):
    a = np.abs(v)
    ok = np.isnan(a) | np.isinf(a) | (a < 2.0**63)
    return ok & ((a == 0) | (a >= 1e-18) | ~np.isfinite(a)) if code == cf.SIG10 else ok


@pytest.mark.parametrize(("code", "fmt"), FORMATS)
def test_floats_equal_python_percent_formatting(code, fmt):
    rng = np.random.default_rng(2024)
    for kind, values in _hard_values(rng, 4000).items():
        v = values[_in_range(code, values)]
        assert cf.format_rows([(code, v)]) == _python(fmt, v), kind


@pytest.mark.parametrize(("code", "fmt"), FORMATS)
@pytest.mark.parametrize("x", [
    0.0, -0.0, np.inf, -np.inf, 5e-10, -5e-10, 4.9999999999999999e-10, 1 / 1024, 3 / 1024,
    -1 / 1024, 0.5, 1.5, 2.5, 9999999999.5, 12345678905.0, 12345678915.0, 1234567890.5,
    123456789.25, 0.1, 1e-4, 9.9999999995e-5, 1e-5, 1e15, 1e18, 2.0**63 - 1024, 1e-18 * 1.0001,
    0.000123456789, 123456.789, 1e10 - 0.5, 1e9, 12.0,
])
def test_edge_cases_equal_python(code, fmt, x):
    assert cf.format_rows([(code, np.array([x]))]) == fmt % x + "\n"


@pytest.mark.parametrize(("code", "x"), [
    (cf.FIXED9, 2.0**63), (cf.FIXED9, -1e300), (cf.SIG10, 2.0**63), (cf.SIG10, 1e300),
    (cf.SIG10, 1e-19), (cf.SIG10, -5e-324), (cf.SIG10, 1e-300),
])
def test_values_off_the_exact_range_decline_the_block(code, x):
    assert cf.format_rows([(code, np.array([1.0, x, 2.0]))]) is None


def test_tiny_values_are_exact_in_fixed_notation():
    tiny = np.array([5e-324, -1e-300, 1e-19, 4e-10, -6e-10])
    assert cf.format_rows([(cf.FIXED9, tiny)]) == _python("%.9f", tiny)


def test_rows_of_mixed_columns():
    ints = np.array([0, -1, 7, -2**63, 2**63 - 1])
    flags = np.array([True, False, True, True, False])
    f = np.array([np.nan, -0.0, 1.25, np.inf, 3e-7])
    got = cf.format_rows([(cf.INT, ints), (cf.FIXED9, f), (cf.BOOL, flags), (cf.SIG10, f)])
    want = "".join(f"{i:d},{_cell('%.9f', x)},{b},{_cell('%.10g', x)}\n"
                   for i, b, x in zip(ints.tolist(), flags.tolist(), f.tolist(), strict=True))
    assert got == want
    tab = cf.format_rows([(cf.FIXED9, f), (cf.FIXED9, -f)], sep="\t", nan="nan")
    assert tab == "".join(f"{_cell('%.9f', x, 'nan')}\t{_cell('%.9f', -x, 'nan')}\n"
                          for x in f.tolist())
    assert cf.format_rows([(cf.SIG10, np.empty(0))]) == ""


# --------------------------------------------------------------- the table writers
def _table(rng, n):
    ang = rng.normal(0, 2, (n, 3))
    ang[rng.random(ang.shape) < 0.05] = np.nan
    ang[:5, 0] = np.deg2rad(rng.integers(-10**9, 10**9, 5) / 1e9 + 0.5e-9)  # half-way degrees
    q = {"rms_mm": rng.gamma(2.0, 0.5, n), "max_mm": rng.gamma(2.0, 1.0, n) * 1e6,
         "converged": rng.random(n) > 0.1, "filled": rng.integers(0, 4, n).astype(np.int32),
         "worst_marker": rng.integers(-1, 19, n), "at_limit": rng.integers(0, 9, n).astype(np.uint8),
         "sd_a": np.where(rng.random(n) < 0.2, np.nan, rng.normal(0, 1e-3, n)),
         "pose_m": rng.normal(size=(n, 2, 2)).astype(np.float32)}
    q["rms_mm"][:4] = [0.0, -0.0, np.inf, 1e-12]
    return JointAngleTable(ang, ("a", "b", "c"), np.arange(n) / 480.0 + 3.0, q, {"source": "x"})


@pytest.mark.parametrize(("ext", "units"), [(".csv", "deg"), (".csv", "rad"), (".mot", "deg")])
def test_compiled_and_python_writers_give_the_same_bytes(tmp_path, rng, monkeypatch, ext, units):
    tab = _table(rng, 1000)
    tab.quality["max_mm"][700] = 1e300  # declines its chunk: Python and compiled chunks mixed
    calls = []
    real = cf.format_rows
    monkeypatch.setattr(cf, "format_rows", lambda *a, **k: calls.append(r := real(*a, **k)) or r)
    monkeypatch.setattr(tables, "CSV_ROWS", 256)
    monkeypatch.setattr(tables, "WRITE_ROWS", 256)
    (tmp_path / "c").mkdir()
    (tmp_path / "p").mkdir()
    monkeypatch.setattr(tables, "_compiled_rows", lambda: True)
    write_angle_table(tmp_path / "c" / f"t{ext}", tab, units=units)
    monkeypatch.setattr(tables, "_compiled_rows", lambda: False)
    n_calls = len(calls)
    write_angle_table(tmp_path / "p" / f"t{ext}", tab, units=units)
    assert len(calls) == n_calls == 4
    assert sum(c is None for c in calls) == (1 if ext == ".csv" else 0)
    assert (tmp_path / "c" / f"t{ext}").read_bytes() == (tmp_path / "p" / f"t{ext}").read_bytes()


def test_a_text_column_keeps_the_python_formatter(tmp_path, rng, monkeypatch):
    tab = _table(rng, 50)
    tab.quality["label"] = np.array(['a,"b"'] * 50)
    monkeypatch.setattr(cf, "format_rows", lambda *a, **k: pytest.fail("compiled path used"))
    monkeypatch.setattr(tables, "_compiled_rows", lambda: True)
    write_angle_table(tmp_path / "t.csv", tab)
    assert '"a,""b"""' in (tmp_path / "t.csv").read_text()
