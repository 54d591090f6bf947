"""Trial quality: ok / poor / failed, the at_limit flag, and poor trials in a batch."""

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from mocap2joints.calibration.subject import Subject
from mocap2joints.cli import main
from mocap2joints.config import QualityConfig, RobustConfig, Settings
from mocap2joints.errors import NoUsableFramesError
from mocap2joints.io import write_markers
from mocap2joints.kinematics.handparams import hand_params_to_urdf
from mocap2joints.kinematics.model import HandModel
from mocap2joints.pipeline import process_markers, process_trial, trial_quality
from mocap2joints.synth import synthesize, write_dataset


@pytest.fixture(scope="module")
def ds():
    return synthesize(11, "full", rate_hz=100.0, n_grasps=2, n_validation=1)


def true_subject(ds, name, params=None):
    s = ds.subjects[name]
    urdf = s.urdf if params is None else hand_params_to_urdf(params)
    return Subject(HandModel(urdf, s.markerset, source=f"true {name}"), s.q_ref, name=name)


#: robust repair off: a displaced marker then stays in (the robust step would reject it)
NO_REPAIR = replace(Settings(), robust=RobustConfig(repair_swaps=False, reject_outliers=False))


def _displace(traj, marker, frac, mm, start=0.1):
    """``traj`` with marker ``marker`` moved by ``mm`` [mm] in a block of ``frac`` of frames."""
    pos = traj.positions.copy()
    n = traj.n_frames
    a = int(start * n)
    pos[a:a + int(frac * n), marker, 0] += mm * 1e-3
    return traj.replace(positions=pos)


def test_clean_trial_is_ok(ds):
    t = ds.by_role("grasp")[0]
    res = process_markers(t.markers, true_subject(ds, t.subject))
    assert res.summary["status"] == "ok" and res.summary["quality"]["reasons"] == []
    assert res.summary["converged_pct"] > 97


def test_few_converged_frames_make_a_poor_trial(ds):
    """A finger marker 30 mm off for 30 % of the frames (not repaired): those frames fail."""
    t = ds.by_role("grasp")[0]
    res = process_markers(_displace(t.markers, 10, 0.3, 30.0), true_subject(ds, t.subject),
                          settings=NO_REPAIR)
    s = res.summary
    assert s["converged_pct"] < 90
    assert s["status"] == "poor"
    assert any("frames converged (< 90 %)" in r for r in s["quality"]["reasons"])
    # thresholds are configuration: a lenient one passes the same trial
    lenient = replace(NO_REPAIR, quality=QualityConfig(min_converged_pct=50.0,
                                                       max_rms_p95_mm=100.0))
    assert process_markers(_displace(t.markers, 10, 0.3, 30.0), true_subject(ds, t.subject),
                           settings=lenient).summary["status"] == "ok"


def test_trial_quality_thresholds():
    base = {"converged_pct": 95.0, "residual_rms_mm": {"p50": 2.0, "p95": 4.0}}
    assert trial_quality(base) == ("ok", [])
    st, why = trial_quality({**base, "residual_rms_mm": {"p50": 2.0, "p95": 191.0}})
    assert st == "poor" and why == ["RMS residual p95 191.00 mm (> 10 mm)"]
    st, why = trial_quality({**base, "converged_pct": 39.0})
    assert st == "poor" and why == ["39.0 % of frames converged (< 90 %)"]


def test_every_marker_missing_is_an_error(tmp_path, ds, capsys):
    t = ds.by_role("grasp")[0]
    pos = np.full_like(t.markers.positions, np.nan)
    path = tmp_path / "empty.trc"
    write_markers(path, t.markers.replace(positions=pos))
    with pytest.raises(NoUsableFramesError, match="no usable frame: 0 of"):
        process_trial(path, true_subject(ds, t.subject))
    out = tmp_path / "o.csv"
    assert main(["convert", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no usable frame" in err and not out.exists()


def test_convert_warns_poor_and_uncalibrated(tmp_path, ds, capsys):
    t = ds.by_role("grasp")[0]
    path = tmp_path / "poor.trc"
    write_markers(path, _displace(t.markers, 10, 0.3, 30.0))
    out = tmp_path / "o.csv"
    assert main(["convert", str(path), "-o", str(out), "--no-plots", "--no-repair"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert sum("uncalibrated" in ln for ln in err) == 1
    assert sum(f"{path} is poor:" in ln for ln in err) == 1
    summary = json.loads(out.with_suffix(".summary.json").read_text())
    assert summary["status"] == "poor" and summary["quality"]["reasons"]


def test_dof_held_at_a_limit_is_flagged(ds):
    """The index MCP limit lowered below the hold's true flexion: IM sits at the limit."""
    t = ds.by_role("grasp")[0]
    s = ds.subjects[t.subject]
    k = list(s.model.dof_names).index("IM")
    hold = t.q[-1, k]  # true model angle of IM in the hold
    lim = float(hold - np.deg2rad(15.0))
    chains = []
    for c in s.params.chains:
        joints = tuple(replace(j, upper=lim) if j.name == "IM" else j for j in c.joints)
        chains.append(replace(c, joints=joints))
    subject = true_subject(ds, t.subject, replace(s.params, chains=tuple(chains)))
    res = process_markers(t.markers, subject)
    at = res.table.quality["at_limit"]
    true_over = t.q[:, k] > lim + np.deg2rad(2.0)  # clearly beyond the lowered limit
    assert true_over.mean() > 0.05
    assert (at[true_over] >= 1).mean() > 0.95
    assert "IM" in res.summary["at_limit_dofs"]
    assert res.summary["at_limit_dofs"]["IM"] >= 100 * true_over.mean() - 5
    # on the unmodified model nothing is held (synthetic postures stay 2 deg inside)
    clean = process_markers(t.markers, true_subject(ds, t.subject))
    assert clean.summary["at_limit_dofs"] == {}


def test_batch_leaves_poor_trials_out_unless_accepted(tmp_path, ds, capsys):
    root = tmp_path / "ds"
    write_dataset(ds, root)
    bad = ds.by_role("grasp")[1]
    f = next((root / "trials").glob(f"{bad.trial}.*"))
    write_markers(f, _displace(bad.markers, 10, 0.3, 30.0))
    out = tmp_path / "out"
    assert main(["batch", str(root), "-o", str(out), "--jobs", "0", "-q", "--no-repair"]) == 0
    err = capsys.readouterr().err
    assert f"POOR {bad.trial}:" in err and "frames converged" in err
    rows = {r["trial"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert rows[bad.trial]["quality"] == "poor" and "converged" in rows[bad.trial]["quality_reasons"]
    good = ds.by_role("grasp")[0].trial
    assert rows[good]["quality"] == "ok"
    text = (out / "postures.csv").read_text()
    assert bad.trial not in [ln.split(",")[0] for ln in text.splitlines()]
    assert f"left out (quality poor; batch --accept-poor keeps them): {bad.trial}" in text
    assert main(["batch", str(root), "-o", str(out), "--jobs", "0", "-q", "--no-repair",
                 "--accept-poor"]) == 0
    assert bad.trial in [ln.split(",")[0] for ln in (out / "postures.csv").read_text().splitlines()]
