"""Batch throughput: 2 workers vs 1 on the same SYNTHETIC dataset, and an unchanged re-run.

Targets: speed-up(2 vs 1 worker) >= 1.8; re-run of an unchanged dataset < 10 % of the
first run.  Wall times include starting the worker pool (not the forkserver, which a
process starts once).  The numba IK kernels are compiled (and cached on disk) by a
warm-up run first, so no timed run pays that.  Runs are interleaved and the best of
``--repeat`` is reported, because the machine may be shared.

Overhead before the first trial: the time from the call to the pool's workers being
ready, to the first calibration and to the first trial result, measured in each run.
On a shared machine with ``sched_autogroup`` (every session gets an equal share of the
cores, however many processes it runs) the wall ratio cannot show a parallel
speed-up, so the script also prints the CPU time of every task, of the pool's
forkserver preload (measured in a fresh interpreter) and of the parent, and the
ratio an idle 2-core machine would give: the batch's schedule (calibrations first, a
subject's trials once it is calibrated, longest first) replayed with those CPU times
on 1 and 2 workers.

    PYTHONPATH=src python benchmarks/bench_batch.py [--grasps 16 --validation 8 --rate 240]
"""

from __future__ import annotations

import argparse
import filecmp
import os
import platform
import tempfile
import time
from pathlib import Path

from _machine import cpu_model as _cpu_model


def _timed(fn, *a, **kw):
    t = time.perf_counter()
    res = fn(*a, **kw)
    return res, time.perf_counter() - t


class _Phases:
    """Wraps the local pool: when its workers were ready, and every task's result."""

    def __init__(self):
        import mocap2joints.dataset.runners as runners

        self.t0 = 0.0
        self.ready: float | None = None
        self.results: list[tuple[float, tuple, dict]] = []
        pool, run = runners.LocalPool._pool, runners.LocalPool.run
        me = self

        def _pool(self_, workers):
            out = pool(self_, workers)
            if me.ready is None:
                me.ready = time.perf_counter() - me.t0
            return out

        def _run(self_, pending):
            for key, res in run(self_, pending):
                me.results.append((time.perf_counter() - me.t0, key, res))
                yield key, res

        runners.LocalPool._pool, runners.LocalPool.run = _pool, _run

    def start(self):
        self.t0, self.ready, self.results = time.perf_counter(), None, []

    def first(self, kind: str) -> float:
        return min(t for t, k, _ in self.results if k[0] == kind)


def _preload_cpu() -> float:
    """CPU time [s] of a fresh interpreter importing the pool's preload list."""
    import subprocess
    import sys

    from mocap2joints.dataset.runners import _PRELOAD

    c0 = os.times()
    subprocess.run([sys.executable, "-c", "; ".join(f"import {m}" for m in _PRELOAD)],
                   check=True)
    c1 = os.times()
    return (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)


def _replay(start: float, cal: dict[str, float], trials: dict[str, list[float]],
            workers: int) -> float:
    """Makespan [s] of the batch's schedule with these task times on ``workers`` workers."""
    import heapq

    free = [start] * workers
    heapq.heapify(free)
    queue = [(0.0, "cal", name) for name in cal]  # (ready time, kind, name)
    end = start
    while queue:
        queue.sort(key=lambda q: q[0])
        ready, kind, item = queue.pop(0)
        t = max(heapq.heappop(free), ready)
        done = t + (cal[item] if kind == "cal" else item)
        heapq.heappush(free, done)
        end = max(end, done)
        if kind == "cal":
            queue += [(done, "trial", c) for c in sorted(trials.get(item, []), reverse=True)]
    return end


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", type=int, default=20)
    ap.add_argument("--validation", type=int, default=10)
    ap.add_argument("--rate", type=float, default=480.0, help="marker rate [Hz] (paper: 480)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions (best is reported)")
    args = ap.parse_args()

    from mocap2joints.dataset.batch import package_versions, run_batch
    from mocap2joints.synth import synthesize, write_dataset

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        warm = synthesize(args.seed, "sample", rate_hz=args.rate, n_grasps=1, n_validation=0)
        write_dataset(warm, tmp / "warm")
        run_batch(tmp / "warm", tmp / "warm_out", jobs=1, progress=False)

        ds = synthesize(args.seed, "sample", rate_hz=args.rate, n_grasps=args.grasps,
                        n_validation=args.validation)
        write_dataset(ds, tmp / "data")
        frames = sum(t.markers.n_frames for t in ds.trials)

        phases = _Phases()
        over: dict[str, list[tuple[float, float, float]]] = {"1": [], "2": []}
        cpu: dict[tuple, float] = {}
        parent_cpu: list[float] = []
        la0 = os.getloadavg()
        times: dict[str, list[float]] = {"1": [], "2": [], "re": []}
        for i in range(args.repeat):  # interleaved, best of N: the machine may be shared
            phases.start()
            c0 = time.process_time()
            r1, t1 = _timed(run_batch, tmp / "data", tmp / f"out1_{i}", jobs=1, progress=False)
            parent_cpu.append(time.process_time() - c0)
            over["1"].append((phases.ready, phases.first("subject"), phases.first("trial")))
            for _, key, res in phases.results:  # CPU per task, best of the rounds
                cpu[key] = min(cpu.get(key, float("inf")), res["cpu_s"])
            phases.start()
            r2, t2 = _timed(run_batch, tmp / "data", tmp / f"out2_{i}", jobs=2, progress=False)
            over["2"].append((phases.ready, phases.first("subject"), phases.first("trial")))
            r3, t3 = _timed(run_batch, tmp / "data", tmp / f"out2_{i}", jobs=2, progress=False)
            assert r1.ok and r2.ok and r3.ok, (r1.failures, r2.failures)
            assert r3.skipped == len(ds.trials), r3
            for k, v in (("1", t1), ("2", t2), ("re", t3)):
                times[k].append(v)
        same = all(filecmp.cmp(tmp / "out1_0" / "trials" / f"{t.trial}.csv",
                               tmp / "out2_0" / "trials" / f"{t.trial}.csv", shallow=False)
                   for t in ds.trials)
        t1, t2, t3 = (min(times[k]) for k in ("1", "2", "re"))
        la1 = os.getloadavg()
        preload = min(_preload_cpu() for _ in range(3))
        subject_of = {t.trial: t.subject for t in ds.trials}

    v = package_versions()
    print(f"machine: {platform.node()} | {_cpu_model()} | {os.cpu_count()} logical CPUs | "
          f"{platform.platform()}")
    print("versions: " + ", ".join(f"{k} {val}" for k, val in v.items()))
    print(f"dataset: SYNTHETIC, seed {args.seed}, {len(ds.trials)} trials "
          f"(2 reference, {args.grasps} grasp, {args.validation} validation), {args.rate:g} Hz, "
          f"{frames} frames")
    def runs(k):
        return ", ".join(f"{v:.2f}" for v in times[k])

    print(f"1 worker : {t1:7.2f} s  ({frames / t1:7.0f} frames/s)   runs: {runs('1')}")
    print(f"2 workers: {t2:7.2f} s  ({frames / t2:7.0f} frames/s)   runs: {runs('2')}")
    print(f"re-run   : {t3:7.2f} s  ({r3.skipped} of {len(ds.trials)} trials skipped)   runs: "
          f"{runs('re')}")
    print(f"speed-up 2 vs 1 workers: {t1 / t2:.2f}x (target >= 1.8)")
    print(f"re-run / first run     : {100 * t3 / t2:.1f} % (target < 10 %)")
    print(f"1- and 2-worker tables identical: {same}")
    auto = Path("/proc/sys/kernel/sched_autogroup_enabled")
    print(f"load average {', '.join(f'{x:.1f}' for x in la0)} before, "
          f"{', '.join(f'{x:.1f}' for x in la1)} after, on {os.cpu_count()} CPUs; "
          f"sched_autogroup_enabled={auto.read_text().strip() if auto.exists() else 'n/a'}")
    for k in ("1", "2"):
        best = min(over[k], key=lambda o: o[2])
        print(f"overhead before the first trial, {k} worker(s) (best run): workers ready "
              f"{best[0]:.2f} s, first calibration {best[1]:.2f} s, first trial {best[2]:.2f} s "
              f"after the call")
    cal = {k[1]: v for k, v in cpu.items() if k[0] == "subject"}
    trials: dict[str, list[float]] = {}
    for k, v in cpu.items():
        if k[0] == "trial":
            trials.setdefault(subject_of[k[1]], []).append(v)
    tasks = sum(cal.values()) + sum(map(sum, trials.values()))
    parent = min(parent_cpu)
    print(f"CPU [s]: forkserver preload {preload:.2f} (fresh interpreter), calibrations "
          + ", ".join(f"{n} {c:.2f}" for n, c in cal.items())
          + f", trials {sum(map(sum, trials.values())):.2f} ({sum(map(len, trials.values()))} "
          f"tasks, longest {max(max(v) for v in trials.values()):.2f}), parent {parent:.2f} "
          f"(1-worker run)")
    p1, p2 = (_replay(preload, cal, trials, w) + parent for w in (1, 2))
    print(f"idle-machine projection (the schedule replayed with these CPU times): 1 worker "
          f"{p1:.2f} s, 2 workers {p2:.2f} s -> {p1 / p2:.2f}x (target >= 1.8); tasks "
          f"{tasks:.2f} s of CPU")


if __name__ == "__main__":
    main()
