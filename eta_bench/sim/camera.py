"""Front pinhole camera: one projection model, and an OpenCV rasteriser of a `Scene` built on it.

Frames. World: highway-env's = CARLA's (x forward, y right of x, z up, yaw clockwise from above;
forward = (cos yaw, sin yaw), right = (-sin yaw, cos yaw)). Camera: x right, y down, z along the
optical axis; the camera sits `mount_x` ahead of the vehicle centre at `mount_height`, looks along
the vehicle heading and is pitched down by `pitch_deg`.

Pixels. Continuous coordinates: pixel (row r, column c) covers u in [c, c + 1), v in [r, r + 1), so
its centre is at (c + 0.5, r + 0.5) and the pixel hit by (u, v) is (floor(v), floor(u)). The
principal point is the image centre (W/2, H/2); the focal length is f = (W/2) / tan(fov/2) [px]
for both axes (square pixels). A point straight ahead at camera height thus lands at u = W/2 and
at the horizon row v = H/2 - f tan(pitch).

Defaults (256 x 128, fov 100 deg, 1.6 m high, 4 deg down): f = 107.4 px, vertical fov 61.6 deg,
horizon at v = 56.5. A lamp at z = 5.0 m seen from 30 m (28.5 m from the camera) is 6.8 deg above
the horizontal, 10.8 deg above the axis, so at v = 43.5, well inside the image; 3 m to the side it
is at u = 139. Lamps stay in view down to 8.2 m (they leave the top edge at 26.8 deg above the
horizontal). The lamp's true radius there is f * 0.3 / 28.5 = 1.1 px (about 4 px of area), so the
renderer draws lamps with a radius of at least 2 px (13 px of colour), which makes a light's state
readable from 30 m and beyond. The 4 deg pitch keeps more rows on the road than on the sky while
leaving overhead heads in view.

Rendering is a painter's algorithm: sky/grass split at the horizon, ground polygons by layer (list
order within a layer), then boxes, light heads and signs far-to-near by centre distance. Ground
polygons and box faces are clipped against the near plane z_cam = NEAR_PLANE before projection,
so geometry passing under or behind the camera is drawn correctly. Box faces are shaded by a fixed
sun direction. A light head is a dark housing centred on its lamp, with no pole (heads may hang
over the lane, and a pole drawn there would look like an obstacle); the lit lamp is drawn on its
face only when the face looks towards the camera. A stop sign is a grey post and a white-rimmed red
octagon 0.75 m across, grey from behind.
"""
from __future__ import annotations

import dataclasses
import math
import operator
import time
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from eta_bench.sim import scene as sc

NEAR_PLANE = 0.5  # [m] camera-frame depth below which geometry is clipped away
SHIFT = 4  # fractional bits of the fixed-point coordinates handed to OpenCV
_SCALE = float(1 << SHIFT)
_COORD_LIMIT = 1.0e6  # [px] guard against int32 overflow of fixed-point coordinates

# Light-head housing and sign geometry [m].
HOUSING_WIDTH, HOUSING_HEIGHT, HOUSING_DEPTH = 0.7, 1.0, 0.35
COLOR_HOUSING = (30, 30, 32)
LAMP_RADIUS = 0.3  # [m]
LAMP_MIN_RADIUS_PX = 2.0  # [px] keeps a distant lamp's state readable
SIGN_APOTHEM = 0.375  # [m] half the distance across the octagon's flats (0.75 m across)
SIGN_POST_WIDTH = 0.08  # [m]
COLOR_SIGN_RED = (200, 20, 25)
COLOR_SIGN_RIM = (240, 240, 240)
COLOR_SIGN_BACK = (140, 140, 140)
COLOR_POST = (110, 110, 110)

# Box shading: top faces get full light, sides a factor depending on how they face the sun
# (a fixed world direction, so the look does not depend on the ego), undersides are dark.
_SUN_XY = np.array([-0.6, -0.8])  # unit vector in the world x-y plane
_SIDE_BASE, _SIDE_GAIN, _TOP, _BOTTOM = 0.7, 0.2, 1.0, 0.45


@dataclass(frozen=True)
class CameraConfig:
    """Intrinsics and mounting of the front camera; saved with every dataset and result."""

    width: int = 256  # [px]
    height: int = 128  # [px]
    fov_deg: float = 100.0  # [deg] horizontal field of view
    mount_x: float = 1.5  # [m] forward of the vehicle centre
    mount_height: float = 1.6  # [m] above the ground
    pitch_deg: float = 4.0  # [deg] tilt of the optical axis, down positive
    max_range: float = 80.0  # [m] objects and ground farther than this from the camera are not drawn

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"CameraConfig.{name} must be a positive integer, got {v!r}")
        if not 0.0 < self.fov_deg < 170.0:
            raise ValueError(f"CameraConfig.fov_deg must be in (0, 170), got {self.fov_deg!r}")
        if not math.isfinite(self.mount_x):
            raise ValueError(f"CameraConfig.mount_x must be finite, got {self.mount_x!r}")
        if not self.mount_height > 0.0:
            raise ValueError(f"CameraConfig.mount_height must be positive, got {self.mount_height!r}")
        if not -89.0 < self.pitch_deg < 89.0:
            raise ValueError(f"CameraConfig.pitch_deg must be in (-89, 89), got {self.pitch_deg!r}")
        if not self.max_range > NEAR_PLANE:
            raise ValueError(f"CameraConfig.max_range must exceed {NEAR_PLANE} m, got {self.max_range!r}")

    @property
    def focal_px(self) -> float:
        """Focal length [px], the same for u and v."""
        return (self.width / 2.0) / math.tan(math.radians(self.fov_deg) / 2.0)

    @property
    def horizon_v(self) -> float:
        """Image row [px, continuous] of the horizon (points at camera height, infinitely far)."""
        return self.height / 2.0 - self.focal_px * math.tan(math.radians(self.pitch_deg))

    def intrinsics(self) -> np.ndarray:
        """The 3x3 matrix K with (u, v, 1) ~ K (x, y, z) in the camera frame."""
        f = self.focal_px
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class CameraPose(NamedTuple):
    """Camera position [m] in the world and rotation whose rows are the camera axes in the world."""

    position: np.ndarray  # (3,)
    rotation: np.ndarray  # (3, 3): p_cam = rotation @ (p_world - position)


def camera_pose(cfg: CameraConfig, ego_x: float, ego_y: float, ego_yaw: float) -> CameraPose:
    """Pose of the camera mounted on an ego vehicle at (ego_x, ego_y) [m] with heading ego_yaw [rad]."""
    c, s = math.cos(ego_yaw), math.sin(ego_yaw)
    p = math.radians(cfg.pitch_deg)
    cp, sp = math.cos(p), math.sin(p)
    position = np.array([ego_x + cfg.mount_x * c, ego_y + cfg.mount_x * s, cfg.mount_height])
    rotation = np.array(
        [
            [-s, c, 0.0],  # x_cam: vehicle right
            [-sp * c, -sp * s, -cp],  # y_cam: image down, i.e. -(camera up), camera up tilted forward
            [cp * c, cp * s, -sp],  # z_cam: heading, tilted down by the pitch
        ]
    )
    return CameraPose(position, rotation)


def to_camera_frame(pose: CameraPose, points: np.ndarray) -> np.ndarray:
    """World points (N, 3), or (N, 2) on the ground, to camera-frame coordinates (N, 3) [m]."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (N, 2) or (N, 3), got {pts.shape}")
    r, pos = pose.rotation, pose.position
    if pts.shape[1] == 3:
        return (pts - pos) @ r.T
    # Ground points: z = 0, so only the x-y columns of the rotation act, plus the height offset.
    return (pts - pos[:2]) @ r[:, :2].T - pos[2] * r[:, 2]


def camera_to_pixels(cfg: CameraConfig, pc: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) to continuous pixel coordinates (N, 2); NaN where depth <= 0."""
    f = cfg.focal_px
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(z > 0.0, f / z, np.nan)
    uv = np.empty((len(pc), 2))
    uv[:, 0] = cfg.width / 2.0 + pc[:, 0] * inv
    uv[:, 1] = cfg.height / 2.0 + pc[:, 1] * inv
    return uv


def _front_pixels(cfg: CameraConfig, pc: np.ndarray) -> np.ndarray:
    """camera_to_pixels for points all known to have depth > 0 (no masking, no warnings)."""
    inv = cfg.focal_px / pc[:, 2]
    uv = np.empty((len(pc), 2))
    uv[:, 0] = cfg.width / 2.0 + pc[:, 0] * inv
    uv[:, 1] = cfg.height / 2.0 + pc[:, 1] * inv
    return uv


def _front_fixed(cfg: CameraConfig, pc: np.ndarray) -> np.ndarray:
    """Fixed-point pixel coordinates of camera-frame points; those closer than the near plane get
    a dummy in-front position, so callers must only use them where every vertex is in front."""
    safe = pc.copy()
    safe[pc[:, 2] < NEAR_PLANE] = (0.0, 0.0, 1.0)
    return _fixed(_front_pixels(cfg, safe))


def project(
    cfg: CameraConfig, ego_x: float, ego_y: float, ego_yaw: float, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3), or (N, 2) with z = 0, into the camera of an ego at this pose.

    Returns (uv, depth): uv (N, 2) continuous pixel coordinates (u right, v down, pixel centres
    at integer + 0.5), depth (N,) [m] the distance along the optical axis. Where depth <= 0 the
    point is behind the camera and uv is NaN. This is the one camera model: the renderer and the
    action-mask targets use the same functions.
    """
    pc = to_camera_frame(camera_pose(cfg, ego_x, ego_y, ego_yaw), points)
    return camera_to_pixels(cfg, pc), pc[:, 2].copy()


def patch_grid(cfg: CameraConfig, patch: int = 16) -> tuple[int, int]:
    """(rows, cols) of the grid of square patches of `patch` px; partial edge patches are dropped."""
    if patch <= 0:
        raise ValueError(f"patch must be positive, got {patch!r}")
    return cfg.height // patch, cfg.width // patch


def points_to_patch_mask(
    cfg: CameraConfig,
    ego_pose: tuple[float, float, float],
    points: np.ndarray,
    patch: int = 16,
) -> np.ndarray:
    """(rows, cols) uint8 mask, 1 in each patch that a world point projects into.

    ego_pose is (x [m], y [m], yaw [rad]). A point counts when its depth exceeds NEAR_PLANE and it
    lands inside the image (and inside the whole-patch grid); others are ignored.
    """
    rows, cols = patch_grid(cfg, patch)
    mask = np.zeros((rows, cols), dtype=np.uint8)
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return mask
    uv, depth = project(cfg, ego_pose[0], ego_pose[1], ego_pose[2], pts)
    ok = depth > NEAR_PLANE
    uv = uv[ok]
    c = np.floor(uv[:, 0] / patch)
    r = np.floor(uv[:, 1] / patch)
    ok = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
    mask[r[ok].astype(np.intp), c[ok].astype(np.intp)] = 1
    return mask


def clip_near(pc: np.ndarray, near: float = NEAR_PLANE) -> np.ndarray | None:
    """Clip a polygon (N, 3) in the camera frame to z >= near (Sutherland-Hodgman, one plane).

    Works for any simple polygon, convex or not (a non-convex one may come back with degenerate
    zero-area bridges, which fill nothing). Returns None when fewer than 3 vertices remain.
    """
    z = pc[:, 2]
    inside = z >= near
    if inside.all():
        return pc
    if not inside.any():
        return None
    n = len(pc)
    nxt = np.concatenate((pc[1:], pc[:1]))
    zn = nxt[:, 2]
    cross = inside != (zn >= near)
    t = (near - z) / np.where(cross, zn - z, 1.0)
    # Edge i -> i+1 emits its start vertex if inside, then the crossing point if it crosses.
    cand = np.empty((n, 2, 3))
    cand[:, 0] = pc
    cand[:, 1] = pc + t[:, None] * (nxt - pc)
    keep = np.empty((n, 2), dtype=bool)
    keep[:, 0] = inside
    keep[:, 1] = cross
    out = cand.reshape(-1, 3)[keep.reshape(-1)]
    return out if len(out) >= 3 else None


def _fixed(uv: np.ndarray) -> np.ndarray:
    """Continuous pixel coordinates to OpenCV fixed-point (SHIFT bits); OpenCV's integer
    coordinates are pixel centres, hence the half-pixel offset."""
    q = np.clip(uv - 0.5, -_COORD_LIMIT, _COORD_LIMIT) * _SCALE
    return np.rint(q).astype(np.int32)


# Box corners: bottom ring 0..3, top ring 4..7, each ring front-right, front-left, rear-left,
# rear-right in the box frame (dx along yaw, dy to its right).
_CORNER_DX = np.array([0.5, 0.5, -0.5, -0.5] * 2)
_CORNER_DY = np.array([0.5, -0.5, -0.5, 0.5] * 2)
_CORNER_DZ = np.array([0.0] * 4 + [1.0] * 4)
# Faces as corner quads: front, rear, right, left, top, bottom.
_FACES = np.array([[0, 1, 5, 4], [2, 3, 7, 6], [3, 0, 4, 7], [1, 2, 6, 5], [4, 5, 6, 7], [0, 3, 2, 1]])


class _Boxes(NamedTuple):
    """Struct-of-arrays form of upright boxes, for vectorised geometry."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    z0: np.ndarray
    color: np.ndarray  # (B, 3)


def _pack_boxes(rows: list[tuple]) -> _Boxes:
    a = np.array([r[:7] for r in rows], dtype=np.float64).reshape(-1, 7)
    col = np.array([r[7] for r in rows], dtype=np.float64).reshape(-1, 3)
    return _Boxes(*(a[:, i] for i in range(7)), col)


def _box_corners(b: _Boxes) -> np.ndarray:
    """World corners (B, 8, 3)."""
    c, s = np.cos(b.yaw)[:, None], np.sin(b.yaw)[:, None]
    dx = _CORNER_DX[None] * b.length[:, None]
    dy = _CORNER_DY[None] * b.width[:, None]
    out = np.empty((len(b.x), 8, 3))
    out[..., 0] = b.x[:, None] + dx * c - dy * s
    out[..., 1] = b.y[:, None] + dx * s + dy * c
    out[..., 2] = b.z0[:, None] + _CORNER_DZ[None] * b.height[:, None]
    return out


def _face_visibility(b: _Boxes, eye: np.ndarray) -> np.ndarray:
    """(B, 6) bool: which faces point towards the eye (back-face culling in the box frame)."""
    c, s = np.cos(b.yaw), np.sin(b.yaw)
    ex, ey = eye[0] - b.x, eye[1] - b.y
    lx = ex * c + ey * s  # eye along the box heading
    ly = -ex * s + ey * c  # eye to the box's right
    hz = eye[2] - b.z0
    return np.stack(
        [lx > b.length / 2, lx < -b.length / 2, ly > b.width / 2, ly < -b.width / 2, hz > b.height, hz < 0.0],
        axis=1,
    )


def _face_colors(b: _Boxes) -> np.ndarray:
    """(B, 6, 3) shaded face colours as uint8-valued floats."""
    c, s = np.cos(b.yaw), np.sin(b.yaw)
    # Outward normals of front, rear, right, left in the world x-y plane, dotted with the sun.
    fdot = c * _SUN_XY[0] + s * _SUN_XY[1]
    rdot = -s * _SUN_XY[0] + c * _SUN_XY[1]
    side = np.stack([fdot, -fdot, rdot, -rdot], axis=1)
    fac = np.empty((len(b.x), 6))
    fac[:, :4] = _SIDE_BASE + _SIDE_GAIN * side
    fac[:, 4] = _TOP
    fac[:, 5] = _BOTTOM
    return np.clip(np.rint(b.color[:, None, :] * fac[:, :, None]), 0, 255)


def _octagon(center: np.ndarray, yaw: float, apothem: float) -> np.ndarray:
    """World vertices (8, 3) of an upright octagon facing `yaw`, flats horizontal and vertical."""
    r = apothem / math.cos(math.pi / 8)
    ang = math.pi / 8 + np.arange(8) * (math.pi / 4)
    right = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    return center + r * (np.cos(ang)[:, None] * right + np.sin(ang)[:, None] * up)


class _GroundCache(NamedTuple):
    polys: tuple  # the GroundPolygon objects, in the order given (identity is the cache key)
    order: list  # polygon indices in draw order (stable sort by layer)
    verts: np.ndarray  # (M, 2) all vertices
    starts: np.ndarray  # (P,) first vertex of each polygon
    ends: np.ndarray  # (P,)
    bbox: np.ndarray  # (P, 4) xmin, ymin, xmax, ymax [m]
    colors: list  # per polygon colour tuples


def _build_ground_cache(ground: list[sc.GroundPolygon]) -> _GroundCache:
    arrays = [np.asarray(g.points, dtype=np.float64).reshape(-1, 2) for g in ground]
    lens = np.array([len(a) for a in arrays], dtype=np.intp)
    ends = np.cumsum(lens)
    starts = ends - lens
    verts = np.concatenate(arrays) if arrays else np.zeros((0, 2))
    bbox = np.array(
        [[a[:, 0].min(), a[:, 1].min(), a[:, 0].max(), a[:, 1].max()] if len(a) else [np.inf] * 4 for a in arrays]
    ).reshape(-1, 4)
    order = np.argsort(np.array([g.layer for g in ground], dtype=np.int64), kind="stable").tolist()
    colors = [tuple(int(v) for v in g.color) for g in ground]
    return _GroundCache(tuple(ground), order, verts, starts, ends, bbox, colors)


class Camera:
    """Renders a `Scene` as the front camera of an ego vehicle sees it (RGB uint8, H x W x 3)."""

    def __init__(self, cfg: CameraConfig | None = None):
        self.cfg = cfg or CameraConfig()
        self._ground: _GroundCache | None = None
        # Sky above the horizon, grass below: rows whose centre lies above the horizon are sky.
        self._background = np.empty((self.cfg.height, self.cfg.width, 3), dtype=np.uint8)
        hv = int(np.clip(math.ceil(self.cfg.horizon_v - 0.5), 0, self.cfg.height))
        self._background[:hv] = sc.COLOR_SKY
        self._background[hv:] = sc.COLOR_GRASS

    def _ground_cache(self, ground: list[sc.GroundPolygon]) -> _GroundCache:
        # The ground is built once per route; re-pack only when the polygon objects change.
        # (Mutating a polygon's points array in place is not detected.)
        gc = self._ground
        if gc is None or len(gc.polys) != len(ground) or not all(map(operator.is_, gc.polys, ground)):
            gc = self._ground = _build_ground_cache(ground)
        return gc

    def render(
        self, scene: sc.Scene, ego_x: float, ego_y: float, ego_yaw: float, ego_box_id: int | None = None
    ) -> np.ndarray:
        """Image of the scene from the camera of an ego at (ego_x, ego_y) [m], heading ego_yaw [rad].

        ego_box_id: index (>= 0) in scene.boxes of the ego's own box, which is not drawn. Any box that
        contains the camera is skipped as well (the camera would be inside it).
        """
        cfg = self.cfg
        pose = camera_pose(cfg, ego_x, ego_y, ego_yaw)
        img = self._background.copy()
        if scene.ground:
            self._draw_ground(img, pose, scene.ground)
        self._draw_objects(img, pose, scene, ego_box_id)
        return img

    # Ground ------------------------------------------------------------------------------------

    def _draw_ground(self, img: np.ndarray, pose: CameraPose, ground: list[sc.GroundPolygon]) -> None:
        cfg = self.cfg
        gc = self._ground_cache(ground)
        if len(gc.verts) == 0:
            return
        pc = to_camera_frame(pose, gc.verts)
        z = pc[:, 2]
        starts = gc.starts
        nonempty = gc.ends > starts
        drawable = gc.ends - starts >= 3
        zmax = np.full(len(starts), -np.inf)
        zmin = np.full(len(starts), np.inf)
        zmax[nonempty] = np.maximum.reduceat(z, starts[nonempty])
        zmin[nonempty] = np.minimum.reduceat(z, starts[nonempty])
        # Distance from the camera to each polygon's bounding box in x-y: a cheap range cull.
        ex, ey = pose.position[0], pose.position[1]
        dx = np.maximum(np.maximum(gc.bbox[:, 0] - ex, ex - gc.bbox[:, 2]), 0.0)
        dy = np.maximum(np.maximum(gc.bbox[:, 1] - ey, ey - gc.bbox[:, 3]), 0.0)
        draw = drawable & (dx * dx + dy * dy <= cfg.max_range**2) & (zmax >= NEAR_PLANE)
        # Project every vertex at once; polygons with vertices behind the near plane are redone
        # from their clipped outline below.
        fixed = _front_fixed(cfg, pc)
        draw_l, zmin_l = draw.tolist(), zmin.tolist()
        for i in gc.order:
            if not draw_l[i]:
                continue
            s, e = starts[i], gc.ends[i]
            if zmin_l[i] >= NEAR_PLANE:
                pts = fixed[s:e]
            else:
                clipped = clip_near(pc[s:e])
                if clipped is None:
                    continue
                pts = _fixed(_front_pixels(cfg, clipped))
            cv2.fillPoly(img, [pts], gc.colors[i], cv2.LINE_8, SHIFT)

    # Boxes, light heads, signs -----------------------------------------------------------------

    def _draw_objects(self, img: np.ndarray, pose: CameraPose, scene: sc.Scene, ego_box_id: int | None) -> None:
        cfg = self.cfg
        eye = pose.position
        # Every solid is a box row: scene boxes, then light housings, then sign posts.
        rows: list[tuple] = []
        units: list[tuple] = []  # per box row: (kind, index in its scene list)
        for i, b in enumerate(scene.boxes):
            if i == ego_box_id:
                continue
            units.append(("box", i))
            rows.append((b.x, b.y, b.yaw, b.length, b.width, b.height, b.z0, b.color))
        for i, lh in enumerate(scene.lights):
            units.append(("light", i))
            z0 = lh.z - HOUSING_HEIGHT / 2
            rows.append((lh.x, lh.y, lh.yaw, HOUSING_DEPTH, HOUSING_WIDTH, HOUSING_HEIGHT, z0, COLOR_HOUSING))
        for i, sg in enumerate(scene.signs):
            units.append(("sign", i))
            top = max(sg.z - SIGN_APOTHEM, 0.0)
            rows.append((sg.x, sg.y, sg.yaw, SIGN_POST_WIDTH, SIGN_POST_WIDTH, top, 0.0, COLOR_POST))
        if not rows:
            return
        b = _pack_boxes(rows)
        centre = np.stack([b.x, b.y, b.z0 + b.height / 2], axis=1)
        dist2 = ((centre - eye) ** 2).sum(axis=1)
        corners_c = to_camera_frame(pose, _box_corners(b).reshape(-1, 3)).reshape(-1, 8, 3)
        vis = _face_visibility(b, eye)
        cz = corners_c[..., 2]
        # Drop what is out of range, entirely behind the near plane, or encloses the camera.
        keep = ((dist2 <= cfg.max_range**2) & (cz.max(axis=1) >= NEAR_PLANE) & vis.any(axis=1)).tolist()
        if not any(keep):
            return
        frame = _BoxFrame(
            corners_c,
            _front_fixed(cfg, corners_c.reshape(-1, 3)).reshape(-1, 8, 2),
            (cz.min(axis=1) >= NEAR_PLANE).tolist(),
            [np.flatnonzero(v).tolist() for v in vis],
            _face_colors(b).tolist(),
        )
        order = np.argsort(-dist2, kind="stable").tolist()  # far to near
        for r in order:
            if not keep[r]:
                continue
            kind, idx = units[r]
            if kind == "sign":
                self._draw_sign(img, pose, scene.signs[idx], r, frame)
                continue
            self._draw_box(img, r, frame)
            if kind == "light":
                self._draw_lamp(img, pose, scene.lights[idx])

    def _draw_box(self, img: np.ndarray, r: int, fr: "_BoxFrame") -> None:
        colors = fr.colors[r]
        if fr.all_front[r]:
            pts = fr.fixed[r]
            for f in fr.faces[r]:
                cv2.fillConvexPoly(img, pts[_FACES[f]], colors[f], cv2.LINE_8, SHIFT)
            return
        for f in fr.faces[r]:
            clipped = clip_near(fr.corners_c[r, _FACES[f]])
            if clipped is not None:
                cv2.fillConvexPoly(img, _fixed(_front_pixels(self.cfg, clipped)), colors[f], cv2.LINE_8, SHIFT)

    def _draw_lamp(self, img: np.ndarray, pose: CameraPose, lh: sc.LightHead) -> None:
        fwd = np.array([math.cos(lh.yaw), math.sin(lh.yaw), 0.0])
        lamp = np.array([lh.x, lh.y, lh.z]) + fwd * (HOUSING_DEPTH / 2 + 0.01)
        # Lit lamp only when it faces the camera: dot(light forward, camera -> light) < 0.
        if float(fwd @ (lamp - pose.position)) >= 0.0:
            return
        pc = to_camera_frame(pose, lamp[None])
        if pc[0, 2] < NEAR_PLANE:
            return
        q = _fixed(_front_pixels(self.cfg, pc))[0]
        radius = max(LAMP_MIN_RADIUS_PX, self.cfg.focal_px * LAMP_RADIUS / pc[0, 2])
        color = sc.LIGHT_RGB.get(lh.state, (255, 255, 255))
        cv2.circle(img, (int(q[0]), int(q[1])), int(round(radius * _SCALE)), color, -1, cv2.LINE_8, SHIFT)

    def _draw_sign(self, img: np.ndarray, pose: CameraPose, sg: sc.Sign, r: int, fr: "_BoxFrame") -> None:
        fwd = np.array([math.cos(sg.yaw), math.sin(sg.yaw), 0.0])
        centre = np.array([sg.x, sg.y, sg.z]) + fwd * (SIGN_POST_WIDTH / 2 + 0.01)
        facing = float(fwd @ (pose.position - centre)) > 0.0
        # The plate is in front of its post: seen from the front the post goes first.
        if facing:
            self._draw_box(img, r, fr)
            self._fill_3d(img, pose, _octagon(centre, sg.yaw, SIGN_APOTHEM), COLOR_SIGN_RIM)
            self._fill_3d(img, pose, _octagon(centre, sg.yaw, SIGN_APOTHEM * 0.85), COLOR_SIGN_RED)
        else:
            self._fill_3d(img, pose, _octagon(centre, sg.yaw, SIGN_APOTHEM), COLOR_SIGN_BACK)
            self._draw_box(img, r, fr)

    def _fill_3d(self, img: np.ndarray, pose: CameraPose, poly_world: np.ndarray, color) -> None:
        clipped = clip_near(to_camera_frame(pose, poly_world))
        if clipped is not None:
            cv2.fillConvexPoly(img, _fixed(_front_pixels(self.cfg, clipped)), color, cv2.LINE_8, SHIFT)


class _BoxFrame(NamedTuple):
    """Per-frame geometry of all box rows, shared by the drawing helpers."""

    corners_c: np.ndarray  # (B, 8, 3) camera-frame corners [m]
    fixed: np.ndarray  # (B, 8, 2) fixed-point pixels, valid where all_front
    all_front: list  # (B,) every corner beyond the near plane
    faces: list  # (B,) indices of faces towards the camera
    colors: list  # (B, 6, 3) shaded colours


# Benchmark ---------------------------------------------------------------------------------------


def benchmark_scene() -> sc.Scene:
    """A typical frame: a gently curved 3-lane 200 m road with shoulders, edge lines and dashed
    lane lines (40 ground polygons), 15 vehicles (box 0 is the ego, at the origin), 2 lights and
    a stop sign."""
    lane_w, n_lanes = 3.5, 3
    half = lane_w * n_lanes / 2
    s = np.arange(-40.0, 160.0 + 1e-9, 4.0)
    kappa = 1.0 / 400.0  # [1/m] a gentle right-hand bend

    def centre(si):
        th = si * kappa
        return np.stack([np.sin(th) / kappa, (1 - np.cos(th)) / kappa], axis=-1), th

    def strip(s_arr, lat0, lat1):
        c, th = centre(s_arr)
        n = np.stack([-np.sin(th), np.cos(th)], axis=-1)  # to the right of the heading
        a = c + n * lat0
        b = c + n * lat1
        return np.vstack([a, b[::-1]])

    g = [
        sc.GroundPolygon(strip(s, -half - 2.0, -half), sc.COLOR_SHOULDER, sc.LAYER_SHOULDER),
        sc.GroundPolygon(strip(s, half, half + 2.0), sc.COLOR_SHOULDER, sc.LAYER_SHOULDER),
        sc.GroundPolygon(strip(s, -half, half), sc.COLOR_ROAD, sc.LAYER_ROAD),
        sc.GroundPolygon(strip(s, -half, -half + 0.15), sc.COLOR_MARKING_YELLOW, sc.LAYER_MARKING),
        sc.GroundPolygon(strip(s, half - 0.15, half), sc.COLOR_MARKING, sc.LAYER_MARKING),
    ]
    for lat in (-half + lane_w, -half + 2 * lane_w):
        for s0 in np.arange(-40.0, 156.0, 12.0):
            dash = strip(np.array([s0, s0 + 3.0]), lat - 0.075, lat + 0.075)
            g.append(sc.GroundPolygon(dash, sc.COLOR_MARKING, sc.LAYER_MARKING))
    g.append(sc.GroundPolygon(strip(np.array([60.0, 60.5]), -half, half), sc.COLOR_STOP_LINE, sc.LAYER_STOP_LINE))
    rng = np.random.default_rng(0)
    boxes = [sc.Box(0.0, 0.0, 0.0, 4.6, 1.9, 1.5, (200, 200, 210))]
    for k in range(14):
        si = float(rng.uniform(-30.0, 120.0))
        lane = int(rng.integers(0, n_lanes))
        c, th = centre(np.array([si]))
        lat = -half + lane_w * (lane + 0.5)
        x, y = c[0, 0] - np.sin(th[0]) * lat, c[0, 1] + np.cos(th[0]) * lat
        color = tuple(int(v) for v in rng.integers(30, 230, size=3))
        boxes.append(sc.Box(float(x), float(y), float(th[0]), 4.5, 1.9, 1.5, color))
    c, th = centre(np.array([62.0]))
    lights = [
        sc.LightHead(float(c[0, 0]), float(c[0, 1] + dy), 5.0, float(th[0]) + math.pi, st)
        for dy, st in ((-2.0, "red"), (2.0, "green"))
    ]
    signs = [sc.Sign(float(c[0, 0]), float(c[0, 1]) + half + 1.0, math.pi)]
    return sc.Scene(ground=g, boxes=boxes, lights=lights, signs=signs)


def benchmark_camera(n: int = 200, cfg: CameraConfig | None = None) -> float:
    """Mean wall time [ms] of one `Camera.render` of `benchmark_scene()` (ego moving along x)."""
    scene = benchmark_scene()
    cam = Camera(cfg)
    cam.render(scene, 0.0, 0.0, 0.0, ego_box_id=0)  # warm the ground cache
    t0 = time.perf_counter()
    for k in range(n):
        cam.render(scene, 0.1 * k, 0.0, 0.002 * k, ego_box_id=0)
    return (time.perf_counter() - t0) * 1000.0 / n


if __name__ == "__main__":
    print(f"{benchmark_camera():.3f} ms/frame")
