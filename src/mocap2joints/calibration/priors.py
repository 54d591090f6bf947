"""Anatomical priors of the calibration fit (each with its documented sd).

Shared geometry (centred on the nominal hand scaled by the subject's hand-size factors,
estimated from the markers before the fit: ``k`` for the finger lengths, ``k_palm``
for the chain bases and the palm markers' in-plane places):

========================  ==========================================================
segment length            ``k L0``, sd :data:`LENGTH_SD_REL` x ``k L0`` (8 %: adult
                          phalanx lengths vary about 5-8 % around a size-scaled hand)
chain base (MCP / CMC)    ``k_palm b0`` per coordinate, sd :data:`BASE_SD_M` (4 mm)
marker offset             nominal place (along-bone fraction kept), sd
                          ``--marker-sd-mm`` per coordinate (default 2 mm: markers
                          stuck on by hand; 0.3 mm: placed where the marker set says)
========================  ==========================================================

Reference-pose angles ``q_ref`` (they become the zero of every output angle):

* ``natural`` (default): a hand resting relaxed (SPEC section 7: thumb MCP flexion
  42-46 deg, index MCP near 30 deg): :data:`NATURAL_REFERENCE_DEG`, mean and sd per DoF;
* ``extended``: the paper's straight pose, 0 +- :data:`EXTENDED_SD_DEG` deg.

Angles of range-of-motion frames have a flat prior: the joint limits (bounds) and a
Gaussian of sd :data:`ROM_ANGLE_SD` (10 rad) around mid-range, only to keep the normal
matrix regular.  It was 1 rad: summed over 30 frames whose angles sit 20-40 deg from
mid-range, that pulled the zero-angle / marker-offset trade of the single-marker links
(the middle phalanges, the thumb's proximal and distal) by several degrees, as much
as a 2 mm marker prior does; at 10 rad the pull is 100 times weaker.  Joint limits
are bounds, lengths are bounded to ``[0.5, 2] L0``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LENGTH_SD_REL", "BASE_SD_M", "MARKER_SD_MM", "NATURAL_REFERENCE_DEG",
           "EXTENDED_SD_DEG", "ROM_ANGLE_SD", "SIGMA_DATA", "SIGMA_MIN", "LENGTH_BOUNDS",
           "reference_prior", "REFERENCES"]

LENGTH_SD_REL = 0.08
BASE_SD_M = 4e-3
MARKER_SD_MM = 2.0
EXTENDED_SD_DEG = 5.0
ROM_ANGLE_SD = 10.0
#: Starting data sd per marker coordinate [m] (refined from the residuals).
SIGMA_DATA = 0.5e-3
#: Floor of the data sd [m]: below it a residual is noise of the model itself.
SIGMA_MIN = 0.02e-3
#: Length bounds as fractions of the nominal length.
LENGTH_BOUNDS = (0.5, 2.0)
REFERENCES = ("natural", "extended")

#: (mean, sd) [deg] of the natural rest pose per DoF of the bundled hand.
NATURAL_REFERENCE_DEG: dict[str, tuple[float, float]] = {
    "TR": (0.0, 12.0), "TA": (0.0, 12.0), "TM": (40.0, 12.0), "TI": (10.0, 12.0),
    "IA": (0.0, 8.0), "IM": (20.0, 12.0), "IP": (10.0, 12.0),
    "MM": (18.0, 12.0), "MP": (10.0, 12.0),
    "RA": (0.0, 8.0), "RM": (17.0, 12.0), "RP": (10.0, 12.0),
    "LA": (0.0, 8.0), "LM": (17.0, 12.0), "LP": (10.0, 12.0),
}
#: Other models: flexion DoFs (mean, sd) [deg]; every other DoF (0, sd).
GENERIC_FLEXION_DEG = (15.0, 12.0)
GENERIC_OTHER_SD_DEG = 10.0


def reference_prior(dof_names, flexion: set[str], lower: np.ndarray, upper: np.ndarray,
                    reference: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sd (n_dof,) [rad] of the reference-angle prior.

    Parameters
    ----------
    dof_names : sequence of str
        Model DoFs.
    flexion : set of str
        Flexion DoFs (generic models: their natural mean is :data:`GENERIC_FLEXION_DEG`).
    lower, upper : ndarray (n_dof,)
        Joint limits [rad]; the mean is clipped into them.
    reference : {"natural", "extended"}
        Prior centre.
    """
    mean = np.zeros(len(dof_names))
    sd = np.full(len(dof_names), np.deg2rad(EXTENDED_SD_DEG))
    if reference == "natural":
        for i, d in enumerate(dof_names):
            if d in NATURAL_REFERENCE_DEG:
                m, s = NATURAL_REFERENCE_DEG[d]
            elif d in flexion:
                m, s = GENERIC_FLEXION_DEG
            else:
                m, s = 0.0, GENERIC_OTHER_SD_DEG
            mean[i], sd[i] = np.deg2rad(m), np.deg2rad(s)
    return np.clip(mean, lower, upper), sd
