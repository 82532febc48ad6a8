"""Minimal URDF reader for agrt's own robot descriptions.

agrt's URDFs carry kinematics, limits and *primitive* collision shapes only. Besides the URDF
primitives (box, sphere, cylinder) a collision may use ``<capsule radius=".." length=".."/>``
(not in the URDF spec): the capsule axis is z of the collision origin frame, ``length`` is the
distance between the two sphere centres. urdfdom (placo) cannot parse that, so the kinematics
loader feeds placo :func:`strip_collisions` output.

Frames: a joint origin is ``T_parent_child`` at q = 0; a collision origin is ``T_link_shape``.
Every problem raises RobotModelError naming the file, the element and the attribute.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agrt.errors import RobotModelError
from agrt.geometry import xyz_rpy_to_T

SHAPE_KINDS = ("box", "sphere", "cylinder", "capsule")
MOVABLE_TYPES = ("revolute", "prismatic")
JOINT_TYPES = MOVABLE_TYPES + ("fixed",)


@dataclass(frozen=True)
class UrdfShape:
    """One collision primitive. Unused dimensions are 0.

    box: ``size_m`` (x, y, z); sphere: ``radius_m``; cylinder/capsule: ``radius_m`` and
    ``length_m`` along z of ``T_link_shape`` (capsule: between the sphere centres).
    """

    kind: str
    T_link_shape: np.ndarray  # (4, 4)
    size_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 0.0
    length_m: float = 0.0


@dataclass(frozen=True)
class UrdfLink:
    name: str
    collisions: tuple[UrdfShape, ...]


@dataclass(frozen=True)
class UrdfJoint:
    """A joint; limits are None for fixed joints. Units: rad, rad/s (m, m/s if prismatic)."""

    name: str
    type: str
    parent: str
    child: str
    T_parent_child: np.ndarray  # (4, 4), at q = 0
    axis: np.ndarray  # (3,) unit vector in the child frame
    lower: float | None = None
    upper: float | None = None
    velocity: float | None = None
    effort: float | None = None

    @property
    def movable(self) -> bool:
        return self.type in MOVABLE_TYPES


@dataclass(frozen=True)
class UrdfModel:
    """A parsed URDF: a tree of links rooted at ``root``; dicts keep document order."""

    name: str
    source: str
    root: str
    links: dict[str, UrdfLink]
    joints: dict[str, UrdfJoint]

    def parent_joint(self, link: str) -> UrdfJoint | None:
        for j in self.joints.values():
            if j.child == link:
                return j
        return None

    def body_of(self, link: str) -> str:
        """The rigid body of ``link``: its nearest ancestor (or itself) below a movable joint,
        or the root. Links of one body never move relative to each other."""
        j = self.parent_joint(link)
        while j is not None and not j.movable:
            link = j.parent
            j = self.parent_joint(link)
        return link

    def parent_body(self, body: str) -> str | None:
        j = self.parent_joint(body)
        return None if j is None else self.body_of(j.parent)

    def T_ancestor_link(self, ancestor: str, link: str) -> np.ndarray:
        """Fixed transform (4, 4) from ``ancestor`` to ``link`` through fixed joints only."""
        T = np.eye(4)
        cur = link
        while cur != ancestor:
            j = self.parent_joint(cur)
            if j is None or j.movable:
                raise RobotModelError(
                    f"{self.source}: link '{link}' is not rigidly attached to '{ancestor}'"
                )
            T = j.T_parent_child @ T
            cur = j.parent
        return T


def _fail(source: str, where: str, msg: str) -> RobotModelError:
    return RobotModelError(f"{source}: {where}: {msg}")


def _floats(el: ET.Element, attr: str, n: int, source: str, where: str, default=None):
    raw = el.get(attr)
    if raw is None:
        if default is not None:
            return default
        raise _fail(source, where, f"<{el.tag}> is missing attribute '{attr}'")
    try:
        vals = tuple(float(x) for x in raw.split())
    except ValueError:
        raise _fail(source, where, f"<{el.tag} {attr}='{raw}'> is not numeric") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise _fail(source, where, f"<{el.tag} {attr}='{raw}'> needs {n} finite number(s)")
    return vals


def _origin(parent: ET.Element, source: str, where: str) -> np.ndarray:
    el = parent.find("origin")
    if el is None:
        return np.eye(4)
    xyz = _floats(el, "xyz", 3, source, where, default=(0.0, 0.0, 0.0))
    rpy = _floats(el, "rpy", 3, source, where, default=(0.0, 0.0, 0.0))
    return xyz_rpy_to_T(xyz, rpy)


def _positive(vals: tuple[float, ...], source: str, where: str, what: str) -> None:
    if min(vals) <= 0:
        raise _fail(source, where, f"{what} must be > 0, got {vals}")


def _shape(col: ET.Element, source: str, where: str) -> UrdfShape:
    geom = col.find("geometry")
    if geom is None or len(geom) != 1:
        raise _fail(source, where, "<collision> needs a <geometry> with exactly one shape")
    g = geom[0]
    T = _origin(col, source, where)
    if g.tag == "box":
        size = _floats(g, "size", 3, source, where)
        _positive(size, source, where, "box size")
        return UrdfShape("box", T, size_m=size)
    if g.tag == "sphere":
        (r,) = _floats(g, "radius", 1, source, where)
        _positive((r,), source, where, "sphere radius")
        return UrdfShape("sphere", T, radius_m=r)
    if g.tag in ("cylinder", "capsule"):
        (r,) = _floats(g, "radius", 1, source, where)
        (length,) = _floats(g, "length", 1, source, where)
        _positive((r,), source, where, f"{g.tag} radius")
        if length < 0 or (g.tag == "cylinder" and length == 0):
            raise _fail(source, where, f"{g.tag} length must be > 0, got {length}")
        return UrdfShape(g.tag, T, radius_m=r, length_m=length)
    raise _fail(
        source, where, f"unknown collision geometry <{g.tag}>; allowed: {', '.join(SHAPE_KINDS)}"
    )


def _link(el: ET.Element, source: str) -> UrdfLink:
    name = el.get("name")
    if not name:
        raise _fail(source, "<link>", "missing attribute 'name'")
    where = f"link '{name}'"
    shapes = tuple(_shape(c, source, where) for c in el.findall("collision"))
    return UrdfLink(name, shapes)


def _limit(el: ET.Element, source: str, where: str) -> tuple[float, float, float, float]:
    lim = el.find("limit")
    if lim is None:
        raise _fail(source, where, "movable joint needs <limit lower upper velocity effort>")
    attrs = ("lower", "upper", "velocity", "effort")
    vals = tuple(_floats(lim, a, 1, source, where)[0] for a in attrs)
    lo, hi, vel, _ = vals
    if not lo < hi or vel <= 0:
        raise _fail(source, where, f"<limit> needs lower < upper and velocity > 0, got {vals[:3]}")
    return vals


def _joint(el: ET.Element, source: str) -> UrdfJoint:
    name, jtype = el.get("name"), el.get("type")
    if not name:
        raise _fail(source, "<joint>", "missing attribute 'name'")
    where = f"joint '{name}'"
    if jtype not in JOINT_TYPES:
        raise _fail(
            source, where, f"type '{jtype}' is not supported; allowed: {', '.join(JOINT_TYPES)}"
        )
    links = []
    for tag in ("parent", "child"):
        sub = el.find(tag)
        if sub is None or not sub.get("link"):
            raise _fail(source, where, f"missing <{tag} link='...'>")
        links.append(sub.get("link"))
    axis_el = el.find("axis")
    axis = np.array(
        (1.0, 0.0, 0.0) if axis_el is None else _floats(axis_el, "xyz", 3, source, where)
    )
    n = float(np.linalg.norm(axis))
    if n < 1e-9:
        raise _fail(source, where, "<axis xyz> has zero length")
    limits = _limit(el, source, where) if jtype in MOVABLE_TYPES else (None,) * 4
    return UrdfJoint(name, jtype, links[0], links[1], _origin(el, source, where), axis / n, *limits)


def _root(source: str, links: dict, joints: dict) -> str:
    children = {}
    for j in joints.values():
        for ln in (j.parent, j.child):
            if ln not in links:
                raise _fail(source, f"joint '{j.name}'", f"refers to unknown link '{ln}'")
        if j.child in children:
            raise _fail(source, f"link '{j.child}'", "has two parent joints")
        children[j.child] = j.name
    roots = [ln for ln in links if ln not in children]
    if len(roots) != 1:
        raise _fail(source, "<robot>", f"needs exactly one root link, found {roots}")
    reached, todo = {roots[0]}, [roots[0]]
    while todo:
        parent = todo.pop()
        for j in joints.values():
            if j.parent == parent and j.child not in reached:
                reached.add(j.child)
                todo.append(j.child)
    if len(reached) != len(links):
        raise _fail(source, "<robot>", f"links {sorted(set(links) - reached)} are not connected "
                    f"to the root '{roots[0]}' (a joint cycle?)")
    return roots[0]


def parse_urdf(text: str, source: str = "<string>") -> UrdfModel:
    """Parse URDF XML text into a :class:`UrdfModel`; ``source`` names the file in errors."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise RobotModelError(f"{source}: malformed URDF XML: {e}") from None
    if root.tag != "robot":
        raise _fail(source, "top level", f"expected <robot>, got <{root.tag}>")
    links: dict[str, UrdfLink] = {}
    for el in root.findall("link"):
        link = _link(el, source)
        if link.name in links:
            raise _fail(source, f"link '{link.name}'", "defined twice")
        links[link.name] = link
    joints: dict[str, UrdfJoint] = {}
    for el in root.findall("joint"):
        joint = _joint(el, source)
        if joint.name in joints:
            raise _fail(source, f"joint '{joint.name}'", "defined twice")
        joints[joint.name] = joint
    return UrdfModel(root.get("name", ""), source, _root(source, links, joints), links, joints)


def read_urdf_text(path: str | Path) -> str:
    p = Path(path)
    try:
        return p.read_text()
    except OSError as e:
        raise RobotModelError(f"{p}: cannot read URDF file: {e.strerror}") from None


def load_urdf(path: str | Path) -> UrdfModel:
    return parse_urdf(read_urdf_text(path), source=str(path))


def strip_collisions(urdf_text: str, source: str = "<string>") -> str:
    """The URDF text without <collision> and <visual> elements (and comments): what placo loads."""
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError as e:
        raise RobotModelError(f"{source}: malformed URDF XML: {e}") from None
    for link in root.iter("link"):
        for el in link.findall("collision") + link.findall("visual"):
            link.remove(el)
    return ET.tostring(root, encoding="unicode")
