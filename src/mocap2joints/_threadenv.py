"""Thread-count environment variables set to one unless the user set them (not public API).

Read by numpy's BLAS (OpenBLAS / MKL), OpenMP and numba when they load, so a setting
counts only for libraries not yet imported, and for child processes.
"""

from __future__ import annotations

import os

__all__ = ["BLAS_VARS", "WORKER_VARS", "one_thread", "restore"]

#: the linear-algebra pools, one setting: OpenBLAS reads ``OPENBLAS_NUM_THREADS`` before
#: ``OMP_NUM_THREADS``, so a user who set any of them decides for all.  Their extra
#: threads spin after every call, which on the 3x3 to ~100x100 matrices of this package
#: only costs CPU (a 200-frame ``convert``: 1.1 s CPU with numpy's default of one thread
#: per core, 0.85 s with one, ``/usr/bin/time``)
BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: a worker process of a pool (one per core): the BLAS group, and numba's threads
WORKER_VARS = (BLAS_VARS, ("NUMBA_NUM_THREADS",))


def one_thread(*groups: tuple[str, ...]) -> dict[str, str | None]:
    """Set every variable of each group to ``"1"``, unless the user set one of that group.

    Returns the previous values (for :func:`restore`).
    """
    saved: dict[str, str | None] = {}
    for names in groups:
        saved.update({k: os.environ.get(k) for k in names})
        if all(os.environ.get(k) is None for k in names):
            os.environ.update({k: "1" for k in names})
    return saved


def restore(saved: dict[str, str | None]) -> None:
    """Put back the values :func:`one_thread` returned."""
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
