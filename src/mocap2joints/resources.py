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
    pkg = Path(str(files("mocap2joints")))
    inside = pkg.joinpath(*parts)
    if inside.exists():
        return inside
    # Source checkout (src layout): <repo>/src/mocap2joints -> <repo>/<parts[0] without pkg prefix>
    repo = pkg.parent.parent
    mapping = {"models": ("models",), "data": ("data",)}
    return repo.joinpath(*mapping.get(parts[0], (parts[0],)), *parts[1:])


def model_path(name: str = DEFAULT_URDF) -> Path:
    """Path of a bundled model file (``hand15.urdf``, ``markers19.yaml``, ...)."""
    return _bundled("models", name)


def sample_data_dir() -> Path:
    """Folder of the bundled synthetic sample dataset."""
    return _bundled("data", "sample")
