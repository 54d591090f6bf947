"""Reference-pose calibration: segment lengths, chain bases, marker offsets, offset angles.

Input is a static reference trial (fingers extended, flexion about 0) in the capture
frame ``S_MC`` whose marker names equal ``model.marker_names``.

Procedure
---------
1. **Stillest window.**  Windows of ``CalibrationConfig.window_s`` slide over the
   trial; the one with the smallest mean marker sd (``sd_k = sqrt(sum_xyz var)``,
   NaN-aware) is kept and its markers are averaged.  A marker whose sd exceeds
   ``max_motion_mm`` rejects the trial (:class:`~mocap2joints.errors.CalibrationError`
   naming the markers, their fingers and the sd).  The averaged palm markers are
   registered onto the model's palm markers (:func:`~mocap2joints.preprocess.frames.register_palm`).
2. **Parameters** (generic: any URDF + marker set; the parametric view
   :class:`~mocap2joints.kinematics.parametric.ParametricView` of the model's tree).

   * ``length`` — for every joint (revolute or fixed) whose parent is not the root
     link and whose origin translation ``t_j`` is not zero: ``L_j = |t_j|`` [m], the
     length of the parent segment; the direction ``u_j = t_j / L_j`` is kept.
   * ``base`` — for every joint whose parent is the root link (the chain bases: finger
     MCP centres, thumb CMC): its origin translation ``b_j`` [m] in the root (palm)
     frame, three parameters ``<joint>.base.x|y|z`` (e.g. ``IA.base.x``); the origin
     rotation is kept.  A change moves the joint's whole subtree rigidly.
   * ``marker_offset`` — each non-palm marker offset is written in a per-link basis
     ``(u, v1, v2)``: ``u`` the bone (the direction of the link's single child joint
     translation; for a terminal link the direction of the incoming translation; else
     ``x``), ``v1, v2`` perpendicular.  **Design choice** (lengths along the bone,
     marker offsets perpendicular to it): on a link with a bone length ``L`` the
     along-bone coordinate is tied to it, ``a = f L`` with the nominal fraction ``f``
     (markers keep their place relative to the joints when a segment is longer);
     only the two perpendicular coordinates are marker parameters.  A single extended
     pose cannot separate a free along-bone offset from the segment length (both move
     the distal markers along the bone), so without the tie neither could be
     recovered.  On links without a bone length (terminal links, e.g. the distal
     phalanx) the along-bone coordinate is a free parameter.
   * ``offset_angle`` — the joint angles at the reference pose, ``q_ref`` [rad].
3. **Identifiability** (numerical).  At the initial pose (angles-only IK with the
   nominal model) the Jacobian ``J`` of the weighted marker residuals w.r.t. all
   candidate parameters is formed.  Columns are visited in priority order: offset
   angles, lengths, bases (joint by joint, ``x y z``), free along-bone offsets,
   perpendicular offsets (each proximal to distal).  A column is *identifiable* when
   its component orthogonal to the span of the identifiable columns before it has a
   relative norm above :data:`IDENT_TOL` (0.01 for angles and lengths, 0.1 for bases,
   0.3 for marker offsets; a Gram-Schmidt / column-pivoted QR with a fixed pivot
   order); otherwise it lies (numerically) in their span: the parameter is fixed at
   the model's value and reported with the parameters it is coupled with.  Typically
   a marker's perpendicular offset competes with the joint angles proximal to it
   (both move the marker across the bone); the priority gives the angles precedence.

   *Bases after lengths, before marker offsets.*  A base coordinate moves every
   marker of its chain by the same vector; a length moves the markers distal to its
   joint along the bone; an angle rotates them.  A base is therefore told apart from
   these only by the markers whose position does not follow the length: a marker at
   along-bone fraction 0 (the MCP marker sits over the joint centre and stays there
   whatever the proximal length) or, through the fraction tie, a marker part-way along
   the first bone (the thumb's metacarpal-shaft marker, fraction 0.5: the CMC is
   extrapolated from it and the MCP marker).  Lengths keep their precedence (their
   determination does not rest on a marker at fraction 0 — they are the quantities
   the paper measures between joint markers) and a base coordinate takes what the
   lengths and angles leave; its tolerance (0.1) is above the lengths' because a base
   barely separable from them (e.g. base ``x`` vs the proximal length on a bone a few
   degrees off the palm ``x`` axis, relative residual ~0.02 with the tip/mid set)
   would only trade the joint centre against the length.  Marker offsets come last:
   a rigid shift of all markers of a chain is attributed to the joint centre, so the
   dorsal height of the MCP marker (and one lateral offset per chain) is then in the
   span of the base and kept at its nominal value — the skin-marker geometry is the
   model's assumption, the joint centre the measurement.

   Outcome for the bundled 19-marker set: all 15 angles, 10 lengths and 15 base
   coordinates identifiable (finger bases: relative residual ~0.55-1 from the MCP
   marker; thumb CMC ~0.2-0.33, through the metacarpal-shaft marker's tied fraction,
   so its accuracy rests on that marker's placement: an along-bone error ``e`` of T1
   moves the CMC and the metacarpal length by about ``2 e``); fixed are the
   perpendicular offsets of the markers over the DIP joints, the dorsal heights of
   the markers over the MCP and PIP joints, one or two more lateral offsets per finger
   (the finger's lateral place is its base ``y`` and abduction) and a few thumb
   coordinates.
   With the tip/mid set the bases' ``x`` and ``z`` (along the palm and dorsal) are not
   identifiable (no marker over the MCP: in the span of the proximal length and the
   MCP flexion; they keep the model's values, so a subject whose MCP centres differ
   from the model's gets biased lengths and angles), and the thumb's TI is not
   identifiable at a straight pose (only the nail marker follows TM, and TM and TI
   move it alike).
4. **Fit.**  ``scipy.optimize.least_squares`` (trust-region reflective, joint limits
   as bounds, analytic Jacobian) minimises over the free parameters ``theta``::

       sum_k w_k ||p_k(theta) - m_k||^2 / SIGMA_DATA^2 + sum_i (theta_i - theta_i0)^2 / s_i^2

   with ``p_k`` the model markers in the palm frame (Pinocchio forward kinematics of
   :class:`~mocap2joints.kinematics.model.HandModel`, the length and base changes added as the
   rigid translations they are), ``m_k`` the averaged registered markers, ``w_k`` the
   marker weights (palm markers excluded: they define the frame) and a weak prior
   towards the nominal values ``theta_i0`` with the sds ``s_i`` of
   :data:`PRIOR_SD` (angles 0.5 rad, lengths 20 % of nominal but >= 2 mm, base and
   marker coordinates 10 mm; data sd :data:`SIGMA_DATA` = 0.1 mm, so the prior moves a
   well-determined parameter by well under 0.1 % of its deviation from nominal; it
   only steadies weakly determined combinations).
5. **Uncertainty.**  ``Cov = (A^T W A / s^2 + diag(1 / s_i^2, 0))^-1`` where ``A``
   holds the Jacobian columns of the free parameters and of the palm registration
   error (a small rigid motion common to all markers, palm markers included: a
   nuisance that dominates the angle errors), and ``s^2`` the larger of the residual
   variance ``RSS / (n_rows - n_free - 6)`` and the variance of a window-mean marker
   coordinate estimated from ten block means (``sd_source`` says which; one pose
   leaves few residual degrees of freedom, so the scatter is the steadier estimate).
6. **Extension check.**  A finger whose flexion DoFs exceed ``max_flexion_deg`` at
   the fitted reference pose rejects the trial (error naming fingers and angles
   [deg]).  Flexion DoFs: TM TI, IM IP, MM MP, RM RP, LM LP for the bundled model;
   for other URDFs the joints of a chain (the first joint below the root starts a
   chain) whose axis is parallel (within 20 deg) to the chain's last joint axis.

``CalibrationConfig.fit_lengths`` switches lengths and bases together (both are the
segment geometry of the URDF).

Output: a new :class:`HandModel` (URDF written by :mod:`mocap2joints.kinematics.urdf` — joint origin
translations ``u_j L_j`` and ``b_j`` — and a marker set with the fitted offsets) and
``zero_offsets = q_ref`` [rad]: the pipeline reports angles as ``q - zero_offsets``
(the subject's reference pose is zero).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from mocap2joints.calibration.identifiability import IDENT_TOL, identify, priority
from mocap2joints.calibration.result import CalibrationResult
from mocap2joints.calibration.subject import write_subject
from mocap2joints.calibration.uncertainty import PRIOR_SD, SIGMA_DATA, uncertainty
from mocap2joints.calibration.windows import mean_sd, quiet, reject_outliers, stillest_window
from mocap2joints.config import CalibrationConfig, PalmConfig
from mocap2joints.conventions import FLEXION_DOFS
from mocap2joints.errors import CalibrationError
from mocap2joints.kinematics.model import HandModel
from mocap2joints.kinematics.parametric import ParametricView, axis_label
from mocap2joints.preprocess.frames import register_palm
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["CalibrationResult", "calibrate", "write_subject", "IDENT_TOL", "PRIOR_SD",
           "SIGMA_DATA", "FLEXION_DOFS"]

log = logging.getLogger(__name__)

_DEFAULT_CONFIG = CalibrationConfig()


# --------------------------------------------------------------------------- calibrate
def calibrate(model: HandModel, reference: MarkerTrajectories, /, *,
              config: CalibrationConfig = _DEFAULT_CONFIG) -> CalibrationResult:
    """Calibrate ``model`` on a static reference trial (see the module docstring).

    Parameters
    ----------
    model : HandModel
        Nominal model (the starting point and the prior's centre).
    reference : MarkerTrajectories
        Reference trial in S_MC [m], ``names == model.marker_names``; fingers extended.
    config : CalibrationConfig
        Window length, stillness / extension thresholds, parameter groups.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationError
        Trial not still, not extended, palm not registrable, markers missing.
    """
    if tuple(reference.names) != model.marker_names:
        raise CalibrationError(
            f"reference trial markers {', '.join(reference.names)} do not match the marker set "
            f"{', '.join(model.marker_names)}; select/rename them first (markerset.match_labels)")
    geom = ParametricView(model, tie_along=config.fit_lengths)
    chains = _chain_labels(model, geom)
    ref = _reference(model, reference, config, chains["marker"])
    prob = _Problem.build(model, geom, ref)
    names, kinds = _param_names(model, geom)
    theta_nom = geom.nominal()
    # initial pose: angles only, nominal geometry
    angle_free = np.zeros(geom.size, bool)
    angle_free[:geom.n] = True
    theta_init = prob.solve(angle_free, theta_nom)
    # identifiability at the initial pose, then the fit of what is identifiable
    enabled = _enabled(geom, config)
    ident, rel, coupled = _identifiable(geom, prob, theta_init, enabled, names, kinds)
    free = ident & enabled
    theta0 = theta_init.copy()
    theta0[~free] = theta_nom[~free]
    theta = prob.solve(free, theta0) if free.any() else theta0
    # residuals, noise, uncertainty
    P, J = geom.evaluate(theta, jac=True)
    res = _residuals(model, P, ref)
    ms = model.markerset
    s2, sd_source, sds = uncertainty(P, J, ref.target, free, prob.prior,
                                     ref.measured & (ms.weights > 0), prob.sw,
                                     mean_sd(ref.window)[prob.use])
    q = theta[:geom.n]
    _check_extended(model, geom, chains, q, config)
    fit = _Fit(names, kinds, theta_nom, theta, sds, ident, free, enabled, rel, coupled)
    params = _param_table(geom, fit, ref.measured) + _tied_rows(geom, fit)
    nfit = int(free.sum())
    use = prob.use
    log.info("calibrated %s: %d parameters fitted, %d fixed; rms residual %.3f mm",
             model.source, nfit, geom.size - nfit,
             float(np.sqrt(np.nanmean(res[use] ** 2))) if use.any() else float("nan"))
    return CalibrationResult(
        model=_calibrated_model(model, geom, theta), zero_offsets=q.copy(), parameters=params,
        residuals_mm=res * 1e3, window=(ref.t0, ref.t1), reference_markers=ref.target,
        motion_mm=ref.motion_mm, noise_sd_mm=float(np.sqrt(s2) * 1e3), sd_source=sd_source,
        nominal_model=model, config=config, palm_rms_mm=ref.palm_rms_mm, n_frames=ref.n_frames,
        outliers=ref.outliers)


# --------------------------------------------------------------------------- reference
@dataclass(frozen=True, eq=False)
class _Reference:
    """The averaged reference window registered into the palm frame."""

    target: np.ndarray  # (M, 3) averaged markers in S_H [m] (NaN: not measured)
    measured: np.ndarray  # (M,) bool, measured in at least half the window
    window: np.ndarray  # (n, M, 3) window samples, outliers NaN [m]
    outliers: np.ndarray  # (M,) int, outlier samples per marker
    motion_mm: np.ndarray  # (M,) marker sd in the window [mm]
    t0: float
    t1: float
    n_frames: int
    palm_rms_mm: float


def _reference(model: HandModel, reference: MarkerTrajectories, config: CalibrationConfig,
               chain_of_marker: list) -> _Reference:
    """Stillest window, stillness check, window average and palm registration."""
    names = model.marker_names
    n_win = max(2, int(round(config.window_s * reference.rate_hz)))
    if n_win > reference.n_frames:
        log.warning("reference trial (%d samples) is shorter than the %.3g s window; "
                    "using all of it", reference.n_frames, config.window_s)
        n_win = reference.n_frames
    i0, _ = stillest_window(reference.positions, n_win)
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
        raise CalibrationError(
            f"reference trial is not still: in its stillest {config.window_s:g} s window "
            f"(t = {t0:.3f}-{t1:.3f} s) marker sd exceeds max_motion_mm = "
            f"{config.max_motion_mm:g} mm for {what}; record a still reference pose")
    avg, measured = _average(model, win, n_win, t0, t1)
    target, palm_rms = _register(model, avg, reference.rate_hz)
    return _Reference(target, measured, win, n_outliers, motion_mm, t0, t1, n_win, palm_rms)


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
        log.warning("markers %s missing in the reference window: their parameters are fixed",
                    ", ".join(lost))
    return avg, measured


def _register(model: HandModel, avg: np.ndarray, rate_hz: float) -> tuple[np.ndarray, float]:
    """Averaged markers registered onto the model's palm markers: (M, 3) in S_H, rms [mm]."""
    ms = model.markerset
    one = MarkerTrajectories(avg[None], model.marker_names, rate_hz)
    reg = register_palm(one, ms.palm, ms.offsets[ms.palm_indices], config=PalmConfig(),
                        weights=ms.weights[ms.palm_indices])
    if not reg.ok[0]:
        raise CalibrationError(f"the averaged reference palm markers cannot be registered "
                               f"({reg.reason[0]}, rms {reg.rms_mm[0]:.2f} mm); check the palm "
                               "markers of the reference trial")
    return reg.markers.positions[0], float(reg.rms_mm[0])


def _residuals(model: HandModel, P: np.ndarray, ref: _Reference) -> np.ndarray:
    """Marker residual norms (M,) [m]; palm markers: registration residual; NaN: not measured."""
    ms = model.markerset
    res = np.linalg.norm(P - ref.target, axis=1)
    palm = ms.palm_indices
    res[palm] = np.linalg.norm(ref.target[palm] - ms.offsets[palm], axis=1)
    res[~ref.measured] = np.nan
    return res


# --------------------------------------------------------------------------- fit
@dataclass(frozen=True, eq=False)
class _Problem:
    """Weighted, prior-regularised least squares over a subset of ``theta``."""

    geom: ParametricView
    target: np.ndarray  # (M, 3) [m]
    use: np.ndarray  # (M,) bool, markers in the data term
    sw: np.ndarray  # (M,) sqrt of the marker weights
    prior: np.ndarray  # (size,) prior sds
    lo: np.ndarray
    hi: np.ndarray
    theta_nom: np.ndarray

    @classmethod
    def build(cls, model: HandModel, geom: ParametricView, ref: _Reference) -> _Problem:
        """Data: measured, weighted, non-palm markers; prior and bounds of :data:`PRIOR_SD`."""
        ms = model.markerset
        palm = np.zeros(model.n_markers, bool)
        palm[ms.palm_indices] = True
        prior = np.concatenate([np.full(geom.n, PRIOR_SD["offset_angle"]),
                                np.maximum(PRIOR_SD["length_rel"] * geom.L0,
                                           PRIOR_SD["length_min"]),
                                np.full(geom.nB, PRIOR_SD["base"]),
                                np.full(geom.nC, PRIOR_SD["marker_offset"])])
        lo = np.concatenate([model.lower, 0.2 * geom.L0, np.full(geom.nB + geom.nC, -np.inf)])
        hi = np.concatenate([model.upper, 5.0 * geom.L0, np.full(geom.nB + geom.nC, np.inf)])
        return cls(geom, ref.target, ref.measured & ~palm & (ms.weights > 0),
                   np.sqrt(ms.weights), prior, lo, hi, geom.nominal())

    @property
    def rows(self) -> np.ndarray:
        """(3M,) bool: residual rows in the data term."""
        return np.repeat(self.use, 3)

    @property
    def wrow(self) -> np.ndarray:
        """Sqrt weights of the data rows."""
        return np.repeat(self.sw, 3)[self.rows]

    def solve(self, free: np.ndarray, theta0: np.ndarray) -> np.ndarray:
        """``theta0`` with its ``free`` entries fitted (trust-region reflective, bounded)."""
        geom, rows, wrow, prior = self.geom, self.rows, self.wrow, self.prior
        lo, hi, nom = self.lo[free], self.hi[free], self.theta_nom[free]

        def fun(x):
            th = theta0.copy()
            th[free] = x
            r = (geom.evaluate(th) - self.target).ravel()[rows] * wrow / SIGMA_DATA
            return np.concatenate([r, (x - nom) / prior[free]])

        def jac(x):
            th = theta0.copy()
            th[free] = x
            _, J = geom.evaluate(th, jac=True)
            Jd = J[rows][:, free] * wrow[:, None] / SIGMA_DATA
            return np.vstack([Jd, np.diag(1.0 / prior[free])])

        span = hi - lo
        x0 = np.clip(theta0[free], lo + 1e-6 * np.minimum(span, 1), hi - 1e-6 * np.minimum(span, 1))
        sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf",
                            x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=500)
        out = theta0.copy()
        out[free] = sol.x
        return out


def _enabled(geom: ParametricView, config: CalibrationConfig) -> np.ndarray:
    """Parameters the settings allow to fit (lengths and bases: the segment geometry)."""
    enabled = np.zeros(geom.size, bool)
    enabled[:geom.n] = config.fit_offsets
    enabled[geom.n:geom.c0] = config.fit_lengths
    enabled[geom.c0:] = config.fit_markers
    return enabled


def _identifiable(geom: ParametricView, prob: _Problem, theta: np.ndarray, enabled: np.ndarray,
                  names: list[str], kinds: list[str]):
    """Identifiability at ``theta``: (identifiable, relative residual, coupling) per parameter."""
    _, J0 = geom.evaluate(theta, jac=True)
    Jw = J0[prob.rows] * prob.wrow[:, None]
    order = priority(geom)
    order = [j for j in order if enabled[j]] + [j for j in order if not enabled[j]]
    tol = np.array([IDENT_TOL[k] for k in kinds])
    return identify(Jw, order, names, tol)


def _calibrated_model(model: HandModel, geom: ParametricView, theta: np.ndarray) -> HandModel:
    """The new model: URDF with the fitted lengths and bases, marker set with the offsets."""
    ms = model.markerset
    offsets = np.round(geom.offsets(theta), 9) + 0.0
    new_ms = ms.with_offsets({m.name: offsets[k] for k, m in enumerate(ms.markers)
                              if m.name not in ms.palm})
    return HandModel(geom.urdf_text(geom.lengths(theta), geom.bases(theta)), new_ms,
                     source=f"{model.source} (calibrated)")


# --------------------------------------------------------------------------- report
def _param_names(model: HandModel, geom: ParametricView) -> tuple[list[str], list[str]]:
    base = [f"{j}.base.{a}" for j in geom.base_joint for a in "xyz"]
    names = (list(model.dof_names) + [f"{j}.length" for j in geom.len_joint] + base
             + geom.coef_label)
    kinds = (["offset_angle"] * geom.n + ["length"] * geom.nL + ["base"] * geom.nB
             + ["marker_offset"] * geom.nC)
    return names, kinds


@dataclass(frozen=True, eq=False)
class _Fit:
    """Per-parameter outcome of the fit (arrays over ``theta``)."""

    names: list[str]
    kinds: list[str]
    nominal: np.ndarray
    theta: np.ndarray
    sds: np.ndarray
    ident: np.ndarray  # identifiable
    free: np.ndarray  # fitted (identifiable and enabled)
    enabled: np.ndarray  # allowed by the settings
    rel: np.ndarray  # relative residual of the identifiability test
    coupled: dict[int, list[str]]  # parameters a non-identifiable one is coupled with


def _param_table(geom: ParametricView, fit: _Fit, measured: np.ndarray) -> list[dict[str, Any]]:
    """One row per parameter: values, sd, identifiability and why it was fixed."""
    names, kinds, nominal, theta, sds = fit.names, fit.kinds, fit.nominal, fit.theta, fit.sds
    ident, free, enabled, rel, coupled = fit.ident, fit.free, fit.enabled, fit.rel, fit.coupled
    flags = {"offset_angle": "fit_offsets", "length": "fit_lengths", "base": "fit_lengths",
             "marker_offset": "fit_markers"}
    out = []
    for j, name in enumerate(names):
        kind = kinds[j]
        d: dict[str, Any] = {"name": name, "kind": kind,
                             "unit": "rad" if kind == "offset_angle" else "m",
                             "nominal": float(nominal[j]), "fitted": float(theta[j]),
                             "sd": float(sds[j]) if free[j] else 0.0,
                             "identifiable": bool(ident[j]), "fixed": bool(not free[j]),
                             "rel_residual": float(rel[j]), "reason": ""}
        if kind == "length":
            k = j - geom.n
            d.update(joint=geom.len_joint[k], segment=geom.len_segment[k])
        elif kind == "base":
            k, ax = divmod(j - geom.n - geom.nL, 3)
            d.update(joint=geom.base_joint[k], axis="xyz"[ax])
        elif kind == "marker_offset":
            m, ax = geom.coef_index[j - geom.c0]
            d.update(marker=geom.model.marker_names[m], direction="along" if ax == 0 else "perp")
        if not enabled[j]:
            d["reason"] = f"not fitted (CalibrationConfig.{flags[kind]} = False)"
        elif not ident[j]:
            if kind == "marker_offset" and not measured[geom.coef_index[j - geom.c0][0]]:
                d["reason"] = "marker not measured in the reference window"
            elif coupled.get(j):
                d["reason"] = (f"not identifiable: in the span of {', '.join(coupled[j])} "
                               f"(relative residual {rel[j]:.3g} <= {IDENT_TOL[kind]})")
            else:
                d["reason"] = "not identifiable: no measured marker depends on it"
        out.append(d)
    return out


def _tied_rows(geom: ParametricView, fit: _Fit) -> list[dict[str, Any]]:
    """Rows of the along-bone marker coordinates tied to a length (derived parameters)."""
    names, theta, sds, ident, free, rel = fit.names, fit.theta, fit.sds, fit.ident, fit.free, fit.rel
    out = []
    for m in np.flatnonzero(geom.tie >= 0):
        k = geom.tie[m]
        lj = geom.n + k
        label = axis_label(geom.basis[m, :, 0], 0)
        out.append({"name": f"{geom.model.marker_names[m]}.{label}", "kind": "marker_offset",
                    "unit": "m", "nominal": float(geom.frac[m] * geom.L0[k]),
                    "fitted": float(geom.frac[m] * theta[lj]),
                    "sd": float(geom.frac[m] * sds[lj]) if free[lj] else 0.0,
                    "identifiable": bool(ident[lj]), "fixed": bool(not free[lj]),
                    "rel_residual": float(rel[lj]),
                    "reason": f"along-bone offset tied to {names[lj]} (fraction "
                              f"{geom.frac[m]:.4f})",
                    "marker": geom.model.marker_names[m], "direction": "along",
                    "tied_to": names[lj], "fraction": float(geom.frac[m])})
    return out


def _chain_labels(model: HandModel, geom: ParametricView) -> dict[str, list]:
    """Chain label per DoF and per marker (the convention's fingers, else the chain's link)."""
    label: dict[str | None, str] = {None: "palm"}
    for d, ch in zip(model.dof_names, geom.dof_chain, strict=True):
        label.setdefault(ch, model.convention.finger_of(d) or str(ch))
    links = [geom.links[i] for i in geom.m_link]
    return {"dof": [label[c] for c in geom.dof_chain],
            "marker": [label.get(geom.link_chain[k], "palm") for k in links]}


def _flexion_dofs(model: HandModel, geom: ParametricView) -> list[int]:
    """Flexion DoFs: the convention's, else joints parallel to their chain's last joint."""
    if model.convention.flexion:
        return [i for i, d in enumerate(model.dof_names) if d in model.convention.flexion]
    T = model.link_transforms(model.neutral())
    w = np.array([T[geom.links[c]][:3, :3] @ a for c, a in zip(geom.dof_child, geom.dof_axis,
                                                                 strict=True)]).reshape(-1, 3)
    out = []
    for ch in set(geom.dof_chain):
        idx = [i for i, c in enumerate(geom.dof_chain) if c == ch]
        last = w[idx[-1]]
        out += [i for i in idx if abs(w[i] @ last) > np.cos(np.deg2rad(20))]
    return sorted(out)


def _check_extended(model, geom, chains, q, config) -> None:
    lim = np.deg2rad(config.max_flexion_deg)
    bad = [i for i in _flexion_dofs(model, geom) if abs(q[i]) > lim]
    if not bad:
        return
    by: dict[str, list[str]] = {}
    for i in bad:
        by.setdefault(chains["dof"][i], []).append(f"{model.dof_names[i]} "
                                                   f"{np.rad2deg(q[i]):.1f} deg")
    what = "; ".join(f"{f}: {', '.join(v)}" for f, v in by.items())
    raise CalibrationError(
        f"reference pose is not extended ({what} exceed max_flexion_deg = "
        f"{config.max_flexion_deg:g} deg); record the reference with the fingers straight")
