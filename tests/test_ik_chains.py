"""Split IK solves (per chain with a fixed palm, arrowhead with the joint palm) vs the whole tree.

With the palm pose given the cost separates by finger, so the kernel solves each
chain as its own small LM (ik/_chain.py) and sends only the frames it cannot settle
(missing markers, gross outliers, doubtful determination) to the whole-tree attempts.
The oracle is the whole-tree solver itself (``_solve_ik_whole``) on the same frames:
both minimise the same cost to tol_step = 1e-10 rad from the same warm start, so the
angles agree far inside 1e-6 rad (measured: ~4e-8 rad at 0.5 mm noise, the gap between
two stopping points of a least-squares problem whose conditioning is ~1e3).  The joint
palm's arrowhead solve (ik/_palm.py) runs the whole tree's iteration itself, with the
linear algebra arranged by the Schur complement on the palm, so it agrees to rounding.
"""

import numpy as np
import pytest

from mocap2joints.ik import _kernel as K
from mocap2joints.ik.solver import _kernel_inputs, _packed, _solve_ik_whole, solve_ik

NOISE_M = 0.5e-3
ANGLE_TOL_RAD = 1e-6


def _smooth_motion(model, T, rng, rate=480.0):
    t = np.arange(T) / rate
    Q = np.zeros((T, model.n_dof))
    for _ in range(3):
        f = rng.uniform(0.2, 2.0, model.n_dof)
        ph = rng.uniform(0, 2 * np.pi, model.n_dof)
        Q += np.sin(2 * np.pi * f * t[:, None] + ph) / 3
    return model.lower + (model.upper - model.lower) * (0.5 + 0.45 * Q)


def _compare(a, b):
    np.testing.assert_array_equal(np.isnan(a.angles), np.isnan(b.angles))
    ok = np.isfinite(a.angles)
    assert np.abs(a.angles[ok] - b.angles[ok]).max() <= ANGLE_TOL_RAD
    np.testing.assert_array_equal(a.converged, b.converged)
    np.testing.assert_array_equal(a.determined, b.determined)
    np.testing.assert_array_equal(a.worst_marker, b.worst_marker)
    np.testing.assert_allclose(a.rms_mm, b.rms_mm, rtol=0, atol=1e-6)


def test_chain_solve_matches_the_whole_tree_on_noisy_frames(hand):
    rng = np.random.default_rng(12)
    T = 1500
    Q = _smooth_motion(hand, T, rng)
    X = hand.marker_positions_many(Q) + rng.normal(0, NOISE_M, (T, hand.n_markers, 3))
    a = solve_ik(hand, X, q0=Q[0])
    b = _solve_ik_whole(hand, X, q0=Q[0])
    _compare(a, b)
    assert a.converged.all()
    # the kernel really took the chain path: it settles every one of these frames
    done, angles = _chain_path(hand, X, Q[0])
    assert done == T
    np.testing.assert_allclose(angles, a.angles, rtol=0, atol=1e-12)


def _chain_path(hand, X, q0):
    """(frames the per-chain solve settles before it needs the whole tree, their angles)."""
    from mocap2joints.ik._chain import chain_frames

    T = X.shape[0]
    pk = _packed(hand, False)
    Xz, W, valid, partial = _kernel_inputs(X, np.asarray(hand.markerset.weights, float))
    nj, M = pk.n_joints, hand.n_markers
    out = K.KOut(np.empty((T, nj)), np.empty((T, 3, 4)), np.full((T, M), np.nan),
                 np.zeros(T, np.int64), np.zeros(T, bool), np.zeros((T, nj), bool))
    settings = K.KSettings(50, 1e-10, 1e-14, 1e-3, 3, 5e-3, 10e-3)
    done = chain_frames(0, K.KFrames(Xz, W, valid, partial), pk.to_joint(q0),
                        pk.kernel_tree, pk.kernel_markers, settings, pk.split, out)
    return done, pk.to_dof(out.Q)


def test_chain_solve_matches_the_whole_tree_with_joints_held_on_their_limits(hand):
    """Every other DoF's truth 0.03 rad beyond a limit: the optimum holds it on the bound.

    Exercises the per-chain active set (held variables, clamped moves) on frames the
    chain path settles itself; the whole-tree LM on the same frames is the oracle.
    """
    rng = np.random.default_rng(21)
    T = 400
    Q = _smooth_motion(hand, T, rng)
    beyond = np.arange(hand.n_dof) % 2 == 0
    Q[:, beyond] = np.where(rng.random(beyond.sum()) < 0.5, hand.lower[beyond] - 0.03,
                            hand.upper[beyond] + 0.03)
    X = hand.marker_positions_many(Q) + rng.normal(0, NOISE_M, (T, hand.n_markers, 3))
    q0 = np.clip(Q[0], hand.lower, hand.upper)
    a = solve_ik(hand, X, q0=q0)
    b = _solve_ik_whole(hand, X, q0=q0)
    _compare(a, b)
    assert a.at_limits[:, beyond].mean() > 0.9  # the case asked for: joints held on a bound
    done, angles = _chain_path(hand, X, q0)
    assert done == T
    np.testing.assert_allclose(angles, a.angles, rtol=0, atol=1e-12)


def test_hard_frames_go_to_the_whole_tree_and_match(hand):
    """Missing markers, a gross outlier, a far jump and per-frame weights."""
    rng = np.random.default_rng(5)
    T = 600
    Q = _smooth_motion(hand, T, rng)
    X = hand.marker_positions_many(Q) + rng.normal(0, NOISE_M, (T, hand.n_markers, 3))
    X[100:140, 10:13] = np.nan        # every marker of one finger missing for 40 frames
    X[150:160, 5] = np.nan            # one finger marker missing for 10 frames
    X[200, 12] += 0.2                 # a 20 cm outlier: no acceptable fit
    X[300:, :] = hand.marker_positions_many(Q[300:][::-1]) + rng.normal(
        0, NOISE_M, (T - 300, hand.n_markers, 3))  # a jump: warm start far away
    weights = rng.uniform(0.5, 2.0, (T, hand.n_markers))
    for w in (None, weights):
        a = solve_ik(hand, X, q0=Q[0], weights=w)
        b = _solve_ik_whole(hand, X, q0=Q[0], weights=w)
        _compare(a, b)
        assert not a.converged[200] and (~a.determined[100:140]).any()


def test_compile_is_announced_once_and_only_on_a_cache_miss(tmp_path, monkeypatch, caplog):
    import importlib
    import logging
    import sys

    from mocap2joints.ik import solver

    (tmp_path / "m2j_tiny_kernel.py").write_text(
        "from numba import njit\n\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("m2j_tiny_kernel")
    try:
        assert not solver._kernel_cached((1.0,), mod.f)   # never compiled: a miss
        mod.f(1.0)
        assert solver._kernel_cached((1.0,), mod.f)       # loaded now
        assert not solver._kernel_cached((1,), mod.f)     # another signature: a miss
    finally:
        sys.modules.pop("m2j_tiny_kernel", None)
    # the IK kernel: one warning line before a compile, nothing when it is ready
    monkeypatch.setattr(solver, "_kernel_cached", lambda args, disp=None: False)
    with caplog.at_level(logging.WARNING, logger="mocap2joints.ik.solver"):
        solver._announce_compile(())
    (rec,) = caplog.records
    assert "compiling the IK kernel" in rec.getMessage() and "once" in rec.getMessage()
    caplog.clear()
    monkeypatch.setattr(solver, "_kernel_cached", lambda args, disp=None: True)
    with caplog.at_level(logging.WARNING, logger="mocap2joints.ik.solver"):
        solver._announce_compile(())
    assert not caplog.records


# ---------------------------------------------------------------- joint palm (free root)
def _kernel_run(pk, X, weights, q_warm, frames_fn, nv):
    """Run a split solver directly on a block: (first frame not solved, KOut)."""
    T, M = X.shape[:2]
    Xz, W, valid, partial = _kernel_inputs(X, weights)
    out = K.KOut(np.empty((T, pk.n_joints)), np.empty((T, 3, 4)), np.full((T, M), np.nan),
                 np.zeros(T, np.int64), np.zeros(T, bool), np.zeros((T, nv), bool))
    settings = K.KSettings(50, 1e-10, 1e-14, 1e-3, 3, 5e-3, 10e-3)
    done = frames_fn(0, K.KFrames(Xz, W, valid, partial), q_warm, pk.kernel_tree,
                     pk.kernel_markers, settings, pk.split, out)
    return done, out


@pytest.mark.parametrize("seed", (3, 17, 29))
def test_arrowhead_joint_palm_matches_the_whole_tree_on_noisy_frames(hand, seed):
    """The Schur-complement solve reaches the whole-tree LM's optimum (oracle), frame by frame.

    Noisy frames whose palm frame is itself off by a small rigid motion (as after a
    Kabsch registration from three noisy palm markers), so the six palm DoFs really move.
    Both run the same LM from the same start; the arrowhead solve arranges the linear
    algebra by the Schur complement and takes chord steps near the optimum (the
    factorisation of an earlier point), so the iterates differ and the two stop at
    different points where a full step meets the stopping tests (tol_cost = 1e-14 on
    the predicted and actual decrease: at 0.5 mm that is ~3e-8 rad from the optimum for
    the whole tree itself, measured against a tol_cost = 1e-22 solve; the two differ by
    ~3e-8 rad in the angles and ~3e-9 in the palm pose), far inside 1e-6 rad.
    """
    from scipy.spatial.transform import Rotation

    from mocap2joints.ik._palm import palm_frames

    rng = np.random.default_rng(seed)
    T = 800
    Q = _smooth_motion(hand, T, rng)
    P = hand.marker_positions_many(Q)
    R = Rotation.from_rotvec(rng.normal(0, np.deg2rad(2), (T, 3))).as_matrix()
    t = rng.normal(0, 1e-3, (T, 3))
    X = np.einsum("tij,tmj->tmi", R, P) + t[:, None] + rng.normal(0, NOISE_M, P.shape)
    a = solve_ik(hand, X, q0=Q[0], free_root=True)
    b = _solve_ik_whole(hand, X, q0=Q[0], free_root=True)
    _compare(a, b)
    assert a.converged.all()
    # the palm pose (rotation entries, translation [m]): measured ~3e-9 apart
    np.testing.assert_allclose(a.root_pose, b.root_pose, rtol=0, atol=1e-8)
    # at 0.5 mm chord steps converge as fast as full ones: the mean iterations per frame
    # within 0.25 of the whole tree's either way (measured: +0.03 to +0.05)
    assert abs(a.iterations.mean() - b.iterations.mean()) <= 0.25
    # the kernel really took the arrowhead path: it settles every one of these frames,
    # and the palm correction it found undoes the rigid motion applied above
    pk = _packed(hand, True)
    done, out = _kernel_run(pk, X, np.asarray(hand.markerset.weights, float), pk.to_joint(Q[0]),
                            palm_frames, pk.n_vars)
    assert done == T
    np.testing.assert_allclose(pk.to_dof(out.Q), a.angles, rtol=0, atol=1e-12)
    left = Rotation.from_matrix(np.einsum("tji,tjk->tik", R, out.C[:, :, :3])).magnitude()
    applied = Rotation.from_matrix(R).magnitude()  # median ~3.2 deg
    # what is left is the noise's share (0.5 mm on 20-90 mm lever arms: median ~0.5 deg)
    assert np.median(left) < 0.25 * np.median(applied)


def test_joint_palm_hard_frames_go_to_the_whole_tree_and_match(hand):
    """Missing markers, a gross outlier, a far jump and per-frame weights, joint palm."""
    rng = np.random.default_rng(8)
    T = 500
    Q = _smooth_motion(hand, T, rng)
    X = hand.marker_positions_many(Q) + rng.normal(0, NOISE_M, (T, hand.n_markers, 3))
    X[100:140, 10:13] = np.nan        # every marker of one finger missing for 40 frames
    X[150:160, 5] = np.nan
    X[200, 12] += 0.2                 # a 20 cm outlier: no acceptable fit
    X[300:, :] = hand.marker_positions_many(Q[300:][::-1]) + rng.normal(
        0, NOISE_M, (T - 300, hand.n_markers, 3))  # a jump: warm start far away
    weights = rng.uniform(0.5, 2.0, (T, hand.n_markers))
    for w in (None, weights):
        a = solve_ik(hand, X, q0=Q[0], weights=w, free_root=True)
        b = _solve_ik_whole(hand, X, q0=Q[0], weights=w, free_root=True)
        _compare(a, b)
        assert not a.converged[200] and (~a.determined[100:140]).any()
