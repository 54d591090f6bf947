from dataclasses import FrozenInstanceError

import numpy as np
import pytest

from mocap2joints.angles import JointAngleTable
from mocap2joints.config import StaticConfig
from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import Mocap2JointsError
from mocap2joints.statics import StaticPostureError, static_posture

RATE = 100.0
NOISE = np.radians(0.5)


def _table(rng, duration=8.0, ramp_until=3.0, source="S01_T03"):
    """Ramp from 0 to the posture, then the posture + noise [rad]."""
    n = len(DOF_NAMES)
    t = np.arange(int(round(duration * RATE)) + 1) / RATE
    posture = rng.uniform(-0.3, 1.2, n)
    frac = np.clip(t / ramp_until, 0, 1)[:, None]
    angles = frac * posture + NOISE * rng.normal(size=(t.size, n))
    quality = {"converged": np.ones(t.size, bool), "rms_mm": np.full(t.size, 0.5)}
    return JointAngleTable(angles=angles, dof_names=DOF_NAMES, time=t, quality=quality,
                           meta={"source": source}), posture


def _oracle_indices(t, end, window, n):
    """Nearest frame to each of n equally spaced times, by brute force."""
    targets = [end - window + k * window / (n - 1) for k in range(n)]
    return np.array([int(np.argmin(np.abs(t - x))) for x in targets])


def test_mean_of_exactly_the_chosen_samples(rng):
    table, posture = _table(rng)
    sp = static_posture(table)
    idx = _oracle_indices(table.time, table.time[-1], 5.0, 50)
    np.testing.assert_array_equal(sp.indices, idx)
    np.testing.assert_allclose(sp.mean, table.angles[idx].mean(axis=0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(sp.sd, table.angles[idx].std(axis=0, ddof=1), atol=1e-15)
    assert sp.n_used == sp.n_requested == 50
    assert (sp.t_start, sp.t_end) == (pytest.approx(3.0), pytest.approx(8.0))
    # Noise-justified check against the true posture: 50 samples of 0.5 deg noise
    # -> standard error 0.07 deg; 5 standard errors.
    assert np.abs(sp.mean - posture).max() < 5 * NOISE / np.sqrt(50)
    assert sp.dof_names == DOF_NAMES


def test_spacing_is_window_over_n_minus_one(rng):
    table, _ = _table(rng, duration=10.0)
    sp = static_posture(table, config=StaticConfig(n_samples=21, window_s=4.0))
    dt = np.diff(table.time[sp.indices])
    # nearest-sample rounding moves each pick by at most half a frame
    assert np.all(np.abs(dt - 4.0 / 20) <= 1 / RATE + 1e-12)
    assert table.time[sp.indices[0]] == pytest.approx(6.0)
    assert table.time[sp.indices[-1]] == pytest.approx(10.0)


def test_hold_end_excludes_later_frames(rng):
    table, _ = _table(rng, duration=12.0)
    sp = static_posture(table, hold_end=9.0)
    idx = _oracle_indices(table.time, 9.0, 5.0, 50)
    np.testing.assert_array_equal(sp.indices, idx)
    assert table.time[sp.indices].max() <= 9.0 + 0.5 / RATE
    np.testing.assert_allclose(sp.mean, table.angles[idx].mean(axis=0), atol=1e-15)


def test_ramp_included_when_window_reaches_back(rng):
    # With the hold ending at 6 s the window starts at 1 s, inside the ramp: the
    # mean must follow the chosen samples, not the plateau.
    table, posture = _table(rng, duration=8.0)
    sp = static_posture(table, hold_end=6.0)
    idx = _oracle_indices(table.time, 6.0, 5.0, 50)
    np.testing.assert_allclose(sp.mean, table.angles[idx].mean(axis=0), atol=1e-15)
    assert np.abs(sp.mean - posture).max() > 0.05 * np.abs(posture).max()


def test_nan_and_unconverged_frames_skipped(rng):
    table, _ = _table(rng)
    idx = _oracle_indices(table.time, table.time[-1], 5.0, 50)
    angles = table.angles.copy()
    angles[idx[[3, 10, 11]], 4] = np.nan
    conv = table.quality["converged"].copy()
    conv[idx[[20, 40]]] = False
    table = table.replace(angles=angles, quality={**table.quality, "converged": conv})
    sp = static_posture(table)
    keep = np.setdiff1d(np.arange(50), [3, 10, 11, 20, 40])
    assert sp.n_used == 45 and sp.n_requested == 50
    np.testing.assert_array_equal(np.flatnonzero(sp.used), keep)
    np.testing.assert_allclose(sp.mean, table.angles[idx[keep]].mean(axis=0), atol=1e-15)
    assert np.isfinite(sp.mean).all()


def test_too_few_usable_samples(rng):
    table, _ = _table(rng)
    idx = _oracle_indices(table.time, table.time[-1], 5.0, 50)
    angles = table.angles.copy()
    angles[idx[:26]] = np.nan
    with pytest.raises(StaticPostureError, match="S01_T03.*24 of 50"):
        static_posture(table.replace(angles=angles))
    angles[idx[0]] = 0.0  # 25 of 50 usable: exactly half is enough
    assert static_posture(table.replace(angles=angles)).n_used == 25


def test_short_recording_is_an_error(rng):
    table, _ = _table(rng, duration=4.0)
    with pytest.raises(StaticPostureError, match="S01_T03") as exc:
        static_posture(table)
    assert isinstance(exc.value, Mocap2JointsError)
    with pytest.raises(StaticPostureError, match="shorter"):
        static_posture(_table(rng, duration=12.0)[0], hold_end=4.0)
    with pytest.raises(StaticPostureError, match="outside"):
        static_posture(_table(rng, duration=12.0)[0], hold_end=20.0)


def test_rate_too_low_for_distinct_samples(rng):
    table, _ = _table(rng)
    slow = table.replace(angles=table.angles[::20], time=table.time[::20],
                         quality={k: v[::20] for k, v in table.quality.items()})  # 5 Hz
    with pytest.raises(StaticPostureError, match="n_samples"):
        static_posture(slow)


def test_to_dict_in_degrees(rng):
    table, _ = _table(rng)
    sp = static_posture(table)
    d = sp.to_dict()
    assert d["units"] == "deg" and d["source"] == "S01_T03"
    assert list(d["mean"]) == list(DOF_NAMES)
    assert d["mean"]["IM"] == pytest.approx(np.degrees(sp.mean[DOF_NAMES.index("IM")]))
    assert d["sd"]["LP"] == pytest.approx(np.degrees(sp.sd[-1]))
    assert d["n_used"] == 50
    with pytest.raises(FrozenInstanceError):
        sp.n_used = 3
