"""CLI option plumbing: ``batch`` processing and unit options reach the run; ``convert``'s summary line."""

import csv
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mocap2joints.cli import main
from mocap2joints.config import Settings


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    """SYNTHETIC: 2 subjects, 3 trials at 48 Hz (a batch of it takes ~1 s)."""
    from mocap2joints.synth import synthesize, write_dataset

    root = tmp_path_factory.mktemp("tiny") / "data"
    write_dataset(synthesize(3, "sample", n_grasps=1, n_validation=0), root)
    return root


def _batch_settings(data, out, *options):
    assert main(["batch", str(data), "-o", str(out), "--jobs", "0", "--quiet", *options]) == 0
    run = json.loads((out / "run.json").read_text())
    return run["settings_digest"], run["settings"]


def _digest(settings):
    return settings.digest(Settings.PROCESSING)  # what run.json records


def test_batch_processing_options_change_the_recorded_settings(tiny_dataset, tmp_path):
    s0 = Settings()
    digest, _ = _batch_settings(tiny_dataset, tmp_path / "default")
    assert digest == _digest(s0)
    digest, recorded = _batch_settings(tiny_dataset, tmp_path / "nofilter", "--no-filter")
    assert digest == _digest(replace(s0, filter=replace(s0.filter, kind="none"))) != _digest(s0)
    assert recorded["filter"]["kind"] == "none"
    digest, recorded = _batch_settings(tiny_dataset, tmp_path / "tuned", "--window", "0.1",
                                       "--max-gap", "0", "--palm", "kabsch")
    expected = replace(s0, filter=replace(s0.filter, window_s=0.1),
                       gaps=replace(s0.gaps, max_gap_s=0.0), palm=replace(s0.palm,
                                                                           method="kabsch"))
    assert digest == _digest(expected) != _digest(s0)
    assert recorded["filter"]["window_s"] == 0.1 and recorded["palm"]["method"] == "kabsch"


def test_batch_offers_the_processing_options(capsys):
    with pytest.raises(SystemExit):
        main(["batch", "--help"])
    out = capsys.readouterr().out
    for opt in ("--input-units", "--filter", "--window", "--max-gap", "--no-filter", "--palm",
                "--jobs", "--scheduler", "--force", "--quiet"):
        assert opt in out


# ------------------------------------------------ length units of a dataset
@pytest.fixture(scope="module")
def unitless_dataset(tiny_dataset, tmp_path_factory):
    """tiny_dataset with every recording rewritten as wide CSV [mm] without '# units:'."""
    from mocap2joints.io import read_markers, write_markers

    root = tmp_path_factory.mktemp("unitless") / "data"
    shutil.copytree(tiny_dataset, root)
    rows = _manifest_rows(root)
    for r in rows:
        src = root / r["file"]
        dst = src.with_suffix(".csv")
        write_markers(dst, read_markers(src), fmt="csv", units="mm")
        lines = dst.read_text().splitlines(keepends=True)
        kept = [ln for ln in lines if not ln.lower().startswith("# units:")]
        assert len(kept) == len(lines) - 1  # the test needs exactly the units line gone
        dst.write_text("".join(kept))
        src.unlink()
        r["file"] = str(Path(r["file"]).with_suffix(".csv"))
    _write_manifest(root, rows, {})
    return root


def _manifest_rows(root):
    with open(root / "manifest.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _write_manifest(root, rows, units):
    """manifest.csv with a ``units`` column: ``units[trial]`` (blank for absent trials)."""
    header = [c for c in rows[0] if c != "units"] + ["units"]
    with open(root / "manifest.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, header, lineterminator="\n")
        w.writeheader()
        w.writerows([{**r, "units": units.get(r["trial"], "")} for r in rows])


def _copy(src, dst, units):
    shutil.copytree(src, dst)
    _write_manifest(dst, _manifest_rows(dst), units)
    return dst


def _summary(out):
    with open(out / "summary.csv", newline="") as fh:
        text = fh.read()
    rows = list(csv.DictReader(line for line in text.splitlines() if not line.startswith("#")))
    return {r["trial"]: r for r in rows}, text


def _units_error(path):
    from mocap2joints.dataset.tasks import one_line
    from mocap2joints.errors import UnitsError
    from mocap2joints.io import read_markers

    with pytest.raises(UnitsError) as ei:
        read_markers(path)
    return one_line(ei.value)


def _angles(path):
    from mocap2joints.io.tables import read_angle_table

    return np.rad2deg(read_angle_table(path).angles)  # [deg]


def test_batch_of_unitless_recordings_fails_with_the_units_error(unitless_dataset, tmp_path):
    rows = _manifest_rows(unitless_dataset)
    refs = {r["subject"]: unitless_dataset / r["file"] for r in rows if r["role"] == "reference"}
    out = tmp_path / "out"
    assert main(["batch", str(unitless_dataset), "-o", str(out), "--jobs", "0", "--quiet"]) == 1
    summary, text = _summary(out)
    # one CSV line per trial (the error is one line), every trial failed
    assert len([ln for ln in text.splitlines() if ln and not ln.startswith("#")]) == len(rows) + 1
    assert set(summary) == {r["trial"] for r in rows}
    for r in rows:
        row = summary[r["trial"]]
        assert row["status"] == "failed"
        # the reference read fails, so every trial of the subject fails with its message
        assert _units_error(refs[r["subject"]]) in row["error"], row["error"]
        assert "does not state its length units" in row["error"]

    # units on the reference rows only: calibration works, the others fail on their own file
    data = _copy(unitless_dataset, tmp_path / "refs_only",
                 {r["trial"]: "mm" for r in rows if r["role"] == "reference"})
    out = tmp_path / "out_refs"
    assert main(["batch", str(data), "-o", str(out), "--jobs", "0", "--quiet"]) == 1
    summary, _ = _summary(out)
    for r in rows:
        if r["role"] == "reference":
            assert summary[r["trial"]]["status"] == "ok", summary[r["trial"]]
        else:
            assert summary[r["trial"]]["status"] == "failed"
            assert summary[r["trial"]]["error"] == _units_error(data / r["file"])


def test_manifest_or_option_units_convert_and_changes_redo(tiny_dataset, unitless_dataset,
                                                           tmp_path):
    from mocap2joints.dataset.batch import run_batch

    rows = _manifest_rows(unitless_dataset)
    trials = [r["trial"] for r in rows]
    ref_out = tmp_path / "ref"  # the same recordings in files that state mm
    assert run_batch(tiny_dataset, ref_out, jobs=0, progress=False).ok

    data = _copy(unitless_dataset, tmp_path / "mm", {t: "mm" for t in trials})
    out = tmp_path / "out"
    report = run_batch(data, out, jobs=0, progress=False)
    assert report.ok and report.done == len(trials), report.failures
    opt_out = tmp_path / "opt"
    assert main(["batch", str(unitless_dataset), "-o", str(opt_out), "--jobs", "0", "--quiet",
                 "--input-units", "mm"]) == 0
    for t in trials:
        a = _angles(out / "trials" / f"{t}.csv")
        b = _angles(opt_out / "trials" / f"{t}.csv")
        c = _angles(ref_out / "trials" / f"{t}.csv")
        np.testing.assert_array_equal(a, b)  # same file, same units
        # vs the original files: the CSV rewrite rounds each coordinate to <= 1 nm
        np.testing.assert_allclose(a, c, rtol=0, atol=1e-4)  # [deg] (measured 3.5e-6)
        rec = json.loads((out / "trials" / f"{t}.json").read_text())
        assert rec["input_units"] == "mm"

    # --input-units only fills blank cells: a manifest cell wins
    grasp = next(r for r in rows if r["role"] == "grasp")
    report = run_batch(data, out, jobs=0, progress=False, input_units="cm")
    assert report.skipped == len(trials) and report.done == 0  # every cell says mm

    # effective units unchanged (blank cells + input_units=mm): nothing is redone
    _write_manifest(data, rows, {})
    report = run_batch(data, out, jobs=0, progress=False, input_units="mm")
    assert report.skipped == len(trials) and report.subjects_reused == 2

    # one grasp in cm: that trial alone is redone, read 10x smaller
    _write_manifest(data, rows, {grasp["trial"]: "cm"})
    report = run_batch(data, out, jobs=0, progress=False, input_units="mm")
    assert report.skipped == len(trials) - 1 and report.subjects_calibrated == 0
    rec = json.loads((out / "trials" / f"{grasp['trial']}.json").read_text())
    assert rec["input_units"] == "cm"
    summary, _ = _summary(out)
    assert summary[grasp["trial"]]["status"] != "skipped"

    # a reference's units change: its subject is re-calibrated and its trials redone
    ref = next(r for r in rows if r["role"] == "reference" and r["subject"] == grasp["subject"])
    _write_manifest(data, rows, {grasp["trial"]: "cm", ref["trial"]: "millimetres"})
    report = run_batch(data, out, jobs=0, progress=False, input_units="mm")
    assert report.subjects_calibrated == 1
    mine = [r["trial"] for r in rows if r["subject"] == grasp["subject"]]
    assert report.skipped == len(trials) - len(mine)


def test_batch_rejects_unknown_input_units(tiny_dataset, tmp_path, capsys):
    from mocap2joints.dataset.batch import run_batch
    from mocap2joints.errors import UnitsError

    with pytest.raises(UnitsError, match="furlong"):
        run_batch(tiny_dataset, tmp_path / "out", jobs=0, progress=False, input_units="furlong")
    assert not (tmp_path / "out").exists()
    assert main(["batch", str(tiny_dataset), "-o", str(tmp_path / "o2"), "--quiet",
                 "--input-units", "furlong"]) != 0
    assert "furlong" in capsys.readouterr().err


@pytest.mark.parametrize("p50, p95, shown", [
    (0.0, 0.25, "p50 0.00 mm / p95 0.25 mm"),
    (None, None, "p50 nan mm / p95 nan mm"),
    (1.234, 0.0, "p50 1.23 mm / p95 0.00 mm"),
])
def test_convert_prints_a_zero_residual_as_zero(tmp_path, monkeypatch, capsys, p50, p95, shown):
    """Only an absent percentile (None) is printed as nan, not an exact 0.0."""
    import mocap2joints.io.tables as tables
    import mocap2joints.pipeline as pipeline
    from mocap2joints.cli import convert_cmd

    class Result:
        table = None
        summary = {"frames": 10, "converged_pct": 100.0, "gaps_filled_samples": 0,
                   "residual_rms_mm": {"p50": p50, "p95": p95, "max": p95}}

    monkeypatch.setattr(pipeline, "process_trial", lambda *a, **k: Result())
    monkeypatch.setattr(tables, "write_angle_table", lambda *a, **k: None)
    monkeypatch.setattr(convert_cmd, "subject_from_args", lambda args: None)
    out = tmp_path / "t.csv"
    assert main(["convert", str(tmp_path / "t.trc"), "-o", str(out), "--no-plots"]) == 0
    assert shown in capsys.readouterr().out
    summary = json.loads(out.with_suffix(".summary.json").read_text())
    assert summary["residual_rms_mm"]["p50"] == p50
