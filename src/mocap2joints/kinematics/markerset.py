"""Marker sets are data: which marker sits on which link, where, with what weight.

Schema (YAML)::

    palm: [P1, P2, P3]            # >= 3 markers on the root (palm) link -> palm frame
    markers:
      P1: {link: palm, offset: [0.060, 0.022, 0.015]}   # offset [m] in the link frame
      I1: {link: index_proximal, offset: [0.0458, 0, 0.008], weight: 1.0, label: RIPIP}

``weight`` (default 1) scales the marker's squared residual in IK; ``label`` is the
name in recordings when it differs from the marker name.  Validation against a model
(unknown links, undetermined joints) lives in :mod:`mocap2joints.kinematics.model`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from mocap2joints.errors import MarkerSetError
from mocap2joints.io.safeyaml import load_yaml
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["MarkerSpec", "MarkerSet", "load_markerset", "match_labels"]


@dataclass(frozen=True)
class MarkerSpec:
    """One marker: parent link, offset [m] in that link's frame, IK weight, file label."""

    name: str
    link: str
    offset: tuple[float, float, float]
    weight: float = 1.0
    label: str | None = None

    @property
    def file_label(self) -> str:
        """Label expected in recordings."""
        return self.label or self.name


@dataclass(frozen=True)
class MarkerSet:
    """An ordered set of markers; ``palm`` names the markers defining the palm frame."""

    palm: tuple[str, ...]
    markers: tuple[MarkerSpec, ...]
    source: str | None = None

    def __post_init__(self):
        names = [m.name for m in self.markers]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise MarkerSetError(f"{self._where()}duplicate marker names: {', '.join(dup)}",
                                 markers=tuple(dup))
        labels = [m.file_label for m in self.markers]
        dupl = sorted({n for n in labels if labels.count(n) > 1})
        if dupl:
            raise MarkerSetError(f"{self._where()}two markers share the file label(s) "
                                 f"{', '.join(dupl)}", markers=tuple(dupl))
        unknown = [p for p in self.palm if p not in names]
        if unknown:
            raise MarkerSetError(f"{self._where()}palm markers not defined under 'markers': "
                                 f"{', '.join(unknown)}", markers=tuple(unknown))
        if len(self.palm) < 3:
            raise MarkerSetError(f"{self._where()}the palm frame needs >= 3 markers, got "
                                 f"{len(self.palm)} ({', '.join(self.palm)})", markers=self.palm)
        pts = self.offsets[[names.index(p) for p in self.palm]]
        links = {self[p].link for p in self.palm}
        if len(links) != 1:
            raise MarkerSetError(f"{self._where()}palm markers must all be on the root link, "
                                 f"found links {', '.join(sorted(links))}", markers=self.palm)
        centred = pts - pts.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        if sv.size < 2 or sv[1] < 1e-3 * 1.0 or sv[1] < 1e-2 * sv[0]:
            raise MarkerSetError(f"{self._where()}palm markers {', '.join(self.palm)} are "
                                 "(nearly) collinear; they cannot define a frame",
                                 markers=self.palm)
        for m in self.markers:
            if not (np.isfinite(m.weight) and m.weight >= 0):
                raise MarkerSetError(f"{self._where()}marker {m.name}: weight must be >= 0, "
                                     f"got {m.weight}", markers=(m.name,))

    def _where(self) -> str:
        return f"{self.source}: " if self.source else ""

    # ----------------------------------------------------------------- views
    @property
    def names(self) -> tuple[str, ...]:
        """Marker names in set order."""
        return tuple(m.name for m in self.markers)

    @property
    def labels(self) -> tuple[str, ...]:
        """File labels in set order."""
        return tuple(m.file_label for m in self.markers)

    @property
    def offsets(self) -> np.ndarray:
        """Offsets (M, 3) [m]."""
        return np.array([m.offset for m in self.markers], dtype=float).reshape(-1, 3)

    @property
    def weights(self) -> np.ndarray:
        """IK weights (M,)."""
        return np.array([m.weight for m in self.markers], dtype=float)

    @property
    def palm_indices(self) -> np.ndarray:
        """Indices of the palm markers in set order."""
        return np.array([self.names.index(p) for p in self.palm], dtype=int)

    def __getitem__(self, name: str) -> MarkerSpec:
        for m in self.markers:
            if m.name == name:
                return m
        raise MarkerSetError(f"{self._where()}no marker {name!r} (have: {', '.join(self.names)})",
                             markers=(name,))

    def with_offsets(self, offsets: dict[str, np.ndarray]) -> MarkerSet:
        """A copy with some marker offsets replaced (calibration)."""
        new = tuple(
            MarkerSpec(m.name, m.link, _xyz(offsets[m.name]), m.weight, m.label)
            if m.name in offsets else m
            for m in self.markers
        )
        return MarkerSet(self.palm, new, self.source)

    def to_dict(self) -> dict:
        """Plain dict in the YAML schema."""
        out: dict = {"palm": list(self.palm), "markers": {}}
        for m in self.markers:
            d: dict = {"link": m.link, "offset": [round(float(v), 9) for v in m.offset]}
            if m.weight != 1.0:
                d["weight"] = float(m.weight)
            if m.label:
                d["label"] = m.label
            out["markers"][m.name] = d
        return out

    def to_yaml(self) -> str:
        """YAML text (flow style per marker, one line each)."""
        d = self.to_dict()
        lines = ["palm: [" + ", ".join(d["palm"]) + "]", "markers:"]
        for name, spec in d["markers"].items():
            lines.append(f"  {name}: " + yaml.safe_dump(spec, default_flow_style=True,
                                                        sort_keys=False).strip())
        return "\n".join(lines) + "\n"


def load_markerset(path: str | Path | None = None) -> MarkerSet:
    """Read a marker-set YAML file (default: the bundled 19-marker set).

    Raises
    ------
    MarkerSetError
        Naming the file, the marker and the field that is wrong.
    """
    if path is None:
        from mocap2joints.resources import DEFAULT_MARKERSET, model_path

        path = model_path(DEFAULT_MARKERSET)
    path = Path(path)
    data = load_yaml(path, error=lambda msg: MarkerSetError(msg, path=path), what="marker set")
    if not isinstance(data, dict) or "palm" not in data or "markers" not in data:
        raise MarkerSetError(f"{path}: a marker set needs top-level 'palm' and 'markers' keys",
                             path=path)
    if not isinstance(data["palm"], list) or not all(isinstance(p, str) for p in data["palm"]):
        raise MarkerSetError(f"{path}: 'palm' must be a list of marker names, got "
                             f"{data['palm']!r}", path=path)
    if not isinstance(data["markers"], dict):
        raise MarkerSetError(f"{path}: 'markers' must map names to {{link, offset}}", path=path)
    specs = []
    for name, d in data["markers"].items():
        if not isinstance(d, dict) or "link" not in d or "offset" not in d:
            raise MarkerSetError(f"{path}: marker {name}: needs 'link' and 'offset'",
                                 markers=(str(name),), path=path)
        unknown = set(d) - {"link", "offset", "weight", "label"}
        if unknown:
            raise MarkerSetError(f"{path}: marker {name}: unknown keys {', '.join(sorted(unknown))} "
                                 "(valid: link, offset, weight, label)", markers=(str(name),),
                                 path=path)
        try:
            off = tuple(float(v) for v in d["offset"])
        except (TypeError, ValueError):
            off = ()
        if len(off) != 3 or not all(np.isfinite(off)):
            raise MarkerSetError(f"{path}: marker {name}: offset must be [x, y, z] in metres "
                                 f"(finite numbers), got {d['offset']!r}", markers=(str(name),),
                                 path=path)
        specs.append(MarkerSpec(str(name), str(d["link"]), (off[0], off[1], off[2]),
                                _weight(path, name, d.get("weight", 1.0)),
                                None if d.get("label") is None else str(d["label"])))
    return MarkerSet(tuple(str(p) for p in data["palm"]), tuple(specs), source=str(path))


def _weight(path: Path, name, value) -> float:
    """A marker's IK weight: a finite number >= 0 (``MarkerSetError`` otherwise)."""
    try:
        w = float(value)
    except (TypeError, ValueError):
        w = float("nan")
    if isinstance(value, bool) or not (np.isfinite(w) and w >= 0):
        raise MarkerSetError(f"{path}: marker {name}: weight must be a number >= 0, got "
                             f"{value!r}", markers=(str(name),), path=path)
    return w


def _xyz(v: np.ndarray) -> tuple[float, float, float]:
    """A 3-vector [m] as a float triple (raises ValueError if it has not 3 entries)."""
    x, y, z = (float(c) for c in v)
    return (x, y, z)


def _strip_subject(label: str) -> str:
    """``"Subject:RIPIP"`` -> ``"RIPIP"`` (Vicon prefixes labels with the subject name)."""
    return label.rsplit(":", 1)[-1].strip()


def match_labels(
    markerset: MarkerSet, traj: MarkerTrajectories
) -> tuple[MarkerTrajectories, tuple[str, ...]]:
    """Select a recording's markers for a marker set, renamed and in marker-set order.

    Each marker's :attr:`MarkerSpec.file_label` is looked up among ``traj.names``
    exactly, then case-insensitively, then ignoring a ``Subject:`` prefix (exactly,
    then case-insensitively).  Each file label is used at most once.

    Parameters
    ----------
    markerset : MarkerSet
        The marker set (its order and names are those of the result).
    traj : MarkerTrajectories
        A recording, labels as in the file.

    Returns
    -------
    matched : MarkerTrajectories
        Positions (T, len(markerset), 3) [m] named by marker-set names;
        ``meta["file_labels"]`` maps each marker-set name to the file label used.
    extras : tuple of str
        File labels not used (e.g. arm or object markers), in file order, to report.

    Raises
    ------
    MissingMarkersError
        Listing every required marker absent from the recording and the file.
    MarkerSetError
        When a label matches several file labels at the same level (e.g. two subjects).
    """
    from pathlib import Path as _Path

    from mocap2joints.errors import MissingMarkersError

    names = tuple(traj.names)
    chosen, missing = _choose_labels(markerset, traj)
    src = traj.meta.get("source")
    if missing:
        listed = ", ".join(
            m if markerset[m].file_label == m else f"{m} (label {markerset[m].file_label!r})"
            for m in missing)
        raise MissingMarkersError(
            f"{src or 'recording'}: {len(missing)} marker(s) required by the marker set are "
            f"missing: {listed} (file has: {', '.join(names)}); fix the labels or add "
            "'label:' entries to the marker set",
            missing=tuple(missing), path=_Path(src) if src else None)
    order = [chosen[m.name] for m in markerset.markers]
    matched = traj.select(order, rename={chosen[m]: m for m in chosen})
    matched = matched.replace(meta={**matched.meta, "file_labels": dict(chosen)})
    used = set(chosen.values())
    extras = tuple(n for n in names if n not in used)
    return matched, extras


#: The label comparisons of :func:`match_labels`, tried in this order.
_STAGES = (
    lambda n, lab: n == lab,
    lambda n, lab: n.lower() == lab.lower(),
    lambda n, lab: _strip_subject(n) == _strip_subject(lab),
    lambda n, lab: _strip_subject(n).lower() == _strip_subject(lab).lower(),
)


def _choose_labels(markerset: MarkerSet,
                   traj: MarkerTrajectories) -> tuple[dict[str, str], list[str]]:
    """The file label chosen for each marker found, and the markers not found.

    Raises :class:`MarkerSetError` when a label matches several unused file labels
    at the first level where it matches at all.
    """
    names = tuple(traj.names)
    used: set[str] = set()
    chosen: dict[str, str] = {}
    missing: list[str] = []
    for spec in markerset.markers:
        label = spec.file_label
        for same in _STAGES:
            cands = [n for n in names if n not in used and same(n, label)]
            if len(cands) > 1:
                raise MarkerSetError(
                    f"{traj.meta.get('source', 'recording')}: marker {spec.name} (label "
                    f"{label!r}) matches several labels: {', '.join(cands)}; set an exact "
                    "'label:' in the marker set", markers=(spec.name,))
            if cands:
                chosen[spec.name] = cands[0]
                used.add(cands[0])
                break
        else:
            missing.append(spec.name)
    return chosen, missing
