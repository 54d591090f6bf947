import math
import time
from dataclasses import FrozenInstanceError

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from mocap2joints.config import GapConfig
from mocap2joints.preprocess.gaps import GapReport, fill_gaps, find_runs
from mocap2joints.trajectories import MarkerTrajectories

RATE = 480.0


def _traj(pos, rate=RATE, filled=None):
    return MarkerTrajectories(positions=pos, names=tuple(f"m{i}" for i in range(pos.shape[1])),
                              rate_hz=rate, filled=filled, meta={"source": "synthetic"})


def _cubic_signal(n_t, n_m, rng):
    """Per-coordinate cubic polynomials of the sample index [m]."""
    t = np.arange(n_t) / n_t
    c = rng.normal(size=(4, n_m, 3)) * 0.05
    return (c[0] + c[1] * t[:, None, None] + c[2] * t[:, None, None] ** 2
            + c[3] * t[:, None, None] ** 3)


def _reference_fill(pos, max_n, ctx, method):
    """Slow per-gap oracle: scipy spline/np.interp on the measured samples directly."""
    out = pos.copy()
    miss = np.isnan(pos[:, :, 0])
    n_t, n_m = miss.shape
    for m in range(n_m):
        i = 0
        while i < n_t:
            if not miss[i, m]:
                i += 1
                continue
            s = i
            while i < n_t and miss[i, m]:
                i += 1
            e = i
            if s == 0 or e == n_t or e - s > max_n:
                continue
            x = np.arange(s, e)
            left = [j for j in range(max(0, s - ctx), s) if not miss[j, m]]
            right = [j for j in range(e, min(n_t, e + ctx)) if not miss[j, m]]
            if method == "cubic" and len(left) >= 2 and len(right) >= 2:
                sup = np.array(left + right)
                out[s:e, m] = CubicSpline(sup, pos[sup, m])(x)
            else:
                for c in range(3):
                    out[s:e, m, c] = np.interp(x, [s - 1, e], pos[[s - 1, e], m, c])
    return out


def test_find_runs_matches_loop(rng):
    mask = rng.random((200, 4)) < 0.3
    col, start, stop = find_runs(mask)
    rebuilt = np.zeros_like(mask)
    for c, s, e in zip(col, start, stop, strict=True):
        assert not rebuilt[s:e, c].any()
        rebuilt[s:e, c] = True
        assert s == 0 or not mask[s - 1, c]
        assert e == mask.shape[0] or not mask[e, c]
    np.testing.assert_array_equal(rebuilt, mask)


def _runs_by_loop(mask):
    out = []
    for c in range(mask.shape[1]):
        t = 0
        while t < mask.shape[0]:
            if mask[t, c]:
                s = t
                while t < mask.shape[0] and mask[t, c]:
                    t += 1
                out.append((c, s, t))
            else:
                t += 1
    return out


@pytest.mark.parametrize("case", ["random", "strided", "fortran", "full", "empty", "no_frames",
                                  "one_frame"])
def test_find_runs_lists_runs_by_column_then_start(rng, case):
    """Oracle: the runs found by a plain loop, in the documented order."""
    mask = rng.random((300, 6)) < 0.4
    mask = {"random": mask, "strided": mask[::2, ::2], "fortran": np.asfortranarray(mask),
            "full": np.ones((50, 3), bool), "empty": np.zeros((50, 3), bool),
            "no_frames": np.zeros((0, 3), bool), "one_frame": np.array([[True, False, True]])
            }[case]
    got = list(zip(*(a.tolist() for a in find_runs(mask)), strict=True))
    assert got == _runs_by_loop(mask)


@pytest.mark.parametrize("method", ["cubic", "linear"])
def test_polynomial_reproduced_exactly(rng, method):
    # Not-a-knot cubic splines reproduce cubics, the linear fill reproduces lines.
    truth = _cubic_signal(2000, 3, rng)
    if method == "linear":
        t = np.arange(2000)[:, None, None]
        truth = 0.1 + 1e-4 * t * rng.normal(size=(1, 3, 3))
    pos = truth.copy()
    gaps = [(100, 105, 0), (500, 524, 1), (1200, 1201, 2), (1500, 1510, 0)]
    for s, e, m in gaps:
        pos[s:e, m] = np.nan
    out, report = fill_gaps(_traj(pos), config=GapConfig(method=method))
    np.testing.assert_allclose(out.positions, truth, rtol=0, atol=1e-12)
    expected = np.zeros((2000, 3), bool)
    for s, e, m in gaps:
        expected[s:e, m] = True
    np.testing.assert_array_equal(out.filled, expected)
    assert report.n_filled_gaps == len(gaps)
    assert report.samples_filled == sum(e - s for s, e, _ in gaps)


def test_measured_samples_untouched_and_input_not_modified(rng):
    pos = rng.normal(size=(600, 2, 3))
    pos[200:210, 0] = np.nan
    before = pos.copy()
    out, _ = fill_gaps(_traj(pos))
    measured = ~np.isnan(before[:, :, 0])
    np.testing.assert_array_equal(out.positions[measured], before[measured])
    np.testing.assert_array_equal(np.isnan(pos), np.isnan(before))


def test_gap_length_limit_and_edges(rng):
    truth = _cubic_signal(1000, 1, rng)
    cfg = GapConfig(max_gap_s=0.05)  # floor(0.05 * 480 + 1e-9) = 24 samples
    max_n = math.floor(0.05 * RATE + 1e-9)
    assert max_n == 24
    pos = truth.copy()
    pos[:7] = np.nan  # touches the start
    pos[100:100 + max_n] = np.nan  # exactly the limit -> filled
    pos[300:300 + max_n + 1] = np.nan  # one too long -> stays
    pos[990:] = np.nan  # touches the end
    out, report = fill_gaps(_traj(pos), config=cfg)
    assert np.isnan(out.positions[:7]).all()
    assert np.isnan(out.positions[300:300 + max_n + 1]).all()
    assert np.isnan(out.positions[990:]).all()
    assert np.isfinite(out.positions[100:100 + max_n]).all()
    assert not out.filled[:7].any() and not out.filled[300:325].any()
    st = report["m0"]
    assert (st.n_gaps, st.n_filled_gaps, st.samples_filled) == (4, 1, max_n)
    assert st.samples_unfilled == 7 + max_n + 1 + 10
    assert st.longest_unfilled_gap_s == pytest.approx((max_n + 1) / RATE)
    assert report.max_gap_samples == max_n


def test_zero_max_gap_disables(rng):
    pos = rng.normal(size=(100, 1, 3))
    pos[50:52] = np.nan
    out, report = fill_gaps(_traj(pos), config=GapConfig(max_gap_s=0))
    assert np.isnan(out.positions[50:52]).all()
    assert report.samples_filled == 0 and report.n_gaps == 1


def test_cubic_falls_back_to_linear_with_short_context(rng):
    truth = _cubic_signal(400, 1, rng) + 0.3 * np.sin(np.arange(400) / 7.0)[:, None, None]
    pos = truth.copy()
    pos[80:110] = np.nan  # too long: stays
    pos[111:115] = np.nan  # a single measured sample (110) within the left context
    out, _ = fill_gaps(_traj(pos), config=GapConfig(context_s=0.05))
    x = np.arange(111, 115)
    for c in range(3):
        lin = np.interp(x, [110, 115], truth[[110, 115], 0, c])
        np.testing.assert_allclose(out.positions[111:115, 0, c], lin, atol=1e-14)
    assert np.isnan(out.positions[80:110]).all()
    # A gap with a hole in its context: spline through the measured samples only.
    pos[200:205] = np.nan
    pos[207:210] = np.nan
    out, _ = fill_gaps(_traj(pos), config=GapConfig(context_s=0.05))
    ref = _reference_fill(pos, 24, 24, "cubic")
    np.testing.assert_allclose(out.positions, ref, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize("method", ["cubic", "linear"])
def test_random_gaps_match_slow_oracle(rng, method):
    n_t, n_m = 3000, 5
    t = np.arange(n_t) / RATE
    truth = (0.05 * np.sin(2 * np.pi * rng.uniform(0.5, 3, (1, n_m, 3)) * t[:, None, None])
             + rng.normal(size=(1, n_m, 3)))
    pos = truth.copy()
    for m in range(n_m):
        for _ in range(40):
            s = rng.integers(0, n_t - 1)
            pos[s:s + rng.integers(1, 35), m] = np.nan
    cfg = GapConfig(method=method, max_gap_s=0.05, context_s=0.03)
    out, report = fill_gaps(_traj(pos), config=cfg)
    ref = _reference_fill(pos, 24, math.floor(0.03 * RATE + 1e-9), method)
    np.testing.assert_allclose(out.positions, ref, rtol=0, atol=1e-12, equal_nan=True)
    newly = np.isnan(pos[:, :, 0]) & ~np.isnan(out.positions[:, :, 0])
    np.testing.assert_array_equal(out.filled, newly)
    assert report.samples_filled == newly.sum()
    assert report.samples_unfilled == np.isnan(out.positions[:, :, 0]).sum()
    # Filled values of a smooth signal are close to the truth: the linear
    # interpolation bound max|f''| h^2 / 8 (amplitude 0.05 m, <= 3 Hz, h <= 25
    # samples) holds for the linear fill and (much more than) for the cubic one.
    bound = 0.05 * (2 * np.pi * 3) ** 2 * (25 / RATE) ** 2 / 8
    err = np.abs(out.positions - truth)[newly]
    assert err.max() <= bound


def test_existing_filled_mask_is_ored(rng):
    pos = rng.normal(size=(300, 2, 3))
    pos[100:103, 1] = np.nan
    prior = np.zeros((300, 2), bool)
    prior[10:20, 0] = True
    out, _ = fill_gaps(_traj(pos, filled=prior))
    assert out.filled[10:20, 0].all() and out.filled[100:103, 1].all()
    assert out.filled.sum() == 13


def test_report_to_dict_and_meta(rng):
    pos = rng.normal(size=(500, 3, 3))
    pos[10:12, 0] = np.nan
    pos[400:480, 2] = np.nan
    out, report = fill_gaps(_traj(pos))
    assert isinstance(report, GapReport)
    d = report.to_dict()
    assert set(d["markers"]) == {"m0", "m1", "m2"}
    assert d["markers"]["m0"]["samples_filled"] == 2
    assert d["markers"]["m2"]["longest_unfilled_gap_s"] == pytest.approx(80 / RATE)
    assert d["totals"]["n_gaps"] == 2 and d["totals"]["n_filled_gaps"] == 1
    assert out.meta["gaps"]["samples_filled"] == 2
    assert out.meta["source"] == "synthetic"
    with pytest.raises(KeyError):
        report["nope"]
    with pytest.raises(FrozenInstanceError):  # frozen
        report.method = "x"


def test_no_gaps_and_all_missing(rng):
    pos = rng.normal(size=(50, 2, 3))
    pos[:, 1] = np.nan
    out, report = fill_gaps(_traj(pos))
    np.testing.assert_array_equal(out.positions[:, 0], pos[:, 0])
    assert np.isnan(out.positions[:, 1]).all()
    assert report["m0"].n_gaps == 0 and report["m1"].n_gaps == 1
    assert report["m1"].longest_unfilled_gap_s == pytest.approx(50 / RATE)


def test_long_trial_is_fast(rng):
    # 10 minutes at 480 Hz, 19 markers, ~1 % missing in short and long bursts.
    n_t, n_m = 288_000, 19
    pos = np.broadcast_to(np.sin(np.arange(n_t) / 500.0)[:, None, None], (n_t, n_m, 3)).copy()
    n_gap = 2000
    for m in range(n_m):
        starts = rng.integers(1, n_t - 60, n_gap)
        lens = rng.integers(1, 30, n_gap)
        for s, L in zip(starts, lens, strict=True):
            pos[s:s + L, m] = np.nan
    traj = _traj(pos)
    t0 = time.perf_counter()
    out, report = fill_gaps(traj)
    elapsed = time.perf_counter() - t0
    assert report.n_filled_gaps > 0.5 * report.n_gaps
    assert elapsed < 10.0, f"fill_gaps took {elapsed:.1f} s"


# ------------------------------------------------------------------ spikes
def _noisy_smooth(n_t, n_m, rng, rate=RATE, noise=0.5e-3):
    """Finger-like motion (5 cm, <= 2 Hz) plus ``noise`` sd per coordinate [m]."""
    t = np.arange(n_t) / rate
    f = rng.uniform(0.3, 2.0, (1, n_m, 3))
    clean = 0.05 * np.sin(2 * np.pi * f * t[:, None, None] + rng.uniform(0, 6, (1, n_m, 3)))
    return clean + rng.normal(0.0, noise, clean.shape)


def _spike(rng, mm):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v) * mm * 1e-3


def _found(report):
    return {(n, int(f)) for n, fr in zip(report.names, report.frames, strict=True) for f in fr}


@pytest.mark.parametrize("profile, n_grasps, n_validation", [("full", 4, 2), ("sample", 24, 18)])
def test_synthetic_outliers_found_exactly(profile, n_grasps, n_validation):
    """Every injected outlier and nothing else; none at all once they are taken out.

    0.5 mm noise gives the midpoint residual an sd of 0.61 mm per coordinate (the
    largest on millions of clean samples: ~3.5 mm), motion adds at most ~1.2 mm at
    48 Hz: a clean sample past 5 mm has probability ~1e-14.  The outliers are 10-20 mm
    with both neighbours measured (synth.trials.corrupt_markers).
    """
    from mocap2joints.preprocess.gaps import remove_spikes
    from mocap2joints.synth import synthesize

    n_out = n_clean = 0
    for seed in range(3):
        ds = synthesize(seed, profile, n_grasps=n_grasps, n_validation=n_validation)
        for tr in ds.trials:
            truth = {(o.marker, o.frame) for o in tr.outliers}
            _, report = remove_spikes(tr.markers)
            assert _found(report) == truth, (seed, tr.trial)
            n_out += len(truth)
            pos = tr.markers.positions.copy()
            for o in tr.outliers:
                pos[o.frame, tr.markers.names.index(o.marker)] -= o.displacement
            _, clean = remove_spikes(tr.markers.replace(positions=pos))
            assert clean.total == 0, (seed, tr.trial, _found(clean))
            n_clean += int(np.isfinite(pos[:, :, 0]).sum())
    assert n_out >= 20 and n_clean > 500_000  # the check has teeth


@pytest.mark.parametrize("rate", [480.0, 48.0])
def test_spike_signature_neighbours_steps_and_gap_edges(rng, rate):
    from mocap2joints.preprocess.gaps import remove_spikes

    pos = _noisy_smooth(1000, 1, rng, rate=rate, noise=0.5e-3)
    m = 0
    expected = set()
    pos[100, m] += _spike(rng, 30)   # neighbours 15 mm off the midpoint: not spikes
    expected.add(100)
    pos[201:205, m] = np.nan
    pos[200, m] += _spike(rng, 30)   # right neighbour missing: not tested, and its
    #                                  left neighbour (15 mm) is not taken for it
    pos[302:310, m] = np.nan
    pos[300, m] += _spike(rng, 12)   # x[302] missing: one side's signature suffices
    expected.add(300)
    pos[0, m] += _spike(rng, 30)     # the ends have one neighbour
    pos[-1, m] += _spike(rng, 30)
    pos[400:, m] += _spike(rng, 30)  # a step (a swap that persists): not a spike
    pos[500, m] += _spike(rng, 3)    # below the threshold
    pos[600, m] += _spike(rng, 8)
    expected.add(600)
    pos[700, m] += _spike(rng, 20)   # two spikes 2 samples apart: documented as left
    pos[702, m] += _spike(rng, 20)   # in -- but the sample between is not removed
    _, report = remove_spikes(_traj(pos, rate=rate))
    found = set(report["m0"].tolist())
    assert found - {700, 702} == expected
    # without the neighbour signature the 30 mm spikes' neighbours would be removed
    r = pos[1:-1] - 0.5 * (pos[:-2] + pos[2:])
    assert np.linalg.norm(r[[98, 100, 198], m], axis=-1).min() > 10e-3


def test_spikes_removed_then_filled_and_reported(rng):
    from mocap2joints.preprocess.gaps import SpikeReport, remove_spikes

    truth = _noisy_smooth(2000, 3, rng, noise=0.0)
    pos = truth.copy()
    pos[500:503, 2] = np.nan
    spikes = {(0, 100), (0, 900), (2, 1500)}
    for m, f in spikes:
        pos[f, m] += _spike(rng, 15)
    traj = _traj(pos)
    clean, report = remove_spikes(traj)
    assert isinstance(report, SpikeReport)
    assert report.counts == {"m0": 2, "m1": 0, "m2": 1} and report.total == 3
    np.testing.assert_array_equal(report["m0"], [100, 900])
    with pytest.raises(KeyError, match="no marker"):
        report["nope"]
    assert np.isnan(clean.positions[100, 0]).all() and clean.meta["spikes"]["spikes_removed"] == 3
    np.testing.assert_array_equal(traj.positions, pos)  # input untouched (copied)
    out, gaps = fill_gaps(clean, spikes=report)
    # removed samples are 1-sample gaps: filled (cubic through the clean signal) and flagged
    for m, f in spikes:
        assert out.filled[f, m]
        np.testing.assert_allclose(out.positions[f, m], truth[f, m], atol=1e-8)
    assert out.filled.sum() == 3 + 3
    d = gaps.to_dict()
    assert d["max_spike_mm"] == 5.0 and d["totals"]["spikes_removed"] == 3
    assert [d["markers"][n]["spikes_removed"] for n in ("m0", "m1", "m2")] == [2, 0, 1]
    assert gaps.spikes_removed == 3 and out.meta["gaps"]["spikes_removed"] == 3
    # without a spike report the counts read 0 (nothing looked for)
    assert fill_gaps(clean)[1].to_dict()["totals"]["spikes_removed"] == 0


def test_spike_removal_disabled_and_inplace(rng):
    from mocap2joints.errors import ConfigError
    from mocap2joints.preprocess.gaps import remove_spikes

    pos = _noisy_smooth(500, 2, rng)
    pos[250, 1] += _spike(rng, 20)
    traj = _traj(pos)
    for off in (None, 0, 0.0):
        out, report = remove_spikes(traj, config=GapConfig(max_spike_mm=off))
        assert report.total == 0 and report.max_spike_mm is None
        assert out.positions is traj.positions
    copy, rc = remove_spikes(traj)
    assert rc.total == 1 and copy.positions is not traj.positions
    mine = traj.replace(positions=pos.copy())
    same, ri = remove_spikes(mine, inplace=True)
    assert same.positions is mine.positions and np.isnan(mine.positions[250, 1]).all()
    np.testing.assert_array_equal(same.positions, copy.positions)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ConfigError, match="max_spike_mm"):
            GapConfig(max_spike_mm=bad)


def test_spike_detection_small_temporaries_and_fast(rng):
    """Marker by marker: peak extra memory ~1.3x one marker's (T, 3), O(T) time."""
    import tracemalloc

    from mocap2joints.preprocess.gaps import remove_spikes

    n_t, n_m = 200_000, 19
    pos = np.broadcast_to(np.sin(np.arange(n_t) / 500.0)[:, None, None], (n_t, n_m, 3)).copy()
    pos[rng.integers(2, n_t - 2, 50), rng.integers(0, n_m, 50)] += 0.02
    traj = _traj(pos)
    tracemalloc.start()
    t0 = time.perf_counter()
    _, report = remove_spikes(traj, inplace=True)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert 40 <= report.total <= 50  # (random frames may coincide or sit 1-2 apart)
    assert peak < 2 * n_t * 3 * 8, f"peak {peak / 1e6:.1f} MB"
    assert elapsed < 5.0, f"remove_spikes took {elapsed:.1f} s"


def test_cubic_weights_are_scipys_not_a_knot_spline(rng):
    # the gap filler builds the not-a-knot spline itself (scipy.interpolate costs
    # ~0.4 s to import); scipy's CubicSpline of the unit vectors is the oracle
    from mocap2joints.preprocess.gaps import _weights

    for _ in range(300):
        n_left, n_right, length = rng.integers(2, 5), rng.integers(2, 5), int(rng.integers(1, 40))
        left = -1 - np.sort(rng.choice(np.arange(0, 12), n_left, replace=False))[::-1] + 0
        left[-1] = -1
        left = np.unique(left)
        right = np.unique(np.concatenate([[length], length + rng.choice(np.arange(1, 12),
                                                                         n_right - 1,
                                                                         replace=False)]))
        off = tuple(int(v) for v in np.concatenate([left, right]))
        if len(off) < 4 or sum(v < 0 for v in off) < 2:
            continue
        ref = CubicSpline(np.array(off, float), np.eye(len(off)), bc_type="not-a-knot")(
            np.arange(length, dtype=float))
        np.testing.assert_allclose(_weights(length, off, True), ref, rtol=0, atol=1e-12)
