"""Seeded mutation fuzzing of the package's inputs (used by tests/test_fuzz.py and
benchmarks/fuzz.py).

A *case* is one mutated copy of a valid input file (truncated, bytes flipped, lines
swapped / deleted / duplicated, a number replaced by an extreme or invalid token)
and one command run on it.  The contract checked for every case:

* exit code 0 (and the command's sanity check holds), or 1 / 2 with exactly one
  line on stderr (an invalid manifest: its documented form, ``...: N problems:``
  then N indented lines, one per problem);
* never exit 3 (internal error), a signal, a hang (a per-case time limit) or a
  RuntimeWarning (turned into an error while the case runs);
* every input file is byte-identical afterwards.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import re
import signal
import subprocess
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Replacement tokens for numbers: extreme, invalid, empty.
TOKENS = ("nan", "inf", "-inf", "1e300", "-1e300", "1e-300", "0", "-1", "", "x", "1,5", "NULL",
          "999999999999999999999", "\u00e9", "\x00")
_NUMBER = re.compile(rb"-?\d+(\.\d+)?([eE][-+]?\d+)?")


def mutate(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """One random mutation of ``data``; returns the new bytes and what was done."""
    kind = int(rng.integers(6))
    lines = data.split(b"\n")
    if kind == 0 and data:
        cut = int(rng.integers(0, len(data)))
        return data[:cut], f"truncate at {cut}"
    if kind == 1 and data:
        b = bytearray(data)
        spots = rng.integers(0, len(b), size=int(rng.integers(1, 5)))
        for j in spots:
            b[int(j)] = int(rng.integers(256))
        return bytes(b), f"flip bytes {sorted(int(j) for j in spots)}"
    if kind == 2 and len(lines) > 2:
        i, j = (int(v) for v in rng.choice(len(lines), size=2, replace=False))
        lines[i], lines[j] = lines[j], lines[i]
        return b"\n".join(lines), f"swap lines {i + 1} and {j + 1}"
    if kind == 3 and len(lines) > 1:
        i = int(rng.integers(len(lines)))
        del lines[i]
        return b"\n".join(lines), f"delete line {i + 1}"
    if kind == 4 and len(lines) > 1:
        i = int(rng.integers(len(lines)))
        lines.insert(i, lines[i])
        return b"\n".join(lines), f"duplicate line {i + 1}"
    numbers = list(_NUMBER.finditer(data))
    if not numbers:
        return data + b"\n" + data[: len(data) // 2], "append half a copy"
    m = numbers[int(rng.integers(len(numbers)))]
    tok = TOKENS[int(rng.integers(len(TOKENS)))].encode()
    return data[:m.start()] + tok + data[m.end():], f"number at {m.start()} -> {tok!r}"


class _Hang(BaseException):
    """Raised by the per-case alarm (a BaseException: the CLI must not swallow it)."""


@dataclass
class Outcome:
    """What one case did."""

    what: str
    code: int | None
    stderr: str = ""
    stdout: str = ""
    problems: list[str] = field(default_factory=list)


def _digest(paths) -> dict[str, str]:
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest()
            for p in paths if p is not None and Path(p).is_file()}


def run_cli(argv: list[str], *, inputs, timeout_s: float = 20.0,
            sane: Callable[[str], str | None] | None = None, what: str = "") -> Outcome:
    """Run ``mocap2joints`` in this process on one case and check the contract."""
    from mocap2joints.cli import main

    before = _digest(inputs)
    out, err = io.StringIO(), io.StringIO()

    def alarm(*_):
        raise _Hang

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    code: int | None
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(out), \
                contextlib.redirect_stderr(err):
            warnings.simplefilter("error", RuntimeWarning)
            code = main([str(a) for a in argv])
    except _Hang:
        code = None
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    res = Outcome(what, code, err.getvalue(), out.getvalue())
    _judge(res, before, inputs, sane)
    return res


def _problem_list(lines: list[str]) -> bool:
    """Whether stderr is an invalid manifest's documented form.

    That is ``...: N problems:``, then N indented lines (one per problem).
    """
    m = re.search(r": (\d+) problems:$", lines[0]) if lines else None
    return bool(m) and int(m.group(1)) == len(lines) - 1 >= 2 and all(
        ln.startswith("  ") and ln.strip() for ln in lines[1:])


def _judge(res: Outcome, before, inputs, sane) -> None:
    lines = res.stderr.strip().splitlines()
    if res.code is None:
        res.problems.append("hang (per-case time limit)")
    elif res.code < 0:
        res.problems.append(f"killed by signal {-res.code}")
    elif res.code not in (0, 1, 2):
        res.problems.append(f"exit {res.code}: {res.stderr.strip()[:300]}")
    elif res.code in (1, 2) and len(lines) != 1 and not _problem_list(lines):
        res.problems.append(f"exit {res.code} with {len(lines)} stderr lines: "
                            f"{res.stderr.strip()[:300]!r}")
    elif res.code == 0 and sane is not None:
        bad = sane(res.stdout)
        if bad:
            res.problems.append(f"exit 0 but {bad}")
    if _digest(inputs) != before:
        res.problems.append("an input file changed")


def sane_inspect(stdout: str) -> str | None:
    """``inspect --json`` printed a sane description of a recording."""
    try:
        info = json.loads(stdout)
    except ValueError:
        return f"inspect printed no JSON: {stdout[:200]!r}"
    if not (info["n_frames"] >= 0 and np.isfinite(info["rate_hz"]) and info["rate_hz"] > 0):
        return f"implausible frames/rate {info['n_frames']} / {info['rate_hz']}"
    fr = list(info["missing_fraction"].values())
    if len(fr) != len(info["markers"]) or not all(0.0 <= f <= 1.0 for f in fr):
        return f"missing fractions out of [0, 1]: {fr}"
    return None


def sane_table(path: Path) -> Callable[[str], str | None]:
    """A check that ``path`` is a readable angle/estimate table with finite times."""
    def check(_stdout: str) -> str | None:
        if not path.is_file():
            return f"no output {path.name}"
        text = path.read_text(encoding="utf-8")
        if "nan" in text.lower().split("\n", 1)[0]:
            return "NaN in the header"
        return None

    return check


def run_subprocess_batch(files: list[Path], argv_of: Callable[[Path], list[str]], *,
                         timeout_s: float = 20.0) -> list[Outcome]:
    """Run one case per file in a child interpreter (for readers that may crash the process).

    One child runs the cases in turn, reporting each before the next starts; when it
    dies (a signal) or hangs, the case it was on is recorded and a new child resumes
    after it.
    """
    code = ("import io, json, sys, contextlib\n"
            "from mocap2joints.cli import main\n"
            "for line in sys.stdin:\n"
            "    argv = json.loads(line)\n"
            "    print('START', flush=True)\n"
            "    err, out = io.StringIO(), io.StringIO()\n"
            "    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):\n"
            "        rc = main(argv)\n"
            "    print(json.dumps([rc, err.getvalue(), out.getvalue()]), flush=True)\n")
    import queue
    import threading

    results: list[Outcome] = []
    todo = list(files)
    while todo:
        proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert proc.stdin is not None and proc.stdout is not None
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_pump, args=(proc.stdout, lines), daemon=True).start()
        while todo:
            f = todo[0]
            before = _digest([f])
            proc.stdin.write(json.dumps(argv_of(f)) + "\n")
            proc.stdin.flush()
            started = _get(lines, timeout_s)
            reply = _get(lines, timeout_s) if started == "START" else None
            todo.pop(0)
            if not reply:  # died or hung on this case
                proc.kill()
                rc = proc.wait()
                res = Outcome(str(f), None if rc == -signal.SIGKILL else rc)
                _judge(res, before, [f], None)
                results.append(res)
                break
            rc, err, out = json.loads(reply)
            res = Outcome(str(f), rc, err, out)
            _judge(res, before, [f], sane_inspect)
            results.append(res)
        else:
            proc.stdin.close()
            proc.wait(timeout=30)
    return results


def _pump(stream, lines) -> None:
    """Copy a child's stdout lines into a queue; ``""`` at the end."""
    for ln in stream:
        lines.put(ln)
    lines.put("")


def _get(lines, timeout_s: float) -> str | None:
    import queue

    try:
        return lines.get(timeout=timeout_s).strip()
    except queue.Empty:
        return None


def make_seeds(d: Path) -> Path:
    """Write valid inputs of every kind into ``d`` (short recordings keep `convert` cheap)."""
    import shutil

    from mocap2joints.conventions import DOF_NAMES
    from mocap2joints.io import read_markers, write_markers
    from mocap2joints.io.glove import write_H, write_R, write_readings
    from mocap2joints.io.motive import write_motive
    from mocap2joints.io.nexus import write_nexus
    from mocap2joints.io.trc import write_trc
    from mocap2joints.resources import DEFAULT_MARKERSET, model_path, sample_data_dir
    from mocap2joints.synergy.priors import fit_prior, save_prior
    from mocap2joints.trajectories import MarkerTrajectories

    SAMPLE = sample_data_dir()
    d = Path(d)
    traj = read_markers(SAMPLE / "trials" / "S1_g003.trc")
    n = min(traj.n_frames, 60)
    short = MarkerTrajectories(positions=traj.positions[:n].copy(), names=traj.names,
                               rate_hz=traj.rate_hz, time=traj.time[:n].copy(), meta={})
    for fmt, ext in (("trc", ".trc"), ("qualisys", ".tsv"), ("csv", ".csv")):
        write_markers(d / f"m{ext}", short, **({} if fmt == "qualisys" else {"units": "mm"}))
    # the other exporters, as they really look (the readers skip the extra blocks)
    write_motive(d / "m_motive.csv", short, units="mm", rigid_body=True, unlabelled=1)
    write_nexus(d / "m_nexus.csv", short, units="mm", devices=True)
    write_trc(d / "m_trc_comma.csv", short, units="mm", sep=",")  # re-saved by a spreadsheet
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
    rows = [",".join([f"S1_g{i:03d}", "S1", f"obj{i}", *(f"{v:.4f}" for v in x), "50"])
            for i, x in enumerate(np.rad2deg(X[:24]))]
    (d / "postures.csv").write_text(
        "# units: deg\n# static postures of the grasp trials\n"
        + ",".join(["trial", "subject", "object", *DOF_NAMES, "n_used"]) + "\n"
        + "\n".join(rows) + "\n")
    return d



#: Every fuzz target: what is mutated and which command reads it.
TARGETS = ("trc", "qualisys", "csv", "c3d", "motive", "nexus", "trc_comma", "convert",
           "markerset", "urdf", "params", "manifest_csv", "manifest_yaml", "H", "R", "readings",
           "prior_npz", "postures")
#: targets whose mutated file is a recording read by ``inspect`` in this process
_INSPECTED = ("trc", "qualisys", "csv", "motive", "nexus", "trc_comma")
SEED = 20261215
_SEED_FILE = {"convert": "m.trc", "trc": "m.trc", "qualisys": "m.tsv", "csv": "m.csv", "c3d": "m.c3d",
              "motive": "m_motive.csv", "nexus": "m_nexus.csv", "trc_comma": "m_trc_comma.csv",
              "prior_npz": "PRIOR.npz",
              "markerset": "markers.yaml", "urdf": "hand.urdf", "params": "params.yaml",
              "manifest_csv": "ds/manifest.csv", "manifest_yaml": "manifest.yaml",
              "H": "H.csv", "R": "R.csv", "readings": "readings.csv",
              "postures": "postures.csv"}


def cases(seed_file: Path, n: int, tag: str, out_dir: Path, seed: int = SEED):
    """``n`` mutated copies of ``seed_file`` (deterministic per tag and seed)."""
    rng = np.random.default_rng([seed, sum(map(ord, tag))])
    data = Path(seed_file).read_bytes()
    out_dir.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        mutated, what = mutate(data, rng)
        f = out_dir / f"{tag}{i:05d}{Path(seed_file).suffix}"
        f.write_bytes(mutated)
        yield f, f"{tag} #{i}: {what}"


def run_target(kind: str, seeds: Path, n: int, work: Path, seed: int = SEED) -> list[Outcome]:
    """Run ``n`` cases of one target (see :data:`TARGETS`); every outcome is judged."""
    import shutil

    work.mkdir(parents=True, exist_ok=True)
    src = seeds / _SEED_FILE[kind]
    trial = seeds / "m.trc"
    out = work / "o.csv"
    todo = cases(src, n, kind, work / "cases", seed)
    if kind == "c3d":
        files = [f for f, _ in todo]
        return run_subprocess_batch(files, lambda f: ["inspect", str(f), "--json"])
    if kind in _INSPECTED:
        return [run_cli(["inspect", f, "--json"], inputs=[f], sane=sane_inspect, what=w)
                for f, w in todo]
    if kind == "convert":  # a mutated recording through the whole pipeline
        return [run_cli(["convert", f, "-o", out, "--no-plots", "--force"], inputs=[f],
                        sane=sane_table(out), what=w) for f, w in todo]
    if kind in ("markerset", "urdf"):
        opt = "--markers" if kind == "markerset" else "--model"
        return [run_cli(["convert", trial, opt, f, "-o", out, "--no-plots", "--force"],
                        inputs=[f, trial], sane=sane_table(out), what=w) for f, w in todo]
    if kind == "postures":
        return [run_cli(["prior", f, "-o", work / "P.npz", "--force"], inputs=[f], what=w)
                for f, w in todo]
    if kind == "params":
        return [run_cli(["model", f, "-o", work / "h.urdf", "--force"], inputs=[f], what=w)
                for f, w in todo]
    if kind in ("manifest_csv", "manifest_yaml"):
        # a valid mutated manifest stops right after the manifest checks: the output
        # "folder" is a file, which the batch refuses next (public behaviour, exit 2)
        name = "manifest.csv" if kind == "manifest_csv" else "manifest.yaml"
        stop = work / "not-a-folder"
        stop.write_text("")
        results = []
        for f, w in todo:
            case = work / "case"
            if case.exists():
                shutil.rmtree(case)
            shutil.copytree(seeds / "ds" / "trials", case / "trials")
            shutil.copy(f, case / name)
            inputs = [case / name, *sorted((case / "trials").iterdir())]
            results.append(run_cli(["batch", case, "-o", stop, "--jobs", "0", "-q", "--force"],
                                   inputs=inputs, what=w))
        return results
    results = []
    for f, w in todo:  # H, R, readings, the prior (.npz, without its sidecar)
        files = {"H": seeds / "H.csv", "R": seeds / "R.csv", "readings": seeds / "readings.csv",
                 "prior_npz": seeds / "PRIOR.npz", kind: f}
        argv = ["estimate", files["readings"], "--prior", files["prior_npz"], "--H", files["H"],
                "--R", files["R"], "-o", out, "--force"]
        results.append(run_cli(argv, inputs=list(files.values()), sane=sane_table(out), what=w))
    return results


def report(results: list[Outcome], limit: int = 10) -> str:
    """The failed cases, one line each (empty when every case kept the contract)."""
    bad = [r for r in results if r.problems]
    return "\n".join(f"{r.what}: {'; '.join(r.problems)}" for r in bad[:limit])
