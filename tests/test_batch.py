"""Batch conversion end to end on a small SYNTHETIC dataset (2 subjects, 9 trials, 48 Hz)."""

import csv
import filecmp
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from mocap2joints.config import CalibrationConfig, Settings
from mocap2joints.conventions import DOF_NAMES
from mocap2joints.dataset import batch
from mocap2joints.dataset.batch import run_batch
from mocap2joints.dataset.tasks import convert_trial_task

pytestmark = pytest.mark.slow

N_GRASPS, N_VALIDATION = 4, 3
N_TRIALS = 2 + N_GRASPS + N_VALIDATION
#: The sample profile's subjects rest straight (+-8 deg) with markers where the marker set
#: says: the matching calibration priors (`batch --reference extended --marker-sd-mm 0.3`).
#: With the defaults (a natural rest pose, 2 mm placement error) the reference-only fit
#: leaves hold RMS up to 1.65 deg here (the issue's reference-only target: < 2 deg).
SAMPLE_PRIORS = Settings(calibration=CalibrationConfig(reference="extended", marker_sd_mm=0.3))
OUTPUT_CSVS = ("summary.csv", "postures.csv", "validation_postures.csv", "glove_static.csv",
               "glove_noise.csv")


def _read_csv(path):
    with open(path) as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    return [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from mocap2joints.synth import synthesize, write_dataset

    root = tmp_path_factory.mktemp("synth") / "data"
    ds = synthesize(1, "sample", n_grasps=N_GRASPS, n_validation=N_VALIDATION)
    write_dataset(ds, root)
    return root, ds


@pytest.fixture(scope="module")
def first_run(synth, tmp_path_factory):
    root, _ = synth
    out = tmp_path_factory.mktemp("batch") / "out"
    report = run_batch(root, out, settings=SAMPLE_PRIORS, jobs=2, progress=False)
    return out, report


def _copy(synth, first_run, tmp_path):
    data, out = tmp_path / "data", tmp_path / "out"
    shutil.copytree(synth[0], data)
    shutil.copytree(first_run[0], out)
    return data, out


def _same_data(a: Path, b: Path) -> bool:
    """Same file apart from comment lines (they name the source path, which may differ)."""
    def body(p):
        return [ln for ln in p.read_text().splitlines() if not ln.startswith("#")]

    return body(a) == body(b)


def _no_temporaries(out: Path):
    return [p for p in out.rglob(".*") if p.is_file()]


# ------------------------------------------------------------------ outputs
def test_outputs_exist_and_report(first_run, synth):
    out, report = first_run
    assert (report.done, report.skipped, report.failed) == (N_TRIALS, 0, 0), report.failures
    assert report.subjects_calibrated == 2 and report.ok
    for s in ("S1", "S2"):
        for f in ("model.urdf", "markers.yaml", "calibration.json", "stamp.json"):
            assert (out / "subjects" / s / f).is_file()
    for t in synth[1].trials:
        assert (out / "trials" / f"{t.trial}.csv").is_file()
        rec = json.loads((out / "trials" / f"{t.trial}.json").read_text())
        assert rec["status"] == "ok" and rec["input_sha256"] == hashlib.sha256(
            (synth[0] / t.file).read_bytes()).hexdigest()
        assert ("static_posture" in rec) == (t.role != "reference")
    rows = _read_csv(out / "summary.csv")
    assert [r["trial"] for r in rows] == [t.trial for t in synth[1].trials]
    assert {r["status"] for r in rows} == {"ok"}
    assert all(float(r["converged_pct"]) > 95 for r in rows)
    assert not _no_temporaries(out)
    run = json.loads((out / "run.json").read_text())
    assert run["counts"] == {"trials": N_TRIALS, "done": N_TRIALS, "skipped": 0, "failed": 0}
    for name in ("numpy", "scipy", "pin", "yourdfpy", "pandas", "numba", "ezc3d"):
        assert run["versions"][name]
    assert run["settings_digest"] == SAMPLE_PRIORS.digest(batch.Settings.PROCESSING)
    assert run["inputs"]["S1_g001"]["sha256"] == hashlib.sha256(
        (synth[0] / "trials/S1_g001.c3d").read_bytes()).hexdigest()
    assert len(run["subjects"]["S2"]["model_digest"]) == 64
    assert (out / "postures.csv").read_text().startswith("# units: deg\n")


def test_angles_match_truth(first_run, synth):
    """Per-frame (holds) and static angles against the generator's truth.

    The sample profile records at 48 Hz with 0.5 mm marker noise (sd per coordinate);
    over phalanx lever arms of 20-45 mm that is ~1 deg per DoF and frame (the 3-sample
    moving average barely helps at 48 Hz).  Averaging 50 static samples removes most of
    the noise (/sqrt(50) -> ~0.15 deg); what remains is the calibration's error of the
    zero angles (up to ~0.7 deg on these subjects).  Measured over seeds 1-3: hold RMS
    <= 1.09 deg, p99 <= 3.4 deg, static mean <= 0.29 deg, static max <= 1.01 deg; the
    bounds below leave ~40 % margin.  The fast approach movement (0.6 s) is not checked
    per frame: there the result is dominated by the 48 Hz sampling and the filter.
    """
    from mocap2joints.io.tables import read_angle_table

    out, _ = first_run
    truth = json.loads((synth[0] / "truth" / "trials.json").read_text())
    for t in synth[1].trials:
        table = read_angle_table(out / "trials" / f"{t.trial}.csv")
        assert table.dof_names == DOF_NAMES and table.n_frames == t.markers.n_frames
        err = np.rad2deg(table.angles) - np.rad2deg(t.q_rel)
        hold = table.time >= truth[t.trial]["hold_start_s"] + 0.1
        if t.role == "reference":
            hold[:] = True
        e = err[hold]
        assert np.isfinite(e).all(), t.trial
        assert np.sqrt(np.mean(e ** 2)) < 1.5, t.trial
        assert np.percentile(np.abs(e), 99) < 5.0, t.trial
    for name, role in (("postures.csv", "grasp"), ("validation_postures.csv", "validation")):
        rows = _read_csv(out / name)
        assert [r["trial"] for r in rows] == [t.trial for t in synth[1].by_role(role)]
        for r in rows:
            tp = truth[r["trial"]]["static_posture_deg"]
            e = np.array([float(r[d]) - tp[d] for d in DOF_NAMES])
            assert np.abs(e).mean() < 0.6 and np.abs(e).max() < 2.0, (r["trial"], e)
            assert int(r["n_used"]) == 50
            assert r["subject"] == truth[r["trial"]]["subject"]
            assert r["object"] == truth[r["trial"]]["object"]


def test_batch_equals_single_trial_pipeline(first_run, synth, tmp_path):
    """The batch output of a trial is exactly what process_trial gives for its subject."""
    from mocap2joints.calibration.subject import load_subject
    from mocap2joints.io.tables import write_angle_table
    from mocap2joints.pipeline import process_trial
    from mocap2joints.statics import static_posture

    out, _ = first_run
    subject = load_subject(out / "subjects" / "S1")
    res = process_trial(synth[0] / "trials" / "S1_g003.trc", subject)
    write_angle_table(tmp_path / "direct.csv", res.table, units="deg")
    assert filecmp.cmp(tmp_path / "direct.csv", out / "trials" / "S1_g003.csv", shallow=False)
    post = static_posture(res.table)
    row = next(r for r in _read_csv(out / "postures.csv") if r["trial"] == "S1_g003")
    np.testing.assert_allclose([float(row[d]) for d in DOF_NAMES], np.rad2deg(post.mean),
                               rtol=0, atol=1e-12)


def test_glove_static_and_noise(first_run, synth):
    """Glove means over the static frames, and the pooled R, from the raw glove files."""
    out, _ = first_run
    truth = json.loads((synth[0] / "truth" / "trials.json").read_text())
    rows = {r["trial"]: r for r in _read_csv(out / "glove_static.csv")}
    assert list(rows) == [t.trial for t in synth[1].by_role("validation")]
    S, dof = 0.0, 0
    for trial, r in rows.items():
        g = np.loadtxt(synth[0] / "glove" / f"{trial}.csv", delimiter=",", comments="#",
                       skiprows=3)
        frames = truth[trial]["static_window"]["frames"]
        block = g[frames, 1:]
        np.testing.assert_allclose([float(r[s]) for s in ("G1", "G2", "G3", "G4", "G5")],
                                   block.mean(axis=0), rtol=0, atol=1e-9)
        d = block - block.mean(axis=0)
        S = S + d.T @ d
        dof += len(block) - 1
    R = {r["sensor"]: r for r in _read_csv(out / "glove_noise.csv")}
    Rm = np.array([[float(R[a][b]) for b in R] for a in R])
    np.testing.assert_allclose(Rm, S / dof, rtol=1e-9, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(Rm) > 0)


def test_groundtruth_from_batch(first_run, tmp_path):
    from mocap2joints.cli import main

    out, _ = first_run
    assert main(["groundtruth", str(out), "-o", str(tmp_path / "GT.npz")]) == 0
    z = np.load(tmp_path / "GT.npz", allow_pickle=False)
    v = _read_csv(out / "validation_postures.csv")
    g = {r["trial"]: r for r in _read_csv(out / "glove_static.csv")}
    assert z["X"].shape == (15, N_VALIDATION) and z["Y"].shape == (5, N_VALIDATION)
    assert z["R"].shape == (5, 5)
    assert list(z["dofs"]) == list(DOF_NAMES)
    assert list(z["ids"]) == [r["trial"] for r in v]
    for j, tid in enumerate(z["ids"]):
        np.testing.assert_allclose(z["X"][:, j], np.deg2rad([float(v[j][d]) for d in DOF_NAMES]))
        np.testing.assert_allclose(z["Y"][:, j], [float(g[tid][s]) for s in z["sensors"]])
    side = json.loads((tmp_path / "GT.json").read_text())
    assert side["units"]["X"] == "rad" and side["ids"] == list(z["ids"])


# ------------------------------------------------------------------ resume
def test_rerun_skips_everything(first_run, synth, tmp_path):
    data, out = _copy(synth, first_run, tmp_path)
    before = {p: p.stat().st_mtime_ns for p in (out / "trials").iterdir()}
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=2, progress=False)
    assert (rep.done, rep.skipped, rep.failed) == (0, N_TRIALS, 0)
    assert rep.subjects_calibrated == 0 and rep.subjects_reused == 2
    assert {p: p.stat().st_mtime_ns for p in (out / "trials").iterdir()} == before
    assert {r["status"] for r in _read_csv(out / "summary.csv")} == {"skipped"}
    for name in OUTPUT_CSVS[1:]:
        assert filecmp.cmp(out / name, first_run[0] / name, shallow=False), name
    assert json.loads((out / "run.json").read_text())["counts"]["skipped"] == N_TRIALS


def _perturb(path: Path):
    from mocap2joints.io import read_markers, write_markers

    traj = read_markers(path)
    pos = traj.positions.copy()
    pos[:, 5, 0] += 2e-4  # 0.2 mm on one marker
    write_markers(path, traj.replace(positions=pos))


def test_changed_trial_redone_alone(first_run, synth, tmp_path):
    data, out = _copy(synth, first_run, tmp_path)
    _perturb(data / "trials" / "S1_g002.c3d")
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=2, progress=False)
    assert (rep.done, rep.skipped, rep.failed) == (1, N_TRIALS - 1, 0)
    assert rep.subjects_calibrated == 0
    status = {r["trial"]: r["status"] for r in _read_csv(out / "summary.csv")}
    assert status["S1_g002"] == "ok" and list(status.values()).count("skipped") == N_TRIALS - 1


def test_changed_reference_recalibrates_that_subject(first_run, synth, tmp_path):
    data, out = _copy(synth, first_run, tmp_path)
    _perturb(data / "trials" / "S1_ref.trc")
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=2, progress=False)
    assert rep.subjects_calibrated == 1 and rep.subjects_reused == 1
    status = {r["trial"]: r["status"] for r in _read_csv(out / "summary.csv")}
    assert {t for t, s in status.items() if s == "ok"} == {"S1_ref", *[f"S1_g00{i}" for i in
                                                                      range(1, N_GRASPS + 1)]}
    assert all(status[t] == "skipped" for t in status if t.startswith("S2"))


def test_force_redoes_everything(first_run, synth, tmp_path, capsys, monkeypatch):
    data, out = _copy(synth, first_run, tmp_path)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)  # a bar: a terminal
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=0, progress=True, force=True)
    assert (rep.done, rep.skipped, rep.subjects_calibrated) == (N_TRIALS, 0, 2)
    bar = capsys.readouterr().err
    assert f"{N_TRIALS}/{N_TRIALS}" in bar and "frames/s" in bar
    for t in synth[1].trials:  # in-process (jobs=0) gives the same numbers as the pool
        assert _same_data(out / "trials" / f"{t.trial}.csv",
                          first_run[0] / "trials" / f"{t.trial}.csv"), t.trial


# ---------------------------------------------------------- interruptions
def test_interrupt_mid_write_leaves_nothing_partial(first_run, synth, tmp_path, monkeypatch):
    import mocap2joints.io.tables as tables
    from mocap2joints.io.atomic import atomic_path
    from mocap2joints.io.tables import read_angle_table

    data, out = tmp_path / "data", tmp_path / "out"
    shutil.copytree(synth[0], data)
    original = tables.write_angle_table
    victim = out / "trials" / "S1_ref.csv"  # the smallest S1 file: its other trials run first

    def write_then_die(path, table, /, **kw):
        if Path(path) == victim:
            with atomic_path(path) as tmp:
                tmp.write_text("trial,half-written\n1,")
                raise KeyboardInterrupt
        return original(path, table, **kw)

    monkeypatch.setattr(tables, "write_angle_table", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        run_batch(data, out, settings=SAMPLE_PRIORS, jobs=0, progress=False)
    monkeypatch.setattr(tables, "write_angle_table", original)
    # the trial being written has no output, no temporary is left, and every other trial
    # has both files or neither
    assert not victim.exists() and not victim.with_suffix(".json").exists()
    assert not _no_temporaries(out)
    finished = set()
    for t in synth[1].trials:
        csv_, json_ = (out / "trials" / f"{t.trial}{ext}" for ext in (".csv", ".json"))
        assert csv_.exists() == json_.exists(), t.trial
        if json_.exists():
            assert json.loads(json_.read_text())["status"] == "ok"
            finished.add(t.trial)
    assert finished == {f"S1_g00{i}" for i in range(1, N_GRASPS + 1)}
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=0, progress=False)
    assert (rep.done, rep.skipped, rep.failed) == (N_TRIALS - len(finished), len(finished), 0)
    assert rep.subjects_reused == 2
    a, b = read_angle_table(victim), read_angle_table(first_run[0] / "trials" / "S1_ref.csv")
    np.testing.assert_allclose(a.angles, b.angles, rtol=0, atol=1e-8)


def _dying_task(trial, *args):
    """Kills its worker process on one trial (pickled by reference: this module)."""
    if trial["trial"] == "S1_g002":
        os._exit(3)
    return convert_trial_task(trial, *args)


def test_dying_worker_fails_alone_and_rerun_completes(first_run, synth, tmp_path, monkeypatch):
    data, out = _copy(synth, first_run, tmp_path)
    monkeypatch.setattr(batch, "convert_trial_task", _dying_task)
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=2, progress=False, force=True)
    assert rep.failed == 1 and rep.done == N_TRIALS - 1
    assert rep.failures[0][0] == "S1_g002" and "worker process died" in rep.failures[0][1]
    assert not (out / "trials" / "S1_g002.csv").exists()
    assert not _no_temporaries(out)
    monkeypatch.undo()
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=2, progress=False)
    assert (rep.done, rep.skipped, rep.failed) == (1, N_TRIALS - 1, 0)


# ----------------------------------------------------------------- failures
def test_corrupted_trial_fails_alone_cli(first_run, synth, tmp_path, capsys):
    from mocap2joints.cli import main

    data, _ = _copy(synth, first_run, tmp_path)
    bad = data / "trials" / "S1_g003.trc"
    bad.write_text(bad.read_text()[:3000] + "\nthis is not a number\t1\t2\n")
    out = tmp_path / "fresh"
    rc = main(["batch", str(data), "-o", str(out), "--jobs", "2", "--quiet", "--reference",
               "extended", "--marker-sd-mm", "0.3"])
    assert rc == 1
    err = capsys.readouterr()
    assert "FAILED S1_g003:" in err.err and "1 failed" in err.out
    rows = {r["trial"]: r for r in _read_csv(out / "summary.csv")}
    assert rows["S1_g003"]["status"] == "failed"
    assert "S1_g003.trc" in rows["S1_g003"]["error"] and "\n" not in rows["S1_g003"]["error"]
    assert all(r["status"] == "ok" for t, r in rows.items() if t != "S1_g003")
    assert "S1_g003" not in [r["trial"] for r in _read_csv(out / "postures.csv")]
    assert not (out / "trials" / "S1_g003.csv").exists()
    # the failed trial is retried on the next run, the others are skipped
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=2, progress=False)
    assert (rep.skipped, rep.failed) == (N_TRIALS - 1, 1)


def test_failed_calibration_fails_its_subject_only(first_run, synth, tmp_path):
    from mocap2joints.io import read_markers, write_markers

    data, _ = _copy(synth, first_run, tmp_path)
    ref = data / "trials" / "S2_ref.trc"
    traj = read_markers(ref)
    rng = np.random.default_rng(5)
    write_markers(ref, traj.replace(positions=traj.positions
                                    + rng.normal(0, 0.02, traj.positions.shape)))  # 20 mm jitter
    out = tmp_path / "fresh"
    rep = run_batch(data, out, settings=SAMPLE_PRIORS, jobs=2, progress=False)
    failed = dict(rep.failures)
    assert set(failed) == {t.trial for t in synth[1].trials if t.subject == "S2"}
    assert all("calibration on S2_ref failed" in e for e in failed.values())
    assert rep.done == 1 + N_GRASPS
    assert not (out / "glove_static.csv").exists()
    assert _read_csv(out / "validation_postures.csv") == []


# --------------------------------------------------------------------- dask
def test_dask_cluster_matches_local_pool(first_run, synth, tmp_path):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        rep = run_batch(synth[0], out, settings=SAMPLE_PRIORS, scheduler=cluster.scheduler_address,
                        progress=False)
    assert (rep.done, rep.failed) == (N_TRIALS, 0)
    for name in OUTPUT_CSVS:
        assert filecmp.cmp(out / name, first_run[0] / name, shallow=False), name
    for t in synth[1].trials:
        assert filecmp.cmp(out / "trials" / f"{t.trial}.csv",
                           first_run[0] / "trials" / f"{t.trial}.csv", shallow=False), t.trial


def test_dask_missing_names_the_extra(synth, tmp_path, monkeypatch):
    from mocap2joints.errors import ConfigError

    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ConfigError, match=r"pip install mocap2joints\[dask\]"):
        run_batch(synth[0], tmp_path / "o", settings=SAMPLE_PRIORS, scheduler="tcp://127.0.0.1:1",
                  progress=False)


def test_sweep_removes_only_atomic_temporaries(tmp_path):
    """A worker killed by SIGTERM leaves `.<name>.<8 chars><suffix>`; nothing else is touched."""
    from mocap2joints.io.atomic import atomic_path, sweep_temporaries

    (tmp_path / "trials").mkdir()
    keep = [tmp_path / "trials" / "a.csv", tmp_path / ".hidden_config", tmp_path / ".a.csv.notes"]
    for p in keep:
        p.write_text("x")
    with atomic_path(tmp_path / "trials" / "b.csv") as tmp:
        tmp.write_text("partial")
        orphan = tmp.with_name(tmp.name.replace("b.csv", "c.csv"))
        orphan.write_text("partial")  # what a killed writer of c.csv leaves
    assert sweep_temporaries(tmp_path) == [orphan]
    assert all(p.exists() for p in keep) and (tmp_path / "trials" / "b.csv").exists()


def test_evaluation_settings_do_not_invalidate_the_batch(first_run, synth, tmp_path):
    """The stamp covers processing only: a new noise seed must not redo any trial."""
    from dataclasses import replace


    data, out = _copy(synth, first_run, tmp_path)
    s = SAMPLE_PRIORS
    s = replace(s, evaluation=replace(s.evaluation, seed=99), prior=replace(s.prior, shrinkage="ledoit-wolf"))
    rep = run_batch(data, out, settings=s, jobs=0, progress=False)
    assert (rep.done, rep.skipped) == (0, N_TRIALS) and rep.subjects_calibrated == 0
    s = replace(s, filter=replace(s.filter, window_s=0.1))
    rep = run_batch(data, out, settings=s, jobs=0, progress=False)
    assert rep.done == N_TRIALS and rep.skipped == 0


# ------------------------------------------------------------------ glove reader
def _glove_file(path, rng, n=6, header=("frame", "time", "G1", "G2"),
                comments=("synthetic glove, units: arbitrary (V)",)):
    t = np.arange(n) / 50.0 + 0.1
    Y = rng.normal(size=(n, 2))
    lines = [f"# {c}" for c in comments] + [",".join(header)]
    for i in range(n):
        lines.append(",".join([str(i), *(repr(float(v)) for v in (t[i], *Y[i]))]))
    path.write_text("\n".join(lines) + "\n")
    return t, Y


def test_read_glove_frame_column_is_not_a_sensor(tmp_path, rng):
    from mocap2joints.dataset.tasks import read_glove

    path = tmp_path / "g.csv"
    t, Y = _glove_file(path, rng)
    tt, YY, sensors, meta = read_glove(path)
    assert sensors == ("G1", "G2")
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(YY, Y)  # repr round-trips exactly
    assert meta["units"] == "arbitrary (V)"
    # an explicit '# units:' comment wins; an empty sensor cell is a missing reading
    text = path.read_text().replace("# synthetic glove", "# units: V\n# synthetic glove")
    lines = text.splitlines()
    cells = lines[4].split(",")
    cells[2] = ""
    lines[4] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    tt, YY, _, meta = read_glove(path)
    assert meta["units"] == "V"
    assert np.isnan(YY[1, 0]) and np.isfinite(np.delete(YY.ravel(), 2)).all()


@pytest.mark.parametrize("bad_row, bad_col", [(2, "G2"), (0, "time")])
def test_read_glove_locates_a_bad_cell(tmp_path, rng, bad_row, bad_col):
    from mocap2joints.dataset.tasks import read_glove
    from mocap2joints.errors import FileFormatError

    path = tmp_path / "g.csv"
    header = ("frame", "time", "G1", "G2")
    _glove_file(path, rng, header=header)
    lines = path.read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("frame"))  # header index
    k = first + 1 + bad_row  # 0-based index of the bad data line
    cells = lines[k].split(",")
    cells[header.index(bad_col)] = "oops"
    lines[k] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError) as ei:
        read_glove(path)
    assert ei.value.line == k + 1 and ei.value.column == bad_col
    assert str(path) in str(ei.value) and "'oops'" in str(ei.value)


def test_read_glove_needs_a_time_and_a_sensor_column(tmp_path, rng):
    from mocap2joints.dataset.tasks import read_glove
    from mocap2joints.errors import FileFormatError

    path = tmp_path / "g.csv"
    _glove_file(path, rng, header=("frame", "clock", "G1", "G2"))
    with pytest.raises(FileFormatError, match="no time column"):
        read_glove(path)
    path.write_text("frame,time\n0,0.0\n1,0.02\n")
    with pytest.raises(FileFormatError, match="no sensor columns"):
        read_glove(path)
