"""Subject calibration: a still reference window plus range-of-motion frames, fitted jointly.

Input: a reference trial (the hand at rest; not necessarily straight) and optional
range-of-motion (ROM) trials, in the capture frame ``S_MC`` with marker names equal to
``model.marker_names``.

Procedure
---------
1. **Reference window.**  The stillest ``CalibrationConfig.window_s`` window (or the
   ``window=(t0, t1)`` given) is averaged; a marker whose sd there exceeds
   ``max_motion_mm`` rejects the trial (:class:`~mocap2joints.errors.CalibrationError`
   naming markers, fingers and sds).  Gross single-sample outliers are ignored.
2. **ROM frames.**  Every ROM frame is registered onto the nominal palm markers; frames
   whose palm registration fails or that miss markers are skipped.  Up to
   ``rom_frames`` frames are chosen for diversity (greedy farthest-point sampling,
   starting from the reference, the chains taking turns, each on its own markers:
   :func:`farthest_points`); another ``holdout_frames`` frames, chosen the same way
   from the rest, are held out.
3. **Hand size.**  Angles, palm corrections and two scales of the nominal hand are
   fitted first, so that small and large hands start alike: finger length (segment
   lengths, along-bone places on terminal links; the reported hand scale) and palm
   breadth (bases, the palm markers' in-plane places; :func:`_size_columns`).
4. **MAP fit.**  Segment lengths, chain bases, every marker's offset (palm markers
   included: the palm frame is the palm link's, the markers are points on it), the
   reference angles and every frame's angles and palm correction are fitted jointly
   (:mod:`mocap2joints.calibration.bundle`: block-sparse Levenberg-Marquardt, joint
   limits as bounds) under the priors of :mod:`mocap2joints.calibration.priors`.  The
   data sd starts at ``SIGMA_DATA`` and is re-estimated once from the residuals
   (floored at ``SIGMA_MIN``), and the fit repeated with it.
5. **Uncertainty and identifiability** from the posterior (Laplace): every parameter
   has its prior, value and sd; ``data_share = 1 - sd^2 / sd_prior^2`` says how much
   the markers determined it (0: the prior alone).  Nothing is frozen: a weakly
   determined parameter stays near its prior with a large sd.  Parameters and
   reference angles within :data:`NEAR_BOUND_DEG` (angles) / 2 sd of a bound are
   flagged.
6. **Checks.**  A reference pose with a flexion DoF beyond ``max_flexion_deg`` gives a
   warning naming the joints and angles (it is the zero of every output angle).
7. **Cross-validation.**  The held-out frames are fitted with the calibrated geometry
   (angles and palm correction only); their residuals are reported next to those of
   the frames used.  Without ROM frames, each reference marker's leave-one-out
   prediction error (PRESS residual of the linearised fit) is reported instead.

Output: a new :class:`HandModel` (URDF by :mod:`mocap2joints.kinematics.urdf`, marker
set with the fitted offsets) and ``zero_offsets = q_ref`` [rad]: the pipeline reports
``q - zero_offsets``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from mocap2joints.calibration import priors as PR
from mocap2joints.calibration.bundle import (
    N_POSE,
    BundleResult,
    Frames,
    Geometry,
    solve_bundle,
)
from mocap2joints.calibration.parameters import (
    NEAR_BOUND_DEG,
    chain_labels,
    check_flexed,
    flexion_dofs,
    param_table,
)
from mocap2joints.calibration.result import CalibrationResult
from mocap2joints.calibration.romframes import CAL_PALM, RomSelection, rom_frames
from mocap2joints.calibration.subject import write_subject
from mocap2joints.calibration.windows import mean_sd, quiet, reject_outliers, stillest_window
from mocap2joints.config import CalibrationConfig
from mocap2joints.conventions import FLEXION_DOFS
from mocap2joints.errors import CalibrationError
from mocap2joints.kinematics.model import HandModel
from mocap2joints.kinematics.parametric import ParametricView
from mocap2joints.preprocess.frames import register_palm
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["CalibrationResult", "calibrate", "write_subject", "FLEXION_DOFS", "NEAR_BOUND_DEG"]

log = logging.getLogger(__name__)

_DEFAULT_CONFIG = CalibrationConfig()


# --------------------------------------------------------------------------- calibrate
def calibrate(model: HandModel, reference: MarkerTrajectories, /, *,
              rom: tuple[MarkerTrajectories, ...] | list[MarkerTrajectories] = (),
              window: tuple[float, float] | None = None,
              config: CalibrationConfig = _DEFAULT_CONFIG) -> CalibrationResult:
    """Calibrate ``model`` on a reference trial and optional ROM trials (module docstring).

    Parameters
    ----------
    model : HandModel
        Nominal model (the starting point; the priors are centred on it, scaled).
    reference : MarkerTrajectories
        Reference trial in S_MC [m], ``names == model.marker_names``; the hand at rest.
    rom : sequence of MarkerTrajectories
        Range-of-motion trials (same markers), used for calibration only.
    window : (float, float), optional
        ``(start, end)`` [s] of the still reference window (default: the stillest
        ``config.window_s``).
    config : CalibrationConfig
        Window, stillness threshold, priors (``reference``, ``marker_sd_mm``), frames.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationError
        Trial not still, palm not registrable, markers missing or misnamed, bad window.
    """
    _check_names(model, reference, rom)
    pb = _setup(model, reference, rom, window, config)
    k, fr = _prefit_scale(pb)
    scale = float(k[0])
    prior = _shared_prior(pb.geom, pb.s_a + _size_columns(pb) @ k, scale, config)
    res, sigma = _map_fit(pb, fr, prior)
    return _result(pb, res, sigma, scale, prior)


def _check_names(model: HandModel, reference: MarkerTrajectories, rom) -> None:
    """Every trial's markers must be the marker set's, in its order."""
    for i, tr in enumerate([reference, *rom]):
        if tuple(tr.names) != model.marker_names:
            what = "reference trial" if i == 0 else f"ROM trial {i}"
            raise CalibrationError(
                f"{what} markers {', '.join(tr.names)} do not match the marker set "
                f"{', '.join(model.marker_names)}; select/rename them first "
                "(markerset.match_labels)")


@dataclass(frozen=True, eq=False)
class _Setup:
    """Everything the fit needs before solving: geometry, data, angle priors, start."""

    model: HandModel
    config: CalibrationConfig
    geom: Geometry
    chains: dict[str, list]
    ref: _Reference
    rom: RomSelection
    targets: np.ndarray  # (F, M, 3): the reference mean, then the ROM frames [m]
    measured: np.ndarray  # (F, M) bool
    mu_ref: np.ndarray  # (n_dof,) reference-angle prior [rad]
    sd_ref: np.ndarray
    mu_q: np.ndarray  # (F, n_dof) angle priors of every frame [rad]
    sd_q: np.ndarray
    q_init: np.ndarray  # (F, n_dof) start [rad]
    s_a: np.ndarray  # (p,) the scaled nominal hand is s_a + k s_b
    s_b: np.ndarray

    @property
    def n_frames(self) -> int:
        """Frames in the fit (the reference first)."""
        return len(self.targets)

    @property
    def w_marker(self) -> np.ndarray:
        """Marker weights (M,) of the marker set."""
        return self.model.markerset.weights


def _setup(model: HandModel, reference: MarkerTrajectories, rom, window,
           config: CalibrationConfig) -> _Setup:
    """Reference window, ROM frames, angle priors and starting angles (steps 1-2)."""
    free_view = ParametricView(model, tie_along=False)
    geom = Geometry(free_view, ParametricView(model, tie_along=True))
    chains = chain_labels(model, free_view)
    ref = _reference(model, reference, config, chains["marker"], window)
    rom_sel = rom_frames(model, rom, ref.target, config, chains["marker"])
    flex = {model.dof_names[i] for i in flexion_dofs(model, free_view)}
    mu_ref, sd_ref = PR.reference_prior(model.dof_names, flex, model.lower, model.upper,
                                        config.reference)
    targets = np.concatenate([ref.target[None], rom_sel.fit])
    F = len(targets)
    mu_q = np.vstack([mu_ref, np.broadcast_to((model.lower + model.upper) / 2,
                                              (F - 1, model.n_dof))])
    sd_q = np.vstack([sd_ref, np.full((F - 1, model.n_dof), PR.ROM_ANGLE_SD)])
    s_a, s_b = geom.scaled(1.0)
    return _Setup(model, config, geom, chains, ref, rom_sel, targets,
                  np.isfinite(targets[..., 0]), mu_ref, sd_ref, mu_q, sd_q,
                  _initial_angles(model, targets, mu_ref), s_a, s_b)


def _start_sigma(pb: _Setup) -> np.ndarray:
    """Starting data sds (F,) [m]: the reference's window scatter, ``SIGMA_DATA`` else."""
    sigma = np.full(pb.n_frames, PR.SIGMA_DATA)
    sigma[0] = max(pb.ref.sem_m, PR.SIGMA_MIN)
    return sigma


def _size_columns(pb: _Setup) -> np.ndarray:
    """Columns (p, 2) of the two hand sizes: finger lengths, and the palm's breadth.

    Column 0 scales the segment lengths and the along-bone places of markers on
    terminal links (finger / thumb length), column 1 the chain bases and the palm
    markers' in-plane places (the palm).  Hand breadth and finger length scale apart
    across adults (the hand index, breadth / length, varies by several percent): with
    one factor, the palm's layout takes the fingers' size, and the prior centres of the
    palm markers and bases (which alone fix the palm frame's translation: a shift of
    all of them is invisible in the data) sit 1-2 mm off, with a posterior sd of 1 mm.
    """
    g = pb.geom
    palm = np.zeros(g.p, bool)
    palm[g.nL:g.nL + g.nB] = True
    palm[g.p - 3 * g.n_palm:] = True
    return np.column_stack([np.where(palm, 0.0, pb.s_b), np.where(palm, pb.s_b, 0.0)])


def _prefit_scale(pb: _Setup) -> tuple[np.ndarray, Frames]:
    """Hand sizes ``k`` (2,) (step 3: :func:`_size_columns`) and the frames started there."""
    model = pb.model
    frames = Frames(pb.targets, _weights(pb.measured, pb.w_marker, _start_sigma(pb)), pb.q_init,
                    pb.mu_q, pb.sd_q)
    pre = solve_bundle(pb.geom, frames, s_a=pb.s_a, A=_size_columns(pb), z0=np.ones(2),
                       z_prior=None, z_bounds=(np.full(2, 0.5), np.full(2, 2.0)),
                       q_bounds=(model.lower, model.upper), max_iter=60)
    return pre.z.copy(), Frames(pb.targets, frames.weight, pre.q, pb.mu_q, pb.sd_q, pre.R,
                                pre.t)


def _map_fit(pb: _Setup, fr: Frames, prior) -> tuple[BundleResult, np.ndarray]:
    """MAP fit (step 4), repeated while the data sds re-estimated from the residuals change.

    Returns the last solution and the data sds (F,) [m] it was solved with.
    """
    mu_s, sd_s, lo_s, hi_s = prior
    sd_eff = _effective_sd(pb, sd_s)
    sigma = _start_sigma(pb)
    res = None
    for _ in range(3):
        res = solve_bundle(pb.geom, fr, s_a=np.zeros(pb.geom.p), A=np.eye(pb.geom.p),
                           z0=mu_s if res is None else res.z, z_prior=(mu_s, sd_eff),
                           z_bounds=(lo_s, hi_s), q_bounds=(pb.model.lower, pb.model.upper))
        sig_new = _noise_sd(res, pb.geom, sd_eff, pb.w_marker, pb.measured, sigma, pb.ref.sem_m)
        if np.all(np.abs(sig_new - sigma) <= 0.2 * sigma):
            break
        sigma = sig_new
        fr = Frames(pb.targets, _weights(pb.measured, pb.w_marker, sigma), res.q, pb.mu_q,
                    pb.sd_q, res.R, res.t)
    if res is None:  # pragma: no cover - the loop runs at least once
        raise CalibrationError("calibration fit did not run")
    return res, sigma


def _effective_sd(pb: _Setup, sd_s: np.ndarray) -> np.ndarray:
    """Prior sds with the switched-off groups held at their prior mean (sd x 1e-6)."""
    return np.where(_enabled(pb.geom, pb.config), sd_s, sd_s * 1e-6)


def _result(pb: _Setup, res: BundleResult, sigma: np.ndarray, scale: float,
            prior) -> CalibrationResult:
    """New model, cross-validation, parameter table and checks (steps 5-7)."""
    model, geom, config, ref = pb.model, pb.geom, pb.config, pb.ref
    mu_s, sd_s, lo_s, hi_s = prior
    F = pb.n_frames
    s = res.z
    sd_post = np.sqrt(np.clip(np.diag(res.cov_z), 0, None))
    q_ref, q_ref_sd = res.q[0], res.sd_q[0]
    new_model = _calibrated_model(model, geom, s)
    sigma_rom = float(sigma[1]) if F > 1 else PR.SIGMA_DATA
    held = (_held_out(model, new_model, geom, s, pb.rom.held, pb.w_marker, sigma_rom,
                      pb.mu_q[1:2]) if len(pb.rom.held) else
            _leave_one_marker_out(pb, res, sigma, prior))
    warnings = check_flexed(model, geom.view, pb.chains, q_ref, config)
    params = param_table(model, geom, s, sd_post, mu_s, sd_s, lo_s, hi_s,
                          _enabled(geom, config), q_ref, q_ref_sd, pb.mu_ref, pb.sd_ref, config)
    warnings += _bound_warning(params)
    resid_mm = _marker_rms(res.residuals, pb.measured) * 1e3
    resid_mm[~pb.measured[0] & ~pb.measured[1:].any(0)] = np.nan
    log.info("calibrated %s: hand scale %.3f, %d frames (%d ROM), rms residual %.3f mm",
             model.source, scale, F, F - 1, float(np.sqrt(np.nanmean(resid_mm ** 2))))
    return CalibrationResult(
        model=new_model, zero_offsets=q_ref.copy(), parameters=params,
        residuals_mm=resid_mm, window=(ref.t0, ref.t1), reference_markers=ref.target,
        motion_mm=ref.motion_mm, noise_sd_mm=float(sigma[0]) * 1e3,
        sd_source=("reference: window scatter / residual; ROM frames: residual "
                   f"({sigma_rom * 1e3:.3f} mm)" if F > 1 else
                   "reference: window scatter / residual"),
        nominal_model=model, config=config, palm_rms_mm=ref.palm_rms_mm, n_frames=ref.n_frames,
        outliers=ref.outliers, scale=scale, zero_sd=q_ref_sd.copy(),
        frames_used=pb.rom.used_info, frames_held=pb.rom.held_info,
        frame_rms_mm=_frame_rms(res.residuals, pb.measured) * 1e3,
        heldout_rms_mm=held, warnings=tuple(warnings), iterations=res.iterations,
        converged=res.converged)


def _bound_warning(params: list[dict[str, Any]]) -> list[str]:
    """Warning (list of one message, or empty) naming the parameters at or near a bound."""
    flagged = [f"{p['name']} ({p['bound']})" for p in params if p.get("bound")]
    if not flagged:
        return []
    msg = "parameters at or near a bound: " + ", ".join(flagged)
    log.warning("%s", msg)
    return [msg]


def _initial_angles(model: HandModel, targets: np.ndarray, mu_ref: np.ndarray) -> np.ndarray:
    """Angles-only IK with the nominal model (the fit's start; reference from its prior)."""
    from mocap2joints.ik.solver import solve_ik

    ik = solve_ik(model, targets, q0=mu_ref)
    q = np.where(np.isfinite(ik.angles), ik.angles, mu_ref)
    return q


def _weights(measured: np.ndarray, w_marker: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Data weights (F, M): marker weight / sigma_f^2, 0 where not measured."""
    return np.where(measured, w_marker[None, :] / sigma[:, None] ** 2, 0.0)


def _noise_sd(res, geom, sd_s, w_marker, measured, sigma, sem) -> np.ndarray:
    """Data sds (F,) [m] from the residuals.

    ROM frames (single samples): ``sqrt(RSS / (rows - effective parameters))`` over the
    ROM frames, floored at ``SIGMA_MIN``.  The reference frame (a window mean): its
    standard error ``sem`` (window scatter), floored at ``SIGMA_MIN``, raised to its own
    residual RMS per coordinate when the model misfits it by more than that.
    """
    F = len(measured)
    sd_post = np.sqrt(np.clip(np.diag(res.cov_z), 0, None))
    share = float(np.clip(1 - (sd_post / sd_s) ** 2, 0, 1).sum())
    d = np.nan_to_num(res.residuals)
    wss = np.sum(w_marker[None, :, None] * d * d * measured[..., None], axis=(1, 2))  # (F,)
    out = sigma.copy()
    rows0 = 3 * int(measured[0].sum())
    rms0 = float(np.sqrt(wss[0] / max(rows0, 1)))
    out[0] = max(sem, PR.SIGMA_MIN, rms0 if rms0 > 3 * max(sem, PR.SIGMA_MIN) else 0.0)
    if F > 1:
        rows = 3 * int(measured[1:].sum())
        dof = rows - (F - 1) * (geom.n + 6) - share
        if dof >= 3:
            out[1:] = float(np.clip(np.sqrt(wss[1:].sum() / dof), PR.SIGMA_MIN, 0.02))
    return out


def _marker_rms(res: np.ndarray, measured: np.ndarray) -> np.ndarray:
    d2 = np.where(measured, np.nansum(res * res, axis=-1), np.nan)
    with quiet():
        return np.sqrt(np.nanmean(d2, axis=0))


def _frame_rms(res: np.ndarray, measured: np.ndarray) -> np.ndarray:
    d2 = np.where(measured, np.nansum(res * res, axis=-1), np.nan)
    with quiet():
        return np.sqrt(np.nanmean(d2, axis=1))


def _shared_prior(geom: Geometry, centre: np.ndarray, scale: float, config: CalibrationConfig):
    """Prior mean, sd and bounds (p,) of the shared geometry."""
    nL, nB, nD = geom.nL, geom.nB, geom.nD
    msd = config.marker_sd_mm * 1e-3
    sd = np.concatenate([PR.LENGTH_SD_REL * np.abs(centre[:nL]), np.full(nB, PR.BASE_SD_M),
                         np.full(nD + 3 * geom.n_palm, msd)])
    L0 = geom.view.L0
    lo = np.concatenate([PR.LENGTH_BOUNDS[0] * L0, np.full(geom.p - nL, -np.inf)])
    hi = np.concatenate([PR.LENGTH_BOUNDS[1] * L0, np.full(geom.p - nL, np.inf)])
    return centre.copy(), np.maximum(sd, 1e-6), lo, hi


def _enabled(geom: Geometry, config: CalibrationConfig) -> np.ndarray:
    """Shared parameters the settings allow to fit (lengths and bases: segment geometry)."""
    en = np.zeros(geom.p, bool)
    en[:geom.nL + geom.nB] = config.fit_lengths
    en[geom.nL + geom.nB:] = config.fit_markers
    return en


# --------------------------------------------------------------------------- held out
def _held_out(model, new_model, geom, s, held, w_marker, sigma, mu_rom) -> dict[str, Any]:
    """Residuals of held-out frames fitted with the calibrated geometry (pose only)."""
    if not len(held):
        return {"n_frames": 0, "rms_mm": None, "median_frame_rms_mm": None, "per_marker_mm": {}}
    measured = np.isfinite(held[..., 0])
    H = len(held)
    q0 = _initial_angles(new_model, held, mu_rom[0])
    fr = Frames(held, np.where(measured, w_marker / sigma**2, 0.0), q0,
                np.broadcast_to(mu_rom[0], (H, model.n_dof)).copy(),
                np.full((H, model.n_dof), PR.ROM_ANGLE_SD))
    res = solve_bundle(geom, fr, s_a=s, A=np.zeros((geom.p, 0)), z0=np.zeros(0), z_prior=None,
                       z_bounds=(np.zeros(0), np.zeros(0)), q_bounds=(model.lower, model.upper))
    per_marker = _marker_rms(res.residuals, measured) * 1e3
    d2 = np.where(measured, np.nansum(res.residuals ** 2, axis=-1), np.nan)
    with quiet():
        rms = float(np.sqrt(np.nanmean(d2))) * 1e3
    return {"n_frames": H, "rms_mm": rms,
            "median_frame_rms_mm": float(np.nanmedian(_frame_rms(res.residuals, measured))) * 1e3,
            "per_marker_mm": {n: _num(v) for n, v in zip(model.marker_names, per_marker,
                                                            strict=True)}}


def _leave_one_marker_out(pb: _Setup, res: BundleResult, sigma: np.ndarray,
                          prior) -> dict[str, Any]:
    """Predicted residual of each reference marker left out of the fit (no held-out frames).

    Without ROM frames nothing is held out, and the fitted residuals of one pose are
    near 0 whenever the parameters nearly equal the measurements.  Leaving marker ``k``
    out and predicting it from the rest is, at the optimum, the PRESS residual of the
    linearised MAP problem, ``e_k = (I - H_kk)^-1 r_k`` with the hat matrix
    ``H = J (J' J + Lambda)^-1 J'`` (whitened data Jacobian ``J`` of the reference
    frame with respect to the shared parameters and its pose; prior precision
    ``Lambda``) -- exact for a linear model (Sherman-Morrison-Woodbury), no refits.
    A marker the fit follows exactly (``H_kk`` near ``I``) is reported as ``None``.
    """
    from mocap2joints.calibration.bundle import frames_terms

    geom = pb.geom
    M = pb.model.n_markers
    fr = Frames(pb.targets[:1], _weights(pb.measured[:1], pb.w_marker, sigma[:1]), res.q[:1],
                pb.mu_q[:1], pb.sd_q[:1], res.R[:1], res.t[:1])
    r, Jy, Jz = (a[0] for a in frames_terms(geom, res.z, np.eye(geom.p), fr))  # a batch of 1
    sd_z = _effective_sd(pb, prior[1])
    J = np.hstack([Jz, Jy])
    lam = np.concatenate([1.0 / sd_z ** 2, 1.0 / pb.sd_q[0] ** 2, np.zeros(N_POSE)])
    Hinv = np.linalg.pinv(J.T @ J + np.diag(lam))
    sw = np.sqrt(fr.weight[0])
    per = np.full(M, np.nan)
    for k in np.flatnonzero(fr.weight[0] > 0):
        sl = slice(3 * k, 3 * k + 3)
        Hkk = J[sl] @ Hinv @ J[sl].T
        A = np.eye(3) - Hkk
        if np.linalg.cond(A) < 1e8:
            per[k] = float(np.linalg.norm(np.linalg.solve(A, r[sl]))) / sw[k]
    with quiet():
        rms = float(np.sqrt(np.nanmean(per ** 2))) * 1e3 if np.isfinite(per).any() else None
    return {"n_frames": 0, "method": "leave-one-marker-out (reference only, PRESS)",
            "rms_mm": rms, "median_frame_rms_mm": None,
            "per_marker_mm": {n: _num(v * 1e3) for n, v in zip(pb.model.marker_names, per,
                                                                 strict=True)}}


def _num(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


# --------------------------------------------------------------------------- reference
@dataclass(frozen=True, eq=False)
class _Reference:
    """The averaged reference window registered into the palm frame."""

    target: np.ndarray  # (M, 3) averaged markers in S_H [m] (NaN: not measured)
    measured: np.ndarray  # (M,) bool, measured in at least half the window
    outliers: np.ndarray  # (M,) int, outlier samples per marker
    motion_mm: np.ndarray  # (M,) marker sd in the window [mm]
    t0: float
    t1: float
    n_frames: int
    palm_rms_mm: float
    sem_m: float  # standard error of a window-mean coordinate [m] (RMS over markers)


def _window_indices(reference: MarkerTrajectories, config: CalibrationConfig,
                    window: tuple[float, float] | None) -> tuple[int, int]:
    """First index and length of the reference window."""
    if window is not None:
        a, b = (float(v) for v in window)
        t = reference.time
        idx = np.flatnonzero((t >= a - 1e-9) & (t <= b + 1e-9))
        if not (b > a) or len(idx) < 2:
            raise CalibrationError(
                f"reference window {a:g}:{b:g} s holds {len(idx)} samples of the trial "
                f"(t = {t[0]:.3f}-{t[-1]:.3f} s); give START:END in seconds with END > START "
                "inside the trial")
        return int(idx[0]), int(len(idx))
    n_win = max(2, int(round(config.window_s * reference.rate_hz)))
    if n_win > reference.n_frames:
        log.warning("reference trial (%d samples) is shorter than the %.3g s window; "
                    "using all of it", reference.n_frames, config.window_s)
        n_win = reference.n_frames
    i0, _ = stillest_window(reference.positions, n_win)
    return i0, n_win


def _reference(model: HandModel, reference: MarkerTrajectories, config: CalibrationConfig,
               chain_of_marker: list, window: tuple[float, float] | None) -> _Reference:
    """Reference window, stillness check, window average and palm registration."""
    names = model.marker_names
    i0, n_win = _window_indices(reference, config, window)
    win, n_outliers = reject_outliers(reference.positions[i0:i0 + n_win])
    with quiet():
        sd = np.sqrt(np.nanvar(win, axis=0).sum(-1))
    t0, t1 = float(reference.time[i0]), float(reference.time[i0 + n_win - 1])
    if n_outliers.any():
        log.info("reference window t = %.3f-%.3f s: ignored %d outlier samples (%s)", t0, t1,
                 int(n_outliers.sum()), ", ".join(f"{names[k]}: {n_outliers[k]}"
                                                  for k in np.flatnonzero(n_outliers)))
    motion_mm = sd * 1e3
    moving = [k for k in range(model.n_markers) if motion_mm[k] > config.max_motion_mm]
    if moving:
        what = ", ".join(f"{names[k]} ({chain_of_marker[k]}) {motion_mm[k]:.1f} mm"
                         for k in moving)
        where = "the given" if window is not None else f"its stillest {config.window_s:g} s"
        raise CalibrationError(
            f"reference trial is not still: in {where} window "
            f"(t = {t0:.3f}-{t1:.3f} s) marker sd exceeds max_motion_mm = "
            f"{config.max_motion_mm:g} mm for {what}; record a still reference pose "
            "or choose a still window (--window START:END)")
    avg, measured = _average(model, win, n_win, t0, t1)
    target, palm_rms = _register(model, avg, reference.rate_hz)
    sem = mean_sd(win)[measured]
    sem_m = float(np.sqrt(np.mean(sem ** 2))) if sem.size else 0.0
    return _Reference(target, measured, n_outliers, motion_mm, t0, t1, n_win, palm_rms, sem_m)


def _average(model: HandModel, win: np.ndarray, n_win: int, t0: float, t1: float):
    """Window mean (M, 3) and measured mask: a marker present in >= half the window."""
    ms = model.markerset
    with quiet():
        avg = np.nanmean(win, axis=0)
    counts = np.isfinite(win[..., 0]).sum(0)
    measured = counts >= max(2, n_win // 2)
    avg[~measured] = np.nan
    palm_missing = [p for p in ms.palm if not measured[model.marker_names.index(p)]]
    if palm_missing:
        raise CalibrationError(f"palm markers {', '.join(palm_missing)} are missing in the "
                               f"reference window t = {t0:.3f}-{t1:.3f} s; the palm frame "
                               "cannot be registered")
    lost = [model.marker_names[k] for k in np.flatnonzero(~measured)]
    if lost:
        log.warning("markers %s missing in the reference window: their offsets rest on the "
                    "prior and the ROM frames", ", ".join(lost))
    return avg, measured


def _register(model: HandModel, avg: np.ndarray, rate_hz: float) -> tuple[np.ndarray, float]:
    """Averaged markers registered onto the model's palm markers: (M, 3) in S_H, rms [mm]."""
    ms = model.markerset
    one = MarkerTrajectories(avg[None], model.marker_names, rate_hz)
    reg = register_palm(one, ms.palm, ms.offsets[ms.palm_indices], config=CAL_PALM,
                        weights=ms.weights[ms.palm_indices])
    if not reg.ok[0]:
        raise CalibrationError(f"the averaged reference palm markers cannot be registered "
                               f"({reg.reason[0]}, rms {reg.rms_mm[0]:.2f} mm); check the palm "
                               "markers of the reference trial")
    return reg.markers.positions[0], float(reg.rms_mm[0])


def _calibrated_model(model: HandModel, geom: Geometry, s: np.ndarray) -> HandModel:
    """The new model: URDF with the fitted lengths and bases, marker set with the offsets."""
    ms = model.markerset
    offsets = np.round(geom.offsets(s), 9) + 0.0
    new_ms = ms.with_offsets({m.name: offsets[k] for k, m in enumerate(ms.markers)})
    L = s[:geom.nL]
    B = s[geom.nL:geom.nL + geom.nB].reshape(-1, 3)
    return HandModel(geom.view.urdf_text(L, B), new_ms, source=f"{model.source} (calibrated)")
