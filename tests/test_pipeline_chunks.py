"""Block-wise pipeline (palm, filter, IK in chunks) == the whole-recording computation."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mocap2joints.io.stream as common
import mocap2joints.pipeline as pipeline
from mocap2joints.calibration.subject import Subject
from mocap2joints.config import FilterConfig, GapConfig, PalmConfig, Settings
from mocap2joints.errors import ConfigError
from mocap2joints.ik.solver import IKStream, solve_ik
from mocap2joints.io import read_markers, write_markers
from mocap2joints.pipeline import process_markers, process_trial
from mocap2joints.trajectories import MarkerTrajectories

RATE = 480.0
N = 2600  # > 2 blocks of CHUNK
CHUNK = 1000


def trial(model, rng, n=N):
    """Moving palm, smooth finger motion, 0.5 mm noise, gaps and spikes around the block
    borders."""
    t = np.arange(n) / RATE
    mid, amp = 0.5 * (model.lower + model.upper), 0.3 * (model.upper - model.lower)
    freq = rng.uniform(0.2, 1.0, model.n_dof)
    Q = mid + amp * np.sin(2 * np.pi * freq * t[:, None] + rng.uniform(0, 6, model.n_dof))
    P_H = model.marker_positions_many(Q)
    R = Rotation.from_rotvec(0.3 * np.sin(2 * np.pi * 0.3 * t)[:, None] * [0.3, 0.5, 0.8])
    trans = np.stack([0.3 + 0.05 * np.sin(t), 0.02 * np.cos(t), 1.0 + 0.01 * t], axis=1)
    X = np.einsum("tij,tmj->tmi", R.as_matrix(), P_H) + trans[:, None]
    X += rng.normal(0.0, 0.5e-3, X.shape)
    ms = model.markerset
    palm = list(ms.palm_indices)
    finger = [k for k in range(model.n_markers) if k not in palm]
    X[995:1005, finger[0]] = np.nan          # short gap across a border (filled)
    X[1990:2001, finger[1]] = np.nan         # ends on a border
    X[2000:2004, finger[2]] = np.nan         # starts on a border
    X[1950:2100, finger[3]] = np.nan         # too long to fill, across a border
    X[985:1025, palm[:2]] = np.nan           # palm not registrable: 40 flagged frames
    X[1980:2020] = np.nan                    # nothing measured across a border
    X[1200:1210, palm[0]] = np.nan           # a palm gap (filled)
    for f, k in SPIKES(palm, finger):        # 15 mm single-frame glitches (removed)
        if f < n:
            v = rng.normal(size=3)
            X[f, k] += 15e-3 * v / np.linalg.norm(v)
    return MarkerTrajectories(X, ms.labels, RATE)


def SPIKES(palm, finger):
    """(frame, marker) of the spikes :func:`trial` injects: on block borders, palm too."""
    return ((1332, finger[4]), (1333, finger[5]), (1500, finger[6]), (1665, palm[2]))


def _same(a, b, atol):
    assert a.shape == b.shape
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    assert np.abs(a[ok] - b[ok]).max(initial=0.0) <= atol


def assert_same_result(whole, blocks, atol=1e-9):
    """Same result; ``atol`` [rad, m] on angles and palm corrections."""
    _same(whole.table.angles, blocks.table.angles, atol)  # [rad]
    for k in ("converged", "filled", "palm_ok"):
        np.testing.assert_array_equal(whole.table.quality[k], blocks.table.quality[k], err_msg=k)
    if atol <= 1e-9:  # exact inputs: the solver takes exactly the same steps
        np.testing.assert_array_equal(whole.ik.iterations, blocks.ik.iterations)
        np.testing.assert_array_equal(whole.ik.worst_marker, blocks.ik.worst_marker)
    for k in ("rms_mm", "max_mm"):
        _same(whole.table.quality[k], blocks.table.quality[k], 1e-6)
    _same(whole.ik.residuals_mm, blocks.ik.residuals_mm, 1e-6)
    np.testing.assert_array_equal(whole.ik.determined, blocks.ik.determined)
    np.testing.assert_array_equal(whole.ik.at_limits, blocks.ik.at_limits)
    if whole.ik.root_pose is not None:
        _same(whole.ik.root_pose, blocks.ik.root_pose, atol)
        np.testing.assert_array_equal(whole.ik.root_determined, blocks.ik.root_determined)
    np.testing.assert_array_equal(whole.table.time, blocks.table.time)
    assert whole.table.meta == blocks.table.meta
    assert whole.gaps.to_dict() == blocks.gaps.to_dict()
    drop = ("timing_s", "frames_per_s")
    _close({k: v for k, v in whole.summary.items() if k not in drop},
           {k: v for k, v in blocks.summary.items() if k not in drop}, 0 if atol <= 1e-9 else 1e-9)


def _close(a, b, rel):
    """Nested summaries equal, floats to ``rel``."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _close(a[k], b[k], rel)
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=rel, abs=0)
    else:
        assert a == b


FILTERS = {
    "moving_average": FilterConfig(),
    "butterworth": FilterConfig(kind="butterworth", cutoff_hz=20.0),  # margin 294
    "none": FilterConfig(kind="none"),
}
# The moving average (exact integer window sums), the palm registration and the IK
# are bit for bit the same per frame whatever the blocks: identical results.  The
# Butterworth filter is IIR: with the margin its blocks agree to ~1e-13 m, and the IK
# then agrees to its own resolution -- on weakly determined DoFs the relative-cost
# stop (tol_cost 1e-14) may fire one iteration earlier or later: ~1e-8 rad.
TOL = {"moving_average": 1e-9, "none": 1e-9, "butterworth": 5e-8}


@pytest.mark.parametrize("palm", ["joint", "kabsch"])
@pytest.mark.parametrize("kind", list(FILTERS))
def test_blocks_give_the_whole_recording_result(hand, rng, kind, palm):
    traj = trial(hand, rng)
    settings = replace(Settings(), filter=FILTERS[kind], palm=PalmConfig(method=palm))
    subject = Subject.from_model(hand)
    whole = process_markers(traj, subject, settings=settings, chunk_frames=10 * N)
    before = traj.positions.copy()
    for chunk in (CHUNK, 333, 150):  # 150 + 2 * 294 < the measured runs: truly cut
        blocks = process_markers(traj, subject, settings=settings, chunk_frames=chunk)
        assert_same_result(whole, blocks, TOL[kind])
    np.testing.assert_array_equal(traj.positions, before)  # the caller's data untouched
    # the test trial exercises what it should: filled and unfilled gaps, flagged palm
    assert whole.gaps.samples_filled > 0 and whole.gaps.samples_unfilled > 0
    ms = hand.markerset
    finger = [k for k in range(hand.n_markers) if k not in ms.palm_indices]
    found = {(int(f), whole.gaps.spikes.names.index(n))
             for n, fr in zip(whole.gaps.spikes.names, whole.gaps.spikes.frames, strict=True)
             for f in fr}
    assert found == set(SPIKES(list(ms.palm_indices), finger))
    assert (whole.table.quality["filled"][[1332, 1333, 1500, 1665]] >= 1).all()
    assert (~whole.table.quality["palm_ok"][:1500]).sum() == 40
    assert np.isnan(whole.table.angles[1980:2020]).all()
    assert whole.table.quality["converged"].mean() > 0.9


def test_butterworth_margin_matters(hand, rng):
    """Without the margin the blocks would differ (the test above can fail)."""
    traj = trial(hand, rng)
    settings = replace(Settings(), filter=FILTERS["butterworth"], palm=PalmConfig("kabsch"))
    subject = Subject.from_model(hand)
    whole = process_markers(traj, subject, settings=settings, chunk_frames=10 * N)
    orig = pipeline.chunk_margin
    try:
        pipeline.chunk_margin = lambda config, rate: 30
        short = process_markers(traj, subject, settings=settings, chunk_frames=333)
    finally:
        pipeline.chunk_margin = orig
    d = np.nanmax(np.abs(whole.table.angles - short.table.angles))
    assert d > 1e-7


def test_owned_trial_released_block_by_block_same_result(hand, rng, tmp_path, monkeypatch):
    """process_trial fills in place and returns consumed frames to the OS: same result."""
    path = tmp_path / "t.trc"
    write_markers(path, trial(hand, rng))
    subject = Subject.from_model(hand)
    ref = process_markers(read_markers(path), subject, chunk_frames=10 * N)
    monkeypatch.setattr(common, "_MAP_MIN_BYTES", 0)  # even small arrays are releasable
    released = []
    orig = pipeline.release_rows

    def spy(arr, stop):
        released.append(orig(arr, stop))
        return released[-1]

    monkeypatch.setattr(pipeline, "release_rows", spy)
    res = process_trial(path, subject, chunk_frames=CHUNK)
    assert len(released) == 3 and any(released)
    assert_same_result(ref, res)


def test_chunk_frames_validated(hand, rng):
    traj = trial(hand, rng, n=50)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ConfigError, match="chunk_frames"):
            process_markers(traj, Subject.from_model(hand), chunk_frames=bad)


def test_empty_recording(hand):
    traj = MarkerTrajectories(np.zeros((0, hand.n_markers, 3)), hand.markerset.labels, RATE)
    res = process_markers(traj, Subject.from_model(hand), chunk_frames=7)
    assert res.table.n_frames == 0 and res.ik.residuals_mm.shape == (0, hand.n_markers)


# ---------------------------------------------------------------------- IK stream
def test_ik_stream_blocks_equal_one_solve(hand, rng):
    traj = trial(hand, rng, n=700)
    X = traj.positions - traj.positions[:, :1]  # any frame will do for the solver
    w = rng.uniform(0.5, 2.0, (700, hand.n_markers))
    q0 = 0.5 * (hand.lower + hand.upper)
    for free_root in (False, True):
        one = solve_ik(hand, X, weights=w, q0=q0, free_root=free_root)
        st = IKStream(hand, 700, weights=w, q0=q0, free_root=free_root)
        for s, e in ((0, 1), (1, 250), (250, 251), (251, 700)):
            st.solve(s, X[s:e])
        res = st.result()
        for f in ("angles", "rms_mm", "max_mm", "residuals_mm", "worst_marker", "iterations",
                  "converged", "at_limits", "determined", "root_pose", "root_determined"):
            a, b = getattr(one, f), getattr(res, f)
            if a is None:
                assert b is None
            else:
                np.testing.assert_array_equal(a, b, err_msg=f)  # same frames, same order


def test_ik_stream_order_and_completeness(hand, rng):
    X = hand.marker_positions_many(np.tile(hand.neutral(), (10, 1)))
    st = IKStream(hand, 10)
    st.solve(0, X[:4])
    with pytest.raises(Exception, match="follow each other"):
        st.solve(5, X[5:])
    with pytest.raises(Exception, match="solved 4 of 10"):
        st.result()


def test_gap_fill_inplace_equals_copy(hand, rng):
    from mocap2joints.preprocess.gaps import fill_gaps, remove_spikes

    traj = trial(hand, rng, n=1700)
    cfg = GapConfig()
    before = traj.positions.copy()
    a, sa = remove_spikes(traj, config=cfg)
    a, ra = fill_gaps(a, config=cfg, spikes=sa)
    np.testing.assert_array_equal(traj.positions, before)
    mine = traj.replace(positions=traj.positions.copy())
    b, sb = remove_spikes(mine, config=cfg, inplace=True)
    b, rb = fill_gaps(b, config=cfg, inplace=True, spikes=sb)
    assert sa.total == sb.total == 4
    assert b.positions is mine.positions and a.positions is not traj.positions
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.filled, b.filled)
    assert ra.to_dict() == rb.to_dict()
