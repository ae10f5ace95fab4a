"""Bench2Drive's event rules at their edges, on small hand-built worlds (scoring.md).

Most tests place the ego by hand, tick by tick, and ask the event monitor what it saw, so that
a rule's limit (5 s, 5 m, 0.1 m/s, 99 %, 10 m, the stop zone, lane margins) can be met exactly;
the collision ones drive it into the actor at a set speed, the physics resolving each step, and
the others that drive step the real env. None depends on a suite route's geometry.
"""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.record import DT, EventKind, Termination
from eta_bench.sim import actors as ac
from eta_bench.sim import events as E
from eta_bench.sim import roads
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.events import EventMonitor
from eta_bench.sim.world import Leg, RouteSpec, World
from eta_bench.sim.physics import Physics

LANE = ("a", "b", 0)
LANE1 = ("a", "b", 1)
ONCOMING = ("b", "a", 0)


class Probe:
    """A world with background traffic off and its event monitor; `at` puts the ego somewhere,
    advances the clock one tick and runs the monitor as the env does after a physics tick."""

    def __init__(self, layout=None, legs=None, extra=None, two_ways=False, time_limit=None):
        layout = layout or roads.straight_road(400.0, 1)
        w = World(layout, np.random.RandomState(0))
        w.background.enabled = False
        w.set_route(legs or [Leg(LANE, 0.0, 100.0)])
        w.spawn_ego()
        w.two_ways = two_ways
        if extra:
            extra(w)
        self.w = w
        self.physics = Physics(w)
        self.m = EventMonitor(w, self.physics, time_limit, scenario_timeout=True)

    def at(self, x, y=0.0, speed=10.0, heading=None, t=None):
        w, ego = self.w, self.w.ego
        self.physics.before()
        ego.position = np.array([x, y], dtype=float)
        ego.speed = float(speed)
        if heading is not None:
            ego.heading = float(heading)
        w.time = w.time + DT if t is None else float(t)
        w.tick += 1
        self.physics.resolve()
        return self.m.update()

    def drive(self, x1, speed=10.0, y=0.0, t=None):
        """Drive the ego along y from where it stands towards x1 at `speed` [m/s], speed x DT a
        tick, each step resolved by the physics; stops on the first tick with a contact and
        returns that tick's contacts ([] when it got to x1 untouched). `t`: the clock of the
        first tick."""
        x = float(self.w.ego.position[0])
        while x < x1 - 1e-9:
            x = min(x + speed * DT, x1)
            self.at(x, y=y, speed=speed, t=t)
            t = None
            if self.physics.contacts:
                return self.physics.contacts
        return []

    def walk(self, x0, x1, step=0.5, **kw):
        """Move along x from x0 to x1 (inclusive) in `step` metres; stops at a termination."""
        for x in np.arange(x0, x1 + 1e-9, step):
            term = self.at(x, **kw)
            if term is not None:
                return term
        return None

    def kinds(self):
        return [e.kind for e in self.m.events]

    @property
    def half(self) -> float:
        return self.w.ego.LENGTH / 2


# --- traffic lights -------------------------------------------------------------------------

def _light(state, lane=LANE, line=50.0):
    def extra(w):
        w.add_light([(lane, line)], state_override=state if callable(state) else (lambda t: state))
    return extra


@pytest.mark.parametrize("state, expected", [
    ("red", [EventKind.RED_LIGHT]), ("yellow", []), ("green", [])])
def test_only_red_counts_not_yellow(state, expected):
    p = Probe(extra=_light(state))
    p.walk(0.0, 80.0)
    assert p.kinds() == expected


def test_the_rear_crossing_decides_not_the_front():
    # The light turns red when the front is past the line but the rear is not: still an infraction.
    p = Probe(extra=_light(lambda t: "red" if t >= 1.0 else "green"))
    p.at(50.0 + 0.5, t=0.5)  # front past the line, rear 2 m before it (green)
    p.at(50.0 + p.half - 0.2, t=1.0)  # red now, rear 0.2 m before the line
    assert p.kinds() == []
    p.at(50.0 + p.half + 0.2, t=1.05)  # the rear crosses on red
    assert p.kinds() == [EventKind.RED_LIGHT]


def test_a_light_that_turns_red_after_the_rear_crossed_is_no_infraction():
    p = Probe(extra=_light(lambda t: "yellow" if t < 1.0 else "red"))
    p.at(50.0 + p.half - 0.2, t=0.9)
    p.at(50.0 + p.half + 0.2, t=0.95)  # rear crosses on yellow
    p.walk(60.0, 80.0)  # red from here on, well past the line
    assert p.kinds() == []


def test_one_red_light_counts_once():
    p = Probe(extra=_light("red"))
    p.walk(0.0, 95.0)
    assert p.kinds() == [EventKind.RED_LIGHT]


def test_the_red_light_of_another_lane_is_not_the_egos():
    # Two lanes; lane 1's light is red, lane 0's has none: driving in lane 0 is fine...
    p = Probe(roads.straight_road(400.0, 2), extra=_light("red", lane=LANE1))
    p.walk(0.0, 80.0)
    assert p.kinds() == []
    # ...and in lane 1 (3.5 m to the right) the same light is the ego's.
    q = Probe(roads.straight_road(400.0, 2), [Leg(LANE1, 0.0, 100.0)], extra=_light("red", lane=LANE1))
    q.walk(0.0, 80.0, y=roads.LANE_WIDTH)
    assert q.kinds() == [EventKind.RED_LIGHT]


def test_the_red_light_of_the_oncoming_direction_is_not_the_egos():
    # The oncoming lane's stop line lies across the ego's path in x, but for the other direction.
    road = roads.straight_road(400.0, 1, n_back=1)
    p = Probe(road, extra=_light("red", lane=ONCOMING, line=400.0 - 50.0))
    p.walk(0.0, 80.0)
    assert p.kinds() == []


def _junction_route(w, from_arm=0, to_arm=2):
    jn = w.layout.junctions[0]
    a, c, x = jn.approaches[from_arm], jn.connectors[(from_arm, to_arm)], jn.exits[to_arm]
    la, lc = w.layout.lane(a), w.layout.lane(c)
    return [Leg(a, 0.0, la.length), Leg(c, 0.0, lc.length), Leg(x, 0.0, 30.0)]


class JunctionProbe(Probe):
    def __init__(self, extra=None, from_arm=0, to_arm=2):
        layout = roads.junction(60.0)
        w0 = World(layout, np.random.RandomState(0))
        super().__init__(layout, _junction_route(w0, from_arm, to_arm), extra)

    def follow(self, s0=0.0, s1=None, step=0.5, lateral=0.0, **kw):
        """Drive along the route's own points from s0 to s1 [m] with the route's heading."""
        r = self.w.route
        s1 = r.length if s1 is None else s1
        for s in np.arange(s0, s1 + 1e-9, step):
            i = min(int(s), len(r.forward) - 1)
            f = r.forward[i]
            p = r.point_at(s) + lateral * np.array([-f[1], f[0]])
            term = self.at(*p, heading=float(np.arctan2(f[1], f[0])), **kw)
            if term is not None:
                return term
        return None


def test_a_red_light_of_the_crossing_road_is_not_the_egos():
    # Straight through a four-way crossing from the east arm: the south arm's light is red,
    # the ego's own is green.
    def extra(w):
        jn = w.layout.junctions[0]
        for arm, st in ((0, "green"), (1, "red")):
            lane = jn.approaches[arm]
            w.add_light([(lane, w.layout.lane(lane).length)], state_override=lambda t, st=st: st)

    p = JunctionProbe(extra)
    assert p.follow() == Termination.REACHED
    assert p.kinds() == []
    # The same drive with the ego's own light red is one infraction.
    def own_red(w):
        lane = w.layout.junctions[0].approaches[0]
        w.add_light([(lane, w.layout.lane(lane).length)], state_override=lambda t: "red")

    q = JunctionProbe(own_red)
    q.follow()
    assert q.kinds() == [EventKind.RED_LIGHT]


def test_an_emergency_vehicle_gone_from_the_road_does_not_hide_the_next_one():
    p = Probe()
    gone = p.w.add_car(LANE, 5.0, 0.0, cls=ac.EmergencyVehicle)
    second = p.w.add_car(LANE, 10.0, 0.0, cls=ac.EmergencyVehicle)
    p.w.road.vehicles.remove(gone)
    for _ in range(85):  # 4.25 s standing 10 m ahead of the second, in its lane
        p.at(20.0, speed=0.0)
    assert p.kinds() == [EventKind.YIELD_EMERGENCY] and p.m.events[0].other_id == second.actor_id


@pytest.mark.parametrize("aside, blocks", [(0.0, True), (1.9, True), (2.2, False)])
def test_blocking_an_emergency_vehicle_is_judged_along_its_own_heading(aside, blocks):
    # A vehicle heading 0.6 rad off the x axis; the ego 10 m ahead of it along that heading and
    # `aside` metres to its left, heading the same way, standing 4.25 s.
    p = Probe(roads.straight_road(400.0, 12))
    ev = p.w.add_car(LANE, 10.0, 0.0, cls=ac.EmergencyVehicle)
    ev.heading = 0.6
    fe, n = np.array([np.cos(0.6), np.sin(0.6)]), np.array([-np.sin(0.6), np.cos(0.6)])
    pos = ev.position + 10.0 * fe + aside * n
    for _ in range(85):
        p.at(*pos, speed=0.0, heading=0.6)
    assert p.kinds() == ([EventKind.YIELD_EMERGENCY] if blocks else []), aside


@pytest.mark.parametrize("x, y, ticks, blocks", [
    (20.0, 0.0, 85, True),  # 10 m ahead in its lane, 4.25 s
    (20.0, 0.0, 70, False),  # 3.5 s: not more than 4 s yet
    (35.0, 0.0, 85, False),  # 25 m ahead: not within 25 m
    (34.9, 0.0, 85, True),
    (20.0, 2.0, 85, False),  # 2 m aside: not within 2 m
])
def test_blocking_an_emergency_vehicle_within_its_limits(x, y, ticks, blocks):
    p = Probe(roads.straight_road(400.0, 2))
    p.w.add_car(LANE, 10.0, 0.0, cls=ac.EmergencyVehicle)
    for _ in range(ticks):
        p.at(x, y=y, speed=0.0)
    assert p.kinds() == ([EventKind.YIELD_EMERGENCY] if blocks else []), (x, y, ticks)
    if blocks:
        assert p.m.events[0].detail == (f"Agent failed to yield to an emergency vehicle at "
                                        f"(x={x:.1f}, y=0.0, z=0.0)")


# --- collisions: de-duplication ---------------------------------------------------------------

def _parked(w, x=30.0):
    return w.add_prop_on_lane("parked", LANE, x)


def test_the_same_actor_within_5_s_counts_once_and_after_5_s_again():
    # The car's rear is at 27.7 m, the ego's front 2.5 m ahead of its centre: from 25.0 m the
    # first tick at 10 m/s (0.5 m) runs into it, on a clock set to the tick.
    for gap, n in ((4.9, 1), (4.95, 1), (5.0, 2), (5.1, 2)):  # 4.95: the last tick before 5 s
        p = Probe()
        car = _parked(p.w)
        p.at(25.0, speed=0.0)
        assert p.drive(30.0, t=1.0) and p.w.time == 1.0
        p.at(10.0, speed=0.0)  # backed away
        car.position = np.array([60.0, 0.0])  # the same actor, 30 m further on
        p.at(55.0, speed=0.0)
        assert p.drive(70.0, t=1.0 + gap) and p.w.time == 1.0 + gap
        assert p.kinds() == [EventKind.COLLISION_VEHICLE] * n, gap


def test_a_collision_within_5_m_of_the_last_counts_once():
    # The same run-up to another car dx further on: the ego stops dx further on. The physics
    # leaves each stop within 1e-6 m of the other (not exactly dx), hence no case at 5.0 m.
    for dx, n in ((4.9, 1), (4.99, 1), (5.01, 2), (5.1, 2)):
        p = Probe()
        first = _parked(p.w, 30.0)
        p.at(24.0, speed=0.0)
        p.drive(40.0)
        assert p.kinds() == [EventKind.COLLISION_VEHICLE]
        p.at(20.0, speed=0.0)  # backed away; the first car is towed off
        p.w.road.objects.remove(first)
        second = _parked(p.w, 30.0 + dx)  # another actor
        p.at(24.0 + dx, speed=0.0)
        assert p.drive(40.0 + dx)[0].actor is second
        assert len(p.m.events) == n, dx
        assert p.m.events[0].x == pytest.approx(p.w.ego.position[0] - dx, abs=1e-6)


def test_a_standing_ego_is_not_at_fault_a_moving_one_is():
    # Creeping into the car from 1 cm short of it, speed x DT a tick.
    for speed, n in ((0.09, 0), (0.1, 1), (0.11, 1)):
        p = Probe()
        car = _parked(p.w)
        p.at(25.19, speed=0.0)
        (c,) = p.drive(26.0, speed=speed)
        assert c.actor is car and c.ego_speed == speed
        assert len(p.m.events) == n, speed


def test_collision_kinds_follow_the_other_actor():
    cases = [("pedestrian", EventKind.COLLISION_PEDESTRIAN), ("bicycle", EventKind.COLLISION_VEHICLE),
             ("vehicle", EventKind.COLLISION_VEHICLE), ("emergency", EventKind.COLLISION_VEHICLE),
             ("cone", EventKind.COLLISION_LAYOUT), ("door", EventKind.COLLISION_VEHICLE),
             ("accident", EventKind.COLLISION_VEHICLE), ("parked", EventKind.COLLISION_VEHICLE)]
    for kind, expected in cases:
        p = Probe()
        if kind in ("pedestrian", "bicycle", "vehicle"):
            other = p.w.add_walker([[30.0, 0.0], [30.0, 0.1]], 0.0, kind)
        elif kind == "emergency":
            other = p.w.add_car(LANE, 30.0, 0.0, cls=ac.EmergencyVehicle)
        else:
            other = p.w.add_prop_on_lane(kind, LANE, 30.0)
        p.at(20.0, speed=0.0)
        assert [c.actor for c in p.drive(40.0)] == [other], kind
        assert p.kinds() == [expected], kind
        assert p.m.events[0].other_kind == kind
    # Debris is flat (as in CARLA): driven over, no contact and no event.
    p = Probe()
    p.w.add_prop_on_lane("debris", LANE, 30.0)
    p.at(20.0, speed=0.0)
    assert p.drive(40.0) == [] and p.kinds() == []


# --- collisions with moving actors, in the real env --------------------------------------------

def _scene(extra, length=300.0, start=5.0, v0=0.0):
    def build(params, rng):
        w = World(roads.straight_road(length, 1, 0, 13.9), rng)
        w.background.enabled = False
        w.set_route([Leg(LANE, start, length - 5.0)])
        w.spawn_ego(speed=v0)
        extra(w)
        return w
    return build


def _drive(build, speed, max_ticks=3000):
    env = EtaEnv(RouteSpec("t", "Test"), build)
    env.reset(seed=0)
    while env.termination is None and env.world.tick < max_ticks:
        env.tick([np.clip((speed - env.world.ego.speed) / 2.0, -1.0, 1.0), 0.0])
    return env.episode_log("test")


def test_running_into_a_slower_moving_car_is_one_vehicle_collision():
    seen = {}

    def extra(w):
        seen["car"] = w.add_car(LANE, 40.0, 3.0, target_speed=3.0)

    log = _drive(_scene(extra, v0=10.0), 10.0)
    hits = [e for e in log.events if e.kind == EventKind.COLLISION_VEHICLE]
    assert len(hits) == 1 and hits[0].other_kind == "vehicle"
    assert hits[0].other_id == seen["car"].actor_id
    assert log.termination == Termination.REACHED


def test_a_crossing_bicycle_hit_is_a_vehicle_collision():
    def extra(w):
        # Starts across the lane when the ego is 20 m short of its path, 4 m/s, 12 m to go.
        w.add_walker([[80.0, 6.0], [80.0, -6.0]], 4.0, "bicycle", trigger=60.0)

    log = _drive(_scene(extra, v0=8.0), 8.0)
    hits = [e for e in log.events if e.kind == EventKind.COLLISION_VEHICLE]
    assert len(hits) == 1 and hits[0].other_kind == "bicycle"
    assert 80.0 - 6.0 < hits[0].x < 80.0 + 3.0


# --- route reached: RC > 99 % and within 10 m of the last point -------------------------------

def test_99_percent_exactly_is_not_reached_just_over_is():
    p = Probe(legs=[Leg(LANE, 0.0, 100.0)])
    assert p.walk(0.0, 99.5, step=0.5) is None  # passed point 99: RC = 99.0, not > 99
    assert p.m.progress == 99.0
    assert p.at(100.1) == Termination.REACHED
    assert p.m.progress == 100.0


def test_over_99_percent_but_more_than_10_m_from_the_end_is_not_reached():
    # A 1200 m route: 99 % is 1188 m, still 12 m from the end.
    p = Probe(roads.straight_road(1300.0, 1), [Leg(LANE, 0.0, 1200.0)])
    assert p.walk(0.5, 1189.5, step=1.0) is None  # RC 99.08 %, 10.5 m to go
    assert 100.0 * p.m.progress / p.w.route.length > 99.0
    assert p.at(1190.5) == Termination.REACHED  # 9.5 m to go


def test_the_10_m_distance_limit():
    # Route points passed with the ego 9.95 m / 10.05 m to the side of the end point.
    for lateral, reached in ((9.95, True), (10.05, False)):
        p = Probe(roads.straight_road(400.0, 4), [Leg(LANE, 0.0, 100.0)])
        assert p.walk(0.5, 99.5, step=0.5, y=lateral) is None
        term = p.at(100.05, y=lateral)  # the last point passed, 0.05 m beyond it
        assert (term == Termination.REACHED) == reached, lateral


def test_a_clean_drive_ends_at_the_route_end_not_before():
    log = _drive(_scene(lambda w: None, length=200.0), 10.0)
    assert log.termination == Termination.REACHED
    end = np.array([200.0 - 5.0, 0.0])
    last = np.array([log.trace["x"][-1], log.trace["y"][-1]])
    assert np.linalg.norm(last - end) < 10.0
    assert log.trace["progress"][-2] > 0.99 * log.route_length - 1.0


# --- stop signs: the zone is 6 m before to 1 m past the line, for the ego's front -------------

def _stop_at(p, front_s, speed):
    """Roll in at 5 m/s, stand at `front_s` (ego front, lane s) at `speed`, then drive on."""
    for s in np.arange(30.0, front_s, 0.25):
        p.at(s - p.half, speed=5.0)
    for _ in range(10):
        p.at(front_s - p.half, speed=speed)
    p.walk(front_s - p.half, 90.0, speed=5.0)


@pytest.mark.parametrize("front_s, speed, ran", [
    (60.0 - 5.9, 0.0, False),  # inside the zone's near end
    (60.0 - 6.1, 0.0, True),  # stopped short of the zone, then rolled through it
    (60.0 + 0.9, 0.0, False),  # stopped a little past the line, still inside
    (60.0 - 2.0, 0.09, False),  # below 0.1 m/s counts as stopped
    (60.0 - 2.0, 0.11, True),  # crawling is not stopping
    (60.0 - 2.0, 0.1, True),  # 0.1 m/s itself is not below 0.1 m/s
])
def test_stop_sign_zone_limits(front_s, speed, ran):
    p = Probe(extra=lambda w: w.add_stop_sign(LANE, 60.0))
    _stop_at(p, front_s, speed)
    assert p.kinds() == ([EventKind.STOP_SIGN] if ran else [])


def test_stopping_past_the_zone_is_running_the_stop():
    p = Probe(extra=lambda w: w.add_stop_sign(LANE, 60.0))
    _stop_at(p, 60.0 + 1.1, 0.0)
    assert p.kinds() == [EventKind.STOP_SIGN]


def test_a_stop_sign_is_judged_once_and_its_event_names_it():
    p = Probe(extra=lambda w: w.add_stop_sign(LANE, 60.0))
    p.walk(40.0, 70.0, speed=5.0)  # through without stopping
    (e,) = p.m.events
    assert e.kind == EventKind.STOP_SIGN and e.detail.startswith("Agent ran a stop sign 0 at (x=")
    # Back into the zone and out past the line again, still without stopping: judged already.
    p.walk(56.0 - p.half, 70.0, speed=5.0)
    assert p.kinds() == [EventKind.STOP_SIGN]


def test_leaving_the_zone_sideways_with_the_front_on_the_line_is_no_infraction():
    # The front leaves the zone (into the next lane) exactly at the line: not past it.
    p = Probe(roads.straight_road(400.0, 2), extra=lambda w: w.add_stop_sign(LANE, 60.0))
    for s in np.arange(40.0, 60.0 + 1e-9, 0.5):
        p.at(s - p.half, speed=5.0)
    p.at(60.0 - p.half, y=roads.LANE_WIDTH + 2.0, speed=5.0)
    p.walk(60.0 - p.half, 90.0, y=roads.LANE_WIDTH + 2.0, speed=5.0)
    assert p.kinds() == []


def test_the_stop_sign_of_another_lane_is_not_the_egos():
    p = Probe(roads.straight_road(400.0, 2), extra=lambda w: w.add_stop_sign(LANE1, 60.0))
    p.walk(0.0, 90.0, speed=5.0)
    assert p.kinds() == []


def test_leaving_the_zone_sideways_before_the_line_is_no_infraction():
    p = Probe(roads.straight_road(400.0, 2), extra=lambda w: w.add_stop_sign(LANE, 60.0))
    for s in np.arange(40.0, 57.0, 0.5):  # into the zone (front at 54..57)
        p.at(s - p.half, speed=5.0)
    p.at(57.0 - p.half, y=roads.LANE_WIDTH, speed=5.0)  # over into lane 1, short of the line
    p.walk(57.0 - p.half, 90.0, y=roads.LANE_WIDTH, speed=5.0)
    assert p.kinds() == []


# --- outside the route lanes ------------------------------------------------------------------

def _off(p, *pos, **kw):
    p.at(*pos, **kw)
    return p.m.off_route


def test_lane_margin_is_half_width_plus_half_a_metre():
    edge = roads.LANE_WIDTH / 2 + E.OFF_LANE_MARGIN
    for lateral, off in ((edge - 0.05, False), (edge + 0.05, True), (-(edge - 0.05), False),
                         (-(edge + 0.05), True)):
        p = Probe()
        assert _off(p, 20.0, lateral) == off, lateral


def test_every_lane_of_the_route_road_counts_as_route_lane():
    p = Probe(roads.straight_road(400.0, 3))
    assert _off(p, 20.0, 2 * roads.LANE_WIDTH) is False  # two lanes to the right, same road


def test_off_route_is_not_checked_inside_a_junction_and_is_outside_it():
    p = JunctionProbe()
    jn = p.w.layout.junctions[0]
    r = jn.radius
    # Inside the box, far from the connector: not off (lanes are not checked in junctions).
    assert _off(p, r - 0.1, -(r - 0.1), heading=np.pi) is False
    # Just outside the box, beside the route's lanes: off.
    q = JunctionProbe()
    assert _off(q, r - 1.0, -(r + 0.3), heading=np.pi) is True
    # On the route's own approach lane outside the box: not off.
    a = q.w.layout.lane(jn.approaches[0])
    assert _off(q, *a.position(a.length - 5.0, 0.0), heading=np.pi) is False


def test_a_junction_box_away_from_the_origin_is_not_checked_for_lanes():
    # A box declared at (50, 20), 5 m half size, beside a straight road: inside it nothing is
    # off route, just outside it (5.1 m from its centre in y) the ego is off the route's lanes.
    def box(w):
        w.layout.junctions.append(roads.Junction(np.array([50.0, 20.0]), 5.0, {}, {}, {}))
    assert _off(Probe(extra=box), 50.0, 20.0) is False
    assert _off(Probe(extra=box), 55.0, 25.0) is False  # its corner belongs to it
    assert _off(Probe(extra=box), 50.0, 25.1) is True


@pytest.mark.parametrize("x, off", [
    (-0.5, False), (-1.0, False), (-1.5, True),  # before the lane's start: 1 m of slack
    (400.5, False), (401.0, False), (401.5, True),  # past its end: the same
])
def test_a_route_lane_reaches_a_metre_past_its_ends(x, off):
    # The route's one lane runs from x = 0 to 400; no other lane is near its ends.
    assert _off(Probe(legs=[Leg(LANE, 0.0, 400.0)]), x, 0.0) is off


def test_the_lane_margins_own_edge_is_inside():
    edge = roads.LANE_WIDTH / 2 + E.OFF_LANE_MARGIN  # 2.25 m: exact in binary
    assert _off(Probe(), 20.0, edge) is False and _off(Probe(), 20.0, -edge) is False


def test_in_two_ways_scenarios_the_own_lane_stays_on_route():
    road = roads.straight_road(400.0, 1, n_back=1)
    assert _off(Probe(road, two_ways=True), 20.0, 0.0) is False


def test_the_heading_test_is_against_the_lanes_own_heading_and_wraps():
    # Along the exit lane of a left turn (heading other than 0): on route; and a heading one
    # full turn on from the lane's is the lane's.
    p = JunctionProbe(to_arm=1)
    lane = p.w.layout.lane(_junction_route(p.w, 0, 1)[2].lane)
    pos = lane.position(10.0, 0.0)
    assert _off(p, *pos, heading=float(lane.heading_at(10.0))) is False
    q = Probe()
    assert _off(q, 20.0, 0.0, heading=2 * np.pi) is False
    assert _off(Probe(), 20.0, 0.0, heading=np.pi) is True


def test_the_oncoming_lane_is_off_route_except_in_two_ways_scenarios():
    road = roads.straight_road(400.0, 1, n_back=1)
    assert _off(Probe(road), 20.0, -roads.LANE_WIDTH) is True
    road = roads.straight_road(400.0, 1, n_back=1)
    assert _off(Probe(road, two_ways=True), 20.0, -roads.LANE_WIDTH) is False


def test_driving_against_the_route_lanes_direction_is_off_route():
    # Turned around in its own lane: against the lane's direction (scoring.md's off-lane rule).
    p = Probe(roads.straight_road(400.0, 1, n_back=1))
    assert _off(p, 20.0, 0.0, heading=0.0) is False
    assert _off(p, 20.5, 0.0, heading=np.pi) is True
    assert _off(p, 21.0, 0.0, heading=np.radians(100.0)) is False  # across, not against
    # In a TwoWays scenario the oncoming lane is the task: no direction check.
    q = Probe(roads.straight_road(400.0, 1, n_back=1), two_ways=True)
    assert _off(q, 20.0, -roads.LANE_WIDTH, heading=0.0) is False


# --- what an event records --------------------------------------------------------------------

def test_an_event_records_tick_position_text_and_the_other_actor():
    p = Probe(roads.straight_road(400.0, 2), [Leg(LANE1, 0.0, 100.0)],
              extra=_light("red", lane=LANE1))
    y = roads.LANE_WIDTH
    p.walk(0.0, 80.0, y=y)
    (e,) = p.m.events
    assert e.kind == EventKind.RED_LIGHT and e.other_id is None and e.other_kind is None
    assert e.y == y and 50.0 + p.half <= e.x < 50.0 + p.half + 0.5
    assert e.tick == int(round((e.x - 0.0) / 0.5)) + 1  # one tick per 0.5 m from x = 0
    assert e.detail == f"Agent ran a red light 0 at (x={e.x:.1f}, y={y:.1f}, z=0.0)"
    # Into a parked car from behind: the ego stops with its front at the car's rear (27.7 m).
    q = Probe()
    car = q.w.add_prop_on_lane("parked", LANE, 30.0, lateral=0.5)
    q.at(20.0, y=0.7, speed=0.0)
    q.drive(40.0, y=0.7)
    (c,) = q.m.events
    assert (c.other_id, c.other_kind, c.tick) == (car.actor_id, "parked", q.w.tick)
    assert c.x == pytest.approx(27.7 - 2.5, abs=0.01) and c.y == pytest.approx(0.7, abs=1e-6)
    assert c.detail == f"Agent collided against object with type=parked and id={car.actor_id} at (x=25.2, y=0.7, z=0.0)"


def test_the_monitor_keeps_its_termination():
    p = Probe()
    assert p.m.termination is None
    assert p.walk(0.0, 101.0) == Termination.REACHED
    assert p.m.termination == Termination.REACHED


# --- route deviation: >= 30 m from the route, or > 30 % of it driven > 15 m away ---------------

def test_progress_starts_at_zero_and_counts_passed_points():
    p = Probe()
    p.at(0.0)
    assert p.m.progress == 0.0
    p.at(1.2)
    assert p.m.progress == 1.0


@pytest.mark.parametrize("lateral, ends", [(29.99, False), (30.0, True)])
def test_30_m_from_the_route_is_a_deviation(lateral, ends):
    p = Probe(roads.straight_road(400.0, 12), [Leg(LANE, 0.0, 300.0)])  # 300 m: no soft deviation
    term = p.at(10.0, y=lateral)  # route points every 1 m along y = 0: exactly `lateral` away
    assert (term == Termination.ROUTE_DEVIATION) == ends
    if ends:
        (e,) = p.m.events
        assert e.kind == EventKind.ROUTE_DEVIATION
        assert e.detail == f"Agent deviated from the route at (x=10.0, y={lateral:.1f}, z=0.0)"


def test_more_than_30_percent_of_the_route_driven_over_15_m_away_is_a_deviation():
    # A 100 m route: the deviation comes once more than 30 m were driven more than 15 m away.
    p = Probe(roads.straight_road(400.0, 12))
    assert p.at(0.0, y=20.0) is None  # 20 m from the spawn point, all of it > 15 m away
    for k in range(1, 21):  # 0.5 m a tick: 30.0 m driven far after k = 20, not more
        assert p.at(0.5 * k, y=20.0) is None, k
    assert p.at(10.5, y=20.0) == Termination.ROUTE_DEVIATION  # 30.5 m
    assert p.kinds() == [EventKind.ROUTE_DEVIATION]


def test_driving_15_m_away_or_less_never_deviates():
    p = Probe(roads.straight_road(400.0, 12))
    assert p.walk(0.0, 99.0, y=14.9) is None
    # Exactly 15 m: abreast of a route point (1 m apart) at every tick, 15 m is not "over 15 m".
    q = Probe(roads.straight_road(400.0, 12))
    assert q.walk(0.0, 99.0, y=15.0, step=1.0) is None and q.m.far_dist == 0.0


# --- scenario timeout: more than the scenario's time inside its zone ---------------------------

def test_scenario_timeout_after_more_than_its_time_in_the_zone():
    def extra(w):
        w.scenario_zone = (10.0, 50.0)
        w.scenario_timeout = 5.0

    p = Probe(extra=extra)
    p.walk(0.0, 20.0, speed=5.0)  # into the zone: points 10..20 passed, 20 ticks in it
    for _ in range(70):  # 90 ticks, 4.5 s in the zone in all
        p.at(20.0, speed=0.0)
    assert p.kinds() == []
    for _ in range(15):  # 5.25 s
        p.at(20.0, speed=0.0)
    assert p.kinds() == [EventKind.SCENARIO_TIMEOUT]
    assert p.m.events[0].detail == "Agent timed out a scenario at (x=20.0, y=0.0, z=0.0)"
    p.walk(20.0, 60.0, speed=5.0)
    assert p.kinds() == [EventKind.SCENARIO_TIMEOUT]  # once


# --- blocked and route timeout ------------------------------------------------------------------

def test_standing_is_counted_from_the_last_move():
    p = Probe()
    p.walk(0.0, 5.0, speed=5.0)
    for _ in range(1190):  # 59.5 s standing: not yet blocked (> 60 s is)
        assert p.at(5.0, speed=0.05) is None
    p.at(5.5, speed=0.2)  # moves again: the count starts over
    for _ in range(1190):
        assert p.at(5.5, speed=0.0) is None
    term = None
    for _ in range(20):
        term = term or p.at(5.5, speed=0.0)
    assert term == Termination.BLOCKED
    (e,) = p.m.events
    assert e.kind == EventKind.BLOCKED and e.detail == "Agent got blocked at (x=5.5, y=0.0, z=0.0)"


def test_route_timeout_at_the_time_limit_itself():
    p = Probe(time_limit=2.0)
    assert p.at(1.0, t=1.95) is None
    assert p.at(1.5, t=2.0) == Termination.ROUTE_TIMEOUT
    (e,) = p.m.events
    assert e.kind == EventKind.ROUTE_TIMEOUT and e.detail == "Route timeout."


def test_the_route_timeout_grows_by_the_ego_lanes_own_speed_limit():
    # 300 s, plus 1 / (0.1 x the lane's limit) s per metre advanced; 13.9 m/s on a lane without.
    for limit, per_m in ((8.0, 1.25), (20.0, 0.5), (None, 1.0 / 1.39)):
        p = Probe(roads.straight_road(400.0, 1, speed_limit=limit))
        assert p.m.time_limit == 300.0
        p.at(4.5)  # beyond points 1 and 2 of the route
        assert p.m.progress == 2.0
        assert p.m.time_limit == pytest.approx(300.0 + 2.0 * per_m), limit


def test_a_route_point_is_passed_once_the_ego_is_beyond_it_two_points_a_tick_at_most():
    p = Probe()
    p.at(1.0)  # exactly on point 1: not beyond it
    assert p.m.progress == 0.0
    p.at(1.01)
    assert p.m.progress == 1.0
    p.at(4.5)  # 3.5 m on in one tick: only the next 2 points are looked at
    assert p.m.progress == 3.0
    p.at(4.5)
    assert p.m.progress == 4.0


def test_the_route_start_counts_for_the_distance_to_the_route():
    # 29.99 m beside the first route point (30.006 m from the second): no deviation.
    p = Probe(roads.straight_road(400.0, 12), [Leg(LANE, 0.0, 300.0)])
    assert p.at(0.0, y=29.99) is None


# --- collisions: the contact itself -------------------------------------------------------------

def test_a_car_in_the_next_lane_is_passed_without_contact():
    p = Probe(roads.straight_road(400.0, 2))
    p.w.add_prop_on_lane("parked", LANE1, 30.0)  # 3.5 m to the side, within the coarse reach
    p.walk(20.0, 40.0)
    assert p.kinds() == []


def test_a_corner_contact_of_a_car_at_an_angle_counts():
    # A parked car turned so that its diagonal lies along x, its near corner 0.09 m short of
    # where the ego's front is at x = 30: driving to 30 m, the ego touches it there (centres
    # 4.9 m apart, more than half the two lengths, 4.8 m).
    p = Probe()
    car = p.w.add_prop("parked", [34.9, 0.0], yaw=float(np.arctan2(1.9, 4.6)))
    p.at(25.0, speed=0.0)
    assert p.drive(30.0)
    assert p.kinds() == [EventKind.COLLISION_VEHICLE] and p.m.events[0].other_id == car.actor_id
    assert 29.85 < p.m.events[0].x < 29.95
    q = Probe()
    q.w.add_prop("parked", [35.1, 0.0], yaw=float(np.arctan2(1.9, 4.6)))  # 0.11 m beyond
    q.at(25.0, speed=0.0)
    assert q.drive(30.0) == [] and q.kinds() == []


def test_collisions_away_from_the_x_axis():
    road = roads.straight_road(400.0, 3)
    p = Probe(road, [Leg(("a", "b", 2), 0.0, 100.0)])
    y = 2 * roads.LANE_WIDTH
    cone = p.w.add_prop_on_lane("cone", ("a", "b", 2), 30.0)
    p.at(20.0, y=y, speed=0.0)
    assert [c.actor for c in p.drive(40.0, y=y)] == [cone]
    assert p.kinds() == [EventKind.COLLISION_LAYOUT]


@pytest.mark.parametrize("lateral, counts", [(2.7, True), (2.75, False), (-2.7, True), (2.8, False)])
def test_a_red_light_counts_within_a_metre_beyond_the_lane_edge(lateral, counts):
    # The rear crossing the line up to half the lane width (1.75 m) + 1 m to the side counts.
    p = Probe(roads.straight_road(400.0, 4), extra=_light("red"))
    p.walk(40.0, 70.0, y=lateral)
    assert p.kinds() == ([EventKind.RED_LIGHT] if counts else [])


def test_two_red_lights_on_the_route_are_two_infractions():
    def extra(w):
        w.add_light([(LANE, 30.0)], state_override=lambda t: "red")
        w.add_light([(LANE, 60.0)], state_override=lambda t: "red")

    p = Probe(extra=extra)
    p.walk(0.0, 90.0)
    assert p.kinds() == [EventKind.RED_LIGHT] * 2


@pytest.mark.parametrize("front_s, ran", [(60.0 - 6.0, False), (60.0 + 1.0, False)])
def test_stop_zone_ends_belong_to_the_zone(front_s, ran):
    p = Probe(extra=lambda w: w.add_stop_sign(LANE, 60.0))
    _stop_at(p, front_s, 0.0)
    assert p.kinds() == ([EventKind.STOP_SIGN] if ran else [])


@pytest.mark.parametrize("lateral, ran", [(2.7, True), (2.75, False), (2.8, False)])
def test_stop_zone_reaches_a_metre_beyond_the_lane_edge(lateral, ran):
    p = Probe(roads.straight_road(400.0, 4), extra=lambda w: w.add_stop_sign(LANE, 60.0))
    p.walk(40.0, 80.0, y=lateral, speed=5.0)
    assert p.kinds() == ([EventKind.STOP_SIGN] if ran else [])


def test_two_stop_signs_are_checked_each():
    def extra(w):
        w.add_stop_sign(LANE, 30.0)
        w.add_stop_sign(LANE, 60.0)

    p = Probe(extra=extra)
    p.walk(0.0, 90.0, speed=5.0)
    assert p.kinds() == [EventKind.STOP_SIGN] * 2



def test_every_actor_is_checked_whatever_comes_before_it():
    # A far actor and one beside the lane come first in the world; the ego runs into a standing
    # car, pushes it on for 12 m (in 2.4 s: the same actor, counted once) and clips a cone at
    # the lane's right edge: on that tick the car, already hit, is the first contact, and the
    # cone (12 m from the first collision) counts.
    p = Probe(roads.straight_road(400.0, 2))
    p.w.add_prop_on_lane("cone", LANE, 200.0)
    p.w.add_prop_on_lane("parked", LANE1, 30.0)
    car = p.w.add_car(LANE, 30.0, 0.0)
    cone = p.w.add_prop_on_lane("cone", LANE, 40.0, -1.2)
    p.at(24.0, speed=0.0)
    while len(p.physics.contacts) < 2 and p.w.ego.position[0] < 60.0:
        p.at(float(p.w.ego.position[0]) + 0.5, speed=10.0)  # pushing: 10 m/s into the car
    assert [c.actor for c in p.physics.contacts] == [car, cone]
    assert p.kinds() == [EventKind.COLLISION_VEHICLE, EventKind.COLLISION_LAYOUT]
    assert [e.other_id for e in p.m.events] == [car.actor_id, cone.actor_id]
    assert p.m.events[1].x - p.m.events[0].x == pytest.approx(12.0, abs=0.1)


def test_a_light_over_two_lanes_counts_in_either():
    def extra(w):
        w.add_light([(LANE, 50.0), (LANE1, 50.0)], state_override=lambda t: "red")

    p = Probe(roads.straight_road(400.0, 2), [Leg(LANE1, 0.0, 100.0)], extra=extra)
    p.walk(0.0, 80.0, y=roads.LANE_WIDTH)
    assert p.kinds() == [EventKind.RED_LIGHT]


def test_0_1_m_s_is_not_standing_still():
    p = Probe()
    for _ in range(1300):
        assert p.at(5.0, speed=0.1) is None


# --- edges found by mutation testing ------------------------------------------------------------

def test_exactly_10_m_from_the_end_is_not_reached():
    # The last point passed, the ego 6 m on and 8 m to the side: exactly 10.0 m from the end
    # point (100, 0) is not "within" 10 m; 9.988 m is.
    for y, dist, reached in ((8.0, 10.0, False), (7.985, 9.988, True)):
        p = Probe(roads.straight_road(400.0, 4), [Leg(LANE, 0.0, 100.0)])
        assert p.walk(0.5, 99.5, step=0.5, y=y) is None
        gap = float(np.linalg.norm(np.array([106.0, y]) - p.w.route.points[-1]))
        assert gap == (dist if not reached else pytest.approx(dist, abs=1e-3))
        assert (p.at(106.0, y=y) == Termination.REACHED) == reached, y


def test_the_route_distance_looks_5_points_back_and_39_ahead():
    # A 300 m route on a wide road (no soft deviation: that needs 90 m driven far away).
    # Back: with point 50 passed, the ego jumps back beside point 44 (29.99 m away): the nearest
    # point looked at is 45, 30.007 m away: a deviation.
    p = Probe(roads.straight_road(400.0, 12), [Leg(LANE, 0.0, 300.0)])
    assert p.walk(0.5, 50.5, step=0.5) is None and p.m.progress == 50.0
    assert p.at(44.0, y=29.99) == Termination.ROUTE_DEVIATION
    # Ahead: with point 10 passed, the ego jumps beside point 52 (29.99 m away); points 11 and
    # 12 are passed on the way, so points 7 .. 51 are looked at: 51 is 30.007 m away.
    q = Probe(roads.straight_road(400.0, 12), [Leg(LANE, 0.0, 300.0)])
    assert q.walk(0.5, 10.5, step=0.5) is None and q.m.progress == 10.0
    assert q.at(52.0, y=29.99) == Termination.ROUTE_DEVIATION and q.m.progress == 12.0
    # One point nearer on either side is inside the window: no deviation.
    r = Probe(roads.straight_road(400.0, 12), [Leg(LANE, 0.0, 300.0)])
    r.walk(0.5, 50.5, step=0.5)
    assert r.at(45.0, y=29.99) is None
    s = Probe(roads.straight_road(400.0, 12), [Leg(LANE, 0.0, 300.0)])
    s.walk(0.5, 10.5, step=0.5)
    assert s.at(51.0, y=29.99) is None


def test_a_light_line_crossed_beside_the_lane_is_not_run():
    # The rear passes the line 8 m to the side of the light's lane (beyond its half width + 1 m),
    # then comes onto the lane past the line: it never crossed the line on the lane.
    p = Probe(roads.straight_road(400.0, 4), extra=_light("red"))
    p.at(49.0 + p.half, y=8.0)  # rear 1 m before the line, off the lane
    p.at(51.0 + p.half, y=0.0)  # rear 1 m past it, on the lane
    p.walk(52.0 + p.half, 80.0)
    assert p.kinds() == []


def test_a_rear_first_seen_on_the_line_has_not_crossed_it():
    # The light's line is crossed when the rear goes from before it to on or past it; a rear
    # that is on the line at the first tick never was before it.
    p = Probe(extra=_light("red"))
    p.at(50.0 + p.half)
    assert p.m._rear_s[(p.w.lights[0].light_id, 0)] == 50.0
    p.walk(51.0 + p.half, 80.0)
    assert p.kinds() == []
    q = Probe(extra=_light("red"))
    q.at(49.99 + q.half)
    q.at(50.0 + q.half)  # from before to on the line: run
    assert q.kinds() == [EventKind.RED_LIGHT]


def _three_cars_ahead(w, x=30.0):
    """Three narrow parked cars (0.6 m wide) side by side across the ego's 2 m, rears level."""
    return [w.add_prop_on_lane("parked", LANE, x, lateral, width=0.6) for lateral in (-0.7, 0.0, 0.7)]


@pytest.mark.parametrize("first_speed", [0.05, 10.0])
def test_every_contact_restarts_its_actors_5_s_whether_it_counts_or_not(first_speed):
    # The ego touches three cars in one tick: standing (0.05 m/s, none counted) or moving (the
    # first counted, the others 0 m from it). Either way all three cars' 5 s windows start then,
    # so driving into them again 2 s later (30 m from the first collision) counts nothing.
    p = Probe()
    cars = _three_cars_ahead(p.w)
    p.at(25.0, speed=0.0)
    first = p.drive(30.0, speed=first_speed, t=1.0)
    assert {c.actor for c in first} == set(cars)
    n = len(p.m.events)
    assert n == (0 if first_speed < 0.1 else 1)
    p.at(10.0, speed=0.0)  # backed away; the cars are moved 30 m on
    for car in cars:
        car.position = car.position + np.array([30.0, 0.0])
    p.at(55.0, speed=0.0)
    again = p.drive(60.0, t=3.0)
    assert {c.actor for c in again} == set(cars)
    assert len(p.m.events) == n
