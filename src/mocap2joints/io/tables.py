"""Joint-angle tables on disk: CSV, Parquet and OpenSim ``.mot``.

Angles are radians inside mocap2joints and degrees (by default) on disk; the unit of
every column is written in the file:

* ``.csv``: ``#`` comment lines (title, model, marker set, zero-offset note,
  ``# units: {json}`` per column, ``# schema: {json}``, ``# meta: {json}``), then
  ``time``, one column per DoF, then quality columns (``rms_mm``, ``max_mm``,
  ``converged``, ``filled`` first, then any others).  NaN is an empty cell.
* ``.parquet``: the same columns; units, schema and meta as JSON in the schema
  metadata (key ``mocap2joints``) and per-field ``unit`` metadata.  Needs pyarrow.
* ``.mot``: OpenSim motion (``name``, ``version=1``, ``nRows``, ``nColumns``,
  ``inDegrees=yes``, ``endheader``), ``time`` and DoF columns only, always degrees.

Text formats write angles and times with 9 decimals (rounding <= 5e-10 deg, 5e-10 s)
and other floats with 10 significant digits.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.errors import ConfigError, FileFormatError
from mocap2joints.io._common import parse_numeric, read_lines
from mocap2joints.io.atomic import atomic_path
from mocap2joints.io.commentcsv import angle_unit
from mocap2joints.io.files import json_default

__all__ = ["write_angle_table", "read_angle_table", "TABLE_FORMATS"]

TABLE_FORMATS = (".csv", ".parquet", ".mot")
_STANDARD_QUALITY = ("rms_mm", "max_mm", "converged", "filled")
_QUALITY_UNITS = {"rms_mm": "mm", "max_mm": "mm", "converged": "bool", "filled": "count",
                  "iterations": "count", "worst_marker": "index", "at_limit": "count",
                  "rejected": "count", "swapped": "bool", "prior_filled": "count"}
_ANGLE_DECIMALS = 9
_TITLE = "mocap2joints joint-angle table v1"


def _dumps(obj: Any) -> str:
    return json.dumps(obj, default=json_default, allow_nan=True, separators=(", ", ": "))


def _angle_scale(units: str) -> float:
    """Table value per radian; an unknown unit is a :class:`UnitsError`."""
    return 180.0 / math.pi if angle_unit(units) == "deg" else 1.0


def _suffix(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in TABLE_FORMATS:
        raise ConfigError(f"cannot write a joint-angle table as {ext or '(no extension)'!r}: "
                          f"use one of {', '.join(TABLE_FORMATS)} ({path})")
    return ext


def _quality_order(table: JointAngleTable) -> list[str]:
    std = [k for k in _STANDARD_QUALITY if k in table.quality]
    return std + [k for k in table.quality if k not in _STANDARD_QUALITY]


def _quality_unit(name: str, values: np.ndarray) -> str:
    if name in _QUALITY_UNITS:
        return _QUALITY_UNITS[name]
    if values.dtype.kind == "b":
        return "bool"
    for suffix in ("mm", "deg", "rad", "s", "m"):
        if name.endswith("_" + suffix):
            return suffix
    return "-"


def _is_angle_quality(name: str, table: JointAngleTable) -> bool:
    """``sd_<DoF>`` columns (posterior sd) are angles: written in the table's angle unit."""
    return name.startswith("sd_") and name[3:] in table.dof_names


def _schema(table: JointAngleTable, angle_units: str) -> dict[str, Any]:
    quality = {}
    for k in _quality_order(table):
        v = table.quality[k]
        angle = _is_angle_quality(k, table)
        quality[k] = {"dtype": "str" if v.dtype.kind in "US" else v.dtype.name,
                      "unit": angle_units if angle else _quality_unit(k, v),
                      "width": int(np.prod(v.shape[1:])) if v.ndim > 1 else 0,
                      "shape": list(v.shape[1:]), **({"angle": True} if angle else {})}
    return {"dofs": list(table.dof_names), "angle_units": angle_units, "quality": quality}


def _scaled(schema: dict[str, Any]) -> set[str]:
    """Columns converted from rad to the angle unit on disk: DoFs and ``sd_<DoF>``."""
    return set(schema["dofs"]) | {k for k, s in schema["quality"].items() if s.get("angle")}


def _columns(table: JointAngleTable, schema: dict[str, Any]) -> list[tuple[str, np.ndarray, str]]:
    """(name, column values (T,), unit) for every column on disk, angles still in rad."""
    cols = [("time", table.time, "s")]
    cols += [(d, table.angles[:, j], schema["angle_units"])
             for j, d in enumerate(table.dof_names)]
    for k, spec in schema["quality"].items():
        v = table.quality[k]
        if spec["width"]:
            flat = v.reshape(v.shape[0], -1)
            cols += [(f"{k}[{j}]", flat[:, j], spec["unit"]) for j in range(flat.shape[1])]
        else:
            cols.append((k, v, spec["unit"]))
    return cols


def write_angle_table(path: str | Path, table: JointAngleTable, /, *, units: str = "deg") -> None:
    """Write a joint-angle table (atomically); the format follows the extension.

    Parameters
    ----------
    path : str or Path
        ``.csv``, ``.parquet`` or ``.mot``.
    table : JointAngleTable
        Angles [rad] (T, n_dof), times [s], per-frame quality.
    units : {"deg", "rad"}
        Angle unit on disk (``.mot`` is always degrees).

    Raises
    ------
    ConfigError
        Unsupported extension, ``units="rad"`` for ``.mot``, or pyarrow missing for
        ``.parquet``.
    """
    path = Path(path)
    ext = _suffix(path)
    scale = _angle_scale(units)
    angle_units = "deg" if scale != 1.0 else "rad"
    if ext == ".mot":
        if angle_units != "deg":
            raise ConfigError(f"{path}: OpenSim .mot tables are written in degrees "
                              "(inDegrees=yes); use units='deg' or a .csv/.parquet file")
        _write_mot(path, table)
        return
    schema = _schema(table, angle_units)
    cols = _columns(table, schema)
    if ext == ".parquet":
        _write_parquet(path, table, schema, cols, scale)
    else:
        _write_csv(path, table, schema, cols, scale)


def _meta_lines(table: JointAngleTable, angle_units: str) -> list[str]:
    m = table.meta
    zero = m.get("zero", "not recorded (angles relative to the model's zero pose unless "
                 "the model was calibrated)")
    model = m.get("model") or m.get("model_digest") or "unknown"
    markerset = m.get("markerset") or (" ".join(map(str, m["marker_names"]))
                                       if m.get("marker_names") else "unknown")
    return [
        f"# {_TITLE}; angles in {angle_units} (radians inside mocap2joints); the units of "
        "every column are on the '# units:' line",
        f"# model: {model}",
        f"# markerset: {markerset}",
        f"# zero: {zero if isinstance(zero, str) else _dumps(zero)}",
    ]


#: Rows converted at a time by the Parquet (one row group each) and .mot writers
#: (bounded temporaries).
WRITE_ROWS = 1 << 16
#: Rows formatted at a time by the CSV writer: its temporaries are Python floats and
#: text (~1 KB per row at 30 columns), so fewer rows than a Parquet row group.
CSV_ROWS = 1 << 14


def _csv_quote(text: str) -> str:
    """A cell as :mod:`csv` writes it (QUOTE_MINIMAL, ``"`` doubled)."""
    if any(c in text for c in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _csv_column(values: np.ndarray, dtype: str, fmt: str) -> tuple[str, list]:
    """(printf conversion, Python values) of one column chunk for :func:`_csv_rows`.

    Float columns without NaN are formatted by the row's format string itself (one C
    call per row); a float column with NaN cells is formatted here (NaN: empty cell).
    """
    if dtype == "str":
        return "%s", [_csv_quote(str(x)) for x in values]
    if dtype == "bool":
        return "%s", ["True" if x else "False" for x in np.asarray(values).tolist()]
    if dtype.startswith(("i", "u")):
        return "%d", np.asarray(values).astype(np.int64).tolist()
    arr = np.asarray(values, dtype=float)
    if np.isnan(arr).any():
        return "%s", ["" if x != x else fmt % x for x in arr.tolist()]
    return fmt, arr.tolist()


def _csv_rows(columns: list[tuple[str, list]]) -> str:
    """Text of the rows (each line ends with a newline), one format string per row."""
    fmt = ",".join(conv for conv, _ in columns) + "\n"
    return "".join([fmt % row for row in zip(*(vals for _, vals in columns), strict=True)])


def _compiled_rows() -> bool:
    """Whether rows go through the compiled formatter (:mod:`._csvformat`).

    Only in a process that has loaded numba already (a command that ran the IK): a
    table written without it does not pay numba's import and set-up (~0.5 s) for the
    ~4 us per row of 26 cells that the compiled formatter saves.
    """
    return "numba" in sys.modules


def _csv_chunk(chunk: list[tuple[np.ndarray, str, str]]) -> str:
    """Text of the rows of one chunk of columns, each (values, dtype, float format).

    The compiled formatter where it answers (no text column, every float in its exact
    range), else one ``%`` format per row; both give the same bytes.
    """
    if _compiled_rows() and all(dtype != "str" and fmt in ("%.9f", "%.10g")
                                for _, dtype, fmt in chunk):
        from mocap2joints.io import _csvformat as cf

        cols = []
        for values, dtype, fmt in chunk:
            if dtype == "bool":
                cols.append((cf.BOOL, np.asarray(values).astype(bool)))
            elif dtype.startswith(("i", "u")):
                cols.append((cf.INT, np.asarray(values).astype(np.int64)))
            else:
                cols.append((cf.FIXED9 if fmt == "%.9f" else cf.SIG10,
                             np.asarray(values, dtype=float)))
        text = cf.format_rows(cols)
        if text is not None:
            return text
    return _csv_rows([_csv_column(v, dtype, fmt) for v, dtype, fmt in chunk])


def _write_csv(path, table, schema, cols, scale) -> None:
    """The CSV text: comment lines, header (:mod:`csv`), rows formatted a chunk at a time.

    Cells are what :mod:`csv` writes for the ``%`` formatting of every value (angles and
    times ``%.9f``, other floats ``%.10g``, NaN empty, bools ``True``/``False``), so the
    bytes are those of a per-cell writer, for any set of quality columns.
    """
    units = {name: unit for name, _, unit in cols}
    dtypes = _col_dtypes(schema, cols)
    lines = _meta_lines(table, schema["angle_units"]) + [
        f"# units: {_dumps(units)}",
        f"# schema: {_dumps(schema)}",
        f"# meta: {_dumps(table.meta)}",
    ]
    dofs = set(schema["dofs"])
    fmts = [f"%.{_ANGLE_DECIMALS}f" if name in dofs else "%.9f" if name == "time" else "%.10g"
            for name, _, _ in cols]
    dofs = _scaled(schema)
    with atomic_path(path) as tmp, tmp.open("w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([name for name, _, _ in cols])
        for s in range(0, table.n_frames, CSV_ROWS):
            chunk = []
            for (name, values, _), fmt in zip(cols, fmts, strict=True):
                v = values[s:s + CSV_ROWS]
                chunk.append((v * scale if name in dofs else v, dtypes[name], fmt))
            fh.write(_csv_chunk(chunk))


def _col_dtypes(schema, cols) -> dict[str, str]:
    out = {"time": "float64", **{d: "float64" for d in schema["dofs"]}}
    for name, _, _ in cols:
        base = name.split("[", 1)[0]
        if base in schema["quality"] and name not in out:
            out[name] = schema["quality"][base]["dtype"]
    return out


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ConfigError("Parquet tables need pyarrow: pip install mocap2joints[parquet] "
                          "(or use a .csv table)") from None
    return pa, pq


def _write_parquet(path, table, schema, cols, scale) -> None:
    """Row groups of :data:`WRITE_ROWS` rows, each built from the numpy columns."""
    pa, pq = _pyarrow()
    dofs = _scaled(schema)
    dtypes = _col_dtypes(schema, cols)

    def arrays(s: int, e: int) -> list:
        out = []
        for name, values, _ in cols:
            v = values[s:e]
            if dtypes[name] == "str":
                out.append(pa.array([str(x) for x in v], type=pa.string()))
            else:
                out.append(pa.array(np.ascontiguousarray(v * scale if name in dofs else v)))
        return out

    first = arrays(0, min(table.n_frames, WRITE_ROWS))
    fields = [pa.field(name, arr.type, metadata={"unit": unit})
              for (name, _, unit), arr in zip(cols, first, strict=True)]
    meta = {"units": {n: u for n, _, u in cols}, "schema": schema, "meta": table.meta,
            "title": _TITLE}
    pa_schema = pa.schema(fields, metadata={"mocap2joints": _dumps(meta)})
    with atomic_path(path, suffix=".parquet") as tmp:
        # no dictionary pages for float columns (unique values: trying costs 8x the write)
        dict_cols = [f.name for f in fields if not pa.types.is_floating(f.type)]
        with pq.ParquetWriter(str(tmp), pa_schema, use_dictionary=dict_cols) as writer:
            for s in range(0, table.n_frames, WRITE_ROWS):
                group = first if s == 0 else arrays(s, min(table.n_frames, s + WRITE_ROWS))
                first = []  # drop this reference: a row group is freed once written
                writer.write_table(pa.Table.from_arrays(group, schema=pa_schema))
                del group


def _write_mot(path: Path, table: JointAngleTable) -> None:
    n_rows, n_cols = table.n_frames, 1 + len(table.dof_names)
    head = [path.stem, "version=1", f"nRows={n_rows}", f"nColumns={n_cols}", "inDegrees=yes",
            "endheader", "\t".join(("time",) + table.dof_names)]
    with atomic_path(path) as tmp, tmp.open("w", encoding="utf-8") as fh:
        fh.write("\n".join(head) + "\n")
        for s in range(0, n_rows, WRITE_ROWS):
            fh.write(_mot_rows(table.time[s:s + WRITE_ROWS],
                               np.rad2deg(table.angles[s:s + WRITE_ROWS])))


def _mot_rows(time: np.ndarray, deg: np.ndarray) -> str:
    """Tab-separated rows of times [s] (n,) and angles [deg] (n, n_dof), ``%.9f``, NaN ``nan``.

    The compiled formatter where it answers, else ``np.char.mod``; the same bytes.
    """
    fmt = f"%.{_ANGLE_DECIMALS}f"
    if _compiled_rows() and fmt == "%.9f":
        from mocap2joints.io import _csvformat as cf

        cols = [(cf.FIXED9, np.asarray(time, dtype=float))]
        cols += [(cf.FIXED9, np.asarray(deg[:, j], dtype=float)) for j in range(deg.shape[1])]
        text = cf.format_rows(cols, sep="\t", nan="nan")
        if text is not None:
            return text
    t = np.char.mod("%.9f", time)
    a = np.char.mod(fmt, deg)  # NaN -> "nan"
    return "".join("\t".join([t[i], *a[i]]) + "\n" for i in range(len(t)))


# --------------------------------------------------------------------------- reading
def read_angle_table(path: str | Path, /) -> JointAngleTable:
    """Read a table written by :func:`write_angle_table` (angles back in radians).

    Raises
    ------
    FileFormatError
        Naming file, line and column of a malformed cell, or a missing header.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in TABLE_FORMATS:
        raise ConfigError(f"cannot read a joint-angle table from {ext or '(no extension)'!r}: "
                          f"use one of {', '.join(TABLE_FORMATS)} ({path})")
    if not path.is_file():
        raise FileFormatError("cannot read file: no such file", path=path)
    if ext == ".mot":
        return _read_mot(path)
    if ext == ".parquet":
        return _read_parquet(path)
    return _read_csv(path)


def _assemble(path, columns: dict[str, np.ndarray], schema: dict, meta: dict) -> JointAngleTable:
    try:
        dofs = [str(d) for d in schema["dofs"]]
        scale = _angle_scale(schema["angle_units"])
        angles = np.column_stack([np.asarray(columns[d], dtype=float) for d in dofs]) / scale
        time = np.asarray(columns["time"], dtype=float)
        quality = {}
        for k, spec in schema.get("quality", {}).items():
            if spec["width"]:
                parts = [columns[f"{k}[{j}]"] for j in range(spec["width"])]
                v = np.column_stack(parts).reshape((len(time), *spec["shape"]))
            else:
                v = columns[k]
            quality[k] = np.asarray(v, dtype=str if spec["dtype"] == "str" else spec["dtype"])
            if spec.get("angle"):
                quality[k] = quality[k] / scale
    except KeyError as exc:
        raise FileFormatError(f"column or schema entry {exc.args[0]!r} is missing", path=path
                              ) from None
    except (ConfigError, TypeError, ValueError) as exc:
        raise FileFormatError(f"inconsistent table schema ({exc})", path=path) from None
    if angles.ndim != 2:
        angles = angles.reshape(len(time), len(dofs))
    return JointAngleTable(angles=angles, dof_names=tuple(dofs), time=time, quality=quality,
                           meta=meta)


def _read_csv(path: Path) -> JointAngleTable:
    lines = read_lines(path)
    heads: dict[str, tuple[str, int]] = {}
    i = 0
    while i < len(lines) and lines[i].startswith("#"):
        key, sep, value = lines[i][1:].partition(":")
        if sep:
            heads[key.strip()] = (value.strip(), i + 1)
        i += 1
    for key in ("schema", "meta"):
        if key not in heads:
            raise FileFormatError(f"not a mocap2joints angle table: no '# {key}:' header line",
                                  path=path, line=i + 1)
    parsed = {}
    for key in ("schema", "meta"):
        text, line = heads[key]
        try:
            parsed[key] = json.loads(text)
        except json.JSONDecodeError as exc:
            raise FileFormatError(f"'# {key}:' line is not valid JSON ({exc.msg})", path=path,
                                  line=line, column=exc.colno + len(key) + 4) from None
    schema, meta = parsed["schema"], parsed["meta"]
    if i >= len(lines):
        raise FileFormatError("no column header row", path=path, line=i + 1)
    reader = csv.reader(lines[i:])
    header = next(reader)
    rows = [(i + 2 + k, r) for k, r in enumerate(reader)]
    rows = [(ln, r) for ln, r in rows if any(c.strip() for c in r)]
    dtypes = {"time": "float64", **{d: "float64" for d in schema.get("dofs", [])}}
    for k, spec in schema.get("quality", {}).items():
        names = [f"{k}[{j}]" for j in range(spec["width"])] if spec["width"] else [k]
        dtypes.update(dict.fromkeys(names, spec["dtype"]))
    numeric = [j for j, h in enumerate(header) if dtypes.get(h, "str") not in ("str", "bool")]
    columns: dict[str, np.ndarray] = {}
    data = parse_numeric(rows, n_fields=len(header), path=path, names=header,
                         usecols=numeric, required=frozenset({0}))
    for k, j in enumerate(numeric):
        columns[header[j]] = data[:, k]
    for j, h in enumerate(header):
        if j in numeric:
            continue
        vals = [r[j] for _, r in rows]
        if dtypes.get(h) == "bool":
            bad = [(ln, v) for (ln, _), v in zip(rows, vals, strict=True)
                   if v not in ("True", "False", "1", "0", "true", "false")]
            if bad:
                raise FileFormatError(f"not a boolean: {bad[0][1]!r} ({h})", path=path,
                                      line=bad[0][0], column=j + 1)
            columns[h] = np.array([v in ("True", "1", "true") for v in vals])
        else:
            columns[h] = np.array(vals, dtype=str)
    return _assemble(path, columns, schema, meta)


def _read_parquet(path: Path) -> JointAngleTable:
    pa, pq = _pyarrow()
    try:
        tab = pq.read_table(str(path))
    except (OSError, pa.ArrowException) as exc:
        raise FileFormatError(f"not a readable Parquet file ({exc})", path=path) from None
    raw = (tab.schema.metadata or {}).get(b"mocap2joints")
    if raw is None:
        raise FileFormatError("not a mocap2joints angle table: no 'mocap2joints' schema "
                              "metadata", path=path)
    info = json.loads(raw)
    columns = {name: tab.column(name).to_numpy(zero_copy_only=False)
               for name in tab.column_names}
    return _assemble(path, columns, info["schema"], info.get("meta", {}))


def _read_mot(path: Path) -> JointAngleTable:
    lines = read_lines(path)
    try:
        end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    except StopIteration:
        raise FileFormatError("not an OpenSim .mot file: no 'endheader' line", path=path
                              ) from None
    header = {}
    for ln in lines[1:end]:
        k, sep, v = ln.partition("=")
        if sep:
            header[k.strip()] = v.strip()
    in_deg = header.get("inDegrees", "no").lower() == "yes"
    if end + 1 >= len(lines):
        raise FileFormatError("no column header after endheader", path=path, line=end + 2)
    names = lines[end + 1].split("\t")
    names = [n.strip() for n in names if n.strip()]
    if not names or names[0].lower() != "time":
        raise FileFormatError("first column must be 'time'", path=path, line=end + 2, column=1)
    rows = [(k + 1, lines[k].split()) for k in range(end + 2, len(lines)) if lines[k].strip()]
    data = parse_numeric(rows, n_fields=len(names), path=path, names=names,
                         required=frozenset({0}))
    if "nRows" in header and header["nRows"].isdigit() and int(header["nRows"]) != len(rows):
        raise FileFormatError(f"nRows says {header['nRows']} but the file holds {len(rows)} "
                              "rows (truncated file?)", path=path)
    schema: dict[str, Any] = {"dofs": names[1:], "angle_units": "deg" if in_deg else "rad",
                              "quality": {}}
    columns = {n: data[:, j] for j, n in enumerate(names)}
    return _assemble(path, columns, schema, {"source": str(path), "name": lines[0].strip()})
