"""Typed bundles of the compiled IK kernel (numba-compatible named tuples).

The kernel (:mod:`mocap2joints.ik._kernel`) takes a few named tuples instead of long
positional lists (numba compiles named tuples of arrays into structs; a swapped field
is a wrong name, not a silently accepted same-shaped array):

* :class:`KTree` — the variables' kinematic tree (immutable, from :func:`mocap2joints.ik._packing.pack_tree`);
* :class:`KMarkers` — which joint carries each marker and the variables moving it;
* :class:`KSettings` — iteration limits, tolerances, damping, restarts, acceptance;
* :class:`KFrames` — one block of measurements (markers, weights, masks);
* :class:`KOut` — the block's outputs, written in place;
* :class:`KTrace` — optional LM trace of the first frame (empty arrays: off);
* :class:`KWork` — scratch arrays of one solve (allocated by
  :func:`mocap2joints.ik._kinematics.workspace`, never part of the description);
* :class:`KSplit` — the tree split into its chains (one per child subtree of the
  root: the fingers) for the per-chain solve (:mod:`mocap2joints.ik._chain`) and the
  arrowhead joint-palm solve (:mod:`mocap2joints.ik._palm`).

Joints are renumbered in a topological order (``jparent[j] < j``); solver variables
``v``: with a free root the first six are the twist of the palm correction, then
``r0 + j`` is joint ``j``.  See :mod:`mocap2joints.ik._kernel` for the maths.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

__all__ = ["KTree", "KMarkers", "KSettings", "KFrames", "KOut", "KTrace", "KWork", "KSplit",
           "empty_trace"]

#: jparent (nj,) int, Rp (nj, 3, 3), tp (nj, 3), ax (nj, 3) unit axes, r0 int (6 with a free
#: root, else 0), vparent (nv,) int variable tree, lo / hi (nv,) variable bounds.
KTree = namedtuple("KTree", "jparent Rp tp ax r0 vparent lo hi")
#: mjoint (M,) int joint carrying each marker (-1: root), moff (M, 3) offset in it [m],
#: chain (M, depth) int variables moving each marker (deepest first), chain_len (M,) int.
KMarkers = namedtuple("KMarkers", "mjoint moff chain chain_len")
#: max_iter int, tol_step [rad or m], tol_cost (relative), damping (initial lambda),
#: restarts int, max_rms / max_marker [m] acceptance of a converged frame.
KSettings = namedtuple("KSettings", "max_iter tol_step tol_cost damping restarts max_rms max_marker")
#: meas (T, M, 3) [m] (zeros where missing), w (T, M) weights (0: missing), valid (T, M)
#: bool marker measured, partial (T,) bool some marker of the set missing.
KFrames = namedtuple("KFrames", "meas w valid partial")
#: Q (T, nj) joint angles, C (T, 3, 4) root correction [R | t], resid (T, M) [m],
#: iters (T,) int, conv (T,) bool, det (T, nv) bool variable determined.
KOut = namedtuple("KOut", "Q C resid iters conv det")
#: cost (K,), q (K, nj), acc (K,) int8: trial costs, trial angles, accepted (entry 0: start).
KTrace = namedtuple("KTrace", "cost q acc")
#: Scratch: joint frames Rw (nj+1, 3, 3) / ow (nj+1, 3) (slot nj = root C), world axes aw
#: (nj, 3), markers Y (M, 3), chain columns Jc (depth, 3), normal equations H (nv, nv) / g,
#: factor A, rhs, tmp, act, delta (nv,), trial pose qt (nj,), Rt, tt, exp scratch S (2, 3, 3),
#: undetermined-variable flags fixed / fixed2 (nv,), the frame's pose q (nj,), Rc, tc and the
#: best attempt qbest, Rbest, tbest.
KWork = namedtuple("KWork", "Rw ow aw Y Jc H g A rhs tmp act delta qt Rt tt S fixed fixed2 "
                            "q Rc tc qbest Rbest tbest")

#: ``on`` bool (use the split solve: per chain with a fixed root, the arrowhead with a free
#: root), chain ``c`` = joints
#: ``cj[c] .. cj[c+1] - 1`` (cj (C+1,) int) carrying the markers
#: ``cmidx[cm[c] : cm[c+1]]`` (cm (C+1,) int, cmidx int), ``depth`` the most joints of a
#: chain.
KSplit = namedtuple("KSplit", "on cj cm cmidx depth")


def empty_trace(nj: int) -> KTrace:
    """A :class:`KTrace` that records nothing."""
    return KTrace(np.zeros(0), np.zeros((0, nj)), np.zeros(0, np.int8))
