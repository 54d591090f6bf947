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

import contextlib
import logging
import os
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

from mocap2joints._threadenv import WORKER_VARS, one_thread, restore
from mocap2joints.dataset.tasks import one_line
from mocap2joints.errors import ConfigError, TaskTimeout, WorkerCrashed

if TYPE_CHECKING:
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing.context import BaseContext

__all__ = ["Call", "WorkerCrashed", "TaskTimeout", "InProcess", "LocalPool", "DaskRunner",
           "make_runner"]

log = logging.getLogger("mocap2joints.dataset.batch")

#: ``(key, function, args)``; keys are ``("subject", name)`` or ``("trial", id)``.
Call = tuple[tuple[str, str], Callable[..., dict], tuple]


# ------------------------------------------------------------ worker side
#: Longest a worker may take to start (import the pipeline) before the pool gives up
#: waiting for it [s].
_STARTUP_S = 120.0


@contextlib.contextmanager
def _deferred_interrupt() -> Iterator[None]:
    """Hold back Ctrl-C while worker processes start; raise it once they have."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    hit: list[int] = []
    old = signal.signal(signal.SIGINT, lambda *_: hit.append(1))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if hit:
        raise KeyboardInterrupt


def _ready_probe() -> None:
    """A no-op call (see :meth:`LocalPool._pool`)."""


def _worker_init(parent: int, ready=None) -> None:
    """Initializer of every local worker: end with the batch parent, ignore Ctrl-C.

    The batch parent handles Ctrl-C (and stops the workers); a worker printing its own
    ``KeyboardInterrupt`` traceback would break the one-line rule.  When the parent is
    killed (SIGKILL: no cleanup runs) the workers must not run on.  Their own parent is
    the forkserver, which outlives the batch, so a daemon thread waits on the batch
    parent (``pidfd`` on Linux, else polling its pid) and then ends the worker and the
    forkserver.  A worker stuck in compiled code cannot run that thread; the per-task
    time limit (:func:`_timed_call`) ends it.  With the ``spawn`` start method the batch
    is the direct parent and ``prctl(PR_SET_PDEATHSIG)`` lets the kernel kill the worker.
    """
    import signal
    import sys
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux") and os.getppid() == parent:
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl
            pass
    try:
        pidfd: int | None = os.pidfd_open(parent)  # type: ignore[attr-defined]
    except (AttributeError, OSError):
        pidfd = None
    if not _alive(parent):
        os._exit(1)

    def watch() -> None:
        import select

        if pidfd is not None:
            select.select([pidfd], [], [])  # readable once the parent has exited
        else:
            while _alive(parent):
                time.sleep(0.5)
        server = os.getppid()
        if server not in (parent, 1):  # the forkserver serves a dead parent: end it too
            with contextlib.suppress(OSError):
                os.kill(server, signal.SIGKILL)
        os._exit(1)

    threading.Thread(target=watch, name="mocap2joints-parent-watch", daemon=True).start()
    if ready is not None:
        ready.release()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, not ours to signal
        return True
    return True


def _timed_call(fn: Callable[..., Any], timeout: float | None, args: tuple) -> Any:
    """Run ``fn(*args)`` in a worker, killed by SIGALRM after ``timeout`` seconds.

    SIGALRM keeps its default action (terminate): the kernel ends the worker even when
    the task is stuck in compiled code that never returns to the interpreter (ezc3d on
    a corrupted file spun forever); the parent sees the broken pool and reports the
    time-out.
    """
    import signal

    if not timeout:
        return fn(*args)
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.alarm(max(1, int(-(-timeout // 1))))
    try:
        return fn(*args)
    finally:
        signal.alarm(0)


class InProcess:
    """Run calls in the calling process (``jobs=0``: debugging, profiling)."""

    def run(self, pending: deque[Call]) -> Iterator[tuple[Any, Any]]:
        """Run the calls one by one (exceptions propagate)."""
        while pending:
            key, fn, args = pending.popleft()
            yield key, fn(*args)

    def close(self) -> None:
        """Nothing to release."""

    def abort(self) -> None:
        """Nothing to stop."""


#: Modules the forkserver imports before forking workers (saves an import per worker);
#: ``ik.warm`` loads the compiled IK kernel there once, so no worker loads it itself.  The
#: third-party readers the package imports lazily (URDF for every subject, C3D, the text
#: parser) are preloaded too: otherwise every worker paid ~1 s of CPU importing them in
#: its first task (measured with benchmarks/bench_batch.py), before its first trial.
_PRELOAD = ("mocap2joints.dataset.tasks", "mocap2joints.pipeline", "mocap2joints.calibration.fit",
            "mocap2joints.io", "mocap2joints.io.tables", "mocap2joints.statics",
            "mocap2joints.calibration.subject", "mocap2joints.ik.warm",
            "yourdfpy", "ezc3d", "pandas")
_CRASH = "the worker process died while running this task (crash, os._exit or out of memory)"


class LocalPool:
    """A local process pool that survives dying workers (see the module docstring).

    ``timeout`` [s] limits each call (``None``: no limit); a call over it yields
    :class:`TaskTimeout` and is not re-run.
    """

    def __init__(self, jobs: int, timeout: float | None = None):
        import multiprocessing as mp
        import signal

        self.jobs = jobs
        self.timeout = timeout or None
        # one BLAS/OpenMP thread per worker: the parallelism is across processes (a user's
        # explicit setting wins); restored in close()
        self._saved_env = one_thread(*WORKER_VARS)
        if "forkserver" in mp.get_all_start_methods():
            # workers fork from a server that has imported the pipeline once
            self.ctx: BaseContext = mp.get_context("forkserver")
            self.ctx.set_forkserver_preload(list(_PRELOAD))
            from multiprocessing import forkserver

            # the forkserver (and every worker it forks) starts with Ctrl-C ignored: an
            # interrupt while it imports the pipeline would print its traceback
            old = signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                forkserver.ensure_running()  # now, with the environment above
            finally:
                signal.signal(signal.SIGINT, old)
        else:
            self.ctx = mp.get_context("spawn")
        self.pool: ProcessPoolExecutor | None = None
        self.workers = 0

    def _pool(self, workers: int):
        from concurrent.futures import ProcessPoolExecutor

        if self.pool is None or self.workers != workers:
            self._drop()
            with _deferred_interrupt():
                ready = self.ctx.Semaphore(0)
                self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=self.ctx,
                                                initializer=_worker_init,
                                                initargs=(os.getpid(), ready))
                self.workers = workers
                # start every worker now (one call each makes the pool spawn one process
                # per call) and wait until each has run its initializer: a worker killed
                # half-way through start-up (an interrupt) prints a traceback
                probes = [self.pool.submit(_ready_probe) for _ in range(workers)]
                started, deadline = 0, time.monotonic() + _STARTUP_S
                while started < workers and time.monotonic() < deadline:
                    if ready.acquire(timeout=0.2):
                        started += 1
                    elif any(f.done() and f.exception() is not None for f in probes):
                        break  # the pool broke while starting: the calls will say so
                for f in probes:
                    f.cancel()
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
        started: dict = {}
        broken = False
        while (pending and not broken) or inflight:
            while pending and not broken and len(inflight) < self.jobs:
                call = pending.popleft()
                fut = pool.submit(_timed_call, call[1], self.timeout, call[2])
                inflight[fut], started[fut] = call, time.monotonic()
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in done:
                call = inflight.pop(fut)
                try:
                    res = fut.result()
                except BrokenProcessPool:
                    broken = True
                    if self._timed_out(started[fut]):
                        yield call[0], self._timeout_error()
                    else:
                        suspects.append(call)
                    continue
                except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                    res = exc
                yield call[0], res
        if broken:
            log.warning("a worker process died; re-running the %d task(s) in flight one at a "
                        "time", len(suspects))
            self._drop()

    def _timed_out(self, t0: float) -> bool:
        # SIGALRM fires after ceil(timeout) s of the worker's time; the parent's clock
        # started at submission, slightly earlier
        return self.timeout is not None and time.monotonic() - t0 >= self.timeout - 0.05

    def _timeout_error(self) -> TaskTimeout:
        return TaskTimeout(f"stopped after the per-task time limit of {self.timeout:g} s "
                           "(batch --timeout); the file may be corrupted, or raise the limit")

    def _isolated(self, call: Call) -> tuple[Any, Any]:
        from concurrent.futures.process import BrokenProcessPool

        t0 = time.monotonic()
        try:
            res = self._pool(1).submit(_timed_call, call[1], self.timeout, call[2]).result()
        except BrokenProcessPool:
            self._drop()
            res = self._timeout_error() if self._timed_out(t0) else WorkerCrashed(_CRASH)
        except Exception as exc:  # noqa: BLE001
            res = exc
        return call[0], res

    def abort(self) -> None:
        """Stop now (an interrupt): kill the workers, then release the pool."""
        if self.pool is not None:
            # ProcessPoolExecutor has no public way to stop running calls
            for proc in list((getattr(self.pool, "_processes", None) or {}).values()):
                proc.kill()
        self._drop()
        self.close()

    def close(self) -> None:
        """Shut the pool down (pending calls are cancelled, running ones finish)."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
        restore(self._saved_env)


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

    def abort(self) -> None:
        """Disconnect (an interrupt)."""
        self.close()


def make_runner(jobs: int | None, scheduler: str | None, n_tasks: int, *,
                timeout: float | None = None):
    """The runner for ``jobs`` / ``scheduler`` (see :func:`mocap2joints.dataset.batch.run_batch`)."""
    if timeout is not None and not (timeout >= 0 and timeout < float("inf")):
        raise ConfigError(f"the per-task timeout must be a number of seconds >= 0 (0 = no "
                          f"limit), got {timeout}")
    if scheduler:
        return DaskRunner(scheduler)
    if jobs is None:
        jobs = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                else os.cpu_count() or 1)
    if jobs < 0:
        raise ConfigError(f"jobs must be >= 0 (0 = in this process), got {jobs}")
    if jobs == 0:
        return InProcess()
    return LocalPool(max(1, min(int(jobs or 1), n_tasks)), timeout=timeout)
