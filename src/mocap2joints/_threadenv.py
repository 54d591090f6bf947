"""Thread-count environment variables set to one unless the user set them (not public API).

Read by numpy's BLAS (OpenBLAS / MKL), OpenMP and numba when they load, so a setting
counts only for libraries not yet imported, and for child processes.
"""

from __future__ import annotations

import os

__all__ = ["BLAS_VARS", "WORKER_VARS", "one_thread", "restore"]

#: the linear-algebra pools: OpenBLAS's extra threads spin after every call, which on
#: the 3x3 to ~100x100 matrices of this package only costs CPU (a 200-frame ``convert``
#: measured 1.1 s CPU with numpy's default of one thread per core, 0.85 s with one)
BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: a worker process of a pool (one per core): numba's threads too
WORKER_VARS = (*BLAS_VARS, "NUMBA_NUM_THREADS")


def one_thread(names: tuple[str, ...]) -> dict[str, str | None]:
    """Set each of ``names`` to ``"1"`` unless already set; the previous values."""
    saved = {k: os.environ.get(k) for k in names}
    for k in names:
        os.environ.setdefault(k, "1")
    return saved


def restore(saved: dict[str, str | None]) -> None:
    """Put back the values :func:`one_thread` returned."""
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
