"""Palm pose: exact vs Kabsch registration vs joint (free-root) estimation, noisy data.

Synthetic capture: random postures inside the limits, a random palm pose in S_MC, and
0.5 mm isotropic noise on every marker (palm markers included).  Three ways to get the
joint angles are compared by their joint RMS error against the truth:

* exact  -- markers mapped to S_H with the true palm pose, fixed-root IK;
* kabsch -- palm pose from frames.register_palm (3 palm markers), fixed-root IK;
* joint  -- the Kabsch markers, then IK with free_root=True (all markers).

Run with ``-s`` to print the figures.
"""

import numpy as np
import pytest
from conftest import random_postures
from scipy.spatial.transform import Rotation

from mocap2joints.ik.solver import solve_ik
from mocap2joints.preprocess.frames import register_palm
from mocap2joints.trajectories import MarkerTrajectories

NOISE_M = 0.5e-3
N_FRAMES = 1500  # RMS over 1500 x 15 errors: relative standard error ~0.5%
#: The thresholds below hold for every one of these seeds, not only the first.
SEEDS = (2024, 1, 7, 42, 31337)


@pytest.mark.parametrize("seed", SEEDS)
def test_palm_exact_vs_kabsch_vs_joint(hand, seed):
    rng = np.random.default_rng(seed)
    Q = random_postures(hand, N_FRAMES, rng, margin=0.0)
    R = Rotation.random(N_FRAMES, random_state=rng.integers(2**31)).as_matrix()
    t = rng.normal(0, 0.3, (N_FRAMES, 3))
    P = hand.marker_positions_many(Q)  # S_H
    X_mc = np.einsum("tij,tmj->tmi", R, P) + t[:, None] + rng.normal(0, NOISE_M, P.shape)
    X_exact = np.einsum("tji,tmj->tmi", R, X_mc - t[:, None])  # true T_H_MC applied
    traj = MarkerTrajectories(X_mc, hand.marker_names, 480.0)
    pidx = hand.markerset.palm_indices
    reg = register_palm(traj, hand.markerset.palm, hand.markerset.offsets[pidx])
    assert reg.ok.all()
    runs = {"exact": solve_ik(hand, X_exact),
            "kabsch": solve_ik(hand, reg.markers.positions),
            "joint": solve_ik(hand, reg.markers.positions, free_root=True)}
    rms = {}
    print(f"\njoint RMS error [deg], {N_FRAMES} random postures, 0.5 mm noise on all markers, "
          f"seed {seed}")
    for name, res in runs.items():
        assert res.converged.all() and res.determined.all()
        err = np.degrees(res.angles - Q)
        rms[name] = float(np.sqrt(np.mean(err**2)))
        per = np.sqrt(np.mean(err**2, axis=0))
        print(f"  {name:6s} all={rms[name]:.2f}  TR={per[0]:.2f}  TI={per[3]:.2f}  "
              f"median frame RMS={np.median(np.sqrt(np.mean(err**2, axis=1))):.2f}  "
              f"({res.summary()['frames_per_s']:.0f} frames/s)")
    # a palm estimate from 3 noisy markers costs accuracy; using all markers recovers most
    assert rms["exact"] < rms["joint"] < rms["kabsch"]
    assert rms["kabsch"] > 1.2 * rms["exact"]
    # absolute levels (README): 0.5 mm over 20-45 mm lever arms is ~1 deg per DoF; measured
    # over the five seeds: exact 1.18-1.21, joint 1.29-1.32, kabsch 1.79-1.81 deg (1500
    # frames each), so the limits keep >= 11 % margins on every seed
    assert rms["exact"] < 1.35 and rms["joint"] < 1.5 and rms["kabsch"] < 2.1
