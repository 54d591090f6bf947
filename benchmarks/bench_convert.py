"""End-to-end ``mocap2joints convert`` benchmark: speed and peak memory.

* speed: a 96,000-frame TRC (200 s at 480 Hz, 19 markers, 0.5 mm noise, the palm moving
  through the lab) converted by the real command in a fresh process; frames/s from the
  wall time of the whole command (reading, gaps, palm, filter, IK, writing) and the
  per-step breakdown from the JSON summary.  Target: >= 10,000 frames/s.
* memory: a 1-hour 480 Hz trial (1,728,000 frames, TRC: C3D holds at most 65,535
  frames) converted in a fresh process;
  peak resident memory (ru_maxrss of the child) against the size of the trial's marker
  array in float64 (T x 19 x 3 x 8 bytes).  Target: peak <= 3x that array.  The
  baseline of an interpreter that imported everything (measured on a tiny trial) is
  printed too.

The numba kernel is compiled (and cached) by a warm-up conversion first, so the timed
runs measure the steady state.  Run: ``python benchmarks/bench_convert.py [--skip-memory]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RATE = 480.0


def machine() -> str:
    import numba
    from _machine import cpu_model

    cpu = cpu_model()

    return (f"{platform.platform()}, {cpu}, {os.cpu_count()} cores, Python "
            f"{platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}")


def motion(n_frames: int, seed: int = 0):
    """Capture-frame markers (T, 19, 3) [m]: a 60 s smooth motion, tiled, plus fresh noise."""
    from scipy.spatial.transform import Rotation

    from mocap2joints.kinematics.model import load_model
    from mocap2joints.trajectories import MarkerTrajectories

    model = load_model()
    rng = np.random.default_rng(seed)
    base_n = int(min(n_frames, 60 * RATE))
    t = np.arange(base_n) / RATE
    lo, hi = model.lower, model.upper
    mid, amp = 0.5 * (lo + hi), 0.35 * (hi - lo)
    freq = rng.uniform(0.1, 0.6, model.n_dof)
    phase = rng.uniform(0, 2 * np.pi, model.n_dof)
    Q = mid + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    P_H = model.marker_positions_many(Q)  # (base_n, M, 3)
    rot = Rotation.from_rotvec(np.deg2rad(15) * np.sin(2 * np.pi * 0.05 * t)[:, None]
                               * np.array([0.3, 0.5, 0.8]))
    trans = np.stack([0.3 + 0.1 * np.sin(2 * np.pi * 0.03 * t), 0.05 * np.cos(2 * np.pi * 0.04 * t),
                      1.0 + 0.02 * t / t[-1]], axis=1)
    P = np.einsum("tij,tmj->tmi", rot.as_matrix(), P_H) + trans[:, None]
    reps = -(-n_frames // base_n)
    X = np.tile(P, (reps, 1, 1))[:n_frames]
    X += rng.normal(0.0, 0.5e-3, X.shape)
    # a few short occlusions on finger markers
    for _ in range(max(1, n_frames // 20000)):
        k = rng.integers(3, model.n_markers)
        s = rng.integers(0, n_frames - 20)
        X[s:s + rng.integers(3, 15), k] = np.nan
    return MarkerTrajectories(X, model.markerset.labels, RATE)


def run_convert(trial: Path, out: Path) -> tuple[float, int, dict]:
    """Wall time [s], child peak RSS [bytes], JSON summary of one ``convert`` process."""
    # VmHWM (peak resident set of this process) starts afresh at exec, unlike ru_maxrss,
    # which Linux carries over from the parent.
    cmd = [sys.executable, "-c",
           "import sys; from mocap2joints.cli import main; rc = main(sys.argv[1:]); "
           "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]; "
           "print('MAXRSS', hwm.split()[1]); sys.exit(rc)",
           "convert", str(trial), "-o", str(out), "--no-plots"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"convert failed: {proc.stderr.strip()}")
    rss = next(int(line.split()[1]) for line in proc.stdout.splitlines()
               if line.startswith("MAXRSS")) * 1024
    summary = json.loads(out.with_suffix(".summary.json").read_text())
    return wall, rss, summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=96_000)
    ap.add_argument("--memory-frames", type=int, default=int(3600 * RATE))
    ap.add_argument("--skip-memory", action="store_true")
    args = ap.parse_args()
    from mocap2joints.io import write_markers

    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tiny = tmp / "tiny.trc"
        write_markers(tiny, motion(2000, seed=1))
        _, base_rss, _ = run_convert(tiny, tmp / "tiny.csv")  # warm-up: JIT compile + cache
        _, base_rss, _ = run_convert(tiny, tmp / "tiny.csv")
        print(f"baseline process (tiny trial, everything imported): peak RSS {base_rss / 2**20:.0f} MiB")

        trc = tmp / "trial.trc"
        write_markers(trc, motion(args.frames))
        wall, rss, s = run_convert(trc, tmp / "trial.csv")
        steps = ", ".join(f"{k} {v:.2f} s" for k, v in s["timing_s"].items())
        print(f"speed: {args.frames} frames TRC ({trc.stat().st_size / 2**20:.0f} MiB) -> CSV: "
              f"wall {wall:.2f} s = {args.frames / wall:,.0f} frames/s end to end "
              f"(process start and imports included); in-library steps: {steps}; "
              f"converged {s['converged_pct']:.2f} %  [target >= 10,000 frames/s]")
        w2, _, _ = run_convert(trc, tmp / "trial.parquet")
        print(f"       same trial -> Parquet: wall {w2:.2f} s = {args.frames / w2:,.0f} frames/s")

        if not args.skip_memory:
            n = args.memory_frames
            trial = tmp / "hour.trc"  # C3D holds at most 65535 frames
            traj = motion(n, seed=2)
            array_bytes = n * traj.n_markers * 3 * 8
            write_markers(trial, traj)
            del traj
            wall, rss, s = run_convert(trial, tmp / "hour.parquet")
            print(f"memory: {n} frames ({n / RATE / 3600:.2f} h at {RATE:g} Hz), marker array "
                  f"{array_bytes / 2**20:.0f} MiB (float64); peak RSS {rss / 2**20:.0f} MiB = "
                  f"{rss / array_bytes:.2f}x the array ({(rss - base_rss) / array_bytes:.2f}x above "
                  f"the {base_rss / 2**20:.0f} MiB baseline); wall {wall:.1f} s "
                  f"({n / wall:,.0f} frames/s)  [target <= 3x]")
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"(benchmark driver peak RSS {r / 1024:.0f} MiB, not part of the measurement)")


if __name__ == "__main__":
    main()
