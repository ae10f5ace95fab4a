"""The snapshot privileged agents get: only the present, read-only, nothing of the script."""
from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest

from eta_bench.agents.cruise import CruiseAgent
from eta_bench.record import DT
from eta_bench.scenarios.registry import get
from eta_bench.sim import snapshot as sn
from eta_bench.sim.env import EtaEnv, Observation
from eta_bench.sim.world import RouteSpec

# Every field a privileged agent may reach, per type. A new field is a decision: add it here.
ALLOWED = {
    sn.Snapshot: {"tick", "time", "ego", "actors", "lights", "stop_signs", "road", "route"},
    sn.ActorState: {"actor_id", "kind", "x", "y", "heading", "length", "width", "vx", "vy",
                    "speed", "ax", "ay", "yaw_rate", "lane", "brake_lights", "blinker"},
    sn.LightState: {"light_id", "state", "held", "lanes"},
    sn.StopSignState: {"lane", "s"},
    sn.RoadMap: {"lanes", "junctions", "sample_points", "sample_lane"},
    sn.LaneGeometry: {"index", "points", "s", "headings", "length", "width", "speed_limit",
                      "successors", "junction", "straight"},
    sn.JunctionGeometry: {"center", "radius", "approaches", "exits", "connectors", "major_arms"},
    sn.EgoRoute: {"points", "s", "commands", "legs", "lanes", "length"},
    sn.RouteLeg: {"lane", "s0", "s1", "command"},
}
SCALARS = (bool, int, float, str, type(None), np.integer, np.floating, np.bool_)


def _env(type_name: str, params: dict | None = None, seed: int = 1) -> EtaEnv:
    st = get(type_name)
    env = EtaEnv(RouteSpec("t", type_name, st.resolve(params or {}), seed=seed),
                 lambda pp, rng: st.builder(pp, rng))
    env.reset(seed=seed)
    return env


def _drive(env: EtaEnv, ticks: int, agent=None) -> Observation:
    agent = agent or CruiseAgent()
    obs = env.observation((), privileged=True)
    for _ in range(ticks):
        env.tick(agent.act(obs))
        obs = env.observation((), privileged=True)
    return obs


def walk(value, path: str = "snapshot", seen=None) -> list[str]:
    """Every problem reachable from a snapshot value: a field not in ALLOWED, a mutable or
    unknown type (a live simulator object, a list, a dict, a callable), a writable array."""
    seen = seen if seen is not None else set()
    if id(value) in seen:
        return []
    seen.add(id(value))
    bad = []
    if isinstance(value, SCALARS):
        return bad
    if isinstance(value, np.ndarray):
        if value.flags.writeable:
            bad.append(f"{path}: writable array")
        if value.dtype.kind not in "biuf":
            bad.append(f"{path}: array of {value.dtype}")
        return bad
    if isinstance(value, tuple):
        for k, x in enumerate(value):
            bad += walk(x, f"{path}[{k}]", seen)
        return bad
    if isinstance(value, types.MappingProxyType):
        for k, x in value.items():
            bad += walk(k, f"{path} key", seen) + walk(x, f"{path}[{k!r}]", seen)
        return bad
    cls = type(value)
    if cls not in ALLOWED:
        return [f"{path}: {cls.__module__}.{cls.__name__} is not a snapshot type"]
    if not dataclasses.is_dataclass(value) or not cls.__dataclass_params__.frozen:
        return [f"{path}: {cls.__name__} is not a frozen dataclass"]
    names = {f.name for f in dataclasses.fields(value)}
    extra = set(vars(value)) - names if hasattr(value, "__dict__") else set()
    for n in sorted((names | extra) - ALLOWED[cls]):
        bad.append(f"{path}.{n}: not an allowed field of {cls.__name__}")
    for n in sorted(names & ALLOWED[cls]):
        bad += walk(getattr(value, n), f"{path}.{n}", seen)
    return bad


@pytest.mark.parametrize("type_name", ["ParkingCutIn", "DynamicObjectCrossing",
                                       "OppositeVehicleRunningRedLight", "ParkedObstacleTwoWays",
                                       "VanillaNonSignalizedTurnEncounterStopsign"])
def test_snapshot_exposes_only_the_listed_fields(type_name):
    """No script attribute (trigger, path, speed profile, ignore_signals), spawn schedule or
    other actor's route is reachable from what a privileged agent gets."""
    obs = _drive(_env(type_name), 30)
    assert not hasattr(obs, "world")
    assert {f.name for f in dataclasses.fields(Observation)} == {
        "tick", "time", "speed", "pose", "target_points", "command", "progress", "route",
        "images", "snapshot"}
    assert walk(obs.snapshot) == []
    assert obs.snapshot.actors, "the scene has actors"


def test_walk_catches_a_leak():
    """The walker itself can fail: a live object or a writable array is reported."""
    obs = _drive(_env("ParkingCutIn"), 2)
    leaky = dataclasses.replace(obs.snapshot, actors=obs.snapshot.actors + (object(),))
    assert any("not a snapshot type" in b for b in walk(leaky))
    arr = np.zeros(3)
    leaky = dataclasses.replace(obs.snapshot.route, points=arr)
    assert any("writable array" in b for b in walk(leaky))


def test_snapshot_is_read_only():
    snap = _drive(_env("ParkingCutIn"), 2).snapshot
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.ego.x = 0.0
    with pytest.raises(ValueError):
        snap.route.points[0, 0] = 1.0
    with pytest.raises(TypeError):
        snap.road.lanes[("x", "y", 0)] = None


def test_unprivileged_agents_get_no_snapshot():
    env = _env("ParkingCutIn")
    assert env.observation((), privileged=False).snapshot is None


@pytest.mark.slow
def test_kinematics_by_difference_over_one_tick():
    """Acceleration and yaw rate are the change of velocity and heading over the last tick;
    brake lights are on while decelerating."""
    env = _env("HardBreakRoute")
    agent = CruiseAgent()
    obs = env.observation((), privileged=True)
    prev = {a.actor_id: a for a in obs.snapshot.actors}
    braked = False
    for _ in range(400):
        env.tick(agent.act(obs))
        obs = env.observation((), privileged=True)
        for a in obs.snapshot.actors:
            p = prev.get(a.actor_id)
            if p is None:
                continue
            assert a.ax == pytest.approx((a.vx - p.vx) / DT, abs=1e-9)
            assert a.ay == pytest.approx((a.vy - p.vy) / DT, abs=1e-9)
            dyaw = (a.heading - p.heading + np.pi) % (2 * np.pi) - np.pi
            assert a.yaw_rate == pytest.approx(dyaw / DT, abs=1e-9)
            assert a.brake_lights == (a.accel_along < -sn.BRAKE_LIGHT_DECEL)
            braked |= a.brake_lights
        prev = {a.actor_id: a for a in obs.snapshot.actors}
        if env.termination is not None:
            break
    assert braked, "the lead car of HardBreakRoute brakes"


def test_light_state_and_time_held():
    """The red-light type: all lights red for 5 s, then the ego's light green, the others red
    for good. Each light's clock restarts at its change and runs on otherwise."""
    env = _env("VanillaSignalizedTurnEncounterRedLight", {"turn": "right"})

    class Stand:
        def act(self, obs):
            return np.array([-1.0, 0.0])

    seen = []
    obs = env.observation((), privileged=True)
    for _ in range(300):
        env.tick(Stand().act(obs))
        obs = env.observation((), privileged=True)
        seen.append([(tl.state, tl.held) for tl in obs.snapshot.lights])
    world_lights = env.world.lights
    changed = 0
    for k, tl in enumerate(world_lights):
        states = [s[k][0] for s in seen]
        helds = [s[k][1] for s in seen]
        assert states[-1] == tl.state(obs.snapshot.time)
        changes = [i for i in range(1, len(states)) if states[i] != states[i - 1]]
        if changes:
            changed += 1
            assert [(states[i - 1], states[i]) for i in changes] == [("red", "green")]
            assert (changes[0] + 1) * DT == pytest.approx(5.0, abs=2 * DT)
        else:
            assert set(states) == {"red"}
        for i in changes:
            assert helds[i] < 2 * DT  # the clock restarts at a change
            assert helds[i - 1] > helds[i]
        for i in range(1, len(states)):
            if i not in changes:
                assert helds[i] == pytest.approx(helds[i - 1] + DT)
    assert changed == 1, "only the ego's light turns green"


def test_road_map_matches_the_lanes():
    env = _env("SignalizedJunctionLeftTurn")
    snap = env.observation((), privileged=True).snapshot
    net = env.world.layout.network
    for idx, g in snap.road.lanes.items():
        ln = net.get_lane(idx)
        for s in (0.0, 0.37 * g.length, g.length):
            assert np.allclose(g.position(s, 1.0), ln.position(s, 1.0), atol=0.05)
            p = ln.position(s, 0.8)
            s_l, lat = g.local_coordinates(p)
            assert s_l == pytest.approx(s, abs=0.05) and lat == pytest.approx(0.8, abs=0.05)
        assert set(g.successors) == {(idx[1], c, i) for c, lst in net.graph.get(idx[1], {}).items()
                                     for i in range(len(lst))}
    in_jn = {li for jn in env.world.layout.junctions for li in jn.connectors.values()}
    assert {li for li, g in snap.road.lanes.items() if g.junction >= 0} == in_jn
    assert snap.road.closest_lane(env.world.ego.position) == env.world.ego.lane_index


@pytest.mark.slow
def test_the_privileged_example_agent_reads_the_snapshot():
    """examples/privileged_agent.py brakes behind the lead car of HardBreakRoute by the snapshot."""
    from pathlib import Path

    from eta_bench.agents.base import load_agent
    from eta_bench.record import EventKind
    from eta_bench.runner import run_route

    agent = load_agent(str(Path(__file__).parents[2] / "examples" / "privileged_agent.py"))
    assert agent.privileged and agent.name == "corridor"
    st = get("HardBreakRoute")
    log = run_route(agent, RouteSpec("t", "HardBreakRoute", st.resolve({}), seed=1))
    kinds = {e.kind for e in log.events}
    assert EventKind.COLLISION_VEHICLE not in kinds, kinds
    assert log.trace["speed"].min() < 1.0  # it stopped behind the braking car


def test_route_lanes_follow_the_two_ways_flag():
    """While a TwoWays scenario runs, the oncoming lanes count as the ego's route lanes (the
    wrong-direction check is off); the route's points stay the same object."""
    env = _env("AccidentTwoWays")
    before = env.observation((), privileged=True).snapshot.route
    own = set(before.lanes)
    oncoming = {(b, a, i) for (a, b, _) in own
                for i in range(len(env.world.layout.network.graph.get(b, {}).get(a, [])))}
    assert oncoming and not oncoming & own
    env.world.two_ways = True
    during = env.observation((), privileged=True).snapshot.route
    assert oncoming <= set(during.lanes) and own <= set(during.lanes)
    assert during.points is before.points
    env.world.two_ways = False
    assert set(env.observation((), privileged=True).snapshot.route.lanes) == own


def _lane_now(road, a):
    li = road.closest_lane(a.position, float(a.heading))
    return li if road.lane(li).on_lane(a.position, sn.WALKER_LANE_MARGIN) else None


def test_a_standing_props_lane_is_kept_and_a_moved_one_is_looked_up_again():
    """ParkingExit's strip holds dozens of parked props: their lanes are looked up once, and
    again when a prop moves (a walker walks, a prop is pushed)."""
    env = _env("ParkingExit")
    world = env.world
    obs = _drive(env, 2)
    objects = list(world.road.objects)
    assert len(objects) >= 10
    road = obs.snapshot.road
    by_id = {a.actor_id: a for a in obs.snapshot.actors}
    for o in objects:
        assert by_id[int(o.actor_id)].lane == _lane_now(road, o)
    off = objects[0]
    target = next(ln for li, ln in road.lanes.items()
                  if li != _lane_now(road, off) and ln.junction < 0 and ln.length > 20.0)
    off.position = np.array(target.position(target.length / 2, 0.0))
    off.heading = target.heading_at(target.length / 2)
    obs = env.observation((), privileged=True)
    moved = next(a for a in obs.snapshot.actors if a.actor_id == int(off.actor_id))
    assert moved.lane == _lane_now(road, off) == target.index


def _flow_turns(rng):
    """A junction with one car per connector of one arm (a flow each, placed 15 m apart on
    its approach), the ego standing on another arm's approach."""
    from eta_bench.sim import roads
    from eta_bench.sim.world import Leg, World

    lay = roads.junction(arm_length=80.0, speed_limit=10.0)
    jn = lay.junctions[0]
    w = World(lay, rng)
    w.background.enabled = False
    a = jn.approaches[0]
    w.set_route([Leg(a, 0.0, 20.0)])
    w.spawn_ego(s=5.0)
    for n, m in enumerate((0, 1, 3)):  # straight, right, left; one car each, 15 m apart
        w.add_flow([jn.approaches[2], jn.connectors[(2, m)], jn.exits[m]], 8.0,
                   source_dist_interval=(500.0, 600.0), source_s=15.0 * n)
    return w


def test_cars_signal_the_turn_they_take_at_a_junction():
    """A car whose path turns at the junction ahead signals that way (CARLA frame: clockwise
    is right) from BLINK_DIST before its connector and on it; a car going straight, or still
    far from the junction, does not."""
    env = EtaEnv(RouteSpec("t", "Test", seed=0), lambda p, rng: _flow_turns(rng))
    env.reset(seed=0)
    w = env.world
    net = w.road.network
    seen = {}
    for _ in range(int(14.0 / DT)):
        env.tick([-1.0, 0.0])
        snap = env.observation((), True).snapshot
        for fl in w.flows:
            for car in fl.cars:
                st = next(s for s in snap.actors if s.actor_id == car.actor_id)
                con = net.get_lane(fl.route[1])
                turn = (con.heading_at(con.length) - con.heading_at(0.0) + np.pi) % (2 * np.pi) - np.pi
                start = net.get_lane(fl.route[0])
                if car.lane_index == fl.route[0]:
                    to_go = start.length - start.local_coordinates(car.position)[0]
                else:  # in the junction (signalling) or past it (not)
                    to_go = 0.0 if car.lane_index[0] == fl.route[1][0] else np.inf
                want = int(np.sign(turn)) if abs(turn) >= sn.BLINK_TURN and to_go <= sn.BLINK_DIST else 0
                seen.setdefault(fl.route[1], set()).add((st.blinker, want, to_go > sn.BLINK_DIST))
    signs = set()
    for con, obs in seen.items():
        assert all(b == want for b, want, _ in obs), (con, obs)
        signs |= {b for b, _, _ in obs}
        assert any(far for _, _, far in obs)  # each seen far off, with its signal off, too
    assert signs == {-1, 0, 1}  # a left, a right and a straight path all seen
