"""Prior-regularised IK: moved to the IK stage, :mod:`mocap2joints.ik.posterior` (names kept)."""

from mocap2joints.ik.posterior import BLOCK_FRAMES, conditional_fill, regularise

__all__ = ["conditional_fill", "regularise", "BLOCK_FRAMES"]
