"""The urban builders against Bench2Drive's figures (spec b2d-scenarios.md sections 1-4)."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.record import DT, EventKind
from eta_bench.scenarios import registry
from eta_bench.scenarios.gym import make_env
from eta_bench.scenarios.registry import ScenarioError
from eta_bench.scenarios.types import urban
from eta_bench.sim import actors as ac
from eta_bench.sim.world import RouteSpec
from eta_bench.sim.traffic import BackgroundCar

URBAN = sorted(n for n, st in registry.all_types().items()
               if st.builder.__module__ == urban.__name__)

# Bench2Drive's route figures per type [spec]: route length L, trigger position along the
# route, and where its first scenario actor stands past the trigger (None: no actor of its own
# placed at build time): (L lo, L hi, trig lo, trig hi, (kind, lo, hi) or None).
SPEC = {
    "Accident": (102, 134, 10, 14, ("accident", 40, 44)),
    "AccidentTwoWays": (104, 134, 10, 14, ("accident", 40, 44)),
    "ConstructionObstacle": (134, 146, 10, 14, ("debris", 42, 47)),  # debris at C + 2
    "ConstructionObstacleTwoWays": (108, 134, 10, 14, ("debris", 42, 47)),
    "ParkedObstacle": (134, 143, 10, 12, ("parked", 40, 43)),
    "ParkedObstacleTwoWays": (102, 134, 10, 14, ("parked", 40, 44)),
    "HazardAtSideLane": (120, 156, 10, 18, ("bicycle", 41, 45)),
    "HazardAtSideLaneTwoWays": (132, 136, 10, 12, ("bicycle", 41, 45)),
    "VehicleOpensDoorTwoWays": (102, 134, 10, 14, ("parked", 37, 59)),
    "ControlLoss": (102, 134, 10, 14, None),
    "HardBreakRoute": (102, 146, 12, 14, None),
    "DynamicObjectCrossing": (134, 135, 10, 12, ("parked", 40, 50)),  # the blocker
    "ParkingCrossingPedestrian": (104, 134, 10, 14, ("parked", 36, 45)),
    "ParkingCutIn": (134, 137, 12, 14, ("parked", 28, 28)),
    "StaticCutIn": (134, 139, 10, 14, ("parked", 40, 45)),
    "YieldToEmergencyVehicle": (96, 105, 10, 10, None),
    "InvadingTurn": (100, 114, 10, 14, ("cone", 65, 75)),  # the cone farthest out: source - 15
    "SequentialLaneChange": (117, 122, 0, 0, None),
    "ParkingExit": (132, 136, 0, 0, ("parked", -9, -9)),  # the car behind the ego
}


def _env(name: str, params: dict | None = None, seed: int = 3):
    st = registry.get(name)
    env = make_env(RouteSpec("x", name, dict(params or {}), seed=seed, town=st.towns[0]))
    env.reset(seed=seed)
    return env


def _ends(rg):
    return list(rg.choices) if rg.choices else [rg.lo, rg.default, rg.hi]


def test_every_urban_type_is_covered():
    assert sorted(SPEC) == URBAN


@pytest.mark.parametrize("name", URBAN)
def test_builds_and_drives_at_every_end_of_every_range(name):
    st = registry.get(name)
    for key, rg in st.ranges.items():
        for value in _ends(rg):
            env = _env(name, {key: value})
            for _ in range(int(5.0 / DT)):  # 5 s
                env.tick([0.3, 0.0])
            assert env.world.time == pytest.approx(5.0), (key, value)


def _station(actor) -> float:
    """Route progress abreast of an actor: every urban route runs along +x from X0."""
    return float(actor.position[0]) - urban.X0


@pytest.mark.parametrize("name", URBAN)
def test_route_trigger_and_actors_lie_in_bench2drive_ranges(name):
    L_lo, L_hi, t_lo, t_hi, actor = SPEC[name]
    st = registry.get(name)
    for end in ("lo", "hi"):
        params = {k: getattr(rg, end) for k, rg in st.ranges.items() if not rg.choices}
        w = _env(name, params).world
        assert L_lo - 1.0 <= w.route.length <= L_hi + 1.0
        trig = w.scenario_zone[0]
        assert t_lo <= trig <= t_hi
        assert w.scenario_zone[1] > trig
        if actor is None:
            continue
        kind, lo, hi = actor
        # The scenario's own actors, not the background cars or the parked cars of the strips.
        found = [_station(a) - trig for a in w.actors() if ac.actor_kind(a) == kind
                 and not isinstance(a, BackgroundCar) and getattr(a, "role", None) != "parked"]
        assert found, f"no {kind} in {name}"
        first = max(found) if name == "InvadingTurn" else min(found)
        assert lo - 0.5 <= first <= hi + 0.5, (end, first)


def test_emergency_vehicle_starts_behind_the_trigger_by_distance():
    for d in (26.0, 30.0):
        env = _env("YieldToEmergencyVehicle", {"distance": d})
        while not env.world.emergency:
            env.tick([0.5, 0.0])
        ev = env.world.emergency[0]
        assert _station(ev) == pytest.approx(10.0 - d, abs=0.5)


def test_a_geometry_the_builder_cannot_make_names_the_parameter():
    st = registry.get("Accident")
    params = dict(st.defaults(), length=60.0)
    with pytest.raises(ScenarioError, match=r"^parameter 'length' = 60 too short") as e:
        st.builder(params, np.random.default_rng(0))
    assert "\n" not in str(e.value)


def _debris_points(trig: float) -> np.ndarray:
    return np.array([[urban.X0 + trig + s, 0.0] for s in urban.DEBRIS])


def test_control_loss_noise_acts_only_within_2_m_of_debris():
    env = _env("ControlLoss")
    w = env.world
    pts = _debris_points(w.scenario_zone[0])
    assert not [a for a in w.actors() if ac.actor_kind(a) != "vehicle"]  # no lead car, no prop
    near_steer, far_steer = [], []
    for _ in range(int(14.0 / DT)):
        d = np.min(np.linalg.norm(pts - w.ego.position, axis=1))  # where the control applies
        env.tick([0.5 if w.ego.speed < 8.0 else 0.0, 0.0])
        (near_steer if d <= urban.NOISE_RADIUS else far_steer).append(w.ego.action["steering"])
    assert len(near_steer) >= 3
    assert all(s != 0.0 for s in near_steer)
    # Steering comes only from the noise: it is 0 until the first debris.
    assert far_steer[0] == 0.0 and sum(s == 0.0 for s in far_steer) > len(far_steer) // 2
    noise = np.abs(near_steer) / (np.pi / 4)
    assert np.all(noise < 0.055 + 5 * 0.015)


def _drive_lateral(env, y_target: float, speed: float = 6.0, seconds: float = 25.0):
    """Hold a lateral position (y right of the route's +x) at a set speed; returns the vehicle
    collisions and how many oncoming cars passed beside the ego."""
    w = env.world
    passed = set()
    for _ in range(int(seconds / DT)):
        e = w.ego
        steer = np.clip(0.6 * (y_target - e.position[1]) - 2.0 * e.heading, -1, 1)
        env.tick([np.clip(speed - e.speed, -1, 1), steer])
        for v in w.road.vehicles:
            if isinstance(v, urban.InvadingCar) and abs(v.position[0] - e.position[0]) < 3.0:
                passed.add(id(v))
    hits = [e for e in env.monitor.events if e.kind == EventKind.COLLISION_VEHICLE]
    return hits, len(passed)


def test_invading_cars_leave_room_for_a_right_hugging_and_a_centred_pass():
    hits, n = _drive_lateral(_env("InvadingTurn", {"offset": 0.34}), 0.4)
    assert n >= 2 and not hits
    hits, n = _drive_lateral(_env("InvadingTurn", {"offset": 0.25}), 0.0)
    assert n >= 2 and not hits
    # They do invade: an ego at the left of its lane meets them.
    hits, n = _drive_lateral(_env("InvadingTurn", {"offset": 0.25}), -0.9)
    assert hits


def test_point_flow_spaces_its_cars_by_the_interval_and_removes_them_at_the_sink():
    from eta_bench.scenarios.types.common import PointFlow
    from eta_bench.sim import roads
    from eta_bench.sim.world import Leg, World

    w = World(roads.straight_road(300.0, 1, 1), np.random.default_rng(0))
    w.set_route([Leg(("a", "b", 0), 0.0, 20.0)])
    w.spawn_ego()
    w.background.enabled = False  # the flow's cars alone
    flow = PointFlow(w, ("b", "a", 0), 50.0, 200.0, 10.0, (30.0, 60.0), w.rng)
    gaps, seen = [], set()
    for _ in range(int(60.0 / DT)):
        n = len(flow.cars)
        w.pre_step()
        if len(flow.cars) > n and n:
            gaps.append(float(np.linalg.norm(flow.cars[-2].position - flow.src)))
        w.road.act()
        w.road.step(DT)
        w.post_step()
        seen.update(id(c) for c in flow.cars)
        for c in flow.cars:
            assert w.layout.lane(("b", "a", 0)).local_coordinates(c.position)[0] < 200.0
    assert len(gaps) >= 8
    assert 30.0 <= min(gaps) and max(gaps) <= 60.0 + 10.0 * DT + 1e-6
    assert len(flow.cars) < len(seen)  # the first ones left at the sink
    flow.stop(w)
    assert not flow.cars and len(w.road.vehicles) == 1


def test_door_opens_3_s_before_abreast_into_the_lane_and_the_flow_follows_5_s_later():
    env = _env("VehicleOpensDoorTwoWays", {"distance": 50.0, "trigger": 12.0})
    w = env.world
    x_car = urban.X0 + 12.0 + 50.0
    opened = flow = None
    for _ in range(int(20.0 / DT)):
        env.tick([np.clip(6.0 - w.ego.speed, -1, 1), 0.0])
        doors = [a for a in w.actors() if ac.actor_kind(a) == "door"]
        if doors and opened is None:
            opened = (w.time, x_car - w.ego.position[0], doors[0])
        if w.two_ways and flow is None:
            flow = w.time
    t_open, gap, door = opened
    assert 3.0 * 6.0 - 1.0 <= gap <= 3.0 * 6.0 + 0.5  # 3 s at 6 m/s from abreast
    tip = ac.box_polygon(door.position, door.heading, door.LENGTH, door.WIDTH)[:, 1].min()
    assert tip < W_HALF  # into the ego's lane (its right edge is at y = W / 2)
    assert flow == pytest.approx(t_open + 5.0, abs=2 * DT)


W_HALF = urban.W / 2


def test_opposite_flow_cars_never_turn_into_the_ego_lane():
    # ConstructionObstacleTwoWays at its longest reach: the flow's sink (1.5 v + 30 m before the
    # zone) lies behind the road's start; its cars must leave there, not turn round behind the ego.
    env = _env("ConstructionObstacleTwoWays",
               {"distance": 40.0, "trigger": 10.0, "speed_limit": 13.9})
    w = env.world
    for _ in range(int(40.0 / DT)):
        env.tick([np.clip(3.0 - w.ego.speed, -1, 1) if w.ego.position[0] < 80 else -1.0, 0.0])
        # The flow's oncoming cars; the background cars drive in the ego's own direction.
        assert not [v for v in w.road.vehicles
                    if isinstance(v, urban.OncomingCar) and v.position[1] > -1.75]
    assert any(isinstance(v, urban.OncomingCar) for v in w.road.vehicles)


# Time-to-arrival triggers [spec]: (type, params, point's route station past the trigger, TTA).
TTA_CASES = [
    ("DynamicObjectCrossing", {"distance": 45.0, "crossing_angle": 11.0}, 45.0, 2.1 + 0.2),
    ("ParkingCrossingPedestrian", {"distance": 40.0}, 40.0 + urban.CAR_L / 2 + 0.5, 2.15),
    ("ParkingCutIn", {}, 35.0, 2.35),
    ("StaticCutIn", {"distance": 42.0}, 42.0 + 22.0, 2.7),
]


@pytest.mark.parametrize("name,params,station,tta", TTA_CASES, ids=[c[0] for c in TTA_CASES])
def test_actors_start_at_their_time_to_arrival(name, params, station, tta):
    v = 8.0  # [m/s] above every distance fallback (6-15 m) / TTA
    env = _env(name, params)
    w = env.world
    w.ego.speed = v
    point = urban.X0 + w.scenario_zone[0] + station

    def started():
        return [a for a in w.walkers if a.active and a.kind in ("pedestrian", "vehicle")]

    while not started():
        gap = point - w.ego.position[0]
        env.tick([np.clip(v - w.ego.speed, -1, 1), 0.0])
        assert gap > 0
    assert gap == pytest.approx(tta * v, abs=v * DT + 0.3)
