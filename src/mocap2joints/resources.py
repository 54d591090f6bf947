"""Locate bundled files (models, sample data) with importlib.resources.

In an installed wheel they live inside the package (``mocap2joints/models``,
``mocap2joints/data/sample``); in a source checkout they are the top-level
``models/`` and ``data/sample/`` folders.  Never relative to the working directory.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["model_path", "sample_data_dir", "DEFAULT_URDF", "DEFAULT_MARKERSET"]

DEFAULT_URDF = "hand15.urdf"
DEFAULT_MARKERSET = "markers19.yaml"


def _bundled(*parts: str) -> Path:
    """``mocap2joints/<parts>`` in a wheel, ``<repo>/<parts>`` in a source checkout.

    The layout is decided by the top folder (``models``, ``data``), not by the file, so
    a missing file gets a path in the right place (and the caller's error names it).
    """
    pkg = Path(str(files("mocap2joints")))
    if pkg.joinpath(parts[0]).is_dir():
        return pkg.joinpath(*parts)
    return pkg.parent.parent.joinpath(*parts)  # src layout: <repo>/src/mocap2joints


def model_path(name: str = DEFAULT_URDF) -> Path:
    """Path of a bundled model file (``hand15.urdf``, ``markers19.yaml``, ...)."""
    return _bundled("models", name)


def sample_data_dir() -> Path:
    """Folder of the bundled synthetic sample dataset."""
    return _bundled("data", "sample")
