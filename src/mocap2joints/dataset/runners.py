"""Where batch tasks run: in the calling process, a local pool, or a Dask cluster.

Every runner has ``run(pending) -> iterator of (key, result)``, where ``pending`` is a
:class:`collections.deque` of ``(key, function, args)`` calls that the consumer may
extend while iterating (a subject's trials are queued once it is calibrated), and
``close()``.  A task that raises, or whose worker dies, yields its exception as the
result; ``KeyboardInterrupt`` propagates.

:class:`LocalPool` keeps at most ``jobs`` calls in flight, so that when a worker
process dies (crash, ``os._exit``, out of memory) the suspects are the calls in
flight; they are re-run one at a time in a fresh one-worker pool, and the call that
kills its worker again yields :class:`WorkerCrashed`.  Its workers run single-threaded
BLAS / OpenMP / numba (``*_NUM_THREADS=1`` unless set by the user): with one process
per core, threaded linear algebra only oversubscribes the cores.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

from mocap2joints.dataset.tasks import one_line
from mocap2joints.errors import ConfigError, Mocap2JointsError

if TYPE_CHECKING:
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing.context import BaseContext

__all__ = ["Call", "WorkerCrashed", "InProcess", "LocalPool", "DaskRunner", "make_runner"]

log = logging.getLogger("mocap2joints.dataset.batch")

#: ``(key, function, args)``; keys are ``("subject", name)`` or ``("trial", id)``.
Call = tuple[tuple[str, str], Callable[..., dict], tuple]


class WorkerCrashed(Mocap2JointsError):
    """A worker process died while running a task."""


class InProcess:
    """Run calls in the calling process (``jobs=0``: debugging, profiling)."""

    def run(self, pending: deque[Call]) -> Iterator[tuple[Any, Any]]:
        """Run the calls one by one (exceptions propagate)."""
        while pending:
            key, fn, args = pending.popleft()
            yield key, fn(*args)

    def close(self) -> None:
        """Nothing to release."""


#: Modules the forkserver imports before forking workers (saves an import per worker);
#: ``ik.warm`` loads the compiled IK kernel there once, so no worker loads it itself.
_PRELOAD = ("mocap2joints.dataset.tasks", "mocap2joints.pipeline", "mocap2joints.calibration.fit",
            "mocap2joints.io", "mocap2joints.io.tables", "mocap2joints.statics",
            "mocap2joints.calibration.subject", "mocap2joints.ik.warm")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS")
_CRASH = "the worker process died while running this task (crash, os._exit or out of memory)"


class LocalPool:
    """A local process pool that survives dying workers (see the module docstring)."""

    def __init__(self, jobs: int):
        import multiprocessing as mp

        self.jobs = jobs
        # one BLAS/OpenMP thread per worker: the parallelism is across processes (a user's
        # explicit setting wins); restored in close()
        self._saved_env = {k: os.environ.get(k) for k in _THREAD_VARS}
        for k in _THREAD_VARS:
            os.environ.setdefault(k, "1")
        if "forkserver" in mp.get_all_start_methods():
            # workers fork from a server that has imported the pipeline once
            self.ctx: BaseContext = mp.get_context("forkserver")
            self.ctx.set_forkserver_preload(list(_PRELOAD))
            from multiprocessing import forkserver

            forkserver.ensure_running()  # now, with the environment above
        else:
            self.ctx = mp.get_context("spawn")
        self.pool: ProcessPoolExecutor | None = None
        self.workers = 0

    def _pool(self, workers: int):
        from concurrent.futures import ProcessPoolExecutor

        if self.pool is None or self.workers != workers:
            self._drop()
            self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=self.ctx)
            self.workers = workers
        return self.pool

    def _drop(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None

    def run(self, pending: deque[Call]) -> Iterator[tuple[Any, Any]]:
        """Yield ``(key, result or exception)``; calls appended to ``pending`` meanwhile run too."""
        suspects: deque[Call] = deque()
        while pending or suspects:
            if pending:
                yield from self._parallel(pending, suspects)
            else:
                yield self._isolated(suspects.popleft())

    def _parallel(self, pending: deque[Call], suspects: deque[Call]):
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        pool = self._pool(self.jobs)
        inflight: dict = {}
        broken = False
        while (pending and not broken) or inflight:
            while pending and not broken and len(inflight) < self.jobs:
                call = pending.popleft()
                inflight[pool.submit(call[1], *call[2])] = call
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in done:
                call = inflight.pop(fut)
                try:
                    res = fut.result()
                except BrokenProcessPool:
                    broken = True
                    suspects.append(call)
                    continue
                except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                    res = exc
                yield call[0], res
        if broken:
            log.warning("a worker process died; re-running the %d task(s) in flight one at a "
                        "time", len(suspects))
            self._drop()

    def _isolated(self, call: Call) -> tuple[Any, Any]:
        from concurrent.futures.process import BrokenProcessPool

        try:
            res = self._pool(1).submit(call[1], *call[2]).result()
        except BrokenProcessPool:
            self._drop()
            res = WorkerCrashed(_CRASH)
        except Exception as exc:  # noqa: BLE001
            res = exc
        return call[0], res

    def close(self) -> None:
        """Shut the pool down (pending calls are cancelled, running ones finish)."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
        for k, v in self._saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class DaskRunner:
    """Submit the calls to an existing Dask distributed scheduler."""

    def __init__(self, address: str):
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError("--scheduler needs Dask distributed: pip install "
                              "mocap2joints[dask]") from None
        try:
            self.client = Client(address, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cannot connect to the Dask scheduler {address}: "
                              f"{one_line(exc)}") from None

    def run(self, pending: deque[Call]) -> Iterator[tuple[Any, Any]]:
        """Submit every call (and those appended meanwhile); yield as they complete."""
        import uuid

        from distributed import as_completed

        tag = uuid.uuid4().hex[:8]
        keys: dict = {}
        ac = as_completed()

        def submit():
            while pending:
                key, fn, args = pending.popleft()
                fut = self.client.submit(fn, *args, pure=False,
                                         key=f"mocap2joints-{'-'.join(key)}-{tag}")
                keys[fut] = key
                ac.add(fut)

        submit()
        for fut in ac:
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker and the like
                res = exc
            yield keys.pop(fut), res
            fut.release()
            submit()

    def close(self) -> None:
        """Disconnect from the scheduler (the cluster keeps running)."""
        self.client.close()


def make_runner(jobs: int | None, scheduler: str | None, n_tasks: int):
    """The runner for ``jobs`` / ``scheduler`` (see :func:`mocap2joints.dataset.batch.run_batch`)."""
    if scheduler:
        return DaskRunner(scheduler)
    if jobs is None:
        jobs = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                else os.cpu_count() or 1)
    if jobs < 0:
        raise ConfigError(f"jobs must be >= 0 (0 = in this process), got {jobs}")
    if jobs == 0:
        return InProcess()
    return LocalPool(max(1, min(int(jobs or 1), n_tasks)))
