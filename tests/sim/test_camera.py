"""Front camera and bird's-eye view: projection by hand, rendering checks, patch masks."""
from __future__ import annotations

import math

import numpy as np
import pytest

from eta_bench.sim import scene as sc
from eta_bench.sim.bev import BevConfig, BirdsEye, draw_path, world_to_bev
from eta_bench.sim.camera import (
    NEAR_PLANE,
    Camera,
    CameraConfig,
    benchmark_scene,
    camera_pose,
    clip_near,
    patch_grid,
    points_to_patch_mask,
    project,
)

CFG = CameraConfig()
IDEAL = CameraConfig(noise=0.0, exposure_jitter=0.0)  # no sensor noise: exact pixel comparisons
F = 128.0 / math.tan(math.radians(50.0))  # (W/2) / tan(fov/2) for the defaults [px]
P = math.radians(4.0)  # default pitch [rad]
H = 1.6  # default mount height [m]
MX = 1.5  # default mount offset [m]
LAMP_TOL = 64  # [DN] a lamp's pixel after haze, exposure and sensor noise is within this of its colour


def road_strip(x0: float, x1: float, half_width: float = 6.0, step: float = 5.0) -> sc.GroundPolygon:
    xs = np.arange(x0, x1 + 1e-9, step)
    left = np.stack([xs, np.full_like(xs, -half_width)], axis=1)
    right = np.stack([xs, np.full_like(xs, half_width)], axis=1)
    return sc.GroundPolygon(np.vstack([left, right[::-1]]), sc.COLOR_ROAD, sc.LAYER_ROAD)


def count_color(img: np.ndarray, color, tol: int = 0) -> int:
    """Pixels within `tol` of `color` in every channel."""
    d = np.abs(img.astype(np.int16) - np.array(color, dtype=np.int16))
    return int((d.max(axis=2) <= tol).sum())


def count_red(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(np.int16) for i in range(3))
    return int(((r > 120) & (r - g > 70) & (r - b > 70)).sum())


# Projection ----------------------------------------------------------------------------------


def test_focal_and_horizon_by_hand():
    assert CFG.focal_px == pytest.approx(F)
    assert CFG.horizon_v == pytest.approx(64.0 - F * math.tan(P))


def test_point_at_camera_height_straight_ahead_is_centre_column_on_horizon():
    uv, depth = project(CFG, 0.0, 0.0, 0.0, np.array([[MX + 50.0, 0.0, H]]))
    # Forward 50 m at camera height: camera-frame y = -50 sin p, z = 50 cos p.
    assert uv[0, 0] == pytest.approx(128.0)
    assert uv[0, 1] == pytest.approx(64.0 - F * math.tan(P))
    assert depth[0] == pytest.approx(50.0 * math.cos(P))


@pytest.mark.parametrize("d", [3.0, 10.0, 25.0])
def test_ground_point_ahead(d):
    uv, depth = project(CFG, 0.0, 0.0, 0.0, np.array([[MX + d, 0.0]]))
    # The ray to the point is atan(h/d) below the horizontal, i.e. atan(h/d) - p below the axis.
    assert uv[0, 0] == pytest.approx(128.0)
    assert uv[0, 1] == pytest.approx(64.0 + F * math.tan(math.atan(H / d) - P))
    assert depth[0] == pytest.approx(d * math.cos(P) + H * math.sin(P))


def test_rotated_ego_and_right_is_positive_u():
    # Heading +y (yaw = 90 deg): forward = (0, 1), right = (-1, 0).
    yaw = math.pi / 2
    pts = np.array([[0.0, MX + 20.0, H], [-3.0, MX + 20.0, H]])
    uv, depth = project(CFG, 0.0, 0.0, yaw, pts)
    assert uv[0, 0] == pytest.approx(128.0)
    assert uv[1, 0] == pytest.approx(128.0 + F * 3.0 / (20.0 * math.cos(P)))
    assert uv[1, 1] == pytest.approx(uv[0, 1])
    pos, rot = camera_pose(CFG, 0.0, 0.0, yaw)
    np.testing.assert_allclose(pos, [0.0, MX, H], atol=1e-12)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)


def test_points_behind_have_nonpositive_depth_and_nan_uv():
    uv, depth = project(CFG, 0.0, 0.0, 0.0, np.array([[-10.0, 0.0, 1.0], [MX, 2.0, H]]))
    assert np.all(depth <= 0.0)
    assert np.isnan(uv).all()
    uv, depth = project(CFG, 0.0, 0.0, 0.0, np.array([[-10.0, 0.0], [0.0, 5.0]]))  # ground points
    assert np.all(depth <= 0.0)


def test_points_shape_checked():
    with pytest.raises(ValueError):
        project(CFG, 0.0, 0.0, 0.0, np.zeros((3, 4)))


def test_config_validation_and_dict():
    with pytest.raises(ValueError, match="fov_deg"):
        CameraConfig(fov_deg=170.0)
    with pytest.raises(ValueError, match="width"):
        CameraConfig(width=0)
    with pytest.raises(ValueError, match="height"):
        CameraConfig(height=-5)
    assert CameraConfig(**CFG.to_dict()) == CFG
    with pytest.raises(ValueError, match="metres_per_px"):
        BevConfig(metres_per_px=0.0)


def test_clip_near_nonconvex():
    # A U shape whose two arms reach behind the near plane.
    u = np.array([[0, 0, -2], [1, 0, -2], [1, 0, 5], [2, 0, 5], [2, 0, -2], [3, 0, -2], [3, 0, 8], [0, 0, 8]], float)
    out = clip_near(u)
    assert out is not None and np.all(out[:, 2] >= NEAR_PLANE - 1e-12)
    assert clip_near(u - [0, 0, 20]) is None
    np.testing.assert_array_equal(clip_near(u + [0, 0, 10]), u + [0, 0, 10])


# Patch mask ----------------------------------------------------------------------------------


def test_patch_mask_of_ground_line_ahead():
    assert patch_grid(CFG, 16) == (8, 16)
    d = np.arange(10.0, 61.0, 2.0)
    # 0.5 m right of the centre line: u = 128 + f 0.5 / z is in (128, 144), patch column 8.
    pts = np.stack([MX + d, np.full_like(d, 0.5)], axis=1)
    behind = np.array([[-5.0, 0.5], [MX + 0.1, 0.5]])  # behind / inside the near plane
    mask = points_to_patch_mask(CFG, (0.0, 0.0, 0.0), np.vstack([pts, behind]), patch=16)
    assert mask.shape == (8, 16) and mask.dtype == np.uint8
    rows = {int((64.0 + F * math.tan(math.atan(H / di) - P)) // 16) for di in d}
    expected = np.zeros_like(mask)
    expected[sorted(rows), 8] = 1
    np.testing.assert_array_equal(mask, expected)


# Rendering -----------------------------------------------------------------------------------


def test_red_light_20m_ahead_is_red_at_its_pixel():
    scene = sc.Scene(lights=[sc.LightHead(MX + 20.0, 0.0, 5.0, math.pi, "red")])
    img = Camera().render(scene, 0.0, 0.0, 0.0)
    uv, _ = project(CFG, 0.0, 0.0, 0.0, np.array([[MX + 20.0, 0.0, 5.0]]))
    c, r = int(uv[0, 0]), int(uv[0, 1])
    window = img[r - 1 : r + 2, c - 1 : c + 2]
    assert count_color(window, sc.LIGHT_RGB["red"], LAMP_TOL) >= 4
    assert count_color(img, sc.LIGHT_RGB["red"], LAMP_TOL) >= 6


@pytest.mark.parametrize("lateral", [0.0, 1.5, 3.0, -3.0])
def test_default_config_light_30m_shows_its_colour(lateral):
    for state, other in (("red", "green"), ("green", "red")):
        scene = sc.Scene(lights=[sc.LightHead(30.0, lateral, 5.0, math.pi, state)])
        img = Camera().render(scene, 0.0, 0.0, 0.0)
        assert count_color(img, sc.LIGHT_RGB[state], LAMP_TOL) >= 6
        assert count_color(img, sc.LIGHT_RGB[other], LAMP_TOL) == 0


def test_light_facing_away_shows_no_lamp():
    scene = sc.Scene(lights=[sc.LightHead(30.0, 0.0, 5.0, 0.0, "red")])
    img = Camera().render(scene, 0.0, 0.0, 0.0)
    assert count_color(img, sc.LIGHT_RGB["red"], LAMP_TOL) == 0


def test_stop_sign_only_from_the_front():
    ahead = sc.Scene(signs=[sc.Sign(20.0, 3.0, math.pi)])
    away = sc.Scene(signs=[sc.Sign(20.0, 3.0, 0.0)])
    assert count_red(Camera().render(ahead, 0.0, 0.0, 0.0)) >= 4
    assert count_red(Camera().render(away, 0.0, 0.0, 0.0)) == 0


def test_box_ahead_occludes_road_and_right_is_right():
    road = road_strip(-20.0, 100.0, half_width=8.0)
    cam = Camera(IDEAL)
    target = np.array([[MX + 15.0, 0.0, 0.75], [MX + 15.0, 2.5, 0.75]])
    uv, _ = project(CFG, 0.0, 0.0, 0.0, target)
    (c0, r0), (c1, r1) = uv.astype(int)
    empty = cam.render(sc.Scene(ground=[road]), 0.0, 0.0, 0.0)
    assert tuple(empty[r0, c0]) == tuple(empty[r1, c1])  # both on the road
    box = sc.Box(MX + 15.0 + 2.25, 2.5, 0.0, 4.5, 1.8, 1.5, (200, 0, 0), kind="wall")
    img = cam.render(sc.Scene(ground=[road], boxes=[box]), 0.0, 0.0, 0.0)
    # The box stands to the right (y = +2.5 m) and covers its pixel; the road ahead stays road.
    assert tuple(img[r1, c1]) != tuple(empty[r1, c1])
    assert tuple(img[r0, c0]) == tuple(empty[r0, c0])
    assert c1 > 128


def test_ego_box_and_enclosing_box_are_skipped():
    road = road_strip(-20.0, 100.0)
    plain = Camera().render(sc.Scene(ground=[road]), 0.0, 0.0, 0.0)
    ego = sc.Box(0.0, 0.0, 0.0, 4.6, 1.9, 1.5, (255, 0, 255), kind="wall")
    # The camera (1.5 m ahead, 1.6 m up) is just above this box: only ego_box_id hides its roof.
    img = Camera().render(sc.Scene(ground=[road], boxes=[ego]), 0.0, 0.0, 0.0, ego_box_id=0)
    assert np.array_equal(img, plain)
    img = Camera().render(sc.Scene(ground=[road], boxes=[ego]), 0.0, 0.0, 0.0)
    assert not np.array_equal(img, plain)
    inside = sc.Box(0.0, 0.0, 0.0, 5.0, 2.0, 2.0, (255, 0, 255), kind="wall")
    img = Camera().render(sc.Scene(ground=[road], boxes=[inside]), 0.0, 0.0, 0.0)
    assert np.array_equal(img, plain)


def test_polygon_passing_under_camera_fills_bottom_rows():
    scene = sc.Scene(ground=[road_strip(-20.0, 80.0)])
    cam = Camera(IDEAL)
    img = cam.render(scene, 0.0, 0.0, 0.0)
    empty = cam.render(sc.Scene(), 0.0, 0.0, 0.0)
    road = img[-1, 128]
    assert np.all(img[-10:] == road) and tuple(road) != tuple(empty[-1, 128])
    assert np.array_equal(img[0], empty[0])  # the sky
    # Turned sideways the strip still only passes under the camera: no crash, road at the bottom.
    img = cam.render(scene, 10.0, 0.0, 1.2)
    assert tuple(img[-1, 128]) == tuple(road)


def test_render_is_deterministic():
    scene = benchmark_scene()
    a = Camera().render(scene, 3.0, 0.5, 0.05, ego_box_id=0)
    cam = Camera()
    cam.render(scene, 40.0, 1.0, -0.3, ego_box_id=0)
    b = cam.render(scene, 3.0, 0.5, 0.05, ego_box_id=0)
    assert a.shape == (128, 256, 3) and a.dtype == np.uint8
    assert a.tobytes() == b.tobytes()


# Bird's-eye view -----------------------------------------------------------------------------


def test_bev_orientation_and_path():
    cfg = BevConfig()
    # Ego heading +y: a point 10 m ahead is 40 px up, 2 m to the right (x = -2) is 8 px right.
    uv = world_to_bev(cfg, (0.0, 0.0, math.pi / 2), np.array([[0.0, 10.0], [-2.0, 0.0]]))
    np.testing.assert_allclose(uv, [[128.0, 192.0 - 40.0], [136.0, 192.0]])
    scene = sc.Scene(
        ground=[road_strip(-50.0, 100.0)],
        boxes=[sc.Box(10.0, 0.0, 0.0, 4.0, 2.0, 1.5, (200, 0, 0))],
        lights=[sc.LightHead(20.0, 4.0, 5.0, math.pi, "green")],
    )
    img = BirdsEye(cfg).render(scene, 0.0, 0.0, 0.0)
    assert img.shape == (256, 256, 3)
    assert tuple(img[192 - 40, 128]) == (200, 0, 0)
    assert tuple(img[192 - 80, 128 + 16]) == sc.LIGHT_RGB["green"]
    assert tuple(img[192, 128]) == sc.COLOR_ROAD
    draw_path(img, cfg, (0.0, 0.0, 0.0), np.array([[0.0, -3.0], [30.0, -3.0]]), (255, 0, 255))
    assert count_color(img[:, 128 - 12 : 128 - 11], (255, 0, 255)) >= 100


# Renderer internals agree with the shared projection -------------------------------------------


def test_renderer_pixels_match_project():
    from eta_bench.sim.camera import _fixed, to_camera_frame

    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(1.0, 80.0, 500), rng.uniform(-40.0, 40.0, 500), rng.uniform(0.0, 6.0, 500)])
    pose = (3.0, -2.0, 0.3)
    pts[:, :2] = pts[:, :2] @ np.array([[math.cos(0.3), math.sin(0.3)], [-math.sin(0.3), math.cos(0.3)]])
    pts[:, :2] += pose[:2]
    uv, depth = project(CFG, *pose, pts)
    ok = depth > NEAR_PLANE
    cam = Camera(CFG)
    pc = to_camera_frame(camera_pose(CFG, *pose), pts[ok])
    got = cam._pixels(pc)
    want = _fixed(uv[ok])
    assert np.abs(got - want).max() <= 1  # fixed point: 1/16 px, equal up to rounding ties
    assert (got == want).mean() > 0.999
    # The compiled rasteriser's own projection (raster._to_px) is the same conversion.
    from eta_bench.sim import raster

    mine = np.array([raster._to_px(*p, cam._cam) for p in pc.tolist()])
    np.testing.assert_array_equal(mine, got)


def test_overlapping_ground_polygons_of_one_colour_fill_their_union():
    # cv2.fillPoly fills a list of polygons by the even-odd rule: batched polygons must not overlap.
    a = road_strip(0.0, 60.0, half_width=3.0)
    b = road_strip(20.0, 80.0, half_width=3.0)
    quad = np.array([[0.0, -1.0], [1.0, -1.0], [1.0, 1.0], [0.0, 1.0]])
    mark = sc.GroundPolygon(quad * [6.0, 0.5] + [6.0, 0.0], sc.COLOR_MARKING, sc.LAYER_MARKING)  # x 6..12 m
    yellow = sc.GroundPolygon(quad * [2.0, 1.0] + [8.0, 0.0], sc.COLOR_MARKING_YELLOW, sc.LAYER_MARKING)  # 8..10 m
    cam = Camera(IDEAL)
    img = cam.render(sc.Scene(ground=[a, b, mark, yellow]), 0.0, 0.0, 0.0)
    uv, _ = project(CFG, 0.0, 0.0, 0.0, np.array([[22.0, 1.5], [9.0, 0.0], [7.0, 0.0]]))
    (c0, r0), (c1, r1), (c2, r2) = uv.astype(int)
    alone = {k: Camera(IDEAL).render(sc.Scene(ground=[g]), 0.0, 0.0, 0.0) for k, g in
             (("road", a), ("yellow", yellow), ("white", mark))}
    assert tuple(img[r0, c0]) == tuple(alone["road"][r0, c0])  # inside both strips: not cancelled out
    assert tuple(img[r1, c1]) == tuple(alone["yellow"][r1, c1])  # list order kept within a layer
    assert tuple(img[r2, c2]) == tuple(alone["white"][r2, c2])
