"""Inverse kinematics: round trips, monotone LM, limits, missing markers, free root, API."""

import numpy as np
import pytest
from conftest import random_postures
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from test_kernel_kinematics import planar_model

from mocap2joints.angles import JointAngleTable
from mocap2joints.config import IKConfig
from mocap2joints.errors import DimensionError, IKError
from mocap2joints.ik.solver import IKResult, _debug_trace, solve_ik
from mocap2joints.kinematics.model import load_model
from mocap2joints.preprocess.frames import kabsch
from mocap2joints.resources import model_path

# the round-trip targets (noise-free data)
JOINT_RMS_DEG = 0.01
JOINT_MAX_DEG = 0.05
MARKER_RMS_MM = 1e-3
# Random postures keep 5% of each range away from the limits (margin=0.05): a posture
# exactly on a limit is tested separately (test_limits_*).  No other posture is
# excluded; with margin=0 the round trips pass as well (checked while developing).
MARGIN = 0.05


def _idx(model, names):
    return [model.marker_names.index(n) for n in names]


def _dofs(model, names):
    return [model.dof_names.index(n) for n in names]


def _round_trip(model, n, rng):
    Q = random_postures(model, n, rng, margin=MARGIN)
    res = solve_ik(model, model.marker_positions_many(Q))
    err = np.degrees(res.angles - Q)
    assert res.converged.all() and res.determined.all()
    assert np.sqrt(np.mean(err**2)) <= JOINT_RMS_DEG
    assert np.abs(err).max() <= JOINT_MAX_DEG
    assert np.sqrt(np.mean(res.rms_mm**2)) < MARKER_RMS_MM
    return res


def test_round_trip_bundled_hand(hand, rng):
    res = _round_trip(hand, 400, rng)
    assert isinstance(res, IKResult) and res.angles.shape == (400, 15)


def _smooth_motion(model, T, rng, rate=480.0):
    """Sinusoidal joint trajectories inside the limits (5% margin)."""
    t = np.arange(T) / rate
    f = rng.uniform(0.3, 1.5, model.n_dof)
    ph = rng.uniform(0, 2 * np.pi, model.n_dof)
    s = 0.5 + (0.5 - MARGIN) * np.sin(2 * np.pi * f * t[:, None] + ph)
    return model.lower + (model.upper - model.lower) * s


def test_round_trip_tipmid_markers(rng):
    """2 markers per digit.  Excluded, with the reason: (1) independent random postures --
    only the nail marker sees the thumb's TM/TI (and the index tip its PIP), so flipped
    twins and far-start local minima exist; the round trip is a continuous motion with a
    warm start, as in a recording; (2) thumb TI near 18.7 deg, where the nail marker lies
    on the line through the TM axis and J loses rank (smallest singular value -> 0), so
    the branches meet: TI is kept in [28, 88] deg."""
    model = load_model(markers=model_path("markers_tipmid.yaml"))
    assert model.n_markers == 13
    ti = model.dof_names.index("TI")
    Q = _smooth_motion(model, 3000, rng)
    lo, hi = np.radians(28.0), np.radians(88.0)
    Q[:, ti] = lo + (hi - lo) * (Q[:, ti] - model.lower[ti]) / (model.upper[ti] - model.lower[ti])
    res = solve_ik(model, model.marker_positions_many(Q), q0=Q[0])
    err = np.degrees(res.angles - Q)
    assert res.converged.all() and res.determined.all()
    assert np.sqrt(np.mean(err**2)) <= JOINT_RMS_DEG and np.abs(err).max() <= JOINT_MAX_DEG
    assert np.sqrt(np.mean(res.rms_mm**2)) < MARKER_RMS_MM


def test_round_trip_inline_planar_finger(rng):
    _round_trip(planar_model(), 200, rng)


def _check_trace(hand, m, tr):
    cost, Q, acc = tr["cost"], tr["q"], tr["accepted"]
    # recompute every trial cost independently (Pinocchio FK)
    F = np.array([0.5 * np.sum((hand.marker_positions(q) - m) ** 2) for q in Q])
    np.testing.assert_allclose(cost, F, rtol=1e-10)
    current = F[0]
    for k in range(1, len(F)):
        if acc[k]:
            assert F[k] < current
            current = F[k]
        else:
            assert F[k] >= current
    assert np.all(Q >= hand.lower) and np.all(Q <= hand.upper)
    return int((~acc[1:]).sum())


def test_lm_cost_decreases_and_iterates_stay_in_limits(hand, rng):
    # an ordinary frame: 1 mm noise, cold start from the neutral pose
    q_true = random_postures(hand, 1, rng, margin=0.0)[0]
    m = hand.marker_positions(q_true) + rng.normal(0, 1e-3, (hand.n_markers, 3))
    tr = _debug_trace(hand, m, q0=hand.neutral(), config=IKConfig(restarts=0))
    assert len(tr["cost"]) >= 4
    _check_trace(hand, m, tr)
    # hard frames (2 cm residuals, undamped start at the lower limits) where LM must
    # reject steps: the rejection path is exercised and the accepted cost still decreases
    rejected = 0
    for _ in range(10):
        q_true = random_postures(hand, 1, rng, margin=0.0)[0]
        m = hand.marker_positions(q_true) + rng.normal(0, 2e-2, (hand.n_markers, 3))
        tr = _debug_trace(hand, m, q0=hand.lower, config=IKConfig(restarts=0, damping=0.0))
        rejected += _check_trace(hand, m, tr)
    assert rejected > 0


def test_box_step_holds_clamped_joints_and_resolves_the_others(hand, rng):
    """One damped step whose unconstrained version leaves the box (kernel-level)."""
    from mocap2joints.ik import _kernel as K
    from mocap2joints.ik.solver import _packed

    pk = _packed(hand, False)
    q = pk.to_joint(random_postures(hand, 1, rng, margin=0.1)[0])
    near = [2, 7]  # two joints 5 mrad below their upper limit, pushed upwards
    q[near] = pk.hi[near] - 5e-3
    J = pk.jacobian(pk.to_dof(q))[:, pk.dof_of_joint]  # packed joint order
    H = J.T @ J
    lam = 1e-3
    A = H + lam * np.diag(np.diag(H))
    free_step = rng.normal(0, 0.03, len(q))
    free_step[near] = 0.05
    g = -A @ free_step
    assert np.any((q + free_step > pk.hi) | (q + free_step < pk.lo))  # really leaves the box
    n = len(q)
    ws = K.workspace(pk.kernel_tree, pk.kernel_markers)
    ws.H[:] = np.tril(H)
    ws.g[:] = g
    ok = K.step(q, lam, np.zeros(n, bool), pk.kernel_tree, ws)
    assert ok
    act, delta = ws.act, ws.delta
    qn = q + delta
    assert np.all(qn >= pk.lo - 1e-15) and np.all(qn <= pk.hi + 1e-15)
    held = act & (delta != 0)
    assert held.any()
    on_bound = np.isclose(qn, pk.lo, atol=1e-15) | np.isclose(qn, pk.hi, atol=1e-15)
    assert on_bound[held].all()
    # free joints solve the damped system with the held moves accounted for (no clipping)
    free = ~act
    np.testing.assert_allclose((A @ delta + g)[free], 0.0, atol=1e-12 * np.abs(g).max())
    clipped = np.clip(q + free_step, pk.lo, pk.hi) - q
    assert np.abs(clipped - delta)[free].max() > 1e-6  # differs from clamping the free step


def _oracle(model, m, q_start, weights=None):
    """Bounded least squares with Pinocchio FK (scipy TRF), tight tolerances."""
    w = np.ones(model.n_markers) if weights is None else weights
    ok = np.isfinite(m).all(axis=1) & (w > 0)
    sw = np.sqrt(w[ok])[:, None]

    def fun(q):
        return ((model.marker_positions(q)[ok] - m[ok]) * sw).ravel()

    def jac(q):
        return (model.jacobian(q).reshape(model.n_markers, 3, -1)[ok] * sw[..., None]).reshape(
            -1, model.n_dof)

    x0 = np.clip(q_start, model.lower + 1e-12, model.upper - 1e-12)
    sol = least_squares(fun, x0, jac=jac, bounds=(model.lower, model.upper), method="trf",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    return sol.x, 0.5 * np.sum(sol.fun**2)


def test_limits_are_respected_and_match_bounded_oracle(hand, rng):
    T = 12
    Q = random_postures(hand, T, rng, margin=0.1)
    span = hand.upper - hand.lower
    out = _dofs(hand, ["IP", "LA", "MM", "TI"])
    # truth beyond the limits for some joints (the markers come from FK outside the box)
    Q[:, out[0]] = hand.upper[out[0]] + 0.15 * span[out[0]]
    Q[:, out[1]] = hand.lower[out[1]] - 0.2 * span[out[1]]
    Q[::2, out[2]] = hand.upper[out[2]] + 0.1 * span[out[2]]
    Q[1::2, out[3]] = hand.lower[out[3]] - 0.1 * span[out[3]]
    X = hand.marker_positions_many(Q)
    res = solve_ik(hand, X)
    assert np.all(res.angles >= hand.lower) and np.all(res.angles <= hand.upper)
    assert res.at_limits[:, out[:2]].all()
    assert res.at_limits[::2, out[2]].all() and res.at_limits[1::2, out[3]].all()
    for t in range(T):
        q_or, F_or = _oracle(hand, X[t], Q[t])
        F = 0.5 * np.sum((hand.marker_positions(res.angles[t]) - X[t]) ** 2)
        assert F <= F_or * (1 + 1e-6) + 1e-18
        np.testing.assert_allclose(res.angles[t], q_or, atol=1e-5)


def test_joint_on_limit_is_recovered_exactly(hand, rng):
    Q = random_postures(hand, 30, rng, margin=0.1)
    j = _dofs(hand, ["IM"])[0]
    Q[:, j] = hand.lower[j]
    res = solve_ik(hand, hand.marker_positions_many(Q))
    np.testing.assert_allclose(res.angles, Q, atol=1e-9)
    assert res.at_limits[:, j].all() and res.at_limits.sum() == 30


def test_missing_finger_is_nan_and_others_unaffected(hand, rng):
    T = 40
    Q = random_postures(hand, T, rng, margin=MARGIN)
    X = hand.marker_positions_many(Q) + rng.normal(0, 0.5e-3, (T, hand.n_markers, 3))
    full = solve_ik(hand, X)
    Xm = X.copy()
    gone = slice(10, 20)
    Xm[gone, _idx(hand, ["I1", "I2", "I3"])] = np.nan
    Xm[25, _idx(hand, ["T1", "T2", "T3", "T4"])] = np.nan
    res = solve_ik(hand, Xm)
    idx_dofs = _dofs(hand, ["IA", "IM", "IP"])
    th_dofs = _dofs(hand, ["TR", "TA", "TM", "TI"])
    expect = np.ones((T, 15), bool)
    expect[gone, idx_dofs] = False
    expect[25, th_dofs] = False
    np.testing.assert_array_equal(res.determined, expect)
    assert np.isnan(res.angles[~expect]).all() and np.isfinite(res.angles[expect]).all()
    assert not res.at_limits[~expect].any()
    # fixed palm: the fingers are independent least-squares problems
    np.testing.assert_allclose(res.angles[expect], full.angles[expect], atol=1e-7)
    assert np.isnan(res.residuals_mm[gone][:, _idx(hand, ["I1", "I2", "I3"])]).all()
    assert res.converged.all()
    assert not np.isin(res.worst_marker[gone], _idx(hand, ["I1", "I2", "I3"])).any()


def _null_space_undetermined(model, q, rows_ok):
    """Independent oracle: DoFs with a share in the null space of the used Jacobian rows."""
    J = model.jacobian(q).reshape(model.n_markers, 3, -1)[rows_ok].reshape(-1, model.n_dof)
    d = np.sqrt((J**2).sum(0))
    zero = d < 1e-9
    Jn = J[:, ~zero] / d[~zero]
    s, V = np.linalg.eigh(Jn.T @ Jn)
    share = (V[:, s < 1e-8] ** 2).sum(1)
    und = zero.copy()
    und[~zero] = share > 1e-6
    return und


@pytest.mark.parametrize("present", [["T1"], ["T4"], ["T1", "T2"], ["I1"], ["I3"],
                                     ["I2"], ["T3"]])
def test_partial_chain_determination_matches_null_space(hand, rng, present):
    finger = {"T": ["T1", "T2", "T3", "T4"], "I": ["I1", "I2", "I3"]}[present[0][0]]
    q = random_postures(hand, 1, rng, margin=0.2)[0]
    x = hand.marker_positions(q)
    drop = [m for m in finger if m not in present]
    x[_idx(hand, drop)] = np.nan
    res = solve_ik(hand, x[None], q0=q)
    ok = np.isfinite(x).all(axis=1)
    und = _null_space_undetermined(hand, q, ok)
    np.testing.assert_array_equal(~res.determined[0], und)
    assert np.isnan(res.angles[0, und]).all()
    np.testing.assert_allclose(res.angles[0, ~und], q[~und], atol=1e-7)


def test_frame_without_markers(hand, rng):
    Q = random_postures(hand, 3, rng, margin=MARGIN)
    X = hand.marker_positions_many(Q)
    X[1] = np.nan
    res = solve_ik(hand, X)
    assert np.isnan(res.angles[1]).all() and not res.determined[1].any()
    assert not res.converged[1] and res.worst_marker[1] == -1 and np.isnan(res.rms_mm[1])
    np.testing.assert_allclose(res.angles[[0, 2]], Q[[0, 2]], atol=1e-9)


def _least_squares_errors(hand, rng, T=60, noise=0.5e-3):
    Q = random_postures(hand, T, rng, margin=0.1)
    X = hand.marker_positions_many(Q) + rng.normal(0, noise, (T, hand.n_markers, 3))
    res = solve_ik(hand, X)
    oracle = np.array([_oracle(hand, X[t], Q[t])[0] for t in range(T)])
    return Q, res, oracle


def test_noisy_matches_least_squares_optimum(hand, rng):
    Q, res, oracle = _least_squares_errors(hand, rng)
    e_or = np.linalg.norm(oracle - Q, axis=1)
    e_ik = np.linalg.norm(res.angles - Q, axis=1)
    # the target: per-frame joint error within 2% of the least-squares optimum's
    assert np.all(np.abs(e_ik - e_or) <= 0.02 * e_or)
    # what the solver actually achieves: it stops on a 1e-10 rad step / 1e-14 relative cost
    # decrease, so it sits on the optimum to ~1e-7 rad (measured 3e-8 rad, 7e-7 relative);
    # 1e-5 relative / 1e-6 rad would catch a solver stopping early
    assert np.all(np.linalg.norm(res.angles - oracle, axis=1) <= 1e-5 * e_or)
    assert np.abs(res.angles - oracle).max() < 1e-6
    rms = np.degrees(np.sqrt(np.mean((res.angles - Q) ** 2, axis=0)))
    print("\njoint RMS error [deg], 0.5 mm noise, 19 markers, palm exact:")
    print("  " + "  ".join(f"{n}={v:.2f}" for n, v in zip(hand.dof_names, rms, strict=True)))
    print(f"  all={np.degrees(np.sqrt(np.mean((res.angles - Q) ** 2))):.2f}  "
          f"TR={rms[0]:.2f}  TI={rms[3]:.2f}")


def test_weights_change_the_optimum_like_the_oracle(hand, rng):
    Q = random_postures(hand, 5, rng, margin=0.1)
    X = hand.marker_positions_many(Q) + rng.normal(0, 1e-3, (5, hand.n_markers, 3))
    w = rng.uniform(0.2, 3.0, hand.n_markers)
    res = solve_ik(hand, X, weights=w)
    for t in range(5):
        np.testing.assert_allclose(res.angles[t], _oracle(hand, X[t], Q[t], w)[0], atol=1e-6)


def _perturb(rng, n, mm=3.0, deg=3.0):
    Ts = np.tile(np.eye(4), (n, 1, 1))
    Ts[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(deg), (n, 3))).as_matrix()
    Ts[:, :3, 3] = rng.normal(0, mm * 1e-3, (n, 3))
    return Ts


def test_free_root_recovers_palm_pose(hand, rng):
    T = 60
    Q = random_postures(hand, T, rng, margin=MARGIN)
    Ts = _perturb(rng, T)
    X = np.einsum("tij,tmj->tmi", Ts[:, :3, :3], hand.marker_positions_many(Q)) + Ts[:, None,
                                                                                        :3, 3]
    res = solve_ik(hand, X, free_root=True)
    assert res.converged.all() and res.root_determined.all()
    np.testing.assert_allclose(res.angles, Q, atol=1e-8)
    np.testing.assert_allclose(res.root_pose, Ts, atol=1e-9)
    assert res.rms_mm.max() < 1e-6
    fixed = solve_ik(hand, X)  # without the correction the palm error biases the joints
    assert np.abs(fixed.angles - Q).max() > 1e-2


def test_free_root_with_palm_markers_only_is_kabsch(hand, rng):
    Ts = _perturb(rng, 4)
    P = hand.markerset.offsets
    X = np.einsum("tij,mj->tmi", Ts[:, :3, :3], P) + Ts[:, None, :3, 3]
    X += rng.normal(0, 0.5e-3, X.shape)
    X[:, 3:] = np.nan
    res = solve_ik(hand, X, free_root=True)
    assert not res.determined.any() and res.root_determined.all()
    R, t, _, _ = kabsch(np.broadcast_to(P[:3], (4, 3, 3)), X[:, :3])
    np.testing.assert_allclose(res.root_pose[:, :3, :3], R, atol=1e-9)
    np.testing.assert_allclose(res.root_pose[:, :3, 3], t, atol=1e-10)


def test_deterministic_and_q0(hand, rng):
    Q = random_postures(hand, 20, rng, margin=0.0)
    X = hand.marker_positions_many(Q) + rng.normal(0, 0.5e-3, (20, hand.n_markers, 3))
    a, b = solve_ik(hand, X), solve_ik(hand, X)
    np.testing.assert_array_equal(a.angles, b.angles)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    c = solve_ik(hand, X[:1], q0=Q[0])
    assert c.iterations[0] < a.iterations[0]


def test_summary_and_table(hand, rng):
    Q = random_postures(hand, 10, rng, margin=MARGIN)
    X = hand.marker_positions_many(Q)
    X[3, :3] = np.nan
    res = solve_ik(hand, X)
    s = res.summary()
    assert s["frames"] == 10 and s["converged_pct"] == 100.0
    assert s["rms_mm_max"] == pytest.approx(np.nanmax(res.rms_mm))
    assert {"rms_mm_p50", "rms_mm_p95", "max_mm_p95", "elapsed_s", "frames_per_s"} <= set(s)
    time = np.arange(10) / 480.0
    tab = res.to_table(time, {"trial": "t1"})
    assert isinstance(tab, JointAngleTable) and tab.dof_names == hand.dof_names
    assert set(tab.quality) == {"rms_mm", "max_mm", "converged", "iterations", "worst_marker"}
    assert tab.meta["trial"] == "t1" and tab.meta["angle_unit"] == "rad"
    np.testing.assert_array_equal(tab.angles, res.angles)
    assert res.root_pose is None


def test_bad_inputs(hand):
    with pytest.raises(DimensionError, match="19"):
        solve_ik(hand, np.zeros((4, 18, 3)))
    with pytest.raises(IKError, match="weights"):
        solve_ik(hand, np.zeros((2, 19, 3)), weights=-np.ones(19))
    with pytest.raises(DimensionError, match="weights"):
        solve_ik(hand, np.zeros((2, 19, 3)), weights=np.ones(3))
    with pytest.raises(DimensionError, match="q0"):
        solve_ik(hand, np.zeros((2, 19, 3)), q0=np.zeros(3))


def test_cold_restarts_when_not_converged(hand, rng):
    q = random_postures(hand, 1, rng, margin=0.1)[0]
    X = hand.marker_positions(q)[None] + rng.normal(0, 0.5e-3, (1, hand.n_markers, 3))
    for restarts, attempts in [(0, 1), (1, 2), (2, 3)]:
        res = solve_ik(hand, X, q0=hand.lower, config=IKConfig(max_iter=2, restarts=restarts))
        assert not res.converged[0] and res.iterations[0] == 2 * attempts
    ok = solve_ik(hand, X, q0=hand.lower)
    assert ok.converged[0] and ok.iterations[0] > 2
