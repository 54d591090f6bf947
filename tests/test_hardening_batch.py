"""Batch safety: overlap, foreign folders, locks, own temporaries, time-outs, orphans, Ctrl-C.

Refusals happen before any work, so most cases use a manifest over empty files; the
process cases (time-out, parent killed, interrupt during pool start-up) use the
local pool itself with ``time.sleep`` as the task.
"""

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import deque

import pytest

from mocap2joints.cli import main
from mocap2joints.dataset.guard import LOCK_NAME, BatchLock
from mocap2joints.dataset.runners import LocalPool, TaskTimeout
from mocap2joints.errors import DatasetError, OutputError
from mocap2joints.io.atomic import atomic_path, sweep_temporaries


@pytest.fixture
def dataset(tmp_path):
    root = tmp_path / "DS"
    (root / "trials").mkdir(parents=True)
    for name in ("S_ref.csv", "S_g1.csv"):
        (root / "trials" / name).write_text("time,A X,A Y,A Z\n0,1,2,3\n")
    (root / "manifest.csv").write_text("subject,trial,file,role\nS,S_ref,trials/S_ref.csv,reference\n"
                                       "S,S_g1,trials/S_g1.csv,grasp\n")
    return root


def _snapshot(root):
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize("where", ["same", "parent", "trials"])
def test_output_overlapping_the_dataset_is_refused(dataset, one_line_exit, where):
    out = {"same": dataset, "parent": dataset.parent, "trials": dataset / "trials"}[where]
    before = _snapshot(dataset)
    err = one_line_exit(["batch", dataset, "-o", out, "--jobs", "0", "--force"])
    assert "overlaps the dataset" in err or "holds the input" in err
    assert _snapshot(dataset) == before


def test_output_inside_the_dataset_without_inputs_is_fine(dataset):
    from mocap2joints.dataset.guard import check_output_folder
    from mocap2joints.dataset.manifest import load_dataset

    ds = load_dataset(dataset)
    check_output_folder(dataset / "out", ds.root, [t.file for t in ds.trials], force=False)


def test_foreign_summary_csv_is_not_overwritten(dataset, tmp_path, one_line_exit):
    out = tmp_path / "results"
    out.mkdir()
    (out / "summary.csv").write_text("my thesis numbers\n")
    err = one_line_exit(["batch", dataset, "-o", out, "--jobs", "0"])
    assert "summary.csv" in err and "--force" in err
    assert (out / "summary.csv").read_text() == "my thesis numbers\n"
    assert sorted(p.name for p in out.iterdir()) == ["summary.csv"]


def test_a_batch_folder_is_recognised_by_its_run_record(dataset, tmp_path):
    from mocap2joints.dataset.guard import check_output_folder

    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.csv").write_text("trial\n")
    with pytest.raises(OutputError):
        check_output_folder(out, dataset, [], force=False)
    (out / "run.json").write_text('{"package": "mocap2joints", "status": "running"}')
    check_output_folder(out, dataset, [], force=False)  # a resume, not an overwrite


def test_second_batch_into_a_locked_folder_is_refused(dataset, tmp_path, one_line_exit):
    out = tmp_path / "out"
    out.mkdir()
    with BatchLock(out, dataset=dataset):
        assert (out / "run.json").is_file()  # the run record exists from the start
        err = one_line_exit(["batch", dataset, "-o", out, "--jobs", "0"])
        assert f"pid {os.getpid()}" in err and "another batch" in err
    assert not (out / LOCK_NAME).exists()
    with BatchLock(out, dataset=dataset):  # released: the next run may take it
        pass


def test_lock_is_released_when_its_holder_is_killed(dataset, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    code = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from mocap2joints.dataset.guard import BatchLock
        with BatchLock(Path({str(out)!r}), dataset=Path({str(dataset)!r})):
            print("locked", flush=True)
            time.sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(OutputError, match="another batch"):
            BatchLock(out, dataset=dataset).__enter__()
        p.kill()
        p.wait(timeout=10)
        with BatchLock(out, dataset=dataset):  # no stale lock after SIGKILL
            pass
    finally:
        p.kill()


def test_manifest_csv_and_yaml_both_present_is_an_error(dataset, capsys):
    (dataset / "manifest.yaml").write_text("- {subject: S, trial: S_ref, file: trials/S_ref.csv, "
                                           "role: reference}\n")
    from mocap2joints.dataset.manifest import load_dataset

    with pytest.raises(DatasetError, match="several manifests"):
        load_dataset(dataset)


def test_sweep_touches_only_the_package_temporaries(tmp_path):
    user = [tmp_path / ".env.12345678", tmp_path / ".thesis.tex.backup01.tex",
            tmp_path / ".a.csv.abcdefgh.csv"]  # the old pattern, now a user's name
    for p in user:
        p.write_text("precious")
    with atomic_path(tmp_path / "b.csv") as tmp:
        orphan = tmp.with_name(tmp.name.replace("b.csv", "c.csv"))
        orphan.write_text("partial")  # what a killed writer of c.csv leaves
        tmp.write_text("ok")
    (tmp_path / "sub").mkdir()
    deep = tmp_path / "sub" / orphan.name
    deep.write_text("partial")
    assert sweep_temporaries(tmp_path, recursive=False) == [orphan]
    assert all(p.read_text() == "precious" for p in user) and deep.exists()


def test_per_task_timeout_fails_that_task_alone():
    pool = LocalPool(2, timeout=1.0)
    try:
        t0 = time.monotonic()
        calls = deque([(("trial", "stuck"), time.sleep, (60,)),
                       (("trial", "quick"), math.sqrt, (16.0,))])
        res = dict(pool.run(calls))
        elapsed = time.monotonic() - t0
    finally:
        pool.close()
    assert res[("trial", "quick")] == 4.0
    assert isinstance(res[("trial", "stuck")], TaskTimeout)
    assert "time limit of 1 s" in str(res[("trial", "stuck")])
    assert elapsed < 20  # not re-run in isolation for another full limit


def test_bad_timeout_is_a_config_error(dataset, tmp_path, one_line_exit):
    err = one_line_exit(["batch", dataset, "-o", tmp_path / "o", "--timeout", "-5"])
    assert "timeout" in err


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_end_when_the_parent_is_killed():
    code = textwrap.dedent("""
        import time
        from mocap2joints.dataset.runners import LocalPool, _timed_call
        pool = LocalPool(2)
        ex = pool._pool(2)
        futs = [ex.submit(_timed_call, time.sleep, None, (120,)) for _ in range(2)]
        time.sleep(0.5)
        print(" ".join(str(p) for p in ex._processes), flush=True)
        time.sleep(120)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(x) for x in p.stdout.readline().split()]
        assert len(pids) == 2 and all(map(_alive, pids))
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(map(_alive, pids)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(map(_alive, pids))
    finally:
        p.kill()


def test_interrupt_during_pool_startup_is_one_line(tmp_path):
    code = textwrap.dedent("""
        import time
        from collections import deque
        from mocap2joints.cli import main
        from mocap2joints.dataset.runners import LocalPool

        def run(args):
            print("starting", flush=True)
            pool = LocalPool(2)
            try:
                for _ in pool.run(deque([(("trial", str(i)), time.sleep, (30,)) for i in range(4)])):
                    pass
            except KeyboardInterrupt:
                pool.abort()
                raise
            return 0
        import mocap2joints.cli.model_cmd as m
        m.run = run
        m.io_paths = lambda a: ([], [])
        raise SystemExit(main(["model", "-o", "unused.urdf"]))
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=tmp_path, start_new_session=True)
    assert p.stdout.readline().strip() == "starting"
    time.sleep(0.4)  # the workers are starting (the forkserver imports the pipeline, > 1 s)
    os.killpg(p.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert err.strip().splitlines() == ["mocap2joints model: interrupted"], err


def test_batch_and_calibrate_into_a_path_that_is_a_file(dataset, tmp_path, one_line_exit):
    plain = tmp_path / "plain.txt"
    plain.write_text("notes")
    err = one_line_exit(["batch", dataset, "-o", plain, "--jobs", "0"])
    assert "is a file" in err
    err = one_line_exit(["calibrate", dataset / "trials" / "S_ref.csv", "-o", plain])
    assert "is a file, not a folder" in err
    assert plain.read_text() == "notes"


def test_timeout_option_reaches_the_local_pool(dataset, tmp_path, monkeypatch):
    from mocap2joints.dataset import batch

    seen = {}

    def fake_runner(jobs, scheduler, n, *, timeout=None):
        seen["timeout"] = timeout
        raise KeyboardInterrupt  # stop before any work

    monkeypatch.setattr(batch, "make_runner", fake_runner)
    for argv, expected in ((["--timeout", "7.5"], 7.5), ([], batch.DEFAULT_TIMEOUT_S)):
        assert main(["batch", str(dataset), "-o", str(tmp_path / "o"), "-q", *argv]) == 130
        assert seen.pop("timeout") == expected
