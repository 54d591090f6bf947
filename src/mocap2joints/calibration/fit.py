"""Reference-pose calibration: segment lengths, chain bases, marker offsets, offset angles.

Input is a static reference trial (fingers extended, flexion about 0) in the capture
frame ``S_MC`` whose marker names equal ``model.marker_names``.

Procedure
---------
1. **Stillest window.**  Windows of ``CalibrationConfig.window_s`` slide over the
   trial; the one with the smallest mean marker sd (``sd_k = sqrt(sum_xyz var)``,
   NaN-aware) is kept and its markers are averaged.  A marker whose sd exceeds
   ``max_motion_mm`` rejects the trial (:class:`~mocap2joints.errors.CalibrationError`
   naming the markers, their fingers and the sd).  The averaged palm markers are
   registered onto the model's palm markers (:func:`~mocap2joints.preprocess.frames.register_palm`).
2. **Parameters** (generic: any URDF + marker set).

   * ``length`` — for every joint (revolute or fixed) whose parent is not the root
     link and whose origin translation ``t_j`` is not zero: ``L_j = |t_j|`` [m], the
     length of the parent segment; the direction ``u_j = t_j / L_j`` is kept.
   * ``base`` — for every joint whose parent is the root link (the chain bases: finger
     MCP centres, thumb CMC): its origin translation ``b_j`` [m] in the root (palm)
     frame, three parameters ``<joint>.base.x|y|z`` (e.g. ``IA.base.x``); the origin
     rotation is kept.  A change moves the joint's whole subtree rigidly.
   * ``marker_offset`` — each non-palm marker offset is written in a per-link basis
     ``(u, v1, v2)``: ``u`` the bone (the direction of the link's single child joint
     translation; for a terminal link the direction of the incoming translation; else
     ``x``), ``v1, v2`` perpendicular.  **Design choice** (the brief's "lengths along
     the bone, marker offsets perpendicular"): on a link with a bone length ``L`` the
     along-bone coordinate is tied to it, ``a = f L`` with the nominal fraction ``f``
     (markers keep their place relative to the joints when a segment is longer);
     only the two perpendicular coordinates are marker parameters.  A single extended
     pose cannot separate a free along-bone offset from the segment length (both move
     the distal markers along the bone), so without the tie neither could be
     recovered.  On links without a bone length (terminal links, e.g. the distal
     phalanx) the along-bone coordinate is a free parameter.
   * ``offset_angle`` — the joint angles at the reference pose, ``q_ref`` [rad].
3. **Identifiability** (numerical).  At the initial pose (angles-only IK with the
   nominal model) the Jacobian ``J`` of the weighted marker residuals w.r.t. all
   candidate parameters is formed.  Columns are visited in priority order: offset
   angles, lengths, bases (joint by joint, ``x y z``), free along-bone offsets,
   perpendicular offsets (each proximal to distal).  A column is *identifiable* when
   its component orthogonal to the span of the identifiable columns before it has a
   relative norm above :data:`IDENT_TOL` (0.01 for angles and lengths, 0.1 for bases,
   0.3 for marker offsets; a Gram-Schmidt / column-pivoted QR with a fixed pivot
   order); otherwise it lies (numerically) in their span: the parameter is fixed at
   the model's value and reported with the parameters it is coupled with.  Typically
   a marker's perpendicular offset competes with the joint angles proximal to it
   (both move the marker across the bone); the priority gives the angles precedence.

   *Bases after lengths, before marker offsets.*  A base coordinate moves every
   marker of its chain by the same vector; a length moves the markers distal to its
   joint along the bone; an angle rotates them.  A base is therefore told apart from
   these only by the markers whose position does not follow the length: a marker at
   along-bone fraction 0 (the MCP marker sits over the joint centre and stays there
   whatever the proximal length) or, through the fraction tie, a marker part-way along
   the first bone (the thumb's metacarpal-shaft marker, fraction 0.5: the CMC is
   extrapolated from it and the MCP marker).  Lengths keep their precedence (their
   determination does not rest on a marker at fraction 0 — they are the quantities
   the paper measures between joint markers) and a base coordinate takes what the
   lengths and angles leave; its tolerance (0.1) is above the lengths' because a base
   barely separable from them (e.g. base ``x`` vs the proximal length on a bone a few
   degrees off the palm ``x`` axis, relative residual ~0.02 with the tip/mid set)
   would only trade the joint centre against the length.  Marker offsets come last:
   a rigid shift of all markers of a chain is attributed to the joint centre, so the
   dorsal height of the MCP marker (and one lateral offset per chain) is then in the
   span of the base and kept at its nominal value — the skin-marker geometry is the
   model's assumption, the joint centre the measurement.

   Outcome for the bundled 19-marker set: all 15 angles, 10 lengths and 15 base
   coordinates identifiable (finger bases: relative residual ~0.55-1 from the MCP
   marker; thumb CMC ~0.2-0.33, through the metacarpal-shaft marker's tied fraction,
   so its accuracy rests on that marker's placement: an along-bone error ``e`` of T1
   moves the CMC and the metacarpal length by about ``2 e``); fixed are the
   perpendicular offsets of the markers over the DIP joints, the dorsal heights of
   the markers over the MCP and PIP joints, one or two more lateral offsets per finger
   (the finger's lateral place is its base ``y`` and abduction) and a few thumb
   coordinates.
   With the tip/mid set the bases' ``x`` and ``z`` (along the palm and dorsal) are not
   identifiable (no marker over the MCP: in the span of the proximal length and the
   MCP flexion; they keep the model's values, so a subject whose MCP centres differ
   from the model's gets biased lengths and angles), and the thumb's TI is not
   identifiable at a straight pose (only the nail marker follows TM, and TM and TI
   move it alike).
4. **Fit.**  ``scipy.optimize.least_squares`` (trust-region reflective, joint limits
   as bounds, analytic Jacobian) minimises over the free parameters ``theta``::

       sum_k w_k ||p_k(theta) - m_k||^2 / SIGMA_DATA^2 + sum_i (theta_i - theta_i0)^2 / s_i^2

   with ``p_k`` the model markers in the palm frame (Pinocchio forward kinematics of
   :class:`~mocap2joints.kinematics.model.HandModel`, the length and base changes added as the
   rigid translations they are), ``m_k`` the averaged registered markers, ``w_k`` the
   marker weights (palm markers excluded: they define the frame) and a weak prior
   towards the nominal values ``theta_i0`` with the sds ``s_i`` of
   :data:`PRIOR_SD` (angles 0.5 rad, lengths 20 % of nominal but >= 2 mm, base and
   marker coordinates 10 mm; data sd :data:`SIGMA_DATA` = 0.1 mm, so the prior moves a
   well-determined parameter by well under 0.1 % of its deviation from nominal; it
   only steadies weakly determined combinations).
5. **Uncertainty.**  ``Cov = (A^T W A / s^2 + diag(1 / s_i^2, 0))^-1`` where ``A``
   holds the Jacobian columns of the free parameters and of the palm registration
   error (a small rigid motion common to all markers, palm markers included: a
   nuisance that dominates the angle errors), and ``s^2`` the larger of the residual
   variance ``RSS / (n_rows - n_free - 6)`` and the variance of a window-mean marker
   coordinate estimated from ten block means (``sd_source`` says which; one pose
   leaves few residual degrees of freedom, so the scatter is the steadier estimate).
6. **Extension check.**  A finger whose flexion DoFs exceed ``max_flexion_deg`` at
   the fitted reference pose rejects the trial (error naming fingers and angles
   [deg]).  Flexion DoFs: TM TI, IM IP, MM MP, RM RP, LM LP for the bundled model;
   for other URDFs the joints of a chain (the first joint below the root starts a
   chain) whose axis is parallel (within 20 deg) to the chain's last joint axis.

``CalibrationConfig.fit_lengths`` switches lengths and bases together (both are the
segment geometry of the URDF).

Output: a new :class:`HandModel` (URDF edited with yourdfpy — joint origin
translations ``u_j L_j`` and ``b_j`` — and a marker set with the fitted offsets) and
``zero_offsets = q_ref`` [rad]: the pipeline reports angles as ``q - zero_offsets``
(the subject's reference pose is zero).
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import yourdfpy
from scipy.optimize import least_squares

from mocap2joints.config import CalibrationConfig, PalmConfig
from mocap2joints.conventions import DOF_NAMES, FINGER_DOFS
from mocap2joints.errors import CalibrationError
from mocap2joints.kinematics.model import HandModel
from mocap2joints.preprocess.frames import register_palm
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["CalibrationResult", "calibrate", "write_subject", "IDENT_TOL", "PRIOR_SD",
           "SIGMA_DATA", "FLEXION_DOFS"]

log = logging.getLogger(__name__)

#: Relative residual norm (component of a Jacobian column orthogonal to the span of
#: the higher-priority identifiable columns, over its norm) at or below which a
#: parameter is not identifiable: per kind.  Angles and lengths: near-exact
#: dependence only.  Marker offsets: they must be clearly separable (a coordinate
#: with relative residual r is determined r times less precisely than a marker;
#: below 0.3 it would soak up the noise that otherwise averages into angles/lengths).
IDENT_TOL: dict[str, float] = {"offset_angle": 0.01, "length": 0.01, "base": 0.1,
                               "marker_offset": 0.3}
#: Assumed sd of an averaged reference marker [m]: weights the data against the prior
#: (the reported parameter sds use the estimated noise instead).
SIGMA_DATA = 1e-4
#: Prior sds: offset angles [rad], lengths [fraction of nominal, floor in m], marker
#: offset coordinates [m].
PRIOR_SD: dict[str, float] = {"offset_angle": 0.5, "length_rel": 0.2, "length_min": 2e-3,
                              "base": 0.010, "marker_offset": 0.010}
#: Flexion DoFs of the bundled model (the extension check).
FLEXION_DOFS: tuple[str, ...] = ("TM", "TI", "IM", "IP", "MM", "MP", "RM", "RP", "LM", "LP")

_EPS_LEN = 1e-9  # [m] a translation shorter than this is zero
_DEFAULT_CONFIG = CalibrationConfig()


# --------------------------------------------------------------------------- geometry
class _Geometry:
    """Parameterised marker kinematics of a :class:`HandModel` (lengths, offsets, angles).

    Parameter vector ``theta = [q (n_dof), L (n_len), b (n_base), c (n_coef)]``: angles
    [rad] in the model's DoF order, lengths [m], base translations [m] (``x, y, z`` in the
    root frame of every root-attached joint, ``n_base = 3 n_root_joints``), free
    marker-offset coordinates [m] in the per-link basis.  Marker positions are in the
    root (palm) frame.
    """

    def __init__(self, model: HandModel, *, tie_along: bool):
        self.model = model
        robot = _load_urdf(model.urdf_text, model.source)
        joints = list(robot.robot.joints)
        root = model.root_link
        by_child = {j.child: j for j in joints}
        self.links = [root] + [j.child for j in joints]
        li = {name: i for i, name in enumerate(self.links)}
        origin = {j.name: (np.eye(4) if j.origin is None else np.asarray(j.origin, float))
                  for j in joints}

        def path(link: str) -> list:
            out = []
            while link in by_child:
                j = by_child[link]
                out.append(j)
                link = j.parent
            return out[::-1]

        paths = {k: path(k) for k in self.links}
        # lengths
        self.len_joint, self.len_parent, self.len_segment = [], [], []
        len_u: list[np.ndarray] = []
        L0: list[float] = []
        for j in joints:
            t = origin[j.name][:3, 3]
            if j.parent != root and np.linalg.norm(t) > _EPS_LEN:
                self.len_joint.append(j.name)
                self.len_parent.append(li[j.parent])
                len_u.append(t / np.linalg.norm(t))
                L0.append(float(np.linalg.norm(t)))
                self.len_segment.append(j.parent)
        self.len_u = np.array(len_u).reshape(-1, 3)
        self.L0 = np.array(L0, float)
        # bases: translations of the joints attached to the root link
        self.base_joint = [j.name for j in joints if j.parent == root]
        self.B0 = np.array([origin[j][:3, 3] for j in self.base_joint], float).reshape(-1, 3)
        bidx = {n: i for i, n in enumerate(self.base_joint)}
        self.A_link_base = np.zeros((len(self.links), len(self.base_joint)), bool)
        for k in self.links:
            if paths[k]:
                self.A_link_base[li[k], bidx[paths[k][0].name]] = True
        lidx = {n: i for i, n in enumerate(self.len_joint)}
        nL = len(self.len_joint)
        self.A_link_len = np.zeros((len(self.links), nL), bool)
        for k in self.links:
            for j in paths[k]:
                if j.name in lidx:
                    self.A_link_len[li[k], lidx[j.name]] = True
        # angles
        n = model.n_dof
        jmap = {j.name: j for j in joints}
        self.dof_child = np.array([li[jmap[d].child] for d in model.dof_names], int)
        ax = np.array([np.asarray(jmap[d].axis, float) for d in model.dof_names]).reshape(-1, 3)
        self.dof_axis = ax / np.linalg.norm(ax, axis=1, keepdims=True)
        # chains: the first joint below the root starts a chain
        self.link_chain = {root: None}
        for k in self.links[1:]:
            self.link_chain[k] = paths[k][0].child
        self.dof_chain = [self.link_chain[jmap[d].child] for d in model.dof_names]
        # markers
        ms = model.markerset
        M = model.n_markers
        self.m_link = np.array([li[m.link] for m in ms.markers], int)
        self.A_m_dof = np.zeros((M, n), bool)
        self.A_m_len = self.A_link_len[self.m_link]
        self.A_m_base = self.A_link_base[self.m_link]
        dof_of = {d: i for i, d in enumerate(model.dof_names)}
        for m, spec in enumerate(ms.markers):
            for j in paths[spec.link]:
                if j.name in dof_of:
                    self.A_m_dof[m, dof_of[j.name]] = True
        palm = set(ms.palm)
        kids: dict[str, list] = {}
        for j in joints:
            if np.linalg.norm(origin[j.name][:3, 3]) > _EPS_LEN:
                kids.setdefault(j.parent, []).append(j)
        self.basis = np.zeros((M, 3, 3))
        self.coef0 = np.zeros((M, 3))
        self.tie = np.full(M, -1, int)
        self.frac = np.zeros(M)
        self.coef_index: list[tuple[int, int]] = []  # free coordinates (marker, axis)
        self.coef_label: list[str] = []
        for m, spec in enumerate(ms.markers):
            link = spec.link
            ch = kids.get(link, [])
            tie = -1
            if link == root:
                u = np.array([1.0, 0, 0])
            elif len(ch) == 1 and ch[0].name in lidx:
                t = origin[ch[0].name][:3, 3]
                u = t / np.linalg.norm(t)
                tie = lidx[ch[0].name] if tie_along else -1
            else:
                inc = origin[by_child[link].name]
                t = inc[:3, :3].T @ inc[:3, 3]
                u = t / np.linalg.norm(t) if np.linalg.norm(t) > _EPS_LEN else np.array([1.0, 0, 0])
            B = _basis(u)
            self.basis[m] = B
            c = B.T @ np.asarray(spec.offset, float)
            self.coef0[m] = c
            if spec.name in palm:
                continue
            if tie >= 0:
                self.tie[m] = tie
                self.frac[m] = c[0] / self.L0[tie]
            for d in range(3):
                if d == 0 and tie >= 0:
                    continue
                self.coef_index.append((m, d))
                self.coef_label.append(f"{spec.name}.{_axis_label(B[:, d], d)}")
        self.n, self.nL, self.nC = n, nL, len(self.coef_index)
        self.nB = 3 * len(self.base_joint)
        self.c0 = n + nL + self.nB  # first marker-coordinate index

    @property
    def size(self) -> int:
        """Number of parameters."""
        return self.c0 + self.nC

    def nominal(self, q: np.ndarray | None = None) -> np.ndarray:
        """Nominal parameter vector (angles ``q``, default the model's neutral pose)."""
        q = self.model.neutral() if q is None else q
        c = np.array([self.coef0[m, d] for m, d in self.coef_index])
        return np.concatenate([q, self.L0, self.B0.ravel(), c])

    def lengths(self, theta: np.ndarray) -> np.ndarray:
        """Lengths (n_len,) [m] of ``theta``."""
        return theta[self.n:self.n + self.nL]

    def bases(self, theta: np.ndarray) -> np.ndarray:
        """Base translations (n_root_joints, 3) [m] of ``theta``, root frame."""
        return theta[self.n + self.nL:self.c0].reshape(-1, 3)

    def offsets(self, theta: np.ndarray) -> np.ndarray:
        """Marker offsets (M, 3) [m] in their link frames."""
        L = theta[self.n:self.n + self.nL]
        C = self.coef0.copy()
        for (m, d), v in zip(self.coef_index, theta[self.c0:], strict=True):
            C[m, d] = v
        tied = self.tie >= 0
        C[tied, 0] = self.frac[tied] * L[self.tie[tied]]
        return np.einsum("mij,mj->mi", self.basis, C)

    def evaluate(self, theta: np.ndarray, *, jac: bool = False):
        """Marker positions (M, 3) [m] in the palm frame; with ``jac`` also (3M, size)."""
        n, nL = self.n, self.nL
        q, L = theta[:n], theta[n:n + nL]
        T = self.model.link_transforms(q)
        Tl = np.stack([T[k] for k in self.links])
        R, o = Tl[:, :3, :3], Tl[:, :3, 3].copy()
        step = np.einsum("lij,lj->li", R[self.len_parent], self.len_u) if nL else np.zeros((0, 3))
        o += self.A_link_len.astype(float) @ (step * (L - self.L0)[:, None])
        R0 = R[0]  # root link: a base translation moves its subtree by R0 db
        o += self.A_link_base.astype(float) @ ((self.bases(theta) - self.B0) @ R0.T)
        local = self.offsets(theta)
        Rm = R[self.m_link]
        P = o[self.m_link] + np.einsum("mij,mj->mi", Rm, local)
        if not jac:
            return P
        M = len(P)
        J = np.zeros((M, 3, self.size))
        w = np.einsum("dij,dj->di", R[self.dof_child], self.dof_axis)
        jo = o[self.dof_child]
        for i in range(n):
            J[:, :, i] = self.A_m_dof[:, i, None] * np.cross(w[i], P - jo[i])
        for k in range(nL):
            J[:, :, n + k] = self.A_m_len[:, k, None] * step[k]
        for mt in np.flatnonzero(self.tie >= 0):
            J[mt, :, n + self.tie[mt]] += self.frac[mt] * Rm[mt] @ self.basis[mt, :, 0]
        for b in range(len(self.base_joint)):
            for a in range(3):
                J[:, :, n + nL + 3 * b + a] = self.A_m_base[:, b, None] * R0[:, a]
        for c, (m, d) in enumerate(self.coef_index):
            J[m, :, self.c0 + c] = Rm[m] @ self.basis[m, :, d]
        return P, J.reshape(3 * M, -1)

    def urdf_text(self, L: np.ndarray, bases: np.ndarray | None = None) -> str:
        """The model's URDF with translations ``u_j L_j`` and ``bases`` (yourdfpy).

        Parameters
        ----------
        L : ndarray (n_len,)
            Segment lengths [m].
        bases : ndarray (n_root_joints, 3), optional
            Origin translations [m] of the root-attached joints (root frame); default
            the model's.
        """
        robot = _load_urdf(self.model.urdf_text, self.model.source)
        want = dict(zip(self.len_joint, range(self.nL), strict=True))
        bidx = {name: i for i, name in enumerate(self.base_joint)}
        for j in robot.robot.joints:
            if j.name in want:
                k = want[j.name]
                origin = np.array(j.origin, float)
                origin[:3, 3] = np.round(self.len_u[k] * L[k], 12) + 0.0
                j.origin = origin
            elif bases is not None and j.name in bidx:
                origin = np.eye(4) if j.origin is None else np.array(j.origin, float)
                origin[:3, 3] = np.round(np.asarray(bases[bidx[j.name]], float), 12) + 0.0
                j.origin = origin
        from lxml import etree

        text = etree.tostring(robot.write_xml(), pretty_print=True, xml_declaration=True,
                              encoding="utf-8").decode()
        return text if text.endswith("\n") else text + "\n"


def _load_urdf(text: str, source: str) -> yourdfpy.URDF:
    buf = io.BytesIO(text.encode())
    buf.name = "<string>"  # type: ignore[attr-defined]
    try:
        return yourdfpy.URDF.load(buf, build_scene_graph=False, load_meshes=False)
    except Exception as exc:  # yourdfpy raises assorted exception types
        raise CalibrationError(f"{source}: yourdfpy cannot parse the URDF: {exc}") from None


def _basis(u: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns ``u, v1, v2``), ``v1`` from the axis least aligned with u."""
    u = u / np.linalg.norm(u)
    a = np.eye(3)[int(np.argmin(np.abs(u) + 1e-9 * np.arange(3)))]
    v1 = a - (a @ u) * u
    v1 /= np.linalg.norm(v1)
    return np.column_stack([u, v1, np.cross(u, v1)])


def _axis_label(b: np.ndarray, d: int) -> str:
    k = int(np.argmax(np.abs(b)))
    if abs(b[k]) > 1 - 1e-9:
        return ("-" if b[k] < 0 else "") + "xyz"[k]
    return ("along", "perp1", "perp2")[d]


# --------------------------------------------------------------------------- window
def _stillest_window(pos: np.ndarray, n: int):
    """Start index of the stillest ``n``-sample window (n <= T) and marker sds (M,) there [m]."""
    valid = np.isfinite(pos[..., 0])
    with _quiet():
        ref = np.nan_to_num(np.nanmean(pos, axis=0))  # (M, 3) keeps the sums small
    x = np.where(valid[..., None], pos - ref, 0.0)
    z = np.zeros((1,) + x.shape[1:])
    c0 = np.concatenate([np.zeros((1, pos.shape[1])), np.cumsum(valid, 0)])
    c1 = np.concatenate([z, np.cumsum(x, 0)])
    c2 = np.concatenate([z, np.cumsum(x * x, 0)])
    cnt = c0[n:] - c0[:-n]
    s1 = c1[n:] - c1[:-n]
    s2 = c2[n:] - c2[:-n]
    with np.errstate(invalid="ignore", divide="ignore"):
        var = (s2 / cnt[..., None] - (s1 / cnt[..., None]) ** 2).clip(min=0).sum(-1)
    sd = np.where(cnt >= 2, np.sqrt(var), np.nan)
    seen = valid.any(0)
    covered = (cnt[:, seen] >= max(2, n // 2)).all(1)
    with np.errstate(invalid="ignore"):
        score = np.where(np.isfinite(sd[:, seen]), sd[:, seen], 0).sum(1) / np.maximum(
            np.isfinite(sd[:, seen]).sum(1), 1)
    score = np.where(covered, score, np.inf) if covered.any() else score
    i0 = int(np.argmin(score))
    return i0, sd[i0]


#: A window sample farther than max(OUTLIER_MADS robust sds, OUTLIER_MIN_M) from its
#: marker's median position is a capture glitch (marker swap, ghost), not motion.
OUTLIER_MADS = 6.0
OUTLIER_MIN_M = 3e-3


def _reject_outliers(window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Set gross outlier samples of a (n, M, 3) window to NaN; count them per marker.

    The distance of each sample from its marker's median position is compared with
    ``OUTLIER_MADS`` robust standard deviations (1.4826 x MAD of those distances),
    floored at ``OUTLIER_MIN_M``.  A marker that really moves has a large MAD, so its
    samples are kept and the stillness check rejects the trial.
    """
    with _quiet():
        med = np.nanmedian(window, axis=0)
        d = np.linalg.norm(window - med, axis=-1)  # (n, M)
        mad = np.nanmedian(d, axis=0)
    limit = np.maximum(OUTLIER_MADS * 1.4826 * np.nan_to_num(mad), OUTLIER_MIN_M)
    bad = np.nan_to_num(d, nan=0.0) > limit
    out = window.copy()
    out[bad] = np.nan
    return out, bad.sum(0)


def _mean_sd(window: np.ndarray, blocks: int = 10) -> np.ndarray:
    """Standard error (M,) [m] per coordinate of the window mean, from ten block means."""
    parts = [b for b in np.array_split(window, blocks) if len(b)]
    with _quiet():
        means = np.stack([np.nanmean(b, axis=0) for b in parts])  # (B, M, 3)
        var = np.nanvar(means, axis=0, ddof=1) / len(parts)
        return np.sqrt(np.nanmean(var, axis=-1))


@contextlib.contextmanager
def _quiet():
    """Silence numpy's all-NaN slice warnings (all-NaN slices are handled explicitly)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


# --------------------------------------------------------------------------- identifiability
def _identify(J: np.ndarray, order: list[int], names: list[str], tol: np.ndarray):
    """Greedy Gram-Schmidt in ``order``: (identifiable bool (P,), rel residual (P,), coupling)."""
    P = J.shape[1]
    ok = np.zeros(P, bool)
    rel = np.zeros(P)
    coupled: dict[int, list[str]] = {}
    Q = np.zeros((J.shape[0], 0))
    for j in order:
        c = J[:, j]
        nc = np.linalg.norm(c)
        if nc < 1e-12:
            coupled[j] = []
            continue
        r = c - Q @ (Q.T @ c)
        r -= Q @ (Q.T @ r)
        rel[j] = np.linalg.norm(r) / nc
        if rel[j] > tol[j]:
            ok[j] = True
            Q = np.column_stack([Q, r / np.linalg.norm(r)])
        else:
            acc = np.flatnonzero(ok)
            coef = np.linalg.lstsq(J[:, acc], c, rcond=None)[0]
            contrib = np.abs(coef) * np.linalg.norm(J[:, acc], axis=0)
            top = acc[np.argsort(-contrib)][: 3]
            coupled[j] = [names[k] for k in top if contrib[list(acc).index(k)] > 0.1 * nc]
    return ok, rel, coupled


# --------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Result of :func:`calibrate`.

    Attributes
    ----------
    model : HandModel
        The calibrated model (new URDF lengths and bases, fitted marker offsets).
    zero_offsets : ndarray (n_dof,)
        Joint angles at the reference pose [rad], DoF order.  The pipeline outputs
        ``q - zero_offsets`` (the reference pose is zero).
    parameters : list of dict
        One entry per parameter: ``name, kind`` (length | base | marker_offset |
        offset_angle), ``unit, nominal, fitted, sd, identifiable, fixed, reason``
        and ``rel_residual`` (identifiability measure), plus kind-specific keys
        (length: ``joint, segment``; base: ``joint, axis``; marker_offset:
        ``marker, direction``).
    residuals_mm : ndarray (M,)
        Marker residual norms at the fit [mm] (palm markers: registration residual;
        NaN for markers not measured).
    window : tuple of float
        ``(t0, t1)`` of the averaged window [s].
    reference_markers : ndarray (M, 3)
        Averaged reference markers in the palm frame S_H [m] (NaN: not measured).
    motion_mm : ndarray (M,)
        Marker sd within the window [mm], after removing gross outliers.
    outliers : ndarray (M,) int
        Outlier samples ignored in the window, per marker (see ``_reject_outliers``).
    noise_sd_mm : float
        sd of an averaged marker coordinate used for the parameter sds [mm].
    sd_source : str
        ``"residual"`` (residual variance) or ``"window scatter"``.
    nominal_model : HandModel
        The model calibration started from.
    config : CalibrationConfig
        Settings used.
    """

    model: HandModel
    zero_offsets: np.ndarray
    parameters: list[dict[str, Any]]
    residuals_mm: np.ndarray
    window: tuple[float, float]
    reference_markers: np.ndarray
    motion_mm: np.ndarray
    noise_sd_mm: float
    sd_source: str
    nominal_model: HandModel
    config: CalibrationConfig = field(default_factory=CalibrationConfig)
    palm_rms_mm: float = float("nan")
    n_frames: int = 0
    outliers: np.ndarray | None = None

    @property
    def dof_names(self) -> tuple[str, ...]:
        """DoF order of :attr:`zero_offsets`."""
        return self.model.dof_names

    @property
    def not_identifiable(self) -> list[str]:
        """Names of the parameters found not identifiable (kept at the model's values)."""
        return [p["name"] for p in self.parameters if not p["identifiable"]]

    def report(self) -> dict[str, Any]:
        """JSON-ready summary (this is ``calibration.json``)."""
        names = self.model.marker_names
        res = {n: _num(v) for n, v in zip(names, self.residuals_mm, strict=True)}
        fit = [r for n, r in zip(names, self.residuals_mm, strict=True)
               if n not in self.model.markerset.palm and np.isfinite(r)]
        return {
            "format": "mocap2joints-calibration",
            "version": 1,
            "units": {"length": "m", "base": "m", "marker_offset": "m", "offset_angle": "rad",
                      "zero_offsets": "rad and deg (keys 'rad', 'deg')", "residuals": "mm",
                      "time": "s"},
            "model": {"nominal_source": self.nominal_model.source,
                      "nominal_digest": self.nominal_model.digest,
                      "calibrated_digest": self.model.digest},
            "window": {"t0_s": self.window[0], "t1_s": self.window[1], "n_frames": self.n_frames},
            "zero_offsets": {
                "dof_names": list(self.dof_names),
                "rad": {d: float(v) for d, v in zip(self.dof_names, self.zero_offsets, strict=True)},
                "deg": {d: float(np.rad2deg(v))
                        for d, v in zip(self.dof_names, self.zero_offsets, strict=True)},
                "note": "joint angles at the reference pose; pipeline output angles are "
                        "q - zero_offsets",
            },
            "parameters": self.parameters,
            "fixed": {p["name"]: p["reason"] for p in self.parameters if p["fixed"]},
            "not_identifiable": self.not_identifiable,
            "residuals_mm": res,
            "residual_rms_mm": _num(np.sqrt(np.mean(np.square(fit)))) if fit else None,
            "residual_max_mm": _num(np.max(fit)) if fit else None,
            "n_fitted": sum(not p["fixed"] and "tied_to" not in p for p in self.parameters),
            "n_fixed": sum(p["fixed"] and "tied_to" not in p for p in self.parameters),
            "motion_sd_mm": {n: _num(v) for n, v in zip(names, self.motion_mm, strict=True)},
            "window_outliers": {n: int(c) for n, c in zip(names, self.outliers, strict=True) if c}
            if self.outliers is not None else {},
            "palm_rms_mm": _num(self.palm_rms_mm),
            "noise": {"sd_mm": _num(self.noise_sd_mm), "source": self.sd_source},
            "settings": {"calibration": asdict(self.config), "identifiability_tol": dict(IDENT_TOL),
                         "sigma_data_m": SIGMA_DATA, "prior_sd": dict(PRIOR_SD),
                         "prior_sd_units": {"offset_angle": "rad", "length_rel": "1",
                                            "length_min": "m", "base": "m",
                                            "marker_offset": "m"}},
        }


def _num(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


# --------------------------------------------------------------------------- calibrate
def calibrate(model: HandModel, reference: MarkerTrajectories, /, *,
              config: CalibrationConfig = _DEFAULT_CONFIG) -> CalibrationResult:
    """Calibrate ``model`` on a static reference trial (see the module docstring).

    Parameters
    ----------
    model : HandModel
        Nominal model (the starting point and the prior's centre).
    reference : MarkerTrajectories
        Reference trial in S_MC [m], ``names == model.marker_names``; fingers extended.
    config : CalibrationConfig
        Window length, stillness / extension thresholds, parameter groups.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationError
        Trial not still, not extended, palm not registrable, markers missing.
    """
    ms = model.markerset
    if tuple(reference.names) != model.marker_names:
        raise CalibrationError(
            f"reference trial markers {', '.join(reference.names)} do not match the marker set "
            f"{', '.join(model.marker_names)}; select/rename them first (markerset.match_labels)")
    geom = _Geometry(model, tie_along=config.fit_lengths)
    chains = _chain_labels(model, geom)
    n_win = max(2, int(round(config.window_s * reference.rate_hz)))
    if n_win > reference.n_frames:
        log.warning("reference trial (%d samples) is shorter than the %.3g s window; "
                    "using all of it", reference.n_frames, config.window_s)
        n_win = reference.n_frames
    i0, _ = _stillest_window(reference.positions, n_win)
    win, n_outliers = _reject_outliers(reference.positions[i0:i0 + n_win])
    with _quiet():
        sd = np.sqrt(np.nanvar(win, axis=0).sum(-1))
    t0, t1 = float(reference.time[i0]), float(reference.time[i0 + n_win - 1])
    if n_outliers.any():
        log.info("reference window t = %.3f-%.3f s: ignored %d outlier samples (%s)", t0, t1,
                    int(n_outliers.sum()), ", ".join(f"{model.marker_names[k]}: {n_outliers[k]}"
                                                     for k in np.flatnonzero(n_outliers)))
    motion_mm = sd * 1e3
    moving = [k for k in range(model.n_markers) if motion_mm[k] > config.max_motion_mm]
    if moving:
        what = ", ".join(f"{model.marker_names[k]} ({chains['marker'][k]}) {motion_mm[k]:.1f} mm"
                         for k in moving)
        raise CalibrationError(
            f"reference trial is not still: in its stillest {config.window_s:g} s window "
            f"(t = {t0:.3f}-{t1:.3f} s) marker sd exceeds max_motion_mm = "
            f"{config.max_motion_mm:g} mm for {what}; record a still reference pose")
    with _quiet():
        avg = np.nanmean(win, axis=0)
    counts = np.isfinite(win[..., 0]).sum(0)
    measured = counts >= max(2, n_win // 2)
    avg[~measured] = np.nan
    palm_missing = [p for p in ms.palm if not measured[model.marker_names.index(p)]]
    if palm_missing:
        raise CalibrationError(f"palm markers {', '.join(palm_missing)} are missing in the "
                               f"reference window t = {t0:.3f}-{t1:.3f} s; the palm frame "
                               "cannot be registered")
    lost = [model.marker_names[k] for k in np.flatnonzero(~measured)]
    if lost:
        log.warning("markers %s missing in the reference window: their parameters are fixed",
                    ", ".join(lost))
    one = MarkerTrajectories(avg[None], model.marker_names, reference.rate_hz)
    reg = register_palm(one, ms.palm, ms.offsets[ms.palm_indices], config=PalmConfig(),
                        weights=ms.weights[ms.palm_indices])
    if not reg.ok[0]:
        raise CalibrationError(f"the averaged reference palm markers cannot be registered "
                               f"({reg.reason[0]}, rms {reg.rms_mm[0]:.2f} mm); check the palm "
                               "markers of the reference trial")
    target = reg.markers.positions[0]
    palm_mask = np.zeros(model.n_markers, bool)
    palm_mask[ms.palm_indices] = True
    use = measured & ~palm_mask & (ms.weights > 0)
    sw = np.sqrt(ms.weights)

    # --- parameter bookkeeping
    names, kinds = _param_names(model, geom)
    theta_nom = geom.nominal()
    prior = np.concatenate([np.full(geom.n, PRIOR_SD["offset_angle"]),
                            np.maximum(PRIOR_SD["length_rel"] * geom.L0, PRIOR_SD["length_min"]),
                            np.full(geom.nB, PRIOR_SD["base"]),
                            np.full(geom.nC, PRIOR_SD["marker_offset"])])
    lo = np.concatenate([model.lower, 0.2 * geom.L0, np.full(geom.nB + geom.nC, -np.inf)])
    hi = np.concatenate([model.upper, 5.0 * geom.L0, np.full(geom.nB + geom.nC, np.inf)])
    rows = np.repeat(use, 3)
    wrow = np.repeat(sw, 3)[rows]

    def solve(free: np.ndarray, theta0: np.ndarray) -> np.ndarray:
        def fun(x):
            th = theta0.copy()
            th[free] = x
            P = geom.evaluate(th)
            r = (P - target).ravel()[rows] * wrow / SIGMA_DATA
            return np.concatenate([r, (x - theta_nom[free]) / prior[free]])

        def jac(x):
            th = theta0.copy()
            th[free] = x
            _, J = geom.evaluate(th, jac=True)
            Jd = J[rows][:, free] * wrow[:, None] / SIGMA_DATA
            return np.vstack([Jd, np.diag(1.0 / prior[free])])

        span = hi[free] - lo[free]
        x0 = np.clip(theta0[free], lo[free] + 1e-6 * np.minimum(span, 1),
                     hi[free] - 1e-6 * np.minimum(span, 1))
        sol = least_squares(fun, x0, jac=jac, bounds=(lo[free], hi[free]), method="trf",
                            x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=500)
        out = theta0.copy()
        out[free] = sol.x
        return out

    # --- initial pose: angles only, nominal geometry
    angle_free = np.zeros(geom.size, bool)
    angle_free[:geom.n] = True
    theta_init = solve(angle_free, theta_nom)

    # --- identifiability at the initial pose
    _, J0 = geom.evaluate(theta_init, jac=True)
    Jw = J0[rows] * wrow[:, None]
    enabled = np.zeros(geom.size, bool)
    enabled[:geom.n] = config.fit_offsets
    enabled[geom.n:geom.c0] = config.fit_lengths  # lengths and bases: the segment geometry
    enabled[geom.c0:] = config.fit_markers
    order = _priority(geom)
    order = [j for j in order if enabled[j]] + [j for j in order if not enabled[j]]
    tol = np.array([IDENT_TOL[k] for k in kinds])
    ident, rel, coupled = _identify(Jw, order, names, tol)
    free = ident & enabled
    theta0 = theta_init.copy()
    theta0[~free] = theta_nom[~free]
    theta = solve(free, theta0) if free.any() else theta0

    # --- residuals, noise, uncertainty
    P, J = geom.evaluate(theta, jac=True)
    res = np.linalg.norm(P - target, axis=1)
    res[palm_mask] = np.linalg.norm(target[palm_mask] - ms.offsets[ms.palm_indices], axis=1)
    res[~measured] = np.nan
    s2, sd_source, sds = _uncertainty(P, J, target, free, prior, measured & (ms.weights > 0),
                                      sw, _mean_sd(win)[use])

    # --- extension check
    q = theta[:geom.n]
    _check_extended(model, geom, chains, q, config)

    # --- outputs
    params = _param_table(geom, names, kinds, theta_nom, theta, sds, ident, free, enabled, rel,
                          coupled, measured, config)
    offsets = np.round(geom.offsets(theta), 9) + 0.0
    new_ms = ms.with_offsets({m.name: offsets[k] for k, m in enumerate(ms.markers)
                              if m.name not in ms.palm})
    new_model = HandModel(geom.urdf_text(geom.lengths(theta), geom.bases(theta)), new_ms,
                          source=f"{model.source} (calibrated)")
    nfit = int(free.sum())
    log.info("calibrated %s: %d parameters fitted, %d fixed; rms residual %.3f mm",
             model.source, nfit, geom.size - nfit,
             float(np.sqrt(np.nanmean(res[use] ** 2))) if use.any() else float("nan"))
    return CalibrationResult(
        model=new_model, zero_offsets=q.copy(), parameters=params, residuals_mm=res * 1e3,
        window=(t0, t1), reference_markers=target, motion_mm=motion_mm,
        noise_sd_mm=float(np.sqrt(s2) * 1e3), sd_source=sd_source, nominal_model=model,
        config=config, palm_rms_mm=float(reg.rms_mm[0]), n_frames=n_win, outliers=n_outliers)


def _uncertainty(P, J, target, free, prior, rows_m, sw, scatter):
    """Parameter sds [param units] with the palm registration as a nuisance.

    The registered markers carry the registration error of the palm frame, a small
    rigid motion ``(phi, t)`` common to all markers (``d m = -[m]x phi + t``).  It
    is estimated jointly with the free parameters from all measured markers (palm
    markers included, whose model positions do not depend on the parameters), so
    the marginal sds include it.  ``Cov = (A^T A / s^2 + diag(prior^-2, 0))^-1`` with
    ``A = [J_theta, J_pose]`` (weighted) and ``s^2`` the larger of
    ``RSS / (rows - free - 6)`` and the window-scatter variance of a marker mean.
    """
    M = len(P)
    Jm = J.reshape(M, 3, -1)[rows_m][:, :, free] * sw[rows_m, None, None]
    m = target[rows_m]
    skew = np.zeros((len(m), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -m[:, 2], m[:, 1], -m[:, 0]
    skew -= skew.transpose(0, 2, 1)
    Jp = np.concatenate([skew, -np.broadcast_to(np.eye(3), skew.shape)], axis=2)
    A = np.concatenate([Jm, Jp * sw[rows_m, None, None]], axis=2).reshape(3 * len(m), -1)
    r = ((P - target)[rows_m] * sw[rows_m, None]).ravel()
    dof = r.size - A.shape[1]
    s_scatter = float(np.mean(scatter**2)) if scatter.size else 0.0
    s_resid = float(r @ r / dof) if dof > 0 else 0.0
    if s_resid >= s_scatter and dof > 0:
        s2, source = s_resid, "residual"
    else:
        s2, source = (s_scatter, "window scatter") if scatter.size else (SIGMA_DATA**2, "assumed")
    s2 = max(s2, 1e-18)
    reg = np.concatenate([1.0 / prior[free] ** 2, np.zeros(6)])
    cov = np.linalg.pinv(A.T @ A / s2 + np.diag(reg))
    sds = np.zeros(len(free))
    sds[free] = np.sqrt(np.clip(np.diag(cov)[: int(free.sum())], 0, None))
    return s2, source, sds


def _priority(geom: _Geometry) -> list[int]:
    """Identifiability pivot order: angles, lengths, bases, free along-bone, perp offsets."""
    n, nL, c0 = geom.n, geom.nL, geom.c0
    along = [c0 + c for c, (_, d) in enumerate(geom.coef_index) if d == 0]
    perp = [c0 + c for c, (_, d) in enumerate(geom.coef_index) if d != 0]
    return list(range(n)) + list(range(n, n + nL)) + list(range(n + nL, c0)) + along + perp


def _param_names(model: HandModel, geom: _Geometry) -> tuple[list[str], list[str]]:
    base = [f"{j}.base.{a}" for j in geom.base_joint for a in "xyz"]
    names = (list(model.dof_names) + [f"{j}.length" for j in geom.len_joint] + base
             + geom.coef_label)
    kinds = (["offset_angle"] * geom.n + ["length"] * geom.nL + ["base"] * geom.nB
             + ["marker_offset"] * geom.nC)
    return names, kinds


def _param_table(geom, names, kinds, nominal, theta, sds, ident, free, enabled, rel, coupled,
                 measured, config) -> list[dict[str, Any]]:
    flags = {"offset_angle": "fit_offsets", "length": "fit_lengths", "base": "fit_lengths",
             "marker_offset": "fit_markers"}
    out = []
    for j, name in enumerate(names):
        kind = kinds[j]
        d: dict[str, Any] = {"name": name, "kind": kind,
                             "unit": "rad" if kind == "offset_angle" else "m",
                             "nominal": float(nominal[j]), "fitted": float(theta[j]),
                             "sd": float(sds[j]) if free[j] else 0.0,
                             "identifiable": bool(ident[j]), "fixed": bool(not free[j]),
                             "rel_residual": float(rel[j]), "reason": ""}
        if kind == "length":
            k = j - geom.n
            d.update(joint=geom.len_joint[k], segment=geom.len_segment[k])
        elif kind == "base":
            k, ax = divmod(j - geom.n - geom.nL, 3)
            d.update(joint=geom.base_joint[k], axis="xyz"[ax])
        elif kind == "marker_offset":
            m, ax = geom.coef_index[j - geom.c0]
            d.update(marker=geom.model.marker_names[m], direction="along" if ax == 0 else "perp")
        if not enabled[j]:
            d["reason"] = f"not fitted (CalibrationConfig.{flags[kind]} = False)"
        elif not ident[j]:
            if kind == "marker_offset" and not measured[geom.coef_index[j - geom.c0][0]]:
                d["reason"] = "marker not measured in the reference window"
            elif coupled.get(j):
                d["reason"] = (f"not identifiable: in the span of {', '.join(coupled[j])} "
                               f"(relative residual {rel[j]:.3g} <= {IDENT_TOL[kind]})")
            else:
                d["reason"] = "not identifiable: no measured marker depends on it"
        out.append(d)
    # along-bone coordinates tied to a length (derived parameters)
    for m in np.flatnonzero(geom.tie >= 0):
        k = geom.tie[m]
        lj = geom.n + k
        label = _axis_label(geom.basis[m, :, 0], 0)
        out.append({"name": f"{geom.model.marker_names[m]}.{label}", "kind": "marker_offset",
                    "unit": "m", "nominal": float(geom.frac[m] * geom.L0[k]),
                    "fitted": float(geom.frac[m] * theta[lj]),
                    "sd": float(geom.frac[m] * sds[lj]) if free[lj] else 0.0,
                    "identifiable": bool(ident[lj]), "fixed": bool(not free[lj]),
                    "rel_residual": float(rel[lj]),
                    "reason": f"along-bone offset tied to {names[lj]} (fraction "
                              f"{geom.frac[m]:.4f})",
                    "marker": geom.model.marker_names[m], "direction": "along",
                    "tied_to": names[lj], "fraction": float(geom.frac[m])})
    return out


def _chain_labels(model: HandModel, geom: _Geometry) -> dict[str, list]:
    """Chain label per DoF and per marker (finger names for the bundled model)."""
    bundled = set(model.dof_names) == set(DOF_NAMES)
    finger_of = {d: f for f, ds in FINGER_DOFS.items() for d in ds}
    label: dict[str | None, str] = {None: "palm"}
    for d, ch in zip(model.dof_names, geom.dof_chain, strict=True):
        label.setdefault(ch, finger_of[d] if bundled else str(ch))
    links = [geom.links[i] for i in geom.m_link]
    return {"dof": [label[c] for c in geom.dof_chain],
            "marker": [label.get(geom.link_chain[k], "palm") for k in links]}


def _flexion_dofs(model: HandModel, geom: _Geometry) -> list[int]:
    if set(model.dof_names) == set(DOF_NAMES):
        return [i for i, d in enumerate(model.dof_names) if d in FLEXION_DOFS]
    T = model.link_transforms(model.neutral())
    w = np.array([T[geom.links[c]][:3, :3] @ a for c, a in zip(geom.dof_child, geom.dof_axis,
                                                                 strict=True)]).reshape(-1, 3)
    out = []
    for ch in set(geom.dof_chain):
        idx = [i for i, c in enumerate(geom.dof_chain) if c == ch]
        last = w[idx[-1]]
        out += [i for i in idx if abs(w[i] @ last) > np.cos(np.deg2rad(20))]
    return sorted(out)


def _check_extended(model, geom, chains, q, config) -> None:
    lim = np.deg2rad(config.max_flexion_deg)
    bad = [i for i in _flexion_dofs(model, geom) if abs(q[i]) > lim]
    if not bad:
        return
    by: dict[str, list[str]] = {}
    for i in bad:
        by.setdefault(chains["dof"][i], []).append(f"{model.dof_names[i]} "
                                                   f"{np.rad2deg(q[i]):.1f} deg")
    what = "; ".join(f"{f}: {', '.join(v)}" for f, v in by.items())
    raise CalibrationError(
        f"reference pose is not extended ({what} exceed max_flexion_deg = "
        f"{config.max_flexion_deg:g} deg); record the reference with the fingers straight")


def write_subject(result: CalibrationResult, out_dir, /, *, name: str | None = None):
    """Write a calibrated subject folder (see :func:`mocap2joints.calibration.subject.write_subject`)."""
    from mocap2joints.calibration.subject import write_subject as _write

    return _write(result, out_dir, name=name)
