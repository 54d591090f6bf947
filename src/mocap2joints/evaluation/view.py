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

The work is split by what it is about: :mod:`~mocap2joints.evaluation.view_trial` (the
trial's samples and flags, :class:`TrialView`), :mod:`~mocap2joints.evaluation.view_skeleton`
(the model drawn at the angles) and :mod:`~mocap2joints.evaluation.view_page` (the page).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.calibration.subject import Subject
from mocap2joints.config import Settings
from mocap2joints.errors import ConfigError, DimensionError, NoUsableFramesError
from mocap2joints.evaluation.view_page import page_html, page_payload
from mocap2joints.evaluation.view_skeleton import forward, skeleton
from mocap2joints.evaluation.view_trial import (
    DEFAULT_FPS,
    STATE_CODES,
    TrialView,
    check_angles,
    decimate,
    rejected_at,
    robust_flags,
    sample_states,
    shown_frames,
    table_summary,
    trial_events,
    trial_status,
    unswap,
)
from mocap2joints.ik.evidence import refill_rejected
from mocap2joints.kinematics.markerset import match_labels
from mocap2joints.preprocess.filtering import smooth
from mocap2joints.preprocess.frames import apply_transform, kabsch, register_palm
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["TrialView", "build_view", "write_view_html", "page_payload", "decimate",
           "STATE_CODES", "DEFAULT_FPS", "plotly_available"]


def plotly_available() -> bool:
    """Whether the optional ``[viz]`` dependency (plotly) is installed."""
    import importlib.util

    return importlib.util.find_spec("plotly") is not None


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

    settings = settings or Settings()
    model = subject.model
    ms = model.markerset
    raw = read_markers(trial, units=input_units, keep_zeros=settings.gaps.keep_zeros)
    if raw.n_frames == 0:
        raise DimensionError(f"{trial}: the recording has no frames; there is nothing to view")
    sel = decimate(raw.n_frames, raw.rate_hz, fps)
    result, table = _angles_of(trial, raw, subject, settings, angles)
    matched, _extras = match_labels(ms, raw)
    del raw
    smp = _trial_samples(matched, table, tuple(model.marker_names), settings, sel)
    filled, robust, sel = smp.filled, smp.robust, smp.sel
    T_lab_palm, palm_ok = _lab_from_palm(filled, sel, ms, settings)
    links, tips, bones, point_dofs, marker_dofs = skeleton(model)
    fit = (_solved_angles(result, sel) if result is not None
           else _table_angles(table, subject, sel, angles_source))
    mm, pts, residual = _drawn_model(
        model, fit, links, tips, point_dofs, marker_dofs,
        palm_fit=None if result is not None else
        lambda mm: _table_palm_fit(filled, ms, robust, settings, table, sel, mm))
    conv_bin = np.minimum.reduceat(fit.converged.astype(np.int8), sel).astype(bool) \
        if sel.size else np.zeros(0, bool)
    rejected_index, rejected_pos = rejected_at(smp.rej_rows, sel, smp.raw_pos)
    info = _header(filled, fit, table, smp.spikes, fps=fps, subject=subject, settings=settings,
                   palm_ok=palm_ok, status=trial_status(result, table, settings, robust))
    return TrialView(
        trial=str(trial), subject=subject.name, frames=sel, time=filled.time[sel],
        measured=filled.positions[sel], state=smp.state[sel], rejected_index=rejected_index,
        rejected_pos=rejected_pos, T_lab_palm=T_lab_palm, model_markers=mm, model_points=pts,
        point_names=tuple(links) + tuple(f"{ln} tip" for ln, _x in tips), bones=tuple(bones),
        residual_mm=residual, angles=table.angles[sel],
        converged=conv_bin, dof_names=tuple(model.dof_names),
        marker_names=tuple(model.marker_names), info=info, events=smp.events,
        swap_pair=robust["pair"][sel])


def _angles_of(trial: str | Path, raw: MarkerTrajectories, subject: Subject,
               settings: Settings, angles: JointAngleTable | None) -> tuple[Any, JointAngleTable]:
    """The pipeline's result (``None`` with given ``angles``) and the angle table to show.

    Given ``angles`` are checked against the recording; otherwise the trial is solved
    with :func:`~mocap2joints.pipeline.process_markers` and a failed trial raises
    :class:`~mocap2joints.errors.NoUsableFramesError`, as ``convert`` would.
    """
    from mocap2joints.pipeline import process_markers

    if angles is not None:
        check_angles(angles, raw, subject, trial)
        return None, angles
    result = process_markers(raw, subject, settings=settings)
    if result.summary["status"] == "failed":  # as convert: nothing to draw
        raise NoUsableFramesError(result.summary["quality"]["reasons"][0], path=trial)
    return result, result.table


class _Samples(NamedTuple):
    """The trial's samples as the IK saw them and what happened to each."""

    filled: MarkerTrajectories  # gaps filled, spikes removed, swaps undone
    spikes: Any  # the spikes removed (:func:`sample_states`)
    state: np.ndarray  # (T, M) STATE_CODES of every sample
    rej_rows: Any  # rejected samples (:func:`sample_states`)
    robust: dict[str, Any]  # what robust IK recorded in the table (:func:`robust_flags`)
    raw_pos: np.ndarray  # (T, M, 3) the matched measured positions [m], swaps undone
    sel: np.ndarray  # the frames shown
    events: Any  # :func:`trial_events`


def _trial_samples(matched: MarkerTrajectories, table: JointAngleTable,
                   marker_names: tuple[str, ...], settings: Settings,
                   sel: np.ndarray) -> _Samples:
    """Sample states of the matched markers, with what robust IK did applied to them.

    What robust IK did is read from the table (recorded by the pipeline, never re-run
    here): swapped labels are exchanged back, as the IK saw them, and rejected
    samples flagged; the frames shown ``sel`` gain those where something happened
    (:func:`shown_frames`).
    """
    filled, spikes, state, rej_rows = sample_states(matched, settings)
    robust = robust_flags(table, marker_names, filled.n_frames)
    pair = robust["pair"]
    raw_pos = matched.positions
    if (pair >= 0).any():
        filled, state, rej_rows, raw_pos = unswap(filled, state, rej_rows, pair, raw_pos)
    state[robust["rejected"]] = STATE_CODES["rejected"]
    sel = shown_frames(sel, spikes, robust)
    return _Samples(filled, spikes, state, rej_rows, robust, raw_pos, sel,
                    trial_events(filled, rej_rows, robust))


class _Angles(NamedTuple):
    """The model angles [rad] at the shown frames and what comes with them."""

    q: np.ndarray  # (F, D) model angles (output + zero offsets)
    C: np.ndarray | None  # (F, 4, 4) palm correction, if known
    residual: np.ndarray | None  # (F, M) [mm], if known
    converged: np.ndarray  # (T,) bool, every trial frame
    summary: dict[str, Any]
    source: str


def _solved_angles(result: Any, sel: np.ndarray) -> _Angles:
    """The angles the pipeline solved here."""
    ik = result.ik
    return _Angles(ik.angles[sel], ik.root_pose[sel] if ik.root_pose is not None else None,
                   ik.residuals_mm[sel],
                   np.asarray(result.table.quality["converged"], dtype=bool),
                   dict(result.summary), "solved by the pipeline (same settings as convert)")


def _table_angles(table: JointAngleTable, subject: Subject, sel: np.ndarray,
                  angles_source: str | None) -> _Angles:
    """The angles of a table written by ``convert`` (output = q - zero_offsets)."""
    conv = table.quality.get("converged")
    converged = (np.asarray(conv, dtype=bool) if conv is not None
                 else np.ones(table.n_frames, dtype=bool))
    return _Angles(table.angles[sel] + subject.zero_offsets[None, :], None, None, converged,
                   table_summary(table), f"from {angles_source or 'an angle table'}")


def _header(filled: MarkerTrajectories, fit: _Angles, table: JointAngleTable,
            spikes: Any, *, fps: float, subject: Subject, settings: Settings,
            palm_ok: np.ndarray, status: dict[str, Any]) -> dict[str, Any]:
    """:attr:`TrialView.info`: rate, fps, source of the angles, summary figures, status."""
    n_t = filled.n_frames
    return {
        "rate_hz": float(filled.rate_hz),
        "trial_frames": int(n_t),
        "duration_s": float(filled.time[-1] - filled.time[0]) if n_t else 0.0,
        "fps": float(fps),
        "angles": fit.source,
        "zero": table.meta.get("zero") or ("angles relative to the subject's reference pose"
                                           if subject.calibrated else "model angles"),
        "palm_method": table.meta.get("palm_method", settings.palm.method),
        "summary": fit.summary,
        "spikes_removed": int(spikes.total),
        "samples_filled": int(filled.filled.sum()),
        "palm_flagged_frames_shown": int((~palm_ok).sum()),
        "max_marker_mm": float(settings.ik.max_marker_mm),
        **status,
    }


def _drawn_model(model: Any, fit: _Angles, links: list[str], tips: list, point_dofs: list,
                 marker_dofs: list, *, palm_fit: Callable | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Model markers and points in S_H [m] at the angles (palm correction applied), residuals.

    ``palm_fit``: for a table's angles, model markers -> (measured markers in S_H, palm
    correction or ``None``), from which the residuals [mm] are computed.
    """
    mm, pts = forward(model, fit.q, links, tips, point_dofs, marker_dofs)
    C = fit.C
    if palm_fit is not None:
        meas_palm, C = palm_fit(mm)
    if C is not None:
        mm = apply_transform(C, mm)
        pts = apply_transform(C, pts)
    residual = (fit.residual if fit.residual is not None
                else 1e3 * np.linalg.norm(mm - meas_palm, axis=2))
    return mm, pts, residual


def _lab_from_palm(filled: MarkerTrajectories, sel: np.ndarray, ms: Any, settings: Settings
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Palm frame S_H -> S_MC at the shown frames (NaN where not registered), and its flags."""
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
    return T_lab_palm, ok


def _table_palm_fit(filled: MarkerTrajectories, ms: Any, robust: dict[str, Any],
                    settings: Settings, table: JointAngleTable, sel: np.ndarray, mm: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """The markers the IK saw (palm frame, at ``sel``) and the palm correction of a table.

    The markers: palm frame, then the pre-filter, on the whole trial (the filter needs
    the neighbours of the shown frames).  The table has no palm correction: it is fitted
    as joint palm estimation does (rigid motion of the model markers ``mm`` onto all the
    markers, at the table's angles), unless the table (or, for a table that does not
    say, ``settings.palm``) says kabsch: no correction (``None``).
    """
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
    if table.meta.get("palm_method", settings.palm.method) == "kabsch":
        return meas_palm, None
    R, t, _rms, _n = kabsch(mm, meas_palm, ms.weights)
    C = np.full((sel.size, 4, 4), np.nan)
    good = np.isfinite(R).all(axis=(1, 2))
    C[good, :3, :3] = R[good]
    C[good, :3, 3] = t[good]
    C[good, 3] = (0.0, 0.0, 0.0, 1.0)
    return meas_palm, C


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

    html = page_html(view, get_plotlyjs())
    out = Path(path)
    with atomic_path(out) as tmp:
        tmp.write_text(html, encoding="utf-8")
    return out.stat().st_size
