"""Small file helpers shared across the package: JSON records, digests, removal.

JSON is written atomically (:func:`~mocap2joints.io.atomic.atomic_write_text`) with
numpy-safe serialisation (:func:`json_default`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.errors import FileFormatError
from mocap2joints.io.atomic import atomic_write_text

__all__ = ["json_default", "read_bytes", "read_json", "remove_file", "sha256_file",
           "write_json"]


def read_bytes(path: str | Path) -> bytes:
    """The bytes of ``path``; a :class:`FileFormatError` naming the file when unreadable."""
    path = Path(path)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"cannot read file: {exc.strerror}", path=path) from None


def sha256_file(path: str | Path | None) -> str | None:
    """SHA-256 (hex) of a file's bytes, read in 1 MiB blocks; ``None`` for ``None``."""
    if path is None:
        return None
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def json_default(obj: Any) -> Any:
    """``json.dumps(default=...)`` for numpy scalars/arrays, paths, dataclasses and sets."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj, key=str)
    return str(obj)


def read_json(path: str | Path) -> dict | None:
    """A JSON file's contents; ``None`` when it is missing or not valid JSON."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def write_json(path: str | Path, data: dict) -> None:
    """Write ``data`` as indented JSON, atomically (temporary file, then rename)."""
    atomic_write_text(path, json.dumps(data, indent=2, default=json_default) + "\n")


def remove_file(path: str | Path) -> None:
    """Delete a file; a file that is already gone is not an error."""
    try:
        Path(path).unlink()
    except FileNotFoundError:
        pass
