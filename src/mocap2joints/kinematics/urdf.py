"""URDF text: the package's one reader and writer of URDF XML (through yourdfpy).

Model loading (:class:`~mocap2joints.kinematics.model.HandModel`), the hand-parameter
generator (:func:`~mocap2joints.kinematics.handparams.hand_params_to_urdf`) and the
calibrated subject URDF (:meth:`~mocap2joints.kinematics.parametric.ParametricView.urdf_text`)
all go through this module, so every URDF the package writes is serialised the same
way (lxml, pretty-printed, XML declaration, trailing newline) and every number it
writes is rounded by :func:`stable`.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
import yourdfpy

from mocap2joints.errors import ModelError

__all__ = ["parse_urdf", "write_urdf", "robot_to_urdf", "with_joint_translations", "stable"]


def stable(x):
    """``x`` rounded to 12 decimals, negative zeros cleared (text stable across platforms)."""
    return np.round(x, 12) + 0.0


def parse_urdf(text: str, *, source: str = "<urdf>") -> yourdfpy.URDF:
    """Parse URDF XML text (no meshes, no scene graph).

    Raises
    ------
    ModelError
        The text is not a URDF yourdfpy can read (naming ``source``).
    """
    buf = io.BytesIO(text.encode())
    buf.name = "<string>"  # type: ignore[attr-defined]
    try:
        return yourdfpy.URDF.load(buf, build_scene_graph=False, load_meshes=False)
    except Exception as exc:  # yourdfpy raises assorted exception types
        raise ModelError(f"{source}: yourdfpy cannot parse the URDF: {exc}") from None


def write_urdf(urdf: yourdfpy.URDF) -> str:
    """URDF XML text of a parsed or built robot (ends with a newline)."""
    # yourdfpy builds the XML tree; lxml serialises it (write_xml_string drops kwargs).
    from lxml import etree

    text = etree.tostring(urdf.write_xml(), pretty_print=True, xml_declaration=True,
                          encoding="utf-8").decode()
    return text if text.endswith("\n") else text + "\n"


def robot_to_urdf(name: str, links: Sequence[yourdfpy.Link],
                  joints: Sequence[yourdfpy.Joint]) -> str:
    """URDF XML text of a robot given as yourdfpy links and joints."""
    robot = yourdfpy.Robot(name=name, links=list(links), joints=list(joints))
    return write_urdf(yourdfpy.URDF(robot=robot, build_scene_graph=False, load_meshes=False))


def with_joint_translations(text: str, translations: Mapping[str, np.ndarray], *,
                            source: str = "<urdf>") -> str:
    """The URDF ``text`` with new origin translations [m] for some joints.

    Parameters
    ----------
    text : str
        URDF XML.
    translations : mapping of str to array (3,)
        Joint name -> origin translation in the parent link frame [m] (rounded by
        :func:`stable`); the origin rotations and every other joint are kept.
    source : str
        Where the text came from (for messages).
    """
    robot = parse_urdf(text, source=source)
    for j in robot.robot.joints:
        if j.name in translations:
            origin = np.eye(4) if j.origin is None else np.array(j.origin, float)
            origin[:3, 3] = stable(np.asarray(translations[j.name], float))
            j.origin = origin
    return write_urdf(robot)
