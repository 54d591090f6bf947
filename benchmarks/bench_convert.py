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

Parallel: ``--jobs-frames N`` converts an N-frame trial (default: one hour at 480 Hz)
with ``--jobs 1`` and ``--jobs 2`` in interleaved rounds and prints the wall times,
their ratio (target >= 1.7x on 2 cores for a one-hour trial), the serial stages
(read, gaps) of each, and the load average before and after: the ratio only means
something on an idle machine.

``--palm-filter-frames N [N ...]``: the one-process path's ``palm_filter`` step (palm
registration, robust pass, filter; blocks of 20,000 frames) on trials of those lengths in
this process: CPU per 96k frames (must not grow with the length) and the number of IK
kernel signatures seen (1: no numba compile in the middle of a trial).

Side by side: ``--baseline-src DIR`` (e.g. another checkout's ``src``) runs the same
conversions with that code too, interleaved (``--repeats`` rounds, medians), and prints
ours / baseline ratios of the child's CPU time (user + sys) as well as wall times, the
start-up of a tiny trial, peak memory against the 96k-frame marker array, and the load
average: on a shared machine absolute figures are depressed, ratios much less.

Peak memory is the child's VmHWM (max resident set of the whole process: interpreter,
imports, kernel, data), printed as a multiple of the marker array and, minus the
same figure of a 200-frame convert to the same format (the import baseline), as what
the trial itself costs.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import platform
import resource
import shutil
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


def run_convert(trial: Path, out: Path, src: str | None = None,
                extra: tuple[str, ...] = ()) -> tuple[float, int, dict]:
    """Wall time [s], child peak RSS [bytes], JSON summary of one ``convert`` process.

    ``src``: run that source tree (PYTHONPATH; its numba cache in a temporary folder).
    The child's CPU time [s] is in the summary under ``"_cpu_s"``.
    """
    # VmHWM (peak resident set of this process) starts afresh at exec, unlike ru_maxrss,
    # which Linux carries over from the parent.
    cmd = [sys.executable, "-c",
           "import sys; from mocap2joints.cli import main; rc = main(sys.argv[1:]); "
           "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]; "
           "print('MAXRSS', hwm.split()[1]); sys.exit(rc)",
           "convert", str(trial), "-o", str(out), "--no-plots", *extra]
    for old in (out, out.with_suffix(".summary.json")):  # convert never overwrites
        old.unlink(missing_ok=True)
    env = dict(os.environ)
    # the tree's bytecode cached like the kernel (as after any install): without
    # PYTHONDONTWRITEBYTECODE, the warm-up run writes it; set, every start compiles
    # the package's sources (~0.05 s)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if src is not None:
        env["PYTHONPATH"] = src
        env["NUMBA_CACHE_DIR"] = _BASELINE_CACHE
    c0 = os.times()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    wall = time.perf_counter() - t0
    c1 = os.times()
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    if proc.returncode != 0:
        raise SystemExit(f"convert failed: {proc.stderr.strip()}")
    rss = next(int(line.split()[1]) for line in proc.stdout.splitlines()
               if line.startswith("MAXRSS")) * 1024
    summary = json.loads(out.with_suffix(".summary.json").read_text())
    summary["_cpu_s"] = cpu
    return wall, rss, summary


_BASELINE_CACHE = tempfile.mkdtemp(prefix="m2j_baseline_numba_")
atexit.register(shutil.rmtree, _BASELINE_CACHE, ignore_errors=True)


def side_by_side(args, tmp: Path) -> None:
    """Ours vs ``--baseline-src``, interleaved rounds, medians of CPU and wall time."""
    from mocap2joints.io import write_markers

    tiny = tmp / "tiny.trc"
    write_markers(tiny, motion(200, seed=1))
    trc = tmp / "trial.trc"
    traj = motion(args.frames)
    array_bytes = traj.positions.nbytes
    write_markers(trc, traj)
    del traj
    runs = {"ours": None, "baseline": args.baseline_src}
    for src in runs.values():  # warm-up: JIT compile + cache for both trees
        run_convert(tiny, tmp / "tiny.csv", src)
    cases = (("tiny", tiny, tmp / "t.csv"), ("tiny_pq", tiny, tmp / "t.parquet"),
             ("csv", trc, tmp / "a.csv"), ("parquet", trc, tmp / "a.parquet"))
    rec: dict = {(who, case): [] for who in runs for case, _, _ in cases}
    rss: dict = {}
    for _ in range(args.repeats):
        for who, src in runs.items():
            for case, trial, out in cases:
                wall, peak, s = run_convert(trial, out, src)
                rec[who, case].append((wall, s["_cpu_s"]))
                rss[who, case] = max(rss.get((who, case), 0), peak)
    med = {k: (float(np.median([w for w, _ in v])), float(np.median([c for _, c in v])))
           for k, v in rec.items()}
    la = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"side by side ({args.repeats} interleaved rounds, medians; load average {la} on "
          f"{os.cpu_count()} CPUs); baseline = {args.baseline_src}")
    print(f"  {'case':34s} {'ours wall':>9s} {'ours CPU':>9s} {'base wall':>9s} "
          f"{'base CPU':>9s} {'CPU ratio':>9s} {'ours frames/s (CPU)':>20s}")
    for case, label, n in (("tiny", "convert, 200-frame trial (start-up)", 0),
                           ("tiny_pq", "  the same -> Parquet", 0),
                           ("csv", f"convert {args.frames} frames -> CSV", args.frames),
                           ("parquet", f"convert {args.frames} frames -> Parquet", args.frames)):
        (ow, oc), (bw, bc) = med["ours", case], med["baseline", case]
        fps = f"{n / oc:,.0f}" if n else "-"
        print(f"  {label:34s} {ow:8.2f}s {oc:8.2f}s {bw:8.2f}s {bc:8.2f}s {bc / oc:8.2f}x "
              f"{fps:>20s}")
    # Peak memory = max resident set (VmHWM) of the whole convert process; the import
    # baseline = the same of a 200-frame convert to the same format (interpreter, every
    # module imported, the IK kernel loaded); the trial's own memory is the difference.
    mib = 2 ** 20
    print(f"  peak memory (max RSS of the whole process) vs the {array_bytes / mib:.1f} MiB "
          f"float64 marker array of {args.frames} frames; import baseline = max RSS of the "
          "200-frame convert to the same format:")
    ratio = {}
    for case, base in (("csv", "tiny"), ("parquet", "tiny_pq")):
        for who in runs:
            peak, b = rss[who, case], rss[who, base]
            ratio[who, case] = (peak / array_bytes, (peak - b) / array_bytes)
            print(f"    {case:8s} {who:8s}: peak {peak / mib:5.0f} MiB = "
                  f"{peak / array_bytes:4.1f}x; baseline {b / mib:4.0f} MiB; "
                  f"peak - baseline {(peak - b) / mib:4.0f} MiB = {(peak - b) / array_bytes:.2f}x")
    (_, oc_csv), (_, oc_pq), (ow_tiny, oc_tiny) = (med["ours", "csv"], med["ours", "parquet"],
                                                   med["ours", "tiny"])
    print(f"  targets: Parquet >= 30,000 frames/s ({args.frames / oc_pq:,.0f} CPU), CSV >= 25,000 "
          f"({args.frames / oc_csv:,.0f} CPU), tiny trial <= 1 s ({oc_tiny:.2f} s CPU, "
          f"{ow_tiny:.2f} s wall), peak <= 4x (Parquet {ratio['ours', 'parquet'][0]:.1f}x whole "
          f"process, {ratio['ours', 'parquet'][1]:.2f}x above the baseline; CSV "
          f"{ratio['ours', 'csv'][0]:.1f}x / {ratio['ours', 'csv'][1]:.2f}x)")


def jobs_side_by_side(args, tmp: Path) -> None:
    """``--jobs 1`` vs ``--jobs 2`` on one trial, interleaved rounds, wall medians."""
    from mocap2joints.io import write_markers

    n = args.jobs_frames
    tiny = tmp / "tiny.trc"
    write_markers(tiny, motion(200, seed=1))
    run_convert(tiny, tmp / "tiny.csv")  # warm-up: JIT compile + cache
    trc = tmp / "jobs.trc"
    write_markers(trc, motion(n, seed=3))
    la0 = os.getloadavg()
    rec: dict[int, list] = {1: [], 2: []}
    for _ in range(args.repeats):
        for jobs in (1, 2):
            wall, _, s = run_convert(trc, tmp / f"jobs{jobs}.{args.jobs_format}", None,
                                     ("--jobs", str(jobs)))
            rec[jobs].append((wall, s))
    la1 = os.getloadavg()
    med = {j: float(np.median([w for w, _ in v])) for j, v in rec.items()}
    print(f"convert --jobs 2 vs --jobs 1: {n} frames ({n / RATE / 60:.1f} min at {RATE:g} Hz) "
          f"-> {args.jobs_format}, {args.repeats} interleaved round(s), wall medians; load "
          f"average {', '.join(f'{x:.1f}' for x in la0)} before, "
          f"{', '.join(f'{x:.1f}' for x in la1)} after, on {os.cpu_count()} CPUs")
    for j in (1, 2):
        s = rec[j][-1][1]
        steps = ", ".join(f"{k} {v:.1f}" for k, v in s["timing_s"].items())
        runs = ", ".join(f"{w:.1f}" for w, _ in rec[j])
        par = s.get("parallel") or {}
        extra = (f"; {par['blocks']} blocks of {par['block_frames']}, seams re-solved "
                 f"{len(par['blocks_solved_again'])}" if par.get("blocks", 1) > 1 else "")
        print(f"  --jobs {j}: wall {med[j]:7.2f} s ({n / med[j]:8,.0f} frames/s)  runs [{runs}] s;"
              f" steps [s]: {steps}{extra}")
    print(f"  ratio --jobs 2 / --jobs 1 (wall): {med[1] / med[2]:.2f}x  [target >= 1.7x on 2 idle "
          f"cores, one-hour trial]")
    # CPU time is what a shared machine does not distort: with sched_autogroup every session
    # gets an equal share of the cores however many processes it runs, so on a busy machine
    # the wall ratio says little.  --jobs 1 CPU is the whole process; --jobs 2's parent CPU
    # excludes the workers (children of the forkserver), whose CPU the summary reports.
    c1 = float(np.median([s["_cpu_s"] for _, s in rec[1]]))
    par = [s for _, s in rec[2]]
    parent = float(np.median([s["_cpu_s"] for s in par]))
    workers = [float(np.median(w)) for w in zip(*[s["parallel"]["worker_cpu_s"] for s in par],
                                                  strict=True)]
    crit = parent + max(workers)
    auto = Path("/proc/sys/kernel/sched_autogroup_enabled")
    ag = auto.read_text().strip() if auto.exists() else "n/a"
    print(f"  CPU [s] (medians): --jobs 1 {c1:.1f}; --jobs 2 parent {parent:.1f} + workers "
          f"[{', '.join(f'{w:.1f}' for w in workers)}] (sum {parent + sum(workers):.1f}); "
          f"no overlap at all (parent + busiest worker) {crit:.1f} -> {c1 / crit:.2f}x "
          f"(sched_autogroup_enabled={ag})")
    # Idle-core projection of --jobs 2's wall time from CPU times, phase by phase: the
    # parent's read (its parse threads on both cores: at best half its CPU, at least its
    # main thread's), the blocks (the workers and the parent's dispatching share the two
    # cores, at least the busiest worker), and the rest of the parent (start-up, labels,
    # reports, assembly, writing), serial.
    pc = {k: float(np.median([s["parallel"]["parent_cpu_s"][k] for s in par]))
          for k in ("read", "read_main_thread", "blocks")}
    read_w = max(pc["read_main_thread"], pc["read"] / 2)
    blocks_w = max(max(workers), (sum(workers) + pc["blocks"]) / 2)
    serial = parent - pc["read"] - pc["blocks"]
    proj = serial + read_w + blocks_w
    print(f"  idle 2-core projection of --jobs 2: serial parent {serial:.1f} + read "
          f"{read_w:.1f} (CPU {pc['read']:.1f}, main thread {pc['read_main_thread']:.1f}) + "
          f"blocks {blocks_w:.1f} (workers {sum(workers):.1f} + parent {pc['blocks']:.1f} on 2 "
          f"cores, busiest worker {max(workers):.1f}) = {proj:.1f} s wall -> {c1 / proj:.2f}x "
          f"over --jobs 1's {c1:.1f} s CPU  [target >= 1.7x]")
    # Under load the CPU time of the same work varies from run to run (steal time, caches):
    # the --jobs 2 run's own work, less what only the parallel run does (dispatching, the
    # overlap frames solved twice), measured in the same process tree, is the sequential
    # work at the same inflation as the projection.
    info = par[0]["parallel"]  # B blocks: B - 1 overlaps, solved twice by the workers
    twice = (info["blocks"] - 1) * info["overlap_frames"]
    own = parent + sum(workers) - pc["blocks"] - sum(workers) * twice / (n + twice)
    print(f"  same projection over the --jobs 2 run's own sequential work ({own:.1f} s CPU: "
          f"parent + workers - dispatching - overlap solved twice): {own / proj:.2f}x")


def palm_filter_scaling(sizes: list[int]) -> None:
    """CPU of the one-process path's ``palm_filter`` step per 96k frames, at several lengths.

    The step (palm registration, the robust pass's detection solve, refilling, filter)
    runs on blocks of ``pipeline.CHUNK_FRAMES`` frames, so its cost per frame must not
    grow with the recording; the IK kernel's argument signatures are counted too (each
    new one is a numba compile, which used to land in the middle of a long trial).
    """
    import numba

    import mocap2joints.ik.solver as solver
    from mocap2joints.blocks import BlockFlags
    from mocap2joints.calibration.subject import Subject
    from mocap2joints.config import Settings
    from mocap2joints.kinematics.model import load_model
    from mocap2joints.pipeline import CHUNK_FRAMES, _block_margin, _solve_sequential
    from mocap2joints.preprocess.recording import clean_recording

    sigs: set = set()
    announce = solver._announce_compile

    def spy(args):
        sigs.add(tuple(numba.typeof(a) for a in args))
        announce(args)

    solver._announce_compile = spy
    model = load_model()
    sub, settings = Subject.from_model(model), Settings()
    print(f"palm_filter step of the one-process path (blocks of {CHUNK_FRAMES} frames), "
          f"load average before {os.getloadavg()[0]:.1f}:")
    for n in [2000, *sizes]:  # 2000: kernel load, not reported
        markers, rec = clean_recording(motion(n, seed=n), sub, settings, owned=True)
        flags = BlockFlags.empty(n, markers.n_markers, with_valid=False)
        c0 = time.process_time()
        _, _, steps = _solve_sequential(markers, model, settings, flags, CHUNK_FRAMES,
                                        _block_margin(settings, rec.rate), own=False)
        cpu = time.process_time() - c0
        if n != 2000:
            share = steps["palm_filter"] / (steps["palm_filter"] + steps["ik"])
            print(f"  {n:>9,} frames: palm_filter wall {steps['palm_filter']:.2f} s, IK wall "
                  f"{steps['ik']:.2f} s; CPU of both {cpu:.2f} s, palm_filter's share of it "
                  f"{share * cpu / n * 96_000:.2f} s per 96k frames; kernel signatures so far "
                  f"{len(sigs)}")
        del markers
    print(f"  load average after {os.getloadavg()[0]:.1f}  [per-frame cost ~constant; "
          "1 kernel signature]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=96_000)
    ap.add_argument("--memory-frames", type=int, default=int(3600 * RATE))
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--baseline-src", help="source tree to compare with, side by side")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--jobs-frames", type=int, default=None, nargs="?", const=int(3600 * RATE),
                    help="compare --jobs 2 with --jobs 1 on a trial of this many frames "
                    "(default one hour at 480 Hz)")
    ap.add_argument("--jobs-format", choices=("parquet", "csv"), default="parquet")
    ap.add_argument("--palm-filter-frames", type=int, nargs="+", default=None,
                    help="in this process: the one-process path's palm_filter step on "
                    "synthetic trials of these lengths (CPU per 96k frames; e.g. 96000 "
                    "300000 1000000)")
    args = ap.parse_args()
    if args.baseline_src and not (Path(args.baseline_src) / "mocap2joints").is_dir():
        ap.error(f"--baseline-src {args.baseline_src}: no mocap2joints package in it; pass "
                 "the tree's src folder (git archive COMMIT | tar -x -C DIR; then DIR/src)")
    from mocap2joints.io import write_markers

    print(f"machine: {machine()}")
    if args.palm_filter_frames:
        palm_filter_scaling(args.palm_filter_frames)
        return
    if args.jobs_frames:
        with tempfile.TemporaryDirectory() as tmp:
            jobs_side_by_side(args, Path(tmp))
        return
    if args.baseline_src:
        with tempfile.TemporaryDirectory() as tmp:
            side_by_side(args, Path(tmp))
        return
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
