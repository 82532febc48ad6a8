"""The simulated tabletop scene and its ray-cast RGB-D renderer (DESIGN §8); no zenoh here.

Primitives are analytic: oriented boxes (table, static obstacles, the task object) and
spheres (the three calibration spheres). ``render`` casts one ray per pixel through the
pixel centre (OpenCV: pixel (u, v) is at (u, v); camera x right, y down, z forward) with
vectorised numpy, restricted to each primitive's projected bounding rectangle. Ray
directions have z = 1 in the camera frame, so the ray parameter at a hit *is* the depth
along the optical axis, the convention of ``RgbdFrame.depth_m``.

Textures are fixed to the surfaces (computed from hit points in each primitive's frame), so
stereo matching sees the same texture from every viewpoint: the table has a checker plus
two scales of blocky value noise, other boxes a fine noise, spheres are plain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrt.config.rig import RigConfig
from agrt.geometry import inv_T

BACKGROUND_RGB = np.array([0.12, 0.12, 0.14])
LIGHT_DIR_WORLD = np.array([0.35, -0.25, 1.0]) / np.linalg.norm([0.35, -0.25, 1.0])
AMBIENT = 0.5
NEAR_M = 1e-4


@dataclass
class Box:
    name: str
    T_world_box: np.ndarray  # (4, 4), box centre
    size_m: np.ndarray  # (3,) full edge lengths
    colour_rgb: np.ndarray  # (3,) in [0, 1]
    texture: str = "fine"  # table | fine | plain


@dataclass
class Sphere:
    name: str
    centre_world_m: np.ndarray  # (3,)
    radius_m: float
    colour_rgb: np.ndarray  # (3,)


@dataclass
class SimScene:
    boxes: list[Box]
    spheres: list[Sphere]
    obj: Box  # the task object; its pose changes (see GraspAttachment)

    @classmethod
    def from_rig(cls, rig: RigConfig) -> "SimScene":
        def box(b, texture):
            return Box(b.name, b.pose.T(), np.array(b.size_m), np.array(b.colour_rgb), texture)

        boxes = [box(rig.table, "table")] + [box(b, "fine") for b in rig.obstacles]
        sp = rig.spheres
        spheres = [Sphere(f"b{i}", np.array(c, float), sp.radius_m, np.array(sp.colour_rgb))
                   for i, c in enumerate(sp.centres_world_m)]
        t = rig.task
        obj = Box(t.name, t.T_world_obj_start.T(), np.array(t.object_size_m), np.array(t.object_colour_rgb))
        return cls(boxes, spheres, obj)

    def set_object_pose(self, T_world_obj: np.ndarray) -> None:
        self.obj.T_world_box = np.asarray(T_world_obj, dtype=float)

    # ------------------------------------------------------------------ rendering
    def render(self, T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int,
               depth_min_m: float = 0.0, depth_max_m: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 (h, w, 3), depth_m float32 (h, w)); depth 0 = no hit or outside
        [depth_min_m, depth_max_m] (colour is still drawn there)."""
        u = ((np.arange(width) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]  # (1, w) ray x at z = 1
        v = ((np.arange(height) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]  # (h, 1) ray y at z = 1
        T_cam_world = inv_T(T_world_cam)
        t_best = np.full((height, width), np.inf, dtype=np.float32)
        rgb = np.empty((height, width, 3), dtype=np.float32)
        rgb[:] = BACKGROUND_RGB
        for b in [*self.boxes, self.obj]:
            self._draw_box(b, T_cam_world, K, u, v, t_best, rgb)
        for s in self.spheres:
            self._draw_sphere(s, T_world_cam, T_cam_world, K, u, v, t_best, rgb)
        t_best[~np.isfinite(t_best) | (t_best < depth_min_m) | (t_best > depth_max_m)] = 0.0  # no hit / range
        np.clip(rgb, 0.0, 1.0, out=rgb)
        rgb *= 255.0
        rgb += 0.5
        return rgb.astype(np.uint8), t_best

    def _draw_box(self, b: Box, T_cam_world, K, u, v, t_best, rgb) -> None:
        """Slab test per axis on dense (h', w') arrays of the box's image window."""
        half = (0.5 * b.size_m).astype(np.float32)  # float32 throughout: NumPy 2 promotes on f64 scalars
        T_cam_box = T_cam_world @ b.T_world_box
        win = _window(T_cam_box, _CUBE * half, K, t_best.shape)
        if win is None:
            return
        sl = np.s_[win[0]:win[1], win[2]:win[3]]
        uw, vw = u[:, win[2]:win[3]], v[win[0]:win[1]]
        T_box_cam = inv_T(T_cam_box)
        R, o = T_box_cam[:3, :3].astype(np.float32), T_box_cam[:3, 3].astype(np.float32)  # o: camera centre
        d = [R[k, 0] * uw + R[k, 1] * vw + R[k, 2] for k in range(3)]  # 3 x (h', w'): ray dirs, box frame
        near, t_out = [], None
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k in range(3):  # d == 0 gives +-inf (or NaN on the slab plane: no hit)
                inv = 1.0 / d[k]
                ta, tb = (-half[k] - o[k]) * inv, (half[k] - o[k]) * inv
                near.append(np.minimum(ta, tb))
                far = np.maximum(ta, tb)
                t_out = far if t_out is None else np.minimum(t_out, far)
            t_in = np.maximum(np.maximum(near[0], near[1]), near[2])
            hit = (t_in <= t_out) & (t_in > NEAR_M) & (t_in < t_best[sl])
        if not np.any(hit):
            return
        t = np.where(hit, t_in, np.float32(0.0))
        # Lambert term of the entry face, without building normals: n.l = -sign(d_k) * (R_wb[:, k] . l).
        L = (b.T_world_box[:3, :3].T @ LIGHT_DIR_WORLD).astype(np.float32)  # (3,) light in the box frame
        ndl = np.zeros_like(t)
        for k in range(3):
            ndl = np.where(near[k] == t_in, -np.sign(d[k]) * L[k], ndl)
        shade = AMBIENT + (1.0 - AMBIENT) * np.clip(ndl, 0.0, 1.0)
        p_b = [o[k] + t * d[k] for k in range(3)]  # hit points in the box frame
        gain = (_texture(b.texture, p_b) * shade)[..., None]  # (h', w', 1)
        np.copyto(t_best[sl], t_in, where=hit)
        np.copyto(rgb[sl], gain * b.colour_rgb.astype(np.float32), where=hit[..., None])

    def _draw_sphere(self, s: Sphere, T_world_cam, T_cam_world, K, u, v, t_best, rgb) -> None:
        c = T_cam_world[:3, :3] @ s.centre_world_m + T_cam_world[:3, 3]  # centre in the camera frame
        T_cam_s = np.eye(4)
        T_cam_s[:3, 3] = c
        win = _window(T_cam_s, _CUBE * s.radius_m, K, t_best.shape)
        if win is None:
            return
        sl = np.s_[win[0]:win[1], win[2]:win[3]]
        uw, vw = u[:, win[2]:win[3]], v[win[0]:win[1]]
        a = uw * uw + vw * vw + 1.0  # |d|^2, d = (u, v, 1)
        bq = -(uw * c[0] + vw * c[1] + c[2])  # d . (o - c), o = 0
        disc = bq * bq - a * (c @ c - s.radius_m ** 2)
        with np.errstate(invalid="ignore"):
            t = (-bq - np.sqrt(disc)) / a
        hit = (disc >= 0) & (t > NEAR_M) & (t < t_best[sl])
        if not np.any(hit):
            return
        th = t[hit]
        ub, vb = np.broadcast_to(uw, hit.shape)[hit], np.broadcast_to(vw, hit.shape)[hit]
        n_cam = (np.stack([th * ub, th * vb, th], axis=-1) - c) / s.radius_m  # (M, 3) outward normals
        t_best[sl][hit] = th
        rgb[sl][hit] = s.colour_rgb * (0.75 + 0.25 * _shade(n_cam @ T_world_cam[:3, :3].T))[:, None]


_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)  # (8, 3)


def _window(T_cam_prim: np.ndarray, corners: np.ndarray, K: np.ndarray, shape) -> tuple | None:
    """Pixel rectangle (v0, v1, u0, u1) covering a primitive's box corners (8, 3), or None
    when it lies behind the camera or off the image; the whole image if it straddles z = 0."""
    h, w = shape
    p = corners @ T_cam_prim[:3, :3].T + T_cam_prim[:3, 3]  # (8, 3)
    z = p[:, 2]
    if np.all(z <= NEAR_M):
        return None
    if np.any(z <= NEAR_M):
        return 0, h, 0, w
    u = K[0, 0] * p[:, 0] / z + K[0, 2]
    v = K[1, 1] * p[:, 1] / z + K[1, 2]
    u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, w)
    v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, h)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def _shade(n_world: np.ndarray) -> np.ndarray:
    """Lambert shading (M,) in [AMBIENT, 1] for unit normals (M, 3)."""
    return AMBIENT + (1.0 - AMBIENT) * np.clip(n_world @ LIGHT_DIR_WORLD, 0.0, 1.0)


_NOISE = np.random.default_rng(20240611).random((256 * 256,), dtype=np.float32)  # fixed texture (fits L2)


def _cell_noise(p: list[np.ndarray], cell_m: float) -> np.ndarray:
    """Blocky value noise in [0, 1) of points given as 3 coordinate arrays, fixed to the
    surface: a lookup in a fixed random table indexed by the cell coordinates."""
    i, j, k = (np.floor(x * np.float32(1.0 / cell_m)).astype(np.int32) for x in p)
    return _NOISE.take(((i + 7919 * k) & 255) << 8 | ((j + 104729 * k) & 255))


def _texture(kind: str, p_b: list[np.ndarray]) -> np.ndarray | float:
    """Brightness factor of a box's surface points (3 coordinate arrays, box frame)."""
    if kind == "plain":
        return 1.0
    fine = _cell_noise(p_b, 0.003)
    if kind == "fine":
        return 0.9 + 0.2 * fine
    c5, c14 = (_checker(p_b[0], p_b[1], cells_per_m) for cells_per_m in (20.0, 7.0))
    return 0.65 + 0.12 * c5 + 0.06 * c14 + 0.3 * fine  # 5 cm and 14 cm squares over 3 mm noise


def _checker(x: np.ndarray, y: np.ndarray, cells_per_m: float) -> np.ndarray:
    """0/1 checkerboard in the x-y plane (integer parity; float modulo is slow)."""
    s = np.float32(cells_per_m)
    return ((np.floor(x * s).astype(np.int32) + np.floor(y * s).astype(np.int32)) & 1).astype(np.float32)


@dataclass
class GraspAttachment:
    """The task object rigidly follows the TCP while grasped.

    It attaches when the gripper width closes to ``object_width_m + close_margin_m`` with the
    TCP within ``near_m`` of the grasp pose ``T_world_obj @ T_obj_ee``, provided the gripper
    was open (wider than ``object_width_m + open_margin_m``) before: a gripper that closed
    elsewhere cannot pick the object up. The offset at that moment is kept. It detaches when
    the gripper opens past the open margin and stays where it was released.
    """

    T_world_obj: np.ndarray  # (4, 4)
    T_obj_ee: np.ndarray  # (4, 4) grasp transform (rig.task.T_obj_ee)
    object_width_m: float
    near_m: float = 0.02
    close_margin_m: float = 0.002
    open_margin_m: float = 0.005
    attached: bool = False
    T_ee_obj: np.ndarray | None = None
    _armed: bool = False

    def update(self, T_world_ee: np.ndarray, gripper_m: float | None) -> np.ndarray:
        """Advance with the TCP pose and gripper width at one instant; returns T_world_obj."""
        is_open = gripper_m is not None and gripper_m > self.object_width_m + self.open_margin_m
        closed = gripper_m is not None and gripper_m <= self.object_width_m + self.close_margin_m
        if self.attached:
            if is_open or gripper_m is None:
                self.attached, self.T_ee_obj = False, None  # released where it is
            else:
                self.T_world_obj = T_world_ee @ self.T_ee_obj
        elif closed and self._armed:
            T_world_grasp = self.T_world_obj @ self.T_obj_ee
            if np.linalg.norm(T_world_grasp[:3, 3] - T_world_ee[:3, 3]) <= self.near_m:
                self.attached, self.T_ee_obj = True, inv_T(T_world_ee) @ self.T_world_obj
        if is_open:
            self._armed = True
        elif closed and not self.attached:
            self._armed = False
        return self.T_world_obj
