"""Hand-model parameter files and the URDF generator.

A parameter file (``models/hand_params.yaml``) describes the hand as chains of
revolute joints hanging off the root (palm) link: each chain has a base pose in the
palm frame, joints with axes and limits, and segment lengths [m].  The generator
turns it into a URDF (written by :mod:`mocap2joints.kinematics.urdf`); the bundled ``models/hand15.urdf`` is
exactly its output, and calibration writes subject-specific URDFs with the same
generator (new segment lengths and bases, same topology).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yourdfpy

from mocap2joints.errors import ModelError
from mocap2joints.io.safeyaml import load_yaml
from mocap2joints.kinematics.urdf import robot_to_urdf, stable

__all__ = ["ChainParams", "JointParams", "HandParams", "load_hand_params", "hand_params_to_urdf",
           "rpy_matrix"]


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw [rad] -> rotation matrix ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])  # fmt: skip


@dataclass(frozen=True)
class JointParams:
    """One revolute joint: name, axis (joint frame), limits [rad], rest rotation, segment."""

    name: str
    axis: tuple[float, float, float]
    lower: float
    upper: float
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    segment: str | None = None


@dataclass(frozen=True)
class ChainParams:
    """A serial chain off the root link."""

    name: str
    base_xyz: tuple[float, float, float]
    base_rpy: tuple[float, float, float]
    joints: tuple[JointParams, ...]
    fixed: tuple[str, ...]
    lengths: dict[str, float] = field(default_factory=dict)

    def segments(self) -> tuple[str, ...]:
        """Segment names in chain order (moving ones, then fixed ones)."""
        return tuple(j.segment for j in self.joints if j.segment) + self.fixed


@dataclass(frozen=True)
class HandParams:
    """A whole hand: root link name and chains."""

    name: str
    root: str
    chains: tuple[ChainParams, ...]

    def chain(self, name: str) -> ChainParams:
        """Chain by name."""
        for c in self.chains:
            if c.name == name:
                return c
        raise ModelError(f"no chain {name!r} (have: {', '.join(c.name for c in self.chains)})")

    def with_chain(self, chain: ChainParams) -> HandParams:
        """A copy with one chain replaced (parameters are immutable)."""
        return replace(self, chains=tuple(chain if c.name == chain.name else c
                                          for c in self.chains))

    def limits(self, dof_names) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper joint limits [rad] of the named joints, in that order."""
        joints = {j.name: j for c in self.chains for j in c.joints}
        missing = [d for d in dof_names if d not in joints]
        if missing:
            raise ModelError(f"no joint {', '.join(map(repr, missing))} in hand {self.name!r}")
        return (np.array([joints[d].lower for d in dof_names]),
                np.array([joints[d].upper for d in dof_names]))

    def to_dict(self) -> dict:
        """Plain dict in the parameter-file schema (angles in degrees)."""
        chains = {}
        for c in self.chains:
            joints = []
            for j in c.joints:
                d: dict[str, Any] = {
                    "name": j.name, "axis": [float(a) for a in j.axis],
                    "limits_deg": [round(float(np.rad2deg(j.lower)), 10),
                                   round(float(np.rad2deg(j.upper)), 10)]}
                if any(j.rpy):
                    d["rpy_deg"] = [round(float(np.rad2deg(a)), 10) for a in j.rpy]
                d["segment"] = j.segment
                joints.append(d)
            chains[c.name] = {
                "base": {"xyz": [float(v) for v in c.base_xyz],
                         "rpy_deg": [round(float(np.rad2deg(a)), 10) for a in c.base_rpy]},
                "joints": joints,
                "fixed": list(c.fixed),
                "lengths": {k: float(v) for k, v in c.lengths.items()},
            }
        return {"name": self.name, "root": self.root, "chains": chains}


def _vec3(value, what: str, path) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ModelError(f"{path}: {what} must be three numbers, got {value!r}") from None
    if len(v) != 3 or not all(np.isfinite(v)) or max(map(abs, v)) > _MAX_COORD:
        raise ModelError(f"{path}: {what} must be three finite numbers (|v| <= {_MAX_COORD:g}), "
                         f"got {value!r}")
    return v  # type: ignore[return-value]


#: Largest magnitude of a coordinate [m] or angle [deg] in a hand parameter file.
_MAX_COORD = 360.0


def _check_chain_numbers(chain: ChainParams, where: str) -> None:
    """Finite limits and plausible segment lengths (0 < L <= 1 m) in one chain."""
    for j in chain.joints:
        if not (abs(j.lower) <= np.deg2rad(_MAX_COORD) and abs(j.upper) <= np.deg2rad(_MAX_COORD)):
            raise ModelError(f"{where} joint {j.name}: limits_deg must be finite, within "
                             f"+-{_MAX_COORD:g} deg")
    bad = [k for k, v in chain.lengths.items() if not (np.isfinite(v) and 0 < v <= 1.0)]
    if bad:
        raise ModelError(f"{where}: segment lengths must be in (0, 1] m: "
                         f"{', '.join(f'{k}={chain.lengths[k]}' for k in bad)}")


def load_hand_params(path: str | Path | None = None) -> HandParams:
    """Read a hand parameter file (default: the bundled ``hand_params.yaml``).

    Raises
    ------
    ModelError
        Naming the chain / joint / field that is malformed.
    """
    if path is None:
        from mocap2joints.resources import model_path

        path = model_path("hand_params.yaml")
    path = Path(path)
    data = load_yaml(path, error=ModelError, what="hand parameter file")
    if not isinstance(data, dict) or "chains" not in data:
        raise ModelError(f"{path}: expected a mapping with 'name', 'root' and 'chains'")
    chains: list[ChainParams] = []
    seen: set[str] = set()
    if not isinstance(data["chains"], dict):
        raise ModelError(f"{path}: 'chains' must map chain names to their joints and lengths")
    for cname, c in data["chains"].items():
        where = f"{path} chain {cname!r}"
        try:
            chains.append(_chain(cname, c, where, seen))
        except (TypeError, ValueError, KeyError, AttributeError) as exc:
            # a field of the wrong kind (a list for a number, a missing 'base'...)
            raise ModelError(f"{where}: malformed field ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())}); compare with the bundled "
                             "hand_params.yaml") from None
    return HandParams(str(data.get("name", "hand")), str(data.get("root", "palm")), tuple(chains))


def _chain(cname, c, where: str, seen: set[str]) -> ChainParams:
    """One chain of a hand parameter file (see :func:`load_hand_params`)."""
    joints = []
    for j in c.get("joints", []):
        name = str(j.get("name", ""))
        if not name or name in seen:
            raise ModelError(f"{where}: joint name {name!r} missing or duplicated")
        seen.add(name)
        lo, hi = (np.deg2rad(float(x)) for x in j.get("limits_deg", (-180, 180)))
        if not lo < hi:
            raise ModelError(f"{where} joint {name}: lower limit must be below upper")
        axis = np.asarray(_vec3(j.get("axis"), f"joint {name} axis", where))
        if not np.isclose(np.linalg.norm(axis), 1.0):
            raise ModelError(f"{where} joint {name}: axis must be a unit vector")
        rpy = tuple(np.deg2rad(_vec3(j.get("rpy_deg", (0, 0, 0)), "rpy_deg", where)))
        joints.append(JointParams(name, tuple(axis), float(lo), float(hi), rpy,  # type: ignore[arg-type]
                                  j.get("segment")))
    lengths = {str(k): float(v) for k, v in (c.get("lengths") or {}).items()}
    chain = ChainParams(
        name=str(cname),
        base_xyz=_vec3(c["base"]["xyz"], "base xyz", where),
        base_rpy=tuple(np.deg2rad(_vec3(c["base"].get("rpy_deg", (0, 0, 0)),  # type: ignore[arg-type]
                                        "base rpy_deg", where))),
        joints=tuple(joints),
        fixed=tuple(c.get("fixed") or ()),
        lengths=lengths,
    )
    missing = [s for s in chain.segments() if s not in lengths]
    if missing:
        raise ModelError(f"{where}: no length for segments {', '.join(missing)}")
    if any(v <= 0 for v in lengths.values()):
        raise ModelError(f"{where}: segment lengths must be > 0 m")
    _check_chain_numbers(chain, where)
    return chain


def _origin(xyz, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T


def _r(x: float) -> float:
    return float(stable(x))


def hand_params_to_urdf(params: HandParams) -> str:
    """Generate the URDF text of a hand.

    Each chain becomes ``root -> joint_1 -> link -> ... -> fixed segments``; joint
    ``k`` sits at ``(L_{k-1}, 0, 0)`` in the previous link frame, where ``L_{k-1}``
    is the length of the previous joint's segment (0 for ``segment: null``).
    """
    links = [yourdfpy.Link(name=params.root)]
    joints = []
    for c in params.chains:
        parent = params.root
        xyz = tuple(_r(v) for v in c.base_xyz)
        rpy = c.base_rpy
        for j in c.joints:
            child = f"{c.name}_{j.segment}" if j.segment else f"{c.name}_{j.name}"
            # Compose the base / previous-segment offset with the joint's rest rotation.
            T = _origin(xyz, rpy) @ _origin((0, 0, 0), j.rpy)
            T[np.abs(T) < 1e-15] = 0.0
            joints.append(yourdfpy.Joint(
                name=j.name, type="revolute", parent=parent, child=child, origin=T,
                axis=np.array([_r(a) for a in j.axis]),
                limit=yourdfpy.Limit(effort=1.0, velocity=10.0, lower=_r(j.lower), upper=_r(j.upper)),
            ))
            links.append(yourdfpy.Link(name=child))
            parent = child
            xyz = (_r(c.lengths[j.segment]) if j.segment else 0.0, 0.0, 0.0)
            rpy = (0.0, 0.0, 0.0)
        for seg in c.fixed:
            child = f"{c.name}_{seg}"
            joints.append(yourdfpy.Joint(name=f"{c.name}_{seg}_fixed", type="fixed", parent=parent,
                                         child=child, origin=_origin(xyz, (0, 0, 0))))
            links.append(yourdfpy.Link(name=child))
            parent = child
            xyz = (_r(c.lengths[seg]), 0.0, 0.0)
    return robot_to_urdf(params.name, links, joints)
