"""Worker side of :mod:`mocap2joints.dataset.batch`: one task per subject or trial.

The tasks are top-level (picklable) functions of plain arguments (dicts and path
strings), so that they run unchanged in a local process pool or on a Dask cluster.
Each writes its own outputs atomically and returns a small dict; no large array
goes back to the parent.  A trial's JSON record is written last: it is the commit
record that :func:`mocap2joints.dataset.batch.run_batch` compares stamps against.
"""

from __future__ import annotations

import csv
import hashlib
import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.config import Settings
from mocap2joints.errors import one_line  # re-exported (batch, runners)
from mocap2joints.io.files import remove_file, write_json

__all__ = ["calibrate_subject_task", "convert_trial_task", "read_glove", "glove_static",
           "subject_digest", "one_line"]

def subject_digest(subject_dir: str | Path) -> str:
    """SHA-256 over a subject folder's files (names and contents; not ``stamp.json``)."""
    h = hashlib.sha256()
    for p in sorted(Path(subject_dir).iterdir()):
        if p.is_file() and p.name != "stamp.json" and not p.name.startswith("."):
            h.update(p.name.encode() + b"\0")
            h.update(p.read_bytes())
    return h.hexdigest()


# ------------------------------------------------------------------ glove
def read_glove(path: str | Path, /) -> tuple[np.ndarray, np.ndarray, tuple[str, ...], dict]:
    """Read a glove recording: a CSV with a time column and one column per sensor.

    Leading ``# key: value`` comment lines are metadata (``units: ...`` anywhere in a
    comment line gives the reading units, e.g. ``# units: V``).  The time column is
    ``time`` (required; ``time_s`` / ``t`` are accepted too) [s]; an optional
    ``frame`` column (frame numbers) is ignored; every other column is a sensor.
    Empty or ``nan`` sensor cells are missing readings (``NaN``).

    Returns
    -------
    time : ndarray (T,) [s]
    readings : ndarray (T, m) [reading units]
    sensors : tuple of str
    meta : dict

    Raises
    ------
    FileFormatError
        Unreadable file, no time or sensor column, a non-numeric cell (naming its
        line and column), or times not strictly increasing.
    """
    from mocap2joints.errors import FileFormatError
    from mocap2joints.io.commentcsv import read_comment_table

    path = Path(path)
    try:
        table = read_comment_table(path)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise FileFormatError(f"cannot read glove file: {one_line(exc)}", path=path) from None
    meta = dict(table.meta)
    if "units" not in meta:
        for key, val in table.meta.items():
            m = re.search(r"\bunits?\s*:\s*([^;]+)", f"{key}: {val}")
            if m:
                meta["units"] = m.group(1).strip()
                break
    cols = table.header
    tcol = next((c for c in ("time", "time_s", "t") if c in cols), None)
    if tcol is None:
        raise FileFormatError(f"no time column (time, time_s or t) among {', '.join(cols)}",
                              path=path)
    sensors = tuple(c for c in cols if c not in (tcol, "frame"))
    if not sensors:
        raise FileFormatError("no sensor columns besides the time (and frame) column",
                              path=path)
    t = table.column(tcol)
    Y = np.column_stack([table.column(s, allow_nan=True) for s in sensors]) if len(t) else \
        np.empty((0, len(sensors)))
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise FileFormatError("glove times must be strictly increasing (>= 2 samples)",
                              path=path, column=tcol)
    return t, Y, sensors, meta


def glove_static(path: str | Path, config, /, *, hold_end: float | None = None) -> dict[str, Any]:
    """Static glove reading with the statics rule (``config.n_samples`` over ``window_s``).

    The window ends at ``hold_end`` [s] (default the glove's last sample); the
    samples are the same nearest-frame picks as :func:`mocap2joints.statics.static_posture`.

    Returns
    -------
    dict
        ``sensors``, ``mean`` (m,), ``samples`` (n, m) (JSON-ready lists), ``units``,
        ``n_used``, ``t_start_s``, ``t_end_s``.
    """
    from mocap2joints.errors import FileFormatError
    from mocap2joints.statics import hold_indices

    t, Y, sensors, meta = read_glove(path)
    end = float(t[-1]) if hold_end is None else min(float(hold_end), float(t[-1]))
    start = end - config.window_s
    if start < t[0] - 1e-9:
        raise FileFormatError(f"glove recording ({t[-1] - t[0]:.3f} s) is shorter than the "
                              f"static window ({config.window_s:g} s)", path=path)
    idx = hold_indices(t, start, end, config.n_samples)
    rows = Y[idx]
    rows = rows[np.isfinite(rows).all(axis=1)]
    if 2 * len(rows) < config.n_samples:
        raise FileFormatError(f"only {len(rows)} of {config.n_samples} glove samples in the "
                              "static window are finite", path=Path(path))
    return {"sensors": list(sensors), "mean": rows.mean(axis=0).tolist(),
            "samples": rows.tolist(), "units": meta.get("units", "reading units"),
            "n_used": int(len(rows)), "t_start_s": start, "t_end_s": end}


# ------------------------------------------------------------ worker tasks
def calibrate_subject_task(subject: dict, settings: dict, out_dir: str, stamp: dict) -> dict:
    """Calibrate one subject on its reference (+ ROM) trials and write ``out_dir`` (worker side).

    Parameters
    ----------
    subject : dict
        ``name``, ``reference`` (a :meth:`TrialSpec.to_dict`; its ``units`` are those
        of the calibration read, ``None`` = the file's; its ``window`` the still window
        [s], ``None`` = the stillest), ``rom`` (list of :meth:`TrialSpec.to_dict`, may be
        absent), ``model``, ``markerset``, ``side`` (``right`` | ``left``, absent =
        right: a left hand is read mirrored and its side recorded in the subject folder).
    settings : dict
        :meth:`Settings.to_dict`.
    out_dir : str
        ``OUT/subjects/<subject>``.
    stamp : dict
        Written to ``stamp.json`` after the subject files (commit record), with the
        calibrated model's digest (:attr:`HandModel.digest`) added.

    Returns
    -------
    dict
        ``subject``, ``status`` (``ok`` / ``failed``), ``error``, ``model_digest``,
        ``seconds`` (wall), ``cpu_s`` (CPU time of the task) [s].
    """
    from dataclasses import replace

    from mocap2joints.calibration.fit import calibrate, write_subject
    from mocap2joints.calibration.trials import load_calibration_trial
    from mocap2joints.kinematics.model import load_model

    t0, c0 = time.perf_counter(), time.process_time()
    out = Path(out_dir)
    remove_file(out / "stamp.json")
    try:
        cfg = Settings.from_dict(settings)
        model = load_model(subject["model"], subject["markerset"])
        ref_spec = subject["reference"]
        roms = subject.get("rom") or []
        side = subject.get("side") or "right"
        ref = load_calibration_trial(ref_spec["file"], model, units=ref_spec.get("units"),
                                     gaps=cfg.gaps, side=side)
        rom = [load_calibration_trial(r["file"], model, units=r.get("units"), gaps=cfg.gaps,
                                      side=side) for r in roms]
        w = ref_spec.get("window")
        result = calibrate(model, ref, rom=rom, window=None if w is None else (w[0], w[1]),
                           config=cfg.calibration)
        result = replace(result, side=side, reference_source=str(ref_spec["file"]),
                         rom_sources=tuple(str(r["file"]) for r in roms))
        write_subject(result, out, name=subject["name"])
        digest = result.model.digest
        write_json(out / "stamp.json", {**stamp, "model_digest": digest})
        return {"subject": subject["name"], "status": "ok", "error": None,
                "model_digest": digest, "seconds": time.perf_counter() - t0,
                "cpu_s": time.process_time() - c0}
    except Exception as exc:  # noqa: BLE001 - reported per subject, the batch goes on
        return {"subject": subject["name"], "status": "failed", "error": one_line(exc),
                "seconds": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}


def convert_trial_task(trial: dict, subject_dir: str, settings: dict, out: dict,
                       stamp: dict) -> dict:
    """Convert one trial and write its outputs atomically (worker side).

    Parameters
    ----------
    trial : dict
        :meth:`TrialSpec.to_dict`; ``units`` (the effective length unit of the
        recording, ``None`` = the file's) goes to ``process_trial(input_units=)``.
    subject_dir : str
        Calibrated subject folder.
    settings : dict
        :meth:`Settings.to_dict`.
    out : dict
        ``csv`` and ``json`` output paths.
    stamp : dict
        Stamp fields copied into the JSON.

    Returns
    -------
    dict
        Small: ``trial``, ``status``, ``quality``, ``error``, ``frames``, ``seconds``
        (wall) and ``cpu_s`` (CPU time of the task) [s].
        The JSON (written last) holds everything else: ``status`` ``ok`` means
        converted (the resume test), ``quality`` is ``ok``, ``poor`` (with
        ``quality_reasons``) or ``failed``.
    """
    from mocap2joints.calibration.subject import load_subject
    from mocap2joints.io.tables import write_angle_table
    from mocap2joints.pipeline import process_trial
    from mocap2joints.statics import static_posture

    t0, c0, started = time.perf_counter(), time.process_time(), time.time()
    csv_path, json_path = Path(out["csv"]), Path(out["json"])
    remove_file(json_path)  # the JSON is the commit record: retract it first, then the old table
    remove_file(csv_path)
    record: dict[str, Any] = {
        "trial": trial["trial"], "subject": trial["subject"], "role": trial["role"],
        "object": trial.get("object"), "file": trial["file"], "glove": trial.get("glove"),
        **stamp, "status": "failed", "error": None,
    }
    try:
        cfg = Settings.from_dict(settings)
        subject = load_subject(Path(subject_dir))
        res = process_trial(trial["file"], subject, settings=cfg,
                            input_units=trial.get("units"))
        record["summary"] = res.summary
        if trial["role"] in ("grasp", "validation"):
            post = static_posture(res.table, config=cfg.static)
            record["static_posture"] = post.to_dict()
            if trial["role"] == "validation" and trial.get("glove"):
                record["glove_static"] = glove_static(trial["glove"], cfg.static,
                                                      hold_end=post.t_end)
        write_angle_table(csv_path, res.table, units="deg")
        record["status"] = "ok"
        record["quality"] = res.summary["status"]  # ok | poor (reasons in the summary)
        record["quality_reasons"] = list(res.summary["quality"]["reasons"])
    except Exception as exc:  # noqa: BLE001 - a failing trial must not stop the batch
        record["error"] = one_line(exc)
        record["quality"] = "failed"
        remove_file(csv_path)
    record["seconds"] = time.perf_counter() - t0
    record["started_unix"] = started
    record["worker_pid"] = os.getpid()
    write_json(json_path, record)
    frames = (record.get("summary") or {}).get("frames", 0)
    return {"trial": trial["trial"], "status": record["status"], "error": record["error"],
            "quality": record.get("quality"), "frames": frames, "seconds": record["seconds"],
            "cpu_s": time.process_time() - c0}


