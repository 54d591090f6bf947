"""Write a :class:`~mocap2joints.synth.dataset.SynthDataset` to a folder.

The layout is documented in :mod:`mocap2joints.synth` and in the ``README.md`` the
writer puts in the folder.  Every file is written atomically; recordings go through
:func:`mocap2joints.io.write_markers` (millimetres).  Data files are written first,
``manifest.csv`` and ``README.md`` last, so an interrupted run leaves no manifest.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from dataclasses import asdict
from pathlib import Path
from typing import SupportsFloat

import numpy as np

from mocap2joints import __version__
from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import ConfigError
from mocap2joints.io.atomic import atomic_write_text
from mocap2joints.synth.dataset import SynthDataset, SynthSubject, SynthTrial
from mocap2joints.synth.glove_sim import GLOVE_SENSORS
from mocap2joints.synth.postures import OBJECTS

__all__ = ["write_dataset", "MANIFEST_COLUMNS"]

log = logging.getLogger(__name__)

MANIFEST_COLUMNS = ("subject", "trial", "file", "role", "object", "glove", "markerset", "model")
_OWNED = (("trials", ("*.c3d", "*.trc")), ("glove", ("*.csv",)), ("truth", ("*.csv",)))


def _r(x: SupportsFloat, nd: int = 9) -> float:
    return float(round(float(x), nd)) + 0.0


def _table(header_comments: list[str], columns: list[str], data: np.ndarray,
           fmts: list[str]) -> str:
    out = io.StringIO()
    for c in header_comments:
        out.write(f"# {c}\n")
    out.write(",".join(columns) + "\n")
    fmt = ",".join(fmts)
    for row in data:
        out.write(fmt % tuple(row) + "\n")
    return out.getvalue()


def _truth_csv(t: SynthTrial) -> str:
    data = np.column_stack([t.time, np.rad2deg(t.q_rel)])
    return _table(
        ["units: deg",
         f"SYNTHETIC true joint angles of {t.trial} (subject {t.subject}), relative to the "
         "subject's reference pose (q - q_ref), rounded to 0.01 deg; time [s]"],
        ["time", *DOF_NAMES], data, ["%.5f"] + ["%.2f"] * len(DOF_NAMES))


def _glove_csv(t: SynthTrial, readings: np.ndarray) -> str:
    data = np.column_stack([t.time, readings])
    return _table(["synthetic glove, units: arbitrary (V)",
                   f"SYNTHETIC readings of {t.trial}; time [s]; model in truth/trials.json"],
                  ["time", *GLOVE_SENSORS], data, ["%.5f"] + ["%.5f"] * len(GLOVE_SENSORS))


def _subject_truth(s: SynthSubject) -> dict:
    return {
        "synthetic": True,
        "subject": s.name,
        "size_factor": _r(s.size_factor),
        "segment_lengths_m": {c.name: {k: _r(v) for k, v in c.lengths.items()}
                              for c in s.params.chains},
        "segment_factors": {c: {k: _r(v) for k, v in f.items()}
                            for c, f in s.segment_factors.items()},
        "base_factors": {c: _r(v) for c, v in s.base_factors.items()},
        "base_xyz_m": {c.name: [_r(v) for v in c.base_xyz] for c in s.params.chains},
        "reference_angles_rad": {d: _r(v) for d, v in zip(DOF_NAMES, s.q_ref, strict=True)},
        "reference_angles_deg": {d: _r(v, 6) for d, v in
                                 zip(DOF_NAMES, np.rad2deg(s.q_ref), strict=True)},
        "marker_offsets_m": {m.name: [_r(v) for v in m.offset] for m in s.markerset.markers},
        "marker_links": {m.name: m.link for m in s.markerset.markers},
        "palm_markers": list(s.markerset.palm),
        "glove": None if s.glove is None else s.glove.to_dict(),
        **({} if s.side is None else {"side": s.side}),
        "files": {"urdf": "model.urdf", "markers": "markers.yaml"},
        "note": "SYNTHETIC subject; the pipeline must NOT be given these files (it "
                "calibrates from the reference trial); they are the truth to compare with",
    }


def _trial_truth(ds: SynthDataset, t: SynthTrial) -> dict:
    rate = ds.profile.rate_hz
    subj = ds.subjects[t.subject]
    fr = t.static_frames
    out = {
        "subject": t.subject, "role": t.role, "object": t.object, "file": t.file,
        "format": t.fmt, "truth_csv": f"truth/{t.trial}.csv",
        "glove": f"glove/{t.trial}.csv" if t.glove is not None else None,
        "rate_hz": rate, "n_frames": int(t.markers.n_frames), "duration_s": _r(t.time[-1]),
        "hold_start_s": _r(t.hold_start_s), "hold_end_s": _r(t.hold_end_s),
        "static_window": {"start_s": _r(t.time[fr[0]]), "end_s": _r(t.time[fr[-1]]),
                          "n_samples": len(fr), "frames": [int(f) for f in fr]},
        "static_posture_deg": {d: _r(v, 6) for d, v in
                               zip(DOF_NAMES, np.rad2deg(t.static_posture), strict=True)},
        "gaps": [{"marker": g.marker, "start_frame": g.start, "length_frames": g.length,
                  "start_s": _r(g.start / rate), "length_s": _r(g.length / rate),
                  "kind": g.kind} for g in t.gaps],
        "outliers": [{"marker": o.marker, "frame": o.frame, "time_s": _r(o.frame / rate),
                      "displacement_mm": [_r(v * 1e3, 6) for v in o.displacement],
                      "magnitude_mm": _r(np.linalg.norm(o.displacement) * 1e3, 6)}
                     for o in t.outliers],
        "noise_sd_mm": ds.profile.noise_mm,
        "glove_H_V_per_rad": (None if t.glove is None or subj.glove is None else
                              [[_r(v) for v in row] for row in subj.glove.H]),
    }
    if t.artefacts is not None:  # realistic profile only (the other truths stay as they were)
        out["artefacts"] = t.artefacts
    return out


def _manifest(ds: SynthDataset) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    sided = any(s.side is not None for s in ds.subjects.values())  # subjects profile
    w.writerow(MANIFEST_COLUMNS + (("side",) if sided else ()))
    for t in ds.trials:
        side = ds.subjects[t.subject].side
        w.writerow([t.subject, t.trial, t.file, t.role, t.object,
                    f"glove/{t.trial}.csv" if t.glove is not None else "", "", ""]
                   + ([side or "right"] if sided else []))
    return out.getvalue()


def _readme(ds: SynthDataset, command: str) -> str:
    p = ds.profile
    if p.name == "subjects":
        return _readme_subjects(ds, command)
    n_ref = len(ds.by_role("reference"))
    n_g, n_v = len(ds.by_role("grasp")), len(ds.by_role("validation"))
    rate_note = (f"**Marker rate: {p.rate_hz:g} Hz.**" if p.rate_hz == 480 else
                 f"**Marker rate: {p.rate_hz:g} Hz -- REDUCED from the paper's (and the "
                 "generator's default) 480 Hz to keep this dataset small.**")
    fmts = sorted({t.fmt for t in ds.trials})
    return f"""# SYNTHETIC hand motion-capture dataset

**Everything in this folder is SYNTHETIC**: generated by `mocap2joints synth`, not
recorded from any person.  It stands in for the paper's recordings (Bianchi, Salaris,
Bicchi), which cannot be downloaded.

- command: `{command}`
- seed: {ds.seed}
- profile: `{p.name}`
- mocap2joints version: {__version__}
- {rate_note}
- trials: {n_ref} reference, {n_g} grasp (subject S1), {n_v} validation (subject S2,
  with a simulated glove); formats: {', '.join(fmts)}

## Layout

```
manifest.csv      subject,trial,file,role,object,glove,markerset,model
                  (paths relative to this folder; empty markerset/model = bundled
                  19-marker set and 15-DoF hand: the pipeline calibrates each subject)
trials/<trial>.c3d|.trc   measured markers in the capture frame S_MC [mm in the files]
glove/<trial>.csv         simulated glove: time [s], G1..G5 [V] (validation trials, and
                          S2_ref = the glove's reading at the reference pose)
truth/<trial>.csv         true joint angles per frame [deg, rounded to 0.01], relative
                          to the subject's reference pose (q - q_ref); DoF order TR TA
                          TM TI IA IM IP MM MP RA RM RP LA LM LP
truth/subjects/<S>/model.urdf, markers.yaml, truth.json   true hand, marker set,
                          segment lengths [m], reference angles [rad, deg], size factor
truth/trials.json         per trial: hold start/end [s], injected gaps and outliers,
                          static window and true static posture [deg], glove true H
truth/dataset.json        seed, profile, latent posture model, objects
```

## How it was made

- Subjects: S1 (prior subject) and S2 (validation subject), the bundled hand scaled by
  an overall size factor and per-segment factors in [0.9, 1.1]; markers keep their
  fractions along each segment.  True reference ("offset") angles: flexions within
  +-8 deg, abductions +-5 deg, thumb +-10 deg.
- Reference trials: fingers at the reference pose with 0.2 deg tremor,
  {p.reference_s:g} s; the palm reaches and turns during the first
  {p.reference_move_s:g} s, then drifts slowly.
- Grasp / validation trials: open hand for {p.pre_s:g} s, min-jerk approach over
  {p.approach_s:g} s, static hold of {p.hold_s:g} s with {p.tremor_deg:g} deg low-passed
  tremor.  Postures from a latent-synergy model (4 synergies + 2.5 deg residual, see
  `truth/dataset.json`), resampled (never clipped) to stay inside the joint limits.
  The palm moves 0.10-0.20 m and turns 20-30 deg during the approach, then drifts.
- Markers: Gaussian noise {p.noise_mm:g} mm (sd per coordinate, every marker); short
  occlusions (10-40 ms) and long ones (200-500 ms, never inside the final
  {p.static_window_s:g} s) on finger markers; a few single-frame outliers (10-20 mm) on
  finger markers.  All recorded in `truth/trials.json`.
- Static postures: mean of {p.static_samples} samples equally spaced over the final
  {p.static_window_s:g} s of each trial (the paper's window).
- Glove (S2): 5 sensors, each a weighted sum of joints with tanh saturation, 2 deg
  backlash (hysteresis), an offset and Gaussian noise (5 % of amplitude); see
  `truth/subjects/S2/truth.json`.  The readings include a constant offset per sensor.
"""


def _readme_subjects(ds: SynthDataset, command: str) -> str:
    p = ds.profile
    sides = ", ".join(f"{s.name} {s.side} ({s.size_factor:.3f} x)" for s in ds.subjects.values())
    return f"""# SYNTHETIC hand motion-capture dataset: subjects that look like real ones

**Everything in this folder is SYNTHETIC**: generated by `mocap2joints synth`, not
recorded from any person.

- command: `{command}`
- seed: {ds.seed}
- profile: `{p.name}`
- mocap2joints version: {__version__}
- **Marker rate: {p.rate_hz:g} Hz.**
- subjects (side, size factor): {sides}

## Layout

```
manifest.csv      subject,trial,file,role,object,glove,markerset,model,side
                  per subject: <S>_ref (reference: the hand at rest), <S>_rom (role rom:
                  each finger flexes and spreads, the thumb circles), <S>_g001... (grasp)
trials/<trial>.c3d|.trc   measured markers in the capture frame S_MC [mm in the files]
truth/<trial>.csv         true joint angles per frame [deg, rounded to 0.01], relative
                          to the subject's rest pose (q - q_ref)
truth/subjects/<S>/model.urdf, markers.yaml, truth.json   true hand, true (misplaced)
                          markers, segment lengths [m], rest angles [rad, deg], side
truth/trials.json         per trial: hold start/end [s], injected gaps and outliers
truth/dataset.json        seed, profile, latent posture model, objects
```

## How it was made

- Hands: the bundled hand scaled by a size factor in [0.85, 1.15], per-segment factors
  in [0.9, 1.1], chain bases shifted by up to 3 mm; every marker (palm markers
  included) misplaced by U(-2, 2) mm per coordinate from where the marker set says.
- Natural rest pose (the zero of every output): thumb TM 30-50 deg, finger MCPs
  0-35 deg (see `truth/subjects/<S>/truth.json`).
- The left-handed subject's recordings are the mirror image (y -> -y) of a right
  hand; calibrate it with `--side left` (the manifest's `side` column says so).
- Reference trials: rest pose with {p.reference_tremor_deg:g} deg tremor,
  {p.reference_s:g} s, the palm moving during the first {p.reference_move_s:g} s.
  ROM trials: 6 s.  Grasps: latent-synergy postures, min-jerk approach, {p.hold_s:g} s
  hold with {p.tremor_deg:g} deg tremor.
- Markers: Gaussian noise {p.noise_mm:g} mm (sd per coordinate), short occlusions and
  a few outliers on finger markers (recorded in `truth/trials.json`).
"""


def _stale(out: Path, written: set[Path]) -> list[Path]:
    stale = []
    for sub, patterns in _OWNED:
        for pat in patterns:
            stale += [p for p in (out / sub).glob(pat) if p.resolve() not in written]
    return sorted(stale)


def write_dataset(ds: SynthDataset, out_dir: str | Path, /, *, force: bool = False,
                  command: str | None = None) -> dict[str, int]:
    """Write ``ds`` into ``out_dir`` (layout in :mod:`mocap2joints.synth`).

    Parameters
    ----------
    ds : SynthDataset
        The dataset (from :func:`~mocap2joints.synth.synthesize`).
    out_dir : str or Path
        Target folder; created if missing.
    force : bool
        Write into a non-empty folder (files of a previous synthetic dataset under
        ``trials/``, ``glove/`` and ``truth/`` that this dataset does not contain are
        removed).
    command : str, optional
        The command that made the dataset (recorded in README.md and dataset.json).

    Returns
    -------
    dict
        ``{"files": n, "bytes": total}`` of what was written.

    Raises
    ------
    ConfigError
        ``out_dir`` is not empty (or is a file) and ``force`` is false.
    """
    out = Path(out_dir)
    _check_target(out, force=force)
    command = command or f"mocap2joints.synth.synthesize({ds.seed}, {ds.profile.name!r})"
    written: list[Path] = []

    def text(rel: str, content: str) -> None:
        path = out / rel
        atomic_write_text(path, content)
        written.append(path)

    for t in ds.trials:
        path = out / t.file
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_recording(path, t)
        written.append(path)
        text(f"truth/{t.trial}.csv", _truth_csv(t))
        if t.glove is not None:
            text(f"glove/{t.trial}.csv", _glove_csv(t, t.glove))
    for s in ds.subjects.values():
        base = f"truth/subjects/{s.name}"
        text(f"{base}/model.urdf", s.urdf)
        text(f"{base}/markers.yaml", f"# SYNTHETIC true marker set of subject {s.name} "
             "(offsets [m] in the links of model.urdf)\n" + s.markerset.to_yaml())
        text(f"{base}/truth.json", json.dumps(_subject_truth(s), indent=2) + "\n")
    trials = {t.trial: _trial_truth(ds, t) for t in ds.trials}
    text("truth/trials.json", json.dumps(trials, indent=1) + "\n")
    text("truth/dataset.json", json.dumps(_dataset_meta(ds, command), indent=2) + "\n")
    text("manifest.csv", _manifest(ds))
    text("README.md", _readme(ds, command))
    done = {p.resolve() for p in written}
    for p in _stale(out, done):
        log.info("synth: removing stale %s", p)
        p.unlink()
    size = sum(p.stat().st_size for p in written)
    log.info("synth: wrote %d files (%.1f MB) to %s", len(written), size / 1e6, out)
    return {"files": len(written), "bytes": int(size)}


def _check_target(out: Path, *, force: bool) -> None:
    """Refuse a target that is a file, or a non-empty folder (unless ``force`` on a dataset)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"synth output {out} exists and is not a folder; choose a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise ConfigError(f"synth output folder {out} is not empty; choose an empty or new "
                              "folder, or pass --force to overwrite")
        if not _is_synthetic_dataset(out):
            # --force deletes stale trial files: only ever in a folder synth itself made
            raise ConfigError(f"synth output folder {out} is not empty and is not a synthetic "
                              "dataset written by `mocap2joints synth` (no truth/dataset.json "
                              "saying synthetic); refusing to overwrite it even with --force")


def _write_recording(path: Path, t) -> None:
    """Write trial ``t``'s markers in its format, as that capture system exports them."""
    from mocap2joints.io import write_markers
    from mocap2joints.io.motive import write_motive
    from mocap2joints.io.nexus import write_nexus
    from mocap2joints.io.trc import write_trc

    if t.fmt == "trc_comma":  # a TRC re-saved comma-separated by a spreadsheet
        write_trc(path, t.markers, units="mm", sep=",")
    elif t.fmt == "motive":  # as Motive exports: a rigid body, an unlabelled marker
        write_motive(path, t.markers, units="mm", rigid_body=True, unlabelled=1)
    elif t.fmt == "nexus":  # as Nexus exports: a force-plate Devices block first
        write_nexus(path, t.markers, units="mm", devices=True)
    else:
        write_markers(path, t.markers, fmt=t.fmt, units="mm")


def _dataset_meta(ds: SynthDataset, command: str) -> dict:
    """``truth/dataset.json``: how the dataset was made."""
    return {"synthetic": True, "seed": ds.seed, "command": command, "version": __version__,
            "profile": asdict(ds.profile), "dof_names": list(DOF_NAMES),
            "units": {"angles": "deg in tables, rad where named", "lengths": "m (mm in "
                      "recordings)", "time": "s", "glove": "V (arbitrary)"},
            "latent_model": ds.latent.to_dict(), "objects": list(OBJECTS)}


def _is_synthetic_dataset(folder: Path) -> bool:
    """True when ``folder`` holds a dataset written by this generator."""
    import json

    try:
        meta = json.loads((folder / "truth" / "dataset.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("synthetic") is True
