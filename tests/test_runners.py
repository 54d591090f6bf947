"""Batch runners (dataset/runners.py): results keyed by call, failures collected, not raised.

The calls are standard-library functions (picklable by reference, no test module to
import in the workers): ``operator.add`` succeeds, ``math.sqrt(-1)`` raises
``ValueError`` and ``os._exit`` kills its worker process.
"""

import math
import operator
import os
from collections import deque

import pytest

from mocap2joints.dataset.runners import InProcess, LocalPool, WorkerCrashed, make_runner
from mocap2joints.errors import ConfigError, Mocap2JointsError


def test_in_process_runs_calls_appended_while_iterating():
    pending = deque([(("trial", "a"), operator.add, (1, 2))])
    out = []
    for key, res in InProcess().run(pending):
        out.append((key, res))
        if key == ("trial", "a"):  # a subject's trials are queued once it is done
            pending.append((("trial", "b"), operator.mul, (3, 4)))
    assert out == [(("trial", "a"), 3), (("trial", "b"), 12)]


def test_in_process_propagates_exceptions():
    with pytest.raises(ValueError, match="math domain"):
        list(InProcess().run(deque([(("trial", "x"), math.sqrt, (-1.0,))])))


def test_local_pool_collects_failures_and_survives_a_dying_worker():
    calls = [(("trial", f"ok{i}"), operator.add, (i, 10)) for i in range(3)]
    calls.insert(1, (("trial", "raises"), math.sqrt, (-1.0,)))
    calls.insert(3, (("trial", "dies"), os._exit, (3,)))
    pending = deque(calls)
    before = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS")}
    runner = LocalPool(2)
    try:
        results = {}
        for key, res in runner.run(pending):
            assert key not in results  # every call answers exactly once
            results[key] = res
            if key == ("trial", "ok0"):
                pending.append((("trial", "late"), operator.mul, (6, 7)))
    finally:
        runner.close()
    assert set(results) == {k for k, _, _ in calls} | {("trial", "late")}
    assert [results[("trial", f"ok{i}")] for i in range(3)] == [10, 11, 12]
    assert results[("trial", "late")] == 42
    assert isinstance(results[("trial", "raises")], ValueError)
    crash = results[("trial", "dies")]
    assert isinstance(crash, WorkerCrashed) and isinstance(crash, Mocap2JointsError)
    assert "died" in str(crash)
    # the worker-thread settings are restored on close
    assert {k: os.environ.get(k) for k in before} == before


def test_make_runner_choices():
    assert isinstance(make_runner(0, None, 5), InProcess)
    with pytest.raises(ConfigError, match="jobs must be >= 0"):
        make_runner(-1, None, 5)
    pool = make_runner(8, None, 3)  # never more workers than tasks
    try:
        assert isinstance(pool, LocalPool) and pool.jobs == 3
    finally:
        pool.close()


_PRELOAD_PROBE = """
import sys
import numpy as np
import mocap2joints.ik.warm as w
from mocap2joints.calibration.subject import Subject
from mocap2joints.ik import _kernel
from mocap2joints.io import _csvformat, _numparse, write_angle_table
from mocap2joints.kinematics.model import load_model
from mocap2joints.pipeline import process_trial

kernels = (_csvformat._rows, _numparse._parse, _kernel.solve_batch)
warm = [list(f.signatures) for f in kernels]
res = process_trial(sys.argv[1], Subject(load_model(), np.zeros(15)))
write_angle_table(sys.argv[2], res.table)
print(w.warm_kernel(), all(warm), warm == [list(f.signatures) for f in kernels])
"""


def test_the_forkserver_preload_loads_every_compiled_kernel(tmp_path):
    """``ik.warm`` (in the pool's preload list) compiles (or loads) the IK kernel, the
    marker parser and the CSV row formatter for the signatures a trial uses, so forked
    workers inherit them: converting a trial and writing its CSV adds none.

    Oracle: numba's own record of the compiled signatures, in a fresh interpreter.
    """
    import subprocess
    import sys

    from mocap2joints.resources import sample_data_dir

    trial = sample_data_dir() / "trials" / "S1_g003.trc"
    out = subprocess.run([sys.executable, "-c", _PRELOAD_PROBE, str(trial),
                          str(tmp_path / "a.csv")], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-3:] == ["True"] * 3
    from mocap2joints.dataset.runners import _PRELOAD

    assert "mocap2joints.ik.warm" in _PRELOAD
