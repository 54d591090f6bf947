"""What a batch may write, and one batch per output folder at a time.

* :func:`check_output_folder` refuses an output folder that is, contains or holds
  part of the dataset (``batch DS -o DS`` once deleted a trial's own wide-CSV
  input), and a folder holding files a batch writes (``summary.csv`` ...) that no
  batch of this package wrote, unless ``force``.  A folder is recognised as a batch
  output by its run record (``run.json`` or the lock file, both naming the package),
  so that re-running into it is a resume.
* :class:`BatchLock` holds an exclusive ``flock`` on ``OUT/.mocap2joints-batch.lock``
  for the whole run; a second batch into the same folder is refused with one line
  naming the first one's process id.  The kernel releases the lock when the holder
  dies, however it dies, so a killed run never leaves a stale lock.  The run record
  ``run.json`` is written before the first task (``"status": "running"``) and again,
  complete, at the end.
"""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path

from mocap2joints.errors import OutputError

__all__ = ["LOCK_NAME", "BATCH_OUTPUTS", "BatchLock", "check_output_folder", "is_batch_output"]

#: The lock file (removed at the end of the run).
LOCK_NAME = ".mocap2joints-batch.lock"
#: Names a batch writes at the top of its output folder.
BATCH_OUTPUTS = ("summary.csv", "postures.csv", "validation_postures.csv", "glove_static.csv",
                 "glove_noise.csv", "run.json", "trials", "subjects")


def _record(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_batch_output(out: Path) -> bool:
    """``True`` when ``out`` holds a run record of a ``mocap2joints batch``."""
    return any((_record(out / name) or {}).get("package") == "mocap2joints"
               for name in ("run.json",))


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def check_output_folder(out: Path, root: Path, inputs, *, force: bool) -> None:
    """Refuse an output folder a batch must not write into (see the module docstring).

    Parameters
    ----------
    out : Path
        The output folder (resolved).
    root : Path
        The dataset folder (resolved).
    inputs : iterable of Path
        Every input file of the run (manifest, recordings, gloves, marker sets, models).
    force : bool
        ``batch --force``: files of a foreign folder may be replaced (inputs never).

    Raises
    ------
    OutputError
    """
    out, root = Path(os.path.realpath(out)), Path(os.path.realpath(root))
    if out.exists() and not out.is_dir():
        raise OutputError(f"output folder {out} is a file; give a folder", path=out)
    if out == root or _inside(root, out):
        raise OutputError(f"output folder {out} overlaps the dataset {root}: the outputs "
                          "would mix with (and could replace) the inputs; choose a folder "
                          "outside the dataset", path=out)
    for p in inputs:
        if p is not None and _inside(Path(os.path.realpath(p)), out):
            raise OutputError(f"output folder {out} holds the input {p}: a batch never writes "
                              "where its inputs are; choose another output folder", path=out)
    if not out.is_dir() or is_batch_output(out) or force:
        return
    foreign = [n for n in BATCH_OUTPUTS if (out / n).exists()]
    if foreign:
        raise OutputError(f"output folder {out} holds {', '.join(foreign)} not written by "
                          "mocap2joints batch (no run record); choose an empty folder or pass "
                          "--force to replace them", path=out)


class BatchLock:
    """An exclusive lock on an output folder for the duration of a batch.

    Use as a context manager.  Without ``fcntl`` (Windows) the lock is a no-op.
    """

    def __init__(self, out: Path, *, dataset: Path):
        self.path = Path(out) / LOCK_NAME
        self.dataset = dataset
        self._fd: int | None = None

    def __enter__(self) -> BatchLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not on POSIX
            return self
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _record(self.path) or {}
                os.close(fd)
                raise OutputError(
                    f"another batch (pid {holder.get('pid', '?')}, started "
                    f"{holder.get('started', '?')}) is writing into {self.path.parent}; wait for "
                    "it to finish or choose another output folder",
                    path=self.path.parent) from None
            try:  # the holder may have removed the file between our open and flock
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        record = {"package": "mocap2joints", "pid": os.getpid(),
                  "started": datetime.now(UTC).isoformat(timespec="seconds"),
                  "dataset": str(self.dataset)}
        os.ftruncate(fd, 0)
        os.write(fd, (json.dumps(record) + "\n").encode())
        self._fd = fd
        self.start_record()
        return self

    def start_record(self) -> None:
        """Write ``run.json`` as "running" unless the folder already has a batch record."""
        from mocap2joints import __version__
        from mocap2joints.io.files import write_json

        out = self.path.parent
        if not is_batch_output(out):
            write_json(out / "run.json", {
                "package": "mocap2joints", "version": __version__, "status": "running",
                "dataset": str(self.dataset),
                "started": datetime.now(UTC).isoformat(timespec="seconds")})

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            # removed while held, so a batch that opened it meanwhile re-checks the inode
            try:
                self.path.unlink()
            except OSError:
                pass
            os.close(self._fd)  # releases the flock
            self._fd = None
