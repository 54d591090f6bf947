"""Seeded mutation fuzzing of every input format (contract: tests/fuzzing.py).

Every marker format (TRC, Qualisys TSV, wide CSV through ``inspect``; C3D in a child
interpreter, since a crash there would end the test session), marker sets and URDFs
(through ``convert``), the hand parameter file (``model``), manifests (CSV and
YAML, through ``batch`` up to its checks) and the glove matrices H, R and the
readings (``estimate``).  A few hundred cases, a fixed seed per format; a longer
sweep is ``python benchmarks/fuzz.py``.
"""

import shutil

import numpy as np
import pytest
from fuzzing import mutate, run_cli, run_subprocess_batch, sane_inspect, sane_table

from mocap2joints.conventions import DOF_NAMES
from mocap2joints.io import read_markers, write_markers
from mocap2joints.io.glove import write_H, write_R, write_readings
from mocap2joints.resources import DEFAULT_MARKERSET, model_path, sample_data_dir
from mocap2joints.synergy.priors import fit_prior, save_prior

SAMPLE = sample_data_dir()
SEED = 20261215

#: cases per target (kept small: the whole module runs in well under 40 s)
N = {"trc": 50, "qualisys": 40, "csv": 40, "c3d": 25, "markerset": 25, "urdf": 15,
     "params": 15, "manifest_csv": 20, "manifest_yaml": 20, "H": 20, "R": 15, "readings": 20}


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """Valid inputs of every kind (short recordings keep `convert` cheap)."""
    d = tmp_path_factory.mktemp("seeds")
    traj = read_markers(SAMPLE / "trials" / "S1_g003.trc")
    short = traj.select(list(traj.names)) if traj.n_frames <= 60 else _head(traj, 60)
    for fmt, ext in (("trc", ".trc"), ("qualisys", ".tsv"), ("csv", ".csv")):
        write_markers(d / f"m{ext}", short, **({} if fmt == "qualisys" else {"units": "mm"}))
    shutil.copy(SAMPLE / "trials" / "S1_g001.c3d", d / "m.c3d")
    shutil.copy(model_path(DEFAULT_MARKERSET), d / "markers.yaml")
    shutil.copy(model_path(), d / "hand.urdf")
    shutil.copy(model_path("hand_params.yaml"), d / "params.yaml")
    ds = d / "ds"
    ds.mkdir()
    (ds / "trials").mkdir()
    for name in ("S1_ref.trc", "S1_g1.trc", "S2_ref.trc", "S2_v1.trc"):
        shutil.copy(d / "m.trc", ds / "trials" / name)
    (ds / "manifest.csv").write_text(
        "subject,trial,file,role,object,glove,markerset,model,units\n"
        "S1,S1_ref,trials/S1_ref.trc,reference,,,,,\nS1,S1_g1,trials/S1_g1.trc,grasp,mug,,,,mm\n"
        "S2,S2_ref,trials/S2_ref.trc,reference,,,,,\nS2,S2_v1,trials/S2_v1.trc,validation,,,,,\n")
    (d / "manifest.yaml").write_text(
        "trials:\n"
        "  - {subject: S1, trial: S1_ref, file: trials/S1_ref.trc, role: reference}\n"
        "  - subject: S1\n    trial: S1_g1\n    file: trials/S1_g1.trc\n    role: grasp\n"
        "    object: mug\n  - {subject: S2, trial: S2_ref, file: trials/S2_ref.trc, role: reference}\n")
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 15)) * 0.3
    save_prior(d / "PRIOR.npz", fit_prior(X, dofs=DOF_NAMES))
    sensors = ("s1", "s2", "s3", "s4")
    write_H(d / "H.csv", rng.normal(size=(4, 15)), sensors=sensors, dofs=DOF_NAMES,
            offset=rng.normal(size=4))
    write_R(d / "R.csv", np.diag([0.01, 0.02, 0.015, 0.01]), sensors=sensors)
    write_readings(d / "readings.csv", rng.normal(size=(8, 4)), sensors=sensors,
                   ids=[f"p{i}" for i in range(8)])
    return d


def _head(traj, n):
    from mocap2joints.trajectories import MarkerTrajectories

    return MarkerTrajectories(positions=traj.positions[:n].copy(), names=traj.names,
                              rate_hz=traj.rate_hz, time=traj.time[:n].copy(), meta={})


def _cases(seed_file, n, tag, out_dir):
    """``n`` mutated copies of ``seed_file`` (deterministic per tag)."""
    rng = np.random.default_rng([SEED, sum(map(ord, tag))])
    data = seed_file.read_bytes()
    out_dir.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        mutated, what = mutate(data, rng)
        f = out_dir / f"{tag}{i:03d}{seed_file.suffix}"
        f.write_bytes(mutated)
        yield f, f"{tag} #{i}: {what}"


def _report(results):
    bad = [r for r in results if r.problems]
    return "\n".join(f"{r.what}: {'; '.join(r.problems)}" for r in bad[:10])


@pytest.mark.parametrize("fmt", ["trc", "qualisys", "csv"])
def test_fuzz_text_marker_formats(seeds, tmp_path, fmt):
    ext = {"trc": ".trc", "qualisys": ".tsv", "csv": ".csv"}[fmt]
    results = [run_cli(["inspect", f, "--json"], inputs=[f], sane=sane_inspect, what=what)
               for f, what in _cases(seeds / f"m{ext}", N[fmt], fmt, tmp_path)]
    assert not _report(results), _report(results)
    assert sum(r.code == 2 for r in results) > 0  # the mutations do reach the checks


def test_fuzz_c3d_in_a_child_process(seeds, tmp_path):
    files = [f for f, _ in _cases(seeds / "m.c3d", N["c3d"], "c3d", tmp_path)]
    results = run_subprocess_batch(files, lambda f: ["inspect", str(f), "--json"])
    assert len(results) == len(files)
    assert not _report(results), _report(results)


def test_fuzz_markerset_yaml(seeds, tmp_path):
    trial = seeds / "m.trc"
    out = tmp_path / "o.csv"
    results = [run_cli(["convert", trial, "--markers", f, "-o", out, "--no-plots", "--force"],
                       inputs=[f, trial], sane=sane_table(out), what=what)
               for f, what in _cases(seeds / "markers.yaml", N["markerset"], "ms", tmp_path)]
    assert not _report(results), _report(results)


def test_fuzz_urdf(seeds, tmp_path):
    trial = seeds / "m.trc"
    out = tmp_path / "o.csv"
    results = [run_cli(["convert", trial, "--model", f, "-o", out, "--no-plots", "--force"],
                       inputs=[f, trial], sane=sane_table(out), what=what)
               for f, what in _cases(seeds / "hand.urdf", N["urdf"], "urdf", tmp_path)]
    assert not _report(results), _report(results)


def test_fuzz_hand_params(seeds, tmp_path):
    out = tmp_path / "h.urdf"
    results = [run_cli(["model", f, "-o", out, "--force"], inputs=[f], what=what)
               for f, what in _cases(seeds / "params.yaml", N["params"], "params", tmp_path)]
    assert not _report(results), _report(results)


@pytest.mark.parametrize("kind", ["manifest_csv", "manifest_yaml"])
def test_fuzz_manifests(seeds, tmp_path, kind, monkeypatch):
    """Up to the manifest checks: a valid mutated manifest stops before calibrating."""
    from mocap2joints.dataset import batch

    def stop(*_a, **_k):
        raise batch.Mocap2JointsError("stopped after the checks (fuzz)")

    monkeypatch.setattr(batch, "_run_locked", stop)
    ds = seeds / "ds"
    src = ds / "manifest.csv" if kind == "manifest_csv" else seeds / "manifest.yaml"
    name = "manifest.csv" if kind == "manifest_csv" else "manifest.yaml"
    results = []
    for f, what in _cases(src, N[kind], kind, tmp_path / "cases"):
        case = tmp_path / "case"
        if case.exists():
            shutil.rmtree(case)
        shutil.copytree(ds / "trials", case / "trials")
        shutil.copy(f, case / name)
        inputs = [case / name, *sorted((case / "trials").iterdir())]
        results.append(run_cli(["batch", case, "-o", tmp_path / "out", "--jobs", "0", "-q",
                                "--force"], inputs=inputs, what=what))
    assert not _report(results), _report(results)


@pytest.mark.parametrize("kind", ["H", "R", "readings"])
def test_fuzz_glove_matrices(seeds, tmp_path, kind):
    out = tmp_path / "est.csv"
    results = []
    for f, what in _cases(seeds / f"{kind}.csv", N[kind], kind, tmp_path):
        files = {"H": seeds / "H.csv", "R": seeds / "R.csv", "readings": seeds / "readings.csv",
                 kind: f}
        argv = ["estimate", files["readings"], "--prior", seeds / "PRIOR.npz", "--H", files["H"],
                "--R", files["R"], "-o", out, "--force"]
        results.append(run_cli(argv, inputs=list(files.values()), sane=sane_table(out),
                               what=what))
    assert not _report(results), _report(results)
