"""Traffic's manners on small hand-built scenes: what a car takes for a leader, giving way to a
car crossing its path in a junction, a flow's spacing behind its own cars, an oncoming car
behind a cone (Bench2Drive's traffic brakes for whatever is in its own path)."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.record import DT
from eta_bench.scenarios.types.urban import _oncoming_car
from eta_bench.sim import actors as ac
from eta_bench.sim import roads
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.traffic import (YIELD_MARGIN, YIELD_REACH, YIELD_REACH_RATE, YIELD_S0,
                                    BackgroundCar, FlowCar, path_gap)
from eta_bench.sim.world import Leg, RouteSpec, World

L0, L1, BACK = ("a", "b", 0), ("a", "b", 1), ("b", "a", 0)
W = roads.LANE_WIDTH


def _env(build, seed: int = 0) -> EtaEnv:
    env = EtaEnv(RouteSpec("t", "Test", seed=seed), lambda p, rng: build(rng))
    env.reset(seed=seed)
    return env


def _run(env: EtaEnv, seconds: float, on_tick=None) -> None:
    """The ego stands on the brake; `on_tick(env)` after each tick."""
    for _ in range(int(seconds / DT)):
        env.tick([-1.0, 0.0])
        if on_tick is not None:
            on_tick(env)


def _bumper_gap(car, other) -> float:
    """Distance [m] along the car's lane from its front bumper to the other's rear bumper
    (both on the same lane)."""
    return car.lane_distance_to(other) - (car.LENGTH + other.LENGTH) / 2


# --- an oncoming car and a cone beside its lane ------------------------------------------------

def _cone_scene(rng) -> World:
    """The ego stands in the oncoming lane (x = 100, as if passing an obstacle); a cone stands
    at that lane's edge 20 m before it (x = 120), seen from an oncoming car that comes at
    13 m/s from 110 m away (x = 210)."""
    w = World(roads.straight_road(300.0, 1, 1, speed_limit=13.9), rng)
    w.background.enabled = False
    w.set_route([Leg(L0, 80.0, 290.0)])
    w.spawn_ego()
    w.ego.position = np.array([100.0, -W], dtype=float)
    w.add_prop_on_lane("cone", BACK, 300.0 - 120.0, -(W / 2 + 0.3))  # beside the lane
    w.oncoming = _oncoming_car(w, BACK, 300.0 - 210.0, 13.0)  # x = 210
    return w


def test_an_oncoming_car_brakes_for_the_ego_beyond_a_cone_beside_its_lane():
    env = _env(_cone_scene)
    w = env.world
    car, cone = w.oncoming, w.road.objects[-1]
    seen = {"at_cone": None, "min_gap": np.inf, "hard": 0.0}

    def watch(e):
        seen["min_gap"] = min(seen["min_gap"], _bumper_gap(car, w.ego))
        seen["hard"] = min(seen["hard"], float(car.action["acceleration"]))
        if seen["at_cone"] is None and car.position[0] < cone.position[0] + 30.0:
            seen["at_cone"] = float(car.speed)  # 30 m before the cone

    _run(env, 20.0, watch)
    assert car.lane_index == BACK and car.speed < 0.1
    # It braked for the ego from afar (it did not come on at 13 m/s and brake at the last
    # moment) and stands with IDM's standstill gap (5 m bumper to bumper).
    assert seen["at_cone"] < 11.0
    assert seen["min_gap"] > 4.0 and seen["hard"] > -5.0
    assert w.ego.position[0] == pytest.approx(100.0, abs=0.05)  # never pushed


def test_an_oncoming_car_still_drives_past_a_cone_beside_its_lane():
    def build(rng):
        w = _cone_scene(rng)
        w.ego.position = np.array([100.0, 0.0], dtype=float)  # back in its own lane
        return w

    env = _env(build)
    car = env.world.oncoming
    _run(env, 12.0)
    assert car.position[0] < 120.0 - 60.0 and car.speed > 12.5  # past the cone, at speed


# --- giving way in a junction ----------------------------------------------------------------

def _junction_legs(lay, k: int, m: int, s0: float = 0.0, s_exit: float = 40.0) -> list:
    jn = lay.junctions[0]
    a, con = jn.approaches[k], jn.connectors[(k, m)]
    return [Leg(a, s0, lay.lane(a).length), Leg(con, 0.0, lay.lane(con).length),
            Leg(jn.exits[m], 0.0, s_exit)]


def _crossing_scene(rng, flow_s: float = 20.0, interval=(25.0, 30.0), nose_in: bool = False
                    ) -> World:
    """The ego stands in the box on its left turn (from the east arm to the south), across the
    lane of a straight flow from the west (10 m/s, cars every 25-30 m from `flow_s` on); with
    nose_in, earlier on its turn, only its front corner 0.3 m inside the flow's corridor."""
    lay = roads.junction(arm_length=80.0, speed_limit=10.0)
    jn = lay.junctions[0]
    w = World(lay, rng)
    w.background.enabled = False
    legs = _junction_legs(lay, 0, 1, s0=40.0)
    w.set_route(legs)
    con = lay.lane(jn.connectors[(0, 1)])
    pts = np.array([con.position(s, 0.0) for s in np.linspace(0.0, con.length, 200)])
    k = int(np.argmin(np.abs(pts[:, 1] - W / 2)))  # where the turn crosses the flow's lane
    if nose_in:
        head = np.arctan2(*np.gradient(pts, axis=0)[:, ::-1].T)
        for k in range(len(pts)):
            u = np.array([np.cos(head[k]), np.sin(head[k])])
            n = np.array([-u[1], u[0]])
            box = [pts[k] + a * 2.5 * u + b * 1.0 * n for a in (-1, 1) for b in (-1, 1)]
            if min(abs(q[1] - W / 2) for q in box) < 1.0:  # the flow car's half width + 0.3 - 0.3
                break
    s_ego = (lay.lane(jn.approaches[0]).length - 40.0) + con.length * k / 199
    w.spawn_ego(s=s_ego)
    w.add_flow([jn.approaches[2], jn.connectors[(2, 0)], jn.exits[0]], 10.0,
               source_dist_interval=interval, source_s=flow_s)
    return w


def test_flow_cars_give_way_to_the_ego_across_their_path_in_the_box():
    env = _env(_crossing_scene)
    w = env.world
    assert abs(w.ego.position[1] - W / 2) < 0.3 and abs(w.ego.position[0]) < 1.0
    start, gaps = w.ego.position.copy(), []

    def watch(e):
        gaps.extend(g for c in w.flows[0].cars if (g := path_gap(c, w.ego, 100.0)) is not None)

    _run(env, 20.0, watch)
    cars = w.flows[0].cars
    first = min(cars, key=lambda c: -c.position[0])
    # The first car stands short of the ego, the others queue behind it; none touched it.
    assert first.speed < 0.1 and 1.0 < path_gap(first, w.ego, 100.0) < 5.0
    assert len(cars) >= 2 and all(c.position[0] < first.position[0] + 0.1 for c in cars)
    assert min(gaps) > 1.0
    assert np.linalg.norm(w.ego.position - start) < 0.05  # never pushed


def test_a_car_giving_way_leaves_the_crossing_car_room_to_go_on():
    """It stands short of the crossing car's box moved on its length and 2 m along its lanes: a car
    turning across its lane sweeps it upstream of its nose, and one that stood 2 m short of the
    box stood in that car's way (the two waited for each other for good)."""
    env = _env(lambda rng: _crossing_scene(rng, nose_in=True))
    w = env.world
    _run(env, 20.0)
    first = min(w.flows[0].cars, key=lambda c: -c.position[0])
    assert first.speed < 0.1 and path_gap(first, w.ego, 100.0) is not None
    assert path_gap(first, w.ego, 100.0, room=w.ego.LENGTH + YIELD_S0) > 1.0


def test_a_flow_car_that_cannot_stop_short_goes_on():
    env = _env(_crossing_scene)
    w = env.world
    _run(env, DT)  # the flow's first car
    car = w.flows[0].cars[0]
    start = car.lane.position(0.0, 0.0)
    for gap, yields in ((6.0, False), (12.0, True)):  # 10 m/s: 8.3 m to stop at 6 m/s2
        # Put the car `gap` m (bumper to the ego's box) before the ego on its approach.
        car.position, car.speed = start.copy(), 10.0
        for _ in range(2000):
            car.on_state_update()
            g = path_gap(car, w.ego, 100.0)
            if g is not None and g <= gap:
                break
            car.position = car.position + car.direction * 0.05
        assert g == pytest.approx(gap, abs=0.1)
        assert (car._give_way() is not None) is yields


def test_a_fast_car_that_cannot_stop_short_of_the_room_goes_on():
    """Where it could stop short of the crossing car's box but not of the room it needs, a car
    at speed goes on (it would stand in that car's way); a slow one gives way still."""
    env = _env(lambda rng: _crossing_scene(rng, nose_in=True))
    w = env.world
    _run(env, DT)
    car = w.flows[0].cars[0]
    start = car.lane.position(0.0, 0.0)
    seen = {}
    for speed in (10.0, 2.0):
        car.position, car.speed, car._giving_way = start.copy(), speed, None
        for _ in range(4000):
            car.on_state_update()
            g = path_gap(car, w.ego, 100.0)
            room = path_gap(car, w.ego, 100.0, room=w.ego.LENGTH + YIELD_S0)
            if g is not None and g <= 10.0:
                break
            car.position = car.position + car.direction * 0.05
        # 10 m/s stops in 8.3 m at 6 m/s2: short of the box, not of the room.
        assert speed ** 2 / 12.0 < g and room - YIELD_S0 < speed ** 2 / 12.0 or speed < 3.0
        seen[speed] = car._give_way() is not None
    assert seen == {10.0: False, 2.0: True}


def test_of_two_crossing_cars_each_in_the_others_path_exactly_one_waits():
    """Two crossing cars whose boxes both lie in the other's path: the one further from the
    conflict gives way, the other goes on (none waits for the other for good)."""
    lay = roads.junction(arm_length=80.0, speed_limit=10.0)
    jn = lay.junctions[0]
    w = World(lay, np.random.RandomState(0))
    w.background.enabled = False
    w.set_route(_junction_legs(lay, 0, 2))
    w.spawn_ego()
    ra = [jn.connectors[(2, 0)], jn.exits[0]]  # west to east
    rb = [jn.connectors[(1, 2)], jn.exits[2]]  # south arm, across a's lane to the west
    a = w.add_car(ra[0], 0.0, 0.5, route=ra, cls=FlowCar)
    b = w.add_car(rb[0], 0.0, 0.5, route=rb, cls=FlowCar)
    for c in (a, b):
        c.connectors = w.background.connectors
    found, reach = 0, YIELD_REACH + YIELD_REACH_RATE * 0.5
    for sa in np.arange(0.0, lay.lane(ra[0]).length, 0.5):
        for sb in np.arange(0.0, lay.lane(rb[0]).length, 0.5):
            for c, r, s in ((a, ra, sa), (b, rb, sb)):
                ln = lay.lane(r[0])
                c.position, c.heading = ln.position(s, 0.0), ln.heading_at(s)
                c.on_state_update()
            ga, gb = path_gap(a, b, reach), path_gap(b, a, reach)
            if ga is None or gb is None or min(ga, gb) < 0.5:
                continue
            found += 1
            assert [c._give_way() is not None for c in (a, b)] == [ga > gb, gb > ga]
    assert found >= 3


def test_crossing_cars_in_the_box_are_not_leaders():
    """Highway-env's lane test sees a car crossing the box for a leader; the neighbour search
    skips it (it is given way to instead, or passed), and sees the car behind it."""
    env = _env(_crossing_scene)
    w = env.world
    _run(env, 12.0)  # the first car stands on its connector, short of the ego
    car = w.flows[0].cars[0]
    assert car.lane_index in w.background.connectors
    assert not car.leads(w.ego)
    assert w.road.neighbour_vehicles(car)[0] is not w.ego


# --- a flow's own spacing ----------------------------------------------------------------------

def _flow_scene(rng, blocked: bool) -> World:
    w = World(roads.straight_road(400.0, 2, speed_limit=13.9), rng)
    w.background.enabled = False
    w.set_route([Leg(L1, 10.0, 390.0)])
    w.spawn_ego()
    # MergerIntoSlowTraffic's flow: 9 m/s, cars every 14-16 m.
    w.add_flow([L0], 9.0, source_dist_interval=(14.0, 16.0), prefill=not blocked, source_s=20.0)
    if blocked:
        stop = w.add_car(L0, 300.0, 0.0, route=[L0])
        stop.hand_brake = True
    return w


def _flow_cars(w: World) -> list:
    return sorted((v for v in w.road.vehicles if getattr(v, "role", "") == "flow"),
                  key=lambda v: v.position[0])


def test_a_flow_queues_with_idm_spacing_behind_a_stopped_car():
    env = _env(lambda rng: _flow_scene(rng, True))
    _run(env, 40.0)
    cars = [c for c in _flow_cars(env.world) if c.speed < 0.1 and c.position[0] > 200.0]
    assert len(cars) >= 4
    gaps = np.diff([c.position[0] for c in cars] + [300.0])
    assert gaps.min() > FlowCar.DISTANCE_WANTED - 1.0  # IDM: 10 m centre to centre, not 5


def test_a_free_flow_keeps_its_speed_and_spacing():
    env = _env(lambda rng: _flow_scene(rng, False))
    _run(env, 15.0)
    cars = _flow_cars(env.world)
    assert len(cars) >= 10
    assert min(c.speed for c in cars) > 9.0 - 0.05
    assert np.diff([c.position[0] for c in cars]).min() > 14.0 - 0.5


# --- spawning behind a standing queue --------------------------------------------------------

def test_a_source_never_spawns_a_car_it_cannot_stop_behind_a_standing_one():
    """HighwayExit 0066's start: the ego stands 27 m into a 22.9 m/s road, one background car
    stands 15 m behind it; the source behind, at the road's start, must not put a car at the
    speed limit 8 m behind that one (it rammed it into the ego at tick 30)."""
    def build(rng):
        w = World(roads.straight_road(400.0, 2, speed_limit=22.9), rng)
        w.set_route([Leg(L0, 27.0, 390.0)])
        w.spawn_ego()
        return w

    env = _env(build)
    w = env.world
    start = w.ego.position.copy()
    worst = np.inf

    def watch(e):
        nonlocal worst
        for lane in (L0, L1):
            cars = sorted((v for v in w.road.vehicles if v.lane_index == lane),
                          key=lambda v: v.position[0])
            for a, b in zip(cars, cars[1:]):
                worst = min(worst, b.position[0] - a.position[0] - (a.LENGTH + b.LENGTH) / 2)

    _run(env, 8.0, watch)
    assert np.linalg.norm(w.ego.position - start) < 0.05
    assert worst > 0.5  # no car touched the one ahead of it


def test_the_corridor_reaches_as_far_as_the_box_sweeps_outside_an_arc():
    """On an arc a car's box corners sweep outside the band of its centre path (by
    hypot(R + W/2, L/2) - (R + W/2) at radius R): a box that far outside the band plus
    YIELD_MARGIN on the arc's outside is in the car's path, and not beyond; on its inside the
    band alone holds the box."""
    lay = roads.junction(arm_length=80.0, speed_limit=10.0)
    jn = lay.junctions[0]
    w = World(lay, np.random.default_rng(0))
    w.background.enabled = False
    w.set_route(_junction_legs(lay, 0, 1, s0=10.0))
    w.spawn_ego(s=20.0)
    con = jn.connectors[(2, 1)]  # a right turn
    arc = lay.lane(con)
    assert type(arc).__name__ == "CircularLane"
    car = FlowCar(w.road, arc.position(0.0, 0.0), arc.heading_at(0.0), 5.0, target_lane_index=con,
                  target_speed=5.0, route=[con, jn.exits[1]], enable_lane_change=False)
    w.road.vehicles.append(car)
    bulge = np.hypot(arc.radius + car.WIDTH / 2, car.LENGTH / 2) - (arc.radius + car.WIDTH / 2)
    assert bulge > 0.3
    half = car.WIDTH / 2 + YIELD_MARGIN
    s_mid = arc.length / 2
    ego = w.ego
    for side, lateral, inside in ((-1, half + bulge - 0.1, True), (-1, half + bulge + 0.1, False),
                                  (1, half + 0.3, False)):
        # The ego's box facing the arc's centre, its near end `lateral` from the centre path on
        # that side (-1 outside).
        r = side * arc.direction * (lateral + ego.LENGTH / 2)
        ego.position = np.asarray(arc.position(s_mid, r), dtype=float)
        ego.heading = float(arc.heading_at(s_mid)) + np.pi / 2
        gap = path_gap(car, ego, 40.0)
        assert (gap is not None) == inside, (side, lateral, gap)


def test_a_car_on_its_approach_follows_one_turning_ahead_of_it_in_the_box():
    """A car on its approach takes a car ahead on its own turn in the box for its leader, though
    that car stands off the approach lane's line (highway-env extrapolates it): measured only
    against that line it drove into the ego standing mid-turn (bench2drive220 0031, background
    car 2 at 7.7 m/s)."""
    lay = roads.junction(arm_length=80.0, speed_limit=10.0)
    jn = lay.junctions[0]
    w = World(lay, np.random.default_rng(0))
    w.background.enabled = False
    legs = _junction_legs(lay, 0, 1, s0=40.0)
    w.set_route(legs)
    app, con = lay.lane(jn.approaches[0]), lay.lane(jn.connectors[(0, 1)])
    w.spawn_ego(s=40.0)
    ego = w.ego
    ego.position = np.asarray(con.position(0.6 * con.length, 0.0), dtype=float)
    ego.heading = float(con.heading_at(0.45 * con.length))  # its heading lags its path's
    car = FlowCar(w.road, app.position(app.length - 12.0, 0.0), app.heading_at(0.0), 7.0,
                  target_lane_index=jn.approaches[0], target_speed=7.0,
                  route=[jn.approaches[0], jn.connectors[(0, 1)], jn.exits[1]],
                  enable_lane_change=False)
    car.connectors = frozenset(li for _, li in jn.connectors.items())
    w.road.vehicles.append(car)
    assert abs(app.local_coordinates(ego.position)[1]) > (car.WIDTH + ego.WIDTH) / 2 + 0.3
    assert car.leads(ego)
    w.road._snap = None
    front, _ = w.road.neighbour_vehicles(car)
    assert front is ego


def test_opposing_left_turns_at_the_same_time_do_not_meet_nose_to_nose():
    """Two cars from opposite arms turning left at the same moment sweep each other's arc near
    the box's centre; seen only by their present boxes, each found the other in its corridor
    when neither could stop short, and they met nose to nose and pushed at each other for good
    (bench2drive220 0104: background cars 5 and 6, the ego waiting behind them to the tick cap).
    Each now also sees where the other's box will be, and one of them waits."""
    lay = roads.junction(arm_length=80.0, speed_limit=10.0)
    jn = lay.junctions[0]
    w = World(lay, np.random.default_rng(0))
    w.background.enabled = False
    w.set_route(_junction_legs(lay, 1, 3))
    w.spawn_ego()
    cars = []
    for k, m in ((0, 1), (2, 3)):
        app = jn.approaches[k]
        route = [app, jn.connectors[(k, m)], jn.exits[m]]
        cars.append(w.add_car(app, lay.lane(app).length - 20.0, 8.0, route=route, cls=FlowCar))
    for c in cars:
        c.connectors = w.background.connectors
    env = EtaEnv(RouteSpec("t", "Test", seed=0), lambda p, rng: w)
    env.reset(seed=0)
    touched = []
    for _ in range(int(12.0 / DT)):
        env.tick([-1.0, 0.0])
        touched.append(any(c.crashed for c in cars))
    assert not any(touched)
    assert all(c.lane_index in (jn.exits[1], jn.exits[3]) for c in cars)  # both got through


@pytest.mark.parametrize("turn", [0, 1])
def test_cars_that_reach_a_junction_together_at_speed_do_not_meet_in_it(turn):
    """A car driving straight through at 12.5 m/s and one from the next arm at 10.5 m/s, timed
    to reach the box together. With each other's box tested only where it will be within 1 s,
    each found the other in its corridor when it could no longer stop short, both drove on
    and they met in the box, where they pushed at each other for good (fresh suite F0089: cars
    10 and 12, the ego queued behind them; bench2drive220 0150 the same with three cars). A
    2 s look sees the other in time, and one of them waits."""
    lay = roads.junction(arm_length=80.0, speed_limit=13.9)
    jn = lay.junctions[0]
    for d1 in (18.0, 20.0, 22.0, 24.0, 26.0, 28.0, 30.0, 32.0):
        w = World(lay, np.random.default_rng(0))
        w.background.enabled = False
        w.set_route(_junction_legs(lay, 1, 3))
        w.spawn_ego()
        cars = []
        for k, m, d, v in ((0, 2, 30.0, 12.5), (3, turn, d1, 10.5)):
            app = jn.approaches[k]
            route = [app, jn.connectors[(k, m)], jn.exits[m]]
            cars.append(w.add_car(app, lay.lane(app).length - d, v, route=route, target_speed=v,
                                  cls=BackgroundCar))
        for c in cars:
            c.connectors = w.background.connectors
        env = EtaEnv(RouteSpec("t", "Test", seed=0), lambda p, rng: w)
        env.reset(seed=0)
        touched = False
        for _ in range(int(10.0 / DT)):
            env.tick([-1.0, 0.0])
            touched = touched or any(c.crashed for c in cars)
        assert not touched, f"the cars met in the box (the turning car {d1} m out)"
        assert cars[0].lane_index == jn.exits[2] and cars[1].lane_index == jn.exits[turn]
