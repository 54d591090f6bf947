"""URDF + marker set -> a Pinocchio hand model with one frame per marker.

:class:`HandModel` is immutable: algorithms never change it (calibration returns a
new one).  Pinocchio's joint order is mapped explicitly to the model's DoF order:
for a URDF whose actuated joints are exactly ``TR ... LP`` that is the canonical
order of :mod:`mocap2joints.conventions`; for any other URDF it is the order in
which the actuated joints appear in the file.
"""

from __future__ import annotations

import hashlib
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from mocap2joints.conventions import DofConvention
from mocap2joints.errors import MarkerSetError, ModelError
from mocap2joints.kinematics.markerset import MarkerSet, load_markerset
from mocap2joints.kinematics.tree import KinematicTree, build_tree
from mocap2joints.kinematics.urdf import check_urdf_text, decode_urdf, quiet_stderr, urdf_outline

__all__ = ["HandModel", "KinematicTree", "load_model"]


class HandModel:
    """A kinematic hand model: Pinocchio model, DoF order, limits and marker frames.

    Parameters
    ----------
    urdf_text : str
        URDF XML.  Only revolute (bounded) joints and fixed joints are accepted.
    markerset : MarkerSet
        Markers attached to links of the URDF.
    source : str, optional
        Where the URDF came from (for messages and provenance).
    """

    def __init__(self, urdf_text: str, markerset: MarkerSet, *, source: str | None = None):
        self.urdf_text = urdf_text
        self.markerset = markerset
        self.source = source or "<urdf>"
        check_urdf_text(urdf_text, self.source)  # trees Pinocchio crashes on, mimic joints
        with quiet_stderr() as printed:  # urdfdom prints to the C stderr
            try:
                model = pin.buildModelFromXML(urdf_text)
            except (RuntimeError, ValueError) as exc:
                model, failure = None, exc
        if model is None:
            said = " ".join(" ".join(printed).split())
            raise ModelError(f"{self.source}: Pinocchio cannot parse the URDF: {failure}"
                             + (f" ({said})" if said else "")) from None
        bad = [model.names[i] for i in range(1, model.njoints) if model.joints[i].nq != 1]
        if bad:
            raise ModelError(f"{self.source}: joints {', '.join(bad)} are not 1-DoF revolute "
                             "joints (continuous/floating/planar are not supported; give "
                             "revolute joints with limits)")
        kinds = [model.joints[i].shortname() for i in range(1, model.njoints)]
        prism = [model.names[i + 1] for i, k in enumerate(kinds) if "Prismatic" in k]
        if prism:
            raise ModelError(f"{self.source}: prismatic joints are not supported: "
                             f"{', '.join(prism)}")
        robot = urdf_outline(urdf_text, source=self.source)
        file_order = [j[0] for j in robot.joints if j[1] in ("revolute", "continuous")]
        #: DoF names, fingers and flexion DoFs (canonical hand or the URDF's own joints)
        self.convention: DofConvention = DofConvention.for_joints(file_order)
        names = self.convention.names
        self.model = model
        children = {j[3] for j in robot.joints}
        roots = [lk for lk in robot.links if lk not in children]
        if len(roots) != 1:
            raise ModelError(f"{self.source}: expected one root link, found {roots}")
        self.root_link: str = roots[0]
        self.dof_names: tuple[str, ...] = names
        self.n_dof = len(names)
        # dof i -> Pinocchio configuration index
        self.q_index = np.array([model.joints[model.getJointId(n)].idx_q for n in names], int)
        lo = model.lowerPositionLimit[self.q_index].copy()
        hi = model.upperPositionLimit[self.q_index].copy()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ModelError(f"{self.source}: every revolute joint needs finite limits "
                             "lower < upper")
        self.lower, self.upper = lo, hi
        self._joint_names = tuple(j[0] for j in robot.joints)
        self._attach_markers()

    # ------------------------------------------------------------------ setup
    def _attach_markers(self) -> None:
        model = self.model
        ms = self.markerset
        unknown = sorted({m.link for m in ms.markers if not model.existBodyName(m.link)})
        if unknown:
            bad = [m.name for m in ms.markers if m.link in unknown]
            links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
            raise MarkerSetError(
                f"{ms.source or 'marker set'}: markers {', '.join(bad)} name links not in "
                f"{self.source}: {', '.join(unknown)} (links: {', '.join(links)})",
                markers=tuple(bad))
        off_root = [p for p in ms.palm if ms[p].link != self.root_link]
        if off_root:
            raise MarkerSetError(f"{ms.source or 'marker set'}: palm markers {', '.join(off_root)} "
                                 f"must be on the root link {self.root_link!r}",
                                 markers=tuple(off_root))
        self.marker_frame_ids = []
        for m in ms.markers:
            body = model.getFrameId(m.link, pin.FrameType.BODY)
            bf = model.frames[body]
            place = bf.placement * pin.SE3(np.eye(3), np.asarray(m.offset, float))
            fid = model.addFrame(pin.Frame(f"marker:{m.name}", bf.parentJoint, body, place,
                                           pin.FrameType.OP_FRAME))
            self.marker_frame_ids.append(fid)
        self.data = model.createData()
        #: The kinematic tree (immutable; the compiled IK and calibration derive their views).
        self.tree: KinematicTree = build_tree(model, self.q_index, self.marker_frame_ids,
                                              [m.link for m in ms.markers], self._joint_names,
                                              self.root_link)
        self._check_determined()

    def _check_determined(self) -> None:
        """Every DoF must move some marker, and the marker Jacobian must have full rank."""
        rng = np.random.default_rng(0)
        deficient = None
        for _ in range(3):
            q = self.lower + rng.uniform(0.2, 0.8, self.n_dof) * (self.upper - self.lower)
            J = self.jacobian(q)
            s = np.linalg.svd(J, compute_uv=False)
            if s.size and s[-1] > 1e-6 * max(s[0], 1e-12) and s[-1] > 1e-7:
                return
            _, _, vt = np.linalg.svd(J)
            null = vt[np.sum(s > 1e-6 * max(s[0], 1e-12)):]
            weak = set(np.flatnonzero(np.abs(null).max(axis=0) > 0.1))
            deficient = weak if deficient is None else deficient & weak
        names = [self.dof_names[i] for i in sorted(deficient or [])]
        raise MarkerSetError(
            f"{self.markerset.source or 'marker set'}: the markers cannot determine joints "
            f"{', '.join(names) or '(some)'} of {self.source}; add markers on the links "
            "after those joints", markers=tuple(names))

    # ------------------------------------------------------------- properties
    @property
    def marker_names(self) -> tuple[str, ...]:
        """Marker names (marker-set order)."""
        return self.markerset.names

    @property
    def n_markers(self) -> int:
        """Number of markers M."""
        return len(self.markerset.markers)

    @cached_property
    def digest(self) -> str:
        """SHA-256 of the URDF text and the marker set (provenance / resumability)."""
        h = hashlib.sha256(self.urdf_text.encode())
        h.update(self.markerset.to_yaml().encode())
        return h.hexdigest()

    def neutral(self) -> np.ndarray:
        """Zero angles clipped into the limits [rad], DoF order."""
        return np.clip(np.zeros(self.n_dof), self.lower, self.upper)

    def _pin_q(self, q: np.ndarray) -> np.ndarray:
        qp = np.zeros(self.model.nq)
        qp[self.q_index] = q
        return qp

    # ------------------------------------------------------------ kinematics
    def marker_positions(self, q) -> np.ndarray:
        """Marker positions (M, 3) [m] in the root (palm) frame at angles ``q`` [rad]."""
        q = np.asarray(q, float)
        pin.framesForwardKinematics(self.model, self.data, self._pin_q(q))
        return np.array([self.data.oMf[f].translation for f in self.marker_frame_ids])

    def marker_positions_many(self, Q) -> np.ndarray:
        """Marker positions (T, M, 3) [m] for angles ``Q`` (T, n_dof) [rad]."""
        Q = np.atleast_2d(np.asarray(Q, float))
        return np.stack([self.marker_positions(q) for q in Q]) if len(Q) else np.zeros(
            (0, self.n_markers, 3))

    def jacobian(self, q) -> np.ndarray:
        """d(marker positions)/dq, shape (3M, n_dof), root frame, DoF order."""
        qp = self._pin_q(np.asarray(q, float))
        pin.computeJointJacobians(self.model, self.data, qp)
        pin.updateFramePlacements(self.model, self.data)
        rows = []
        for f in self.marker_frame_ids:
            J = pin.getFrameJacobian(self.model, self.data, f, pin.LOCAL_WORLD_ALIGNED)[:3]
            rows.append(J[:, self.q_index])
        return np.vstack(rows)

    def link_transforms(self, q) -> dict[str, np.ndarray]:
        """``T_root_link`` (4x4) of every link at angles ``q`` (for drawing)."""
        pin.framesForwardKinematics(self.model, self.data, self._pin_q(np.asarray(q, float)))
        return {f.name: self.data.oMf[i].homogeneous.copy()
                for i, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY}

    # ----------------------------------------------------------- derivation
    def with_markerset(self, markerset: MarkerSet) -> HandModel:
        """A new model with another marker set."""
        return HandModel(self.urdf_text, markerset, source=self.source)

    def __repr__(self) -> str:
        return (f"HandModel({self.source!r}, {self.n_dof} DoF, {self.n_markers} markers, "
                f"root={self.root_link!r})")


def load_model(urdf: str | Path | None = None, markers: str | Path | MarkerSet | None = None
               ) -> HandModel:
    """Load a URDF and a marker set (defaults: the bundled 15-DoF hand, 19 markers).

    Raises
    ------
    ModelError, MarkerSetError
        Naming the file and the problem.
    """
    from mocap2joints.resources import model_path

    path = Path(urdf) if urdf is not None else model_path()
    try:
        text = decode_urdf(path.read_bytes(), path)
    except OSError as exc:
        raise ModelError(f"cannot read URDF {path}: {exc.strerror}") from None
    ms = markers if isinstance(markers, MarkerSet) else load_markerset(markers)
    return HandModel(text, ms, source=str(path))
