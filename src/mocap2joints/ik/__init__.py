"""Inverse kinematics: the solver API (``solver``) and its compiled kernel (``_kernel``)."""
