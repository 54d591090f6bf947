"""IK throughput on one core: the numba kernel vs a per-frame scipy + Pinocchio baseline.

Data: the bundled 15-DoF hand with 19 markers, a smooth synthetic motion (sums of
sinusoids inside the joint limits, 480 Hz) with 0.5 mm isotropic marker noise.

* kernel:   ``solve_ik`` (warm start from the previous frame, default IKConfig), timed
            after the JIT warm-up; the compile time is reported separately (a fresh
            numba cache directory is used unless ``--use-cache``).
* per-chain vs whole tree: ``solve_ik`` (fixed palm: each finger its own LM) against
            the whole-tree LM (``_solve_ik_whole``) on the same frames, noise-free and
            at 0.5 mm, interleaved repetitions, median CPU time (time.process_time);
            the largest angle difference between the two is printed (target <= 1e-6
            rad), and the load average, since a shared machine depresses absolute
            figures (the ratios, measured side by side, hold up better).
* baseline: ``scipy.optimize.least_squares`` per frame (TRF with bounds, 2-point
            finite-difference Jacobian, default tolerances, warm start) on a Python
            residual built from ``HandModel.marker_positions`` (Pinocchio FK).  Only
            ``--baseline-frames`` frames are timed; frames/s is extrapolated from them.

Usage::

    PYTHONPATH=src python benchmarks/bench_ik.py [--frames 20000] [--baseline-frames 300]
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from _machine import cpu_model  # noqa: E402


def smooth_motion(model, T, rng, rate=480.0):
    import numpy as np

    t = np.arange(T) / rate
    Q = np.zeros((T, model.n_dof))
    for _ in range(3):  # three sinusoids per DoF, 0.2 - 2 Hz
        f = rng.uniform(0.2, 2.0, model.n_dof)
        ph = rng.uniform(0, 2 * np.pi, model.n_dof)
        Q += np.sin(2 * np.pi * f * t[:, None] + ph) / 3
    return model.lower + (model.upper - model.lower) * (0.5 + 0.45 * Q)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--baseline-frames", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5, help="kernel timing: best of N runs")
    ap.add_argument("--use-cache", action="store_true",
                    help="keep numba's on-disk cache (compile time then = cache load)")
    args = ap.parse_args(argv)
    if not args.use_cache:
        os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="m2j_numba_")

    import numba
    import numpy as np
    import scipy
    from scipy.optimize import least_squares

    from mocap2joints.config import IKConfig
    from mocap2joints.ik.solver import _solve_ik_whole, solve_ik
    from mocap2joints.kinematics.model import load_model

    hand = load_model()
    rng = np.random.default_rng(0)
    T = args.frames
    Q = smooth_motion(hand, T, rng)
    X = hand.marker_positions_many(Q) + rng.normal(0, 0.5e-3, (T, hand.n_markers, 3))
    cfg = IKConfig()

    # ---------------------------------------------------------------- kernel
    t0 = time.perf_counter()
    solve_ik(hand, X[:5], config=cfg, q0=Q[0])
    solve_ik(hand, X[:5], config=cfg, q0=Q[0], free_root=True)
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(args.repeats):
        res = solve_ik(hand, X, config=cfg, q0=Q[0])
        best = min(best, res.elapsed_s)
    k_fps = T / best
    k_err = np.degrees(np.sqrt(np.mean((res.angles - Q) ** 2)))
    best_fr = np.inf
    for _ in range(max(1, args.repeats // 2)):
        res_fr = solve_ik(hand, X, config=cfg, q0=Q[0], free_root=True)
        best_fr = min(best_fr, res_fr.elapsed_s)

    # ------------------------------------------------ per-chain vs whole tree
    P = hand.marker_positions_many(Q)
    side = []
    for label, D, fr in (("fixed palm, noise-free", P, False), ("fixed palm, 0.5 mm", X, False),
                         ("joint palm, noise-free", P, True), ("joint palm, 0.5 mm", X, True)):
        ta, tb = [], []
        for _ in range(args.repeats):  # interleaved: both see the same machine load
            c0 = time.process_time()
            ra = solve_ik(hand, D, config=cfg, q0=Q[0], free_root=fr)
            ta.append(time.process_time() - c0)
            c0 = time.process_time()
            rb = _solve_ik_whole(hand, D, config=cfg, q0=Q[0], free_root=fr)
            tb.append(time.process_time() - c0)
        diff = float(np.nanmax(np.abs(ra.angles - rb.angles)))
        side.append((label, T / np.median(ta), T / np.median(tb), diff))

    # -------------------------------------------------------------- baseline
    nb = min(args.baseline_frames, T)
    lo, hi = hand.lower, hand.upper
    q = np.clip(Q[0], lo + 1e-9, hi - 1e-9)
    Qb = np.empty((nb, hand.n_dof))
    t0 = time.perf_counter()
    for i in range(nb):
        m = X[i]
        sol = least_squares(lambda x, m=m: (hand.marker_positions(x) - m).ravel(), q,
                            bounds=(lo, hi), method="trf")
        q = np.clip(sol.x, lo + 1e-9, hi - 1e-9)
        Qb[i] = sol.x
    b_s = time.perf_counter() - t0
    b_fps = nb / b_s
    b_err = np.degrees(np.sqrt(np.mean((Qb - Q[:nb]) ** 2)))
    k_err_nb = np.degrees(np.sqrt(np.mean((res.angles[:nb] - Q[:nb]) ** 2)))
    agree = np.degrees(np.abs(Qb - res.angles[:nb]).max())

    # ---------------------------------------------------------------- report
    print("IK benchmark: 15 DoF, 19 markers, smooth motion at 480 Hz, 0.5 mm noise, 1 core")
    print(f"  machine : {platform.platform()}; CPU {cpu_model()}; python "
          f"{sys.version.split()[0]}; numpy {np.__version__}; numba {numba.__version__}; "
          f"scipy {scipy.__version__}")
    print(f"  threads : NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']} "
          f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}")
    print(f"  JIT     : {compile_s:.1f} s ({'cache load' if args.use_cache else 'fresh compile'}"
          ", fixed and free root)")
    print(f"  {'solver':44s} {'frames':>7s} {'frames/s':>11s} {'ratio':>8s} {'RMS err':>8s}")
    label = f"numba kernel (warm start, best of {args.repeats})"
    print(f"  {label:44s} {T:7d} "
          f"{k_fps:11,.0f} {k_fps / b_fps:8.0f}x {k_err:7.2f}d")
    print(f"  {'numba kernel, free_root=True':44s} {T:7d} {T / best_fr:11,.0f} "
          f"{T / best_fr / b_fps:8.0f}x")
    print(f"  {'scipy least_squares + Pinocchio FK':44s} {nb:7d} {b_fps:11,.1f} {1:8.0f}x "
          f"{b_err:7.2f}d   (timed on {nb} frames, extrapolated)")
    print(f"  kernel iterations/frame {res.iterations.mean():.2f}, converged "
          f"{100 * res.converged.mean():.1f}%; on the baseline's {nb} frames kernel RMS err "
          f"{k_err_nb:.2f} deg, max |kernel - baseline| {agree:.3f} deg")
    print(f"  load average (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"on {os.cpu_count()} CPUs")
    print("  solve_ik (per-chain where the palm is fixed) vs the whole-tree LM, same frames, "
          f"median CPU time of {args.repeats} interleaved runs (incl. Python wrapper):")
    print(f"  {'case':26s} {'solve_ik':>11s} {'whole tree':>11s} {'ratio':>6s} "
          f"{'max |dq| [rad]':>15s}")
    for label, fa, fb, diff in side:
        print(f"  {label:26s} {fa:11,.0f} {fb:11,.0f} {fa / fb:5.2f}x {diff:15.1e}")
    fixed = {lab: fa for lab, fa, _, _ in side}
    print("  targets on one idle core: fixed palm >= 150,000 noise-free "
          f"({'met' if fixed['fixed palm, noise-free'] >= 1.5e5 else 'NOT met here'}), "
          f">= 100,000 at 0.5 mm ({'met' if fixed['fixed palm, 0.5 mm'] >= 1e5 else 'NOT met here'})"
          "; same optimum <= 1e-6 rad: "
          f"{'met' if max(d for *_, d in side) <= 1e-6 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
