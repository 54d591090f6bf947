"""In-memory synthetic dataset: :func:`synthesize` and its containers.

Nothing here touches the disk; :mod:`mocap2joints.synth.writer` writes a
:class:`SynthDataset` in the layout described in :mod:`mocap2joints.synth`.
Randomness: every component draws from its own generator seeded by
``SeedSequence([seed, key...])`` (keys: subject, trial, purpose), so a trial does not
change when the number of other trials changes.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import ConfigError
from mocap2joints.kinematics.handparams import HandParams, hand_params_to_urdf, load_hand_params
from mocap2joints.kinematics.markerset import MarkerSet, load_markerset
from mocap2joints.synth.artefacts import chains_of, inject_artefacts
from mocap2joints.synth.glove_sim import GloveModel, make_glove
from mocap2joints.synth.hands import draw_reference_angles, forward_markers, scale_hand, scale_markerset
from mocap2joints.synth.postures import (
    OBJECTS,
    LatentPostureModel,
    default_latent_model,
    draw_within_limits,
    tremor,
)
from mocap2joints.synth.trials import (
    Gap,
    Outlier,
    corrupt_markers,
    palm_trajectory,
    posture_timeline,
    static_window_frames,
)
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["SynthProfile", "PROFILES", "ARTEFACT_PROFILES", "SynthSubject", "SynthTrial",
           "SynthDataset", "synthesize"]

#: Joint-limit margin for generated postures [rad] (tremor never reaches a limit).
LIMIT_MARGIN = float(np.deg2rad(2.0))
SIZE_FACTOR_RANGE = (0.92, 1.08)
#: First object of the validation subject in :data:`OBJECTS` (partial overlap with S1).
VALIDATION_OBJECT_OFFSET = 20


@dataclass(frozen=True)
class SynthProfile:
    """Size and timing of a synthetic dataset.

    Attributes
    ----------
    name : str
        Profile name.
    rate_hz : float
        Marker (and glove) sampling rate [Hz].
    n_grasps, n_validation : int
        Grasp trials of S1, validation trials of S2.
    pre_s, approach_s, hold_s : float
        Open hand (still), min-jerk approach, static hold [s]; ``hold_s >= static_window_s``.
    reference_s, reference_move_s : float
        Reference-trial length and the palm's reach/turn time within it [s].
    tremor_deg, reference_tremor_deg : float
        Low-passed joint tremor sd in grasp / reference trials [deg].
    noise_mm : float
        Marker noise sd per coordinate [mm].
    static_window_s, static_samples : float, int
        The paper's static window: ``static_samples`` equally spaced over the final
        ``static_window_s``.
    """

    name: str
    rate_hz: float
    n_grasps: int
    n_validation: int
    pre_s: float
    approach_s: float
    hold_s: float
    reference_s: float = 2.0
    reference_move_s: float = 0.8
    tremor_deg: float = 0.3
    reference_tremor_deg: float = 0.2
    noise_mm: float = 0.5
    static_window_s: float = 5.0
    static_samples: int = 50

    def __post_init__(self):
        if not (np.isfinite(self.rate_hz) and self.rate_hz >= 30):
            raise ConfigError(f"synth rate must be >= 30 Hz (tremor band), got {self.rate_hz}")
        if self.n_grasps < 0 or self.n_validation < 0:
            raise ConfigError("synth trial counts must be >= 0, got "
                              f"{self.n_grasps} grasps, {self.n_validation} validation")
        if self.hold_s < self.static_window_s:
            raise ConfigError(f"synth hold_s ({self.hold_s} s) must be >= the static window "
                              f"({self.static_window_s} s)")
        if min(self.pre_s, self.approach_s) < 0 or self.approach_s + self.pre_s <= 0:
            raise ConfigError("synth pre_s/approach_s must be >= 0 with a positive sum")

    @property
    def trial_s(self) -> float:
        """Grasp-trial length [s]."""
        return self.pre_s + self.approach_s + self.hold_s


PROFILES: dict[str, SynthProfile] = {
    "full": SynthProfile("full", 480.0, 30, 20, pre_s=0.5, approach_s=1.0, hold_s=6.0),
    "sample": SynthProfile("sample", 48.0, 24, 18, pre_s=0.0, approach_s=0.6, hold_s=5.0),
    "realistic": SynthProfile("realistic", 240.0, 6, 4, pre_s=0.5, approach_s=1.0, hold_s=5.0),
    # n_grasps: grasp trials per subject; n_validation unused (no glove subject)
    "subjects": SynthProfile("subjects", 50.0, 1, 0, pre_s=0.3, approach_s=0.7, hold_s=5.0,
                             noise_mm=0.3),
}
#: ``subjects`` profile: its subjects and their hands (one left-handed subject).
SUBJECT_SIDES: tuple[tuple[str, str], ...] = (("P1", "right"), ("P2", "right"), ("P3", "left"))
#: ``subjects`` profile: length of each subject's range-of-motion trial [s].
ROM_TRIAL_S = 6.0
#: Profiles whose grasp and validation trials get the artefacts of real captures
#: (:mod:`mocap2joints.synth.artefacts`: swaps, multi-frame ghosts, occlusion bursts,
#: zero-filled samples) and are written in every exporter's format.
ARTEFACT_PROFILES = frozenset({"realistic"})
#: File extension of each trial format (``trc_comma``: a TRC re-saved comma-separated).
FORMAT_EXT = {"c3d": "c3d", "trc": "trc", "trc_comma": "trc", "motive": "csv", "nexus": "csv"}


@dataclass(frozen=True, eq=False)
class SynthSubject:
    """A synthetic subject's true hand.

    Attributes
    ----------
    name : str
        ``S1`` (prior subject) or ``S2`` (validation subject).
    params : HandParams
        True scaled hand; ``urdf`` is its generated URDF text.
    markerset : MarkerSet
        True marker set (offsets [m] in the true links).
    size_factor : float
        Overall scale; ``segment_factors`` / ``base_factors`` the per-segment / per-chain
        factors (see :mod:`mocap2joints.synth.hands`).
    q_ref : ndarray (n_dof,)
        True reference ("offset") angles of the extended pose [rad] (``subjects``
        profile: of the natural rest pose).
    glove : GloveModel or None
        The simulated glove worn by this subject.
    side : {"right", "left"} or None
        ``subjects`` profile: the subject's hand (a left hand's recordings are the
        mirror image ``y -> -y`` of a right hand); ``None`` for the other profiles.
    """

    name: str
    params: HandParams
    urdf: str
    markerset: MarkerSet
    size_factor: float
    segment_factors: dict[str, dict[str, float]]
    base_factors: dict[str, float]
    q_ref: np.ndarray
    glove: GloveModel | None = None
    side: str | None = None

    @cached_property
    def model(self):
        """Pinocchio :class:`~mocap2joints.kinematics.model.HandModel` of the true hand."""
        from mocap2joints.kinematics.model import HandModel

        return HandModel(self.urdf, self.markerset, source=f"synthetic subject {self.name}")

    @property
    def lower(self) -> np.ndarray:
        """Joint lower limits [rad], canonical order."""
        return self.params.limits(DOF_NAMES)[0]

    @property
    def upper(self) -> np.ndarray:
        """Joint upper limits [rad], canonical order."""
        return self.params.limits(DOF_NAMES)[1]


@dataclass(frozen=True, eq=False)
class SynthTrial:
    """One synthetic trial with its truth.

    Attributes
    ----------
    trial, subject, role : str
        Id (unique), subject, ``reference`` | ``grasp`` | ``validation``.
    object : str
        Imagined object ("" for references).
    fmt : str
        File format to write (``c3d`` or ``trc``).
    q : ndarray (T, n_dof)
        True absolute joint angles [rad] (URDF zero = straight).
    T_MC_H : ndarray (T, 4, 4)
        True palm poses (palm frame -> capture frame) [m]; of a left hand: of its
        right-hand twin, before the mirror.
    clean_H, clean : ndarray (T, M, 3)
        Noise-free markers in S_H and in S_MC [m] (``clean`` of a left hand mirrored).
    markers : MarkerTrajectories
        Measured markers in S_MC (noise, NaN gaps, outliers) [m].
    gaps, outliers : tuple
        Injected gaps (frames) and outliers.
    hold_start_s, hold_end_s : float
        Static hold [s] (references: the still part after the palm's reach).
    static_frames : ndarray (static_samples,) int
        Frames of the paper's static window.
    glove_clean, glove : ndarray (T, 5) or None
        Noise-free and noisy glove readings [V].
    artefacts : dict or None
        Injected capture artefacts (``realistic`` profile; see
        :func:`~mocap2joints.synth.artefacts.inject_artefacts`), else ``None``.
    """

    trial: str
    subject: str
    role: str
    object: str
    fmt: str
    q: np.ndarray
    q_rel: np.ndarray
    T_MC_H: np.ndarray
    clean_H: np.ndarray
    clean: np.ndarray
    markers: MarkerTrajectories
    gaps: tuple[Gap, ...]
    outliers: tuple[Outlier, ...]
    hold_start_s: float
    hold_end_s: float
    static_frames: np.ndarray
    glove_clean: np.ndarray | None = None
    glove: np.ndarray | None = None
    artefacts: dict | None = None

    @property
    def time(self) -> np.ndarray:
        """Sample times (T,) [s]."""
        return self.markers.time

    @property
    def static_posture(self) -> np.ndarray:
        """True static posture (n_dof,) [rad] relative to the reference pose."""
        return self.q_rel[self.static_frames].mean(axis=0)

    @property
    def file(self) -> str:
        """Path of the recording relative to the dataset folder."""
        return f"trials/{self.trial}.{FORMAT_EXT.get(self.fmt, self.fmt)}"


@dataclass(frozen=True, eq=False)
class SynthDataset:
    """A whole synthetic dataset (see :func:`synthesize`)."""

    seed: int
    profile: SynthProfile
    latent: LatentPostureModel
    subjects: dict[str, SynthSubject]
    trials: tuple[SynthTrial, ...]
    prototypes: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))

    def trial(self, name: str) -> SynthTrial:
        """Trial by id."""
        for t in self.trials:
            if t.trial == name:
                return t
        raise KeyError(f"no trial {name!r}")

    def by_role(self, role: str) -> tuple[SynthTrial, ...]:
        """Trials of one role, in order."""
        return tuple(t for t in self.trials if t.role == role)

    def static_postures(self, role: str) -> np.ndarray:
        """True static postures (N, n_dof) [rad] of the trials of ``role``."""
        return np.array([t.static_posture for t in self.by_role(role)]).reshape(-1, len(DOF_NAMES))


def _rng(seed: int, *keys) -> np.random.Generator:
    ints = [int(k) if isinstance(k, int) else zlib.crc32(str(k).encode()) for k in keys]
    return np.random.default_rng(np.random.SeedSequence([int(seed), *ints]))


def _make_subject(seed: int, name: str, nominal: HandParams, markerset: MarkerSet, *,
                  glove: bool) -> SynthSubject:
    rng = _rng(seed, "subject", name)
    size = float(rng.uniform(*SIZE_FACTOR_RANGE))
    params, seg_f, base_f = scale_hand(nominal, rng, size_factor=size)
    params = replace(params, name=f"synthetic_subject_{name}")
    ms = scale_markerset(markerset, nominal, params, size_factor=size)
    ms = MarkerSet(ms.palm, ms.markers, source=f"synthetic subject {name} true markers")
    q_ref = draw_reference_angles(rng)
    g = make_glove(_rng(seed, "glove", name)) if glove else None
    return SynthSubject(name, params, hand_params_to_urdf(params), ms, size, seg_f, base_f,
                        q_ref, g)


def _trial(seed: int, p: SynthProfile, subject: SynthSubject, trial: str, role: str,
           obj: str, fmt: str, latent: LatentPostureModel, prototype: np.ndarray | None
           ) -> SynthTrial:
    rng = _rng(seed, "trial", trial)
    rate = p.rate_hz
    lo = subject.lower - subject.q_ref + LIMIT_MARGIN
    hi = subject.upper - subject.q_ref - LIMIT_MARGIN
    n_dof = len(DOF_NAMES)
    if role == "reference":
        n = int(round(p.reference_s * rate)) + 1
        time = np.arange(n) / rate
        x = tremor(rng, n, n_dof, rate_hz=rate, sd=np.deg2rad(p.reference_tremor_deg))
        move_end, hold_start = p.reference_move_s, p.reference_move_s
        n_long, n_out = 0, int(rng.integers(0, 2))
    else:
        n = int(round(p.trial_s * rate)) + 1
        time = np.arange(n) / rate
        open_mean = np.where([d[1] in "MP" or d == "TI" for d in DOF_NAMES], np.deg2rad(3.0), 0)
        x_open = draw_within_limits(
            lambda: open_mean + rng.standard_normal(n_dof) * np.deg2rad(3.0), lo, hi)
        x_grasp = draw_within_limits(lambda: latent.draw(rng, prototype), lo, hi)
        x = posture_timeline(x_open, x_grasp, time, start_s=p.pre_s, duration_s=p.approach_s)
        x = x + tremor(rng, n, n_dof, rate_hz=rate, sd=np.deg2rad(p.tremor_deg))
        move_end = hold_start = p.pre_s + p.approach_s
        n_long, n_out = int(rng.integers(0, 3)), int(rng.integers(0, 4))
    q = subject.q_ref + x
    T_MC_H = palm_trajectory(rng, time, move_end_s=move_end)
    clean_H = forward_markers(subject.params, subject.markerset, q)
    clean = np.einsum("tij,tmj->tmi", T_MC_H[:, :3, :3], clean_H) + T_MC_H[:, None, :3, 3]
    ms = subject.markerset
    finger = np.array([i for i, m in enumerate(ms.markers) if m.name not in ms.palm], int)
    frames = static_window_frames(n, rate, window_s=p.static_window_s, n_samples=p.static_samples)
    long_end = int(frames[0]) if role != "reference" else 0
    pos, gaps, outliers = corrupt_markers(
        rng, clean, ms.labels, finger, rate_hz=rate, noise_sd=p.noise_mm * 1e-3,
        n_short=int(rng.integers(1, 5)), n_long=n_long, long_end=long_end, n_outliers=n_out)
    artefacts = None
    if p.name in ARTEFACT_PROFILES and role != "reference":  # own generator: the rest is as
        artefacts = inject_artefacts(_rng(seed, "artefacts", trial), pos, ms.labels,  # without
                                     chains_of(ms), rate_hz=rate,
                                     hold=(int(np.searchsorted(time, hold_start)), n))
    traj = MarkerTrajectories(pos, ms.labels, rate, time=time, frame="S_MC", meta={
        "synthetic": True, "subject": subject.name, "trial": trial, "units": "m",
        "source": f"mocap2joints synth (seed {seed})"})
    g_clean = g = None
    if subject.glove is not None:
        g_clean, g = subject.glove.read(x, _rng(seed, "glove-noise", trial))
    return SynthTrial(trial, subject.name, role, obj, fmt, q, x, T_MC_H, clean_H, clean, traj,
                      gaps, outliers, float(hold_start), float(time[-1]), frames, g_clean, g,
                      artefacts)


#: 1-based grasp / validation trial numbers written as TRC (the rest is C3D).
TRC_GRASPS = (3, 13)
TRC_VALIDATION = (3,)
#: Artefact profiles: 1-based trial numbers written by each other exporter.
EXPORTER_GRASPS = {1: "motive", 2: "nexus"}
EXPORTER_VALIDATION = {1: "trc_comma"}


def synthesize(seed: int = 0, profile: str | SynthProfile = "full", *,
               rate_hz: float | None = None, n_grasps: int | None = None,
               n_validation: int | None = None, markerset: MarkerSet | None = None,
               latent: LatentPostureModel | None = None) -> SynthDataset:
    """Generate a synthetic dataset in memory (SYNTHETIC data, see :mod:`mocap2joints.synth`).

    Parameters
    ----------
    seed : int
        Master seed; the same seed and settings give identical arrays.
    profile : str or SynthProfile
        ``"full"`` (480 Hz, 30 grasps, 20 validation), ``"sample"`` (48 Hz, 24, 18) or
        ``"realistic"`` (240 Hz, 6, 4, with the artefacts of real captures in every
        grasp and validation trial, and trials written as OptiTrack Motive CSV, Vicon
        Nexus CSV and comma-separated TRC; :data:`ARTEFACT_PROFILES`) or
        ``"subjects"`` (50 Hz; subjects that look like real ones, see
        :func:`_synthesize_subjects`; ``n_grasps`` per subject, ``markerset`` ignored).
    rate_hz, n_grasps, n_validation : optional
        Override the profile's rate [Hz] and trial counts.
    markerset : MarkerSet, optional
        Nominal marker set (default: bundled 19 markers); scaled per subject.
    latent : LatentPostureModel, optional
        Posture model (default: :func:`~mocap2joints.synth.postures.default_latent_model`).

    Returns
    -------
    SynthDataset
        Subjects ``S1`` (reference + grasps) and ``S2`` (reference + validation, glove).

    Raises
    ------
    ConfigError
        For an unknown profile or invalid overrides.
    """
    prof = _profile(profile, rate_hz, n_grasps, n_validation)
    latent = latent or default_latent_model()
    if prof.name == "subjects":
        return _synthesize_subjects(seed, prof, latent)
    nominal = load_hand_params()
    ms = markerset if markerset is not None else load_markerset()
    s1 = _make_subject(seed, "S1", nominal, ms, glove=False)
    s2 = _make_subject(seed, "S2", nominal, ms, glove=True)
    protos = _rng(seed, "objects").standard_normal((len(OBJECTS), len(latent.sd)))

    def fmt_of(role: str, i: int) -> str:
        return _trial_format(role, i, exporters=prof.name in ARTEFACT_PROFILES)

    trials = [_trial(seed, prof, s1, "S1_ref", "reference", "", "trc", latent, None)]
    for i in range(prof.n_grasps):
        k = i % len(OBJECTS)
        trials.append(_trial(seed, prof, s1, f"S1_g{i + 1:03d}", "grasp", OBJECTS[k],
                             fmt_of("grasp", i + 1), latent, protos[k]))
    trials.append(_trial(seed, prof, s2, "S2_ref", "reference", "", "trc", latent, None))
    for i in range(prof.n_validation):
        k = (VALIDATION_OBJECT_OFFSET + i) % len(OBJECTS)
        trials.append(_trial(seed, prof, s2, f"S2_v{i + 1:03d}", "validation", OBJECTS[k],
                             fmt_of("validation", i + 1), latent, protos[k]))
    return SynthDataset(int(seed), prof, latent, {"S1": s1, "S2": s2}, tuple(trials), protos)


def _profile(profile: str | SynthProfile, rate_hz: float | None, n_grasps: int | None,
             n_validation: int | None) -> SynthProfile:
    """The profile (by name or as given) with the overrides that are not ``None``."""
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise ConfigError(f"unknown synth profile {profile!r} (valid: {', '.join(PROFILES)})")
        profile = PROFILES[profile]
    if rate_hz is None and n_grasps is None and n_validation is None:
        return profile
    return replace(profile,
                   rate_hz=profile.rate_hz if rate_hz is None else rate_hz,
                   n_grasps=profile.n_grasps if n_grasps is None else n_grasps,
                   n_validation=profile.n_validation if n_validation is None else n_validation)


def _trial_format(role: str, i: int, *, exporters: bool) -> str:
    """File format of grasp or validation trial ``i`` (1-based).

    With ``exporters`` (the artefact profiles) one trial in each exporter's format;
    the others are TRC or C3D as listed.
    """
    if exporters:  # one trial in each exporter's format
        special = EXPORTER_GRASPS if role == "grasp" else EXPORTER_VALIDATION
        if i in special:
            return special[i]
    listed = TRC_GRASPS if role == "grasp" else TRC_VALIDATION
    return "trc" if i in listed else "c3d"


def _make_realistic(seed: int, name: str, side: str) -> SynthSubject:
    """A ``subjects``-profile subject (:func:`~mocap2joints.synth.subjects.realistic_subject`)."""
    from mocap2joints.synth.subjects import realistic_subject

    rs = realistic_subject(_rng(seed, "subject", name), side=side)
    params = replace(rs.params, name=f"synthetic_subject_{name}")
    ms = MarkerSet(rs.markerset.palm, rs.markerset.markers,
                   source=f"synthetic subject {name} true markers")
    return SynthSubject(name, params, hand_params_to_urdf(params), ms, rs.size_factor,
                        rs.segment_factors, rs.base_factors, rs.q_ref, None, side)


def _rom(seed: int, p: SynthProfile, subject: SynthSubject, trial: str) -> SynthTrial:
    """A range-of-motion trial (:func:`~mocap2joints.synth.hands.rom_angles`), noise and short gaps."""
    from mocap2joints.synth.hands import rom_angles

    rng = _rng(seed, "trial", trial)
    rate = p.rate_hz
    n = int(round(ROM_TRIAL_S * rate)) + 1
    time = np.arange(n) / rate
    q = rom_angles(subject.q_ref, subject.lower, subject.upper, time)
    T_MC_H = palm_trajectory(rng, time, move_end_s=0.5)
    clean_H = forward_markers(subject.params, subject.markerset, q)
    clean = np.einsum("tij,tmj->tmi", T_MC_H[:, :3, :3], clean_H) + T_MC_H[:, None, :3, 3]
    ms = subject.markerset
    finger = np.array([i for i, m in enumerate(ms.markers) if m.name not in ms.palm], int)
    pos, gaps, outliers = corrupt_markers(
        rng, clean, ms.labels, finger, rate_hz=rate, noise_sd=p.noise_mm * 1e-3,
        n_short=int(rng.integers(1, 4)), n_long=0, long_end=0, n_outliers=0)
    traj = MarkerTrajectories(pos, ms.labels, rate, time=time, frame="S_MC", meta={
        "synthetic": True, "subject": subject.name, "trial": trial, "units": "m",
        "source": f"mocap2joints synth (seed {seed})"})
    frames = static_window_frames(n, rate, window_s=min(p.static_window_s, float(time[-1])),
                                  n_samples=p.static_samples)
    return SynthTrial(trial, subject.name, "rom", "", "c3d", q, q - subject.q_ref, T_MC_H,
                      clean_H, clean, traj, gaps, outliers, 0.0, float(time[-1]), frames)


def _mirrored(t: SynthTrial) -> SynthTrial:
    """A left hand's trial: the capture-frame markers reflected ``y -> -y``."""
    m = np.array([1.0, -1.0, 1.0])
    return replace(t, clean=t.clean * m, markers=t.markers.replace(positions=t.markers.positions * m))


def _synthesize_subjects(seed: int, p: SynthProfile, latent: LatentPostureModel) -> SynthDataset:
    """The ``subjects`` profile: subjects that look like real ones (SYNTHETIC).

    Subjects :data:`SUBJECT_SIDES` (``P3`` left-handed) from
    :func:`~mocap2joints.synth.subjects.realistic_subject`: sizes 0.85-1.15 x,
    per-segment and per-chain spread, bases shifted +-3 mm, every marker (palm
    included) misplaced by U(-2, 2) mm per coordinate, a natural rest pose (thumb TM
    30-50 deg, finger MCPs 0-35 deg).  Each has a reference trial (at rest, with
    tremor), a range-of-motion trial (role ``rom``, :data:`ROM_TRIAL_S`) and
    ``p.n_grasps`` grasp trials.
    """
    protos = _rng(seed, "objects").standard_normal((len(OBJECTS), len(latent.sd)))
    subjects: dict[str, SynthSubject] = {}
    trials: list[SynthTrial] = []
    for k, (name, side) in enumerate(SUBJECT_SIDES):
        s = subjects[name] = _make_realistic(seed, name, side)
        own = [_trial(seed, p, s, f"{name}_ref", "reference", "", "trc", latent, None),
               _rom(seed, p, s, f"{name}_rom")]
        for i in range(p.n_grasps):
            j = (k * p.n_grasps + i) % len(OBJECTS)
            own.append(_trial(seed, p, s, f"{name}_g{i + 1:03d}", "grasp", OBJECTS[j], "c3d",
                              latent, protos[j]))
        trials += [_mirrored(t) for t in own] if side == "left" else own
    return SynthDataset(int(seed), p, latent, subjects, tuple(trials), protos)
