"""Batch throughput: 2 workers vs 1 on the same SYNTHETIC dataset, and an unchanged re-run.

Targets: speed-up(2 vs 1 worker) >= 1.8; re-run of an unchanged dataset < 10 % of the
first run.  Wall times include starting the worker pool (not the forkserver, which a
process starts once).  The numba IK kernels are compiled (and cached on disk) by a
warm-up run first, so no timed run pays that.  Runs are interleaved and the best of
``--repeat`` is reported, because the machine may be shared.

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

        times: dict[str, list[float]] = {"1": [], "2": [], "re": []}
        for i in range(args.repeat):  # interleaved, best of N: the machine may be shared
            r1, t1 = _timed(run_batch, tmp / "data", tmp / f"out1_{i}", jobs=1, progress=False)
            r2, t2 = _timed(run_batch, tmp / "data", tmp / f"out2_{i}", jobs=2, progress=False)
            r3, t3 = _timed(run_batch, tmp / "data", tmp / f"out2_{i}", jobs=2, progress=False)
            assert r1.ok and r2.ok and r3.ok, (r1.failures, r2.failures)
            assert r3.skipped == len(ds.trials), r3
            for k, v in (("1", t1), ("2", t2), ("re", t3)):
                times[k].append(v)
        same = all(filecmp.cmp(tmp / "out1_0" / "trials" / f"{t.trial}.csv",
                               tmp / "out2_0" / "trials" / f"{t.trial}.csv", shallow=False)
                   for t in ds.trials)
        t1, t2, t3 = (min(times[k]) for k in ("1", "2", "re"))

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


if __name__ == "__main__":
    main()
