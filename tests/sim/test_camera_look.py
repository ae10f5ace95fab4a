"""Camera v2: looks that do not give the class away, lamps, weather presets, scenery, determinism."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from eta_bench.scenarios.gym import make_env, make_type_env
from eta_bench.scenarios.registry import ScenarioError
from eta_bench.sim import appearance as ap
from eta_bench.sim import scene as sc
from eta_bench.sim import scenery
from eta_bench.sim import weather as wx
from eta_bench.sim.camera import Camera, CameraConfig, project

CFG = CameraConfig()
MX = 1.5  # default mount offset [m]
LAMP_TOL = 64  # [DN] a lamp's pixel after fog, exposure and sensor noise is within this of its colour


def near(img: np.ndarray, color, tol: int) -> np.ndarray:
    d = np.abs(img.astype(np.int16) - np.array(color, dtype=np.int16))
    return d.max(axis=2) <= tol


def box_window(box: sc.Box, ego=(0.0, 0.0, 0.0), cfg: CameraConfig = CFG) -> tuple[slice, slice] | None:
    """Image rows and columns of the bounding rectangle of a box's projected corners."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    pts = []
    for dx in (-0.5, 0.5):
        for dy in (-0.5, 0.5):
            for z in (box.z0, box.z0 + box.height):
                x = box.x + dx * box.length * c - dy * box.width * s
                y = box.y + dx * box.length * s + dy * box.width * c
                pts.append((x, y, z))
    uv, depth = project(cfg, *ego, np.array(pts))
    if not (depth > 0.5).all():
        return None
    c0, r0 = np.floor(uv.min(axis=0)).astype(int)
    c1, r1 = np.ceil(uv.max(axis=0)).astype(int)
    c0, c1 = max(c0, 0), min(c1, cfg.width)
    r0, r1 = max(r0, 0), min(r1, cfg.height)
    if c1 - c0 < 2 or r1 - r0 < 2:
        return None
    return slice(r0, r1), slice(c0, c1)


def street(weather="ClearNoon"):
    """The ground and scenery of a real urban route, with its actors removed."""
    env = make_type_env("SequentialLaneChange", seed=3)
    env.reset(seed=3)
    scene = env.world.scene()
    return dataclasses.replace(scene, boxes=[], lights=[], signs=[]), env


# Looks -----------------------------------------------------------------------------------------


def test_look_is_seeded_by_route_seed_and_actor_id_not_kind():
    a = ap.look_for(5, 12, "vehicle", 4.6, 1.9, 1.5)
    b = ap.look_for(5, 12, "parked", 4.6, 1.9, 1.5)
    assert np.array_equal(a.albedo[0], b.albedo[0])  # parked and moving cars: one palette
    paints = {tuple(ap.look_for(5, i, "vehicle", 4.6, 1.9, 1.5).albedo[0, 0].round(-1)) for i in range(60)}
    assert len(paints) >= 8
    people = [ap.look_for(9, i, "pedestrian", 0.6, 0.6, 1.8) for i in range(30)]
    assert all(len(p.parts) == 3 for p in people)  # legs, torso, head
    assert len({tuple(p.albedo[1, 0]) for p in people}) >= 10  # varied clothing
    bike = ap.look_for(1, 2, "bicycle", 1.8, 0.6, 1.6)
    assert len(bike.parts) == 4  # frame and rider
    cone = ap.look_for(1, 3, "cone", 0.5, 0.5, 0.8)
    assert (cone.decal_albedo == ap.BAND).all(axis=1).sum() >= 4  # reflective bands
    em = ap.look_for(1, 4, "emergency", 6.0, 2.2, 2.2)
    assert {ap.BAR_A, ap.BAR_B} <= set(em.decal_role.tolist())  # a light bar


def _car_ahead(dist: float, brake: bool = False, yaw: float = 0.0, actor_id: int = 3) -> sc.Box:
    return sc.Box(MX + dist + 2.3, 0.0, yaw, 4.6, 1.9, 1.5, (0, 0, 0), kind="vehicle", actor_id=actor_id,
                  brake=brake)


def test_brake_lights_lit_only_when_braking():
    base, _ = street()
    brake_rgb = ap.EMISSIVE_RGB["brake"]
    counts = {}
    for brake in (False, True):
        box = _car_ahead(12.0, brake)
        img = Camera().render(dataclasses.replace(base, boxes=[box]), 0.0, 0.0, 0.0)
        rows, cols = box_window(box)
        counts[brake] = int(near(img[rows, cols], brake_rgb, 40).sum())
    assert counts[True] >= 6 and counts[False] == 0


def test_world_sets_brake_flag_from_speed_change():
    env = make_type_env("SequentialLaneChange", seed=3)
    env.reset(seed=3)
    w = env.world
    car = next(v for v in w.road.vehicles if v is not w.ego)
    car.speed = 8.0
    w.scene()
    w.tick += 1
    car.speed = 7.5  # -0.5 m/s in one 0.05 s tick: 10 m/s2
    box = next(b for b in w.scene().boxes if b.actor_id == car.actor_id)
    assert box.brake
    w.tick += 1
    box = next(b for b in w.scene().boxes if b.actor_id == car.actor_id)
    assert not box.brake  # steady speed


def test_car_at_night_visible_by_its_lights_from_30m():
    base, _ = street()
    night = wx.preset("ClearNight")
    empty = Camera().render(base, 0.0, 0.0, 0.0, weather=night)
    for yaw, lamp in ((0.0, "tail"), (math.pi, "head")):  # driving away, and oncoming
        box = _car_ahead(30.0, yaw=yaw)
        img = Camera().render(dataclasses.replace(base, boxes=[box]), 0.0, 0.0, 0.0, weather=night)
        rows, cols = box_window(box)
        lit = near(img[rows, cols], ap.EMISSIVE_RGB[lamp], 60)
        assert lit.sum() >= 4, lamp
        assert near(empty[rows, cols], ap.EMISSIVE_RGB[lamp], 60).sum() == 0
        # Without lamps (by day) the same car at night is near black: the lights make it visible.
        assert img[rows, cols].max() > empty[rows, cols].max() + 100


@pytest.mark.parametrize("name", wx.NAMES)
def test_red_light_readable_at_30m_in_every_preset(name):
    base, _ = street()
    lh = sc.LightHead(MX + 30.0, 2.0, 5.0, math.pi, "red")
    img = Camera().render(dataclasses.replace(base, lights=[lh]), 0.0, 0.0, 0.0, weather=wx.preset(name))
    red = near(img, sc.LIGHT_RGB["red"], LAMP_TOL)
    uv, _ = project(CFG, 0.0, 0.0, 0.0, np.array([[lh.x, lh.y, lh.z]]))
    c, r = uv[0].astype(int)
    assert red[r - 3 : r + 4, c - 3 : c + 4].sum() >= 6
    other = near(img, sc.LIGHT_RGB["green"], LAMP_TOL) | near(img, sc.LIGHT_RGB["yellow"], LAMP_TOL)
    assert other[r - 3 : r + 4, c - 3 : c + 4].sum() == 0


def test_presets_differ_and_night_is_dark():
    base, _ = street()
    imgs = {n: Camera().render(base, 0.0, 0.0, 0.0, weather=wx.preset(n)) for n in wx.NAMES}
    means = {n: float(im.mean()) for n, im in imgs.items()}
    assert means["ClearNight"] < 0.4 * means["ClearNoon"]
    assert imgs["FoggyNoon"][:40].std() < imgs["ClearNoon"][:40].std()  # fog hides the far street
    names = list(imgs)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert np.abs(imgs[a].astype(int) - imgs[b].astype(int)).mean() > 2.0, (a, b)


# Weather table and suites ----------------------------------------------------------------------


def test_weather_table():
    for n in ("ClearNoon", "CloudyNoon", "WetNoon", "HardRainNoon", "ClearSunset", "ClearNight", "FoggyNoon"):
        assert n in wx.NAMES
    assert wx.index_of("clearnight") == wx.NAMES.index("ClearNight")
    assert wx.preset(0).name == "ClearNoon"
    with pytest.raises(ValueError, match="Foo"):
        wx.index_of("Foo")
    with pytest.raises(ValueError, match="out of range"):
        wx.index_of(len(wx.PRESETS))
    from eta_bench.scenarios.suites import N_WEATHERS

    assert N_WEATHERS == len(wx.PRESETS)


def test_suite_accepts_a_preset_name(tmp_path):
    from eta_bench.scenarios.suites import load_suite

    p = tmp_path / "s.toml"
    p.write_text('name = "s"\n[[route]]\nroute_id = "a"\ntype = "Accident"\nweather = "HardRainNoon"\n'
                 '[[route]]\nroute_id = "b"\ntype = "Accident"\nweather = 12\n')
    s = load_suite(str(p))
    assert [r.weather for r in s.routes] == [wx.NAMES.index("HardRainNoon"), 12]
    p.write_text('name = "s"\n[[route]]\nroute_id = "a"\ntype = "Accident"\nweather = "Sunny"\n')
    with pytest.raises(ScenarioError, match="route a: field 'weather'.*Sunny"):
        load_suite(str(p))
    p.write_text('name = "s"\n[[route]]\nroute_id = "a"\ntype = "Accident"\nweather = 99\n')
    with pytest.raises(ScenarioError, match="route a: field 'weather'"):
        load_suite(str(p))


# Scenery ---------------------------------------------------------------------------------------


def test_scenery_is_deterministic_per_seed_and_off_the_lanes():
    env = make_type_env("SequentialLaneChange", seed=3)
    env.reset(seed=3)
    layout = env.world.layout
    a, b, c = scenery.build(layout, 1), scenery.build(layout, 1), scenery.build(layout, 2)
    assert np.array_equal(a.rows, b.rows) and len(a.ground) == len(b.ground)
    assert not (len(a.rows) == len(c.rows) and np.allclose(a.rows, c.rows))
    buildings = int((a.rows[:, 5] >= 5.0).sum())  # solids at least 5 m tall
    assert buildings >= 4 and len(a.rows) >= 40
    lanes = [ln for x in layout.network.graph.values() for y in x.values() for ln in y]
    for x, y, _, length, width, _, yaw in a.rows:
        cs, sn = math.cos(yaw), math.sin(yaw)
        for dx in (-0.5, 0.5):
            for dy in (-0.5, 0.5):
                p = np.array([x + dx * length * cs - dy * width * sn, y + dx * length * sn + dy * width * cs])
                for ln in lanes:
                    s, lat = ln.local_coordinates(p)
                    assert not (0.0 <= s <= ln.length and abs(lat) < ln.width_at(s) / 2), (p, ln)


def test_highway_has_guard_rails_and_urban_has_pavements():
    hw = make_type_env("MergerIntoSlowTraffic", seed=1)
    hw.reset(seed=1)
    s = hw.world.scene().scenery
    rails = (s.rows[:, 5] < 0.5) & (s.rows[:, 2] > 0.3) & (s.rows[:, 3] > 3.0)
    assert rails.sum() >= 10
    ur = make_type_env("SequentialLaneChange", seed=1)
    ur.reset(seed=1)
    g = ur.world.scene().scenery.ground
    assert any(p.layer == scenery.LAYER_PAVEMENT for p in g) and any(p.layer == scenery.LAYER_KERB for p in g)


# Determinism -----------------------------------------------------------------------------------


def _frames(route, ticks=30):
    env = make_env(route)
    env.reset(seed=route.seed)
    out = []
    for t in range(ticks):
        env.tick([0.4, 0.0])
        if t % 10 == 9:
            out.append(env.render_camera())
    return out


def test_same_route_and_seed_same_frames():
    from eta_bench.scenarios.suites import load_suite

    route = next(r for r in load_suite("mini").routes if r.type == "ParkedObstacle")
    a, b = _frames(route), _frames(route)
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a, b))
    other = _frames(dataclasses.replace(route, seed=route.seed + 1))
    assert any(x.tobytes() != y.tobytes() for x, y in zip(a, other))
    # Frames of one route differ from tick to tick in noise and exposure, not only in motion.
    assert a[0].tobytes() != a[1].tobytes()


def test_config_fields_checked():
    with pytest.raises(ValueError, match="noise"):
        CameraConfig(noise=-1.0)
    with pytest.raises(ValueError, match="exposure_jitter"):
        CameraConfig(exposure_jitter=0.9)
    cfg = CameraConfig(motion_blur=1.0)
    assert CameraConfig(**cfg.to_dict()) == cfg


def test_motion_blur_changes_a_moving_frame_only():
    base, env = street()
    scene = dataclasses.replace(base, ego_speed=15.0)
    sharp = Camera().render(scene, 0.0, 0.0, 0.0)
    blurred = Camera(CameraConfig(motion_blur=1.0)).render(scene, 0.0, 0.0, 0.0)
    still = Camera(CameraConfig(motion_blur=1.0)).render(dataclasses.replace(base, ego_speed=0.0), 0.0, 0.0, 0.0)
    assert not np.array_equal(sharp, blurred)
    assert np.array_equal(still, Camera().render(dataclasses.replace(base, ego_speed=0.0), 0.0, 0.0, 0.0))


# The colour-only classifier -------------------------------------------------------------------


def colour_samples(routes, ticks: int = 200, every: int = 20, max_dist: float = 40.0):
    """(kind, mean RGB inside the actor's projected box, frame number) for every actor within
    max_dist [m] in front of the camera, on frames of these routes driven by the cruise agent."""
    from eta_bench.agents.cruise import CruiseAgent

    out, frame = [], 0
    for route in routes:
        env = make_env(route)
        env.reset(seed=route.seed)
        agent = CruiseAgent()
        agent.reset(route)
        for t in range(ticks):
            if t % every == every - 1:
                scene = env.world.scene()
                img = env.render_camera()
                e = env.world.ego
                ego = (float(e.position[0]), float(e.position[1]), float(e.heading))
                for b in scene.boxes[:-1]:
                    if math.hypot(b.x - ego[0], b.y - ego[1]) > max_dist:
                        continue
                    win = box_window(b, ego, env.camera.cfg)
                    if win is None:
                        continue
                    patch = img[win]
                    if patch.shape[0] * patch.shape[1] < 12:
                        continue
                    out.append((b.kind, patch.reshape(-1, 3).mean(axis=0), frame))
                frame += 1
            env.tick(agent.act(env.observation((), True)))
    return out


def nearest_centroid_accuracy(samples) -> tuple[float, float, dict]:
    """Fit class centroids of the mean colours on the even frames, classify the odd frames.
    Returns (accuracy, balanced accuracy, per-kind recall)."""
    train = [(k, c) for k, c, f in samples if f % 2 == 0]
    test = [(k, c) for k, c, f in samples if f % 2 == 1]
    kinds = sorted({k for k, _ in train})
    cents = np.array([np.mean([c for k, c in train if k == kk], axis=0) for kk in kinds])
    hits: dict = {}
    for k, c in test:
        guess = kinds[int(np.argmin(((cents - c) ** 2).sum(axis=1)))]
        hits.setdefault(k, []).append(guess == k)
    n = sum(len(v) for v in hits.values())
    acc = sum(sum(v) for v in hits.values()) / max(n, 1)
    recall = {k: float(np.mean(v)) for k, v in hits.items()}
    return acc, float(np.mean(list(recall.values()))), recall


@pytest.mark.slow
def test_colour_only_classifier_cannot_read_the_kind():
    from eta_bench.scenarios.suites import load_suite

    routes = [r for r in load_suite("train").routes if r.index == 0]
    samples = colour_samples(routes)
    kinds = {k for k, _, _ in samples}
    assert {"vehicle", "pedestrian", "cone"} <= kinds and len(samples) >= 300
    acc, balanced, _ = nearest_centroid_accuracy(samples)
    # Moving cars are over half of the views, so a rule that always says "vehicle" would be right
    # that often: the mean recall over kinds is held too (0.82 with one flat colour per kind).
    assert acc <= 0.60 and balanced <= 0.50


def test_indicator_of_a_lane_change_blinks_on_its_side():
    env = make_type_env("SequentialLaneChange", seed=3)
    env.reset(seed=3)
    w = env.world
    car = next(v for v in w.road.vehicles if v is not w.ego and v.lane_index[2] == 1)
    car.target_lane_index = ("a", "b", 2)  # lane 2 lies to the right of lane 1
    assert next(b for b in w.scene().boxes if b.actor_id == car.actor_id).indicator == 1
    car.target_lane_index = ("a", "b", 0)
    assert next(b for b in w.scene().boxes if b.actor_id == car.actor_id).indicator == -1
    car.target_lane_index = car.lane_index
    assert next(b for b in w.scene().boxes if b.actor_id == car.actor_id).indicator == 0
    # Drawn: amber on the rear right corner in the first half of the blink period only.
    base, _ = street()
    amber = ap.EMISSIVE_RGB["indicator"]
    box = dataclasses.replace(_car_ahead(8.0), indicator=1)
    lit = [int(near(Camera().render(dataclasses.replace(base, boxes=[box], time=t), 0.0, 0.0, 0.0), amber, 40)
                .sum()) for t in (0.1, 0.5)]
    assert lit[0] >= 2 and lit[1] == 0
