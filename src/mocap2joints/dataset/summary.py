"""The tables a batch rebuilds from its trial records after every run.

``summary.csv`` (one row per trial), ``postures.csv`` and ``validation_postures.csv``
(static postures [deg]), ``glove_static.csv`` and ``glove_noise.csv`` (the validation
trials' glove readings and their pooled noise covariance).  They are made from the
trial JSONs in ``OUT/trials`` only, so that a resumed run gives the same tables.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mocap2joints.dataset.manifest import Dataset, TrialSpec
from mocap2joints.errors import Mocap2JointsError
from mocap2joints.io.files import read_json, remove_file

__all__ = ["SUMMARY_COLUMNS", "aggregate", "trial_paths"]

log = logging.getLogger("mocap2joints.dataset.batch")  # the batch's messages


def trial_paths(out: Path, t: TrialSpec) -> dict[str, Path]:
    """The angle table (``csv``) and record (``json``) of trial ``t`` in ``out``."""
    return {"csv": out / "trials" / f"{t.trial}.csv", "json": out / "trials" / f"{t.trial}.json"}


SUMMARY_COLUMNS = ("trial", "subject", "role", "status", "frames", "converged_pct", "rms_p50_mm",
                    "rms_p95_mm", "rms_max_mm", "gaps_filled", "error", "quality",
                    "quality_reasons")


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not np.isfinite(v) else repr(float(v))
    return str(v)


def _write_csv(path: Path, header, rows, comments=()) -> None:
    from mocap2joints.io.atomic import atomic_write_text
    from mocap2joints.io.commentcsv import csv_text

    atomic_write_text(path, csv_text(header, [[_cell(v) for v in r] for r in rows], comments))


def aggregate(ds: Dataset, out: Path, skipped: set[str], *, accept_poor: bool = False
               ) -> list[dict]:
    """Rebuild summary.csv, the posture tables and the glove files from the trial JSONs.

    Trials of quality ``poor`` are left out of the posture and glove tables unless
    ``accept_poor``.
    """
    rows: list[dict] = []
    left_out: dict[str, list[str]] = {"grasp": [], "validation": []}
    postures: dict[str, list[tuple[TrialSpec, dict]]] = {"grasp": [], "validation": []}
    glove: list[tuple[TrialSpec, dict]] = []
    for t in ds.trials:
        rec = read_json(trial_paths(out, t)["json"]) or {
            "status": "failed", "error": "no trial record was written"}
        s = rec.get("summary") or {}
        rms = s.get("residual_rms_mm") or {}
        status = "skipped" if t.trial in skipped else rec.get("status", "failed")
        rows.append({"trial": t.trial, "subject": t.subject, "role": t.role, "status": status,
                     "frames": s.get("frames"), "converged_pct": s.get("converged_pct"),
                     "rms_p50_mm": rms.get("p50"), "rms_p95_mm": rms.get("p95"),
                     "rms_max_mm": rms.get("max"), "gaps_filled": s.get("gaps_filled_samples"),
                     "error": rec.get("error"), "quality": _quality_of(rec),
                     "quality_reasons": "; ".join(_reasons_of(rec)) or None})
        if status == "failed" or "static_posture" not in rec or t.role not in postures:
            continue
        if rows[-1]["quality"] == "poor" and not accept_poor:
            left_out[t.role].append(t.trial)
            continue
        postures[t.role].append((t, rec["static_posture"]))
        if t.role == "validation" and "glove_static" in rec:
            glove.append((t, rec["glove_static"]))
    _write_csv(out / "summary.csv", SUMMARY_COLUMNS,
               [[r[c] for c in SUMMARY_COLUMNS] for r in rows])
    for role, name in (("grasp", "postures.csv"), ("validation", "validation_postures.csv")):
        _write_postures(out / name, postures[role], role, left_out[role])
    _write_glove(out, glove)
    return rows


def _quality_of(rec: dict) -> str:
    """A trial record's quality: ``ok`` / ``poor`` / ``failed``."""
    if rec.get("status") != "ok":
        return "failed"
    return "poor" if rec.get("quality") == "poor" else "ok"


def _reasons_of(rec: dict) -> list[str]:
    return [str(r) for r in rec.get("quality_reasons") or []]


def _write_postures(path: Path, items, role: str, left_out: Sequence[str] = ()) -> None:
    from mocap2joints.conventions import default_dofs

    dofs: list[str] = []
    for _, p in items:
        dofs += [d for d in p["mean"] if d not in dofs]
    dofs = dofs or list(default_dofs())  # no posture: the canonical header
    rows = [[t.trial, t.subject, t.object,
             *[p["mean"].get(d) for d in dofs], p["n_used"]] for t, p in items]
    _write_csv(path, ["trial", "subject", "object", *dofs, "n_used"], rows, [
        "units: deg",
        f"static postures of the {role} trials: mean of the samples equally spaced over the "
        "final window of each hold, relative to the subject's reference pose",
        *([f"left out (quality poor; batch --accept-poor keeps them): {', '.join(left_out)}"]
          if left_out else [])])


def _write_glove(out: Path, items) -> None:
    from mocap2joints.gaussian import estimate_noise_covariance

    static, noise = out / "glove_static.csv", out / "glove_noise.csv"
    if not items:
        remove_file(static)
        remove_file(noise)
        return
    sensors = list(items[0][1]["sensors"])
    same = all(g["sensors"] == sensors for _, g in items)
    if not same:
        log.warning("validation glove files name different sensors; glove_noise.csv not written")
        for _, g in items:
            sensors += [s for s in g["sensors"] if s not in sensors]
    units = items[0][1].get("units", "reading units")
    rows = [[t.trial, *[dict(zip(g["sensors"], g["mean"], strict=True)).get(s) for s in sensors]]
            for t, g in items]
    _write_csv(static, ["trial", *sensors], rows, [
        f"units: {units}",
        "glove readings averaged over the same static samples as the validation postures"])
    if not same:
        remove_file(noise)
        return
    try:
        R = estimate_noise_covariance([np.asarray(g["samples"], float) for _, g in items])
    except Mocap2JointsError as exc:
        log.warning("glove noise covariance not written: %s", exc)
        remove_file(noise)
        return
    _write_csv(noise, ["sensor", *sensors], [[s, *map(float, r)] for s, r in zip(sensors, R,
                                                                              strict=True)],
               [f"units: ({units})^2",
                "R: pooled covariance of the static glove samples about their trial means"])
