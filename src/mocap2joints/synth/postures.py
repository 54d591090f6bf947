"""Synthetic grasp postures: a latent-synergy model, object labels, tremor, min-jerk.

Grasp postures relative to the subject's reference pose follow

    x = q - q_ref = mu_g + U diag(sd) z + e,    z ~ N(0, I_k),  e ~ N(0, sigma_e^2 I)

with ``U`` (15 x k) unit-norm synergy directions in order of decreasing ``sd``:

1. *power closing*: all MCP/PIP flexions (and the thumb) close together;
2. *precision / thumb opposition*: thumb rotation and abduction with index flexion,
   ulnar fingers opening;
3. *ulnar vs radial*: ring/little flex while index/middle open (and vice versa);
4. *spread*: finger abductions together with slight MCP extension.

Each object has a prototype latent vector ``z_o``; a grasp of that object draws
``z = sqrt(rho) z_o + sqrt(1 - rho) w`` with fresh ``w`` (so the marginal law of ``z``
is still ``N(0, I)``, but two grasps of one object look alike).  Draws whose
absolute angles ``q_ref + x`` leave the joint limits (shrunk by a margin) are
resampled, never clipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt

from mocap2joints.conventions import DOF_NAMES

__all__ = ["OBJECTS", "LatentPostureModel", "default_latent_model", "draw_within_limits",
           "min_jerk", "tremor"]

#: Imagined objects (57, like Santello et al. 1998's list; names invented here).
OBJECTS: tuple[str, ...] = (
    "apple", "pen", "hammer", "tennis ball", "coffee mug", "banana", "screwdriver",
    "wine glass", "key", "book", "egg", "scissors", "baseball", "water bottle",
    "light bulb", "frying pan", "toothbrush", "cd", "orange", "computer mouse",
    "cigarette lighter", "pliers", "telephone receiver", "beer mug", "needle",
    "dinner plate", "wrench", "golf ball", "cherry", "chalk", "iron", "bucket handle",
    "brick", "eraser", "teacup", "ruler", "lemon", "padlock", "fishing rod", "comb",
    "flashlight", "cup of coffee", "zucchini", "doorknob", "drill", "frisbee",
    "jar lid", "dice", "handbag", "knife", "fork", "spoon", "violin bow", "bottle cap",
    "ice cream cone", "stapler", "walnut",
)

_MU_DEG = {"TR": 35, "TA": 15, "TM": 20, "TI": 20, "IA": -2, "IM": 40, "IP": 45, "MM": 42,
           "MP": 48, "RA": 2, "RM": 45, "RP": 45, "LA": 4, "LM": 45, "LP": 40}
_RAW_SYNERGIES = (
    ("power closing", {"TR": .3, "TA": .1, "TM": .4, "TI": .4, "IM": .8, "IP": .8, "MM": .9,
                       "MP": .9, "RM": .9, "RP": .9, "LM": .9, "LP": .8}),
    ("precision/thumb opposition", {"TR": .8, "TA": .6, "TM": .4, "TI": .3, "IM": .3,
                                    "IP": .2, "MM": .1, "RM": -.15, "RP": -.15, "LM": -.2,
                                    "LP": -.2}),
    ("ulnar vs radial", {"TM": -.2, "IM": -.5, "IP": -.4, "MM": -.2, "MP": -.2, "RM": .4,
                         "RP": .4, "LM": .5, "LP": .5}),
    ("spread", {"TA": .3, "IA": .6, "RA": .5, "LA": .6, "IM": -.1, "MM": -.1, "RM": -.1,
                "LM": -.1}),
)
_SD_DEG = (55.0, 30.0, 20.0, 12.0)


@dataclass(frozen=True, eq=False)
class LatentPostureModel:
    """Latent-synergy posture model (angles relative to the reference pose).

    Attributes
    ----------
    mean : ndarray (n_dof,)
        ``mu_g`` [rad].
    directions : ndarray (n_dof, k)
        Unit-norm synergy directions ``U`` (as designed, not orthogonalised).
    sd : ndarray (k,)
        Standard deviation of each latent coordinate along its direction [rad],
        decreasing.
    residual_sd : float
        Standard deviation of the independent residual ``e`` per DoF [rad].
    names : tuple of str
        Synergy names.
    rho : float
        Share of latent variance explained by the object prototype.
    """

    mean: np.ndarray
    directions: np.ndarray
    sd: np.ndarray
    residual_sd: float
    names: tuple[str, ...]
    rho: float = 0.7

    @property
    def loadings(self) -> np.ndarray:
        """``S = U diag(sd)`` (n_dof, k) [rad]."""
        return self.directions * self.sd

    @property
    def covariance(self) -> np.ndarray:
        """Model covariance ``S S^T + sigma_e^2 I`` (before limit resampling) [rad^2]."""
        S = self.loadings
        return S @ S.T + self.residual_sd**2 * np.eye(len(self.mean))

    def draw(self, rng: np.random.Generator, prototype: np.ndarray | None = None) -> np.ndarray:
        """One unconstrained posture ``x`` (n_dof,) [rad]; ``prototype`` is ``z_o``."""
        k = len(self.sd)
        w = rng.standard_normal(k)
        z = w if prototype is None else np.sqrt(self.rho) * prototype + np.sqrt(1 - self.rho) * w
        e = rng.standard_normal(len(self.mean)) * self.residual_sd
        return self.mean + self.loadings @ z + e

    def to_dict(self, dof_names: tuple[str, ...] = DOF_NAMES) -> dict:
        """JSON-ready description (degrees)."""
        return {
            "equation": "x = q - q_ref = mu_g + U diag(sd) z + e, z ~ N(0, I), "
                        "e ~ N(0, residual_sd^2 I); draws outside joint limits resampled",
            "dof_names": list(dof_names),
            "mean_deg": [round(float(v), 6) for v in np.rad2deg(self.mean)],
            "synergies": [
                {"name": n, "sd_deg": round(float(np.rad2deg(s)), 6),
                 "direction": [round(float(v), 9) for v in self.directions[:, i]]}
                for i, (n, s) in enumerate(zip(self.names, self.sd, strict=True))
            ],
            "residual_sd_deg": round(float(np.rad2deg(self.residual_sd)), 6),
            "object_prototype_share": self.rho,
        }


def default_latent_model(*, residual_sd_deg: float = 2.5,
                         dof_names: tuple[str, ...] = DOF_NAMES) -> LatentPostureModel:
    """The built-in 4-synergy model (directions normalised to unit length)."""
    col = {d: i for i, d in enumerate(dof_names)}
    raw = np.zeros((len(dof_names), len(_RAW_SYNERGIES)))
    for j, (_, load) in enumerate(_RAW_SYNERGIES):
        for d, v in load.items():
            raw[col[d], j] = v
    Qm = raw / np.linalg.norm(raw, axis=0)
    mean = np.deg2rad([_MU_DEG[d] for d in dof_names])
    return LatentPostureModel(mean=mean, directions=Qm, sd=np.deg2rad(_SD_DEG),
                              residual_sd=float(np.deg2rad(residual_sd_deg)),
                              names=tuple(n for n, _ in _RAW_SYNERGIES))


def draw_within_limits(draw, lower: np.ndarray, upper: np.ndarray, *, max_tries: int = 10000
                       ) -> np.ndarray:
    """Call ``draw()`` until the result lies in ``[lower, upper]`` (resampling, no clipping).

    Raises
    ------
    RuntimeError
        After ``max_tries`` rejections (the model does not fit the limits: a bug).
    """
    for _ in range(max_tries):
        x = draw()
        if np.all(x >= lower) and np.all(x <= upper):
            return x
    raise RuntimeError(f"no posture within the joint limits after {max_tries} draws")


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` of ``s`` clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def tremor(rng: np.random.Generator, n: int, n_dof: int, *, rate_hz: float, sd: float,
           cutoff_hz: float = 10.0) -> np.ndarray:
    """Low-passed Gaussian tremor (n, n_dof), each column scaled to exactly ``sd``.

    White noise through a zero-phase 4th-order Butterworth low-pass at
    ``min(cutoff_hz, 0.4 rate_hz)``.
    """
    w = rng.standard_normal((n, n_dof))
    if sd == 0 or n < 2:
        return np.zeros((n, n_dof))
    fc = min(cutoff_hz, 0.4 * rate_hz)
    sos = butter(4, fc, fs=rate_hz, output="sos")
    padlen = min(n - 1, 3 * (2 * len(sos) + 1))
    y = sosfiltfilt(sos, w, axis=0, padlen=padlen)
    y -= y.mean(axis=0)
    return y * (sd / y.std(axis=0))
