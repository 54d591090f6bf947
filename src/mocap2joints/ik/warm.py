"""Load the compiled IK kernel at import (for the batch forkserver's preload list).

Importing this module runs a one-frame fixed-root and free-root solve on the bundled
hand, so numba loads (or, on a cache miss, compiles) the kernel once in the process
that imports it; workers forked from it then start with the kernel in memory instead
of each loading it before its first trial.  The kernel's argument types do not depend
on the model, so the bundled hand warms it for every model.  Never raises: a failure
here only means the workers load the kernel themselves.
"""

from __future__ import annotations

import logging

__all__ = ["warm_kernel"]


def warm_kernel() -> bool:
    """Solve one frame both ways with the bundled hand; True if the kernel is ready."""
    try:
        from mocap2joints.ik.solver import solve_ik
        from mocap2joints.kinematics.model import load_model

        model = load_model()
        X = model.marker_positions_many(model.neutral()[None])
        solve_ik(model, X)
        solve_ik(model, X, free_root=True)
        return True
    except Exception as exc:  # noqa: BLE001 - a warm-up must never break the importer
        logging.getLogger(__name__).debug("IK kernel warm-up failed: %s", exc)
        return False


warm_kernel()
