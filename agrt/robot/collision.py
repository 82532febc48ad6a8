"""Collision checks between the arms of a rig, their own links and static boxes (python-fcl).

Shapes: every arm's URDF collision primitives (box, sphere, cylinder, capsule - a capsule is
centred on its origin with its axis along z), static boxes in world, and at most one attached
box per arm. Each shape is inflated by ``padding_m`` (radius / half-size), so two shapes need
``2 * padding_m`` of clearance. Self-collision pairs use ``self_padding_m`` instead (default
0): the [MEAS] link envelopes already enclose the meshes, and wrist links sit closer than
2 cm to each other in most configurations, so a 1 cm padding would make every pose collide.

Checked pairs (fixed at construction and on attach/detach):
- arm vs other arm: every shape pair;
- arm vs static: every pair except the links in ``ignore_static[role]`` (a base on its table);
- self: shapes on non-adjacent rigid bodies (neither the same body nor parent/child across
  one joint), minus the robot config's ``collision.ignore_pairs``;
- attached object: static, other arms, and its own arm except the attachment body and its
  ``_ATTACH_SKIP_BODIES`` nearest ancestor bodies (the wrist that holds it).

Broad phase: world AABBs of all shapes at once in numpy, compared over the fixed pair list
(for a few dozen shapes this vectorised sweep costs less from Python than fcl managers, whose
per-object transform updates dominate). Only AABB-overlapping pairs reach fcl's narrow phase,
and only their fcl objects get new transforms. Not thread-safe (shared buffers, placo state).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import fcl
import numpy as np

from agrt.errors import CollisionError, GeometryError, KinematicsError
from agrt.geometry import inv_T
from agrt.robot.kinematics import ArmKinematics
from agrt.robot.urdf import UrdfShape

_ATTACH_SKIP_BODIES = 2


@dataclass(frozen=True, slots=True)
class Contact:
    """A colliding pair: names "role/link", "role/object" or "static/name"; depth in m (>= 0)."""

    a: str
    b: str
    depth_or_distance: float


@dataclass(slots=True)
class _Shape:
    name: str
    obj: fcl.CollisionObject
    h_local: np.ndarray  # (3,) half extents of the padded shape's AABB in its own frame
    obj_self: fcl.CollisionObject | None = None  # arm links: inflated by self_padding_m
    role: str | None = None  # None: static
    link: str = ""
    body: str = ""
    link_index: int = -1  # row in the arm's link_poses
    T_link_shape: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_world_fixed: np.ndarray | None = None  # static shapes
    attached: bool = False
    skip_bodies: frozenset = frozenset()


def _geometry(kind: str, size_m, radius_m: float, length_m: float, pad: float):
    """(fcl geometry, local half extents (3,)) of a primitive inflated by ``pad`` m."""
    r = radius_m + pad
    if kind == "box":
        full = np.asarray(size_m, dtype=float) + 2 * pad
        return fcl.Box(*full), full / 2
    if kind == "sphere":
        return fcl.Sphere(r), np.full(3, r)
    if kind == "cylinder":
        return fcl.Cylinder(r, length_m + 2 * pad), np.array([r, r, length_m / 2 + pad])
    if kind == "capsule":
        return fcl.Capsule(r, length_m), np.array([r, r, length_m / 2 + r])
    raise CollisionError(f"unknown shape kind '{kind}'")


def _box_args(what: str, T, size_xyz_m) -> tuple[np.ndarray, np.ndarray]:
    T = np.asarray(T, dtype=float)
    size = np.asarray(size_xyz_m, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise GeometryError(f"{what}: the pose must be a finite 4x4 transform")
    if size.shape != (3,) or not np.all(size > 0):
        raise GeometryError(f"{what}: size_xyz_m must be 3 values > 0 m, got {size}")
    return T, size


class CollisionScene:
    """Arms {role: ArmKinematics} and static boxes [(name, T_world_box (4, 4), size_xyz_m)].

    ``padding_m`` None: the largest ``collision.padding_m`` of the arms' configs.
    ``self_padding_m`` (<= padding_m): inflation for pairs within one arm.
    """

    def __init__(self, arms: dict[str, ArmKinematics], static_boxes=(),
                 padding_m: float | None = None, ignore_static: dict[str, list[str]] | None = None,
                 self_collision: bool = True, self_padding_m: float = 0.0):
        if not arms:
            raise CollisionError("CollisionScene needs at least one arm")
        pad = padding_m
        if pad is None:
            pad = max(a.config.collision.padding_m for a in arms.values())
        if not 0.0 <= pad <= 0.1 or not 0.0 <= self_padding_m <= pad:
            raise CollisionError(f"padding_m = {pad} m must lie in [0, 0.1] and self_padding_m "
                                 f"= {self_padding_m} m in [0, padding_m]")
        self.padding_m, self.self_padding_m = float(pad), float(self_padding_m)
        self.arms = dict(arms)
        self.roles = list(arms)
        self.self_collision = self_collision
        self._ignore_static = self._check_ignore_static(ignore_static or {})
        self._req = fcl.CollisionRequest(num_max_contacts=1, enable_contact=True)
        self._dreq = fcl.DistanceRequest(enable_signed_distance=True)
        self._res = fcl.CollisionResult()  # reused until a collision fills it
        self._shapes: list[_Shape] = []
        for role, arm in self.arms.items():
            for li, link in enumerate(arm.collision_links):
                for s in arm.urdf.links[link].collisions:
                    self._shapes.append(self._arm_shape(role, arm, li, link, s))
        for name, T, size in static_boxes:
            self._add_static_box(name, T, size)
        self._rebuild()

    # ----------------------------------------------------------------- construction
    def _check_ignore_static(self, ignore: dict[str, list[str]]) -> dict[str, set[str]]:
        for role, links in ignore.items():
            known = self._arm(role).collision_links
            bad = [ln for ln in links if ln not in known]
            if bad:
                raise CollisionError(
                    f"ignore_static['{role}']: {bad} carry no collision shape; allowed: {known}")
        return {role: set(links) for role, links in ignore.items()}

    def _arm_shape(self, role: str, arm: ArmKinematics, li: int, link: str, s: UrdfShape):
        geom, h = _geometry(s.kind, s.size_m, s.radius_m, s.length_m, self.padding_m)
        geom_self, _ = _geometry(s.kind, s.size_m, s.radius_m, s.length_m, self.self_padding_m)
        return _Shape(f"{role}/{link}", fcl.CollisionObject(geom), h,
                      fcl.CollisionObject(geom_self), role, link, arm.urdf.body_of(link), li,
                      s.T_link_shape)

    def _add_static_box(self, name: str, T_world_box, size_xyz_m) -> None:
        T, size = _box_args(f"static box '{name}'", T_world_box, size_xyz_m)
        geom, h = _geometry("box", size, 0.0, 0.0, self.padding_m)
        obj = fcl.CollisionObject(geom)
        obj.setRotation(T[:3, :3])
        obj.setTranslation(T[:3, 3])
        self._shapes.append(_Shape(f"static/{name}", obj, h, link=name, T_world_fixed=T.copy()))

    def _rebuild(self) -> None:
        """Pair list, pose buffers and per-arm rows after the shape list changed.

        Shape order: arm links (contiguous per arm), static boxes, attached objects.
        """
        self._shapes.sort(key=lambda s: (s.attached, s.role is None))  # stable
        shapes = self._shapes
        n = len(shapes)
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)
                 if self._checked(shapes[i], shapes[j])]
        self._pairs = [(i, j, self._is_self_pair(shapes[i], shapes[j])) for i, j in pairs]
        # Pair incidence (P, S): row p is +1 at i and -1 at j, so M @ c = c_i - c_j.
        self._M = np.zeros((len(pairs), n))
        for p, (i, j) in enumerate(pairs):
            self._M[p, i], self._M[p, j] = 1.0, -1.0
        self._M_abs = np.abs(self._M)
        self._Ts = np.tile(np.eye(4), (n, 1, 1))  # (S, 4, 4) T_world_shape
        for k, s in enumerate(shapes):
            if s.T_world_fixed is not None:
                self._Ts[k] = s.T_world_fixed
        self._R_views = [self._Ts[k, :3, :3] for k in range(n)]
        self._t_views = [self._Ts[k, :3, 3] for k in range(n)]
        self._h_local = np.array([s.h_local for s in shapes]).reshape(n, 3, 1)
        self._absR = np.empty((n, 3, 3))
        self._h_world = np.empty((n, 3, 1))
        self._round = 1
        self._stamp = [0] * n  # round in which the shape's fcl pose was last set
        self._stamp_self = [0] * n
        self._rows = {role: self._arm_rows(role) for role in self.arms}
        self._q_last: dict[str, tuple] = {}  # role -> (arm base version, q) of the poses in its rows
        self._last_check: tuple[bool, list] | None = None  # (stop_at_first, contacts) at those q

    def _arm_rows(self, role: str) -> tuple:
        """(slice of the arm's link shapes, link index per shape or None when 1:1, T_link_shape
        (n, 4, 4), link pose buffer (L, 4, 4), [(attached row, link index, T_link_obj)])."""
        shapes = self._shapes
        rows = [k for k, s in enumerate(shapes) if s.role == role and not s.attached]
        link_idx = np.array([shapes[k].link_index for k in rows], dtype=np.intp)
        n_links = len(self.arms[role].collision_links)
        one_to_one = np.array_equal(link_idx, np.arange(n_links))
        attached = [(k, s.link_index, s.T_link_shape) for k, s in enumerate(shapes)
                    if s.role == role and s.attached]
        T_link_shape = np.array([shapes[k].T_link_shape for k in rows]).reshape(-1, 4, 4)
        sl = slice(rows[0], rows[-1] + 1) if rows else slice(0, 0)
        buf = np.empty((n_links, 4, 4))
        return sl, None if one_to_one else link_idx, T_link_shape, buf, attached

    def _checked(self, a: _Shape, b: _Shape) -> bool:
        if a.role is None or b.role is None:
            arm_shape = b if a.role is None else a
            if arm_shape.role is None:
                return False  # static vs static
            return arm_shape.link not in self._ignore_static.get(arm_shape.role, ())
        if a.role != b.role:
            return True
        if a.attached or b.attached:
            obj, other = (a, b) if a.attached else (b, a)
            return other.body not in obj.skip_bodies
        return self.self_collision and self._self_pair_checked(a, b)

    @staticmethod
    def _is_self_pair(a: _Shape, b: _Shape) -> bool:
        """True for two links of one arm (checked with their ``obj_self``)."""
        return a.role is not None and a.role == b.role and not (a.attached or b.attached)

    def _self_pair_checked(self, a: _Shape, b: _Shape) -> bool:
        arm = self.arms[a.role]
        parent = arm.urdf.parent_body
        if a.body == b.body or parent(a.body) == b.body or parent(b.body) == a.body:
            return False
        return frozenset((a.link, b.link)) not in arm.ignore_pairs

    # ----------------------------------------------------------------- attached objects
    def attach(self, role: str, link: str, size_xyz_m, T_link_obj: np.ndarray) -> None:
        """Carry a box ``size_xyz_m`` (m) at ``T_link_obj`` (4, 4) on ``link`` of arm ``role``;
        replaces the object that arm already carries."""
        arm = self._arm(role)
        urdf = arm.urdf
        if link not in urdf.links:
            raise CollisionError(f"attach: arm '{role}' has no link '{link}'")
        T_link_obj, size = _box_args(f"attach to '{role}/{link}'", T_link_obj, size_xyz_m)
        body = urdf.body_of(link)
        anchors = [cl for cl in arm.collision_links if urdf.body_of(cl) == body]
        if not anchors:
            raise CollisionError(f"attach: link '{link}' of arm '{role}' is on a body without "
                                 "collision links")
        T_anchor_link = inv_T(urdf.T_ancestor_link(body, anchors[0])) @ urdf.T_ancestor_link(
            body, link)
        skip, b = {body}, body
        for _ in range(_ATTACH_SKIP_BODIES):
            b = urdf.parent_body(b)
            if b is None:
                break
            skip.add(b)
        geom, h = _geometry("box", size, 0.0, 0.0, self.padding_m)
        self._shapes = [s for s in self._shapes if not (s.attached and s.role == role)]
        self._shapes.append(_Shape(
            f"{role}/object", fcl.CollisionObject(geom), h, None, role, anchors[0], body,
            arm.collision_links.index(anchors[0]), T_anchor_link @ T_link_obj,
            attached=True, skip_bodies=frozenset(skip)))
        self._rebuild()

    def detach(self, role: str) -> None:
        """Drop the object carried by arm ``role`` (no-op when it carries none)."""
        self._arm(role)
        self._shapes = [s for s in self._shapes if not (s.attached and s.role == role)]
        self._rebuild()

    def _arm(self, role: str) -> ArmKinematics:
        if role not in self.arms:
            raise CollisionError(f"unknown arm role '{role}'; arms: {self.roles}")
        return self.arms[role]

    # ----------------------------------------------------------------- queries
    def _update(self, q_by_role: dict[str, np.ndarray]) -> bool:
        """World poses (numpy) and AABBs of all arm shapes; their fcl objects go stale. An arm
        at the q of the last call keeps its poses (a holding arm costs no FK): False when no
        arm moved since then."""
        Ts, changed = self._Ts, False
        for role, (sl, link_idx, T_link_shape, buf, attached) in self._rows.items():
            q = q_by_role.get(role)
            if q is None:
                raise KinematicsError(f"collision check: no joint configuration for arm "
                                      f"'{role}'; arms: {self.roles}")
            arm, last = self.arms[role], self._q_last.get(role)
            if last is not None and last[0] == arm.base_version and np.array_equal(last[1], q):
                continue
            links = arm.link_poses(q, out=buf)  # (L, 4, 4)
            self._q_last[role] = (arm.base_version, np.array(q, dtype=float))
            np.matmul(links if link_idx is None else links[link_idx], T_link_shape, out=Ts[sl])
            for k, li, T_link_obj in attached:
                np.matmul(links[li], T_link_obj, out=Ts[k])
            changed = True
        if not changed:
            return False
        self._round += 1
        self._last_check = None
        np.abs(Ts[:, :3, :3], out=self._absR)
        np.matmul(self._absR, self._h_local, out=self._h_world)
        return True

    def _pair_gaps(self) -> np.ndarray:
        """(P,) AABB separation of every checked pair (<= 0: the boxes overlap), a lower bound
        on the shapes' distance."""
        d = np.abs(self._M @ self._Ts[:, :3, 3])  # (P, 3) |c_i - c_j|
        d -= self._M_abs @ self._h_world[:, :, 0]  # minus (h_i + h_j)
        return d.max(axis=1)

    def _obj(self, k: int, self_pair: bool) -> fcl.CollisionObject:
        """Shape k's fcl object (self-collision variant if ``self_pair``), posed this round."""
        stamp = self._stamp_self if self_pair else self._stamp
        s = self._shapes[k]
        obj = s.obj_self if self_pair else s.obj
        if stamp[k] != self._round and s.role is not None:  # static poses are set once
            obj.setRotation(self._R_views[k])
            obj.setTranslation(self._t_views[k])
            stamp[k] = self._round
        return obj

    def check(self, q_by_role: dict[str, np.ndarray], stop_at_first: bool = False) -> list[Contact]:
        """Colliding pairs at ``q_by_role`` ({role: q_rad (dof,)}; every arm needs one)."""
        if not self._update(q_by_role) and self._last_check is not None and self._last_check[0] == stop_at_first:
            return list(self._last_check[1])  # the scene is static: same q, same contacts
        found: dict[tuple[str, str], float] = {}  # one entry per named pair, the deepest
        res = self._res
        for k in np.flatnonzero(self._pair_gaps() <= 0.0).tolist():
            i, j, sp = self._pairs[k]
            if fcl.collide(self._obj(i, sp), self._obj(j, sp), self._req, res):
                key = (self._shapes[i].name, self._shapes[j].name)
                found[key] = max(found.get(key, 0.0), float(res.contacts[0].penetration_depth))
                self._res = res = fcl.CollisionResult()
                if stop_at_first:
                    break
        contacts = [Contact(a, b, d) for (a, b), d in found.items()]
        self._last_check = (stop_at_first, contacts)
        return list(contacts)

    def is_free(self, q_by_role: dict[str, np.ndarray]) -> bool:
        return not self.check(q_by_role, stop_at_first=True)

    def min_distance(self, q_by_role: dict[str, np.ndarray]) -> float:
        """Smallest signed distance (m, < 0 penetrating) over the checked pairs, between the
        padded shapes (self pairs: ``self_padding_m``).

        Exact fcl distances in order of the AABB gap, stopping once the gap exceeds the best
        distance so far. Much slower than :meth:`check`; not for the hot path.
        """
        self._update(q_by_role)
        gaps = self._pair_gaps()
        best = np.inf
        for k in np.argsort(gaps):
            if gaps[k] >= best:
                break
            i, j, sp = self._pairs[k]
            d = fcl.distance(self._obj(i, sp), self._obj(j, sp), self._dreq, fcl.DistanceResult())
            best = min(best, float(d))
        return float(best)

    @property
    def pair_names(self) -> list[tuple[str, str]]:
        """Every checked pair, by shape name."""
        return [(self._shapes[i].name, self._shapes[j].name) for i, j, _ in self._pairs]
