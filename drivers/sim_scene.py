"""The simulated tabletop scene and its ray-cast RGB-D renderer (DESIGN §8); no zenoh here.

Primitives are analytic: oriented boxes (table, static obstacles, the task object) and
spheres (the three calibration spheres). ``render`` casts one ray per pixel through the
pixel centre (OpenCV: pixel (u, v) is at (u, v); camera x right, y down, z forward) with
vectorised numpy, restricted to each primitive's projected bounding rectangle (clipped at
the near plane and to the image). Ray directions have z = 1 in the camera frame, so the ray
parameter at a hit *is* the depth along the optical axis, the convention of
``RgbdFrame.depth_m``.

Speed (about 4x the straightforward version on the task scenes, whose output it reproduces
bit for bit; that version is the baseline of tools/bench_render.py): the per-pixel float32
arithmetic is the same, but without fresh image-sized temporaries (page faults), masked
copies or selects, or arrays with a trailing axis of 3 (slow broadcasting): scratch buffers
are reused, colour is planar until the end, writes are bitwise blends, and shading and
textures are table lookups.

Textures are fixed to the surfaces (computed from hit points in each primitive's frame), so
stereo matching sees the same texture from every viewpoint: the table has a checker plus
two scales of blocky value noise, other boxes a fine noise, spheres are plain.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import lru_cache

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
        u, v = _ray_grid(K, width, height)
        T_cam_world = inv_T(T_world_cam)
        t_best = np.full((height, width), np.inf, dtype=np.float32)
        rgb = np.empty((3, height, width), dtype=np.float32)  # planar: strided channel writes are slow
        for c in range(3):
            rgb[c].fill(BACKGROUND_RGB[c])
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # see _slab, _draw_box
            for b in [*self.boxes, self.obj]:
                self._draw_box(b, T_cam_world, K, u, v, t_best, rgb)
        for s in self.spheres:
            self._draw_sphere(s, T_world_cam, T_cam_world, K, u, v, t_best, rgb)
        off = ~np.isfinite(t_best)  # no hit, or outside the depth range
        off |= t_best < depth_min_m
        off |= t_best > depth_max_m
        np.copyto(t_best, np.float32(0.0), where=off)
        return _to_uint8(rgb), t_best

    def _draw_box(self, b: Box, T_cam_world, K, u, v, t_best, rgb) -> None:
        """Slab test on dense (3, h', w') arrays (one plane per box axis) of the box's image
        window; each step is one NumPy call for the three axes."""
        half = (0.5 * b.size_m).astype(np.float32)  # float32 throughout: NumPy 2 promotes on f64 scalars
        T_cam_box = T_cam_world @ b.T_world_box
        win = _window(T_cam_box, _CUBE * half, K, t_best.shape)
        if win is None:
            return
        rows, cols = slice(win[0], win[1]), slice(win[2], win[3])
        new = _Scratch((win[1] - win[0], win[3] - win[2]))
        T_box_cam = inv_T(T_cam_box)
        R, o = T_box_cam[:3, :3].astype(np.float32), T_box_cam[:3, 3].astype(np.float32)  # o: camera centre
        d = _ray_dirs(R, u[:, cols], v[rows], new)
        near, t_in, hit = _slab(d, o, half, t_best[rows, cols], new)
        if not hit.any():
            return
        # Shade and texture cover the whole window, from t_in even off the hits (inf/NaN
        # there: garbage, never drawn); zeroing t there first would cost another pass.
        L = (b.T_world_box[:3, :3].T @ LIGHT_DIR_WORLD).astype(np.float32)  # (3,) light in the box frame
        gain = _face_shade(d, near, t_in, L, new)
        if b.texture != "plain":
            gain *= _texture(b.texture, _hit_points(d, t_in, o), new)
        m = np.negative(hit, out=new(np.int32), dtype=np.int32)  # -1 on hits: a bit mask
        _blend(t_best[rows, cols], t_in, m, new)
        colour = b.colour_rgb.astype(np.float32)[:, None, None]
        _blend(rgb[:, rows, cols], np.multiply(gain, colour, out=new(n=3)), m, new)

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
        bq = -(uw * c[0] + vw * c[1] + c[2])  # d . (o - c), o = 0; float64 (c is)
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
        gain = 0.75 + 0.25 * _shade(n_cam @ T_world_cam[:3, :3].T)  # (M,) float64
        for ch in range(3):
            rgb[ch][sl][hit] = s.colour_rgb[ch] * gain


_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)  # (8, 3)
_EDGES = np.array([(i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit])  # (12, 2): _CUBE's edges


class _Scratch:
    """Scratch arrays (h', w') or (n, h', w') for one box, carved from buffers this thread
    keeps across boxes and renders (~30 MB at 672x376): a fresh image-sized array costs page
    faults that take longer than the arithmetic on it. One box at a time per thread."""

    _local = threading.local()

    def __init__(self, shape: tuple[int, int]):
        self.shape, self.pixels, self.n = shape, shape[0] * shape[1], 0
        self.bufs = self._local.__dict__.setdefault("bufs", [])

    def __call__(self, dtype=np.float32, n: int | None = None) -> np.ndarray:
        dtype = np.dtype(dtype)
        size = self.pixels * (n or 1) * dtype.itemsize
        i, self.n = self.n, self.n + 1
        if i == len(self.bufs):
            self.bufs.append(np.empty(size, np.uint8))
        elif self.bufs[i].size < size:
            self.bufs[i] = np.empty(size, np.uint8)
        return self.bufs[i][:size].view(dtype).reshape(self.shape if n is None else (n, *self.shape))


@lru_cache(maxsize=8)
def _ray_grid_at(fx: float, fy: float, cx: float, cy: float, width: int, height: int):
    u = ((np.arange(width) - cx) / fx).astype(np.float32)[None, :]  # (1, w) ray x at z = 1
    v = ((np.arange(height) - cy) / fy).astype(np.float32)[:, None]  # (h, 1) ray y at z = 1
    u.flags.writeable = v.flags.writeable = False  # shared by every render with these intrinsics
    return u, v


def _ray_grid(K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    return _ray_grid_at(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))


def _window(T_cam_prim: np.ndarray, corners: np.ndarray, K: np.ndarray, shape) -> tuple | None:
    """Pixel rectangle (v0, v1, u0, u1) covering a primitive's box (corners (8, 3)) as the
    image shows it, or None when it is behind the camera or off the image. The box is clipped
    at the near plane (corners beyond it plus the edges' crossings: a box beside or behind the
    camera, the neck pedestal, does not cover the whole image) and, when its outline leaves
    the image, the outline is clipped to it (the table's far edge: no rows above it)."""
    h, w = shape
    p = corners @ T_cam_prim[:3, :3].T + T_cam_prim[:3, 3]  # (8, 3)
    front = p[:, 2] > NEAR_M
    if not front.all():
        if not front.any():
            return None
        a, b = p[_EDGES[:, 0]], p[_EDGES[:, 1]]
        cut = front[_EDGES[:, 0]] != front[_EDGES[:, 1]]
        s = (NEAR_M - a[cut, 2]) / (b[cut, 2] - a[cut, 2])
        p = np.concatenate([p[front], a[cut] + s[:, None] * (b[cut] - a[cut])])
        p[:, 2] = np.maximum(p[:, 2], NEAR_M)  # crossings land on the plane up to rounding
    uv = p[:, :2] * (K[0, 0], K[1, 1]) / p[:, 2:] + (K[0, 2], K[1, 2])  # (n, 2) pixel coordinates
    lo, hi = uv.min(0), uv.max(0)
    if lo.min() < -1.0 or hi[0] > w or hi[1] > h:  # a pixel's margin beyond the image: clip
        outline = _clip_polygon(_convex_hull(uv.tolist()), (-1.0, -1.0), (float(w), float(h)))
        if not outline:
            return None
        lo, hi = np.min(outline, 0), np.max(outline, 0)
    u0, u1 = max(int(np.floor(lo[0])) - 1, 0), min(int(np.ceil(hi[0])) + 2, w)
    v0, v1 = max(int(np.floor(lo[1])) - 1, 0), min(int(np.ceil(hi[1])) + 2, h)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def _convex_hull(pts: list[list[float]]) -> list[tuple[float, float]]:
    """Convex hull of 2-D points, in order (Andrew's monotone chain)."""
    pts = sorted(set(map(tuple, pts)))
    if len(pts) < 3:
        return pts

    def chain(seq):
        out = []
        for q in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (q[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(q)
        return out[:-1]

    return chain(pts) + chain(pts[::-1])


def _clip_polygon(poly: list, lo: tuple[float, float], hi: tuple[float, float]) -> list:
    """Convex polygon (vertices in order) clipped to the rectangle lo..hi (Sutherland-Hodgman)."""
    for axis, bound, sign in ((0, lo[0], 1.0), (0, hi[0], -1.0), (1, lo[1], 1.0), (1, hi[1], -1.0)):
        out = []
        for a, b in zip(poly, poly[1:] + poly[:1]):
            da, db = sign * (a[axis] - bound), sign * (b[axis] - bound)  # >= 0: inside
            if da >= 0:
                out.append(a)
            if (da >= 0) != (db >= 0):
                f = da / (da - db)
                out.append((a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])))
        if not out:
            return []
        poly = out
    return poly


def _ray_dirs(R: np.ndarray, u: np.ndarray, v: np.ndarray, new: _Scratch) -> np.ndarray:
    """Ray directions d = R @ (u, v, 1) (3, h', w') from u (1, w') and v (h', 1)."""
    d = np.add(R[:, 0, None, None] * u, R[:, 1, None, None] * v, out=new(n=3))
    d += R[:, 2, None, None]
    return d


def _slab(d: np.ndarray, o: np.ndarray, half: np.ndarray, t_best: np.ndarray, new: _Scratch):
    """(near (3, h', w'): entry parameter per axis, t_in (h', w'): the entry, hit mask) of rays
    o + t d against the box |x_k| <= half_k; a hit is in front and nearer than t_best.
    d_k == 0 gives +-inf (or NaN on the slab plane: no hit); reductions run over the axes
    in order, as the pairwise minimum/maximum chain did."""
    inv = np.divide(1.0, d, out=new(n=3))
    ta = np.multiply((-half - o)[:, None, None], inv, out=new(n=3))
    tb = np.multiply((half - o)[:, None, None], inv, out=inv)
    near = np.minimum(ta, tb, out=new(n=3))
    t_out = np.minimum.reduce(np.maximum(ta, tb, out=ta), axis=0, out=new())
    t_in = np.maximum.reduce(near, axis=0, out=new())
    hit, cond = np.less_equal(t_in, t_out, out=new(bool)), new(bool)
    hit &= np.greater(t_in, NEAR_M, out=cond)
    hit &= np.less(t_in, t_best, out=cond)
    return near, t_in, hit


_FACE_CODE = np.array([1, 3, 5], np.uint8)[:, None, None]  # 1 + 2k per axis k (+1 where d_k > 0)


def _face_shade(d: np.ndarray, near: np.ndarray, t_in: np.ndarray, L: np.ndarray, new: _Scratch) -> np.ndarray:
    """Lambert shade (h', w') of each ray's entry face, without building normals: the face is
    on the last axis k whose entry is t_in, n.l = -sign(d_k) * L_k there (d_k != 0 on a hit's
    face). Face codes 1 + 2k + (d_k > 0) grow with k, so their maximum over the axes that
    match is the last one's; a 7-entry lookup then replaces float selects (masked, slow)."""
    up = np.greater(d, 0, out=new(bool, 3))
    code = np.add(up.view(np.uint8), _FACE_CODE, out=new(np.uint8, 3))
    code *= np.equal(near, t_in, out=up).view(np.uint8)
    face = np.maximum.reduce(code, axis=0, out=new(np.uint8))
    ndl = np.array([0.0, *(x for k in range(3) for x in (L[k], -L[k]))], dtype=np.float32)
    return _lookup(AMBIENT + (1.0 - AMBIENT) * np.clip(ndl, 0.0, 1.0), face, new)


def _lookup(table: np.ndarray, index: np.ndarray, new: _Scratch) -> np.ndarray:
    """table[index] (h', w') for in-range integer indices; intp ones spare take() a conversion."""
    i = new(np.intp)
    np.copyto(i, index)
    return table.take(i, out=new(table.dtype), mode="clip")  # clip: no bounds-check pass


def _blend(dst: np.ndarray, src: np.ndarray, mask: np.ndarray, new: _Scratch) -> None:
    """dst = src where mask (int32 -1, broadcast) else dst, on the float32 bits: exact, and
    several times faster than a masked copy."""
    dv = dst.view(np.int32)
    x = np.bitwise_xor(dv, src.view(np.int32), out=new(np.int32, None if src.ndim == 2 else len(src)))
    x &= mask
    dv ^= x


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Planar float rgb (3, h, w) in [0, 1] (clipped here) -> (h, w, 3) uint8, rounded."""
    np.clip(rgb, np.float32(0.0), np.float32(1.0), out=rgb)
    rgb *= 255.0
    rgb += 0.5
    planar = rgb.astype(np.uint8)  # truncates; contiguous, then 3 strided byte copies
    out = np.empty((*rgb.shape[1:], 3), dtype=np.uint8)
    for c in range(3):
        out[..., c] = planar[c]
    return out


def _hit_points(d: np.ndarray, t: np.ndarray, o: np.ndarray) -> np.ndarray:
    """Points o + t d (3, h', w') in the box frame, written over d (not needed after)."""
    d *= t
    d += o[:, None, None]
    return d


def _shade(n_world: np.ndarray) -> np.ndarray:
    """Lambert shading (M,) in [AMBIENT, 1] for unit normals (M, 3)."""
    return AMBIENT + (1.0 - AMBIENT) * np.clip(n_world @ LIGHT_DIR_WORLD, 0.0, 1.0)


# Textures are lookups in fixed tables (the noise fits L2), each entry the float32 expression
# the renderer evaluated per pixel: 0.9 + 0.2 n on boxes ("fine"); on the table 0.65 + 0.12 c5
# + 0.06 c14 + 0.3 n with checkers c5, c14 (5 cm and 14 cm squares) over the 3 mm noise n.
_NOISE = np.random.default_rng(20240611).random((256 * 256,), dtype=np.float32)
_FINE = 0.9 + 0.2 * _NOISE
_C5, _C14 = np.array([0, 0, 1, 1], np.float32)[:, None], np.array([0, 1, 0, 1], np.float32)[:, None]
_TABLE = (0.65 + 0.12 * _C5 + 0.06 * _C14 + 0.3 * _NOISE).ravel()  # index (2 c5 + c14) << 16 | noise


def _texture(kind: str, p_b: np.ndarray, new: _Scratch) -> np.ndarray:
    """Brightness factor (h', w') of a textured box's surface points (3, h', w') (box frame)."""
    index = _noise_index(p_b, 0.003, new)
    if kind == "fine":
        return _lookup(_FINE, index, new)
    for cells_per_m, shift in ((20.0, 17), (7.0, 16)):
        c = _checker(p_b[:2], cells_per_m, new)
        c <<= shift
        index |= c
    return _lookup(_TABLE, index, new)


def _floor_i32(x: np.ndarray, scale: float, new: _Scratch) -> np.ndarray:
    """floor(x * float32(scale)) as int32, x (n, h', w')."""
    y = np.multiply(x, np.float32(scale), out=new(n=len(x)))
    i = new(np.int32, len(x))
    np.copyto(i, np.floor(y, out=y), casting="unsafe")
    return i


def _noise_index(p: np.ndarray, cell_m: float, new: _Scratch) -> np.ndarray:
    """Index into _NOISE (h', w') of points (3, h', w'): blocky value noise fixed to the
    surface, a fixed random table indexed by the cell coordinates."""
    i, j, k = _floor_i32(p, 1.0 / cell_m, new)
    i += np.multiply(k, 7919, out=new(np.int32))  # ((i + 7919 k) & 255) << 8 | ((j + 104729 k) & 255)
    i &= 255
    i <<= 8
    k *= 104729
    k += j
    k &= 255
    i |= k
    return i


def _checker(xy: np.ndarray, cells_per_m: float, new: _Scratch) -> np.ndarray:
    """0/1 checkerboard (h', w') int32 in the x-y plane (integer parity; float modulo is slow)."""
    i, j = _floor_i32(xy, cells_per_m, new)
    i += j
    i &= 1
    return i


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
