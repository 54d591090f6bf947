"""Per-frame IK uncertainty: moved to :mod:`mocap2joints.ik.posterior` (names kept here)."""

from mocap2joints.ik.posterior import estimate_marker_noise, frame_covariances, used_weights

__all__ = ["estimate_marker_noise", "frame_covariances", "used_weights"]
