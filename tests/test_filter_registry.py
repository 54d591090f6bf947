"""The filter registry: one register_filter call makes a new kind usable everywhere."""

import argparse
from dataclasses import replace

import numpy as np
import pytest
from test_pipeline_chunks import RATE, assert_same_result, trial

from mocap2joints.calibration.subject import Subject
from mocap2joints.cli.common import add_processing_options, settings_from_args
from mocap2joints.config import FilterConfig, PalmConfig, Settings
from mocap2joints.errors import ConfigError
from mocap2joints.pipeline import process_markers
from mocap2joints.preprocess import filtering
from mocap2joints.preprocess.filtering import FILTERS, chunk_margin, register_filter, smooth
from mocap2joints.trajectories import MarkerTrajectories

NAME = "binomial3"


def _binomial3(positions, *, rate_hz, config):
    """(x[i-1] + 2 x[i] + x[i+1]) / 4; identity at the ends; NaN spreads to neighbours."""
    out = positions.copy()
    out[1:-1] = 0.25 * (positions[:-2] + 2.0 * positions[1:-1] + positions[2:])
    return out, {"taps": [0.25, 0.5, 0.25]}


@pytest.fixture
def binomial3():
    register_filter(NAME, _binomial3, 1)
    yield NAME
    FILTERS.pop(NAME)


def test_builtin_kinds_are_the_registry():
    assert list(FILTERS) == ["moving_average", "butterworth", "none"]


def test_unknown_kind_one_line_error_lists_the_registry(binomial3):
    with pytest.raises(ConfigError) as e:
        FilterConfig(kind="savgol")
    msg = str(e.value)
    assert "\n" not in msg and "'savgol'" in msg
    assert "valid: moving_average, butterworth, none, binomial3" in msg
    with pytest.raises(ConfigError, match="unknown filter kind 'savgol'"):
        Settings.from_dict({"filter": {"kind": "savgol"}})


def test_registered_filter_usable_through_config_smooth_and_margin(binomial3, rng):
    x = rng.normal(size=(50, 2, 3))
    x[20, 1] = np.nan
    filled = np.zeros((50, 2), bool)
    filled[[19, 30], 1] = True
    traj = MarkerTrajectories(x, ("a", "b"), RATE, filled=filled, meta={"source": "s"})
    cfg = FilterConfig(kind=binomial3)
    out = smooth(traj, config=cfg)
    # independent loop oracle
    ref = x.copy()
    for i in range(1, 49):
        ref[i] = (x[i - 1] + 2 * x[i] + x[i + 1]) / 4
    np.testing.assert_allclose(out.positions, ref, rtol=0, atol=1e-15)
    assert np.isnan(out.positions[19:22, 1]).all() and not np.isnan(out.positions[:, 0]).any()
    assert out.meta["filter"] == {"kind": NAME, "taps": [0.25, 0.5, 0.25]}
    assert out.meta["source"] == "s"
    # sample 19 became missing: it loses its filled flag; 30 keeps it
    assert not out.filled[19, 1] and out.filled[30, 1]
    assert chunk_margin(cfg, RATE) == 1
    # gone from the registry: refused again
    FILTERS.pop(NAME)
    try:
        with pytest.raises(ConfigError, match="unknown filter kind"):
            FilterConfig(kind=NAME)
    finally:
        register_filter(NAME, _binomial3, 1)


def test_register_filter_refuses_bad_entries(binomial3):
    with pytest.raises(ConfigError, match="already registered"):
        register_filter(NAME, _binomial3, 1)
    with pytest.raises(ConfigError, match="margin"):
        register_filter("other", _binomial3, -1)
    with pytest.raises(ConfigError, match="callable"):
        register_filter("other", "not a function", 0)
    with pytest.raises(ConfigError, match="identifier"):
        register_filter("has space", _binomial3, 0)
    assert "other" not in FILTERS


def test_cli_filter_choices_come_from_the_registry(binomial3):
    p = argparse.ArgumentParser()
    add_processing_options(p)
    args = p.parse_args(["--filter", NAME])
    assert settings_from_args(args).filter.kind == NAME
    with pytest.raises(SystemExit):  # "none" is --no-filter, not a --filter choice
        p.parse_args(["--filter", "none"])


def test_registered_filter_blockwise_pipeline_equals_whole(binomial3, hand, rng):
    """The pipeline runs the new kind in blocks with its registered margin."""
    traj = trial(hand, rng)
    s = Settings()  # (no repairs: their context would hide the filter's margin)
    settings = replace(s, filter=FilterConfig(kind=binomial3), palm=PalmConfig(method="kabsch"),
                       robust=replace(s.robust, repair_swaps=False, reject_outliers=False))
    subject = Subject.from_model(hand)
    whole = process_markers(traj, subject, settings=settings, chunk_frames=10 * len(traj.positions))
    assert whole.table.meta["filter"]["kind"] == NAME
    blocks = process_markers(traj, subject, settings=settings, chunk_frames=333)
    assert_same_result(whole, blocks)
    # and the margin is what makes it so (this test can fail): without it, blocks differ
    orig = filtering.FILTERS[NAME]
    filtering.FILTERS[NAME] = replace(orig, margin=lambda config, rate: 0)
    try:
        short = process_markers(traj, subject, settings=settings, chunk_frames=333)
    finally:
        filtering.FILTERS[NAME] = orig
    assert np.nanmax(np.abs(whole.table.angles - short.table.angles)) > 0


def test_whole_meta_is_counted_over_the_recording_not_the_first_block(hand, rng):
    """A filter's whole-recording statistics (Butterworth: short runs) see every block."""
    def frames(valid, *, rate_hz, config):
        return {"frames": int(valid.shape[0]), "measured": int(valid.sum())}

    register_filter("counted", _binomial3, 1, whole_meta=frames)
    try:
        traj = trial(hand, rng, n=800)
        s = Settings()
        settings = replace(s, filter=FilterConfig(kind="counted"), palm=PalmConfig("kabsch"),
                           robust=replace(s.robust, repair_swaps=False, reject_outliers=False))
        subject = Subject.from_model(hand)
        whole = process_markers(traj, subject, settings=settings, chunk_frames=10_000)
        blocks = process_markers(traj, subject, settings=settings, chunk_frames=150)
    finally:
        FILTERS.pop("counted")
    meta = blocks.table.meta["filter"]
    assert meta["kind"] == "counted" and meta["taps"] == [0.25, 0.5, 0.25]
    assert meta["frames"] == 800
    assert whole.table.meta["filter"] == meta
