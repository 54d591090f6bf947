"""The one-process convert path hands the IK kernel one argument signature.

numba compiles (and caches) one machine-code kernel per signature of argument types
(dtype, dimensions, memory order, read-only flag).  A block in which every marker is
measured used to get an F-ordered weight array, a block with a missing marker a
C-ordered one: two kernels, and when numba's cache held only the first, the second
was compiled in the middle of a long recording (15-60 s, charged to the
``palm_filter`` step, which runs the robust pass's detection solve first).

Oracles: numba's own ``typeof`` of the kernel's arguments (the cache key), and the
same recording solved in one block and in many (identical bytes: the blocks only
change where the arrays are cut).
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mocap2joints.ik.solver as solver
from mocap2joints.calibration.subject import Subject
from mocap2joints.pipeline import process_markers
from mocap2joints.trajectories import MarkerTrajectories

numba = pytest.importorskip("numba")

RATE = 480.0
N = 1800
CHUNK = 300


def _recording(model, seed):
    """Moving palm, smooth fingers, 0.5 mm noise; blocks 0 and 5 complete, the others
    with a finger-marker gap, a lost palm marker (frames 700-760) or a dark stretch."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) / RATE
    mid, amp = 0.5 * (model.lower + model.upper), 0.3 * (model.upper - model.lower)
    Q = mid + amp * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, model.n_dof) * t[:, None]
                           + rng.uniform(0, 6, model.n_dof))
    R = Rotation.from_rotvec(0.3 * np.sin(2 * np.pi * 0.3 * t)[:, None] * [0.3, 0.5, 0.8])
    X = np.einsum("tij,tmj->tmi", R.as_matrix(), model.marker_positions_many(Q))
    X += np.array([0.3, 0.02, 1.0]) + rng.normal(0.0, 0.5e-3, X.shape)
    names = list(model.marker_names)
    X[400:420, names.index("I3")] = np.nan  # a gap (filled)
    X[700:760, names.index(model.markerset.palm[0])] = np.nan  # a lost palm marker
    X[1000:1400, names.index("R3")] = np.nan  # longer than any fill: missing in the IK
    X[1210:1216] = np.nan  # nothing measured
    return MarkerTrajectories(X, model.markerset.labels, RATE)


def _signature(args):
    return tuple(numba.typeof(a) for a in args)


def test_full_and_partial_blocks_give_the_kernel_one_signature(hand, monkeypatch):
    """Every block's kernel arguments have the same numba types (one compiled kernel)."""
    seen = []
    monkeypatch.setattr(solver, "_announce_compile", lambda args: seen.append(_signature(args)))
    traj = _recording(hand, 1)
    res = process_markers(traj, Subject.from_model(hand), chunk_frames=CHUNK)
    assert len(seen) >= N // CHUNK  # the final solve of every block (and the robust pass's)
    assert len(set(seen)) == 1, "\n".join(str(s[0]) for s in sorted(set(seen), key=str))
    assert (~res.table.quality["palm_ok"]).any()  # the hard case is there: frames flagged


@pytest.mark.parametrize("n_frames", [1, 2, 40])
def test_kernel_inputs_are_writeable_c_arrays_with_or_without_missing_markers(hand, n_frames):
    """The weights are a writeable C-ordered array whether or not a marker is missing."""
    rng = np.random.default_rng(n_frames)
    X = rng.normal(0.0, 0.1, (n_frames, hand.n_markers, 3))
    w = rng.uniform(0.5, 2.0, hand.n_markers)
    Y = X.copy()
    Y[0, 3] = np.nan
    R = X.copy()
    R.flags.writeable = False  # e.g. np.load(..., mmap_mode="r")
    full, partial, frozen = (solver._kernel_inputs(A, w) for A in (X, Y, R))
    assert _signature(full) == _signature(partial) == _signature(frozen)
    np.testing.assert_array_equal(frozen[0], X)
    for a in (*full, *partial, *frozen):
        assert a.flags.c_contiguous and a.flags.writeable
    np.testing.assert_array_equal(full[1], np.broadcast_to(w, (n_frames, hand.n_markers)))


def test_blocks_reproduce_the_one_block_solve_byte_for_byte(hand):
    """Chunked palm registration, robust pass, filter and IK == one block (gaps, a lost
    palm marker, a dark stretch): the same bytes in every output column."""
    traj = _recording(hand, 2)
    sub = Subject.from_model(hand)
    whole = process_markers(traj, sub, chunk_frames=10 * N)
    blocks = process_markers(traj, sub, chunk_frames=CHUNK)
    assert whole.table.angles.tobytes() == blocks.table.angles.tobytes()
    assert np.isnan(whole.table.angles).any()  # the hard case is there: DoFs not measured
    for k, v in whole.table.quality.items():
        assert np.asarray(v).tobytes() == np.asarray(blocks.table.quality[k]).tobytes(), k
