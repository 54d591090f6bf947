"""``mocap2joints calibrate`` end to end: --rom, --window, --reference, --marker-sd-mm, --side.

Synthetic realistic subjects (:mod:`mocap2joints.synth.subjects`), noise-free markers
written to TRC files [mm, 6 decimals: 1e-6 mm rounding].
"""

import json

import numpy as np
import pytest
from conftest import distinct_rom_frames

from mocap2joints.calibration.subject import load_subject
from mocap2joints.cli import main
from mocap2joints.config import FilterConfig, Settings
from mocap2joints.io.markers import write_markers
from mocap2joints.pipeline import process_markers
from mocap2joints.synth.subjects import posture_frames, realistic_subject, reference_trial, rom_trial
from mocap2joints.trajectories import MarkerTrajectories

#: Posture changes are steps: no smoothing across them.
RAW = Settings(filter=FilterConfig(kind="none"))


def _files(tmp_path, side, seed=0):
    rng = np.random.default_rng(seed)
    subj = realistic_subject(rng, side=side)
    ref = reference_trial(subj, rng)
    rom = rom_trial(subj, rng, rate_hz=10.0, duration_s=10.0)
    post, q_rel = posture_frames(subj, np.random.default_rng(99), 15)
    # each posture held for 10 samples (the pipeline's spike removal sees a held pose)
    post = MarkerTrajectories(np.repeat(post.positions, 10, axis=0), post.names, 50.0)
    q_rel = np.repeat(q_rel, 10, axis=0)
    d = tmp_path / side
    d.mkdir()
    write_markers(d / "ref.trc", ref)
    write_markers(d / "rom.trc", rom)
    return d, post, q_rel


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """The same subject recorded as a right hand and as its mirror image (a left hand)."""
    tmp = tmp_path_factory.mktemp("cal")
    out = {}
    for side in ("right", "left"):
        d, post, q_rel = _files(tmp, side)
        rc = main(["calibrate", str(d / "ref.trc"), "--rom", str(d / "rom.trc"), "--side", side,
                   "--window", "0.2:1.2", "-o", str(d / "subject")])
        assert rc == 0
        out[side] = (d, post, q_rel)
    return out


def test_calibrate_cli_writes_subject_with_rom_frames_and_summary(both, capsys):
    d, post, q_rel = both["right"]
    cal = json.loads((d / "subject" / "calibration.json").read_text())
    assert cal["side"] == "right" and cal["frames"]["rom_trials"] == [str(d / "rom.trc")]
    # the default fits every usable frame (up to 500) but 10 held out; frames repeating
    # one already picked (the ROM trial rests at the reference between motions) are skipped
    used = {f["frame"] for f in cal["frames"]["used"]}
    held = {f["frame"] for f in cal["frames"]["held_out"]}
    assert len(used) == len(cal["frames"]["used"]) and not used & held
    assert cal["held_out"]["n_frames"] == len(held) == 10
    assert len(used) + len(held) == distinct_rom_frames(d / "rom.trc")
    assert cal["frames"]["reference"]["t0_s"] >= 0.2 and cal["frames"]["reference"]["t1_s"] <= 1.2
    assert cal["settings"]["calibration"]["reference"] == "natural"
    sub = load_subject(d / "subject")
    res = process_markers(post, sub, settings=RAW)
    err = np.rad2deg(np.sqrt(np.mean((res.table.angles - q_rel) ** 2)))
    assert err < 1.0, err  # measured 0.14 deg (seed 0)


def test_left_hand_matches_its_mirror_image(both):
    """Same DoF names and signs: a left hand gives the right hand's angles."""
    (dr, post_r, q_rel), (dl, post_l, _) = both["right"], both["left"]
    right, left = load_subject(dr / "subject"), load_subject(dl / "subject")
    assert left.side == "left" and right.side == "right"
    assert json.loads((dl / "subject" / "calibration.json").read_text())["side"] == "left"
    assert np.allclose(left.zero_offsets, right.zero_offsets, atol=1e-6)
    a_r = process_markers(post_r, right, settings=RAW).table.angles
    a_l = process_markers(post_l, left, settings=RAW).table.angles
    assert np.max(np.abs(np.rad2deg(a_l - a_r))) < 1e-3  # TRC rounding only
    # converting the left hand's recording with the right hand's subject is wrong
    # (robust IK may reject markers that fit nowhere: those DoFs are NaN, also not right)
    a_wrong = process_markers(post_l, right, settings=RAW).table.angles
    assert np.rad2deg(np.sqrt(np.nanmean((a_wrong - q_rel) ** 2))) > 5.0


def test_calibrate_cli_bad_window_and_options(tmp_path, capsys):
    d, _, _ = _files(tmp_path, "right", seed=1)
    assert main(["calibrate", str(d / "ref.trc"), "--window", "1.5", "-o",
                 str(tmp_path / "s")]) == 2
    assert "START:END" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
    rc = main(["calibrate", str(d / "ref.trc"), "--reference", "extended", "--marker-sd-mm",
               "0.3", "-o", str(tmp_path / "s2")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "hand scale" in out and "worst markers" in out and "flagged" in out
    cal = json.loads((tmp_path / "s2" / "calibration.json").read_text())
    assert cal["settings"]["calibration"]["marker_sd_mm"] == 0.3
    assert cal["reference_angles"]["prior"] == "extended"


def test_calibrate_never_writes_over_its_reference_trial(tmp_path, capsys):
    """The output guard sees REFERENCE_TRIAL and --rom (not the --reference prior name)."""
    out = tmp_path / "subj"
    out.mkdir()
    ref = out / "calibration.json"  # a trial file where an output will be written
    ref.write_text("x")
    rom = out / "model.urdf"
    rom.write_text("y")
    for argv in ([str(ref)], [str(tmp_path / "none.trc"), "--rom", str(rom)]):
        assert main(["calibrate", *argv, "-o", str(out), "--force"]) == 2
        assert "is the input" in capsys.readouterr().err
    assert ref.read_text() == "x" and rom.read_text() == "y"
