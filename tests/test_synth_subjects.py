"""``synth --profile subjects`` then ``batch``: every subject calibrated, the left hand too.

SYNTHETIC subjects (:func:`mocap2joints.synth.dataset._synthesize_subjects`): scaled
hands, markers misplaced by up to 2 mm per coordinate (palm included), natural rest
poses, one left-handed subject (manifest ``side`` = left), a ROM trial each.  The
pipeline's angles are compared with the truth written by ``synth`` (q - q_ref).
"""

import csv
import json

import numpy as np

from mocap2joints.cli import main
from mocap2joints.dataset.batch import run_batch
from mocap2joints.io.tables import read_angle_table
from mocap2joints.synth.dataset import SUBJECT_SIDES


def _truth(path):
    return np.loadtxt(path, delimiter=",", comments="#", skiprows=3)[:, 1:]


def test_subjects_profile_dataset_calibrates_every_subject(tmp_path):
    ds = tmp_path / "ds"
    assert main(["synth", str(ds), "--profile", "subjects", "--seed", "0"]) == 0
    rows = list(csv.DictReader((ds / "manifest.csv").open()))
    assert {r["subject"]: r["side"] for r in rows} == dict(SUBJECT_SIDES)
    assert sum(r["role"] == "rom" for r in rows) == len(SUBJECT_SIDES)
    truth = {s: json.loads((ds / "truth" / "subjects" / s / "truth.json").read_text())
             for s, _ in SUBJECT_SIDES}
    for s, t in truth.items():  # the subjects look like real ones
        deg = t["reference_angles_deg"]
        assert 30 <= deg["TM"] <= 50 and all(0 <= deg[d] <= 35 for d in ("IM", "MM", "RM", "LM"))
        assert 0.85 <= t["size_factor"] <= 1.15 and t["side"] == dict(SUBJECT_SIDES)[s]

    rep = run_batch(ds, tmp_path / "out", jobs=0, progress=False)
    assert rep.failed == 0 and rep.subjects_calibrated == len(SUBJECT_SIDES)
    for s, side in SUBJECT_SIDES:
        cal = json.loads((tmp_path / "out" / "subjects" / s / "calibration.json").read_text())
        assert cal["side"] == side
    for r in rows:
        table = read_angle_table(tmp_path / "out" / "trials" / f"{r['trial']}.csv")
        err = np.rad2deg(table.angles) - _truth(ds / "truth" / f"{r['trial']}.csv")
        # Measured (seed 0, 0.3 mm marker noise, 0.2-0.3 deg tremor): RMS 0.51-0.75 deg
        # over the 9 trials (left subject P3: 0.53-0.75); the same dataset without noise
        # gives 0.04-0.20 deg, so the figure is the noise's, and 1.5 deg leaves margin.
        # A left hand calibrated as a right one does not get near (mirror-image model).
        assert np.sqrt(np.nanmean(err ** 2)) < 1.5, r["trial"]
        assert np.isfinite(err).mean() > 0.99, r["trial"]

    # the side is part of the subject's stamp: changing it re-calibrates that subject only
    text = (ds / "manifest.csv").read_text()
    (ds / "manifest.csv").write_text(text.replace(",left\n", ",right\n"))
    rep = run_batch(ds, tmp_path / "out", jobs=0, progress=False)
    assert rep.subjects_calibrated == 1
    cal = json.loads((tmp_path / "out" / "subjects" / "P3" / "calibration.json").read_text())
    assert cal["side"] == "right"



def test_subjects_profile_without_noise_gives_the_model_error(tmp_path):
    """Noise-free markers: what is left is calibration (model) error, the left hand alike."""
    from dataclasses import replace

    from mocap2joints.synth import PROFILES, synthesize, write_dataset

    ds = synthesize(0, replace(PROFILES["subjects"], noise_mm=0.0))
    write_dataset(ds, tmp_path / "ds")
    rep = run_batch(tmp_path / "ds", tmp_path / "out", jobs=0, progress=False)
    assert rep.failed == 0 and rep.subjects_calibrated == len(SUBJECT_SIDES)
    for t in ds.trials:
        table = read_angle_table(tmp_path / "out" / "trials" / f"{t.trial}.csv")
        err = np.rad2deg(table.angles - t.q_rel)
        # measured RMS, seeds 0-2: 0.04-0.24 deg on reference and grasp trials (seed 0:
        # 0.04-0.07), 0.17-0.19 deg on ROM trials (fast motion through the filters), left
        # subject P3 alike; the calibration README reports median 0.05 deg on clean
        # markers.  (Seed 3's P1 was weaker, grasp 1.08 deg, until ROM frames were picked
        # per chain: now 0.069 deg; see CHANGELOG.)
        limit = 0.35 if t.role == "rom" else 0.3
        assert np.sqrt(np.nanmean(err ** 2)) < limit, t.trial
