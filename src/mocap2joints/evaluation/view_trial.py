"""The data of the ``view`` page: what the pipeline did to each sample of one trial.

Not the page itself (:mod:`mocap2joints.evaluation.view_page`) nor the model's drawing
(:mod:`mocap2joints.evaluation.view_skeleton`): the displayed frames, the state of each
measured sample (measured, filled, removed spike, rejected by robust IK), robust IK's
flags as the pipeline recorded them, and the header figures.  The public entry point
is :func:`mocap2joints.evaluation.view.build_view`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.calibration.subject import Subject
from mocap2joints.config import Settings
from mocap2joints.errors import ConfigError, DimensionError
from mocap2joints.preprocess.gaps import SpikeReport, fill_gaps, remove_spikes
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["DEFAULT_FPS", "STATE_CODES", "TrialView", "check_angles", "decimate",
           "rejected_at", "robust_flags", "runs_mask", "sample_states",
           "shown_frames", "table_summary", "time_bands", "trial_events", "trial_status",
           "unswap"]

#: Frames per second drawn by default (``--fps``).
DEFAULT_FPS = 30.0

#: Per-sample state of a measured marker on the page (``TrialView.state``); ``rejected``:
#: rejected by robust IK (its raw sample is drawn apart; the IK used a filled value, or
#: none when the gap could not be filled).
STATE_CODES = {"measured": 0, "filled": 1, "spike_filled": 2, "missing": 3, "rejected": 4}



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


def runs_mask(runs, n: int) -> np.ndarray:
    """(n,) bool: True inside the ``[start, stop)`` runs of frames."""
    out = np.zeros(n, bool)
    for a, b in runs:
        out[max(0, int(a)):min(n, int(b))] = True
    return out


def robust_flags(table: JointAngleTable, names: tuple[str, ...], n_t: int) -> dict[str, Any]:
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
                rejected[:, index[name]] |= runs_mask(runs, n_t)
        for sw in flags.get("swaps") or []:
            a, b = (index.get(n, -1) for n in sw["markers"])
            if a >= 0 and b >= 0:
                pair[runs_mask([sw["frames"]], n_t)] = (a, b)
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


def unswap(filled: MarkerTrajectories, state: np.ndarray, rej_rows: list, pair: np.ndarray,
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


def trial_status(result, table: JointAngleTable, settings: Settings, robust: dict[str, Any]
            ) -> dict[str, Any]:
    """Header figures: the trial's status and reasons, swaps, rejected samples, limits."""
    from mocap2joints.pipeline import trial_quality

    if result is not None:
        s = result.summary
        status, reasons = s.get("status"), list((s.get("quality") or {}).get("reasons") or [])
        origin = "the pipeline"
    else:  # the same rule as the pipeline, on the table's own columns
        ts = table_summary(table)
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


def check_angles(angles: JointAngleTable, raw: MarkerTrajectories, subject: Subject,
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


def table_summary(table: JointAngleTable) -> dict[str, Any]:
    """Summary figures of an angle table from its quality columns (frames, converged, rms)."""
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


def time_bands(time: np.ndarray, converged: Any, limit: int = 400) -> tuple[list, float]:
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


def sample_states(matched: MarkerTrajectories, settings: Settings
                  ) -> tuple[MarkerTrajectories, SpikeReport, np.ndarray, list[tuple[int, int]]]:
    """What the pipeline's preprocessing did to each sample (same functions, settings).

    Returns the despiked and filled markers, the spike report, the (T, M)
    :data:`STATE_CODES` and the ``(frame, marker)`` of every removed spike.
    """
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
    return filled, spikes, state, rej_rows


def shown_frames(sel: np.ndarray, spikes: SpikeReport, robust: dict[str, Any]) -> np.ndarray:
    """``sel`` with every frame of a removed spike or rejected sample, and of a swap's start.

    The raw samples of those frames are drawn there.
    """
    spike_frames = np.concatenate([np.asarray(f, np.int64) for f in spikes.frames] or
                                  [np.zeros(0, np.int64)])
    sel = np.union1d(sel, spike_frames).astype(np.int64)
    return np.union1d(sel, robust["show"]).astype(np.int64)


def trial_events(filled: MarkerTrajectories, rej_rows: list[tuple[int, int]],
                 robust: dict[str, Any]) -> dict[str, Any]:
    """:attr:`TrialView.events`: the flags at the trial's full rate."""
    t_full = filled.time
    return {
        "spike_t": [float(t_full[f]) for f, _m in sorted(rej_rows)],
        "spike_m": [int(m) for _f, m in sorted(rej_rows)],
        "filled": time_bands(t_full, ~np.any(filled.filled, axis=1))[0],
        "missing": time_bands(t_full, np.all(np.isfinite(filled.positions[:, :, 0]), axis=1))[0],
        # per frame (the quality columns): there with or without the per-marker flags
        **{key: None if robust[col] is None else time_bands(t_full, ~robust[col])[0]
           for key, col in (("rejected", "rejected_frames"), ("swapped", "swapped"),
                            ("at_limit", "at_limit"))},
    }


def rejected_at(rej_rows: list[tuple[int, int]], sel: np.ndarray, raw_pos: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """:attr:`TrialView.rejected_index` and ``rejected_pos``: removed spikes at shown frames."""
    rej = np.array(rej_rows, dtype=np.int64).reshape(-1, 2)
    pos_in_sel = {int(f): k for k, f in enumerate(sel)}
    keep = [i for i, (f, _m) in enumerate(rej) if int(f) in pos_in_sel]
    rej = rej[keep]
    rejected_index = np.column_stack([[pos_in_sel[int(f)] for f in rej[:, 0]], rej[:, 1],
                                      rej[:, 0]]).astype(np.int64).reshape(-1, 3)
    rejected_pos = (raw_pos[rej[:, 0], rej[:, 1]] if rej.size
                    else np.zeros((0, 3)))
    return rejected_index, rejected_pos
