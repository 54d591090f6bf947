"""URDF text: the package's one reader and writer of URDF XML (through yourdfpy).

Model loading (:class:`~mocap2joints.kinematics.model.HandModel`), the hand-parameter
generator (:func:`~mocap2joints.kinematics.handparams.hand_params_to_urdf`) and the
calibrated subject URDF (:meth:`~mocap2joints.kinematics.parametric.ParametricView.urdf_text`)
all go through this module, so every URDF the package writes is serialised the same
way (lxml, pretty-printed, XML declaration, trailing newline) and every number it
writes is rounded by :func:`stable`.

Before Pinocchio and yourdfpy see a file, :func:`check_urdf_text` checks its structure
in pure Python on the XML (urdfdom crashes or prints to the C-level stderr on some
malformed trees), turning these into one-line
:class:`~mocap2joints.errors.ModelError` messages:

* the text is UTF-8 XML with a ``<robot>`` root and no ``<!DOCTYPE``/``<!ENTITY``
  declarations (no entity is ever expanded);
* every joint names a parent and a child link that exist; no link has two parent
  joints; the joints form a tree (no loop) with exactly one root link;
* at least one joint moves (``revolute`` or ``continuous``; a model whose joints
  are all fixed has nothing to solve for);
* no ``<mimic>`` joints: a mimic joint's angle is a function of another joint's,
  which the IK and the DoF tables do not model, so it is refused rather than
  silently treated as an independent DoF.

:func:`quiet_stderr` captures what C++ libraries print on file descriptor 2 while
parsing, so that the user sees one line.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from mocap2joints.errors import ModelError

if TYPE_CHECKING:  # yourdfpy (and trimesh under it) load only to build or write a URDF
    import yourdfpy

__all__ = ["UrdfOutline", "check_urdf_text", "decode_urdf", "parse_urdf", "quiet_stderr", "robot_to_urdf",
           "stable", "urdf_outline", "with_joint_translations", "write_urdf"]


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
        with quiet_stderr():
            return yourdfpy.URDF.load(buf, build_scene_graph=False, load_meshes=False)
    except Exception as exc:  # yourdfpy raises assorted exception types
        raise ModelError(f"{source}: yourdfpy cannot parse the URDF: "
                         f"{' '.join(str(exc).split())}") from None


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


_MOVING = ("revolute", "continuous", "prismatic", "floating", "planar")


def decode_urdf(raw: bytes, source: str | Path) -> str:
    """The URDF bytes as text (UTF-8); ``ModelError`` naming the first bad byte."""
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{source}: the URDF is not UTF-8 text (byte 0x{raw[exc.start]:02x} at "
                         f"offset {exc.start}); save it as UTF-8") from None


def check_urdf_text(text: str, source: str | Path) -> None:
    """Refuse a URDF whose tree Pinocchio cannot safely build (see the module docstring).

    Raises
    ------
    ModelError
        Naming the joint or link at fault.
    """
    head = text[:4096].upper()
    if "<!DOCTYPE" in head or "<!ENTITY" in text.upper():
        raise ModelError(f"{source}: the URDF declares a DOCTYPE or entities; remove them "
                         "(URDF needs neither)")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f"{source}: not valid XML: {exc}") from None
    if root.tag != "robot":
        raise ModelError(f"{source}: the XML root is <{root.tag}>, not <robot>")
    links = [lk.get("name") for lk in root.findall("link")]
    if None in links:
        raise ModelError(f"{source}: a <link> has no name")
    dup = sorted({str(lk) for lk in links if links.count(lk) > 1})
    if dup:
        raise ModelError(f"{source}: links defined twice: {', '.join(dup)}")
    parent_of: dict[str, str] = {}
    parent_link: dict[str, str] = {}
    moving = []
    for j in root.findall("joint"):
        name = j.get("name") or "(unnamed)"
        p, c = j.find("parent"), j.find("child")
        plink = None if p is None else p.get("link")
        clink = None if c is None else c.get("link")
        if not plink or not clink:
            raise ModelError(f"{source}: joint {name} needs <parent link=...> and "
                             "<child link=...>")
        for lk in (plink, clink):
            if lk not in links:
                raise ModelError(f"{source}: joint {name} names link {lk!r}, which the URDF "
                                 "does not define")
        if clink in parent_of:
            raise ModelError(f"{source}: link {clink!r} is the child of two joints "
                             f"({parent_of[clink]} and {name}); a URDF must be a tree")
        parent_of[clink] = name
        parent_link[clink] = plink
        mimic = j.find("mimic")
        if mimic is not None:
            raise ModelError(f"{source}: joint {name} is a mimic joint (of "
                             f"{mimic.get('joint')!r}); mimic joints are not supported: "
                             "make it an independent revolute joint or remove the <mimic>")
        if j.get("type") in _MOVING:
            moving.append(name)
            _check_axis(j, name, source)
    for start in parent_link:
        seen = [start]
        lk = start
        while lk in parent_link:
            lk = parent_link[lk]
            if lk in seen:
                raise ModelError(f"{source}: the joints form a loop through links "
                                 f"{' -> '.join(seen[seen.index(lk):] + [lk])}; a URDF must be "
                                 "a tree")
            seen.append(lk)
    roots = [lk for lk in links if lk not in parent_link]
    if len(roots) != 1:
        raise ModelError(f"{source}: expected one root link, found {len(roots)} "
                         f"({', '.join(map(str, roots)) or 'none'})")
    if not moving:
        raise ModelError(f"{source}: no joint moves (every joint is fixed); a hand model needs "
                         "revolute joints")


def _check_axis(joint: ET.Element, name: str, source) -> None:
    """A moving joint's ``<axis xyz>`` must be a finite non-zero vector (when parseable)."""
    ax = joint.find("axis")
    if ax is None or ax.get("xyz") is None:
        return
    try:
        v = [float(c) for c in str(ax.get("xyz")).split()]
    except ValueError:
        return  # urdfdom names the bad component
    if len(v) == 3 and not (all(map(math.isfinite, v)) and sum(c * c for c in v) > 1e-18):
        raise ModelError(f"{source}: joint {name} has the axis {ax.get('xyz')!r}; give a finite "
                         "non-zero rotation axis")


@contextlib.contextmanager
def quiet_stderr() -> Iterator[list[str]]:
    """Capture file descriptor 2 (C/C++ prints) into the yielded list (one string)."""
    captured: list[str] = []
    fd = 2  # C and C++ libraries write to file descriptor 2, whatever sys.stderr is
    try:
        saved = os.dup(fd)
    except OSError:
        yield captured
        return
    with tempfile.TemporaryFile() as tmp:
        with contextlib.suppress(AttributeError, OSError, ValueError):
            sys.stderr.flush()
        os.dup2(tmp.fileno(), fd)
        try:
            yield captured
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            captured.append(tmp.read(10_000).decode("utf-8", "replace"))
