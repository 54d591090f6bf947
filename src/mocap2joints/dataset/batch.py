"""A dataset end to end: calibrate every subject, convert every trial in parallel.

:func:`run_batch` reads a dataset (:mod:`mocap2joints.dataset.manifest`), calibrates each
subject on its reference trial, converts every trial (local worker processes, or an
existing Dask cluster), takes the static posture of every grasp / validation trial
and writes::

    OUT/subjects/<subject>/{model.urdf,markers.yaml,calibration.json,stamp.json}
    OUT/trials/<trial>.csv          angle table [deg]
    OUT/trials/<trial>.json         summary, static posture [deg], status and stamp
    OUT/postures.csv                static postures of the grasp trials [deg]
    OUT/validation_postures.csv     same for the validation trials
    OUT/glove_static.csv            static glove readings of the validation trials
    OUT/glove_noise.csv             pooled glove noise covariance R
    OUT/summary.csv                 one row per trial (status ok | failed | skipped; quality
                                    ok | poor | failed and why)
    OUT/run.json                    provenance

Resumability
------------
Every file is written atomically (temporary file + rename), and a trial's JSON is
written last: it is the trial's commit record.  It holds a *stamp*
(``input_sha256``, ``input_units``, ``glove_sha256``, ``subject_digest``,
``settings_digest``, ``version``); on a re-run a trial whose JSON says ``status: ok`` with the same
stamp (and whose CSV exists) is skipped.  Failed trials are always retried.  A
subject is re-calibrated only when its ``stamp.json`` (reference-trial, URDF and
marker-set SHA-256, reference units, settings digest, version) changed; ``subject_digest`` is the
SHA-256 of the subject's written files, so a re-calibration that changes the
subject redoes its trials.  ``force=True`` redoes everything.  Killing a run loses
nothing that was written; the aggregate files are rebuilt from the trial JSONs at
the end of every run.

Length units
------------
A trial's recording is read in the manifest's ``units`` (per trial), else in
``input_units`` (``batch --input-units``), else in the units the file states; a
file stating none fails its trial (its subject, for a reference trial) with a
:class:`~mocap2joints.errors.UnitsError`.  The effective units are part of the
stamps, so changing them redoes the trial (re-calibrates the subject).

Execution
---------
Subject calibrations and trial conversions are tasks of one queue: a subject's
trials are queued as soon as it is calibrated (or found unchanged), longest
recording first.  ``jobs`` local worker processes (``forkserver`` start method,
``spawn`` where unavailable; as with any such pool, a script calling
:func:`run_batch` needs the ``if __name__ == "__main__":`` guard), ``jobs=0`` for
the calling process, or ``scheduler="tcp://HOST:PORT"`` for an existing Dask
cluster whose workers see the same paths.

Quality
-------
Every converted trial has a quality ``ok`` or ``poor``
(:func:`mocap2joints.pipeline.trial_quality`, thresholds in
:class:`~mocap2joints.config.QualityConfig`); a failed trial's is ``failed``.  Poor
trials are listed in :attr:`BatchReport.poor` with their reasons and are left out of
``postures.csv``, ``validation_postures.csv`` and the glove files (so of the prior
and the ground truth) unless ``accept_poor=True`` (``--accept-poor``); the comment
lines of those tables name the trials left out.

Failures
--------
A failing trial does not stop the batch: its JSON and ``summary.csv`` row say
``failed`` with a one-line error.  A worker process that dies (crash, ``os._exit``,
out of memory) breaks the local pool; the trials that were in flight are then
re-run one at a time in fresh processes, and the one that kills its worker again
fails alone.
"""

from __future__ import annotations

import logging
import os
import platform
import sys
import time
from collections import deque
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

from mocap2joints import __version__
from mocap2joints.config import Settings
from mocap2joints.conventions import LENGTH_UNITS, length_scale
from mocap2joints.dataset.guard import BatchLock, check_output_folder
from mocap2joints.dataset.manifest import Dataset, TrialSpec, load_dataset
from mocap2joints.dataset.runners import Call, WorkerCrashed, make_runner
from mocap2joints.dataset.summary import aggregate, trial_paths
from mocap2joints.dataset.tasks import (
    calibrate_subject_task,
    convert_trial_task,
    one_line,
    subject_digest,
)
from mocap2joints.errors import UnitsError
from mocap2joints.io.atomic import sweep_temporaries
from mocap2joints.io.files import read_json, remove_file, sha256_file, write_json

__all__ = ["BatchReport", "run_batch", "package_versions", "DEPENDENCIES", "DEFAULT_TIMEOUT_S",
           "WorkerCrashed"]

#: Files of a subject folder (mocap2joints.calibration.subject; not imported here to keep the parent light).
_SUBJECT_FILES = ("model.urdf", "markers.yaml", "calibration.json")

log = logging.getLogger(__name__)

#: Default per-task time limit of local workers [s] (``batch --timeout``): ~40x the
#: conversion time of a one-hour 480 Hz trial on one core.
DEFAULT_TIMEOUT_S = 1800.0

#: Distributions whose versions go into ``run.json``.
DEPENDENCIES = ("numpy", "scipy", "pin", "yourdfpy", "pandas", "numba", "ezc3d", "tqdm")


@dataclass(frozen=True)
class BatchReport:
    """What a batch run did.

    Attributes
    ----------
    out_dir : Path
    n_trials : int
        Trials in the dataset.
    done, skipped, failed : int
        Trials converted in this run, skipped (unchanged) and failed.
    failures : tuple of (str, str)
        ``(trial, one-line error)`` of every failed trial.
    subjects_calibrated, subjects_reused : int
    frames : int
        Frames converted in this run.
    seconds : float
        Wall time of the run [s].
    poor : tuple of (str, str)
        ``(trial, reasons)`` of every trial of quality ``poor`` (this run's and
        skipped ones), reasons joined by ``"; "``.
    accept_poor : bool
        Whether the poor trials were kept in the posture and glove tables.
    """

    out_dir: Path
    n_trials: int
    done: int
    skipped: int
    failed: int
    failures: tuple[tuple[str, str], ...]
    subjects_calibrated: int
    subjects_reused: int
    frames: int
    seconds: float
    poor: tuple[tuple[str, str], ...] = ()
    accept_poor: bool = False

    @property
    def ok(self) -> bool:
        """``True`` when no trial failed."""
        return self.failed == 0



# --------------------------------------------------------------- the batch
def run_batch(dataset_dir: str | Path, out_dir: str | Path, /, *, settings: Settings | None = None,
              jobs: int | None = None, scheduler: str | None = None, force: bool = False,
              progress: bool = True, input_units: str | None = None, accept_poor: bool = False,
              timeout: float | None = DEFAULT_TIMEOUT_S) -> BatchReport:
    """Convert a whole dataset (see the module docstring for the outputs).

    Parameters
    ----------
    dataset_dir : path
        Folder with ``manifest.csv`` / ``manifest.yaml`` (:mod:`mocap2joints.dataset.manifest`).
    out_dir : path
        Output folder (created; re-using it resumes the previous run).
    settings : Settings
        Processing settings (default :class:`Settings`).
    jobs : int, optional
        Local worker processes (default: all available cores; ``0`` runs every task
        in the calling process).  Ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask distributed scheduler (``"tcp://HOST:PORT"``);
        the workers must see the dataset and output folders at the same paths.
    force : bool
        Redo every subject and trial even when its stamp matches.
    progress : bool
        Show a tqdm progress bar on stderr.
    input_units : str, optional
        Length unit of the recordings whose manifest ``units`` cell is blank
        (overriding the file's, as ``convert --input-units`` does); ``None`` = the
        units each file states.
    accept_poor : bool
        Keep trials of quality ``poor`` in the posture and glove tables (default:
        left out, listed in the report and the tables' comments).
    timeout : float, optional
        Longest a local worker may spend on one subject or trial [s] (default
        :data:`DEFAULT_TIMEOUT_S`); a task that takes longer fails with a one-line
        error and its worker is killed.  ``None`` or ``0``: no limit.  Local pool only.

    Returns
    -------
    BatchReport

    Raises
    ------
    DatasetError
        The manifest is invalid (every problem listed); nothing is run.
    UnitsError
        ``input_units`` is not a known length unit; nothing is run.
    ConfigError
        Bad ``jobs`` or ``timeout``, or the Dask scheduler is unavailable.
    OutputError
        The output folder overlaps the dataset, holds files no batch wrote (without
        ``force``), or another batch is writing into it.
    """
    t0 = time.perf_counter()
    started = datetime.now(UTC).isoformat(timespec="seconds")
    settings = settings or Settings()
    ds = _load_with_units(dataset_dir, input_units)
    out = Path(out_dir).resolve()
    check_output_folder(out, ds.root, _inputs(ds), force=force)
    (out / "trials").mkdir(parents=True, exist_ok=True)
    (out / "subjects").mkdir(parents=True, exist_ok=True)
    with BatchLock(out, dataset=ds.root):
        return _run_locked(ds, out, settings, jobs=jobs, scheduler=scheduler, force=force,
                           progress=progress, input_units=input_units, t0=t0, started=started,
                           timeout=timeout, accept_poor=accept_poor)


def _load_with_units(dataset_dir: str | Path, input_units: str | None) -> Dataset:
    """The dataset, with ``input_units`` (checked first) for trials whose units are blank."""
    if input_units is not None:
        try:
            length_scale(input_units)
        except KeyError:
            raise UnitsError(f"unknown input units {input_units!r} "
                             f"(valid: {', '.join(LENGTH_UNITS)})") from None
    ds = load_dataset(dataset_dir)
    if input_units is not None:  # the effective units of every trial, from here on
        ds = _with_default_units(ds, input_units)
    return ds


def _inputs(ds: Dataset) -> list[Path | None]:
    """Every input file of a dataset (manifest, recordings, gloves, marker sets, models)."""
    files: list[Path | None] = [ds.manifest]
    for t in ds.trials:
        files += [t.file, t.glove, t.markerset, t.model]
    for s in ds.subjects:
        files += [s.reference.file, s.markerset, s.model]
    return files


def _run_locked(ds: Dataset, out: Path, settings: Settings, *, jobs, scheduler, force, progress,
                input_units, t0: float, started: str, timeout: float | None,
                accept_poor: bool) -> BatchReport:
    """The batch proper, with the output folder locked."""
    sdict, sdig = settings.to_dict(), settings.digest(Settings.PROCESSING)
    shas: dict[Path, str | None] = {}

    def sha(p: Path | None) -> str | None:
        if p is None:
            return None
        if p not in shas:
            shas[p] = sha256_file(p)
        return shas[p]

    runner = make_runner(jobs, scheduler, max(len(ds.subjects), len(ds.trials)),
                         timeout=timeout)
    try:
        subjects, skipped, frames = _execute(ds, out, runner, sdict, sdig, sha, force, progress)
    except KeyboardInterrupt:
        runner.abort()  # workers ignore Ctrl-C: stop them here
        raise
    except BaseException:
        runner.close()
        raise
    runner.close()
    # left by workers killed mid-write (no finally on SIGKILL), only where the batch writes
    stale = [p for d in [out, out / "trials", *sorted((out / "subjects").glob("*"))]
             for p in sweep_temporaries(d, recursive=False)]
    if stale:
        log.info("removed %d temporary files left by interrupted workers", len(stale))
    rows = aggregate(ds, out, skipped, accept_poor=accept_poor)
    counts = {"trials": len(ds.trials), "done": sum(r["status"] == "ok" for r in rows),
              "skipped": len(skipped), "failed": sum(r["status"] == "failed" for r in rows)}
    failures = tuple((r["trial"], r["error"] or "failed") for r in rows if r["status"] == "failed")
    poor = tuple((r["trial"], r["quality_reasons"] or "poor") for r in rows
                 if r["quality"] == "poor")
    seconds = time.perf_counter() - t0
    _write_run_json(ds, out, settings, subjects, shas, counts, started, seconds,
                    jobs=jobs, scheduler=scheduler, force=force, input_units=input_units,
                    accept_poor=accept_poor, poor_trials=[t for t, _ in poor])
    calibrated = sum(s["status"] == "calibrated" for s in subjects.values())
    log.info("%d trials: %d converted, %d skipped (unchanged), %d failed; %d subjects "
             "calibrated, %d reused", counts["trials"], counts["done"], counts["skipped"],
             counts["failed"], calibrated, sum(s["status"] == "reused" for s in subjects.values()))
    return BatchReport(out, len(ds.trials), counts["done"], counts["skipped"], counts["failed"],
                       failures, calibrated,
                       sum(s["status"] == "reused" for s in subjects.values()), frames, seconds,
                       poor, accept_poor)


def _with_default_units(ds: Dataset, units: str) -> Dataset:
    """``ds`` with ``units`` in every blank ``units`` cell (reference trials included)."""
    def fill(t: TrialSpec) -> TrialSpec:
        return t if t.units is not None else replace(t, units=units)

    return replace(ds, trials=tuple(fill(t) for t in ds.trials),
                   subjects=tuple(replace(s, reference=fill(s.reference),
                                          rom=tuple(fill(r) for r in s.rom))
                                  for s in ds.subjects))


def _bundled(kind: str) -> Path:
    from mocap2joints.resources import DEFAULT_MARKERSET, model_path

    return model_path() if kind == "model" else model_path(DEFAULT_MARKERSET)


def _plan_subjects(ds: Dataset, out: Path, sdict: dict, sdig: str, sha, force: bool
                   ) -> tuple[dict[str, dict], list[Call]]:
    """Which subjects need (re-)calibration (their stamp changed); status per subject."""
    status: dict[str, dict] = {}
    calls: list[Call] = []
    for sub in ds.subjects:
        sdir = out / "subjects" / sub.name
        stamp = {"reference": sub.reference.trial,
                 "reference_sha256": sha(sub.reference.file),
                 "reference_units": sub.reference.units,
                 "reference_window": None if sub.reference.window is None
                 else list(sub.reference.window),
                 "rom_sha256": [sha(r.file) for r in sub.rom],
                 "rom_units": [r.units for r in sub.rom],
                 "model_sha256": sha(sub.model or _bundled("model")),
                 "markerset_sha256": sha(sub.markerset or _bundled("markerset")),
                 "settings_digest": sdig, "version": __version__}
        if sub.side != "right":  # right-hand stamps stay those of earlier versions
            stamp["side"] = sub.side
        status[sub.name] = {"dir": sdir, "stamp": stamp, "status": "reused", "error": None}
        old = read_json(sdir / "stamp.json") or {}
        if (not force and all(old.get(k) == v for k, v in stamp.items())
                and old.get("side", "right") == sub.side
                and all((sdir / f).is_file() for f in _SUBJECT_FILES)):
            status[sub.name]["model_digest"] = old.get("model_digest")
            continue
        status[sub.name]["status"] = "calibrated"
        payload = {"name": sub.name, "reference": sub.reference.to_dict(),
                   "rom": [r.to_dict() for r in sub.rom],
                   "model": None if sub.model is None else str(sub.model),
                   "markerset": None if sub.markerset is None else str(sub.markerset),
                   "side": sub.side}
        calls.append((("subject", sub.name), calibrate_subject_task,
                      (payload, sdict, str(sdir), stamp)))
    return status, calls


def _plan_trials(ds: Dataset, out: Path, subject: str, st: dict, sdict: dict, sdig: str, sha,
                 force: bool, skipped: set[str]) -> list[Call]:
    """The trial tasks of a ready subject (unchanged trials go to ``skipped``), largest first."""
    calls: list[tuple[int, Call]] = []
    st["digest"] = subject_digest(st["dir"]) if st["status"] != "failed" else None
    for t in ds.trials:
        if t.subject != subject:
            continue
        paths = trial_paths(out, t)
        stamp = {"input_sha256": sha(t.file), "input_units": t.units,
                 "glove_sha256": sha(t.glove), "subject_digest": st["digest"],
                 "settings_digest": sdig, "version": __version__}
        if st["status"] == "failed":
            _write_failed(t, paths, stamp, f"subject {t.subject}: calibration on "
                          f"{ds.subject(t.subject).reference.trial} failed: {st['error']}")
            continue
        old = read_json(paths["json"])
        if (not force and old is not None and old.get("status") == "ok"
                and all(old.get(k) == v for k, v in stamp.items()) and paths["csv"].is_file()):
            skipped.add(t.trial)
            continue
        calls.append((t.file.stat().st_size,
                      (("trial", t.trial), convert_trial_task,
                       (t.to_dict(), str(st["dir"]), sdict,
                        {k: str(v) for k, v in paths.items()}, stamp))))
    calls.sort(key=lambda c: -c[0])  # longest first: less idle time at the end
    return [c for _, c in calls]


def _write_failed(t: TrialSpec, paths: dict[str, Path], stamp: dict, error: str) -> None:
    remove_file(paths["csv"])
    write_json(paths["json"], {"trial": t.trial, "subject": t.subject, "role": t.role,
                                "object": t.object, "file": str(t.file),
                                "glove": None if t.glove is None else str(t.glove),
                                **stamp, "status": "failed", "error": error})


def _execute(ds: Dataset, out: Path, runner, sdict: dict, sdig: str, sha, force: bool,
             progress: bool) -> tuple[dict[str, dict], set[str], int]:
    """Calibrate subjects and convert trials; a subject's trials start once it is ready.

    Returns the subject status, the skipped trials and the frames converted.
    """
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    status, queue_calls = _plan_subjects(ds, out, sdict, sdig, sha, force)
    queue: deque[Call] = deque(queue_calls)
    if queue:
        log.info("calibrating %d subject(s) on their reference trials", len(queue))
    skipped: set[str] = set()
    by_id = {t.trial: t for t in ds.trials}
    n_of = {s.name: sum(t.subject == s.name for t in ds.trials) for s in ds.subjects}
    stamps: dict[str, dict] = {}

    def enqueue(calls: list[Call]) -> None:
        queue.extend(calls)
        stamps.update({c[0][1]: c[2][4] for c in calls})

    for name, st in status.items():
        if st["status"] == "reused":
            enqueue(_plan_trials(ds, out, name, st, sdict, sdig, sha, force, skipped))
    total = sum(k[0] == "trial" for k, _, _ in queue) + sum(
        n_of[n] for n, st in status.items() if st["status"] == "calibrated")
    frames = 0
    t0 = time.perf_counter()
    # disable=None: a bar only on a terminal; log records go through tqdm.write meanwhile,
    # so a warning never lands inside a bar (and redirected logs stay line by line)
    with tqdm(total=total, desc="trials", unit="trial", file=sys.stderr, dynamic_ncols=True,
              disable=None if progress and total else True) as bar, logging_redirect_tqdm():
        for (kind, name), res in runner.run(queue):
            if isinstance(res, BaseException):
                res = {"status": "failed", "error": one_line(res), "frames": 0}
            if kind == "subject":
                if res["status"] != "ok":
                    status[name].update(status="failed", error=res["error"])
                    log.warning("subject %s: calibration failed: %s", name, res["error"])
                else:
                    status[name]["model_digest"] = res.get("model_digest")
                calls = _plan_trials(ds, out, name, status[name], sdict, sdig, sha, force, skipped)
                if status[name]["status"] == "failed":
                    bar.total -= n_of[name]
                else:
                    bar.total -= n_of[name] - len(calls)
                bar.refresh()
                enqueue(calls)
                continue
            if res["status"] != "ok":
                if "trial" not in res:  # the worker never wrote its record
                    t = by_id[name]
                    _write_failed(t, trial_paths(out, t), stamps[name], res["error"])
                log.warning("trial %s failed: %s", name, res["error"])
            frames += int(res.get("frames") or 0)
            bar.update(1)
            bar.set_postfix_str(f"{frames / max(time.perf_counter() - t0, 1e-9):.0f} frames/s")
    if skipped:
        log.info("%d trial(s) unchanged since the last run: skipped", len(skipped))
    return status, skipped, frames


# -------------------------------------------------------------- provenance
def package_versions() -> dict[str, str | None]:
    """Versions of Python, mocap2joints and :data:`DEPENDENCIES`."""
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version(), "mocap2joints": __version__}
    for name in DEPENDENCIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def _write_run_json(ds: Dataset, out: Path, settings: Settings, subjects: dict, shas: dict,
                    counts: dict, started: str, seconds: float, **run) -> None:
    subj = {}
    for name, st in subjects.items():
        entry = {"status": st["status"], "error": st["error"], "stamp": st["stamp"],
                 "subject_digest": st["digest"]}
        sdir = st["dir"]
        if st["status"] != "failed":
            entry["model_urdf_sha256"] = sha256_file(sdir / "model.urdf") \
                if (sdir / "model.urdf").is_file() else None
            entry["markers_yaml_sha256"] = sha256_file(sdir / "markers.yaml") \
                if (sdir / "markers.yaml").is_file() else None
            entry["model_digest"] = st.get("model_digest")
        subj[name] = entry
    inputs = {t.trial: {"file": str(t.file), "sha256": shas.get(t.file), "units": t.units,
                        **({"glove": str(t.glove), "glove_sha256": shas.get(t.glove)}
                           if t.glove else {})} for t in ds.trials}
    write_json(out / "run.json", {
        "package": "mocap2joints", "version": __version__, "status": "finished",
        "dataset": str(ds.root), "manifest": str(ds.manifest),
        "manifest_sha256": sha256_file(ds.manifest),
        "started": started, "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "seconds": seconds, "counts": counts,
        "run": {**run, "machine": platform.node(), "platform": platform.platform(),
                "cpus": os.cpu_count()},
        "settings": settings.to_dict(),
        "settings_digest": settings.digest(Settings.PROCESSING),
        "versions": package_versions(), "subjects": subj, "inputs": inputs,
        "units": {"angles": "deg (tables)", "residuals": "mm"},
    })
