"""CLI option plumbing: ``batch`` processing options reach the run; ``convert``'s summary line."""

import json
from dataclasses import replace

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


def test_batch_has_no_input_units_option(tmp_path, capsys):
    """run_batch takes no input units, so batch does not offer --input-units."""
    with pytest.raises(SystemExit) as exc:
        main(["batch", str(tmp_path), "-o", str(tmp_path / "o"), "--input-units", "mm"])
    assert exc.value.code == 2
    assert "--input-units" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["batch", "--help"])
    out = capsys.readouterr().out
    assert "--input-units" not in out
    for opt in ("--filter", "--window", "--max-gap", "--no-filter", "--palm", "--jobs",
                "--scheduler", "--force", "--quiet"):
        assert opt in out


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
