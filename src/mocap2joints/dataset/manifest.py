"""A dataset on disk: a folder of recordings described by one manifest.

Manifest
--------
The dataset folder holds ``manifest.csv`` (or ``manifest.yaml``), one row per
trial::

    subject,trial,file,role,object,glove,markerset,model,units,window,side
    s01,s01_ref,s01/ref.c3d,reference,,,,,,
    s01,s01_rom,s01/rom.c3d,rom,,,,,,
    s01,s01_g01,s01/mug_1.c3d,grasp,mug,,,,,
    s01,s01_v01,s01/val_1.c3d,validation,ball,s01/val_1_glove.csv,,,,
    s02,s02_ref,s02/ref.trc,reference,,,markers/tipmid.yaml,models/s02.urdf,,
    s03,s03_ref,s03/mug_1.csv,reference,,,,,mm,0:1.5
    s03,s03_g01,s03/mug_1.csv,grasp,mug,,,,mm,
    s04,s04_ref,s04/ref.c3d,reference,,,,,,,left
    ...

Columns (header names are case-sensitive; blank lines and lines starting with ``#``
are ignored):

``subject`` (required)
    Subject id.  Every subject needs exactly one ``reference`` trial, on which its
    model is calibrated (with its ``rom`` trials, if any).
``trial`` (required)
    Trial id, unique over the dataset; it names the output files
    (``OUT/trials/<trial>.csv``), so only letters, digits, ``.``, ``_`` and ``-``.
``file`` (required)
    Marker recording (C3D, TRC, Qualisys TSV or wide CSV), relative to the dataset
    folder (an absolute path is used as is).
``role`` (required)
    ``reference`` (the hand at rest: the calibration pose, whose angles are the zero
    of the outputs), ``rom`` (a range-of-motion trial, used with the reference for
    calibration; converted like a reference, never a posture), ``grasp`` (a static
    grasp hold: its posture goes into ``postures.csv``, the input of the prior) or
    ``validation`` (a hold whose posture is ground truth for a glove:
    ``validation_postures.csv``).
``object`` (optional)
    Name of the grasped (or imagined) object; free text, copied to the posture tables.
``glove`` (optional)
    Glove readings recorded during the trial (same folder rules as ``file``); used
    for ``validation`` trials and ignored for the others.
``markerset``, ``model`` (optional)
    Marker-set YAML and hand URDF of the subject (default: the bundled 19-marker set
    and 15-DoF hand).  They are per subject: a blank cell takes the subject's value
    given on another row; two different values for one subject are an error.
``units`` (optional)
    Length unit of the trial's recording (``m``, ``cm``, ``mm``, ``um``, ``in``; see
    :data:`~mocap2joints.conventions.LENGTH_UNITS`), for files that do not state
    theirs (e.g. a wide CSV without ``# units:``); when given it overrides the
    file's, like ``--input-units``.  Blank = the file's units (or ``batch
    --input-units``).  Per trial: a reference trial's cell applies to the
    calibration read.
``window`` (optional, reference rows only)
    ``START:END`` [s]: the still window of the reference trial (default: its stillest
    1 s).  A dataset without a separate static trial lets a reference row point at a
    trial that begins with the hand at rest (the same file as that trial's own row)
    and gives its opening window, e.g. ``0:1``.
``side`` (optional)
    ``right`` (default) or ``left``: the subject's hand.  A left hand is calibrated
    and converted as its mirror image, with the right hand's DoF names and signs (as
    ``calibrate --side left``).  Per subject, like ``markerset``: a blank cell takes
    the subject's value given on another row; two different values are an error.

``manifest.yaml`` holds the same fields as a list of mappings (or a mapping with
a ``trials:`` list)::

    - {subject: s01, trial: s01_ref, file: s01/ref.c3d, role: reference}
    - {subject: s01, trial: s01_g01, file: s01/mug_1.c3d, role: grasp, object: mug}

:func:`load_dataset` checks everything up front (unknown or missing columns, empty
required cells, missing files, duplicate trial ids, unknown roles and length units,
subjects without a reference trial or with two, unknown sides, conflicting marker
sets / models / sides)
and reports every problem at once in one :class:`~mocap2joints.errors.DatasetError`,
each naming its manifest line.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mocap2joints.calibration.trials import parse_window
from mocap2joints.conventions import LENGTH_UNITS, length_scale
from mocap2joints.errors import ConfigError, DatasetError
from mocap2joints.io.safeyaml import load_yaml

__all__ = ["ROLES", "COLUMNS", "TrialSpec", "SubjectSpec", "Dataset", "load_dataset", "find_manifest"]

#: Trial roles.
ROLES: tuple[str, ...] = ("reference", "grasp", "validation", "rom")
#: Manifest columns (the first four are required).
COLUMNS: tuple[str, ...] = ("subject", "trial", "file", "role", "object", "glove", "markerset",
                            "model", "units", "window", "side")
_REQUIRED = COLUMNS[:4]
_PATH_COLUMNS = ("file", "glove", "markerset", "model")
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
MANIFEST_NAMES = ("manifest.csv", "manifest.yaml", "manifest.yml")
#: Values of the ``side`` column (blank = ``right``).
SIDES: tuple[str, ...] = ("right", "left")


@dataclass(frozen=True)
class TrialSpec:
    """One manifest row, validated.

    Attributes
    ----------
    subject, trial, role : str
        Ids and role (one of :data:`ROLES`).
    file : Path
        Marker recording (absolute).
    object : str or None
        Grasped object.
    glove : Path or None
        Glove readings (absolute), ``None`` when not given.
    markerset, model : Path or None
        The subject's marker set and URDF (absolute), ``None`` = bundled default.
    line : int
        Line of the row in the manifest (1-based).
    units : str or None
        Length unit of the recording (a key of
        :data:`~mocap2joints.conventions.LENGTH_UNITS` or an alias), ``None`` = the
        file's.
    window : (float, float) or None
        Reference rows: the still window ``(start, end)`` [s]; ``None`` = the stillest.
    side : {"right", "left"} or None
        The subject's hand side as given on this row (``None`` = blank; after
        :func:`load_dataset`, the subject's side, default ``right``).
    """

    subject: str
    trial: str
    file: Path
    role: str
    object: str | None = None
    glove: Path | None = None
    markerset: Path | None = None
    model: Path | None = None
    line: int = 0
    units: str | None = None
    window: tuple[float, float] | None = None
    side: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain, picklable, JSON-ready dict (paths as strings)."""
        return {
            "subject": self.subject, "trial": self.trial, "file": str(self.file),
            "role": self.role, "object": self.object,
            "glove": None if self.glove is None else str(self.glove),
            "markerset": None if self.markerset is None else str(self.markerset),
            "model": None if self.model is None else str(self.model), "line": self.line,
            "units": self.units, "window": None if self.window is None else list(self.window),
            "side": self.side,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrialSpec:
        """Inverse of :meth:`to_dict`."""
        def p(key):
            return None if d.get(key) is None else Path(d[key])

        w = d.get("window")
        return cls(d["subject"], d["trial"], Path(d["file"]), d["role"], d.get("object"),
                   p("glove"), p("markerset"), p("model"), int(d.get("line", 0)),
                   d.get("units") or None, None if w is None else (float(w[0]), float(w[1])),
                   d.get("side") or None)


@dataclass(frozen=True)
class SubjectSpec:
    """A subject: its reference trial, ROM trials, (optional) marker set and URDF, and side."""

    name: str
    reference: TrialSpec
    markerset: Path | None = None
    model: Path | None = None
    rom: tuple[TrialSpec, ...] = ()
    side: str = "right"


@dataclass(frozen=True)
class Dataset:
    """A validated dataset.

    Attributes
    ----------
    root : Path
        The dataset folder.
    manifest : Path
        The manifest file.
    trials : tuple of TrialSpec
        Every trial, in manifest order.
    subjects : tuple of SubjectSpec
        Every subject, in order of first appearance.
    """

    root: Path
    manifest: Path
    trials: tuple[TrialSpec, ...]
    subjects: tuple[SubjectSpec, ...]

    def subject(self, name: str) -> SubjectSpec:
        """The subject called ``name``."""
        for s in self.subjects:
            if s.name == name:
                return s
        raise DatasetError(f"{self.manifest}: no subject {name!r} "
                           f"(have: {', '.join(s.name for s in self.subjects)})")

    def trials_of(self, role: str) -> tuple[TrialSpec, ...]:
        """Trials with the given role, manifest order."""
        return tuple(t for t in self.trials if t.role == role)


def find_manifest(root: str | Path) -> Path:
    """The manifest file of a dataset folder (exactly one of :data:`MANIFEST_NAMES`)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset folder {root} does not exist")
    found = [root / name for name in MANIFEST_NAMES if (root / name).is_file()]
    if len(found) > 1:
        raise DatasetError(f"{root}: several manifests ({', '.join(p.name for p in found)}); "
                           "which one describes the dataset is ambiguous: keep one")
    if found:
        return found[0]
    raise DatasetError(f"{root}: no manifest.csv or manifest.yaml (see `mocap2joints batch --help` "
                       "and the mocap2joints.dataset.manifest docs for the format)")


def load_dataset(root: str | Path) -> Dataset:
    """Read and validate a dataset folder.

    Parameters
    ----------
    root : path
        Folder holding ``manifest.csv`` or ``manifest.yaml`` (format: module docstring).

    Returns
    -------
    Dataset

    Raises
    ------
    DatasetError
        Listing every problem found (``problems`` attribute), one per line, each
        starting with its manifest line number.
    """
    root = Path(root).resolve()
    manifest = find_manifest(root)
    problems: list[str] = []
    if manifest.suffix == ".csv":
        columns, rows = _read_csv(manifest, problems)
    else:
        columns, rows = _read_yaml(manifest, problems)
    unknown = [c for c in columns if c not in COLUMNS]
    if unknown:
        problems.append(f"line {min(columns[c] for c in unknown)}: unknown column(s) "
                        f"{', '.join(unknown)} (valid: {', '.join(COLUMNS)})")
    missing_cols = [c for c in _REQUIRED if c not in columns]
    if missing_cols and rows:
        problems.append(f"line {min(columns.values(), default=1)}: missing required column(s) "
                        f"{', '.join(missing_cols)}")
    if not rows and not problems:
        problems.append("the manifest lists no trials")

    parsed = list(_rows_to_trials(rows, root, problems, check_required=not missing_cols))
    trials = [t for t, ok in parsed if ok]
    # reference / consistency checks look at every row naming a subject, valid or not
    subjects = _subjects([t for t, _ in parsed if t.subject], problems)
    if problems:
        problems.sort(key=_line_of)
        raise _error(manifest, problems)
    by_name = {s.name: s for s in subjects}
    trials = [replace(t, markerset=by_name[t.subject].markerset, model=by_name[t.subject].model,
                      side=by_name[t.subject].side) for t in trials]
    valid = {t.trial: t for t in trials}
    subjects = [replace(s, reference=valid.get(s.reference.trial, s.reference),
                        rom=tuple(valid.get(r.trial, r) for r in s.rom)) for s in subjects]
    return Dataset(root, manifest, tuple(trials), tuple(subjects))


def _line_of(problem: str) -> int:
    m = re.match(r"line (\d+)", problem)
    return int(m.group(1)) if m else 0


# ------------------------------------------------------------------ parsing
def _read_csv(path: Path, problems: list[str]) -> tuple[dict[str, int], list[tuple[int, dict]]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"cannot read manifest {path}: {exc}") from None
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        return {}, []
    header_line, header = lines[0]
    columns = [c.strip() for c in next(csv.reader([header]))]
    dup = sorted({c for c in columns if columns.count(c) > 1})
    if dup:
        problems.append(f"line {header_line}: duplicate column(s) {', '.join(dup)}")
    rows = []
    for lineno, ln in lines[1:]:
        cells = [c.strip() for c in next(csv.reader([ln]))]
        if len(cells) > len(columns) and any(cells[len(columns):]):
            problems.append(f"line {lineno}: {len(cells)} fields, the header has {len(columns)}")
        cells += [""] * (len(columns) - len(cells))
        rows.append((lineno, dict(zip(columns, cells, strict=False))))
    return {c: header_line for c in columns}, rows


def _read_yaml(path: Path, problems: list[str]) -> tuple[dict[str, int], list[tuple[int, dict]]]:
    data, node = load_yaml(path, error=DatasetError, what="manifest", with_node=True)
    if isinstance(data, dict) and set(data) == {"trials"}:
        data = data["trials"]
        node = next(v for k, v in node.value if k.value == "trials")
    if data is None:
        return {}, []
    if not isinstance(data, list):
        raise DatasetError(f"{path}: manifest.yaml must be a list of mappings (one per trial) or "
                           "a mapping with a 'trials:' list")
    columns: dict[str, int] = {}
    rows = []
    for item, sub in zip(data, node.value, strict=True):
        lineno = sub.start_mark.line + 1
        if not isinstance(item, dict):
            problems.append(f"line {lineno}: expected a mapping (subject: ..., trial: ...), "
                            f"got {type(item).__name__}")
            continue
        for k in item:
            columns.setdefault(str(k), lineno)
        rows.append((lineno, {str(k): "" if v is None else str(v).strip() for k, v in item.items()}))
    return columns, rows


def _rows_to_trials(rows, root: Path, problems: list[str], *, check_required: bool
                    ) -> Iterator[tuple[TrialSpec, bool]]:
    """Each row as a trial, and whether it is valid; its problems are added to ``problems``."""
    seen: dict[str, int] = {}
    for lineno, row in rows:
        before = len(problems)
        trial, subject, role = row.get("trial", ""), row.get("subject", ""), row.get("role", "")
        _check_ids(row, lineno, seen, problems, check_required=check_required)
        units = _role_and_units(row, lineno, problems)
        window = _row_window(row, lineno, problems)
        side = row.get("side", "") or None
        if side is not None and side not in SIDES:
            problems.append(f"line {lineno}: unknown side {side!r} (valid: {', '.join(SIDES)}; "
                            "blank = right)")
        paths = _row_paths(row, root, lineno, problems)
        ok = len(problems) == before and bool(trial and subject and role and paths["file"])
        yield TrialSpec(subject, trial, paths["file"] or Path(), role, row.get("object") or None,
                        paths["glove"], paths["markerset"], paths["model"], lineno, units,
                        window, side), ok


def _check_ids(row: dict[str, str], lineno: int, seen: dict[str, int], problems: list[str], *,
               check_required: bool) -> None:
    """Required fields present, trial and subject ids usable in file names, trials unique.

    ``seen``: the line of each trial id met so far (updated).
    """
    if check_required:
        empty = [c for c in _REQUIRED if not row.get(c, "")]
        if empty:
            problems.append(f"line {lineno}: empty required field(s) {', '.join(empty)}")
    trial, subject = row.get("trial", ""), row.get("subject", "")
    for what, value in (("trial", trial), ("subject", subject)):
        if value and not _ID_RE.match(value):
            problems.append(f"line {lineno}: {what} id {value!r} may only contain letters, "
                            "digits, '.', '_' and '-' (it names output files)")
    if trial:
        if trial in seen:
            problems.append(f"line {lineno}: duplicate trial id {trial!r} "
                            f"(first on line {seen[trial]})")
        else:
            seen[trial] = lineno


def _role_and_units(row: dict[str, str], lineno: int, problems: list[str]) -> str | None:
    """Check the row's role and length units; the units (``None``: blank, the file's)."""
    role = row.get("role", "")
    if role and role not in ROLES:
        problems.append(f"line {lineno}: unknown role {role!r} (valid: {', '.join(ROLES)})")
    units = row.get("units", "") or None
    if units is not None:
        try:
            length_scale(units)
        except KeyError:
            problems.append(f"line {lineno}: unknown length units {units!r} "
                            f"(valid: {', '.join(LENGTH_UNITS)}; blank = the file's)")
    return units


def _row_window(row: dict[str, str], lineno: int, problems: list[str]):
    """The reference window of the row (``None`` when blank or invalid: a problem is added)."""
    wtext = row.get("window", "") or ""
    role = row.get("role", "")
    if not wtext:
        return None
    if role and role != "reference":
        problems.append(f"line {lineno}: window {wtext!r} is for reference rows only "
                        f"(this row's role is {role!r})")
        return None
    try:
        return parse_window(wtext)
    except ConfigError as exc:
        problems.append(f"line {lineno}: {exc}")
        return None


def _row_paths(row: dict[str, str], root: Path, lineno: int,
               problems: list[str]) -> dict[str, Path | None]:
    """The row's file columns as paths (relative ones under ``root``); missing files noted."""
    paths: dict[str, Path | None] = {}
    for col in _PATH_COLUMNS:
        value = row.get(col, "")
        if not value:
            paths[col] = None
            continue
        p = (root / value) if not Path(value).is_absolute() else Path(value)
        if not p.is_file():
            problems.append(f"line {lineno}: {col} {value!r} not found "
                            f"(paths are relative to {root})")
        paths[col] = p
    return paths


def _subjects(trials: list[TrialSpec], problems: list[str]) -> list[SubjectSpec]:
    order: dict[str, list[TrialSpec]] = {}
    for t in trials:
        order.setdefault(t.subject, []).append(t)
    out = []
    for name, ts in order.items():
        refs = [t for t in ts if t.role == "reference"]
        if not refs:
            problems.append(f"line {ts[0].line}: subject {name!r} has no reference trial "
                            "(add one row with role 'reference')")
        elif len(refs) > 1:
            problems.append(f"line {refs[1].line}: subject {name!r} has {len(refs)} reference "
                            f"trials (lines {', '.join(str(t.line) for t in refs)}); keep one")
        chosen: dict[str, Path | None] = {}
        for col in ("markerset", "model"):
            values: dict[Path, int] = {}
            for t in ts:
                v = getattr(t, col)
                if v is not None:
                    values.setdefault(v.resolve(), t.line)
            if len(values) > 1:
                listed = "; ".join(f"{p.name} (line {ln})" for p, ln in values.items())
                problems.append(f"line {max(values.values())}: subject {name!r} has conflicting "
                                f"{col} files: {listed}; one {col} per subject")
            chosen[col] = next(iter(values), None)
        sides: dict[str, int] = {}
        for t in ts:
            if t.side in SIDES:
                sides.setdefault(t.side, t.line)
        if len(sides) > 1:
            listed = "; ".join(f"{v} (line {ln})" for v, ln in sides.items())
            problems.append(f"line {max(sides.values())}: subject {name!r} has conflicting "
                            f"sides: {listed}; one side per subject")
        if len(refs) == 1:
            out.append(SubjectSpec(name, refs[0], chosen["markerset"], chosen["model"],
                                   tuple(t for t in ts if t.role == "rom"),
                                   next(iter(sides), "right")))
    return out


def _error(manifest: Path, problems: list[str]) -> DatasetError:
    if len(problems) == 1:
        return DatasetError(f"{manifest}: {problems[0]}", problems=tuple(problems))
    body = "\n".join(f"  {p}" for p in problems)
    return DatasetError(f"{manifest}: {len(problems)} problems:\n{body}", problems=tuple(problems))
