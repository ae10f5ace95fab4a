"""Background traffic (Bench2Drive's BackgroundActivity, spec R1) and continuous flows."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.record import DT
from eta_bench.sim import roads
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.traffic import BackgroundCar
from eta_bench.sim.world import Leg, RouteSpec, World

L0, L1, BACK = ("a", "b", 0), ("a", "b", 1), ("b", "a", 0)


def _env(build, seed: int = 0) -> EtaEnv:
    env = EtaEnv(RouteSpec("t", "Test", seed=seed), lambda p, rng: build(rng))
    env.reset(seed=seed)
    return env


def _road(rng, n_back: int = 0, length: float = 500.0, background: bool = True) -> World:
    w = World(roads.straight_road(length, 2, n_back, speed_limit=10.0), rng)
    w.set_route([Leg(L1, 60.0, length - 10.0)])
    w.spawn_ego(speed=0.0)
    w.background.enabled = background
    return w


def _drive(env: EtaEnv, seconds: float, speed: float = 8.0, on_tick=None) -> None:
    """A plain lane keeper at `speed` [m/s] on lane ("a", "b", 1) (y = 3.5)."""
    for _ in range(int(seconds / DT)):
        e = env.world.ego
        acc = np.clip((speed - e.speed) / 3.0, -1, 1)
        steer = np.clip(-(0.3 * (e.position[1] - 3.5) + 1.5 * np.sin(e.heading)), -1, 1)
        env.tick([acc, steer])
        if on_tick is not None:
            on_tick(env)


def _bg(w: World, role: str | None = None) -> list:
    return [v for v in w.road.vehicles if isinstance(v, BackgroundCar)
            and (role is None or v.role == role)]


def test_two_ahead_and_two_behind_per_lane_at_start_and_after_30_s():
    env = _env(_road)
    bt = env.world.background
    assert bt.counts(L0) == (2, 2) and bt.counts(L1) == (2, 2)
    # At 15 m spacing: the ego-lane cars sit 15 and 30 m ahead, 15 and 30 m behind.
    ego_x = env.world.ego.position[0]
    xs = sorted(round(v.position[0] - ego_x) for v in _bg(env.world) if v.lane_index == L1)
    assert xs == [-30, -15, 15, 30]
    _drive(env, 30.0)
    for lane in (L0, L1):
        ahead, behind = bt.counts(lane)
        assert ahead == 2 and 1 <= behind <= 2 and ahead + behind <= 4
    assert env.world.ego.position[0] > 250.0  # it did drive


def test_no_spawn_within_15_m_of_the_ego():
    env = _env(_road)
    seen = {id(v) for v in env.world.road.vehicles}
    spawned = []

    def watch(e):
        for v in e.world.road.vehicles:
            if id(v) not in seen:
                seen.add(id(v))
                spawned.append(float(np.linalg.norm(v.position - e.world.ego.position)))

    # The cars behind stop, fall more than 80 m behind and leave: the source refills.
    env.world.background.stop_back()
    _drive(env, 30.0, on_tick=watch)
    assert len(spawned) >= 2 and min(spawned) >= 15.0

    def near_start(rng):  # the ego 5 m into the road: no room for a source behind it
        w = World(roads.straight_road(300.0, 2, speed_limit=10.0), rng)
        w.set_route([Leg(L1, 5.0, 290.0)])
        w.spawn_ego()
        return w

    env = _env(near_start)
    assert env.world.background.counts(L1) == (2, 0)
    seen = {id(v) for v in env.world.road.vehicles}
    spawned.clear()
    _drive(env, 10.0, speed=0.0, on_tick=watch)
    assert spawned == []


def test_target_speed_rule_known_answers():
    bt = World(roads.straight_road(100, 1), np.random.default_rng(0)).background
    # Standing ego: Rmin = 30, Rmax = 45 m. Ahead: 100 % up to 30 m, 50 % at 37.5, 0 beyond 45.
    assert bt.target_speed(20.0, True, 10.0, 0.0) == 10.0
    assert bt.target_speed(37.5, True, 10.0, 0.0) == pytest.approx(5.0)
    assert bt.target_speed(50.0, True, 10.0, 0.0) == 0.0
    # Behind: 100 + 100 d / 15 %, at most 200 %, at most 90 km/h.
    assert bt.target_speed(7.5, False, 10.0, 0.0) == pytest.approx(15.0)
    assert bt.target_speed(30.0, False, 10.0, 0.0) == pytest.approx(20.0)
    assert bt.target_speed(15.0, False, 20.0, 0.0) == pytest.approx(25.0)
    # At 10 m/s the radii grow by 17 m: Rmin = 47, Rmax = 62.
    assert bt.target_speed(54.5, True, 10.0, 10.0) == pytest.approx(5.0)
    bt.set_extra_front_space(10.0)
    assert bt.target_speed(47.5, True, 10.0, 0.0) == pytest.approx(5.0)
    bt.set_max_speed(3.0)
    assert bt.target_speed(0.0, False, 10.0, 0.0) == 3.0


def test_leave_space_in_front_moves_the_ego_lane_leaders():
    env = _env(_road)
    w = env.world
    w.background.leave_space_in_front(50.0)
    ahead = sorted(v.position[0] - w.ego.position[0] for v in _bg(w) if v.lane_index == L1
                   and v.position[0] > w.ego.position[0])
    assert len(ahead) == 2 and ahead[0] >= 50.0 - 1e-6 and ahead[1] - ahead[0] >= 15.0 - 1e-6
    # The other lane is left alone.
    other = sorted(v.position[0] - w.ego.position[0] for v in _bg(w) if v.lane_index == L0)
    assert [round(x) for x in other] == [-30, -15, 15, 30]


def test_stop_front_and_start_front():
    env = _env(_road)
    w = env.world
    _drive(env, 3.0)
    w.background.stop_front()
    _drive(env, 5.0, speed=0.0)
    ahead = [v for v in _bg(w) if v.position[0] > w.ego.position[0]]
    assert ahead and max(v.speed for v in ahead) < 0.2
    w.background.start_front()
    _drive(env, 4.0)  # the ego drives on: the leaders within Rmin drive again
    lead = min((v for v in ahead if v.lane_index == L1), key=lambda v: v.position[0])
    assert lead.speed > 1.0


def test_remove_lane_empties_it_and_nothing_respawns():
    env = _env(_road)
    w = env.world
    w.background.remove_lane(L0)
    assert w.background.counts(L0) == (0, 0)
    _drive(env, 15.0)
    assert w.background.counts(L0) == (0, 0) and not [v for v in _bg(w) if v.lane_index == L0]
    assert w.background.counts(L1)[0] == 2


def test_oncoming_traffic_and_set_opposite_off():
    env = _env(lambda rng: _road(rng, n_back=1))
    w = env.world
    _drive(env, 10.0)
    opp = _bg(w, "opposite")
    assert opp and all(v.lane_index == BACK for v in opp)
    # Spawned 80 m ahead along the route, spaced more than 40 m.
    xs = sorted(v.position[0] for v in opp)
    assert all(b - a > 40.0 - 1.0 for a, b in zip(xs, xs[1:]))
    w.background.set_opposite(False)
    assert not _bg(w, "opposite")
    _drive(env, 10.0)
    assert not _bg(w, "opposite")


def test_set_max_speed_caps_every_background_car():
    env = _env(_road)
    env.world.background.set_max_speed(4.0)
    _drive(env, 12.0, speed=10.0)
    cars = _bg(env.world)
    # A car the cap found faster than the one ahead shoves it a little (the shove moves speed
    # too, tests/sim/test_traffic_contacts.py); IDM brings that one back to the cap slowly.
    assert cars and max(v.speed for v in cars) <= 4.0 + 0.1
    assert max(v.target_speed for v in cars) <= 4.0


def _junction_world(rng) -> World:
    lay = roads.junction(arm_length=80.0, speed_limit=10.0)
    w = World(lay, rng)
    jn = lay.junctions[0]
    # From the west arm (2) straight through to the east (0).
    legs = [Leg(jn.approaches[2], 5.0, lay.lane(jn.approaches[2]).length),
            Leg(jn.connectors[(2, 0)], 0.0, lay.lane(jn.connectors[(2, 0)]).length),
            Leg(jn.exits[0], 0.0, 70.0)]
    w.set_route(legs)
    w.spawn_ego(speed=0.0)
    return w


def test_junction_sources_and_clear_junction():
    env = _env(_junction_world, seed=1)
    w = env.world
    jn = w.layout.junctions[0]
    assert not _bg(w, "junction")
    # Junction mode starts 30 + 1.5 v m before the junction; sources 40 m up the other entries.
    for _ in range(int(30 / DT)):
        env.tick([0.0, 0.0])  # standing 80 m before the junction: no junction mode
    assert not _bg(w, "junction") and w.background._junction_state == "before"
    flip = None
    while flip is None:
        e = w.ego
        env.tick([np.clip((7.0 - e.speed) / 3.0, -1, 1), 0.0])
        if w.background._junction_state == "on":
            flip = (w.ego_progress, e.speed)
    # The connector starts 75 m into the route.
    assert w.junction_s == pytest.approx(75.0, abs=1.0)
    assert flip[0] == pytest.approx(75.0 - (30.0 + 1.5 * flip[1]), abs=1.0)
    # Two cars on the route exit at 30 and 45 m.
    ex = w.layout.lane(jn.exits[0])
    exit_s = sorted(ex.local_coordinates(v.position)[0] for v in _bg(w, "exit"))
    assert exit_s == pytest.approx([30.0, 45.0], abs=0.6)  # one tick driven
    _drive_straight(env, 12.0)
    src_lanes = {v.source.lane for v in _bg(w, "junction")}
    assert src_lanes and src_lanes <= {jn.approaches[k] for k in (0, 1, 3)}
    assert len(_bg(w, "junction")) <= 6 * 3
    w.background.clear_junction()
    inside = [v for v in _bg(w) if np.max(np.abs(v.position - jn.center)) < jn.radius]
    assert not inside


def _drive_straight(env: EtaEnv, seconds: float) -> None:
    for _ in range(int(seconds / DT)):
        env.tick([-0.2 if env.world.ego.speed > 0.5 else 0.0, 0.0])


def test_background_speed_averages_background_cars_only():
    env = _env(_road)
    w = env.world
    parked = w.add_car(L0, 400.0, 0.0, target_speed=0.0)  # a scenario car, not background
    _drive(env, 5.0)
    bg = [v.speed for v in _bg(w)]
    assert parked in w.road.vehicles
    assert w.background_speed() == pytest.approx(float(np.mean(bg)))
    assert np.isnan(_env(lambda rng: _road(rng, background=False)).world.background_speed())


def test_parked_cars_fill_the_parking_strip_away_from_the_scenario_actors():
    def build(rng):
        w = World(roads.straight_road(200.0, 1, parking=True, speed_limit=10.0), rng)
        w.set_route([Leg(L0, 5.0, 190.0)])
        w.spawn_ego()
        w.add_prop_on_lane("cone", ("pa", "pb", 0), 100.0)  # the scenario's own actor
        return w

    w = _env(build).world
    parked = [o for o in w.road.objects if getattr(o, "role", None) == "parked"]
    assert len(parked) >= 20
    assert min(abs(o.position[0] - 100.0) for o in parked) >= 10.0
    assert all(o.kind == "parked" and abs(o.position[1] - 3.5) < 0.01 for o in parked)


def _flow_gaps(interval, speed, prefill, seconds=30.0):
    def build(rng):
        w = _road(rng, background=False, length=600.0)
        w.add_flow([L0], speed, source_dist_interval=interval, prefill=prefill)
        return w

    env = _env(build)
    start = sorted(v.position[0] for v in env.world.road.vehicles if getattr(v, "role", "") == "flow")
    _drive(env, seconds, speed=0.0)
    xs = sorted(v.position[0] for v in env.world.road.vehicles if getattr(v, "role", "") == "flow")
    return np.diff(start), np.diff(xs)


def test_flow_keeps_its_spacing_within_the_interval():
    lo, hi = 20.0, 30.0
    _, gaps = _flow_gaps((lo, hi), 8.0, prefill=False)
    assert len(gaps) >= 6
    assert gaps.min() >= lo - 0.1 and gaps.max() <= hi + 8.0 * DT + 0.1


def test_flow_prefill_fills_the_path_at_the_interval():
    lo, hi = 20.0, 30.0
    start, _ = _flow_gaps((lo, hi), 8.0, prefill=True, seconds=1.0)
    assert len(start) >= 15  # 600 m of lane
    assert start.min() >= lo - 1e-6 and start.max() <= hi + 1e-6


def test_opposite_actor_flow_source_and_sink():
    def build(rng):
        w = _road(rng, n_back=1, background=False, length=600.0)
        w.add_opposite_flow(BACK, 300.0, (30.0, 40.0), speed_limit=10.0)  # 36 km/h: 84 m
        return w

    env = _env(build)
    fl = env.world.flows[0]
    assert fl.source_s == pytest.approx(216.0) and fl.sink_s == pytest.approx(384.0)
    assert fl.speed == pytest.approx(10.0)
    _drive(env, 40.0, speed=0.0)
    cars = fl.cars
    assert cars
    # Lane "b"->"a" runs from x = 600 to 0: the cars live between x = 384 and 216.
    assert all(600.0 - 384.0 - 1.0 <= v.position[0] <= 600.0 - 216.0 + 1.0 for v in cars)


def test_add_flow_needs_a_spacing():
    w = _road(np.random.default_rng(0))
    with pytest.raises(ValueError, match="gap"):
        w.add_flow([L0], 5.0)
    with pytest.raises(ValueError, match="source_dist_interval"):
        w.add_flow([L0], 5.0, source_dist_interval=(30.0, 20.0))


def _fingerprint(seed: int) -> bytes:
    env = _env(lambda rng: _road(rng, n_back=1), seed=seed)
    _drive(env, 20.0)
    w = env.world
    return np.array([[*v.position, v.speed] for v in w.road.vehicles]).tobytes()


def test_same_seed_same_traffic():
    assert _fingerprint(3) == _fingerprint(3)


def _loop_neighbours(road, vehicle, lane_index):
    """The neighbour search as the plain per-car loop (the reference the vectorised one
    must match)."""
    from highway_env.road.lane import CircularLane

    lane = road.network.get_lane(lane_index)
    s = lane.local_coordinates(vehicle.position)[0]
    _from, _to, _id = lane_index
    offsets = [(lane, 0.0)]
    for nxt_to, nxt in road.network.graph.get(_to, {}).items():
        if nxt_to != _from and nxt:
            offsets.append((nxt[min(_id, len(nxt) - 1)], lane.length))
    for frm, to_dict in road.network.graph.items():
        if frm != _to and to_dict.get(_from):
            prev = to_dict[_from][min(_id, len(to_dict[_from]) - 1)]
            offsets.append((prev, -prev.length))
    s_front = s_rear = v_front = v_rear = None
    leads = getattr(vehicle, "leads", None)
    for v in road.vehicles + road.objects:
        if v is vehicle:
            continue
        for ln, off in offsets:
            s_v, lat_v = ln.local_coordinates(v.position)
            if not ln.on_lane(v.position, s_v, lat_v, margin=1):
                continue
            if (off != 0.0 or isinstance(ln, CircularLane)) and not 0.0 <= s_v <= ln.length:
                continue
            s_v += off
            if s <= s_v and (s_front is None or s_v <= s_front) and (leads is None or leads(v)):
                s_front, v_front = s_v, v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear, v_rear = s_v, v
            break
    return v_front, v_rear


@pytest.mark.parametrize("build", [lambda rng: _road(rng, n_back=1), _junction_world])
def test_vectorised_neighbour_search_matches_the_loop(build):
    env = _env(build, seed=2)
    road = env.world.road
    checked = 0
    for k in range(int(16 / DT)):
        e = env.world.ego
        env.tick([np.clip((6.0 - e.speed) / 3.0, -1, 1), 0.0])
        if k % 40:
            continue
        for v in road.vehicles:
            for li in road.network.lanes_dict():
                assert road.neighbour_vehicles(v, li) == _loop_neighbours(road, v, li)
                checked += 1
    assert checked > 200


def test_junction_traffic_does_not_lock_up_in_the_box():
    """Cars from four entries cross one box for a minute: none stands in it for long."""
    env = _env(_junction_world, seed=4)
    w = env.world
    jn = w.layout.junctions[0]
    while w.background._junction_state != "on":
        e = w.ego
        env.tick([np.clip((7.0 - e.speed) / 3.0, -1, 1), 0.0])
    standing, worst, through = {}, 0, set()
    for _ in range(int(60 / DT)):
        env.tick([-1.0, 0.0])  # the ego stops short of the box and waits there
        for v in _bg(w):
            if np.max(np.abs(v.position - jn.center)) < jn.radius:
                through.add(id(v))
                standing[id(v)] = standing.get(id(v), 0) + 1 if v.speed < 0.1 else 0
                worst = max(worst, standing[id(v)])
    assert np.max(np.abs(w.ego.position - jn.center)) > jn.radius
    assert len(through) >= 6 and worst * DT < 10.0


def test_a_lane_that_runs_back_from_a_lane_end_holds_no_leader():
    """The interurban road's two directions share their end node: the oncoming lane "k"->"a"
    ends where the forward lane "a"->"j" starts. Taken for its continuation (a U-turn), a car
    on the forward lane was the leader of an oncoming car near that end, projected beside it
    on its lane, and the oncoming flow stopped for the ego's queue (bench2drive220 0073)."""
    lay = roads.left_exit_road(200.0, 120.0, 20.0)
    w = World(lay, np.random.default_rng(0))
    w.background.enabled = False
    w.set_route([Leg(("a", "j", 0), 10.0, 100.0)])
    w.spawn_ego()
    onc = lay.lane(("k", "a", 0))
    car = w.add_car(("k", "a", 0), onc.length - 40.0, 10.0, cls=BackgroundCar)
    w.add_car(("a", "j", 0), 30.0, 0.0, cls=BackgroundCar)  # beside it, the other way
    w.road._snap = None
    front, _ = w.road.neighbour_vehicles(car, car.lane_index)
    assert front is None  # neither that car nor the ego (10 m up the forward lane)
    ahead = w.add_car(("k", "a", 0), onc.length - 20.0, 0.0, cls=BackgroundCar)
    w.road._snap = None
    assert w.road.neighbour_vehicles(car, car.lane_index)[0] is ahead  # its own lane leads
