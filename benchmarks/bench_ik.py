"""IK throughput on one core: the numba kernel vs a previous implementation and a scipy baseline.

Data: the bundled 15-DoF hand with 19 markers, a smooth synthetic motion (sums of
sinusoids inside the joint limits, 480 Hz), noise-free and with 0.5 mm isotropic marker
noise.

* side by side (``--baseline-src DIR``, e.g. the ``src`` of an export of ``main``): two
            worker processes, one importing this tree, one ``DIR``, solve the same
            frames with ``solve_ik`` (fixed palm and joint palm, noise-free and 0.5 mm),
            interleaved (``--repeats`` rounds, the order of the two alternating),
            medians of the CPU time of each call (time.process_time, Python wrapper
            included); ratios ours / baseline, the largest angle difference between
            the two (same optimum: <= 1e-6 rad), and the accuracy of each on an
            independent reference hand: markers from the NumPy FK of the bundled hand
            parameters (:func:`mocap2joints.synth.hands.forward_markers`, not the
            kernel's FK), moved through the lab by a moving palm pose, 0.5 mm noise on
            every marker, Kabsch palm registration, then the fixed palm and the joint
            palm (joint RMS error against the truth [deg]).
* per-chain / arrowhead vs whole tree: ``solve_ik`` against the whole-tree LM
            (``_solve_ik_whole``) of this tree on the same frames, interleaved, medians;
            the largest angle difference (target <= 1e-6 rad).
* fixed palm, where the time goes: the compiled per-chain loop (``chain_frames``) alone
            vs ``solve_ik`` on the same frames (the difference is the Python wrapper:
            packing the block, the per-frame statistics), with the LM trials per frame.
* scipy:    ``scipy.optimize.least_squares`` per frame (TRF with bounds, 2-point
            finite-difference Jacobian, warm start) on a Python residual built from
            ``HandModel.marker_positions`` (Pinocchio FK); only ``--scipy-frames``
            frames are timed and frames/s extrapolated (0: skipped).

The machine, the thread settings and the load average are printed: on a shared
machine absolute figures are depressed, ratios measured side by side much less.

Usage::

    git archive main | tar -x -C /tmp/main_src    # the previous implementation
    PYTHONPATH=src python benchmarks/bench_ik.py --baseline-src /tmp/main_src/src
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from _machine import cpu_model  # noqa: E402

CASES = (("fixed palm, noise-free", False, False), ("fixed palm, 0.5 mm", True, False),
         ("joint palm, noise-free", False, True), ("joint palm, 0.5 mm", True, True))
NOISE_M = 0.5e-3


def smooth_motion(model, T, rng, rate=480.0):
    import numpy as np

    t = np.arange(T) / rate
    Q = np.zeros((T, model.n_dof))
    for _ in range(3):  # three sinusoids per DoF, 0.2 - 2 Hz
        f = rng.uniform(0.2, 2.0, model.n_dof)
        ph = rng.uniform(0, 2 * np.pi, model.n_dof)
        Q += np.sin(2 * np.pi * f * t[:, None] + ph) / 3
    return model.lower + (model.upper - model.lower) * (0.5 + 0.45 * Q)


def data(T):
    """Model, true angles, noise-free and noisy palm-frame markers (seeded)."""
    import numpy as np

    from mocap2joints.kinematics.model import load_model

    hand = load_model()
    rng = np.random.default_rng(0)
    Q = smooth_motion(hand, T, rng)
    P = hand.marker_positions_many(Q)
    X = P + rng.normal(0, NOISE_M, P.shape)
    return hand, Q, P, X


def reference_hand_markers(hand, T, rate=480.0):
    """Truth (T, n_dof) and Kabsch-registered markers of the independent reference hand."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from mocap2joints.kinematics.handparams import load_hand_params
    from mocap2joints.preprocess.frames import register_palm
    from mocap2joints.synth.hands import forward_markers
    from mocap2joints.trajectories import MarkerTrajectories

    rng = np.random.default_rng(1)
    Q = smooth_motion(hand, T, rng, rate)
    P = forward_markers(load_hand_params(), hand.markerset, Q, tuple(hand.dof_names))
    t = np.arange(T) / rate
    R = Rotation.from_rotvec(np.deg2rad(40) * np.sin(2 * np.pi * 0.1 * t)[:, None]
                             * np.array([0.3, 0.5, 0.8])).as_matrix()
    trans = np.stack([0.3 + 0.1 * np.sin(2 * np.pi * 0.07 * t),
                      0.05 * np.cos(2 * np.pi * 0.05 * t), 1.0 + 0.0 * t], axis=1)
    X = np.einsum("tij,tmj->tmi", R, P) + trans[:, None] + rng.normal(0, NOISE_M, P.shape)
    pidx = hand.markerset.palm_indices
    reg = register_palm(MarkerTrajectories(X, hand.marker_names, rate), hand.markerset.palm,
                        hand.markerset.offsets[pidx])
    return Q, reg.markers.positions


def worker(T: int, out_dir: str) -> int:
    """Serve timing requests on stdin (one JSON line each) for the tree on ``sys.path``."""
    import numpy as np

    import mocap2joints
    from mocap2joints.ik.solver import solve_ik

    hand, Q, P, X = data(T)
    solve_ik(hand, X[:5], q0=Q[0])
    solve_ik(hand, X[:5], q0=Q[0], free_root=True)
    print(json.dumps({"ready": str(Path(mocap2joints.__file__).parent)}), flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        if req["cmd"] == "quit":
            break
        if req["cmd"] == "solve":
            _, noisy, fr = CASES[req["case"]]
            c0 = time.process_time()
            res = solve_ik(hand, X if noisy else P, q0=Q[0], free_root=fr)
            cpu = time.process_time() - c0
            np.save(Path(out_dir) / f"angles{req['case']}.npy", res.angles)
            print(json.dumps({"cpu": cpu, "iters": float(res.iterations.mean()),
                              "conv": float(res.converged.mean())}), flush=True)
        elif req["cmd"] == "accuracy":
            Qr, Xr = reference_hand_markers(hand, req["frames"])
            rms = {}
            for name, fr in (("fixed", False), ("joint", True)):
                res = solve_ik(hand, Xr, q0=Qr[0], free_root=fr)
                rms[name] = float(np.degrees(np.sqrt(np.nanmean((res.angles - Qr) ** 2))))
            print(json.dumps(rms), flush=True)
    return 0


class Worker:
    """A worker process importing the tree ``src`` (None: this one)."""

    def __init__(self, src: str | None, T: int, use_cache: bool):
        self.dir = tempfile.mkdtemp(prefix="m2j_bench_ik_")
        env = dict(os.environ)
        here = str(Path(__file__).resolve().parents[1] / "src")
        env["PYTHONPATH"] = src or here
        if not use_cache:
            env["NUMBA_CACHE_DIR"] = os.path.join(self.dir, "numba")
        self.p = subprocess.Popen([sys.executable, __file__, "--worker", "--frames", str(T),
                                   "--out", self.dir], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True, env=env)
        self.where = self.ask(None)["ready"]

    def ask(self, req):
        assert self.p.stdin is not None and self.p.stdout is not None
        if req is not None:
            self.p.stdin.write(json.dumps(req) + "\n")
            self.p.stdin.flush()
        line = self.p.stdout.readline()
        if not line:
            raise SystemExit(f"bench worker ({self.where if hasattr(self, 'where') else '?'}) "
                             "died")
        return json.loads(line)

    def angles(self, case):
        import numpy as np

        return np.load(Path(self.dir) / f"angles{case}.npy")

    def close(self):
        try:
            self.ask({"cmd": "quit"})
        except (SystemExit, json.JSONDecodeError, BrokenPipeError):
            pass
        self.p.wait(timeout=30)
        shutil.rmtree(self.dir, ignore_errors=True)


def side_by_side(args):
    """Ours vs ``--baseline-src``: interleaved rounds in two workers, medians."""
    import numpy as np

    T = args.frames
    ours = Worker(None, T, args.use_cache)
    base = Worker(args.baseline_src, T, args.use_cache)
    try:
        rec = {(who, c): [] for who in ("ours", "base") for c in range(len(CASES))}
        info = {}
        for r in range(args.repeats):
            for c in range(len(CASES)):
                pair = (("ours", ours), ("base", base))
                for who, wk in pair if r % 2 == 0 else pair[::-1]:
                    ans = wk.ask({"cmd": "solve", "case": c})
                    rec[who, c].append(ans["cpu"])
                    info[who, c] = ans
        diffs = [float(np.nanmax(np.abs(ours.angles(c) - base.angles(c))))
                 for c in range(len(CASES))]
        acc = {who: wk.ask({"cmd": "accuracy", "frames": args.accuracy_frames})
               for who, wk in (("ours", ours), ("base", base))}
    finally:
        ours.close()
        base.close()
    print(f"side by side: ours ({ours.where}) vs baseline ({base.where}); {T} frames per call, "
          f"median CPU time of {args.repeats} interleaved rounds (solve_ik, wrapper included)")
    print(f"  {'case':24s} {'ratio':>6s} {'ours fr/s':>10s} {'base fr/s':>10s} "
          f"{'ours it/fr':>10s} {'base it/fr':>10s} {'max |dq| [rad]':>15s}")
    ratio = {}
    for c, (label, _, _) in enumerate(CASES):
        fo, fb = T / np.median(rec["ours", c]), T / np.median(rec["base", c])
        ratio[label] = fo / fb
        print(f"  {label:24s} {fo / fb:5.2f}x {fo:10,.0f} {fb:10,.0f} "
              f"{info['ours', c]['iters']:10.2f} {info['base', c]['iters']:10.2f} "
              f"{diffs[c]:15.1e}")
    print(f"  accuracy, independent reference hand ({args.accuracy_frames} frames, Kabsch palm, "
          f"0.5 mm on every marker), joint RMS error: ours joint palm {acc['ours']['joint']:.3f}"
          f" deg, fixed palm {acc['ours']['fixed']:.3f} deg; baseline joint palm "
          f"{acc['base']['joint']:.3f} deg, fixed palm {acc['base']['fixed']:.3f} deg")
    jp = min(ratio["joint palm, noise-free"], ratio["joint palm, 0.5 mm"])
    f0 = T / np.median(rec["ours", 0])
    f1 = T / np.median(rec["ours", 1])
    print(f"  target: fixed palm >= 150k / >= 100k frames/s noise-free / 0.5 mm "
          f"({'met' if f0 >= 150e3 and f1 >= 100e3 else 'NOT met'}: {f0:,.0f} / {f1:,.0f} at "
          f"load {os.getloadavg()[0]:.1f})")
    print(f"  target: joint palm >= 2x the baseline ({'met' if jp >= 2.0 else 'NOT met'}: "
          f"{jp:.2f}x); same optimum <= 1e-6 rad "
          f"({'met' if max(diffs) <= 1e-6 else 'NOT met'}: {max(diffs):.1e})")


def oracle(args, hand, Q, P, X):
    """solve_ik vs this tree's whole-tree LM (the reference of the split solvers)."""
    import numpy as np

    from mocap2joints.ik.solver import _solve_ik_whole, solve_ik

    T = args.frames
    print("  solve_ik (per-chain with a fixed palm, arrowhead with the joint palm) vs this tree's "
          f"whole-tree LM, median CPU time of {args.repeats} interleaved runs:")
    print(f"  {'case':24s} {'solve_ik':>11s} {'whole tree':>11s} {'ratio':>6s} "
          f"{'max |dq| [rad]':>15s}")
    worst = 0.0
    for label, noisy, fr in CASES:
        D = X if noisy else P
        ta, tb = [], []
        for _ in range(args.repeats):  # interleaved: both see the same machine load
            c0 = time.process_time()
            ra = solve_ik(hand, D, q0=Q[0], free_root=fr)
            ta.append(time.process_time() - c0)
            c0 = time.process_time()
            rb = _solve_ik_whole(hand, D, q0=Q[0], free_root=fr)
            tb.append(time.process_time() - c0)
        diff = float(np.nanmax(np.abs(ra.angles - rb.angles)))
        worst = max(worst, diff)
        fa, fb = T / np.median(ta), T / np.median(tb)
        print(f"  {label:24s} {fa:11,.0f} {fb:11,.0f} {fa / fb:5.2f}x {diff:15.1e}")
    print(f"  same optimum as the whole tree <= 1e-6 rad: {'met' if worst <= 1e-6 else 'NOT met'}")
    wrapper_split(args, hand, Q, P, X)


def wrapper_split(args, hand, Q, P, X):
    """Fixed palm: the compiled per-chain loop alone vs ``solve_ik`` (its Python wrapper)."""
    import numpy as np

    from mocap2joints.config import IKConfig
    from mocap2joints.ik import _kernel as K
    from mocap2joints.ik._chain import chain_frames
    from mocap2joints.ik.solver import _kernel_inputs, _packed, solve_ik

    T = args.frames
    pk = _packed(hand, False)
    c = IKConfig()
    cfg = K.KSettings(int(c.max_iter), float(c.tol_step), float(c.tol_cost), float(c.damping),
                      int(c.restarts), c.max_rms_mm * 1e-3, c.max_marker_mm * 1e-3)
    nj, M = pk.n_joints, hand.n_markers
    print("  fixed palm, where the time goes (median CPU time of "
          f"{args.repeats} interleaved runs): compiled per-chain loop (chain_frames) vs solve_ik")
    for label, D in (("noise-free", P), ("0.5 mm", X)):
        tk, ts = [], []
        for _ in range(args.repeats):
            Xz, W, valid, partial = _kernel_inputs(D, np.asarray(hand.markerset.weights, float))
            out = K.KOut(np.empty((T, nj)), np.empty((T, 3, 4)), np.full((T, M), np.nan),
                         np.zeros(T, np.int64), np.zeros(T, bool), np.zeros((T, nj), bool))
            c1 = time.process_time()
            done = chain_frames(0, K.KFrames(Xz, W, valid, partial), pk.to_joint(Q[0]),
                                pk.kernel_tree, pk.kernel_markers, cfg, pk.split, out)
            tk.append(time.process_time() - c1)
            c0 = time.process_time()
            res = solve_ik(hand, D, q0=Q[0])
            ts.append(time.process_time() - c0)
        fk, fs = T / np.median(tk), T / np.median(ts)
        print(f"  {label:12s} chain_frames {fk:9,.0f} frames/s ({done} of {T} frames settled, "
              f"{out.iters[:done].mean():.2f} LM trials per frame over the {len(pk.split.cj) - 1} chains); "
              f"solve_ik "
              f"{fs:9,.0f} frames/s; wrapper {1e6 * (1 / fs - 1 / fk):.2f} us/frame; angles "
              f"max |dq| {np.nanmax(np.abs(pk.to_dof(out.Q[:done]) - res.angles[:done])):.1e} rad")


def scipy_baseline(args, hand, Q, X):
    """Per-frame scipy least_squares + Pinocchio FK on the first frames."""
    import numpy as np
    from scipy.optimize import least_squares

    from mocap2joints.ik.solver import solve_ik

    nb = min(args.scipy_frames, args.frames)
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
    b_fps = nb / (time.perf_counter() - t0)
    res = solve_ik(hand, X[:nb], q0=Q[0])
    b_err = np.degrees(np.sqrt(np.mean((Qb - Q[:nb]) ** 2)))
    k_err = np.degrees(np.sqrt(np.mean((res.angles - Q[:nb]) ** 2)))
    print(f"  scipy least_squares + Pinocchio FK, fixed palm: {b_fps:,.1f} frames/s (timed on "
          f"{nb} frames), RMS err {b_err:.2f} deg (kernel {k_err:.2f} deg), max |kernel - scipy| "
          f"{np.degrees(np.abs(Qb - res.angles).max()):.3f} deg")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5, help="interleaved rounds (medians)")
    ap.add_argument("--baseline-src", help="source tree to compare with, side by side")
    ap.add_argument("--accuracy-frames", type=int, default=5000)
    ap.add_argument("--scipy-frames", type=int, default=300)
    ap.add_argument("--use-cache", action="store_true",
                    help="keep numba's on-disk cache (compile time then = cache load)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args.frames, args.out)
    if args.baseline_src and not (Path(args.baseline_src) / "mocap2joints").is_dir():
        ap.error(f"--baseline-src {args.baseline_src}: no mocap2joints package in it; pass "
                 "the tree's src folder (git archive COMMIT | tar -x -C DIR; then DIR/src)")
    if not args.use_cache:
        os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="m2j_numba_")

    import numba
    import numpy as np
    import scipy

    from mocap2joints.ik.solver import solve_ik

    print("IK benchmark: 15 DoF, 19 markers, smooth motion at 480 Hz, 1 core")
    print(f"  machine : {platform.platform()}; CPU {cpu_model()}; {os.cpu_count()} CPUs; python "
          f"{sys.version.split()[0]}; numpy {np.__version__}; numba {numba.__version__}; "
          f"scipy {scipy.__version__}")
    print(f"  threads : NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']} "
          f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}; load average (1, 5, 15 min) at "
          f"the start: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if args.baseline_src:
        side_by_side(args)
    hand, Q, P, X = data(args.frames)
    t0 = time.perf_counter()
    solve_ik(hand, X[:5], q0=Q[0])
    solve_ik(hand, X[:5], q0=Q[0], free_root=True)
    print(f"  JIT     : {time.perf_counter() - t0:.1f} s "
          f"({'cache load' if args.use_cache else 'fresh compile'}, fixed and joint palm)")
    oracle(args, hand, Q, P, X)
    if args.scipy_frames > 0:
        scipy_baseline(args, hand, Q, X)
    print(f"  load average (1, 5, 15 min) at the end: "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
