"""``view`` shows robust IK's flags: rejected samples and repaired label swaps per marker.

Truth: a synthetic 120 Hz trial with an injected swap of I2 and I3 for 0.3 s and a
4-frame 25 mm ghost on R3 (``view_fixtures.make_robust_trial``, built as
tests/test_robust.py builds them).  Oracles: the injected artefacts, the noise-free
positions, and the pipeline's own outputs for the same file (the per-frame quality
columns ``rejected`` / ``swapped`` / ``at_limit`` and the summary), which the view does not
read when it solves (it reads the table's per-marker ``robust_flags``).
"""

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("plotly", reason="the [viz] extra (plotly) is not installed")

from view_fixtures import (  # noqa: E402
    GHOST_FRAMES,
    GHOST_MARKER,
    SWAP_FRAMES,
    SWAP_PAIR,
    make_robust_trial,
)

from mocap2joints.config import QualityConfig, Settings  # noqa: E402
from mocap2joints.evaluation import view as V  # noqa: E402
from mocap2joints.io import read_angle_table, read_markers, write_angle_table  # noqa: E402
from mocap2joints.pipeline import process_markers  # noqa: E402

REJ = V.STATE_CODES["rejected"]
# the pipeline's residual p50 here is ~0.25 mm (0.5 mm marker noise): a 0.1 mm limit
# makes the trial poor, so that the status and its reason have something to show
STRICT = replace(Settings(), quality=QualityConfig(max_rms_p50_mm=0.1))


@pytest.fixture(scope="module")
def robust_trial(tmp_path_factory):
    a = make_robust_trial(tmp_path_factory.mktemp("robust_view"))
    a["result"] = process_markers(read_markers(a["path"]), a["subject"], settings=STRICT)
    a["view"] = V.build_view(a["path"], a["subject"], settings=STRICT)
    return a


def test_swap_and_ghost_marked_per_marker_as_the_pipeline_found_them(robust_trial):
    v, res = robust_trial["view"], robust_trial["result"]
    names = v.marker_names
    i, j = sorted(names.index(n) for n in SWAP_PAIR)
    g = names.index(GHOST_MARKER)
    shown = {int(f): k for k, f in enumerate(v.frames)}
    # every ghost frame and the first swapped frame are among the frames shown
    assert all(f in shown for f in range(GHOST_FRAMES.start, GHOST_FRAMES.stop))
    assert SWAP_FRAMES.start in shown
    # per marker vs the pipeline's per-frame columns (another output than the view reads)
    q = res.table.quality
    has_swap = (v.swap_pair >= 0).all(axis=1)
    assert np.array_equal(has_swap, np.asarray(q["swapped"], bool)[v.frames])
    assert (v.swap_pair[has_swap] == (i, j)).all()
    assert np.array_equal((v.state == REJ).sum(axis=1), np.asarray(q["rejected"])[v.frames])
    # ... and vs the injected truth (the swap's edges within 2 frames, as test_robust)
    core = range(SWAP_FRAMES.start + 2, SWAP_FRAMES.stop - 2)
    assert all(has_swap[shown[f]] for f in core if f in shown)
    assert not any(has_swap[k] for k, f in enumerate(v.frames)
                   if not SWAP_FRAMES.start - 2 <= f < SWAP_FRAMES.stop + 2)
    for f in range(GHOST_FRAMES.start, GHOST_FRAMES.stop):
        assert v.state[shown[f], g] == REJ
    rej_k, rej_m = np.nonzero(v.state == REJ)
    assert set(rej_m.tolist()) == {g}
    assert all(GHOST_FRAMES.start - 2 <= v.frames[k] < GHOST_FRAMES.stop + 2 for k in rej_k)
    # drawn where the IK used them: a swapped marker at its own (true) position, the
    # rejected ghost at its raw position, 25 mm off (TRC keeps ~1e-6 mm)
    clean = robust_trial["clean"]
    ks = np.flatnonzero(has_swap)
    err = np.linalg.norm(v.measured[ks][:, [i, j]] - clean[v.frames[ks]][:, [i, j]], axis=2)
    assert err.max() < 1e-8, err.max()
    off = 1e3 * np.linalg.norm(v.measured[rej_k, g] - clean[v.frames[rej_k], g], axis=1)
    assert np.allclose(off, 25.0, atol=1e-5), off
    # the page gets the same (one list of swapped displayed frames)
    p = V.page_payload(v)
    assert p["swaps"]["k"] == ks.tolist()
    assert set(p["swaps"]["a"]) == {i} and set(p["swaps"]["b"]) == {j}
    assert p["state_codes"]["rejected"] == REJ


def test_flag_strip_and_header_are_the_pipelines(robust_trial):
    v, res = robust_trial["view"], robust_trial["result"]
    t, s = res.table.time, res.summary
    dt = t[1] - t[0]
    (a, b), = v.events["swapped"]  # one run, at the trial's full rate
    span = s["robust"]["swaps"][0]["frames"]
    assert a == pytest.approx(t[span[0]]) and b == pytest.approx(t[span[1] - 1] + dt)
    (a, b), = v.events["rejected"]
    assert a == pytest.approx(t[GHOST_FRAMES.start]) and b == pytest.approx(
        t[GHOST_FRAMES.stop - 1] + dt)
    n_limit = int((np.asarray(res.table.quality["at_limit"]) > 0).sum())
    assert sum(round((b - a) / dt) for a, b in v.events["at_limit"]) == n_limit
    info = v.info
    assert info["status"] == s["status"] == "poor"
    assert info["status_reasons"] == s["quality"]["reasons"]
    assert any("p50" in r for r in info["status_reasons"])
    assert info["swaps"] == len(s["robust"]["swaps"]) == 1
    assert info["swap_pairs"] == [" <-> ".join(SWAP_PAIR)]
    assert info["swapped_frames"] == s["robust"]["swapped_frames"]
    assert abs(info["swapped_frames"] - (SWAP_FRAMES.stop - SWAP_FRAMES.start)) <= 4
    assert info["rejected_samples"] == sum(s["robust"]["rejected_samples"].values()) >= 4
    assert info["at_limit_frames"] == s["at_limit_frames"]
    assert info["per_marker_flags"] is True


def test_angle_table_gives_the_same_flags(robust_trial, tmp_path):
    """``--angles`` (convert's CSV): same per-marker flags, strip, status and residuals."""
    v, res = robust_trial["view"], robust_trial["result"]
    path, subject = robust_trial["path"], robust_trial["subject"]
    write_angle_table(tmp_path / "a.csv", res.table)
    table = read_angle_table(tmp_path / "a.csv")
    given = V.build_view(path, subject, settings=STRICT, angles=table)
    assert np.array_equal(given.frames, v.frames) and np.array_equal(given.state, v.state)
    assert np.array_equal(given.swap_pair, v.swap_pair)
    for key in ("rejected", "swapped", "at_limit"):
        assert given.events[key] == v.events[key], key
    for key in ("status", "status_reasons", "swaps", "swap_pairs", "swapped_frames",
                "rejected_samples", "rejected_frames", "at_limit_frames"):
        assert given.info[key] == v.info[key], key
    # the markers the IK saw are rebuilt as the pipeline built them (swap exchanged
    # back, rejected samples refilled in the capture frame): the residuals agree (CSV: 1e-6
    # deg); without the exchange the swapped markers are 37 mm off, without the refill
    # the ghost's 13 mm (measured by removing each step)
    r, ref = given.residual_mm, v.residual_mm
    assert np.array_equal(np.isnan(r), np.isnan(ref)) and np.nanmax(np.abs(r - ref)) < 1e-4

    # a table without the per-marker record (older convert): the per-frame rows stay
    old = table.replace(meta={k: x for k, x in table.meta.items() if k != "robust_flags"})
    bare = V.build_view(path, subject, settings=STRICT, angles=old)
    assert not (bare.state == REJ).any() and (bare.swap_pair < 0).all()
    assert bare.info["per_marker_flags"] is False and bare.info["swaps"] is None
    assert bare.info["rejected_samples"] == v.info["rejected_samples"]
    assert bare.events["swapped"] == v.events["swapped"]
    # .mot: no quality columns -> nothing claimed
    write_angle_table(tmp_path / "a.mot", res.table)
    mot = V.build_view(path, subject, settings=STRICT, angles=read_angle_table(tmp_path / "a.mot"))
    assert mot.info["status"] is None and mot.info["rejected_samples"] is None
    assert mot.events["swapped"] is None and V.page_payload(mot)["events"]["at_limit"] is None
