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

Rendering is a painter's algorithm: the preset's sky (a panorama turned with the ego's yaw) and
grass, ground polygons by layer (list order within a layer), distance fog on the ground by image
row, then solids far-to-near by their object's distance: every actor expands into the parts of its
look (sim.appearance), with decals (windows, wheels, lamps) drawn on the faces they belong to, and
the scenery's solids (sim.scenery) join them. Last come rain streaks, low-sun glare and sensor
noise. For speed the per-frame work is compiled (sim.raster, Numba): the static ground is packed
once per ground list and preset and drawn by one call that culls each polygon by its bounding
circle against the view frustum and by distance, transforms, clips and fills it; all solids (the
actors' parts, the scenery near the camera, light housings and sign posts) go through one call that
culls them by range, frustum and size, transforms and shades them and sorts them far to near, and
one more that fills their faces, decals and lamps in that order. Solids, faces and decals smaller
than about a pixel are left out. Pixel coverage follows OpenCV's LINE_8 fills (sim.raster).
Ground polygons and faces are clipped
against the near plane z_cam = NEAR_PLANE before projection, so geometry passing under or behind
the camera is drawn correctly. Faces are lit by the preset's ambient light and sun (sim.weather).
A light head is a dark housing centred on its lamp, with no pole (heads may hang over the lane, and
a pole drawn there would look like an obstacle); the lit lamp is drawn on its face only when the
face looks towards the camera. A stop sign is a grey post and a white-rimmed red octagon 0.75 m
across, grey from behind. Lamps are emissive: lighting leaves them alone and fog takes 30 % of its
usual share of their light.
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

from eta_bench.sim import appearance as ap
from eta_bench.sim import raster
from eta_bench.sim import scene as sc
from eta_bench.sim import weather as wx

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
    noise: float = 2.0  # [DN] standard deviation of the sensor noise (0: none), seeded per frame
    exposure_jitter: float = 0.06  # relative exposure change between frames, up to +-this (0: none)
    motion_blur: float = 0.0  # zoom blur per m/s of ego speed [% of the frame size] (0: off)
    scenery_range: float = 55.0  # [m] scenery (buildings, trees, poles) farther than this is not drawn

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
        for name, hi in (("noise", 20.0), ("exposure_jitter", 0.5), ("motion_blur", 5.0), ("scenery_range", 1e4)):
            v = getattr(self, name)
            if not 0.0 <= v <= hi:
                raise ValueError(f"CameraConfig.{name} must be in [0, {hi}], got {v!r}")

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


def project(
    cfg: CameraConfig, ego_x: float, ego_y: float, ego_yaw: float, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3), or (N, 2) with z = 0, into the camera of an ego at this pose.

    Returns (uv, depth): uv (N, 2) continuous pixel coordinates (u right, v down, pixel centres
    at integer + 0.5), depth (N,) [m] the distance along the optical axis. Where depth <= 0 the
    point is behind the camera and uv is NaN. This is the one camera model: the action-mask
    targets use this function, and the renderer the same pose (camera_pose) and intrinsics, with
    the transform and the fixed-point pixel conversion fused per frame (tests check that it agrees
    with this function).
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


def _octagon(center: np.ndarray, yaw: float, apothem: float) -> np.ndarray:
    """World vertices (8, 3) of an upright octagon facing `yaw`, flats horizontal and vertical."""
    r = apothem / math.cos(math.pi / 8)
    ang = math.pi / 8 + np.arange(8) * (math.pi / 4)
    right = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    return center + r * (np.cos(ang)[:, None] * right + np.sin(ang)[:, None] * up)


class _GroundCache(NamedTuple):
    """Static ground packed once per ground list and preset. Only polygons with >= 3 vertices are
    kept; all per-polygon arrays are indexed by their position among those."""

    polys: tuple  # the GroundPolygon objects, in the order given (identity is the cache key)
    verts: np.ndarray  # (M, 2) all vertices [m]
    starts: np.ndarray  # (P,) first vertex of each polygon
    lens: np.ndarray  # (P,) vertex counts
    order: np.ndarray  # (P,) polygon indices in draw order (stable sort by layer)
    layers: np.ndarray  # (P,) layer of each polygon
    colors: np.ndarray  # (P, 3) albedo
    centre: np.ndarray  # (P, 2) centre of a bounding circle (the bbox centre) [m]
    bb_min: np.ndarray  # (P, 2) bbox corners [m]
    bb_max: np.ndarray
    reach: np.ndarray  # (P, 5) culling thresholds against Camera._planes: radius, minus the near plane
    lit: list | None = None  # per exposure level, (P, 3) uint8 the lit colour of each polygon


def _build_ground_cache(ground: list[sc.GroundPolygon]) -> _GroundCache:
    arrays, keep = [], []
    for g in ground:
        a = np.asarray(g.points, dtype=np.float64).reshape(-1, 2)
        if len(a) >= 3:
            arrays.append(a)
            keep.append(g)
    lens = np.array([len(a) for a in arrays], dtype=np.int64)
    starts = np.cumsum(lens) - lens
    verts = np.ascontiguousarray(np.concatenate(arrays)) if arrays else np.zeros((0, 2))
    bbox = np.array([[a[:, 0].min(), a[:, 1].min(), a[:, 0].max(), a[:, 1].max()] for a in arrays]).reshape(-1, 4)
    centre = np.ascontiguousarray((bbox[:, :2] + bbox[:, 2:]) / 2.0)
    radius = np.array([np.sqrt(((a - c) ** 2).sum(axis=1).max()) for a, c in zip(arrays, centre)]).reshape(-1)
    layers = np.array([g.layer for g in keep], dtype=np.int64)
    order = np.argsort(layers, kind="stable").astype(np.int64)
    colors = np.array([tuple(int(v) for v in g.color) for g in keep], float).reshape(-1, 3)
    reach = np.repeat(radius[:, None], 5, axis=1)
    reach[:, 4] -= NEAR_PLANE  # near plane: -z <= radius - NEAR_PLANE
    return _GroundCache(tuple(ground), verts, starts, lens, order, layers, colors, centre, np.ascontiguousarray(bbox[:, :2]),
                        np.ascontiguousarray(bbox[:, 2:]), reach)


_EXPOSURE_STEPS = (-1.0, -0.5, 0.0, 0.5, 1.0)  # frame exposure levels, in units of exposure_jitter
_BLINK = 0.7  # [s] indicator period (on for the first half)
_FLASH = 0.5  # [s] light-bar period: A lit in the first half, B in the second
GLOW_MIN_RADIUS_PX = 1.2  # [px] a lit vehicle lamp is drawn at least this big
SCENERY_SLACK = 8.0  # [m] margin of the scenery chosen for drawing, see Camera._scenery_near
LOD_PX = 0.8  # [px] solids whose diagonal projects smaller than this are not drawn
FACE_LOD_PX2 = 0.5  # [px2] faces smaller than this are not drawn
DECAL_LOD_PX = 1.5  # [px] plain decals spanning less than this are not drawn (lamps always are)
_LOD = np.array([FACE_LOD_PX2, DECAL_LOD_PX, GLOW_MIN_RADIUS_PX])
# The emissive colours in the order raster.draw_solids indexes them.
_EM_RGB = np.array([ap.EMISSIVE_RGB[n] for n in ("brake", "tail", "head", "indicator", "bar_a", "bar_b", "window", "lamp")], float)


def _mix32(*vals: int) -> int:
    """A 32-bit hash of a few integers (frame noise and exposure draws, without a Generator)."""
    h = 0x9E3779B9
    for v in vals:
        h ^= (int(v) & 0xFFFFFFFF) + 0x9E3779B9 + ((h << 6) & 0xFFFFFFFF) + (h >> 2)
        h = (h * 0x85EBCA6B) & 0xFFFFFFFF
        h ^= h >> 13
    return h


class _Style(NamedTuple):
    """Everything a weather preset fixes for one camera, computed once per preset."""

    preset: wx.WeatherPreset
    sun_dir: np.ndarray  # (3,) unit vector towards the sun (world)
    ambient: float
    sun: float
    tint: np.ndarray  # (3,)
    gains: np.ndarray  # (levels,) exposure gain of each level
    skies: list  # per level: (hv, n_pan + W, 3) uint8 sky panorama, wrapped
    n_pan: int  # panorama columns per 360 degrees
    fog_rgb: np.ndarray  # (3,)
    fog_max: float
    visibility: float  # [m]
    fog_bands: list  # [(row0, row1, alpha)] ground rows blended towards the fog colour
    fog_img: np.ndarray  # (H, W, 3) uint8 the fog colour
    rain: np.ndarray | None  # (2H, W, 3) uint8 streaks added to the frame
    beam: tuple | None  # (row0, (rows, W, 3) uint8) the ego's headlight light, added at night
    noise: np.ndarray  # (H + 16, W + 16, 3) uint8 sensor noise texture, added
    noise_mean: float
    glare_rgb: np.ndarray  # (3,) veil added when looking into a low sun, at full strength
    grass: list  # per level: the colour of ground that no polygon covers


class Camera:
    """Renders a `Scene` as the front camera of an ego vehicle sees it (RGB uint8, H x W x 3)."""

    def __init__(self, cfg: CameraConfig | None = None):
        self.cfg = cfg = cfg or CameraConfig()
        self._ground_src: tuple | None = None
        self._ground: dict = {}  # preset name -> _GroundCache of the current ground
        self._styles: dict = {}
        self._looks: dict = {}  # tuple of looks -> packed parts and decals
        self._ground_list: tuple | None = None
        self._scenery_sel: tuple | None = None
        self._dec_cache: tuple | None = None
        self._hv = int(np.clip(math.ceil(cfg.horizon_v - 0.5), 0, cfg.height))
        self._f = f = cfg.focal_px
        # _pixels computes the fixed point (u - 0.5) * 2^SHIFT as x * _f16 / z + _c16.
        self._f16 = f * _SCALE
        self._c16 = np.array([cfg.width / 2.0 - 0.5, cfg.height / 2.0 - 0.5]) * _SCALE
        self._cam = np.array([self._f16, self._c16[0], self._c16[1]])
        # Planes bounding the view in the camera frame, unit normals pointing out: a point p is
        # outside when n . p > 0 (right, left, bottom, top sides; last, z > 0: n . p + NEAR_PLANE
        # > 0 is behind the near plane).
        ha = math.atan(cfg.width / 2.0 / f)
        va = math.atan(cfg.height / 2.0 / f)
        self._planes = np.array(
            [
                [math.cos(ha), 0.0, -math.sin(ha)],
                [-math.cos(ha), 0.0, -math.sin(ha)],
                [0.0, math.cos(va), -math.sin(va)],
                [0.0, -math.cos(va), -math.sin(va)],
                [0.0, 0.0, -1.0],
            ]
        )
        self._max_range2 = cfg.max_range**2

    # Weather -----------------------------------------------------------------------------------

    def style(self, weather: wx.WeatherPreset) -> _Style:
        st = self._styles.get(weather.name)
        if st is None:
            st = self._styles[weather.name] = self._make_style(weather)
        return st

    def _ground_depth(self, v: np.ndarray) -> np.ndarray:
        """[m] distance along the ground to where the ray through image row v (continuous) meets it."""
        cfg = self.cfg
        below = np.arctan((v - cfg.height / 2.0) / self._f) + math.radians(cfg.pitch_deg)
        with np.errstate(divide="ignore"):
            return np.where(below > 1e-4, cfg.mount_height / np.tan(np.maximum(below, 1e-4)), np.inf)

    def _make_style(self, p: wx.WeatherPreset) -> _Style:
        cfg = self.cfg
        h, w, hv = cfg.height, cfg.width, self._hv
        alt, az = math.radians(max(p.sun_altitude, 5.0)), math.radians(p.sun_azimuth)
        sun_dir = np.array([math.cos(alt) * math.cos(az), math.cos(alt) * math.sin(az), math.sin(alt)])
        tint = np.array(p.tint)
        gains = np.array([1.0 + cfg.exposure_jitter * k for k in _EXPOSURE_STEPS])
        rng = np.random.default_rng([17, wx.NAMES.index(p.name) if p.name in wx.NAMES else 99])
        # Sky panorama: a gradient from the horizon up, clouds, the sun and its glow.
        n_pan = max(int(round(w * 360.0 / cfg.fov_deg)), w)
        top, hor = (np.array(c, float) for c in p.sky)
        rows = (np.arange(hv) + 0.5)
        elev = np.degrees(np.arctan((h / 2.0 - rows) / self._f)) - cfg.pitch_deg  # [deg] above horizontal
        t = np.clip(elev / 40.0, 0.0, 1.0)[:, None, None] ** 0.7
        sky = (hor * (1 - t) + top * t) * np.ones((hv, n_pan, 1))
        if p.cloudiness > 0:
            ns = max(n_pan // 12, 4)
            small = rng.random((max(hv // 6, 2), ns))
            ext = np.concatenate([small[:, -2:], small, small[:, :2]], axis=1)  # periodic in azimuth
            k = n_pan / ns
            cl = cv2.resize(ext, (int(round((ns + 4) * k)), hv), interpolation=cv2.INTER_CUBIC)
            o = int(round(2 * k))
            cl = cl[:, o : o + n_pan]
            cl = np.clip((cl - (1.0 - p.cloudiness / 100.0) * 0.7) * 2.0, 0.0, 1.0)[..., None]
            cloud = np.array((236, 236, 238) if not p.night else (24, 26, 34), float)
            if p.precipitation >= 50:
                cloud = cloud * 0.62
            sky = sky * (1 - cl * 0.8) + cloud * cl * 0.8
        if not p.night:
            col = (np.arange(n_pan) + 0.5) / n_pan * 2 * math.pi
            d_az = (col - az + math.pi) % (2 * math.pi) - math.pi
            d_el = np.radians(elev)[:, None] - math.radians(p.sun_altitude)
            ang = np.hypot(d_az[None, :] * math.cos(math.radians(p.sun_altitude)), d_el)
            clear = 1.0 - p.cloudiness / 100.0
            glow = (np.exp(-ang / 0.25) * 0.6 * clear + (ang < 0.02) * 1.0 * clear)[..., None]
            sky = sky + glow * np.array((255, 236, 200))
        else:
            stars = rng.random((hv, n_pan)) < 0.004 * (1 - p.cloudiness / 100.0)
            sky[stars] = (170, 170, 180)
        fog_rgb = np.array(p.fog_rgb, float)
        fog_max = min(1.0, 0.35 + p.fog_density / 100.0 + p.precipitation / 250.0)
        vis = p.visibility
        sky_fog = fog_max * (1.0 - math.exp(-300.0 / vis))
        sky = sky * (1 - sky_fog) + fog_rgb * sky_fog
        skies = []
        for g in gains:
            s8 = np.clip(np.rint(sky * g), 0, 255).astype(np.uint8)
            skies.append(np.ascontiguousarray(np.concatenate([s8, s8[:, :w]], axis=1)))
        # Fog on the ground: bands of rows of about one alpha, by the distance each row sees.
        d = self._ground_depth(np.arange(hv, h) + 0.5)
        alpha = fog_max * (1.0 - np.exp(-d / vis))
        bands, r0, cur = [], None, 0.0
        q = np.round(alpha / 0.08) * 0.08
        for i, a in enumerate(q.tolist()):
            if r0 is not None and a != cur:
                bands.append((hv + r0, hv + i, cur))
                r0 = None
            if r0 is None and a >= 0.04:
                r0, cur = i, a
        if r0 is not None:
            bands.append((hv + r0, h, cur))
        fog_img = np.empty((h, w, 3), np.uint8)
        fog_img[:] = np.clip(fog_rgb, 0, 255).astype(np.uint8)
        rain = None
        if p.precipitation > 0:
            rain = np.zeros((2 * h, w, 3), np.uint8)
            n = int(p.precipitation * w * h / 12000)
            xs, ys = rng.uniform(0, w, n), rng.uniform(0, 2 * h, n)
            ln = rng.uniform(4, 10, n)
            lvl = int(16 + 0.3 * p.precipitation) if not p.night else 14
            for x, y, l in zip(xs, ys, ln):
                cv2.line(rain, (int(x), int(y)), (int(x - 0.25 * l), int(y + l)), (lvl, lvl, lvl + 4), 1, cv2.LINE_AA)
            rain = np.concatenate([rain[:h], rain[:h]], axis=0)
        beam = None
        if p.night:
            # The ego's low beams light the road ahead: light added in a fan 3 to 40 m ahead.
            rows_v = np.arange(hv, h) + 0.5
            d = self._ground_depth(rows_v)
            u = (np.arange(w) + 0.5 - w / 2.0) / self._f  # lateral / depth
            lat = np.abs(u[None, :] * np.minimum(d, 200.0)[:, None])  # [m] off the axis at that row
            fan = np.clip(1.0 - lat / (2.0 + 0.25 * np.minimum(d, 60)[:, None]), 0.0, 1.0)
            fall = np.clip((d - 2.0) / 3.0, 0.0, 1.0) * np.exp(-np.maximum(d - 8.0, 0.0) / 18.0)
            light = 80.0 * fan * fall[:, None]
            beam = (hv, np.clip(np.rint(light[..., None] * np.array([1.0, 0.98, 0.9])), 0, 255).astype(np.uint8))
        sig = cfg.noise
        noise = np.clip(np.rint(rng.normal(2.0 * sig, sig, (h + 16, w + 16, 3))), 0, 255).astype(np.uint8) \
            if sig > 0 else np.zeros((h + 16, w + 16, 3), np.uint8)
        glare_rgb = np.array((120.0, 90.0, 60.0)) * p.glare
        ground_light = (p.ambient + p.sun * sun_dir[2]) * tint
        grass = [np.full((h - hv, w, 3), np.clip(np.rint(np.array(sc.COLOR_GRASS) * ground_light * g), 0, 255),
                         np.uint8) for g in gains]
        return _Style(p, sun_dir, p.ambient, p.sun, tint, gains, skies, n_pan, fog_rgb, fog_max, vis,
                      bands, fog_img, rain, beam, noise, 2.0 * sig if sig > 0 else 0.0, glare_rgb, grass)

    def _light(self, st: _Style, normals_z: np.ndarray, horiz: np.ndarray) -> np.ndarray:
        """Light factors (..., 3) for faces with a horizontal normal component `horiz` . sun and
        vertical normal z."""
        lam = np.maximum(horiz + normals_z * st.sun_dir[2], 0.0)
        return (st.ambient + st.sun * lam)[..., None] * st.tint

    # Ground ------------------------------------------------------------------------------------

    def _ground_cache(self, ground: list[sc.GroundPolygon], st: _Style) -> _GroundCache:
        # The ground is built once per route; re-pack only when the polygon objects change.
        # (Mutating a polygon's points array in place is not detected.)
        src = self._ground_src
        if src is None or len(src) != len(ground) or not all(map(operator.is_, src, ground)):
            self._ground_src = tuple(ground)
            self._ground = {}
        gc = self._ground.get(st.preset.name)
        if gc is None:
            p = st.preset
            keep = [g for g in ground if not g.when or (g.when == "wet" and p.wet) or (g.when == "night" and p.night)]
            gc = _build_ground_cache(keep)
            gain = self._light(st, np.array(1.0), np.array(0.0))
            # A wet road is darker, its lines a little less bright.
            wet = {sc.LAYER_ROAD: 0.72, sc.LAYER_SHOULDER: 0.8, sc.LAYER_MARKING: 0.9} if p.wet else {}
            k = np.array([wet.get(int(v), 1.0) for v in gc.layers]).reshape(-1, 1)
            lit = [np.clip(np.rint(gc.colors * gain * g * k), 0, 255).astype(np.uint8) for g in st.gains]
            gc = gc._replace(lit=lit)
            self._ground[p.name] = gc
        return gc

    def _combined_ground(self, scene: sc.Scene) -> list:
        """scene.ground then the scenery's ground, one list kept while neither changes."""
        extra = scene.scenery.ground if scene.scenery is not None else []
        key = (id(scene.ground), len(scene.ground), id(extra), len(extra))
        if self._ground_list is None or self._ground_list[0] != key:
            self._ground_list = (key, list(scene.ground) + list(extra))
        return self._ground_list[1]

    def render(
        self, scene: sc.Scene, ego_x: float, ego_y: float, ego_yaw: float, ego_box_id: int | None = None,
        weather: wx.WeatherPreset | None = None,
    ) -> np.ndarray:
        """Image of the scene from the camera of an ego at (ego_x, ego_y) [m], heading ego_yaw [rad],
        in a weather preset (default ClearNoon).

        ego_box_id: index (>= 0) in scene.boxes of the ego's own box, which is not drawn. Any box that
        contains the camera is skipped as well (the camera would be inside it).
        """
        cfg = self.cfg
        st = self.style(weather or wx.PRESETS[0])
        pose = camera_pose(cfg, ego_x, ego_y, ego_yaw)
        h32 = _mix32(scene.seed, scene.tick, 0x51)
        level = h32 % len(st.gains) if cfg.exposure_jitter > 0 else len(st.gains) // 2
        img = np.empty((cfg.height, cfg.width, 3), np.uint8)
        hv = self._hv
        if hv:
            c0 = int(((ego_yaw - math.radians(cfg.fov_deg) / 2) / (2 * math.pi)) % 1.0 * st.n_pan) % st.n_pan
            img[:hv] = st.skies[level][:, c0 : c0 + cfg.width]
        if hv < cfg.height:
            img[hv:] = st.grass[level]
        ground = self._combined_ground(scene)
        if ground:
            self._draw_ground(img, pose, self._ground_cache(ground, st), level)
        for r0, r1, a in st.fog_bands:
            cv2.addWeighted(img[r0:r1], 1.0 - a, st.fog_img[r0:r1], a, 0.0, dst=img[r0:r1])
        if st.beam is not None:
            r0, add = st.beam
            cv2.add(img[r0:], add, dst=img[r0:])
        if scene.boxes or scene.lights or scene.signs or scene.scenery is not None:
            self._draw_objects(img, pose, scene, ego_box_id, st, st.gains[level])
        if st.rain is not None:
            off = (scene.tick * 23) % cfg.height
            cv2.add(img, st.rain[off : off + cfg.height], dst=img)
        if st.preset.glare > 0:
            facing = math.cos(ego_yaw - math.radians(st.preset.sun_azimuth))
            if facing > 0.5:
                k = ((facing - 0.5) / 0.5) ** 2
                cv2.add(img, tuple(float(v) for v in st.glare_rgb * k) + (0.0,), dst=img)
        if st.noise_mean > 0:
            dy, dx = (h32 >> 8) % 16, (h32 >> 16) % 16
            cv2.add(img, st.noise[dy : dy + cfg.height, dx : dx + cfg.width], dst=img)
            cv2.subtract(img, (st.noise_mean,) * 3 + (0.0,), dst=img)
        if cfg.motion_blur > 0 and scene.ego_speed > 0.5:
            z = 1.0 + cfg.motion_blur * scene.ego_speed / 100.0
            cx, cy = cfg.width / 2.0, cfg.horizon_v
            m = np.array([[z, 0.0, cx * (1 - z)], [0.0, z, cy * (1 - z)]])
            zoom = cv2.warpAffine(img, m, (cfg.width, cfg.height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            cv2.addWeighted(img, 0.5, zoom, 0.5, 0.0, dst=img)
        return img

    def _pixels(self, pc: np.ndarray) -> np.ndarray:
        """_fixed(camera_to_pixels(cfg, pc)) for camera-frame points (N, 3), up to rounding; depths
        below the near plane are taken as on it (callers only use points in front of it)."""
        inv = np.maximum(pc[:, 2:3], NEAR_PLANE)
        np.divide(self._f16, inv, out=inv)
        q = pc[:, :2] * inv
        q += self._c16
        np.maximum(q, -_COORD_LIMIT * _SCALE, out=q)
        np.minimum(q, _COORD_LIMIT * _SCALE, out=q)
        np.rint(q, out=q)
        return q.astype(np.int32)

    # Ground ------------------------------------------------------------------------------------

    def _draw_ground(self, img: np.ndarray, pose: CameraPose, gc: _GroundCache, level: int) -> None:
        # Culling by bounding circle against the view frustum and by box distance against the
        # range, the transform, the near-plane clip, the projection and the fill: one compiled call.
        if len(gc.order):
            raster.draw_ground(img, gc.verts, gc.starts, gc.lens, gc.centre, gc.bb_min, gc.bb_max, gc.reach,
                               gc.lit[level], gc.order, pose.position, pose.rotation, self._planes,
                               self._max_range2, self._cam)

    # Boxes, light heads, signs -----------------------------------------------------------------

    def _actor_parts(self, scene: sc.Scene, boxes: list, eye: np.ndarray, fwd: np.ndarray) -> tuple:
        """Rows (features 1, x, y, z0, L, W, H, yaw), albedo, entity index, decals, of the actors
        near enough and not behind the camera."""
        looks, sel = [], []
        ex, ey = float(eye[0]), float(eye[1])
        fx, fy = float(fwd[0]), float(fwd[1])
        lim = self.cfg.max_range
        for i, b in enumerate(boxes):
            aid = b.actor_id if b.actor_id >= 0 else 1_000_000 + i
            lk = ap.look_for(scene.seed, aid, b.kind, b.length, b.width, b.height)
            dx, dy = b.x - ex, b.y - ey
            if dx * fx + dy * fy < -lk.radius or dx * dx + dy * dy > (lim + lk.radius) ** 2:
                continue
            looks.append(lk)
            sel.append(i)
        if not looks:
            return None
        key = tuple(map(id, looks))
        hit = self._looks.get(key)  # (looks, packed): holding the looks keeps their ids unique
        packed = hit[1] if hit is not None else None
        if packed is None:
            if len(self._looks) > 256:
                self._looks.clear()
            counts = np.array([len(lk.parts) for lk in looks])
            first = np.cumsum(counts) - counts
            dcounts = [len(lk.decal_part) for lk in looks]
            packed = (
                np.concatenate([lk.parts for lk in looks]), np.concatenate([lk.albedo for lk in looks]),
                np.repeat(np.arange(len(looks)), counts), counts,
                np.concatenate([lk.decal_part + f for lk, f in zip(looks, first.tolist())]),
                np.concatenate([lk.decal_face for lk in looks]), np.concatenate([lk.decal_uv for lk in looks]),
                np.concatenate([lk.decal_albedo for lk in looks]), np.concatenate([lk.decal_role for lk in looks]),
                np.repeat(np.arange(len(looks)), dcounts))
            self._looks[key] = (tuple(looks), packed)
        parts, albedo, owner, counts, d_row, d_face, d_uv, d_alb, d_role, d_owner = packed
        pose = np.array([(boxes[i].x, boxes[i].y, boxes[i].yaw) for i in sel])
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        bx, by, c, s, yaw = (np.repeat(v, counts) for v in (pose[:, 0], pose[:, 1], c, s, pose[:, 2]))
        rows = np.empty((len(parts), 8))
        rows[:, 0] = 1.0
        rows[:, 1] = bx + parts[:, 0] * c - parts[:, 1] * s
        rows[:, 2] = by + parts[:, 0] * s + parts[:, 1] * c
        rows[:, 3:7] = parts[:, 2:6]
        rows[:, 7] = yaw
        flags = [(boxes[i].brake, boxes[i].indicator) for i in sel]
        return rows, albedo, owner, (d_row, d_face, d_uv, d_alb, d_role, d_owner), flags

    def _scenery_near(self, sn, eye: np.ndarray, fwd: np.ndarray):
        """The scenery's rows (features), albedo, object ids and decals within reach of the camera,
        kept while the camera stays within SCENERY_SLACK / 2 of where they were chosen and turns
        less than 0.15 rad (the choice has SCENERY_SLACK [m] to spare each way)."""
        c = self._scenery_sel
        if c is not None and c[0] is sn and float(np.hypot(*(eye[:2] - c[1]))) < SCENERY_SLACK / 2 \
                and float(fwd @ c[2]) > math.cos(0.15):
            return c[3]
        rel = sn.rows[:, :2] - eye[:2]
        near = (np.hypot(rel[:, 0], rel[:, 1]) - sn.radius <= self.cfg.scenery_range + SCENERY_SLACK) \
            & (rel @ fwd >= -sn.radius - SCENERY_SLACK)
        sel = None
        if near.any():
            idx = np.flatnonzero(near)
            rows = np.empty((len(idx), 8))
            rows[:, 0] = 1.0
            rows[:, 1:] = sn.rows[idx]
            ent = sn.entity[idx]
            remap = np.cumsum(near) - 1
            dm = near[sn.decal_row]
            sel = (rows, sn.albedo[idx], ent, int(ent.max()) + 1, remap[sn.decal_row[dm]], sn.decal_face[dm],
                   sn.decal_uv[dm], sn.decal_albedo[dm], sn.decal_role[dm])
        self._scenery_sel = (sn, eye[:2].copy(), fwd.copy(), sel)
        return sel

    def _draw_objects(self, img: np.ndarray, pose: CameraPose, scene: sc.Scene, ego_box_id: int | None,
                      st: _Style, gain: float) -> None:
        eye, rot = pose
        boxes = list(scene.boxes)
        if ego_box_id is not None and 0 <= ego_box_id < len(boxes):
            del boxes[ego_box_id]
        fwd = rot[2, :2] / max(float(np.hypot(*rot[2, :2])), 1e-9)
        rows_l, alb_l, ent_l, dec_l = [], [], [], []
        n_ent, flags = 0, []
        act = self._actor_parts(scene, boxes, eye, fwd) if boxes else None
        if act is not None:
            rows, albedo, owner, dec, flags = act
            rows_l.append(rows)
            alb_l.append(albedo)
            ent_l.append(owner)
            dec_l.append((0, dec[0], dec[1], dec[2], dec[3], dec[4], dec[5]))
            n_ent = len(flags)
        n_act_rows = sum(len(r) for r in rows_l)
        sn = scene.scenery
        if sn is not None and len(sn.rows):
            sel = self._scenery_near(sn, eye, fwd)
            if sel is not None:
                rows, alb, ent_s, n_ent_s, d_row, d_face, d_uv, d_alb, d_role = sel
                rows_l.append(rows)
                alb_l.append(alb)
                ent_l.append(ent_s + n_ent)
                n_ent += n_ent_s
                dec_l.append((n_act_rows, d_row, d_face, d_uv, d_alb, d_role, None))
        n_solid = sum(len(r) for r in rows_l)
        lights, signs = scene.lights, scene.signs
        extra = []
        for lh in lights:
            extra.append((1.0, lh.x, lh.y, lh.z - HOUSING_HEIGHT / 2, HOUSING_DEPTH, HOUSING_WIDTH, HOUSING_HEIGHT, lh.yaw))
        for sg in signs:
            extra.append((1.0, sg.x, sg.y, 0.0, SIGN_POST_WIDTH, SIGN_POST_WIDTH, max(sg.z - SIGN_APOTHEM, 0.0), sg.yaw))
        if extra:
            rows_l.append(np.array(extra))
            alb = np.empty((len(extra), 6, 3))
            alb[: len(lights)] = COLOR_HOUSING
            alb[len(lights):] = COLOR_POST
            alb_l.append(alb)
            ent_l.append(np.arange(n_ent, n_ent + len(extra)))
        if not rows_l:
            return
        a = np.concatenate(rows_l) if len(rows_l) > 1 else rows_l[0]
        albedo = np.concatenate(alb_l) if len(alb_l) > 1 else alb_l[0]
        ent = np.concatenate(ent_l) if len(ent_l) > 1 else ent_l[0]
        nl = len(lights)
        # Culling (range, behind, frustum, size), corners in the camera frame, faces towards the
        # eye, shading and fog, and the painter's order (objects far to near by their first row's
        # distance, rows in order): one compiled pass over all rows.
        prm = np.array([self.cfg.max_range + 15.0, self._f, LOD_PX, st.ambient, st.sun, st.fog_max, st.visibility,
                        gain, HOUSING_DEPTH / 2 + 0.01])
        at, pts_k, vis_k, shaded, light, fog, dist, dot, order = raster.prepare_solids(
            np.ascontiguousarray(a), np.ascontiguousarray(albedo), ent.astype(np.int64), eye, rot, self._planes, prm,
            st.sun_dir, st.tint, np.asarray(st.fog_rgb, float))
        if not len(order):
            return
        dec = self._decal_arrays(dec_l)
        nk = len(order)
        ex_n = np.zeros(nk + 1, np.int64)
        ex_pts, ex_counts, ex_cols = [], [], []
        ex_rows = []
        for j in range(nl):
            r = n_solid + j
            k = int(at[r])
            if k >= 0:
                z = float(pts_k[k, 8, 2])
                lamp = self._lamp(lights[j], float(dot[k]), z, st, float(dist[k]))
                if lamp is not None:
                    u, v = raster._to_px(*pts_k[k, 8].tolist(), self._cam)
                    ex_rows.append((k, [(u, v), (lamp[0], 0)], 0, lamp[1]))
        for j in range(len(signs)):
            r = n_solid + nl + j
            k = int(at[r])
            if k >= 0:
                for poly, col in self._sign_plates(pose, signs[j], st, gain, float(fog[k])):
                    ex_rows.append((k, poly, len(poly), col))
        ex_rows.sort(key=operator.itemgetter(0))  # stable: a row's items keep their order
        for k, poly, n, col in ex_rows:
            ex_n[k + 1] += 1
            ex_pts.extend(poly)
            ex_counts.append(n)
            ex_cols.append(col)
        ex_start = np.cumsum(ex_n)
        sizes = [2 if n == 0 else n for n in ex_counts]
        ex_off = np.zeros(nk, np.int64)
        if ex_rows:
            kk = np.array([e[0] for e in ex_rows])
            cum = np.cumsum([0] + sizes)
            ex_off[kk[::-1]] = cum[:-1][::-1]  # first item of each row
        if flags:
            fl = np.array(flags, dtype=np.int64).reshape(-1, 2)
            brake, ind = fl[:, 0] > 0, fl[:, 1]
        else:
            brake, ind = np.zeros(1, bool), np.zeros(1, np.int64)
        state = np.array([st.preset.night, (scene.time % _BLINK) < _BLINK / 2, (scene.time % _FLASH) < _FLASH / 2,
                          gain], float)
        raster.draw_solids(
            img, order, pts_k, vis_k, shaded,
            at[dec[0]], dec[1], dec[2], dec[3], dec[4], dec[5], light, fog, brake, ind, state, _EM_RGB,
            np.asarray(st.fog_rgb, float), ex_start, ex_off, np.array(ex_pts, np.float64).reshape(-1, 2),
            np.array(ex_counts, np.int64), np.array(ex_cols, np.uint8).reshape(-1, 3), self._cam, _LOD)

    def _decal_arrays(self, dec_l: list) -> tuple:
        """The frame's decals as single arrays (row, face, uv, albedo, role, owner actor or -1),
        from [(row offset, row, face, uv, albedo, role, owner or None)], kept while the arrays
        they come from are the same (the actors' looks, the scenery's selection)."""
        key = tuple(id(x) if isinstance(x, np.ndarray) else x for d in dec_l for x in d)
        c = self._dec_cache
        if c is not None and c[0] == key:
            return c[2]
        parts = [(d[1] + d[0], d[2], d[3], d[4], d[5], d[6] if d[6] is not None else np.full(len(d[1]), -1))
                 for d in dec_l]
        if parts:
            out = tuple(np.ascontiguousarray(np.concatenate([d[i] for d in parts])) for i in range(6))
        else:
            out = (np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros((0, 4)), np.zeros((0, 3)),
                   np.zeros(0, np.intp), np.zeros(0, np.intp))
        self._dec_cache = (key, dec_l, out)  # dec_l holds the arrays, so their ids stay unique
        return out

    def _lamp(self, lh: sc.LightHead, dot: float, z: float, st: _Style, dist: float) -> tuple | None:
        """None, or the (radius in fixed point, colour) of a light's lit lamp. dot: light
        forward . (lamp - eye); z: the lamp's depth."""
        # Lit lamp only when it faces the camera: dot(light forward, camera -> lamp) < 0.
        if dot >= 0.0 or z < NEAR_PLANE:
            return None
        radius = max(LAMP_MIN_RADIUS_PX, self._f * LAMP_RADIUS / z)
        rgb = np.array(sc.LIGHT_RGB.get(lh.state, (255, 255, 255)), float)
        fk = 0.3 * st.fog_max * (1.0 - math.exp(-dist / st.visibility))
        c = tuple(int(v) for v in np.clip(np.rint(rgb * (1 - fk) + st.fog_rgb * fk), 0, 255))
        return round(radius * _SCALE), c

    def _sign_plates(self, pose: CameraPose, sg: sc.Sign, st: _Style, gain: float, fog: float) -> list:
        """[(fixed-point polygon, colour)] of a sign's plates, back to front."""
        fwd = np.array([math.cos(sg.yaw), math.sin(sg.yaw), 0.0])
        centre = np.array([sg.x, sg.y, sg.z]) + fwd * (SIGN_POST_WIDTH / 2 + 0.01)
        facing = float(fwd @ (pose.position - centre)) > 0.0
        lit = self._light(st, np.array(0.0), np.array(0.5))[0] * gain
        plates = ((SIGN_APOTHEM, COLOR_SIGN_RIM), (SIGN_APOTHEM * 0.85, COLOR_SIGN_RED)) if facing \
            else ((SIGN_APOTHEM, COLOR_SIGN_BACK),)
        out = []
        for apothem, color in plates:
            clipped = clip_near(to_camera_frame(pose, _octagon(centre, sg.yaw, apothem)))
            if clipped is not None:
                v = np.array(color) * lit * (1 - fog) + st.fog_rgb * gain * fog
                out.append((self._pixels(clipped).tolist(), tuple(int(x) for x in np.clip(np.rint(v), 0, 255))))
        return out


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
