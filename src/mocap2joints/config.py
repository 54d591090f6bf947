"""Typed, frozen, documented settings for every processing step.

Each step of the pipeline takes one of these dataclasses; :class:`Settings` groups
them so that a run can be described (and hashed for provenance / resumability) as a
single object.  Lengths in metres, angles in radians, durations in seconds, unless a
field name says otherwise (``*_mm``, ``*_deg``).
"""

from __future__ import annotations

import hashlib
import json
import numbers
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar, Literal

from mocap2joints.errors import ConfigError

__all__ = [
    "PalmConfig",
    "GapConfig",
    "FilterConfig",
    "CalibrationConfig",
    "IKConfig",
    "RobustConfig",
    "StaticConfig",
    "QualityConfig",
    "PriorConfig",
    "EvaluationConfig",
    "PosteriorConfig",
    "Settings",
]


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _is_real(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _check_reals(obj: Any, *names: str) -> None:
    """Every field in ``names`` is a real number (not a bool, not a string)."""
    for name in names:
        value = getattr(obj, name)
        _check(_is_real(value), f"{type(obj).__name__}.{name} must be a number, got {value!r}")


@dataclass(frozen=True)
class PalmConfig:
    """How the palm (root) pose is obtained.

    Attributes
    ----------
    method : {"kabsch", "joint"}
        ``"kabsch"``: least-squares rigid registration of the measured palm markers
        onto the model's palm markers, frame by frame, then finger IK with the palm
        fixed.  ``"joint"``: start from that registration and estimate the palm pose
        together with the joints from all markers (a free-flyer root).
    max_rms_mm : float
        A frame whose palm registration leaves an RMS residual above this [mm] is
        flagged (``palm_ok = False``) and not solved.
    min_area_mm2 : float
        Palm triangles with an area below this [mm^2] are degenerate (flagged).
    """

    method: Literal["kabsch", "joint"] = "joint"
    max_rms_mm: float = 5.0
    min_area_mm2: float = 50.0

    def __post_init__(self):
        _check(self.method in ("kabsch", "joint"),
               f"palm method must be 'kabsch' or 'joint', got {self.method!r}")
        _check_reals(self, "max_rms_mm", "min_area_mm2")
        _check(self.max_rms_mm > 0, f"palm max_rms_mm must be > 0, got {self.max_rms_mm}")
        _check(self.min_area_mm2 >= 0, f"palm min_area_mm2 must be >= 0, got {self.min_area_mm2}")


@dataclass(frozen=True)
class GapConfig:
    """Spike removal and gap filling.

    Attributes
    ----------
    max_gap_s : float
        Longest gap that is filled [s] (default 0.05 s = 24 samples at 480 Hz);
        longer gaps stay missing.  0 disables filling.
    method : {"cubic", "linear"}
        Interpolation per coordinate (``"cubic"``: a cubic spline through the
        measured samples around the gap).
    context_s : float
        Measured samples used on each side of a gap for the spline [s].
    max_spike_mm : float or None
        Single-sample spikes (ghost markers, swaps) are removed before filling
        (:func:`mocap2joints.preprocess.gaps.remove_spikes`): a sample farther than this [mm]
        from the midpoint of its two neighbours.  That distance is the second
        difference over 2: 0.5 mm noise gives it an sd of 0.61 mm per coordinate
        (``sqrt(1.5) * 0.5``; 5 mm is > 8 sd in 3-D), and motion gives
        ``a / (2 f^2)`` (acceleration ``a``, rate ``f``): 5 mm takes 2300 m/s^2
        at 480 Hz and 23 m/s^2 at 48 Hz, against ~2 m/s^2 for finger motion in
        grasping (< 0.5 mm at 48 Hz, ~0.005 mm at 480 Hz).  Raise it for fast
        movements sampled slowly.  ``None`` or 0 disables.
    keep_zeros : bool
        Keep exact ``0,0,0`` samples as positions (``--keep-zeros``).  By default
        they are lost samples (Vicon TRC / CSV exports write a lost sample so),
        counted per marker (:func:`mocap2joints.io.lost.mark_lost_samples`; samples
        beyond :data:`mocap2joints.io.lost.MAX_COORDINATE_M` are always lost).
    """

    max_gap_s: float = 0.05
    method: Literal["cubic", "linear"] = "cubic"
    context_s: float = 0.05
    max_spike_mm: float | None = 5.0
    keep_zeros: bool = False

    def __post_init__(self):
        _check_reals(self, "max_gap_s", "context_s")
        _check(self.max_gap_s >= 0, f"max_gap_s must be >= 0, got {self.max_gap_s}")
        _check(self.context_s > 0, f"gap context_s must be > 0, got {self.context_s}")
        _check(self.max_spike_mm is None
               or (_is_real(self.max_spike_mm) and self.max_spike_mm >= 0),
               f"max_spike_mm must be >= 0 or None (disabled), got {self.max_spike_mm}")
        _check(self.method in ("cubic", "linear"),
               f"gap method must be 'cubic' or 'linear', got {self.method!r}")


@dataclass(frozen=True)
class FilterConfig:
    """Marker pre-filter (zero-lag).

    Attributes
    ----------
    kind : str
        A name in the filter registry
        :data:`mocap2joints.preprocess.filtering.FILTERS`; built in:
        ``"moving_average"``: centred moving average (the paper's filter);
        ``"butterworth"``: forward-backward (zero-phase) Butterworth low-pass;
        ``"none"``: no filtering.  More with
        :func:`~mocap2joints.preprocess.filtering.register_filter`.
    window_s : float
        Moving-average window [s]; rounded to the nearest odd number of samples.
    window_samples : int or None
        Window in samples (odd); overrides ``window_s`` when set.
    edge : {"shrink", "nan"}
        Near the ends the window shrinks symmetrically (``"shrink"``: stays centred,
        no lag) or the output is NaN (``"nan"``).
    min_fraction : float
        A moving-average output needs at least this fraction of the window measured.
    cutoff_hz, order
        Butterworth cut-off [Hz] and order.
    """

    kind: str = "moving_average"
    window_s: float = 0.05
    window_samples: int | None = None
    edge: Literal["shrink", "nan"] = "shrink"
    min_fraction: float = 0.5
    cutoff_hz: float = 6.0
    order: int = 4

    def __post_init__(self):
        # the registry loads numpy, never scipy (filtering imports scipy lazily)
        from mocap2joints.preprocess.filtering import FILTERS

        _check(isinstance(self.kind, str) and self.kind in FILTERS,
               f"unknown filter kind {self.kind!r} (valid: {', '.join(FILTERS)})")
        _check_reals(self, "window_s", "min_fraction", "cutoff_hz")
        if self.window_samples is not None:
            _check(_is_int(self.window_samples) and self.window_samples >= 1
                   and self.window_samples % 2 == 1,
                   f"window_samples must be a positive odd integer, got {self.window_samples}")
        _check(self.window_s > 0, f"window_s must be > 0, got {self.window_s}")
        _check(self.edge in ("shrink", "nan"), f"edge must be 'shrink' or 'nan', got {self.edge!r}")
        _check(0 < self.min_fraction <= 1, f"min_fraction must be in (0, 1], got {self.min_fraction}")
        _check(self.cutoff_hz > 0, f"cutoff_hz must be > 0, got {self.cutoff_hz}")
        _check(_is_int(self.order) and self.order >= 1,
               f"filter order must be an integer >= 1, got {self.order!r}")

    def window_for(self, rate_hz: float) -> int:
        """Odd moving-average window in samples at ``rate_hz``."""
        if self.window_samples is not None:
            return self.window_samples
        n = int(round(self.window_s * rate_hz))
        return max(1, n + (1 - n % 2))


@dataclass(frozen=True)
class CalibrationConfig:
    """Subject calibration (reference window + range-of-motion frames, MAP fit).

    Attributes
    ----------
    window_s : float
        The stillest window of this length in the reference trial is averaged [s].
    max_motion_mm : float
        Marker motion (sd within the window) above this [mm] rejects the trial as
        not still.
    max_flexion_deg : float
        A reference pose with a flexion DoF beyond this [deg] gives a warning naming
        the joints (the reference angles are the zero of every output angle).
    reference : {"natural", "extended"}
        Centre of the reference-angle prior: a natural rest pose (thumb MCP about
        40 deg, finger MCPs 17-20 deg, sd 12 deg) or the straight pose (0 +- 5 deg).
    marker_sd_mm : float
        Expected marker-placement error per coordinate [mm] (prior sd of every marker
        offset): 2 mm for markers stuck on by hand, 0.3 mm for markers placed where
        the marker set says.
    rom_frames : int
        Range-of-motion frames used in the fit (chosen for diversity; every usable
        frame when the trials have fewer): 500, about 5 s of a 100 Hz trial's frames,
        about 4 s CPU (the fit is information-limited: with 0.3 mm marker noise, 30
        frames cost +0.73 deg median, up to +1.28 deg, over 20 synthetic subjects,
        500 frames +0.33 deg, up to +0.60 deg).
    holdout_frames : int
        Further range-of-motion frames held out for cross-validated residuals.
    fit_lengths, fit_offsets, fit_markers : bool
        Which parameter groups to estimate (a group switched off is held at its
        prior mean; ``fit_offsets`` is kept for compatibility: the reference angles
        are always estimated, as the zero of the outputs).
    """

    window_s: float = 1.0
    max_motion_mm: float = 2.0
    max_flexion_deg: float = 25.0
    reference: str = "natural"
    marker_sd_mm: float = 2.0
    rom_frames: int = 500
    holdout_frames: int = 10
    fit_lengths: bool = True
    fit_offsets: bool = True
    fit_markers: bool = True

    def __post_init__(self):
        _check_reals(self, "window_s", "max_motion_mm", "max_flexion_deg", "marker_sd_mm")
        _check(self.window_s > 0, f"calibration window_s must be > 0, got {self.window_s}")
        _check(self.max_motion_mm > 0,
               f"calibration max_motion_mm must be > 0, got {self.max_motion_mm}")
        _check(0 < self.max_flexion_deg <= 180,
               f"calibration max_flexion_deg must be in (0, 180], got {self.max_flexion_deg}")
        _check(self.reference in ("natural", "extended"),
               f"calibration reference must be natural or extended, got {self.reference!r}")
        _check(0 < self.marker_sd_mm <= 50,
               f"calibration marker_sd_mm must be in (0, 50] mm, got {self.marker_sd_mm}")
        for name in ("rom_frames", "holdout_frames"):
            value = getattr(self, name)
            _check(_is_int(value) and 0 <= value <= 1000,
                   f"calibration {name} must be an integer in [0, 1000], got {value!r}")
        for name in ("fit_lengths", "fit_offsets", "fit_markers"):
            value = getattr(self, name)
            _check(isinstance(value, bool),
                   f"calibration {name} must be true or false, got {value!r}")


@dataclass(frozen=True)
class IKConfig:
    """Levenberg-Marquardt inverse kinematics.

    Objective per frame: ``min_q sum_k w_k ||p_k(q) - m_k||^2`` subject to joint
    limits ``lower <= q <= upper`` (projected LM, limits enforced inside the step).

    Attributes
    ----------
    max_iter : int
        Iterations per frame.
    tol_step : float
        Converged when the largest joint step is below this [rad] ...
    tol_cost : float
        ... or the relative cost decrease is below this.
    damping : float
        Initial LM damping (relative to the Gauss-Newton matrix diagonal).
    restarts : int
        Cold restarts (from the neutral pose, then mid-range, then a quarter and three
        quarters of every range; at most 4) for a frame that does not converge from the
        warm start; the first attempt that converges is kept, else the lowest-cost one.
    max_rms_mm : float
        A frame whose RMS marker residual exceeds this [mm] is restarted, and flagged
        as not converged if no attempt gets below it.
    max_marker_mm : float
        Likewise for the worst single marker [mm]: a finger caught in a wrong local
        minimum moves two or three markers by centimetres while the RMS over all
        markers can stay small.
    """

    max_iter: int = 50
    tol_step: float = 1e-10
    tol_cost: float = 1e-14
    damping: float = 1e-3
    restarts: int = 3
    max_rms_mm: float = 5.0
    max_marker_mm: float = 10.0

    def __post_init__(self):
        _check_reals(self, "tol_step", "tol_cost", "damping", "max_rms_mm", "max_marker_mm")
        _check(_is_int(self.max_iter) and self.max_iter >= 1,
               f"max_iter must be an integer >= 1, got {self.max_iter!r}")
        _check(self.tol_step >= 0, f"tol_step must be >= 0, got {self.tol_step}")
        _check(self.tol_cost >= 0, f"tol_cost must be >= 0, got {self.tol_cost}")
        _check(self.damping >= 0, f"damping must be >= 0, got {self.damping}")
        _check(_is_int(self.restarts) and 0 <= self.restarts <= 4,
               f"restarts must be an integer in 0..4, got {self.restarts!r}")
        _check(self.max_rms_mm > 0 and self.max_marker_mm > 0,
               "max_rms_mm and max_marker_mm must be > 0")


@dataclass(frozen=True)
class RobustConfig:
    """Outlier rejection and label-swap repair before the filter and the final IK.

    See :mod:`mocap2joints.ik.robust` for the procedure.

    Attributes
    ----------
    repair_swaps : bool
        Test exchanging the worst marker with a marker of the same or a neighbouring
        finger, and keep the exchange when it fits (``--no-repair`` turns this and
        ``reject_outliers`` off).
    reject_outliers : bool
        Drop outlying samples (up to ``max_rejected`` per frame) when the remaining
        markers still determine the DoFs and fit.
    outlier_mm : float
        Least residual of an outlier [mm] (default 6: with the palm fixed, a clean
        finger marker's residual is the marker noise and soft-tissue motion, 0.5-2 mm
        on the synthetic captures and a median of 2.3-3.3 mm on real ones; ghosts of
        15-40 mm leave more, one of 10 mm leaves 5-6 mm; 4 mm repaired fewer swaps,
        measured).  It is also the least *jump* off a marker's trajectory that opens a
        ghost segment (:func:`mocap2joints.ik.evidence.ghost_segments`), which catches
        ghosts whatever their residual (a 10 mm ghost, or a tip ghost the finger
        follows by bending).
    outlier_factor : float
        ... and at least this many times the frame's median finger-marker residual
        (default 4: on real captures a fit with a 3 mm median flags only markers
        above 12 mm).
    max_rejected : int
        Samples rejected per frame at most.
    max_partners : int
        Swap partners tested per frame (the highest residuals first).
    median_frames : int
        Running-median window [frames] telling which marker left its own trajectory
        (ghosts last 1-10 frames: 21 keeps the median on the true trajectory).
    """

    repair_swaps: bool = True
    reject_outliers: bool = True
    outlier_mm: float = 6.0
    outlier_factor: float = 4.0
    max_rejected: int = 2
    max_partners: int = 3
    median_frames: int = 21

    def __post_init__(self):
        _check(self.outlier_mm > 0 and self.outlier_factor > 0,
               "outlier_mm and outlier_factor must be > 0")
        _check(0 <= self.max_rejected <= 5, f"max_rejected must be in 0..5, got "
               f"{self.max_rejected}")
        _check(self.max_partners >= 1, f"max_partners must be >= 1, got {self.max_partners}")

    @property
    def enabled(self) -> bool:
        """Whether any repair runs."""
        return self.repair_swaps or self.reject_outliers


@dataclass(frozen=True)
class StaticConfig:
    """Static posture of a grasp hold (paper: last 50 samples over the final 5 s).

    Attributes
    ----------
    n_samples : int
        Samples averaged, equally spaced over the final ``window_s``.
    window_s : float
        Length of the final window [s].
    """

    n_samples: int = 50
    window_s: float = 5.0

    def __post_init__(self):
        _check(_is_int(self.n_samples) and self.n_samples >= 1,
               f"n_samples must be an integer >= 1, got {self.n_samples!r}")
        _check(_is_real(self.window_s) and self.window_s > 0,
               f"static window_s must be > 0, got {self.window_s}")


@dataclass(frozen=True)
class QualityConfig:
    """When a converted trial is ``poor`` rather than ``ok`` (never silently ``ok``).

    A trial is ``poor`` when it misses any threshold below (the summary lists which),
    and an error (``failed``) when no frame is usable (converged).  ``batch`` leaves
    poor trials out of the posture tables (and so of priors and ground truth) unless
    ``--accept-poor``.

    Attributes
    ----------
    min_converged_pct : float
        Least share of converged frames [%] (default 90: on the synthetic captures
        with realistic artefacts every clean trial converges in > 97 % of frames).
    max_rms_p95_mm : float
        Largest 95th percentile of the per-frame RMS marker residual [mm] (default 10:
        a good fit on real hand captures leaves a median of 2.3-3.3 mm per frame,
        SPEC section 7; 10 mm is three times the worst of those).
    max_rms_p50_mm : float
        Largest median per-frame RMS residual [mm] (default 5, the IK's own
        ``IKConfig.max_rms_mm``).
    at_limit_report_pct : float
        DoFs at a limit in more than this share of frames [%] are listed in the
        summary (``at_limit_dofs``).
    """

    min_converged_pct: float = 90.0
    max_rms_p95_mm: float = 10.0
    max_rms_p50_mm: float = 5.0
    at_limit_report_pct: float = 5.0

    def __post_init__(self):
        _check(0 <= self.min_converged_pct <= 100,
               f"min_converged_pct must be in [0, 100], got {self.min_converged_pct}")
        _check(self.max_rms_p95_mm > 0 and self.max_rms_p50_mm > 0,
               "max_rms_p95_mm and max_rms_p50_mm must be > 0")
        _check(0 <= self.at_limit_report_pct <= 100,
               f"at_limit_report_pct must be in [0, 100], got {self.at_limit_report_pct}")


@dataclass(frozen=True)
class PriorConfig:
    """Prior fit.

    Attributes
    ----------
    shrinkage : {None, "ledoit-wolf"}
        ``None``: sample covariance with N-1 normalisation (error when singular);
        ``"ledoit-wolf"``: Ledoit-Wolf shrinkage towards a scaled identity.
    """

    shrinkage: Literal["ledoit-wolf"] | None = None

    def __post_init__(self):
        _check(self.shrinkage in (None, "ledoit-wolf"),
               f"shrinkage must be None or 'ledoit-wolf', got {self.shrinkage!r}")


@dataclass(frozen=True)
class EvaluationConfig:
    """Evaluation protocol (paper sections 4-5).

    Attributes
    ----------
    alpha : float
        Significance level of the normality, variance and comparison tests.
    p_floor : float
        p-values below this are reported as 0 (paper: 1e-4).
    noise_deg : float
        Standard deviation of the simulated glove noise [deg] (paper: 7).
    glove_dofs : tuple of str
        DoFs measured by the simulated selection glove H_s.
    seed : int
        Seed of the simulated noise.
    """

    alpha: float = 0.05
    p_floor: float = 1e-4
    noise_deg: float = 7.0
    glove_dofs: tuple[str, ...] = ("TM", "IM", "MM", "RM", "LM")
    seed: int = 0

    def __post_init__(self):
        _check_reals(self, "alpha", "p_floor", "noise_deg")
        _check(0 < self.alpha < 1, f"alpha must be in (0, 1), got {self.alpha}")
        _check(0 <= self.p_floor < 1, f"p_floor must be in [0, 1), got {self.p_floor}")
        _check(self.noise_deg >= 0, f"noise_deg must be >= 0, got {self.noise_deg}")
        dofs = self.glove_dofs
        _check(isinstance(dofs, tuple) and len(dofs) > 0
               and all(isinstance(d, str) and d for d in dofs) and len(set(dofs)) == len(dofs),
               f"glove_dofs must be a non-empty tuple of distinct DoF names, got {dofs!r}")
        _check(_is_int(self.seed) and self.seed >= 0,
               f"seed must be an integer >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class PosteriorConfig:
    """Prior-regularised IK and per-frame uncertainty (``convert/batch --prior``).

    Attributes
    ----------
    prior : str or None
        Path of a prior (``PRIOR.npz`` or ``.mat``) in the output's angle convention
        (relative to the subject's reference pose, as ``mocap2joints prior`` writes
        it).  DoFs the markers do not determine in a frame are filled from the
        conditional Gaussian given the determined ones (:mod:`mocap2joints.ik.posterior`).
    prior_sha256 : str or None
        SHA-256 of the prior file (part of the batch stamp; checked when read).
    uncertainty : bool
        Add per-frame posterior sd of every angle (implied by ``prior``).
    marker_noise_mm : float or None
        Marker noise sd per coordinate [mm] for the uncertainty; ``None``: estimated
        from the trial's residuals.
    """

    prior: str | None = None
    prior_sha256: str | None = None
    uncertainty: bool = False
    marker_noise_mm: float | None = None

    def __post_init__(self):
        m = self.marker_noise_mm
        _check(m is None or (isinstance(m, (int, float)) and 0 < m < float("inf")),
               f"--marker-noise-mm must be a positive sd [mm], got {m!r}")

    @property
    def active(self) -> bool:
        """Whether anything beyond plain IK is requested."""
        return self.prior is not None or self.uncertainty or self.marker_noise_mm is not None


@dataclass(frozen=True)
class Settings:
    """All settings of a run."""

    palm: PalmConfig = field(default_factory=PalmConfig)
    gaps: GapConfig = field(default_factory=GapConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    static: StaticConfig = field(default_factory=StaticConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)
    prior: PriorConfig = field(default_factory=PriorConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    posterior: PosteriorConfig = field(default_factory=PosteriorConfig)

    def __post_init__(self):
        for f in fields(self):
            kind = f.default_factory  # the section's config class
            value = getattr(self, f.name)
            _check(isinstance(value, kind),  # type: ignore[arg-type]
                   f"Settings.{f.name} must be a {kind.__name__}, "  # type: ignore[union-attr]
                   f"got {type(value).__name__}")

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-serialisable)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Settings:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming them."""
        defaults = cls()
        kinds: dict[str, type[Any]] = {f.name: type(getattr(defaults, f.name))
                                       for f in fields(cls)}
        unknown = set(data) - set(kinds)
        if unknown:
            raise ConfigError(f"unknown settings sections: {', '.join(sorted(unknown))} "
                              f"(valid: {', '.join(kinds)})")
        parts = {}
        for name, klass in kinds.items():
            sub = data.get(name, {})
            valid = {f.name for f in fields(klass)}
            bad = set(sub) - valid
            if bad:
                raise ConfigError(f"unknown {name} settings: {', '.join(sorted(bad))} "
                                  f"(valid: {', '.join(sorted(valid))})")
            if "glove_dofs" in sub:
                sub = {**sub, "glove_dofs": tuple(sub["glove_dofs"])}
            parts[name] = klass(**sub)
        return cls(**parts)

    #: Sections that change what a batch writes per subject and trial; ``prior`` and
    #: ``evaluation`` act later (prior fit, glove experiments) and must not invalidate it.
    PROCESSING: ClassVar[tuple[str, ...]] = ("palm", "gaps", "filter", "calibration", "ik", "robust",
                                             "static", "quality", "posterior")

    def digest(self, sections: tuple[str, ...] | None = None) -> str:
        """Stable SHA-256 of the settings, or of some ``sections`` only.

        ``digest(Settings.PROCESSING)`` is the batch's resumability stamp.
        """
        data = self.to_dict()
        if sections is not None:
            data = {k: data[k] for k in sections}
        # a default ``posterior`` section (added later) is left out, so that stamps of
        # runs without --prior/--uncertainty are those of earlier versions
        if data.get("posterior") == asdict(PosteriorConfig()):
            del data["posterior"]
        blob = json.dumps(data, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()

