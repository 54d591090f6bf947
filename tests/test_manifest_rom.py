"""Manifest role ``rom`` and column ``window``: a dataset without a separate static trial.

SYNTHETIC realistic subject (:mod:`mocap2joints.synth.subjects`): one trial opens with
1.5 s at rest (the reference window ``0:1``), then a range of motion; noise-free markers.
"""

import json

import numpy as np
import pytest
from conftest import distinct_rom_frames

from mocap2joints.dataset.batch import run_batch
from mocap2joints.dataset.manifest import load_dataset
from mocap2joints.errors import DatasetError
from mocap2joints.io.markers import write_markers
from mocap2joints.synth.subjects import realistic_subject, rest_then_rom_trial, rom_trial


def test_batch_calibrates_from_an_opening_window_and_a_rom_trial(tmp_path):
    rng = np.random.default_rng(4)
    subj = realistic_subject(rng)
    trial, Q = rest_then_rom_trial(subj, rng, rate_hz=20.0)
    (tmp_path / "s01").mkdir()
    write_markers(tmp_path / "s01" / "t01.trc", trial)
    write_markers(tmp_path / "s01" / "rom.trc", rom_trial(subj, rng, rate_hz=10.0))
    (tmp_path / "manifest.csv").write_text(
        "subject,trial,file,role,object,window\n"
        "s01,s01_ref,s01/t01.trc,reference,,0:1\n"
        "s01,s01_rom,s01/rom.trc,rom,,\n"
        "s01,s01_t01,s01/t01.trc,grasp,mug,\n")
    ds = load_dataset(tmp_path)
    sub = ds.subject("s01")
    assert sub.reference.window == (0.0, 1.0) and [r.trial for r in sub.rom] == ["s01_rom"]
    rep = run_batch(tmp_path, tmp_path / "out", jobs=0, progress=False)
    assert rep.failed == 0 and rep.subjects_calibrated == 1
    cal = json.loads((tmp_path / "out" / "subjects" / "s01" / "calibration.json").read_text())
    # every distinct frame of the 100-frame ROM trial off the rest pose, 10 held out
    assert cal["frames"]["reference"]["t1_s"] <= 1.0 and cal["held_out"]["n_frames"] == 10
    picked = [f["frame"] for f in cal["frames"]["used"] + cal["frames"]["held_out"]]
    n_rom = distinct_rom_frames(tmp_path / "s01" / "rom.trc")
    assert 0 not in picked and len(set(picked)) == len(picked) == n_rom
    assert cal["frames"]["rom_trials"] == [str(tmp_path / "s01" / "rom.trc")]
    q_ref = np.array([cal["zero_offsets"]["rad"][d] for d in cal["zero_offsets"]["dof_names"]])
    # measured: max 4.5 deg (MP; TI 3.9): a link with one marker trades the marker's
    # offset against the zero angle, which leaves the relative output angles unchanged
    assert np.rad2deg(np.max(np.abs(q_ref - subj.q_ref))) < 6.0
    # the trial (rest, then motion) converted against the truth, relative to the rest pose
    from mocap2joints.io.tables import read_angle_table

    table = read_angle_table(tmp_path / "out" / "trials" / "s01_t01.csv")
    err = np.rad2deg(table.angles - (Q - subj.q_ref))
    assert np.sqrt(np.nanmean(err ** 2)) < 0.5  # measured 0.06 deg


@pytest.mark.parametrize("rows, message", [
    ("s01,s01_ref,t.trc,reference,,0:1\ns01,s01_g,t.trc,grasp,,0:1\n", "reference rows only"),
    ("s01,s01_ref,t.trc,reference,,1\n", "START:END"),
    ("s01,s01_ref,t.trc,reference,,2:1\n", "START < END"),
])
def test_window_column_errors_name_the_line(tmp_path, rows, message):
    (tmp_path / "t.trc").write_text("x")
    (tmp_path / "manifest.csv").write_text("subject,trial,file,role,object,window\n" + rows)
    with pytest.raises(DatasetError, match=message) as ei:
        load_dataset(tmp_path)
    assert "line " in str(ei.value)


@pytest.mark.parametrize("rows, message, line", [
    ("s01,s01_ref,t.trc,reference,sinister\n", "unknown side 'sinister'", 2),
    ("s01,s01_ref,t.trc,reference,left\ns01,s01_g,t.trc,grasp,right\n", "conflicting sides", 3),
])
def test_side_column_errors_name_the_line(tmp_path, rows, message, line):
    (tmp_path / "t.trc").write_text("x")
    (tmp_path / "manifest.csv").write_text("subject,trial,file,role,side\n" + rows)
    with pytest.raises(DatasetError, match=message) as ei:
        load_dataset(tmp_path)
    assert f"line {line}:" in str(ei.value)


def test_side_column_is_per_subject_default_right(tmp_path):
    (tmp_path / "t.trc").write_text("x")
    (tmp_path / "manifest.csv").write_text(
        "subject,trial,file,role,side\n"
        "s01,s01_ref,t.trc,reference,\ns01,s01_g,t.trc,grasp,left\n"
        "s02,s02_ref,t.trc,reference,\n")
    ds = load_dataset(tmp_path)
    assert ds.subject("s01").side == "left" and ds.subject("s02").side == "right"
    assert {t.trial: t.side for t in ds.trials} == {"s01_ref": "left", "s01_g": "left",
                                                    "s02_ref": "right"}
