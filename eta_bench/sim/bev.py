"""Ego-centred bird's-eye view of a `Scene` (heading up), for videos and debugging."""
from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass

import cv2
import numpy as np

from eta_bench.sim import scene as sc
from eta_bench.sim.camera import (
    COLOR_SIGN_RED,
    LAMP_MIN_RADIUS_PX,
    SHIFT,
    SIGN_APOTHEM,
    _box_corners,
    _build_ground_cache,
    _GroundCache,
    _fixed,
    _pack_boxes,
)

_SCALE = float(1 << SHIFT)
LIGHT_DOT_RADIUS = 0.6  # [m] drawn radius of a light head's dot
COLOR_BEV_BACKGROUND = sc.COLOR_GRASS


@dataclass(frozen=True)
class BevConfig:
    """Size and scale of the bird's-eye image; the ego sits on the centre column, `ego_v_frac` down."""

    width: int = 256  # [px]
    height: int = 256  # [px]
    metres_per_px: float = 0.25  # [m/px]
    ego_v_frac: float = 0.75  # ego row as a fraction of the height (3/4: more view ahead than behind)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"BevConfig.{name} must be a positive integer, got {v!r}")
        if not self.metres_per_px > 0.0:
            raise ValueError(f"BevConfig.metres_per_px must be positive, got {self.metres_per_px!r}")
        if not 0.0 <= self.ego_v_frac <= 1.0:
            raise ValueError(f"BevConfig.ego_v_frac must be in [0, 1], got {self.ego_v_frac!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def world_to_bev(cfg: BevConfig, ego_pose: tuple[float, float, float], points_xy: np.ndarray) -> np.ndarray:
    """World points (N, 2) [m] to continuous BEV pixel coordinates (N, 2) (u right, v down,
    pixel centres at integer + 0.5). ego_pose is (x [m], y [m], yaw [rad]); the ego heading points
    up the image and the ego's right is the image's right."""
    ex, ey, yaw = ego_pose
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    dx, dy = p[:, 0] - ex, p[:, 1] - ey
    fwd = dx * c + dy * s
    right = -dx * s + dy * c
    k = 1.0 / cfg.metres_per_px
    return np.stack([cfg.width / 2.0 + right * k, cfg.height * cfg.ego_v_frac - fwd * k], axis=1)


def draw_path(
    img: np.ndarray,
    cfg: BevConfig,
    ego_pose: tuple[float, float, float],
    points_xy: np.ndarray,
    color: tuple[int, int, int],
    thickness: int = 1,
    dots: bool = False,
) -> np.ndarray:
    """Overlay a polyline through world points (N, 2) [m] on a BEV image, in place (also returned).
    With dots=True each point also gets a small filled circle (waypoints)."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return img
    q = _fixed(world_to_bev(cfg, ego_pose, pts))
    color = tuple(int(v) for v in color)
    if len(q) >= 2:
        cv2.polylines(img, [q], False, color, int(thickness), cv2.LINE_8, SHIFT)
    if dots or len(q) == 1:
        r = int(round(max(1.5, thickness) * _SCALE))
        for p in q:
            cv2.circle(img, (int(p[0]), int(p[1])), r, color, -1, cv2.LINE_8, SHIFT)
    return img


class BirdsEye:
    """Renders a `Scene` top-down around an ego: ground by layer, boxes as filled rotated
    rectangles, light heads as dots of their state colour, stop signs as red octagons."""

    def __init__(self, cfg: BevConfig | None = None):
        self.cfg = cfg or BevConfig()
        self._ground: _GroundCache | None = None

    def _ground_cache(self, ground: list[sc.GroundPolygon]) -> _GroundCache:
        # Same caching rule as the camera: re-pack only when the polygon objects change.
        gc = self._ground
        if gc is None or len(gc.polys) != len(ground) or not all(map(operator.is_, gc.polys, ground)):
            gc = self._ground = _build_ground_cache(ground)
        return gc

    def render(self, scene: sc.Scene, ego_x: float, ego_y: float, ego_yaw: float) -> np.ndarray:
        """(H, W, 3) uint8 RGB view around an ego at (ego_x, ego_y) [m] heading ego_yaw [rad]."""
        cfg = self.cfg
        pose = (ego_x, ego_y, ego_yaw)
        img = np.empty((cfg.height, cfg.width, 3), dtype=np.uint8)
        img[:] = COLOR_BEV_BACKGROUND
        # Radius [m] of a circle around the ego containing the whole image: a cheap cull.
        reach = math.hypot(cfg.width, cfg.height) * cfg.metres_per_px
        if scene.ground:
            gc = self._ground_cache(scene.ground)
            ex = np.maximum(np.maximum(gc.bb_min[:, 0] - ego_x, ego_x - gc.bb_max[:, 0]), 0.0)
            ey = np.maximum(np.maximum(gc.bb_min[:, 1] - ego_y, ego_y - gc.bb_max[:, 1]), 0.0)
            near = ex * ex + ey * ey <= reach * reach
            q = _fixed(world_to_bev(cfg, pose, gc.verts))
            for i in gc.order.tolist():
                if near[i]:
                    s = int(gc.starts[i])
                    cv2.fillPoly(img, [q[s : s + int(gc.lens[i])]], gc.colors[i].tolist(), cv2.LINE_8, SHIFT)
        if scene.boxes:
            b = _pack_boxes([(o.x, o.y, o.yaw, o.length, o.width, o.height, o.z0, o.color) for o in scene.boxes])
            foot = _box_corners(b)[:, :4, :2]  # (B, 4, 2) footprint
            q = _fixed(world_to_bev(cfg, pose, foot.reshape(-1, 2))).reshape(-1, 4, 2)
            # Lower boxes first so that taller ones (seen from above) cover them.
            for k in np.argsort(b.z0 + b.height, kind="stable"):
                cv2.fillConvexPoly(img, q[k], tuple(int(v) for v in scene.boxes[k].color), cv2.LINE_8, SHIFT)
        k = 1.0 / cfg.metres_per_px
        for sg in scene.signs:
            uv = world_to_bev(cfg, pose, [(sg.x, sg.y)])[0]
            r = max(3.0, SIGN_APOTHEM * k) / math.cos(math.pi / 8)
            ang = math.pi / 8 + np.arange(8) * (math.pi / 4)
            octo = uv + r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
            cv2.fillConvexPoly(img, _fixed(octo), COLOR_SIGN_RED, cv2.LINE_8, SHIFT)
        for lh in scene.lights:
            q1 = _fixed(world_to_bev(cfg, pose, [(lh.x, lh.y)]))[0]
            r = max(LAMP_MIN_RADIUS_PX, LIGHT_DOT_RADIUS * k)
            color = sc.LIGHT_RGB.get(lh.state, (255, 255, 255))
            cv2.circle(img, (int(q1[0]), int(q1[1])), int(round(r * _SCALE)), color, -1, cv2.LINE_8, SHIFT)
        return img
