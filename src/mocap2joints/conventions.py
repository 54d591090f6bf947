"""Project-wide conventions: DoF order, units and the palm frame.

Canonical DoF order
-------------------
Every table, matrix and array in mocap2joints orders the 15 hand DoFs as::

    TR TA TM TI IA IM IP MM MP RA RM RP LA LM LP

(thumb rotation, abduction, metacarpal flexion, interphalangeal flexion; index
abduction, MCP, PIP; middle MCP, PIP; ring abduction, MCP, PIP; little abduction,
MCP, PIP).  The paper's tables list the thumb as ``TA TR``; we keep ``TR TA`` (the
order of the kinematic chain) and reorder only when reproducing a paper table.

Units
-----
Inside the code: lengths in metres [m], angles in radians [rad], time in seconds
[s].  User-facing tables write angles in degrees and say so in their metadata;
marker residuals are reported in millimetres [mm].

Palm frame ``S_H``
------------------
The root link of the hand model.  For the bundled right-hand model: origin at the
wrist joint centre, ``+x`` distal (towards the middle-finger MCP), ``+y`` radial
(towards the thumb), ``+z`` dorsal (out of the back of the hand).  Flexion is a
positive rotation about the local ``+y`` axis (the finger tip moves palmar, -z);
abduction is positive away from the middle finger.  Transforms are named
``T_<to>_<from>``: ``T_H_MC`` maps capture-system (``S_MC``) coordinates to the
palm frame (``p_H = T_H_MC @ p_MC``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "DofConvention",
    "CANONICAL_HAND",
    "default_dofs",
    "dofs_of_columns",
    "DOF_NAMES",
    "FINGERS",
    "FINGER_DOFS",
    "FLEXION_DOFS",
    "DEFAULT_GLOVE_DOFS",
    "deg",
    "rad",
    "LENGTH_UNITS",
    "length_scale",
]

DOF_NAMES: tuple[str, ...] = (
    "TR", "TA", "TM", "TI",
    "IA", "IM", "IP",
    "MM", "MP",
    "RA", "RM", "RP",
    "LA", "LM", "LP",
)  # fmt: skip

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")

FINGER_DOFS: dict[str, tuple[str, ...]] = {
    "thumb": ("TR", "TA", "TM", "TI"),
    "index": ("IA", "IM", "IP"),
    "middle": ("MM", "MP"),
    "ring": ("RA", "RM", "RP"),
    "little": ("LA", "LM", "LP"),
}

#: Flexion DoFs of the canonical hand (a reference pose keeps them near zero).
FLEXION_DOFS: tuple[str, ...] = ("TM", "TI", "IM", "IP", "MM", "MP", "RM", "RP", "LM", "LP")


@dataclass(frozen=True)
class DofConvention:
    """How a hand model names and groups its DoFs (attached to every model).

    Attributes
    ----------
    names : tuple of str
        DoF names in the model's order (columns of every angle array of the model).
    fingers : dict of str to tuple of str
        Finger (chain) -> its DoFs; empty when the DoFs are not the canonical hand's.
    flexion : tuple of str
        Flexion DoFs; empty when not known from the names.
    canonical : bool
        The DoFs are exactly the canonical 15 (``names == DOF_NAMES``).
    """

    names: tuple[str, ...]
    fingers: dict[str, tuple[str, ...]] = field(default_factory=dict)
    flexion: tuple[str, ...] = ()
    canonical: bool = False

    @classmethod
    def for_joints(cls, joints: Iterable[str]) -> DofConvention:
        """The convention of a model with these actuated joints (URDF file order).

        Joints that are exactly ``TR ... LP`` (in any file order) are the canonical
        hand, in canonical order; any other set keeps its file order.
        """
        names = tuple(joints)
        if set(names) == set(DOF_NAMES) and len(names) == len(DOF_NAMES):
            return CANONICAL_HAND
        return cls(names)

    def finger_of(self, dof: str) -> str | None:
        """The finger of ``dof`` (None when the convention has no fingers)."""
        return next((f for f, ds in self.fingers.items() if dof in ds), None)


#: The paper's simulated glove H_s measures the metacarpal flexions.
DEFAULT_GLOVE_DOFS: tuple[str, ...] = ("TM", "IM", "MM", "RM", "LM")

#: Length units accepted in files and on the command line -> metres per unit.
LENGTH_UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 1e-2,
    "mm": 1e-3,
    "um": 1e-6,
    "in": 0.0254,
}


def deg(x):
    """Radians -> degrees (array-friendly)."""
    return np.rad2deg(x)


def rad(x):
    """Degrees -> radians (array-friendly)."""
    return np.deg2rad(x)


def length_scale(unit: str) -> float:
    """Metres per ``unit``.

    Raises
    ------
    KeyError
        For an unknown unit; callers turn this into a :class:`~mocap2joints.errors.UnitsError`
        that names the file.
    """
    key = unit.strip().lower()
    aliases = {"meter": "m", "meters": "m", "metre": "m", "metres": "m",
               "millimeter": "mm", "millimeters": "mm", "millimetre": "mm",
               "millimetres": "mm", "centimeter": "cm", "centimeters": "cm",
               "centimetre": "cm", "centimetres": "cm", "µm": "um", "inch": "in",
               "inches": "in"}  # fmt: skip
    key = aliases.get(key, key)
    return LENGTH_UNITS[key]


#: The canonical 15-DoF hand (the bundled model's convention).
CANONICAL_HAND = DofConvention(DOF_NAMES, dict(FINGER_DOFS), FLEXION_DOFS, True)


def default_dofs(dofs: Sequence[str] | None = None, /) -> tuple[str, ...]:
    """DoF names given by the caller, else the canonical hand's (the documented default).

    Functions whose data carries no DoF names (a bare array) take
    ``dofs: Sequence[str] | None = None`` and resolve it here: ``None`` means the
    canonical 15-DoF hand :data:`CANONICAL_HAND`.  Pass a model's
    ``convention.names`` (or a prior's ``dofs``) for any other hand.
    """
    return CANONICAL_HAND.names if dofs is None else tuple(dofs)


def dofs_of_columns(columns: Iterable[str], /) -> tuple[str, ...]:
    """DoF names of a table from its DoF columns (a file header).

    Canonical names, all or some, give the canonical order (all 15: a missing one is
    then the caller's error to report); any other names are a custom model's
    joints, kept in file order.
    """
    cols = tuple(columns)
    canonical = CANONICAL_HAND.names
    return canonical if set(cols) <= set(canonical) else cols
