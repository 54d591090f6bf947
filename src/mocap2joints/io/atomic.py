"""Atomic file output: write to a temporary file beside the target, then rename.

A crash or an error never leaves a partial file under the final name.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["TEMP_MARK", "atomic_path", "atomic_write_text", "sweep_temporaries"]

#: Marker in the name of every temporary :func:`atomic_path` creates.
TEMP_MARK = "m2jtmp"
#: Names :func:`atomic_path` gives its temporaries:
#: ``.<target name>.m2jtmp-<8 random chars><suffix>``; only these are ever swept.
_TEMP = re.compile(r"^\.(?P<target>.+)\." + TEMP_MARK
                   + r"-[A-Za-z0-9_]{8}(?P<suffix>\.[^.]*)?$")


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``target``; rename it onto ``target`` on success.

    The temporary keeps the target's suffix (some writers choose the format by it).
    On an exception the temporary is removed and the target is left untouched.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{TEMP_MARK}-",
                               suffix=suffix or target.suffix,
                               dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes the file private (0600); give it the permissions a plain open()
        # would (0666 minus the umask), so outputs in shared lab folders stay readable
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _umask() -> int:
    """The process umask, read without changing it where the OS allows (Linux)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # elsewhere: read by setting (briefly process-wide)
    os.umask(mask)
    return mask


def atomic_write_text(target: str | Path, text: str) -> None:
    """Write ``text`` to ``target`` atomically (UTF-8)."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def sweep_temporaries(root: str | Path, *, recursive: bool = True) -> list[Path]:
    """Remove temporaries that :func:`atomic_path` left behind, in (or below) ``root``.

    A process killed by a signal (a batch worker terminated when its pool broke, an
    out-of-memory kill) does not run ``finally`` clauses, so its temporary stays.  Call
    this only when no writer is active in ``root``.  A file counts as a temporary only
    when its name is ``.<target>.m2jtmp-<8 random chars><target suffix>``, the
    package's own marker: a user's ``.env.12345678`` or ``.thesis.tex.backup01.tex``
    is never touched.

    Parameters
    ----------
    root : path
        Folder to sweep.
    recursive : bool
        Also sweep its sub-folders (``False``: only ``root`` itself).

    Returns
    -------
    list of Path
        The files removed.
    """
    removed: list[Path] = []
    root = Path(root)
    if not root.is_dir():
        return removed
    for p in (root.rglob(".*") if recursive else root.glob(".*")):
        m = _TEMP.match(p.name)
        if p.is_file() and m and (m.group("suffix") or "") == Path(m.group("target")).suffix:
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed
