"""Synthetic trials: palm trajectory, posture timeline, marker noise, gaps and outliers.

Palm pose ``T_MC_H(t)`` (palm frame S_H -> capture frame S_MC)::

    R(t) = R_0 Exp(m(t) w) Exp(d_R(t)),     p(t) = p_0 + m(t) d + d_p(t)

with a random initial pose ``(R_0, p_0)``, a reach of ``|d|`` in [0.10, 0.20] m and a
turn of ``|w|`` in [20, 30] deg along the min-jerk profile ``m(t)`` (over the open
hand + approach phases), and a slow drift ``d_p`` (1-3 mm per axis) / ``d_R``
(0.2-0.6 deg per axis), sinusoids of 0.03-0.12 Hz.  Marker positions are
``p_MC = R(t) p_H(q(t)) + p(t)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mocap2joints.synth.postures import min_jerk

__all__ = ["Gap", "Outlier", "palm_trajectory", "posture_timeline", "corrupt_markers",
           "static_window_frames"]

REACH_M = (0.10, 0.20)
TURN_DEG = (20.0, 30.0)
DRIFT_MM = (1.0, 3.0)
DRIFT_DEG = (0.2, 0.6)
DRIFT_HZ = (0.03, 0.12)
SHORT_GAP_S = (0.010, 0.040)
LONG_GAP_S = (0.200, 0.500)
OUTLIER_MM = (10.0, 20.0)


@dataclass(frozen=True)
class Gap:
    """An injected occlusion: ``length`` missing frames of ``marker`` from ``start``."""

    marker: str
    start: int
    length: int
    kind: str  # "short" | "long"


@dataclass(frozen=True)
class Outlier:
    """An injected single-frame jump of ``marker`` at ``frame`` by ``displacement`` [m]."""

    marker: str
    frame: int
    displacement: tuple[float, float, float]


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _drift(rng: np.random.Generator, t: np.ndarray, amp_range: np.ndarray) -> np.ndarray:
    amp = rng.uniform(amp_range[0], amp_range[1], 3)
    f = rng.uniform(*DRIFT_HZ, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    return amp * (np.sin(2 * np.pi * f * t[:, None] + ph) - np.sin(ph))


def palm_trajectory(rng: np.random.Generator, time: np.ndarray, *, move_end_s: float
                    ) -> np.ndarray:
    """Smooth random palm poses ``T_MC_H`` (T, 4, 4) [m] (see the module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the random pose, reach, turn and drift.
    time : ndarray (T,)
        Sample times [s].
    move_end_s : float
        End of the reach/turn (min-jerk from 0 to ``move_end_s``) [s].
    """
    q0 = rng.standard_normal(4)
    R0 = Rotation.from_quat(q0 / np.linalg.norm(q0))
    p0 = np.array([0.4, 0.3, 1.0]) + rng.uniform(-0.1, 0.1, 3)
    d = _unit(rng) * rng.uniform(*REACH_M)
    w = _unit(rng) * np.deg2rad(rng.uniform(*TURN_DEG))
    m = min_jerk(time / max(move_end_s, 1e-9))
    dp = _drift(rng, time, np.array(DRIFT_MM) * 1e-3)
    dR = _drift(rng, time, np.deg2rad(DRIFT_DEG))
    R = R0 * Rotation.from_rotvec(m[:, None] * w) * Rotation.from_rotvec(dR)
    T = np.zeros((len(time), 4, 4))
    T[:, :3, :3] = R.as_matrix()
    T[:, :3, 3] = p0 + m[:, None] * d + dp
    T[:, 3, 3] = 1.0
    return T


def posture_timeline(x_start: np.ndarray, x_end: np.ndarray, time: np.ndarray, *,
                     start_s: float, duration_s: float) -> np.ndarray:
    """Min-jerk transition (T, n_dof) from ``x_start`` to ``x_end`` [rad]."""
    s = (time - start_s) / max(duration_s, 1e-9)
    return x_start + min_jerk(s)[:, None] * (x_end - x_start)


def static_window_frames(n_frames: int, rate_hz: float, *, window_s: float = 5.0,
                         n_samples: int = 50) -> np.ndarray:
    """Frames of the paper's static window (the final ``window_s``).

    ``n_samples`` target times ``linspace(t_end - window_s, t_end, n_samples)``, each
    mapped to the nearest frame (as :mod:`mocap2joints.statics` does).
    """
    t_end = (n_frames - 1) / rate_hz
    t = np.linspace(max(t_end - window_s, 0.0), t_end, n_samples)
    return np.clip(np.rint(t * rate_hz).astype(int), 0, n_frames - 1)


def _place(rng, busy: np.ndarray, length: int, lo: int, hi: int, tries: int = 50):
    """A start in [lo, hi - length] such that frames start-1 .. start+length are free."""
    if hi - length < lo:
        return None
    for _ in range(tries):
        s = int(rng.integers(lo, hi - length + 1))
        if not busy[max(s - 1, 0):s + length + 1].any():
            return s
    return None


def corrupt_markers(rng: np.random.Generator, clean: np.ndarray, names: tuple[str, ...],
                    finger: np.ndarray, *, rate_hz: float, noise_sd: float, n_short: int,
                    n_long: int, long_end: int, n_outliers: int
                    ) -> tuple[np.ndarray, tuple[Gap, ...], tuple[Outlier, ...]]:
    """Add noise to every marker, then occlusion gaps and outliers on finger markers.

    Parameters
    ----------
    clean : ndarray (T, M, 3)
        Noise-free positions [m].
    names : tuple of str
        Marker labels (M).
    finger : ndarray of int
        Columns of the markers that may get gaps and outliers.
    noise_sd : float
        Gaussian noise sd per coordinate [m].
    n_short, n_long, n_outliers : int
        How many of each to inject (fewer when they do not fit).
    long_end : int
        Long gaps end before this frame (the static window starts there).

    Returns
    -------
    positions : ndarray (T, M, 3)
        Noisy positions, NaN in gaps [m].
    gaps, outliers
        What was injected (frame indices).
    """
    T = clean.shape[0]
    pos = clean + rng.standard_normal(clean.shape) * noise_sd
    busy = np.zeros((clean.shape[1], T), bool)
    gaps: list[Gap] = []
    for kind, count, (lo_s, hi_s), end in (("long", n_long, LONG_GAP_S, long_end),
                                           ("short", n_short, SHORT_GAP_S, T - 1)):
        for _ in range(count):
            m = int(rng.choice(finger))
            length = max(1, int(round(rng.uniform(lo_s, hi_s) * rate_hz)))
            s = _place(rng, busy[m], length, 1, end)
            if s is None:
                continue
            busy[m, s:s + length] = True
            pos[s:s + length, m] = np.nan
            gaps.append(Gap(names[m], s, length, kind))
    outliers: list[Outlier] = []
    for _ in range(n_outliers):
        m = int(rng.choice(finger))
        f = _place(rng, busy[m], 1, 1, T - 1)
        if f is None:
            continue
        busy[m, f] = True
        disp = _unit(rng) * rng.uniform(*OUTLIER_MM) * 1e-3
        pos[f, m] += disp
        outliers.append(Outlier(names[m], f, tuple(float(v) for v in disp)))  # type: ignore[arg-type]
    gaps.sort(key=lambda g: (g.start, g.marker))
    outliers.sort(key=lambda o: (o.frame, o.marker))
    return pos, tuple(gaps), tuple(outliers)
