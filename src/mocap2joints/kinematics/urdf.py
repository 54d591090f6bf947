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
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from mocap2joints.errors import ModelError

if TYPE_CHECKING:  # yourdfpy (and trimesh under it) load only to build or write a URDF
    import yourdfpy

__all__ = ["parse_urdf", "write_urdf", "robot_to_urdf", "with_joint_translations", "stable",
           "UrdfOutline", "urdf_outline"]


class UrdfOutline(NamedTuple):
    """Names of a URDF's links and joints (file order): what model loading needs.

    Attributes
    ----------
    links : tuple of str
    joints : tuple of (name, type, parent link, child link)
    """

    links: tuple[str, ...]
    joints: tuple[tuple[str, str, str, str], ...]


def urdf_outline(text: str, *, source: str = "<urdf>") -> UrdfOutline:
    """Links and joints of URDF XML text, read with lxml (no yourdfpy import: fast).

    Raises
    ------
    ModelError
        Not XML with a ``<robot>`` root, or a joint without a name, type, parent or child.
    """
    from lxml import etree

    try:
        root = etree.fromstring(text.encode())
    except etree.XMLSyntaxError as exc:
        raise ModelError(f"{source}: not valid URDF XML: {exc}") from None
    if root.tag != "robot":
        raise ModelError(f"{source}: a URDF's root element is <robot>, got <{root.tag}>")
    links = tuple(str(lk.get("name")) for lk in root.findall("link"))
    joints = []
    for j in root.findall("joint"):
        parent, child = j.find("parent"), j.find("child")
        name, kind = j.get("name"), j.get("type")
        if name is None or kind is None or parent is None or child is None:
            raise ModelError(f"{source}: joint {name or '(unnamed)'} needs a name, a type, "
                             "a <parent link=...> and a <child link=...>")
        joints.append((str(name), str(kind), str(parent.get("link")), str(child.get("link"))))
    return UrdfOutline(links, tuple(joints))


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
    import yourdfpy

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
    import yourdfpy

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
