"""A simulated low-cost sensing glove (stand-in for the paper's section 5 glove).

Sensor ``k`` (``G1 .. G5``: thumb, index, middle, ring, little) reads

    u_k(t) = w_k . x(t)                                 weighted joint angles [rad]
    p_k(t) = play(u_k)(t)                               backlash, width 2 b
    g_k(t) = c_k + a_k s tanh(p_k(t) / s) + n_k(t)      reading [V]

where ``x = q - q_ref`` are the joint angles relative to the reference pose [rad],
``w_k`` the sensor's joint weights (dominant MCP weight 1), ``play`` the first-order
backlash (play) operator ``p(t) = clip(p(t-1), u(t) - b, u(t) + b)`` started at
``p(0) = u(0)``, ``a_k`` the gain [V/rad], ``s`` the saturation scale [rad], ``c_k``
the offset [V] and ``n_k ~ N(0, sd_k^2)`` with ``sd_k`` = 5 % of the sensor's
amplitude ``a_k sum_j |w_kj| 60 deg``.  The true *linearised* measurement matrix is
``H = diag(a) W`` [V/rad] (the slope at ``x = 0`` without play).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap2joints.conventions import DOF_NAMES

__all__ = ["GLOVE_SENSORS", "GloveModel", "make_glove", "play_operator"]

GLOVE_SENSORS: tuple[str, ...] = ("G1", "G2", "G3", "G4", "G5")

# Nominal joint weights per sensor (dominant MCP weight 1, then PIP / thumb mix).
_WEIGHTS = (
    {"TR": 0.30, "TA": 0.20, "TM": 1.0, "TI": 0.50},
    {"IA": 0.15, "IM": 1.0, "IP": 0.45},
    {"IM": 0.10, "MM": 1.0, "MP": 0.45},
    {"MM": 0.10, "RA": 0.10, "RM": 1.0, "RP": 0.45},
    {"RM": 0.10, "LA": 0.15, "LM": 1.0, "LP": 0.45},
)


def play_operator(u: np.ndarray, half_width: float) -> np.ndarray:
    """Backlash (play) operator applied along axis 0 of ``u`` (T, ...)."""
    u = np.asarray(u, float)
    out = np.empty_like(u)
    if len(u) == 0:
        return out
    p = u[0].copy()
    for t in range(len(u)):
        p = np.minimum(np.maximum(p, u[t] - half_width), u[t] + half_width)
        out[t] = p
    return out


@dataclass(frozen=True, eq=False)
class GloveModel:
    """Parameters of the simulated glove (see the module docstring).

    Attributes
    ----------
    weights : ndarray (m, n_dof)
        ``W``, joint weights of each sensor (dimensionless).
    gain : ndarray (m,)
        ``a`` [V/rad].
    offset : ndarray (m,)
        ``c`` [V].
    saturation_rad : float
        ``s`` [rad].
    play_half_width_rad : float
        ``b`` [rad] (total dead band ``2 b``).
    noise_sd : ndarray (m,)
        ``sd`` [V].
    sensors : tuple of str
        Sensor names.
    dof_names : tuple of str
        Column names of ``weights``.
    """

    weights: np.ndarray
    gain: np.ndarray
    offset: np.ndarray
    saturation_rad: float
    play_half_width_rad: float
    noise_sd: np.ndarray
    sensors: tuple[str, ...] = GLOVE_SENSORS
    dof_names: tuple[str, ...] = DOF_NAMES

    @property
    def H(self) -> np.ndarray:
        """True linearised measurement matrix ``diag(a) W`` (m, n_dof) [V/rad]."""
        return self.gain[:, None] * self.weights

    def clean(self, x: np.ndarray) -> np.ndarray:
        """Noise-free readings (T, m) [V] for relative angles ``x`` (T, n_dof) [rad]."""
        u = np.asarray(x, float) @ self.weights.T
        p = play_operator(u, self.play_half_width_rad)
        s = self.saturation_rad
        return self.offset + self.gain * s * np.tanh(p / s)

    def read(self, x: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free and noisy readings (T, m) [V]."""
        g = self.clean(x)
        return g, g + rng.standard_normal(g.shape) * self.noise_sd

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {
            "model": "g = offset + gain * s * tanh(play(W x) / s) + N(0, noise_sd^2); "
                     "x = q - q_ref [rad]; play = backlash of half-width b",
            "sensors": list(self.sensors),
            "dof_names": list(self.dof_names),
            "H_V_per_rad": [[round(float(v), 9) for v in row] for row in self.H],
            "weights": [[round(float(v), 9) for v in row] for row in self.weights],
            "gain_V_per_rad": [round(float(v), 9) for v in self.gain],
            "offset_V": [round(float(v), 9) for v in self.offset],
            "saturation_rad": self.saturation_rad,
            "play_half_width_deg": round(float(np.rad2deg(self.play_half_width_rad)), 9),
            "noise_sd_V": [round(float(v), 9) for v in self.noise_sd],
        }


def make_glove(rng: np.random.Generator, *, dof_names: tuple[str, ...] = DOF_NAMES,
               play_deg: float = 2.0, saturation_rad: float = 2.5,
               noise_fraction: float = 0.05) -> GloveModel:
    """A subject's glove: nominal weights perturbed by +-20 % (non-dominant ones).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the perturbations, gains and offsets.
    play_deg : float
        Total backlash width [deg] (half-width ``play_deg / 2``).
    saturation_rad : float
        tanh saturation scale [rad].
    noise_fraction : float
        Noise sd as a fraction of each sensor's amplitude.
    """
    col = {d: i for i, d in enumerate(dof_names)}
    W = np.zeros((len(_WEIGHTS), len(dof_names)))
    for k, row in enumerate(_WEIGHTS):
        for d, v in row.items():
            W[k, col[d]] = v if v == 1.0 else v * rng.uniform(0.8, 1.2)
    gain = rng.uniform(0.8, 1.2, len(W))
    offset = rng.uniform(0.5, 1.5, len(W))
    amplitude = gain * np.abs(W).sum(axis=1) * np.deg2rad(60.0)
    return GloveModel(weights=W, gain=gain, offset=offset, saturation_rad=float(saturation_rad),
                      play_half_width_rad=float(np.deg2rad(play_deg / 2)),
                      noise_sd=noise_fraction * amplitude, dof_names=tuple(dof_names))
