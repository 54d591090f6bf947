"""An interactive, self-contained HTML view of one trial (``mocap2joints view``).

The page shows, frame by frame, the measured markers and the model's markers and bones
at the fitted angles, in the palm frame S_H or the capture (lab) frame S_MC, the
measured markers coloured by their IK residual and drawn by what the pipeline did to
the sample (measured, filled, removed spike), and the joint angles over time with the
current frame marked and a band where frames did not converge.

How the data gets to the page: :func:`build_view` runs the trial through the
pipeline (:func:`mocap2joints.pipeline.process_markers`, the same call as ``convert``)
or takes the angles of a table written by ``convert``, decimates it to ``fps`` frames
per second and returns a :class:`TrialView` (plain arrays, SI units inside).
:func:`write_view_html` stores those arrays once, as little-endian int16 (a
documented scale per array, ``-32768`` = missing) in base64 inside one JSON block,
with plotly.js inline and a small script that draws frame ``k`` from them
(``Plotly.restyle``): no per-frame figure copies, no server, no network.

Positions on the page are in mm, angles in degrees, residuals in mm.
"""

from __future__ import annotations

import base64
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, cast

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.calibration.subject import Subject
from mocap2joints.config import Settings
from mocap2joints.errors import ConfigError, DimensionError, NoUsableFramesError
from mocap2joints.ik.robust import refill_rejected
from mocap2joints.io.files import json_default
from mocap2joints.kinematics.markerset import match_labels
from mocap2joints.preprocess.filtering import smooth
from mocap2joints.preprocess.frames import apply_transform, kabsch, register_palm
from mocap2joints.preprocess.gaps import fill_gaps, remove_spikes
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["TrialView", "build_view", "write_view_html", "page_payload", "decimate",
           "STATE_CODES", "DEFAULT_FPS", "plotly_available"]

#: Frames per second drawn by default (``--fps``).
DEFAULT_FPS = 30.0

#: Per-sample state of a measured marker on the page (``TrialView.state``); ``rejected``:
#: rejected by robust IK (its raw sample is drawn apart; the IK used a filled value, or
#: none when the gap could not be filled).
STATE_CODES = {"measured": 0, "filled": 1, "spike_filled": 2, "missing": 3, "rejected": 4}

_MISSING_I16 = -32768
_I16_MAX = 32000


@dataclass(frozen=True, eq=False)
class TrialView:
    """What the page draws, at the displayed frames (SI units).

    Attributes
    ----------
    trial, subject : str
        Trial file and subject name.
    frames : ndarray (F,) int
        Indices of the displayed frames in the trial: :func:`decimate`'s, every frame
        with a removed spike or a sample rejected by robust IK, and the first frame of
        every repaired swap.
    time : ndarray (F,)
        Their times [s].
    measured : ndarray (F, M, 3)
        Measured markers in S_MC [m] after spike removal, gap filling and the robust
        IK's swap repair (what the pipeline used; at a ``rejected`` sample its raw
        position); NaN where missing.
    state : ndarray (F, M) int8
        :data:`STATE_CODES` of each measured sample.
    rejected : ndarray (R, 3) int and ndarray (R, 3) float
        ``rejected_index`` rows ``(k, m, frame)`` and ``rejected_pos`` (raw S_MC
        position [m]) of removed spikes at displayed frames.
    swap_pair : ndarray (F, 2) int
        The two marker indices whose labels robust IK exchanged back at each displayed
        frame (``-1`` where none, or where the angle table does not record it).
    T_lab_palm : ndarray (F, 4, 4)
        Palm frame S_H -> S_MC; NaN where the palm was not registered.
    model_markers : ndarray (F, M, 3)
        Model markers in S_H [m] at the fitted angles (palm correction applied); NaN
        where a DoF they depend on is undetermined.
    model_points : ndarray (F, P, 3)
        Bone end points in S_H [m] (link origins, and finger tips).
    point_names : tuple of str
        What each of ``model_points`` is: a link name (its origin) or ``"<link> tip"``.
    bones : tuple of (int, int)
        Segments as index pairs into ``model_points``.
    residual_mm : ndarray (F, M)
        Marker residuals [mm] (NaN: marker not used).
    angles : ndarray (F, D)
        Joint angles [rad] as the output table has them (relative to the reference
        pose when calibrated).
    converged : ndarray (F,) bool
        Every trial frame from this displayed frame to the next one converged.
    dof_names, marker_names : tuple of str
    info : dict
        Header: rate, fps, source of the angles, summary figures, the trial's status
        and its reasons, robust IK's swaps and rejected samples, units.
    events : dict
        Flags at the trial's full rate, for the strip above the angles: ``spike_t``
        [s] and ``spike_m`` (marker index) of every removed spike, ``filled`` and
        ``missing``: time intervals [s] of frames with a filled / missing marker sample;
        ``rejected``, ``swapped`` and ``at_limit``: intervals of frames with a sample
        rejected by robust IK, a repaired label swap, a DoF held at a joint limit
        (``None`` when the angle table has no such column).
    """

    trial: str
    subject: str
    frames: np.ndarray
    time: np.ndarray
    measured: np.ndarray
    state: np.ndarray
    rejected_index: np.ndarray
    rejected_pos: np.ndarray
    T_lab_palm: np.ndarray
    model_markers: np.ndarray
    model_points: np.ndarray
    point_names: tuple[str, ...]
    bones: tuple[tuple[int, int], ...]
    residual_mm: np.ndarray
    angles: np.ndarray
    converged: np.ndarray
    dof_names: tuple[str, ...]
    marker_names: tuple[str, ...]
    info: dict[str, Any] = field(default_factory=dict)
    events: dict[str, Any] = field(default_factory=dict)
    swap_pair: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        """Displayed frames F."""
        return int(self.frames.size)


def plotly_available() -> bool:
    """Whether the optional ``[viz]`` dependency (plotly) is installed."""
    import importlib.util

    return importlib.util.find_spec("plotly") is not None


def decimate(n_frames: int, rate_hz: float, fps: float) -> np.ndarray:
    """Indices of the frames shown at ``fps`` frames per second.

    Frame ``k`` of the page is trial frame ``round(k * rate_hz / fps)``; at ``fps >=
    rate_hz`` every frame is shown.  The last frame is always included.
    """
    if not (np.isfinite(fps) and fps > 0):
        raise ConfigError(f"--fps must be a positive number of frames per second, got {fps!r}")
    if n_frames <= 0:
        return np.zeros(0, dtype=np.int64)
    step = max(1.0, float(rate_hz) / float(fps))
    idx = np.unique(np.round(np.arange(0.0, n_frames, step)).astype(np.int64))
    idx = idx[idx < n_frames]
    if idx[-1] != n_frames - 1:
        idx = np.append(idx, n_frames - 1)
    return idx


# ----------------------------------------------------------------- building
def build_view(trial: str | Path, subject: Subject, /, *, settings: Settings | None = None,
               input_units: str | None = None, angles: JointAngleTable | None = None,
               angles_source: str | None = None, fps: float = DEFAULT_FPS) -> TrialView:
    """Process (or take the angles of) one trial and keep what the page draws.

    Parameters
    ----------
    trial : path
        Marker recording (C3D, TRC, Qualisys TSV, wide CSV).
    subject : Subject
        The model and zero offsets (as for ``convert``).
    settings : Settings, optional
        Processing settings (gaps, filter, palm, IK); the defaults of ``convert``.
    input_units : str, optional
        Length unit of the file when it does not say (``--input-units``).
    angles : JointAngleTable, optional
        Angles [rad] of this trial written by ``convert`` (``--angles``); without them
        the trial is solved here with :func:`~mocap2joints.pipeline.process_markers`.
    angles_source : str, optional
        Where ``angles`` came from (shown in the header).
    fps : float
        Displayed frames per second (the trial is decimated to it).

    Returns
    -------
    TrialView
    """
    from mocap2joints.io import read_markers
    from mocap2joints.pipeline import process_markers

    settings = settings or Settings()
    model = subject.model
    ms = model.markerset
    raw = read_markers(trial, units=input_units, keep_zeros=settings.gaps.keep_zeros)
    if raw.n_frames == 0:
        raise DimensionError(f"{trial}: the recording has no frames; there is nothing to view")
    sel = decimate(raw.n_frames, raw.rate_hz, fps)
    if angles is not None:
        _check_angles(angles, raw, subject, trial)
        result, given = None, angles
    else:
        result, given = process_markers(raw, subject, settings=settings), None
        if result.summary["status"] == "failed":  # as convert: nothing to draw
            raise NoUsableFramesError(result.summary["quality"]["reasons"][0], path=trial)

    # What the pipeline's preprocessing did to each sample (same functions, settings).
    matched, _extras = match_labels(ms, raw)
    del raw
    despiked, spikes = remove_spikes(matched, config=settings.gaps)
    filled, _report = fill_gaps(despiked, config=settings.gaps, spikes=spikes)
    n_t, n_m = filled.n_frames, filled.n_markers
    state = np.zeros((n_t, n_m), dtype=np.int8)
    state[filled.filled] = STATE_CODES["filled"]
    rej_rows = []
    for m, frames in enumerate(spikes.frames):
        state[frames, m] = np.where(filled.filled[frames, m], STATE_CODES["spike_filled"],
                                    STATE_CODES["missing"])
        rej_rows += [(int(f), m) for f in frames]
    state[~np.isfinite(filled.positions[:, :, 0])] = STATE_CODES["missing"]

    # what robust IK did (recorded by the pipeline in the table, never re-run here):
    # swapped labels exchanged back, as the IK saw them; rejected samples flagged
    table0 = result.table if result is not None else cast(JointAngleTable, given)
    robust = _robust_flags(table0, tuple(model.marker_names), n_t)
    pair = robust["pair"]
    raw_pos = matched.positions
    if (pair >= 0).any():
        filled, state, rej_rows, raw_pos = _unswap(filled, state, rej_rows, pair, raw_pos)
    state[robust["rejected"]] = STATE_CODES["rejected"]

    # frames with a removed spike are shown too (their raw sample is drawn there), so
    # are those with a rejected sample and the first frame of every repaired swap
    spike_frames = np.concatenate([np.asarray(f, np.int64) for f in spikes.frames] or
                                  [np.zeros(0, np.int64)])
    sel = np.union1d(sel, spike_frames).astype(np.int64)
    sel = np.union1d(sel, robust["show"]).astype(np.int64)
    t_full = filled.time
    events = {
        "spike_t": [float(t_full[f]) for f, _m in sorted(rej_rows)],
        "spike_m": [int(m) for _f, m in sorted(rej_rows)],
        "filled": _bands(t_full, ~np.any(filled.filled, axis=1))[0],
        "missing": _bands(t_full, np.all(np.isfinite(filled.positions[:, :, 0]), axis=1))[0],
        # per frame (the quality columns): there with or without the per-marker flags
        **{key: None if robust[col] is None else _bands(t_full, ~robust[col])[0]
           for key, col in (("rejected", "rejected_frames"), ("swapped", "swapped"),
                            ("at_limit", "at_limit"))},
    }
    sub = MarkerTrajectories(filled.positions[sel], filled.names, filled.rate_hz,
                             time=filled.time[sel], filled=filled.filled[sel])
    palm = register_palm(sub, ms.palm, ms.offsets[ms.palm_indices], config=settings.palm,
                         weights=ms.weights[ms.palm_indices])
    T_lab_palm = np.full((sel.size, 4, 4), np.nan)
    ok = palm.ok
    if ok.any():
        R = palm.T_H_MC[ok, :3, :3]
        t = palm.T_H_MC[ok, :3, 3]
        T_lab_palm[ok, :3, :3] = np.swapaxes(R, 1, 2)
        T_lab_palm[ok, :3, 3] = -np.einsum("tji,tj->ti", R, t)
        T_lab_palm[ok, 3] = (0.0, 0.0, 0.0, 1.0)

    links, tips, bones, point_dofs, marker_dofs = _skeleton(model)
    if result is not None:
        ik = result.ik
        table = result.table
        q = ik.angles[sel]
        C = ik.root_pose[sel] if ik.root_pose is not None else None
        residual: np.ndarray | None = ik.residuals_mm[sel]
        converged_full = np.asarray(table.quality["converged"], dtype=bool)
        summary = dict(result.summary)
        info_source = "solved by the pipeline (same settings as convert)"
    else:
        table = cast(JointAngleTable, given)  # (given whenever nothing was solved)
        q = table.angles[sel] + subject.zero_offsets[None, :]  # output = q - zero_offsets
        C = None
        residual = None
        conv = table.quality.get("converged")
        converged_full = (np.asarray(conv, dtype=bool) if conv is not None
                          else np.ones(table.n_frames, dtype=bool))
        summary = _table_summary(table)
        info_source = f"from {angles_source or 'an angle table'}"
    mm, pts = _forward(model, q, links, tips, point_dofs, marker_dofs)
    if result is None:
        # the markers the IK saw: palm frame, then the pre-filter, on the whole trial
        # (the filter needs the neighbours of the shown frames)
        reg = register_palm(filled, ms.palm, ms.offsets[ms.palm_indices],
                            config=settings.palm, weights=ms.weights[ms.palm_indices])
        seen = reg.markers
        if robust["rejected"].any():  # as the pipeline: rejected samples refilled, flagged
            seen = refill_rejected(seen.replace(positions=np.where(
                robust["rejected"][:, :, None], np.nan, seen.positions)), robust["rejected"],
                T_H_MC=reg.T_H_MC, config=settings.gaps)
        del reg
        meas_palm = smooth(seen, config=settings.filter).positions[sel]
        del seen
        # the table has no palm correction: fit it as joint palm estimation does (rigid
        # motion of the model onto all the markers, at the table's angles), unless the
        # table (or, for a table that does not say, --palm) says kabsch: no correction
        if table.meta.get("palm_method", settings.palm.method) != "kabsch":
            R, t, _rms, _n = kabsch(mm, meas_palm, ms.weights)
            C = np.full((sel.size, 4, 4), np.nan)
            good = np.isfinite(R).all(axis=(1, 2))
            C[good, :3, :3] = R[good]
            C[good, :3, 3] = t[good]
            C[good, 3] = (0.0, 0.0, 0.0, 1.0)
    if C is not None:
        mm = apply_transform(C, mm)
        pts = apply_transform(C, pts)
    if residual is None:
        residual = 1e3 * np.linalg.norm(mm - meas_palm, axis=2)
    conv_bin = np.minimum.reduceat(converged_full.astype(np.int8), sel).astype(bool) \
        if sel.size else np.zeros(0, bool)

    rej = np.array(rej_rows, dtype=np.int64).reshape(-1, 2)
    pos_in_sel = {int(f): k for k, f in enumerate(sel)}
    keep = [i for i, (f, _m) in enumerate(rej) if int(f) in pos_in_sel]
    rej = rej[keep]
    rejected_index = np.column_stack([[pos_in_sel[int(f)] for f in rej[:, 0]], rej[:, 1],
                                      rej[:, 0]]).astype(np.int64).reshape(-1, 3)
    rejected_pos = (raw_pos[rej[:, 0], rej[:, 1]] if rej.size
                    else np.zeros((0, 3)))

    info = {
        "rate_hz": float(filled.rate_hz),
        "trial_frames": int(n_t),
        "duration_s": float(filled.time[-1] - filled.time[0]) if n_t else 0.0,
        "fps": float(fps),
        "angles": info_source,
        "zero": table.meta.get("zero") or ("angles relative to the subject's reference pose"
                                           if subject.calibrated else "model angles"),
        "palm_method": table.meta.get("palm_method", settings.palm.method),
        "summary": summary,
        "spikes_removed": int(spikes.total),
        "samples_filled": int(filled.filled.sum()),
        "palm_flagged_frames_shown": int((~ok).sum()),
        "max_marker_mm": float(settings.ik.max_marker_mm),
        **_status(result, table, settings, robust),
    }
    return TrialView(
        trial=str(trial), subject=subject.name, frames=sel, time=filled.time[sel],
        measured=filled.positions[sel], state=state[sel], rejected_index=rejected_index,
        rejected_pos=rejected_pos, T_lab_palm=T_lab_palm, model_markers=mm, model_points=pts,
        point_names=tuple(links) + tuple(f"{ln} tip" for ln, _x in tips), bones=tuple(bones),
        residual_mm=residual, angles=table.angles[sel],
        converged=conv_bin, dof_names=tuple(model.dof_names),
        marker_names=tuple(model.marker_names), info=info, events=events,
        swap_pair=pair[sel])


def _runs_mask(runs, n: int) -> np.ndarray:
    """(n,) bool: True inside the ``[start, stop)`` runs of frames."""
    out = np.zeros(n, bool)
    for a, b in runs:
        out[max(0, int(a)):min(n, int(b))] = True
    return out


def _robust_flags(table: JointAngleTable, names: tuple[str, ...], n_t: int) -> dict[str, Any]:
    """What robust IK did, from the table the pipeline wrote (full trial rate).

    Per marker (``meta["robust_flags"]``, written by the pipeline; absent from ``.mot``
    and older tables): ``rejected`` (T, M) bool and ``pair`` (T, 2) int (``-1``: no
    swap); per frame (the quality columns): ``rejected_frames``, ``swapped`` and
    ``at_limit`` (T,) bool, or ``None`` when the table has no such column.
    """
    q, flags = table.quality, table.meta.get("robust_flags")
    rejected = np.zeros((n_t, len(names)), bool)
    pair = np.full((n_t, 2), -1, np.int64)
    show: list[int] = []
    index = {n: i for i, n in enumerate(names)}
    if isinstance(flags, dict):
        for name, runs in (flags.get("rejected") or {}).items():
            if name in index:
                rejected[:, index[name]] |= _runs_mask(runs, n_t)
        for sw in flags.get("swaps") or []:
            a, b = (index.get(n, -1) for n in sw["markers"])
            if a >= 0 and b >= 0:
                pair[_runs_mask([sw["frames"]], n_t)] = (a, b)
                show.append(min(int(sw["frames"][0]), n_t - 1))
    show += np.flatnonzero(rejected.any(axis=1)).tolist()

    def col(key: str) -> np.ndarray | None:
        return np.asarray(q[key]).astype(float) > 0 if key in q else None

    swapped = col("swapped")
    if swapped is None and isinstance(flags, dict):
        swapped = np.asarray((pair >= 0).all(axis=1))
    return {"per_marker": isinstance(flags, dict), "rejected": rejected, "pair": pair,
            "show": np.array(sorted(set(show)), np.int64), "swapped": swapped,
            "rejected_frames": col("rejected"), "at_limit": col("at_limit"),
            "counts": {k: (np.asarray(q[k]).astype(np.int64) if k in q else None)
                       for k in ("rejected", "at_limit")},
            "swaps": None if not isinstance(flags, dict) else list(flags.get("swaps") or [])}


def _unswap(filled: MarkerTrajectories, state: np.ndarray, rej_rows: list, pair: np.ndarray,
            raw: np.ndarray):
    """Markers, states, spike rows and raw samples with the repaired swaps' labels exchanged back."""
    pos, fl = filled.positions.copy(), filled.filled.copy()
    st, raw = state.copy(), raw.copy()
    perm = np.tile(np.arange(filled.n_markers), (filled.n_frames, 1))
    for f in np.flatnonzero((pair >= 0).all(axis=1)):
        a, b = pair[f]
        perm[f, [a, b]] = perm[f, [b, a]]
        pos[f, [a, b]] = pos[f, [b, a]]
        fl[f, [a, b]] = fl[f, [b, a]]
        st[f, [a, b]] = st[f, [b, a]]
        raw[f, [a, b]] = raw[f, [b, a]]
    back = np.argsort(perm, axis=1)  # file label m is shown as marker back[f, m]
    rows = [(f, int(back[f, m])) for f, m in rej_rows]
    return filled.replace(positions=pos, filled=fl), st, rows, raw


def _status(result, table: JointAngleTable, settings: Settings, robust: dict[str, Any]
            ) -> dict[str, Any]:
    """Header figures: the trial's status and reasons, swaps, rejected samples, limits."""
    from mocap2joints.pipeline import trial_quality

    if result is not None:
        s = result.summary
        status, reasons = s.get("status"), list((s.get("quality") or {}).get("reasons") or [])
        origin = "the pipeline"
    else:  # the same rule as the pipeline, on the table's own columns
        ts = _table_summary(table)
        if "converged" in table.quality and "rms_mm" in table.quality:
            status, reasons = trial_quality(ts, settings.quality)
            if table.n_frames and not np.asarray(table.quality["converged"], bool).any():
                status = "failed"
                reasons.insert(0, f"no usable frame: 0 of {table.n_frames} frames converged")
            origin = "the table's quality columns"
        else:
            status, reasons, origin = None, [], "n/a (the table has no quality columns)"
    c = robust["counts"]
    return {
        "status": status, "status_reasons": reasons, "status_from": origin,
        "swaps": None if robust["swaps"] is None else len(robust["swaps"]),
        "swap_pairs": None if robust["swaps"] is None else
        sorted({" <-> ".join(sw["markers"]) for sw in robust["swaps"]}),
        "swapped_frames": None if robust["swapped"] is None else int(robust["swapped"].sum()),
        "rejected_samples": None if c["rejected"] is None else int(c["rejected"].sum()),
        "rejected_frames": None if c["rejected"] is None else int((c["rejected"] > 0).sum()),
        "at_limit_frames": None if c["at_limit"] is None else int((c["at_limit"] > 0).sum()),
        "per_marker_flags": bool(robust["per_marker"]),
    }


def _check_angles(angles: JointAngleTable, raw: MarkerTrajectories, subject: Subject,
                  trial) -> None:
    """An angle table must be of this trial (frames), model (DoFs) and subject (zero).

    The model digest and zero offsets are checked when the table records them (CSV and
    Parquet from ``convert`` do; ``.mot`` does not).
    """
    model = subject.model
    dofs = tuple(model.dof_names)
    if tuple(angles.dof_names) != dofs:
        raise DimensionError(
            f"--angles: the table's DoFs ({', '.join(angles.dof_names)}) are not the model's "
            f"({', '.join(dofs)}); give the table converted with this model")
    if angles.n_frames != raw.n_frames:
        raise DimensionError(
            f"--angles: the table has {angles.n_frames} frames, {trial} has {raw.n_frames}; "
            "give the table converted from this trial")
    source = Path(str(angles.meta.get("source") or ""))  # the recording convert read
    if source.suffix.lower() in (".c3d", ".trc", ".tsv", ".csv") and source.name != Path(trial).name:
        raise ConfigError(
            f"--angles: the table was converted from {source.name}, not from "
            f"{Path(trial).name}; give the table converted from this trial")
    digest = angles.meta.get("model_digest")
    if digest and digest != model.digest:
        raise ConfigError(
            f"--angles: the table was converted with another model or marker set (digest "
            f"{str(digest)[:12]}, this one {model.digest[:12]}); give the same --subject or "
            "--model/--markers as convert")
    zero = angles.meta.get("zero_offsets_rad")
    if zero is not None and (np.shape(zero) != subject.zero_offsets.shape
                             or not np.allclose(zero, subject.zero_offsets, rtol=0, atol=1e-9)):
        raise ConfigError(
            "--angles: the table is relative to another reference pose (its zero offsets are "
            f"not subject {subject.name}'s); give the same --subject as convert")


def _table_summary(table: JointAngleTable) -> dict[str, Any]:
    q = table.quality
    out: dict[str, Any] = {"frames": int(table.n_frames)}
    if "converged" in q:
        out["converged_pct"] = float(100.0 * np.asarray(q["converged"], bool).mean()) \
            if table.n_frames else 0.0
    if "palm_ok" in q:
        out["palm_flagged_frames"] = int((~np.asarray(q["palm_ok"], bool)).sum())
    if "rms_mm" in q:
        r = np.asarray(q["rms_mm"], float)
        r = r[np.isfinite(r)]
        out["residual_rms_mm"] = {k: float(np.percentile(r, p)) if r.size else None
                                  for k, p in (("p50", 50), ("p95", 95), ("max", 100))}
    return out


def _skeleton(model):
    """Links to draw, tip points, bones and which DoFs each point depends on.

    Returns ``links`` (link names whose origins are points), ``tips`` (``(link, x)``:
    a point ``x`` [m] along the link's x axis, for leaf links carrying markers),
    ``bones`` (index pairs), ``point_dofs`` and ``marker_dofs`` (lists of DoF indices).
    """
    root = ET.fromstring(model.urdf_text.encode())
    parent: dict[str, tuple[str, str]] = {}
    for j in root.iter("joint"):
        p, c = j.find("parent"), j.find("child")
        if p is not None and c is not None:
            parent[c.get("link", "")] = (p.get("link", ""), j.get("name", ""))
    names = [ln.get("name", "") for ln in root.iter("link")]
    dof_index = {d: i for i, d in enumerate(model.dof_names)}

    def dofs_of(link: str) -> list[int]:
        out = []
        while link in parent:
            link, joint = parent[link]
            if joint in dof_index:
                out.append(dof_index[joint])
        return out

    links = list(names)
    index = {n: i for i, n in enumerate(links)}
    bones = [(index[p], index[c]) for c, (p, _j) in parent.items() if p in index and c in index]
    children = {p for p, _j in parent.values()}
    tips = []
    for spec in model.markerset.markers:
        if spec.link not in children:
            x = float(spec.offset[0])
            prev = next((i for i, (ln, _x) in enumerate(tips) if ln == spec.link), None)
            if prev is None:
                tips.append((spec.link, x))
            elif x > tips[prev][1]:
                tips[prev] = (spec.link, x)
    tips = [(ln, x) for ln, x in tips if x > 0 and ln in index]
    for k, (ln, _x) in enumerate(tips):
        bones.append((index[ln], len(links) + k))
    point_dofs = [dofs_of(n) for n in links] + [dofs_of(ln) for ln, _x in tips]
    marker_dofs = [dofs_of(s.link) for s in model.markerset.markers]
    return links, tips, bones, point_dofs, marker_dofs


def _forward(model, Q: np.ndarray, links, tips, point_dofs, marker_dofs):
    """Model markers (F, M, 3) and skeleton points (F, P, 3) in the model root frame [m].

    Undetermined DoFs (NaN) are evaluated at 0 only to run the kinematics; every point
    that depends on one is then set to NaN (not drawn), so nothing is invented.
    """
    F = Q.shape[0]
    P = len(links) + len(tips)
    markers = np.full((F, model.n_markers, 3), np.nan)
    points = np.full((F, P, 3), np.nan)
    bad = ~np.isfinite(Q)
    specs = model.markerset.markers
    m_link = [s.link for s in specs]
    m_off = np.array([s.offset for s in specs], float).reshape(-1, 3)
    for k in range(F):
        tf = model.link_transforms(np.where(bad[k], 0.0, Q[k]))
        # a marker is its link's frame plus its offset in that frame
        R = np.stack([tf[ln][:3, :3] for ln in m_link])
        markers[k] = np.einsum("mij,mj->mi", R, m_off) + np.stack([tf[ln][:3, 3] for ln in m_link])
        for i, ln in enumerate(links):
            if ln in tf:
                points[k, i] = tf[ln][:3, 3]
        for j, (ln, x) in enumerate(tips):
            T = tf[ln]
            points[k, len(links) + j] = T[:3, 3] + x * T[:3, 0]
        if bad[k].any():
            nan_dofs = set(np.flatnonzero(bad[k]).tolist())
            for i, deps in enumerate(point_dofs):
                if nan_dofs.intersection(deps):
                    points[k, i] = np.nan
            for m, deps in enumerate(marker_dofs):
                if nan_dofs.intersection(deps):
                    markers[k, m] = np.nan
    return markers, points


# ------------------------------------------------------------------ writing
def _i16(a: np.ndarray, *, resolution: float) -> dict[str, Any]:
    """``a`` as base64 little-endian int16: ``value = int * scale``, -32768 = missing.

    ``scale`` is ``resolution`` unless the largest magnitude needs a coarser one.
    """
    a = np.asarray(a, dtype=float)
    finite = np.isfinite(a)
    peak = float(np.abs(a[finite]).max()) if finite.any() else 0.0
    scale = max(float(resolution), peak / _I16_MAX)
    q = np.full(a.shape, _MISSING_I16, dtype="<i2")
    q[finite] = np.round(a[finite] / scale).astype("<i2")
    return {"scale": scale, "shape": list(a.shape),
            "data": base64.b64encode(q.tobytes()).decode("ascii")}


def _f32(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype="<f4")
    return {"shape": list(a.shape), "data": base64.b64encode(a.tobytes()).decode("ascii")}


def _bands(time: np.ndarray, converged: Any, limit: int = 400) -> tuple[list, float]:
    """Time intervals [s] of not-converged displayed frames, at most ``limit`` of them.

    A run of not-converged frames ``k0..k1`` spans ``time[k0]`` to ``time[k1 + 1]``
    (the next displayed frame).  Beyond ``limit`` runs, the runs closest together are
    merged (the merging gap is returned [s], 0 when none were merged).
    """
    bad = ~np.asarray(converged, bool)
    if not bad.any():
        return [], 0.0
    d = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    end_t = np.append(time, time[-1] + (time[-1] - time[-2] if time.size > 1 else 0.0))
    t0, t1 = time[starts], end_t[stops]
    gap = 0.0
    if t0.size > limit:
        gaps = t0[1:] - t1[:-1]
        gap = float(np.sort(gaps)[t0.size - limit - 1])
        keep = np.concatenate([[True], gaps > gap])
        t1 = np.maximum.reduceat(t1, np.flatnonzero(keep))
        t0 = t0[keep]
    return [[float(a), float(b)] for a, b in zip(t0, t1, strict=True)], gap


def _json_safe(obj: Any) -> Any:
    """``obj`` with NaN / inf floats as None (JSON has no NaN) and numpy scalars as Python's."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def page_payload(view: TrialView) -> dict[str, Any]:
    """The JSON the page reads: every array once (see the module docstring)."""
    finite = view.measured[np.isfinite(view.measured[:, :, 0])]
    centre = np.median(finite, axis=0) if finite.size else np.zeros(3)
    T = view.T_lab_palm.copy()
    T[:, :3, 3] -= centre  # lab positions on the page are relative to the trial's centre
    info = _json_safe(view.info)
    bands, merged = _bands(view.time, view.converged)
    info["band_merge_gap_s"] = merged
    view_pair = (view.swap_pair if view.swap_pair is not None
                 else np.full((view.n_frames, 2), -1, np.int64))
    sw_k = np.flatnonzero((view_pair >= 0).all(axis=1))
    return {
        "trial": Path(view.trial).name, "trial_path": view.trial, "subject": view.subject,
        "dofs": list(view.dof_names), "markers": list(view.marker_names),
        "n_frames": view.n_frames, "frames": _f32(view.frames.astype(float)),
        "time": _f32(view.time),
        "lab_centre_mm": [float(v) for v in 1e3 * centre],
        "measured": _i16(1e3 * (view.measured - centre), resolution=0.05),
        "state": {"shape": list(view.state.shape),
                  "data": base64.b64encode(view.state.astype("i1").tobytes()).decode("ascii")},
        "state_codes": STATE_CODES,
        "T_lab_palm": _f32(np.concatenate([T[:, :3, :3].reshape(-1, 9), 1e3 * T[:, :3, 3]],
                                          axis=1)),
        "model_markers": _i16(1e3 * view.model_markers, resolution=0.05),
        "model_points": _i16(1e3 * view.model_points, resolution=0.05),
        "bones": [list(b) for b in view.bones],
        "residual": _i16(view.residual_mm, resolution=0.01),
        "angles": _i16(np.rad2deg(view.angles), resolution=0.01),
        "converged": [int(v) for v in view.converged],
        "rejected": {"k": view.rejected_index[:, 0].tolist(), "m": view.rejected_index[:, 1].tolist(),
                     "xyz": [[float(v) for v in r] for r in 1e3 * (view.rejected_pos - centre)]},
        "swaps": {"k": sw_k.tolist(), "a": view_pair[sw_k, 0].tolist(),
                  "b": view_pair[sw_k, 1].tolist()},
        "bands": bands,
        "events": _json_safe(view.events),
        "units": {"positions": "mm", "angles": "deg", "residual": "mm", "time": "s"},
        "info": info,
    }


def write_view_html(view: TrialView, path: str | Path, /) -> int:
    """Write the self-contained page (plotly.js inline) atomically; returns its size [bytes].

    Raises
    ------
    ConfigError
        When plotly (the ``[viz]`` extra) is not installed.
    """
    if not plotly_available():
        raise ConfigError("the view needs plotly: pip install 'mocap2joints[viz]'")
    from plotly.offline import get_plotlyjs

    from mocap2joints.io.atomic import atomic_path

    payload = json.dumps(page_payload(view), default=json_default, separators=(",", ":"),
                         allow_nan=False)
    js = resources.files("mocap2joints.evaluation").joinpath("_view.js").read_text("utf-8")
    css = resources.files("mocap2joints.evaluation").joinpath("_view.css").read_text("utf-8")
    payload = payload.replace("</", "<\\/")  # '</' would end the script element early
    title = _escape(f"{Path(view.trial).name} - mocap2joints view")
    html = (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{title}</title>\n<style>\n{css}</style>\n"
        f"<script>\n{get_plotlyjs()}\n</script>\n</head>\n<body>\n{_BODY}\n"
        f"<script type=\"application/json\" id=\"m2j-data\">{payload}"
        f"</script>\n<script>\n{js}\n</script>\n</body>\n</html>\n")
    out = Path(path)
    with atomic_path(out) as tmp:
        tmp.write_text(html, encoding="utf-8")
    return out.stat().st_size


def _escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


_BODY = """<header id="m2j-header"><h1 id="m2j-title"></h1><div id="m2j-facts"></div></header>
<div id="m2j-controls">
  <button id="m2j-play" type="button">Play</button>
  <button id="m2j-pause" type="button">Pause</button>
  <input id="m2j-slider" type="range" min="0" max="0" step="1" value="0" aria-label="frame">
  <span id="m2j-frame-label"></span>
  <span class="m2j-frame-toggle">
    <label><input type="radio" name="m2j-frame" value="palm" checked> palm frame S_H</label>
    <label><input type="radio" name="m2j-frame" value="lab"> lab frame S_MC</label>
  </span>
</div>
<main id="m2j-main"><div id="m2j-3d"></div><div id="m2j-angles"></div></main>
<footer id="m2j-legend"></footer>"""
