"""Known-answer tests of every event detector on small hand-built scenes."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.record import EventKind, Termination
from eta_bench.sim import actors as ac
from eta_bench.sim import roads
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.events import BLOCKED_S, ROUTE_TIMEOUT_MIN, TICK_CAP
from eta_bench.sim.world import Leg, RouteSpec, World

LANE = ("a", "b", 0)


def scene(extra=None, length=200.0, n_back=0, v0=0.0, start=5.0):
    """A straight one-lane road along +x; the route runs from s=start to length-5."""

    def build(params, rng):
        w = World(roads.straight_road(length, 1, n_back, 13.9), rng)
        w.background.enabled = False  # these scenes test the detectors, not the traffic
        w.set_route([Leg(LANE, start, length - 5.0)])
        w.spawn_ego(speed=v0)
        if extra:
            extra(w)
        return w

    return build


def make(build, scenario_type="Test", **config) -> EtaEnv:
    """The env of a hand-built scene; `scenario_type` decides only whether a ScenarioTimeout
    can run ("Test" has none, "Accident" has one)."""
    env = EtaEnv(RouteSpec("t", scenario_type), build, config=config or None)
    env.reset(seed=0)
    return env


def drive(env, speed_of, steer_of=lambda env: 0.0, max_ticks=5000):
    """Drive with a P speed controller to speed_of(env) [m/s] and steering steer_of(env)."""
    while env.termination is None and env.world.tick < max_ticks:
        v = env.world.ego.speed
        acc = np.clip((speed_of(env) - v) / 2.0, -1.0, 1.0)
        env.tick([acc, steer_of(env)])
    return env.episode_log("test")


def kinds(log):
    return [e.kind for e in log.events]


def test_clean_drive_reaches_without_events():
    log = drive(make(scene()), lambda env: 10.0)
    assert log.termination == Termination.REACHED
    assert kinds(log) == []
    # Reached by the rule (RC > 99 %, within 10 m of the end), not earlier: the last tick's
    # position is within 10 m of the route's end and the tick before had passed 99 % less the
    # 0.5 m one tick drives. (The last progress is set to the full length once reached.)
    end = np.array([200.0 - 5.0, 0.0])
    assert np.hypot(log.trace["x"][-1] - end[0], log.trace["y"][-1] - end[1]) < 10.0
    assert log.trace["progress"][-2] >= 0.99 * log.route_length - 1.0


def _light(state):
    def extra(w):
        w.add_light([(LANE, 60.0)], state_override=lambda t: state)
    return extra


def test_driving_through_a_red_light_is_one_infraction():
    log = drive(make(scene(_light("red"))), lambda env: 10.0)
    assert kinds(log) == [EventKind.RED_LIGHT]
    # The rear crossed the line (s = 60): the event's ego position is just past it
    # (x = s + half the car's length, within one tick of 0.5 m).
    assert log.events[0].x == pytest.approx(60.0 + 2.5, abs=0.6)


def test_green_light_is_no_infraction():
    log = drive(make(scene(_light("green"))), lambda env: 10.0)
    assert kinds(log) == []


def _stop(w):
    w.add_stop_sign(LANE, 60.0)


def test_rolling_through_a_stop_sign_is_an_infraction():
    log = drive(make(scene(_stop)), lambda env: 5.0)
    assert kinds(log) == [EventKind.STOP_SIGN]


def test_a_full_stop_at_the_stop_sign_is_none():
    stopped = {"t": 0.0}

    def speed(env):
        front = env.world.ego.position[0] + 2.5
        if front < 58.5 and stopped["t"] == 0.0:
            return 6.0 if front < 50 else 1.0
        stopped["t"] += 0.05
        return 0.0 if stopped["t"] < 1.5 else 8.0

    log = drive(make(scene(_stop)), speed)
    assert kinds(log) == [] and log.termination == Termination.REACHED


def test_hitting_a_parked_car_counts_once_as_a_vehicle_collision():
    def extra(w):
        w.add_prop_on_lane("parked", LANE, 60.0)

    log = drive(make(scene(extra)), lambda env: 8.0)
    # The ego stops at the parked car and pushes against it for 60 s: one event (same actor
    # in 5 s), and the collision does not end the route (Bench2Drive keeps driving); being
    # pinned there does, by the blocked test.
    assert kinds(log) == [EventKind.COLLISION_VEHICLE, EventKind.BLOCKED]
    assert log.events[0].other_kind == "parked"
    assert log.termination == Termination.BLOCKED
    assert log.trace["x"].max() + 2.5 < 60.0 - 2.3 + 0.03  # never through the car


def test_hitting_a_cone_is_a_layout_collision():
    log = drive(make(scene(lambda w: w.add_prop_on_lane("cone", LANE, 60.0))), lambda env: 8.0)
    assert kinds(log) == [EventKind.COLLISION_LAYOUT, EventKind.BLOCKED]


def test_hitting_a_pedestrian():
    def extra(w):
        p = w.layout.lane(LANE).position(60.0, 0.0)
        w.add_walker([p, p + np.array([0.0, 0.01])], 0.0, "pedestrian")

    log = drive(make(scene(extra)), lambda env: 8.0)
    assert kinds(log) == [EventKind.COLLISION_PEDESTRIAN]
    assert log.termination == Termination.REACHED  # a collision does not end the route


def test_a_collision_while_standing_still_is_not_counted():
    def extra(w):
        p = w.ego.position
        # A pedestrian walks into the standing ego from its right.
        w.add_walker([p + np.array([0.0, 6.0]), p + np.array([0.0, -6.0])], 1.5, "pedestrian")

    env = make(scene(extra))
    for _ in range(200):
        env.tick([-1.0, 0.0])
    assert env.monitor.events == []


def test_leaving_the_road_is_driving_outside_route_lanes_then_deviation():
    def steer(env):
        return 0.25 if env.world.ego.position[0] > 40 else 0.0

    log = drive(make(scene()), lambda env: 8.0, steer)
    off = log.trace["off_route"]
    assert off[:50].sum() == 0 and off.sum() > 10
    assert log.termination == Termination.ROUTE_DEVIATION
    assert kinds(log)[-1] == EventKind.ROUTE_DEVIATION


def test_standing_still_for_61_s_is_blocked():
    env = make(scene())
    log = drive(env, lambda env: 0.0)
    assert log.termination == Termination.BLOCKED
    # Blocked once standing > 60 s: the tick after 1200 ticks of standing.
    assert log.ticks == int(BLOCKED_S * 20) + 1
    assert kinds(log) == [EventKind.BLOCKED]


def _zone(start, end):
    def extra(w):
        w.scenario_zone = (start, end)
    return extra


def test_the_blocked_test_is_off_while_a_scenario_timeout_runs():
    # The ego stands inside the scenario's zone from the start: Accident has a ScenarioTimeout
    # (240 s, longer than the tick cap), so the route is never ended as blocked.
    env = make(scene(_zone(0.0, 100.0)), scenario_type="Accident")
    log = drive(env, lambda env: 0.0)
    assert log.termination == Termination.TICK_RUNTIME and log.ticks == TICK_CAP
    assert kinds(log) == []


def test_the_blocked_test_runs_outside_the_zone_and_in_types_without_a_timeout():
    # The same stand, outside the zone: blocked after 60 s.
    log = drive(make(scene(_zone(50.0, 100.0)), scenario_type="Accident"), lambda env: 0.0)
    assert log.termination == Termination.BLOCKED and log.ticks == int(BLOCKED_S * 20) + 1
    # Inside the zone of a type without a ScenarioTimeout (HardBreakRoute): blocked too.
    log = drive(make(scene(_zone(0.0, 100.0)), scenario_type="HardBreakRoute"), lambda env: 0.0)
    assert log.termination == Termination.BLOCKED and log.ticks == int(BLOCKED_S * 20) + 1


def test_the_blocked_timer_restarts_when_the_scenario_timeout_ends():
    # Zone 10-40 m: drive 20 m, stand 30 s inside the zone (no blocked timer), drive out of
    # it, then stand: blocked exactly 60 s after the second stop, not counting the first.
    state = {"second": None}

    def speed(env):
        p, t = env.monitor.progress, env.world.time
        if p < 20.0 and t < 10.0:
            return 5.0
        if t < 40.0:
            return 0.0
        if p < 45.0:
            return 5.0
        if state["second"] is None and env.world.ego.speed < 0.1:
            state["second"] = env.world.tick
        return 0.0

    log = drive(make(scene(_zone(10.0, 40.0)), scenario_type="Accident"), speed)
    assert log.termination == Termination.BLOCKED
    stopped = int(np.argmax((log.trace["speed"] < 0.1) & (log.trace["progress"] >= 45.0)))
    assert log.ticks - stopped == int(BLOCKED_S * 20) + 1


def test_a_stuck_agent_ends_at_the_tick_cap_as_tick_runtime():
    # Pinned against a parked car, full throttle, inside a ScenarioTimeout zone: nothing else
    # ends the route; the 4000-tick cap does, with the completion reached so far.
    def extra(w):
        w.add_prop_on_lane("parked", LANE, 60.0)
        w.scenario_zone = (0.0, 195.0)

    env = make(scene(extra), scenario_type="Accident")
    log = drive(env, lambda env: 20.0)
    assert log.termination == Termination.TICK_RUNTIME
    assert log.ticks == TICK_CAP
    from eta_bench.metrics import route
    assert route.status(log) == "Failed - TickRuntime"
    rc = route.route_completion(log)
    assert rc == pytest.approx(100.0 * log.trace["progress"][-1] / log.route_length, abs=0.01)
    assert 20.0 < rc < 30.0 and route.driving_score(log) == pytest.approx(rc * 0.6, abs=0.01)


def test_the_tick_cap_ends_the_route():
    # 0.5 m/s is not "blocked" (>= 0.1 m/s) and far too slow for a 200 m route.
    log = drive(make(scene(), time_limit=1e9), lambda env: 0.5)
    assert log.termination == Termination.TICK_RUNTIME
    assert log.ticks == TICK_CAP


def test_route_timeout():
    log = drive(make(scene(), time_limit=10.0), lambda env: 0.5)
    assert log.termination == Termination.ROUTE_TIMEOUT and log.ticks == 200


def test_bench2drive_route_timeout_grows_with_the_advance():
    # 300 s, plus 1 / (0.1 x 13.9 m/s) s per metre advanced: never reached before the cap.
    env = make(scene())
    assert env.monitor.time_limit == ROUTE_TIMEOUT_MIN
    log = drive(env, lambda env: 0.5)
    advanced = log.trace["progress"][-1]
    assert env.monitor.time_limit == pytest.approx(300.0 + advanced / 1.39)
    assert log.termination == Termination.TICK_RUNTIME


def test_blocking_an_emergency_vehicle_is_a_failure_to_yield():
    def extra(w):
        ev = w.add_car(LANE, 0.0, 15.0, target_speed=20.0, cls=ac.EmergencyVehicle)
        ev.enable_lane_change = False

    env = make(scene(extra, length=300.0, start=40.0, v0=8.0))
    log = drive(env, lambda env: 8.0)
    assert kinds(log).count(EventKind.YIELD_EMERGENCY) == 1


def test_scenario_timeout():
    def extra(w):
        w.scenario_zone = (10.0, 50.0)
        w.scenario_timeout = 5.0

    def speed(env):  # drive into the zone, wait there 8 s, then go on
        return 0.0 if 20.0 < env.monitor.progress and env.world.time < 14.0 else 8.0

    log = drive(make(scene(extra), scenario_type="Accident"), speed)
    assert kinds(log) == [EventKind.SCENARIO_TIMEOUT]
    assert log.termination == Termination.REACHED
    # A type without a ScenarioTimeout: the same wait is no infraction.
    log = drive(make(scene(extra), scenario_type="PedestrianCrossing"), speed)
    assert kinds(log) == [] and log.termination == Termination.REACHED


def test_the_scenario_timeout_is_240_s_by_default():
    w = World(roads.straight_road(100.0, 1), np.random.RandomState(0))
    assert w.scenario_timeout == 240.0


def test_speed_never_goes_negative():
    env = make(scene(v0=5.0))
    for _ in range(100):
        env.tick([-1.0, 0.0])
    assert env.world.ego.speed == 0.0
    assert np.all(env.episode_log("t").trace["speed"] >= 0.0)
