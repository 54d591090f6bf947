"""Benchmark: vectorised MVE prediction vs a per-reading Python loop of eq. 12.

Run: ``python benchmarks/bench_mve.py [--readings 1000000] [--loop-readings 20000]``.

* vectorised: ``MVE.predict`` on all readings (one GEMM ``c + Y K^T``, gain
  precomputed at fit), best of ``--repeat`` runs;
* loop: eq. 12 evaluated reading by reading in Python,
  ``x = P_p (H^T R^-1 y + P_o^-1 mu_o)`` with ``P_p``, ``H^T R^-1`` and
  ``P_o^-1 mu_o`` precomputed once, on a subset of ``--loop-readings`` readings;
  its rate is extrapolated to the full set (stated in the output).

Everything runs on one core: the BLAS thread variables are set before numpy is
imported (threadpoolctl is not a dependency).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
             "BLIS_NUM_THREADS", "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from _machine import cpu_model  # noqa: E402

from mocap2joints.conventions import DEFAULT_GLOVE_DOFS, DOF_NAMES  # noqa: E402
from mocap2joints.synergy.estimators import MVE  # noqa: E402
from mocap2joints.synergy.glove import selection_matrix  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--readings", type=int, default=1_000_000)
    ap.add_argument("--loop-readings", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    n, m = len(DOF_NAMES), len(DEFAULT_GLOVE_DOFS)
    A = rng.normal(size=(n, n))
    P = 0.09 * (A @ A.T / n + 0.02 * np.eye(n))
    mu = rng.uniform(-0.2, 0.9, n)
    H = selection_matrix(DEFAULT_GLOVE_DOFS)
    R = np.deg2rad(7) ** 2 * np.eye(m)
    est = MVE(H, R).fit_from(mu, P)
    Y = rng.normal(size=(args.readings, m))

    est.predict(Y[:1000])  # warm-up
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        X = est.predict(Y)
        times.append(time.perf_counter() - t0)
    t_vec = min(times)
    rate_vec = args.readings / t_vec

    # eq. 12, one reading at a time (constant parts precomputed once)
    Pi = np.linalg.inv(P)
    Pp = np.linalg.inv(Pi + H.T @ np.linalg.solve(R, H))
    HtRi = H.T @ np.linalg.inv(R)
    b = Pi @ mu
    k = min(args.loop_readings, args.readings)
    sub = Y[:k]
    out = np.empty((k, n))
    t0 = time.perf_counter()
    for i in range(k):
        out[i] = Pp @ (HtRi @ sub[i] + b)
    t_loop = time.perf_counter() - t0
    rate_loop = k / t_loop
    err = float(np.abs(out - X[:k]).max())

    print(f"machine   : {platform.platform()}, {cpu_model()}, python "
          f"{platform.python_version()}, numpy {np.__version__}, 1 thread")
    print(f"problem   : {args.readings:,} readings, m = {m} sensors, n = {n} DoF")
    print(f"vectorised: MVE.predict best of {args.repeat}: {t_vec * 1e3:.1f} ms -> "
          f"{rate_vec / 1e6:.1f} million readings/s")
    print(f"loop eq.12: {k:,} readings in {t_loop:.3f} s -> {rate_loop:,.0f} readings/s "
          f"(extrapolated to {args.readings:,}: {args.readings / rate_loop:.1f} s)")
    print(f"speed-up  : {rate_vec / rate_loop:.0f}x; max |difference| {err:.2e} rad")
    print(f"target    : >= 10 million readings/s -> {'met' if rate_vec >= 1e7 else 'NOT met'}")
    # predict (into a preallocated output) vs the floor: one bare GEMM into a buffer,
    # interleaved, medians of CPU time
    buf = np.empty((args.readings, n))
    KT = np.ascontiguousarray(est.gain_.T)
    tp, tg = [], []
    for _ in range(args.repeat):
        c0 = time.process_time()
        est.predict(Y, out=buf)
        tp.append(time.process_time() - c0)
        c0 = time.process_time()
        np.matmul(Y, KT, out=buf)
        tg.append(time.process_time() - c0)
    r = float(np.median(tp) / np.median(tg))
    print(f"floor     : predict(Y, out=buf) {np.median(tp) * 1e3:.1f} ms vs one matmul into "
          f"a preallocated buffer {np.median(tg) * 1e3:.1f} ms (median CPU of {args.repeat}, "
          f"interleaved): {r:.2f}x  [target <= 1.5x: {'met' if r <= 1.5 else 'NOT met'}]; "
          f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
