"""Realistic synthetic calibration subjects: bent rest poses, misplaced markers, ROM trials.

SYNTHETIC data.  A subject (:func:`realistic_subject`) is the bundled hand scaled by a
size factor in :data:`~mocap2joints.synth.hands.REALISTIC_SIZE_RANGE` (0.85-1.15),
per-segment factors in [0.9, 1.1], per-chain base factors in [0.95, 1.05] plus a shift of
+-3 mm per coordinate; its markers keep their fraction along each segment and are then
misplaced by U(-2, 2) mm per coordinate (palm markers included).  Its rest pose is
natural (:data:`~mocap2joints.synth.hands.NATURAL_REST_DEG`: thumb TM 30-50 deg, finger
MCPs 0-35 deg).  Trials: a still reference (:func:`reference_trial`), a range-of-motion
trial (:func:`rom_trial`: each finger flexes and spreads, the thumb circles) and random
postures (:func:`posture_frames`).  Markers are produced by the independent NumPy FK of
:func:`~mocap2joints.synth.hands.forward_markers` and placed in the capture frame by a
random palm pose; a left-handed subject is the mirror image (``y -> -y`` of every
capture-frame marker) of a right hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from mocap2joints.conventions import DOF_NAMES
from mocap2joints.kinematics.handparams import HandParams, hand_params_to_urdf, load_hand_params
from mocap2joints.kinematics.markerset import MarkerSet, load_markerset
from mocap2joints.synth.hands import (
    REALISTIC_SIZE_RANGE,
    draw_natural_reference,
    forward_markers,
    misplace_markers,
    rom_angles,
    scale_hand,
    scale_markerset,
    shift_bases,
)
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["RealisticSubject", "realistic_subject", "true_parameters", "reference_trial", "rom_trial",
           "rest_then_rom_trial", "posture_frames", "MIRROR"]

#: Mirror of the capture frame that turns a right hand into a left one (``y -> -y``).
MIRROR = np.diag([1.0, -1.0, 1.0])


@dataclass(frozen=True, eq=False)
class RealisticSubject:
    """A synthetic subject with known geometry (SYNTHETIC).

    Attributes
    ----------
    params : HandParams
        True hand; ``markerset`` its true (misplaced) markers.
    q_ref : ndarray (n_dof,)
        True rest-pose angles [rad].
    size_factor : float
    side : {"right", "left"}
    segment_factors, base_factors : dict
        Per-segment / per-chain scale factors drawn on top of ``size_factor`` (bases are
        then shifted; the true bases are in ``params``).
    """

    params: HandParams
    markerset: MarkerSet
    q_ref: np.ndarray
    size_factor: float
    side: str = "right"
    segment_factors: dict = field(default_factory=dict)
    base_factors: dict = field(default_factory=dict)

    @cached_property
    def model(self):
        """Pinocchio model of the true hand (right-handed geometry)."""
        from mocap2joints.kinematics.model import HandModel

        return HandModel(hand_params_to_urdf(self.params), self.markerset, source="truth")

    def markers_H(self, Q: np.ndarray) -> np.ndarray:
        """True markers (T, M, 3) [m] in the palm frame for absolute angles ``Q``."""
        return forward_markers(self.params, self.markerset, Q)


def realistic_subject(rng: np.random.Generator, *, side: str = "right",
                      misplacement_m: float = 2e-3, natural: bool = True) -> RealisticSubject:
    """Draw a subject (module docstring); ``natural=False``: reference angles 0."""
    nominal = load_hand_params()
    size = float(rng.uniform(*REALISTIC_SIZE_RANGE))
    params, seg_f, base_f = scale_hand(nominal, rng, size_factor=size)
    params = shift_bases(params, rng)
    ms = scale_markerset(load_markerset(), nominal, params, size_factor=size)
    if misplacement_m > 0:
        ms = misplace_markers(ms, rng, half_range_m=misplacement_m)
    q_ref = draw_natural_reference(rng) if natural else np.zeros(len(DOF_NAMES))
    return RealisticSubject(replace(params, name="synthetic_realistic"), ms, q_ref, size, side,
                            seg_f, base_f)


def _to_capture(subject: RealisticSubject, XH: np.ndarray, rng: np.random.Generator,
                noise_m: float) -> np.ndarray:
    """Markers in a random capture frame (mirrored for a left hand), with white noise."""
    R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    p = np.array([0.4, 0.3, 1.0]) + rng.uniform(-0.1, 0.1, 3)
    X = XH @ R.T + p
    if subject.side == "left":
        X = X @ MIRROR
    if noise_m > 0:
        X = X + rng.standard_normal(X.shape) * noise_m
    return X


def reference_trial(subject: RealisticSubject, rng: np.random.Generator, *, rate_hz: float = 100.0,
                    duration_s: float = 1.5, noise_m: float = 0.0) -> MarkerTrajectories:
    """A still reference trial at ``q_ref`` (no tremor) [m, S_MC]."""
    n = int(round(duration_s * rate_hz))
    XH = subject.markers_H(np.broadcast_to(subject.q_ref, (n, len(subject.q_ref))))
    names = tuple(m.name for m in subject.markerset.markers)
    return MarkerTrajectories(_to_capture(subject, XH, rng, noise_m), names, rate_hz,
                              meta={"synthetic": True})


def rom_trial(subject: RealisticSubject, rng: np.random.Generator, *, rate_hz: float = 100.0,
              duration_s: float = 10.0, noise_m: float = 0.0) -> MarkerTrajectories:
    """A range-of-motion trial (:func:`~mocap2joints.synth.hands.rom_angles`) [m, S_MC].

    Sampled at 100 Hz by default, the low end of real ROM captures (100-240 Hz).
    """
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    lo, hi = subject.params.limits(DOF_NAMES)
    Q = rom_angles(subject.q_ref, lo, hi, t)
    names = tuple(m.name for m in subject.markerset.markers)
    return MarkerTrajectories(_to_capture(subject, subject.markers_H(Q), rng, noise_m), names,
                              rate_hz, meta={"synthetic": True})


def rest_then_rom_trial(subject: RealisticSubject, rng: np.random.Generator, *,
                        rate_hz: float = 100.0, rest_s: float = 1.5, rom_s: float = 10.0,
                        noise_m: float = 0.0) -> tuple[MarkerTrajectories, np.ndarray]:
    """A trial that opens with the hand at rest, then a range of motion (no static trial).

    Returns the markers [m, S_MC] and the true absolute angles (T, n_dof) [rad].
    """
    n_rest, n_rom = int(round(rest_s * rate_hz)), int(round(rom_s * rate_hz))
    lo, hi = subject.params.limits(DOF_NAMES)
    Q = np.vstack([np.broadcast_to(subject.q_ref, (n_rest, len(lo))),
                   rom_angles(subject.q_ref, lo, hi, np.arange(n_rom) / rate_hz)])
    names = tuple(m.name for m in subject.markerset.markers)
    return MarkerTrajectories(_to_capture(subject, subject.markers_H(Q), rng, noise_m), names,
                              rate_hz, meta={"synthetic": True}), Q


def posture_frames(subject: RealisticSubject, rng: np.random.Generator, n: int, *,
                   noise_m: float = 0.0) -> tuple[MarkerTrajectories, np.ndarray]:
    """``n`` random postures: markers [m, S_MC] and true angles relative to ``q_ref`` [rad].

    Angles are uniform over the middle 80 % of each joint's range.
    """
    lo, hi = subject.params.limits(DOF_NAMES)
    Q = lo + (hi - lo) * rng.uniform(0.1, 0.9, (n, len(lo)))
    names = tuple(m.name for m in subject.markerset.markers)
    X = _to_capture(subject, subject.markers_H(Q), rng, noise_m)
    return MarkerTrajectories(X, names, 50.0, meta={"synthetic": True}), Q - subject.q_ref


def true_parameters(subject: RealisticSubject) -> dict[str, float]:
    """Every shared calibration parameter's true value, by its ``calibration.json`` name.

    Read from the true model's own geometry (:class:`ParametricView` of ``subject.model``):
    segment lengths, chain bases, the markers' coefficients and the palm markers' offsets
    [m] -- the oracle calibration is compared against.
    """
    from mocap2joints.kinematics.parametric import ParametricView

    m = subject.model
    v = ParametricView(m, tie_along=False)
    out = {f"{j}.length": v.L0[k] for k, j in enumerate(v.len_joint)}
    out.update({f"{j}.base.{'xyz'[a]}": v.B0[b, a] for b, j in enumerate(v.base_joint)
                for a in range(3)})
    out.update({v.coef_label[c]: v.coef0[mk, d] for c, (mk, d) in enumerate(v.coef_index)})
    off = m.markerset.offsets
    out.update({f"{m.marker_names[k]}.{'xyz'[a]}": off[k, a] for k in m.markerset.palm_indices
                for a in range(3)})
    return {k: float(val) for k, val in out.items()}
