import numpy as np
import pytest
from scipy import signal

from mocap2joints.config import FilterConfig
from mocap2joints.errors import ConfigError
from mocap2joints.preprocess.filtering import butterworth, moving_average, smooth
from mocap2joints.trajectories import MarkerTrajectories

FS = 480.0


def _brute_ma(x, window, edge, min_fraction):
    """Loop oracle of the NaN-aware centred moving average (1-D)."""
    n_t = len(x)
    h = window // 2
    out = np.full(n_t, np.nan)
    for i in range(n_t):
        if np.isnan(x[i]):
            continue
        if edge == "shrink":
            k = min(h, i, n_t - 1 - i)
        else:
            if i - h < 0 or i + h > n_t - 1:
                continue
            k = h
        w = x[i - k:i + k + 1]
        meas = w[~np.isnan(w)]
        if len(meas) >= min_fraction * (2 * k + 1):
            out[i] = meas.mean()
    return out


def _fit_sine(y, f, n):
    """Least-squares amplitude and phase of y ~ a sin(w n) + b cos(w n) + c."""
    w = 2 * np.pi * f / FS
    A = np.column_stack([np.sin(w * n), np.cos(w * n), np.ones_like(n, dtype=float)])
    (a, b, _), *_ = np.linalg.lstsq(A, y, rcond=None)
    return np.hypot(a, b), np.arctan2(b, a)


# --------------------------------------------------------------- moving average
@pytest.mark.parametrize("window", [1, 5, 25, 101])
def test_ramp_exact_everywhere_with_shrink(window):
    i = np.arange(1000)
    x = 0.5 + 1e-3 * i
    y = moving_average(x, window=window)
    np.testing.assert_allclose(y, x, rtol=0, atol=1e-12)


def test_ramp_with_nan_edge():
    i = np.arange(300)
    x = -2.0 + 0.01 * i
    y = moving_average(x, window=11, edge="nan")
    assert np.isnan(y[:5]).all() and np.isnan(y[-5:]).all()
    np.testing.assert_allclose(y[5:-5], x[5:-5], rtol=0, atol=1e-12)


def test_shrink_window_at_edges_is_symmetric():
    x = np.array([0.0, 10.0, 2.0, 30.0, 4.0, 50.0, 6.0])
    y = moving_average(x, window=5)
    # half-widths 0, 1, 2, 2, 2, 1, 0
    expect = [0.0, 4.0, 46 / 5, 96 / 5, 92 / 5, 20.0, 6.0]
    np.testing.assert_allclose(y, expect, rtol=1e-15)


@pytest.mark.parametrize("f", [1.0, 5.0, 12.0, 30.0])
def test_sine_attenuation_factor(f):
    n_win = 25
    n = np.arange(4800)
    phase = 0.7
    x = 0.3 + np.sin(2 * np.pi * f * n / FS + phase)
    y = moving_average(x, window=n_win)
    # Real (signed) frequency response of the symmetric kernel; the brief's
    # attenuation factor is its absolute value.
    gain = np.sin(np.pi * f * n_win / FS) / (n_win * np.sin(np.pi * f / FS))
    h = n_win // 2
    expect = 0.3 + gain * np.sin(2 * np.pi * f * n / FS + phase)
    np.testing.assert_allclose(y[h:-h], expect[h:-h], rtol=0, atol=1e-12)
    assert abs(gain) == pytest.approx(
        abs(np.sin(np.pi * f * n_win / FS) / (n_win * np.sin(np.pi * f / FS))))
    if f == 30.0:
        assert gain < 0  # beyond the first null (19.2 Hz): inverted, still no lag


def test_chirp_cross_correlation_peaks_at_zero_lag():
    t = np.arange(int(10 * FS)) / FS
    x = signal.chirp(t, f0=0.5, t1=t[-1], f1=6.0)
    y = moving_average(x, window=25)
    lags = np.arange(-40, 41)
    core = slice(100, len(x) - 100)
    xc = [np.dot(x[core], np.roll(y, -k)[core]) for k in lags]
    assert lags[int(np.argmax(xc))] == 0
    # A trailing (causal) average of the same length would peak at +12.
    causal = np.convolve(x, np.ones(25) / 25)[:len(x)]
    xc_c = [np.dot(x[core], np.roll(causal, -k)[core]) for k in lags]
    assert lags[int(np.argmax(xc_c))] == 12


def test_step_half_crossing_unchanged():
    x = np.r_[np.zeros(500), np.ones(500)]
    y = moving_average(x, window=25)

    def crossing(v):
        k = int(np.flatnonzero(v >= 0.5)[0])
        return k - 1 + (0.5 - v[k - 1]) / (v[k] - v[k - 1])

    assert crossing(y) == pytest.approx(crossing(x), abs=1e-12)
    assert crossing(x) == pytest.approx(499.5)


def test_nan_gap_stays_and_does_not_spread():
    n = np.arange(2000)
    clean = np.sin(2 * np.pi * 3 * n / FS)
    x = clean.copy()
    x[500:520] = np.nan
    w, h = 25, 12
    y = moving_average(x, window=w)
    y_clean = moving_average(clean, window=w)
    assert np.isnan(y[500:520]).all()
    assert np.isfinite(np.delete(y, np.arange(500, 520))).all()
    far = np.ones(2000, bool)
    far[500 - h:520 + h] = False
    np.testing.assert_allclose(y[far], y_clean[far], rtol=0, atol=1e-13)
    np.testing.assert_allclose(y, _brute_ma(x, w, "shrink", 0.5), atol=1e-13, equal_nan=True)


@pytest.mark.parametrize("edge", ["shrink", "nan"])
@pytest.mark.parametrize("min_fraction", [0.2, 0.5, 1.0])
def test_matches_loop_oracle_on_sparse_data(rng, edge, min_fraction):
    x = rng.normal(size=(400, 3)) + 100.0
    x[rng.random((400, 3)) < 0.35] = np.nan
    y = moving_average(x, window=9, edge=edge, min_fraction=min_fraction)
    for c in range(3):
        ref = _brute_ma(x[:, c], 9, edge, min_fraction)
        np.testing.assert_allclose(y[:, c], ref, rtol=0, atol=1e-11, equal_nan=True)
    assert not np.isfinite(y[np.isnan(x)]).any()


def test_column_blocks_give_the_same_result(rng, monkeypatch):
    import mocap2joints.preprocess.filtering as filtering

    x = rng.normal(size=(500, 7))
    x[rng.random((500, 7)) < 0.1] = np.nan
    whole = moving_average(x, window=11)
    monkeypatch.setattr(filtering, "_BLOCK_VALUES", 1000)  # 2 columns per block
    np.testing.assert_array_equal(moving_average(x, window=11), whole)


def test_axis_and_shape(rng):
    x = rng.normal(size=(4, 300, 2))
    y = moving_average(x, window=7, axis=1)
    assert y.shape == x.shape
    ref = np.moveaxis(moving_average(np.moveaxis(x, 1, 0), window=7), 0, 1)
    np.testing.assert_array_equal(y, ref)


@pytest.mark.parametrize("bad", [0, 2, 24, -3, 3.0])
def test_bad_window_is_an_error(bad):
    with pytest.raises(ConfigError):
        moving_average(np.zeros(50), window=bad)


def test_constant_stays_constant():
    x = np.full((3000, 2), 1234.5678)
    np.testing.assert_allclose(moving_average(x, window=25), x, rtol=1e-14)
    np.testing.assert_allclose(butterworth(x, rate_hz=FS, cutoff_hz=6.0), x, rtol=1e-12)


def test_all_nan_column_and_empty():
    x = np.full((100, 2), np.nan)
    x[:, 0] = 1.0
    y = moving_average(x, window=5)
    assert np.isnan(y[:, 1]).all() and (y[:, 0] == 1.0).all()
    assert moving_average(np.zeros((0, 3)), window=5).shape == (0, 3)


# ---------------------------------------------------------------- butterworth
@pytest.mark.parametrize("f", [2.0, 6.0, 10.0])
def test_butterworth_zero_phase_and_squared_gain(f):
    fc, order = 6.0, 4
    n = np.arange(int(30 * FS))
    phase = 0.4
    x = np.sin(2 * np.pi * f * n / FS + phase)
    y = butterworth(x, rate_hz=FS, cutoff_hz=fc, order=order)
    core = slice(int(5 * FS), -int(5 * FS))  # start-up transients decayed
    amp_x, ph_x = _fit_sine(x[core], f, n[core])
    amp_y, ph_y = _fit_sine(y[core], f, n[core])
    # Bilinear-transform Butterworth: |H|^2 = 1 / (1 + (tan(w/2) / tan(wc/2))^(2N));
    # forward-backward filtering applies |H|^2 with zero phase.
    r = np.tan(np.pi * f / FS) / np.tan(np.pi * fc / FS)
    h2 = 1.0 / (1.0 + r ** (2 * order))
    assert amp_y / amp_x == pytest.approx(h2, rel=1e-6)
    assert abs(ph_y - ph_x) < 1e-6


def test_butterworth_segments_and_nan(rng):
    n = np.arange(3000)
    x = np.sin(2 * np.pi * 2 * n / FS) + 0.1 * rng.normal(size=3000)
    x[1000:1100] = np.nan
    x[1110:2000] = np.nan  # leaves a 10-sample segment 1100:1110
    # Three columns: two share x's pattern (filtered as a group), one is complete.
    xx = np.column_stack([x, 2 * x, np.nan_to_num(x)])
    y = butterworth(xx, rate_hz=FS, cutoff_hz=6.0)
    sos = signal.butter(4, 6.0, fs=FS, output="sos")
    np.testing.assert_array_equal(np.isnan(y), np.isnan(xx))
    for c in range(2):
        for s, e in [(0, 1000), (2000, 3000)]:
            ref = signal.sosfiltfilt(sos, xx[s:e, c])
            np.testing.assert_allclose(y[s:e, c], ref, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(y[1100:1110, c], xx[1100:1110, c])  # too short
    np.testing.assert_allclose(y[:, 2], signal.sosfiltfilt(sos, xx[:, 2]), atol=1e-13)


def test_butterworth_bad_cutoff():
    with pytest.raises(ConfigError):
        butterworth(np.zeros(100), rate_hz=100.0, cutoff_hz=60.0)


# --------------------------------------------------------------------- smooth
def _traj(rng, n_t=1000):
    t = np.arange(n_t) / FS
    pos = 0.1 * np.sin(2 * np.pi * 2 * t)[:, None, None] + rng.normal(scale=1e-3,
                                                                     size=(n_t, 3, 3))
    pos[100:110, 1] = np.nan
    filled = np.zeros((n_t, 3), bool)
    filled[200:205, 0] = True
    return MarkerTrajectories(positions=pos, names=("a", "b", "c"), rate_hz=FS,
                              filled=filled, meta={"source": "x"})


def test_smooth_moving_average(rng):
    traj = _traj(rng)
    cfg = FilterConfig(kind="moving_average", window_s=0.05)
    out = smooth(traj, config=cfg)
    w = cfg.window_for(FS)
    assert w == 25
    np.testing.assert_array_equal(out.positions, moving_average(traj.positions, window=w))
    meta = out.meta["filter"]
    assert meta["kind"] == "moving_average" and meta["window_samples"] == 25
    assert meta["window_s"] == pytest.approx(25 / FS) and meta["edge"] == "shrink"
    np.testing.assert_array_equal(out.missing, traj.missing)
    np.testing.assert_array_equal(out.filled, traj.filled)
    # noise sd 1 mm -> 1/sqrt(25) of it left around the (attenuated) sine
    gain = np.sin(np.pi * 2 * 25 / FS) / (25 * np.sin(np.pi * 2 / FS))
    resid = out.positions - gain * 0.1 * np.sin(2 * np.pi * 2 * traj.time)[:, None, None]
    # (away from the ends and from marker b's gap, where the window is one-sided)
    far = np.r_[50:80, 130:950]
    assert np.std(resid[far]) < 0.3e-3
    assert out.meta["source"] == "x"


def test_smooth_none_and_butterworth(rng):
    traj = _traj(rng)
    out = smooth(traj, config=FilterConfig(kind="none"))
    np.testing.assert_array_equal(out.positions, traj.positions)
    assert out.meta["filter"] == {"kind": "none"}
    out = smooth(traj, config=FilterConfig(kind="butterworth", cutoff_hz=8.0, order=2))
    ref = butterworth(traj.positions, rate_hz=FS, cutoff_hz=8.0, order=2)
    np.testing.assert_array_equal(out.positions, ref)
    assert out.meta["filter"]["kind"] == "butterworth"
    assert out.meta["filter"]["short_segments_unfiltered"] == 0
