"""Synthetic subjects: scaled hands, their true marker sets and an independent FK.

A subject's hand is the bundled parameter file scaled by an overall *size factor*
``s`` and, per segment, a *length factor* ``f`` in ``[0.9, 1.1]`` (true length
``L = s f L_0``).  Chain bases (the MCP centres of the fingers, the CMC of the
thumb) are scaled by ``s`` times a per-chain metacarpal factor in ``[0.95, 1.05]``.
The true marker set keeps every marker at the same *fraction* along its segment:
the along-bone coordinate (link ``+x``) is scaled by the segment's total factor
``s f``; the dorsal height and the lateral offset are skin properties and are kept.
Palm markers scale with ``s`` in the palm plane (``x``, ``y``).

:func:`forward_markers` is a vectorised NumPy forward kinematics written directly
from the parameter-file semantics of :func:`mocap2joints.kinematics.handparams.hand_params_to_urdf`
(not from Pinocchio), so that tests can check generated markers against the
Pinocchio :class:`~mocap2joints.kinematics.model.HandModel` built from the written URDF.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mocap2joints.conventions import DOF_NAMES
from mocap2joints.kinematics.handparams import HandParams, rpy_matrix
from mocap2joints.kinematics.markerset import MarkerSet, MarkerSpec

__all__ = ["SEGMENT_FACTOR_RANGE", "BASE_FACTOR_RANGE", "REFERENCE_RANGE_DEG", "scale_hand",
           "scale_markerset", "link_segments", "forward_markers", "draw_reference_angles"]

#: Per-segment length factor range (times the overall size factor).
SEGMENT_FACTOR_RANGE = (0.9, 1.1)
#: Per-chain base (metacarpal) factor range (times the overall size factor).
BASE_FACTOR_RANGE = (0.95, 1.05)
#: Half-range [deg] of the subject's true reference ("offset") angles per DoF group.
REFERENCE_RANGE_DEG = {"thumb": 10.0, "flexion": 8.0, "abduction": 5.0}

_ABDUCTIONS = ("IA", "RA", "LA")


def scale_hand(params: HandParams, rng: np.random.Generator, *, size_factor: float
               ) -> tuple[HandParams, dict[str, dict[str, float]], dict[str, float]]:
    """A randomly scaled copy of a hand.

    Parameters
    ----------
    params : HandParams
        Nominal hand.
    rng : numpy.random.Generator
        Source of the per-segment and per-chain factors.
    size_factor : float
        Overall scale ``s`` (1 = nominal hand).

    Returns
    -------
    params : HandParams
        The scaled hand (same topology, joints and limits).
    segment_factors : dict chain -> dict segment -> float
        ``f`` of every segment (true length = ``s f L_0``).
    base_factors : dict chain -> float
        Per-chain base factor (true base = ``s b xyz_0``).
    """
    seg_f: dict[str, dict[str, float]] = {}
    base_f: dict[str, float] = {}
    out = params
    for c in params.chains:
        f = {s: float(rng.uniform(*SEGMENT_FACTOR_RANGE)) for s in c.segments()}
        b = float(rng.uniform(*BASE_FACTOR_RANGE))
        seg_f[c.name] = f
        base_f[c.name] = b
        lengths = {s: float(L * size_factor * f[s]) for s, L in c.lengths.items()}
        x, y, z = c.base_xyz
        base = (float(x * size_factor * b), float(y * size_factor * b),
                float(z * size_factor * b))
        out = out.with_chain(replace(c, lengths=lengths, base_xyz=base))
    return out, seg_f, base_f


def link_segments(params: HandParams) -> dict[str, tuple[str, str]]:
    """Link name -> (chain, segment) for every link that has a length."""
    return {f"{c.name}_{s}": (c.name, s) for c in params.chains for s in c.segments()}


def scale_markerset(markerset: MarkerSet, nominal: HandParams, true: HandParams, *,
                    size_factor: float) -> MarkerSet:
    """The subject's true marker set: same fractions along each segment.

    Parameters
    ----------
    markerset : MarkerSet
        Nominal marker set (offsets in the links of ``nominal``).
    nominal, true : HandParams
        Nominal and scaled hands (same topology).
    size_factor : float
        Overall scale, applied to palm markers in the palm plane.
    """
    segs = link_segments(nominal)
    specs = []
    for m in markerset.markers:
        off = np.asarray(m.offset, float).copy()
        if m.link == nominal.root:
            off[:2] *= size_factor
        elif m.link in segs:
            chain, seg = segs[m.link]
            off[0] *= true.chain(chain).lengths[seg] / nominal.chain(chain).lengths[seg]
        specs.append(MarkerSpec(m.name, m.link, tuple(float(v) for v in off),  # type: ignore[arg-type]
                                m.weight, m.label))
    return MarkerSet(markerset.palm, tuple(specs), source=markerset.source)


def _origin(xyz, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T


def _axis_rotations(axis, q: np.ndarray) -> np.ndarray:
    """Homogeneous rotations (N, 4, 4) about a unit ``axis`` by angles ``q`` (N,) [rad]."""
    k = np.asarray(axis, float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
    R = np.eye(3) + s * K + (1 - c) * (K @ K)
    T = np.zeros((len(q), 4, 4))
    T[:, :3, :3] = R
    T[:, 3, 3] = 1.0
    return T


def forward_markers(params: HandParams, markerset: MarkerSet, Q: np.ndarray,
                    dof_names: tuple[str, ...] = DOF_NAMES) -> np.ndarray:
    """Marker positions in the palm frame S_H for joint angles ``Q`` (NumPy FK).

    Parameters
    ----------
    params : HandParams
        The hand (joint ``k`` of a chain sits at the end of segment ``k-1``, see
        :func:`~mocap2joints.kinematics.handparams.hand_params_to_urdf`).
    markerset : MarkerSet
        Markers with offsets [m] in their link frames.
    Q : ndarray (N, n_dof)
        Absolute joint angles [rad] in ``dof_names`` order.
    dof_names : tuple of str
        Column names of ``Q``.

    Returns
    -------
    ndarray (N, M, 3)
        Marker positions [m] in the palm frame.
    """
    Q = np.atleast_2d(np.asarray(Q, float))
    n = Q.shape[0]
    col = {d: i for i, d in enumerate(dof_names)}
    links: dict[str, np.ndarray] = {params.root: np.broadcast_to(np.eye(4), (n, 4, 4))}
    for c in params.chains:
        T = np.broadcast_to(np.eye(4), (n, 4, 4))
        xyz, rpy = c.base_xyz, c.base_rpy
        for j in c.joints:
            origin = _origin(xyz, rpy) @ _origin((0.0, 0.0, 0.0), j.rpy)
            T = T @ origin @ _axis_rotations(j.axis, Q[:, col[j.name]])
            links[f"{c.name}_{j.segment}" if j.segment else f"{c.name}_{j.name}"] = T
            xyz = (c.lengths[j.segment] if j.segment else 0.0, 0.0, 0.0)
            rpy = (0.0, 0.0, 0.0)
        for seg in c.fixed:
            T = T @ _origin(xyz, (0.0, 0.0, 0.0))
            links[f"{c.name}_{seg}"] = T
            xyz = (c.lengths[seg], 0.0, 0.0)
    out = np.empty((n, len(markerset.markers), 3))
    for i, m in enumerate(markerset.markers):
        T = links[m.link]
        out[:, i] = T[:, :3, :3] @ np.asarray(m.offset, float) + T[:, :3, 3]
    return out


def draw_reference_angles(rng: np.random.Generator,
                          dof_names: tuple[str, ...] = DOF_NAMES) -> np.ndarray:
    """True reference ("offset") angles of a subject's extended pose [rad].

    Uniform within ``REFERENCE_RANGE_DEG``: thumb DoFs (``T*``) +-10 deg, finger
    abductions (``IA RA LA``) +-5 deg, finger flexions +-8 deg.
    """
    half = np.array([REFERENCE_RANGE_DEG["thumb"] if d.startswith("T") else
                     REFERENCE_RANGE_DEG["abduction"] if d in _ABDUCTIONS else
                     REFERENCE_RANGE_DEG["flexion"] for d in dof_names])
    return np.deg2rad(rng.uniform(-half, half))


# --------------------------------------------------------------------------- realistic subjects
#: Overall hand-size range of realistic subjects (times the bundled hand).
REALISTIC_SIZE_RANGE = (0.85, 1.15)
#: Half-range [m] of the extra chain-base shift (each coordinate) of realistic subjects.
BASE_SHIFT_M = 3e-3
#: Half-range [m] of the marker misplacement (each coordinate, palm markers included).
MISPLACEMENT_M = 2e-3
#: Natural rest pose of realistic subjects: uniform ranges [deg] per DoF.
NATURAL_REST_DEG: dict[str, tuple[float, float]] = {
    "TR": (-5.0, 10.0), "TA": (-5.0, 10.0), "TM": (30.0, 50.0), "TI": (0.0, 20.0),
    "IA": (-5.0, 5.0), "IM": (0.0, 35.0), "IP": (0.0, 20.0), "MM": (0.0, 35.0),
    "MP": (0.0, 20.0), "RA": (-5.0, 5.0), "RM": (0.0, 35.0), "RP": (0.0, 20.0),
    "LA": (-5.0, 5.0), "LM": (0.0, 35.0), "LP": (0.0, 20.0),
}


def draw_natural_reference(rng: np.random.Generator,
                           dof_names: tuple[str, ...] = DOF_NAMES) -> np.ndarray:
    """True reference angles [rad] of a natural rest pose (:data:`NATURAL_REST_DEG`)."""
    lo = np.array([NATURAL_REST_DEG[d][0] for d in dof_names])
    hi = np.array([NATURAL_REST_DEG[d][1] for d in dof_names])
    return np.deg2rad(rng.uniform(lo, hi))


def shift_bases(params: HandParams, rng: np.random.Generator, *,
                half_range_m: float = BASE_SHIFT_M) -> HandParams:
    """A copy whose chain bases are shifted by U(-h, h) [m] in each coordinate."""
    out = params
    for c in params.chains:
        b = np.asarray(c.base_xyz, float) + rng.uniform(-half_range_m, half_range_m, 3)
        out = out.with_chain(replace(c, base_xyz=(float(b[0]), float(b[1]), float(b[2]))))
    return out


def misplace_markers(markerset: MarkerSet, rng: np.random.Generator, *,
                     half_range_m: float = MISPLACEMENT_M) -> MarkerSet:
    """A copy with every marker (palm markers included) moved by U(-h, h) [m] per coordinate."""
    specs = tuple(MarkerSpec(m.name, m.link, tuple(float(v) for v in  # type: ignore[arg-type]
                                                    np.asarray(m.offset, float)
                                                    + rng.uniform(-half_range_m, half_range_m,
                                                                  3)),
                             m.weight, m.label) for m in markerset.markers)
    return MarkerSet(markerset.palm, specs, source=markerset.source)


def rom_angles(q_ref: np.ndarray, lower: np.ndarray, upper: np.ndarray, time: np.ndarray,
               dof_names: tuple[str, ...] = DOF_NAMES, *, margin: float = 0.035) -> np.ndarray:
    """Absolute angles (T, n_dof) [rad] of a range-of-motion trial.

    The trial is split into equal parts: each finger in turn flexes (MCP and PIP
    together, a raised cosine from the reference to 85 % of the way to the upper
    limit and back) and spreads (abduction +-60 % of the range); then the thumb
    circles (TR and TA in quadrature around the middle of their ranges) while its MCP
    (TM) and IP (TI) flex and extend out of phase (raised cosines of 2 and 3 cycles, to
    85 % of the way to the upper limit), as a ROM protocol flexes each joint, so that
    each joint's centre is located by its own arc.  Angles stay ``margin`` [rad]
    inside the limits.
    """
    col = {d: i for i, d in enumerate(dof_names)}
    T = len(time)
    dur = max(float(time[-1] - time[0]), 1e-9)
    u = (time - time[0]) / dur
    q = np.broadcast_to(q_ref, (T, len(q_ref))).copy()
    fingers = [("I", "IA", "IM", "IP"), ("M", None, "MM", "MP"), ("R", "RA", "RM", "RP"),
               ("L", "LA", "LM", "LP")]
    parts = len(fingers) + 1
    for k, (_, ab, mcp, pip) in enumerate(fingers):
        a = np.clip(u * parts - k, 0.0, 1.0)
        active = (u * parts >= k) & (u * parts < k + 1)
        flex = 0.5 * (1 - np.cos(2 * np.pi * np.clip(2 * a, 0, 1)))  # first half: flex
        spread = np.sin(2 * np.pi * np.clip(2 * a - 1, 0, 1))  # second half: spread
        for d in (mcp, pip):
            i = col[d]
            q[active, i] += flex[active] * 0.85 * (upper[i] - q_ref[i])
        if ab is not None:
            i = col[ab]
            half = 0.3 * (upper[i] - lower[i])
            q[active, i] += spread[active] * half
    a = np.clip(u * parts - len(fingers), 0.0, 1.0)
    active = u * parts >= len(fingers)
    ph = 2 * np.pi * a
    for d, f in (("TR", np.cos), ("TA", np.sin)):
        i = col[d]
        mid, half = 0.5 * (lower[i] + upper[i]), 0.35 * (upper[i] - lower[i])
        q[active, i] = (q_ref[i] + (mid + half * f(ph[active]) - q_ref[i])
                        * np.sin(np.pi * a[active]) ** 0.5)
    for d, cycles in (("TM", 2), ("TI", 3)):  # out of phase: every (TM, TI) combination
        i = col[d]
        q[active, i] += 0.5 * (1 - np.cos(cycles * ph[active])) * 0.85 * (upper[i] - q_ref[i])
    return np.clip(q, lower + margin, upper - margin)
