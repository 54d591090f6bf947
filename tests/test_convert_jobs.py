"""``convert --jobs``: blocks solved in parallel == the sequential solve.

Oracle: the same trial solved in one process (``jobs=1``), and the injected artefacts
(synthetic truth).  Tolerance on the angles: 1e-6 rad.  Each block's IK starts cold
120 frames before the block and every seam is checked against the previous block's
end (warm starts within 1e-7 rad, else re-solved); from such a start the bounded LM
stops within its own tolerance of the sequential optimum (step 1e-10 rad; the
relative-cost stop leaves ~1e-8 rad on weakly determined DoFs, test_pipeline_chunks),
so 1e-6 rad has two orders of margin.  Residuals then agree to 1e-3 mm (1e-6 rad on a
0.2 m lever is 2e-4 mm).  Flags (converged, palm, filled, swapped, rejected) must be
identical.
"""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mocap2joints.blocks as blocks
from mocap2joints.calibration.subject import Subject
from mocap2joints.config import PalmConfig, RobustConfig, Settings
from mocap2joints.errors import ConfigError
from mocap2joints.io import write_markers
from mocap2joints.pipeline import process_markers
from mocap2joints.trajectories import MarkerTrajectories

RATE = 480.0
N = 4800
CHUNK = 1200  # with jobs=2: 4 blocks, seams at 1200, 2400 and 3600
SWAP = (2350, 2450)  # across the seam at 2400
GHOST = (1198, 1203)  # across the seam at 1200
DARK = (3590, 3615)  # nothing measured across the seam at 3600


def trial(model, seed, *, artefacts=True):
    """Moving palm, smooth finger motion, 0.5 mm noise; a swap, a ghost and a dark
    stretch across the seams (``artefacts``); returns the trajectories, the swapped
    pair and the ghost marker."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) / RATE
    mid, amp = 0.5 * (model.lower + model.upper), 0.3 * (model.upper - model.lower)
    Q = mid + amp * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, model.n_dof) * t[:, None]
                           + rng.uniform(0, 6, model.n_dof))
    P_H = model.marker_positions_many(Q)
    R = Rotation.from_rotvec(0.3 * np.sin(2 * np.pi * 0.3 * t)[:, None] * [0.3, 0.5, 0.8])
    trans = np.stack([0.3 + 0.05 * np.sin(t), 0.02 * np.cos(t), 1.0 + 0.01 * t], axis=1)
    X = np.einsum("tij,tmj->tmi", R.as_matrix(), P_H) + trans[:, None]
    X += rng.normal(0.0, 0.5e-3, X.shape)
    names = list(model.marker_names)
    if not artefacts:
        return MarkerTrajectories(X, model.markerset.labels, RATE), None, None
    i, j = names.index("I3"), names.index("M3")  # neighbouring fingertips
    X[SWAP[0]:SWAP[1], [i, j]] = X[SWAP[0]:SWAP[1], [j, i]]
    g = names.index("R3")
    d = np.array([0.3, -0.8, 0.5])
    X[GHOST[0]:GHOST[1], g] += 25e-3 * d / np.linalg.norm(d)
    X[DARK[0]:DARK[1]] = np.nan
    return MarkerTrajectories(X, model.markerset.labels, RATE), (i, j), g


def _same_nan(a, b, atol):
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    assert np.abs(a[ok] - b[ok]).max(initial=0.0) <= atol


def assert_parallel_equals_sequential(seq, par):
    _same_nan(seq.table.angles, par.table.angles, 1e-6)  # [rad]
    for k in ("converged", "palm_ok", "filled", "swapped", "rejected", "at_limit"):
        np.testing.assert_array_equal(seq.table.quality[k], par.table.quality[k], err_msg=k)
    for k in ("rms_mm", "max_mm"):
        _same_nan(seq.table.quality[k], par.table.quality[k], 1e-3)  # [mm]
    np.testing.assert_array_equal(seq.ik.determined, par.ik.determined)
    assert seq.summary["robust"] == par.summary["robust"]
    assert seq.table.meta == par.table.meta
    assert seq.summary["converged_pct"] == par.summary["converged_pct"]
    # the workers removed the spikes and filled the gaps of their blocks: the reports of
    # the whole recording are those of the sequential run
    assert seq.gaps.to_dict() == par.gaps.to_dict()
    assert seq.summary["gaps"] == par.summary["gaps"]
    for a, b in zip(seq.gaps.spikes.frames, par.gaps.spikes.frames, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(("seed", "palm"), [(1, "joint"), (2, "joint"), (3, "kabsch")])
def test_parallel_blocks_equal_sequential(hand, seed, palm):
    traj, pair, ghost = trial(hand, seed)
    settings = replace(Settings(), palm=PalmConfig(method=palm))
    sub = Subject.from_model(hand)
    seq = process_markers(traj, sub, settings=settings, chunk_frames=CHUNK)
    par = process_markers(traj, sub, settings=settings, chunk_frames=CHUNK, jobs=2)
    info = par.summary["parallel"]
    assert info["jobs"] == 2 and info["blocks"] == 4 and info["block_frames"] == CHUNK
    # every cold start caught up with the warm chain within the overlap, the dark stretch
    # across the seam at 3600 included (measured: seams within 1.3e-15 rad, these seeds
    # and 16-block 40 s trials): no block is solved again
    assert info["blocks_solved_again"] == []
    assert "parallel" not in seq.summary
    assert_parallel_equals_sequential(seq, par)
    # the artefacts across the seams were found (synthetic truth), the same on both sides
    sw = par.table.quality["swapped"]
    assert sw[SWAP[0]:SWAP[1]].mean() >= 0.9 and sw[:SWAP[0] - 30].sum() == 0
    assert par.summary["robust"]["swaps"][0]["markers"] == [hand.marker_names[k] for k in pair]
    assert par.table.quality["rejected"][GHOST[0]:GHOST[1]].min() >= 1
    assert np.isnan(par.table.angles[DARK[0]:DARK[1]]).all()
    assert par.table.quality["converged"].mean() > 0.9


def test_seams_solved_again_without_overlap(hand, monkeypatch):
    """No overlap: every cold start is caught at its seam and the block re-solved from
    the previous block's end -- then the result is the sequential one bit for bit."""
    traj, _, _ = trial(hand, 4)
    sub = Subject.from_model(hand)
    monkeypatch.setattr(blocks, "OVERLAP_FRAMES", 0)
    seq = process_markers(traj, sub, chunk_frames=CHUNK)
    par = process_markers(traj, sub, chunk_frames=CHUNK, jobs=2)
    assert par.summary["parallel"]["blocks_solved_again"] == [1, 2, 3]
    np.testing.assert_array_equal(seq.table.angles, par.table.angles)
    np.testing.assert_array_equal(seq.ik.iterations, par.ik.iterations)
    for k in ("converged", "filled", "swapped", "rejected"):
        np.testing.assert_array_equal(seq.table.quality[k], par.table.quality[k], err_msg=k)


def test_short_trial_runs_in_one_process(hand):
    traj, _, _ = trial(hand, 5)
    short = traj.slice_frames(0, 1500)  # < 2 blocks of MIN_BLOCK_FRAMES
    sub = Subject.from_model(hand)
    res = process_markers(short, sub, jobs=2)
    assert res.summary["parallel"] == {"jobs": 2, "blocks": 1}
    np.testing.assert_array_equal(res.table.angles, process_markers(short, sub).table.angles)


def test_block_bounds():
    assert blocks.block_bounds(10, 2, 3) == [(0, 3), (3, 6), (6, 9), (9, 10)]
    assert blocks.block_bounds(96_000, 2, 50_000) == [(0, 48_000), (48_000, 96_000)]
    b = blocks.block_bounds(1_728_000, 2, 50_000)
    assert len(b) == 36 and b[-1][1] == 1_728_000
    assert all(e - s == 48_000 for s, e in b)


@pytest.mark.parametrize("bad", [-1, 2.5, True, "2"])
def test_bad_jobs_rejected(hand, bad):
    X = hand.marker_positions_many(np.tile(hand.neutral(), (10, 1)))
    traj = MarkerTrajectories(X, hand.markerset.labels, RATE)
    with pytest.raises(ConfigError, match="jobs must be"):
        process_markers(traj, Subject.from_model(hand), jobs=bad)


def test_cli_jobs(hand, tmp_path, one_line_exit, capsys):
    import json

    from mocap2joints.cli import main

    traj, _, _ = trial(hand, 7)
    path = tmp_path / "t.trc"
    write_markers(path, traj.slice_frames(0, 2400))
    err = one_line_exit(["convert", path, "-o", tmp_path / "bad.csv", "--jobs", "-1"])
    assert "--jobs must be >= 0" in err and not (tmp_path / "bad.csv").exists()
    for jobs, out in (("1", "one.csv"), ("2", "two.csv"), ("0", "zero.csv")):
        assert main(["convert", str(path), "-o", str(tmp_path / out), "--no-plots",
                     "--jobs", jobs]) == 0
    capsys.readouterr()
    one = json.loads((tmp_path / "one.summary.json").read_text())
    two = json.loads((tmp_path / "two.summary.json").read_text())
    zero = json.loads((tmp_path / "zero.summary.json").read_text())
    assert "parallel" not in one and "parallel" not in zero  # 0 = this process, as for batch
    assert two["parallel"]["blocks"] == 2
    assert one["frames"] == two["frames"] == 2400
    assert one["converged_pct"] == two["converged_pct"]


def test_ik_stream_warm_state_continues_exactly(hand):
    """A stream created from another's warm_state continues it bit for bit."""
    from mocap2joints.errors import DimensionError
    from mocap2joints.ik.solver import IKStream

    traj, _, _ = trial(hand, 8)
    X = traj.positions[:400] - traj.positions[:400, :1]  # any frame will do for the solver
    one = IKStream(hand, 400, free_root=True)
    one.solve(0, X)
    a = IKStream(hand, 150, free_root=True)
    a.solve(0, X[:150])
    b = IKStream(hand, 250, free_root=True, warm_state=a.warm_state)
    b.solve(0, X[150:])
    whole = one.result().angles
    np.testing.assert_array_equal(whole, np.concatenate([a.result().angles, b.result().angles]))
    cold = IKStream(hand, 250, free_root=True)  # a cold start is not the same (can fail)
    cold.solve(0, X[150:])
    assert not np.array_equal(whole[150:], cold.result().angles)
    with pytest.raises(DimensionError, match="warm_state"):
        IKStream(hand, 10, warm_state=np.zeros(3))


NO_ROBUST = replace(Settings(), robust=RobustConfig(repair_swaps=False, reject_outliers=False))


def gappy_trial(model):
    """Gaps and spikes at the seams of CHUNK blocks (1200, 2400, 3600).

    Default gap settings at 480 Hz: gaps of <= 24 samples are filled; a spike is a
    single sample > 5 mm off its neighbours' midpoint (20 mm here).
    """
    traj, _, _ = trial(model, 11, artefacts=False)
    X = traj.positions.copy()
    names = list(model.marker_names)
    filled = {"M2": (1190, 1210),  # filled, across the seam at 1200
              "L2": (2391, 2413)}  # filled, across the seam and a block's filter margin
    long = {"R2": (2300, 2500), "T3": (3580, 3650)}  # not filled, across 2400 / 3600
    for k, (a, b) in {**filled, **long}.items():
        X[a:b, names.index(k)] = np.nan
    spikes = {"I2": 3599, "M1": 3600, "R1": 3601, "T2": 1199}  # at the seams
    for k, f in spikes.items():
        X[f, names.index(k)] += [0.02, 0.0, 0.0]
    return traj.replace(positions=X), filled, long, spikes


@pytest.mark.parametrize("settings", [Settings(), NO_ROBUST], ids=["robust", "no_robust"])
def test_gaps_and_spikes_across_seams(hand, settings):
    """Workers fill their own block's gaps: a gap or a spike at a seam, filled or too long,
    gives the whole recording's fill, flags and reports (synthetic truth and jobs=1)."""
    traj, filled, long, spikes = gappy_trial(hand)
    sub = Subject.from_model(hand)
    seq = process_markers(traj, sub, settings=settings, chunk_frames=CHUNK)
    par = process_markers(traj, sub, settings=settings, chunk_frames=CHUNK, jobs=2)
    assert par.summary["parallel"]["blocks"] == 4
    assert_parallel_equals_sequential(seq, par)
    for k, f in spikes.items():  # every injected spike found, and nothing else
        np.testing.assert_array_equal(par.gaps.spikes[k], [f])
    assert par.gaps.spikes_removed == len(spikes)
    assert par.gaps.samples_filled == sum(b - a for a, b in filled.values()) + len(spikes)
    for k, (a, b) in long.items():
        assert par.gaps[k].samples_unfilled == b - a
        assert par.gaps[k].longest_unfilled_gap_s == pytest.approx((b - a) / RATE)


class InProcessPool:
    """A pool that runs the calls in this process, in order (as ``LocalPool.run`` yields)."""

    def run(self, calls):
        for key, fn, args in calls:
            yield key, fn(*args)

    def abort(self):
        pass

    def close(self):
        pass


def test_in_process_pool_leaves_the_markers_alone(hand, monkeypatch):
    """Run in the parent itself, a block's window is a view of the parent's markers: it is
    copied before its spikes and gaps are cleaned (else the parent's gap report, made
    from those markers afterwards, would see them filled)."""
    import mocap2joints.pipeline as pipeline

    traj, filled, _, spikes = gappy_trial(hand)
    before = traj.positions.copy()
    sub = Subject.from_model(hand)
    seq = process_markers(traj, sub, settings=NO_ROBUST, chunk_frames=CHUNK)
    monkeypatch.setattr(pipeline, "start_pool", lambda jobs: InProcessPool())
    par = process_markers(traj, sub, settings=NO_ROBUST, chunk_frames=CHUNK, jobs=2)
    assert par.summary["parallel"]["blocks"] == 4
    np.testing.assert_array_equal(traj.positions, before)
    assert_parallel_equals_sequential(seq, par)
    assert par.gaps.samples_filled == sum(b - a for a, b in filled.values()) + len(spikes)


def test_gap_context_is_needed(hand, monkeypatch):
    """The oracle can fail: without the gap context around a block (fill_reach = 0) the
    filled gap that runs past block 1's filter margin is cut there and left unfilled."""
    traj, _, _, _ = gappy_trial(hand)
    sub = Subject.from_model(hand)
    monkeypatch.setattr(blocks, "fill_reach", lambda *a, **k: 0)
    seq = process_markers(traj, sub, settings=NO_ROBUST, chunk_frames=CHUNK)
    par = process_markers(traj, sub, settings=NO_ROBUST, chunk_frames=CHUNK, jobs=2)
    lost = seq.table.quality["filled"][2391:2400] - par.table.quality["filled"][2391:2400]
    assert (lost == 1).all()  # L2's fill, lost in block 1's part of the gap


def test_parse_threads_equal_one_thread(tmp_path, monkeypatch):
    """The parent of --jobs parses in threads: same values, same first error (line, column)."""
    import threading
    import time

    import mocap2joints.io.stream as stream
    from mocap2joints.errors import FileFormatError
    from mocap2joints.io import read_markers

    rng = np.random.default_rng(5)
    n, names = 6000, ["A", "B", "C"]
    X = rng.normal(0.0, 0.3, (n, 3, 3))
    path = tmp_path / "t.trc"
    write_markers(path, MarkerTrajectories(X, names, RATE))
    monkeypatch.setattr(stream.read_body, "__kwdefaults__",
                        {**stream.read_body.__kwdefaults__, "block_bytes": 20_000})
    one = read_markers(path)
    fast_block, threads = stream._fast_block, []

    def spy(*args, **kwargs):  # which thread parsed each block
        threads.append(threading.get_ident())
        time.sleep(0.01)  # the next block is submitted while this one is parsed
        return fast_block(*args, **kwargs)

    monkeypatch.setattr(stream, "_fast_block", spy)
    with stream.parse_threads(2):
        two = read_markers(path)
    assert len(threads) > 4  # (blocks of 20 kB)
    assert threading.get_ident() not in threads and len(set(threads)) == 2
    threads.clear()
    assert read_markers(path).n_frames == n  # without the context: in this thread
    assert set(threads) == {threading.get_ident()}
    np.testing.assert_array_equal(one.positions, two.positions)
    np.testing.assert_array_equal(one.time, two.time)
    lines = path.read_text().splitlines()
    for k in (4000, 5000):  # two bad cells: the first one is reported
        cells = lines[k].split("\t")
        cells[4] = "1.2.3"
        lines[k] = "\t".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError) as e1:
        read_markers(path)
    with stream.parse_threads(2), pytest.raises(FileFormatError) as e2:
        read_markers(path)
    assert (e2.value.line, e2.value.column) == (e1.value.line, e1.value.column) == (4001, 5)


def test_cli_jobs_bad_input_leaves_no_output(hand, tmp_path, one_line_exit):
    """A bad cell late in a long trial: --jobs 2 stops with one line, exit 2, nothing written."""
    traj, _, _ = trial(hand, 12)
    path = tmp_path / "bad.trc"
    write_markers(path, traj)
    lines = path.read_text().splitlines()
    k = len(lines) - 100
    cells = lines[k].split("\t")
    cells[10] = "x"
    lines[k] = "\t".join(cells)
    path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out" / "a.parquet"
    out.parent.mkdir()
    err = one_line_exit(["convert", path, "-o", out, "--jobs", "2"])
    assert f"line {k + 1}" in err and "not a number" in err
    assert list(out.parent.iterdir()) == []
