"""Load the compiled kernels at import (for the batch forkserver's preload list).

Importing this module runs a one-frame fixed-root and free-root solve on the bundled
hand, parses one text line and formats one table row, so numba loads (or, on a cache
miss, compiles) the IK kernel, the marker parser and the CSV row formatter once in
the process that imports it; workers forked from it then start with them in memory
instead of each loading (or compiling) them before its first trial.  The kernel's
argument types do not depend on the model, so the bundled hand warms it for every
model.  Never raises: a failure here only means the workers load the kernels
themselves.
"""

from __future__ import annotations

import logging

__all__ = ["warm_kernel"]


def warm_kernel() -> bool:
    """Solve one frame both ways, parse a line, format a row; True if all are ready."""
    try:
        import numpy as np

        from mocap2joints.ik.solver import solve_ik
        from mocap2joints.io import _csvformat, _numparse
        from mocap2joints.kinematics.model import load_model

        model = load_model()
        X = model.marker_positions_many(model.neutral()[None])
        solve_ik(model, X)
        solve_ik(model, X, free_root=True)
        line = np.frombuffer(b"1\t0.5\n", np.uint8)
        parsed = _numparse.parse_block(line, np.array([0]), np.array([5]), "\t", [0, 1],
                                       frozenset({""}))
        row = _csvformat.format_rows([(_csvformat.FIXED9, np.array([0.5])),
                                      (_csvformat.INT, np.array([1]))])
        return parsed is not None and row == "0.500000000,1\n"
    except Exception as exc:  # noqa: BLE001 - a warm-up must never break the importer
        logging.getLogger(__name__).debug("warm-up of the compiled kernels failed: %s", exc)
        return False


warm_kernel()
