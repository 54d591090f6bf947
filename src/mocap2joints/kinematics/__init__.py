"""Hand kinematics: hand parameters, URDF text, the Pinocchio-backed model, marker sets."""
