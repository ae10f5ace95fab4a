"""Scenario types on a straight urban road: obstacles to overtake, hazards to brake for."""
from __future__ import annotations

import numpy as np

from eta_bench.scenarios.registry import Range, scenario
from eta_bench.scenarios.types.common import (SPEED_URBAN, W, drive_lane, fill_lane,
                                              oncoming_stream, straight_world)
from eta_bench.sim import actors as ac
from eta_bench.sim.world import Command, Leg, World

FWD0, FWD1, BACK0 = ("a", "b", 0), ("a", "b", 1), ("b", "a", 0)
PARK = ("pa", "pb", 0)

DIST = Range(50.0, 100.0, default=70.0, unit="m", doc="route distance to the scenario's hazard")
LENGTH = Range(150.0, 240.0, default=200.0, unit="m", doc="road length")
SIDE_GAP = Range(4.5, 8.0, default=5.5, unit="s", doc="headway of traffic in the side lane")
ONCOMING_GAP = Range(14.0, 22.0, default=16.0, unit="s", doc="headway of oncoming traffic")


def _obstacle(w: World, kind: str, lane, s: float, rng) -> float:
    """Place one obstacle scene in a lane at s; returns the s where it ends."""
    if kind == "accident":
        w.add_prop_on_lane("accident", lane, s, 0.2, yaw_offset=0.4)
        w.add_prop_on_lane("accident", lane, s + 6.0, -0.3, yaw_offset=-0.3)
        for k in range(3):
            w.add_prop_on_lane("cone", lane, s - 8.0 + 2.5 * k, 1.2 - 0.9 * k)
        return s + 9.0
    if kind == "construction":
        for k in range(5):
            w.add_prop_on_lane("cone", lane, s + 2.5 * k, 1.4 - 0.7 * min(k, 3))
        w.add_prop_on_lane("debris", lane, s + 12.0, 0.0, length=3.0, width=2.4)
        w.add_prop_on_lane("cone", lane, s + 16.0, 0.0)
        return s + 18.0
    if kind == "parked":
        w.add_prop_on_lane("parked", lane, s, float(rng.uniform(0.3, 0.8)))
        return s + 3.0
    if kind == "hazard":
        # Bicycles riding slowly at the right edge of the lane.
        ln = w.layout.lane(lane)
        n = int(rng.integers(1, 4))
        v = float(rng.uniform(2.5, 4.0))
        for k in range(n):
            s0 = s + 4.0 * k
            w.add_walker([ln.position(s0, 0.7), ln.position(ln.length, 0.7)], v, "bicycle")
        return s + 60.0
    raise ValueError(kind)


def _overtake(p: dict, rng, kind: str, two_ways: bool) -> World:
    L = float(p["length"])
    if two_ways:
        w = straight_world(p, rng, n_fwd=1, n_back=1, length=L)
        lane = FWD0
        oncoming_stream(w, BACK0, L, 0.8 * p["speed_limit"], p["traffic_gap"], rng)
        w.two_ways = True
    else:
        w = straight_world(p, rng, n_fwd=2, length=L)
        lane = FWD1
        fill_lane(w, FWD0, 0.0, L - 30.0, 0.8 * p["speed_limit"], p["traffic_gap"], rng)
        w.add_flow([FWD0], speed=0.8 * p["speed_limit"], gap=p["traffic_gap"], t0=0.5)
    drive_lane(w, lane, 5.0, L - 5.0)
    d = 5.0 + float(p["distance"])
    end = _obstacle(w, kind, lane, d, rng)
    w.scenario_zone = (d - 30.0, end + 10.0)
    return w


def _ov_ranges(two_ways: bool) -> dict:
    return dict(distance=DIST, length=LENGTH, speed_limit=SPEED_URBAN,
                traffic_gap=ONCOMING_GAP if two_ways else SIDE_GAP)


@scenario("Accident", **_ov_ranges(False))
def accident(p, rng):
    """Crashed cars and warning cones block the ego's lane of a two-lane road; change to the
    left lane through its traffic and pass."""
    return _overtake(p, rng, "accident", False)


@scenario("AccidentTwoWays", **_ov_ranges(True))
def accident_two_ways(p, rng):
    """An accident blocks the ego's lane of a two-way road: pass it through the oncoming lane
    in a gap of the oncoming traffic."""
    return _overtake(p, rng, "accident", True)


@scenario("ConstructionObstacle", **_ov_ranges(False))
def construction(p, rng):
    """A cone taper and a construction block close the ego's lane; change lanes to pass."""
    return _overtake(p, rng, "construction", False)


@scenario("ConstructionObstacleTwoWays", **_ov_ranges(True))
def construction_two_ways(p, rng):
    """Construction closes the ego's lane of a two-way road; pass through the oncoming lane."""
    return _overtake(p, rng, "construction", True)


@scenario("ParkedObstacle", **_ov_ranges(False))
def parked(p, rng):
    """A car parked half in the ego's lane; change to the left lane to pass it."""
    return _overtake(p, rng, "parked", False)


@scenario("ParkedObstacleTwoWays", **_ov_ranges(True))
def parked_two_ways(p, rng):
    """A car parked half in the ego's lane of a two-way road; pass it through the oncoming lane."""
    return _overtake(p, rng, "parked", True)


@scenario("HazardAtSideLane", **_ov_ranges(False))
def hazard_side(p, rng):
    """Slow bicycles ride at the right edge of the ego's lane; overtake them in the left lane."""
    return _overtake(p, rng, "hazard", False)


@scenario("HazardAtSideLaneTwoWays", **_ov_ranges(True))
def hazard_side_two_ways(p, rng):
    """Slow bicycles in the ego's lane of a two-way road; overtake through the oncoming lane."""
    return _overtake(p, rng, "hazard", True)


@scenario("VehicleOpensDoorTwoWays", **_ov_ranges(True))
def opens_door(p, rng):
    """A car parked at the kerb opens its door into the ego's lane as the ego comes near; swerve
    into the oncoming lane when it is clear."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=1, n_back=1, length=L, parking=True)
    oncoming_stream(w, BACK0, L, 0.8 * p["speed_limit"], p["traffic_gap"], rng)
    w.two_ways = True
    drive_lane(w, FWD0, 5.0, L - 5.0)
    d = 5.0 + float(p["distance"])
    ln = w.layout.lane(FWD0)
    car = w.add_prop("parked", ln.position(d, 2.8), ln.heading_at(d))
    hinge = ln.position(d + 1.0, 2.8 - 0.95)

    def open_door(world: World) -> None:
        # A 1.2 m door swung out to the left of the parked car, into the lane.
        world.add_prop("door", hinge + np.array([0.0, -0.6]), ln.heading_at(d) - np.pi / 2,
                       length=1.2, width=0.2)

    w.when_progress(d - 5.0 - 25.0, open_door)
    w.scenario_zone = (d - 30.0, d + 15.0)
    del car
    return w


LEAD_GAP = Range(20.0, 35.0, default=25.0, unit="m", doc="initial gap to the lead vehicle")


@scenario("HardBreakRoute", distance=DIST, length=LENGTH, speed_limit=SPEED_URBAN,
          lead_gap=LEAD_GAP)
def hard_break(p, rng):
    """The vehicle ahead brakes at full force (6 m/s2) to a standstill, waits, then drives on."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=1, length=L)
    v0 = 0.8 * p["speed_limit"]
    drive_lane(w, FWD0, 5.0, L - 5.0, speed=v0)
    lead = w.add_car(FWD0, 5.0 + p["lead_gap"], v0, target_speed=v0)
    trig = float(p["distance"])

    def brake(world: World) -> None:
        lead.target_speed = 0.0
        world.add_trigger(lambda ww: ww.time > t_brake[0] + 6.0, resume)

    t_brake = [0.0]

    def mark(world: World) -> None:
        t_brake[0] = world.time
        brake(world)

    def resume(world: World) -> None:
        lead.target_speed = v0

    w.when_progress(trig, mark)
    w.scenario_zone = (trig - 10.0, trig + 60.0)
    return w


def _crossing(p: dict, rng, kind: str, parking: bool) -> World:
    """A walker appears from behind a parked vehicle and crosses the ego's lane."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=1, n_back=1, length=L, parking=parking)
    w.two_ways = False
    v0 = 0.0
    drive_lane(w, FWD0, 5.0, L - 5.0, speed=v0)
    d = 5.0 + float(p["distance"])
    ln = w.layout.lane(FWD0)
    if parking:
        for k in range(-3, 3):
            w.add_prop_on_lane("parked", PARK, d + 6.5 * k - 3.0, 0.0)
    else:
        w.add_prop("parked", ln.position(d - 3.0, 3.2), ln.heading_at(d))
    speed = float(p["walker_speed"])
    start, end = ln.position(d, 4.5), ln.position(d, -5.5)
    # Start when a car at the speed limit is as far from the crossing as it drives while the
    # walker reaches the middle of the lane: a driver who ignores the walker meets it there.
    trigger = float(p["timing"]) * p["speed_limit"] * 4.5 / speed
    w.add_walker([start, end], speed, kind, trigger=d - 5.0 - trigger)
    w.scenario_zone = (d - 40.0, d + 10.0)
    return w


CROSS_RANGES = dict(distance=DIST, length=LENGTH, speed_limit=SPEED_URBAN,
                    walker_speed=Range(1.2, 2.2, default=1.6, unit="m/s", doc="walker speed"),
                    timing=Range(0.8, 1.1, default=0.95,
                                 doc="walker start, as a share of the time to meet a car at the "
                                     "speed limit"))


@scenario("DynamicObjectCrossing", **CROSS_RANGES)
def dynamic_crossing(p, rng):
    """A pedestrian steps out from behind a parked van and crosses in front of the ego."""
    return _crossing(p, rng, "pedestrian", parking=False)


@scenario("ParkingCrossingPedestrian", **CROSS_RANGES)
def parking_crossing(p, rng):
    """A pedestrian walks out between cars parked along the kerb and crosses the ego's lane."""
    return _crossing(p, rng, "pedestrian", parking=True)


def _cut_in_path(w: World, from_lane, to_lane, s: float, length: float) -> np.ndarray:
    """A smooth (cosine) lateral move from one lane to the next over `length` metres."""
    a, b = w.layout.lane(from_lane), w.layout.lane(to_lane)
    s_end = b.length
    pts = []
    for u in np.linspace(0.0, 1.0, 12):
        k = 0.5 - 0.5 * np.cos(np.pi * u)
        pts.append((1 - k) * a.position(s + u * length, 0) + k * b.position(s + u * length, 0))
    # On along the lane and off the end of the road, so that it does not stand at the route's end.
    pts.append(b.position(s_end + 40.0, 0))
    return np.array(pts)


def _cut_in(p: dict, rng, parking: bool) -> World:
    """A standing car pulls out of a kerbside row (parking) or a queue (static) into the ego's
    lane just ahead of it, accelerating from a standstill along a scripted path."""
    L = float(p["length"])
    if parking:
        w = straight_world(p, rng, n_fwd=1, n_back=1, length=L, parking=True)
        ego_lane, side = FWD0, PARK
    else:
        w = straight_world(p, rng, n_fwd=2, length=L)
        ego_lane, side = FWD1, FWD0
    drive_lane(w, ego_lane, 5.0, L - 5.0)
    d = 5.0 + float(p["distance"])
    for k in (-3, -2, -1, 1, 2, 3):
        w.add_prop_on_lane("parked", side, d + 7.0 * k, 0.0)
    # The trigger distance is given for 11 m/s and grows with the square of the speed limit
    # (the stopping distance): at 12.8 m/s a cut-in 19 m ahead is a crash no one could avoid.
    trig = max(float(p["trigger"]) * (float(p["speed_limit"]) / 11.0) ** 2, 16.0)
    w.add_walker(_cut_in_path(w, side, ego_lane, d, 14.0), 0.6 * p["speed_limit"], "vehicle",
                 trigger=d - 5.0 - trig, accel=3.0)
    w.scenario_zone = (d - 40.0, d + 20.0)
    return w


CUT_RANGES = dict(distance=DIST, length=LENGTH, speed_limit=SPEED_URBAN,
                  trigger=Range(18.0, 26.0, default=22.0, unit="m",
                                doc="ego distance to the car when it pulls out (at 11 m/s; scaled by (limit / 11)^2)"))


@scenario("ParkingCutIn", **CUT_RANGES)
def parking_cut_in(p, rng):
    """A car parked at the kerb pulls out into the ego's lane just ahead of it."""
    return _cut_in(p, rng, parking=True)


@scenario("StaticCutIn", **CUT_RANGES)
def static_cut_in(p, rng):
    """A queue stands in the left lane; one of its cars cuts into the ego's lane ahead of it."""
    return _cut_in(p, rng, parking=False)


@scenario("ControlLoss", distance=DIST, length=LENGTH, speed_limit=SPEED_URBAN,
          jolt=Range(0.04, 0.12, default=0.08, unit="rad", doc="yaw jolt on the debris"))
def control_loss(p, rng):
    """Debris on the road: approximated in 2-D by yaw jolts given to the ego where it drives over
    debris patches (CARLA's control-loss noise), while the car ahead loses control on the same
    debris, skids to a stop across the lane, and the ego must brake for it."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=1, n_back=1, length=L)
    v0 = 0.8 * p["speed_limit"]
    drive_lane(w, FWD0, 5.0, L - 5.0, speed=v0)
    d = 5.0 + float(p["distance"])
    lead = w.add_car(FWD0, 30.0, v0, target_speed=v0)
    ln = w.layout.lane(FWD0)
    for k, s in enumerate((d - 20.0, d)):
        # On the kerb side, beyond highway-env's lane margin (traffic would stop for it).
        w.add_prop("debris", ln.position(s, 3.0), 0.0, length=0.8, width=0.6)
        sign = 1.0 if k % 2 == 0 else -1.0

        def jolt(world: World, sign=sign) -> None:
            world.ego.heading += sign * float(p["jolt"])

        w.when_progress(s - 5.0, jolt)

    def skid(world: World) -> None:
        lead.heading += 0.6
        lead.target_speed = 0.0
        lead.enable_lane_change = False

    w.add_trigger(lambda ww: lead in ww.road.vehicles and
                  ln.local_coordinates(lead.position)[0] > d + 10.0, skid)

    def recover(world: World) -> None:
        lead.target_speed = v0

    w.add_trigger(lambda ww: ww.ego_progress > d + 10.0 - 5.0 - 25.0 and ww.ego.speed < 0.5, recover)
    w.scenario_zone = (d - 30.0, d + 50.0)
    return w


@scenario("YieldToEmergencyVehicle", length=LENGTH, speed_limit=SPEED_URBAN,
          ev_gap=Range(40.0, 80.0, default=60.0, unit="m", doc="initial distance of the EV behind"),
          traffic_gap=SIDE_GAP)
def yield_ev(p, rng):
    """An emergency vehicle closes in from behind in the ego's lane; move to the right lane and
    let it pass."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=2, length=L + 60.0)
    v0 = 0.8 * p["speed_limit"]
    w.set_route([Leg(FWD0, 65.0, L + 55.0)])
    w.spawn_ego(speed=v0)
    # Right-lane traffic, with room beside the ego's start: moving over is possible at once
    # (the EV gives only seconds), but it takes a look at the lane.
    fill_lane(w, FWD1, 0.0, 40.0, 0.7 * p["speed_limit"], p["traffic_gap"], rng)
    fill_lane(w, FWD1, 85.0, L, 0.7 * p["speed_limit"], p["traffic_gap"], rng)
    ev = w.add_car(FWD0, 65.0 - float(p["ev_gap"]), 1.6 * p["speed_limit"],
                   target_speed=1.8 * p["speed_limit"], cls=ac.EmergencyVehicle)
    ev.enable_lane_change = False
    w.scenario_zone = (0.0, L)
    return w


@scenario("InvadingTurn", length=LENGTH, speed_limit=SPEED_URBAN,
          offset=Range(1.6, 2.2, default=1.9, unit="m", doc="how far oncoming cars invade"),
          n_cars=Range(2, 5, default=3, doc="number of invading oncoming cars"))
def invading_turn(p, rng):
    """Oncoming cars cut the corner and run up to 2.2 m into the ego's lane; keep to the right
    edge of the lane (a straight stand-in for CARLA's bend)."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=1, n_back=1, length=L)
    drive_lane(w, FWD0, 5.0, L - 5.0)
    back = w.layout.lane(BACK0)
    v = 0.8 * p["speed_limit"]
    for k in range(int(p["n_cars"])):
        s0 = 20.0 + 22.0 * k
        off = float(p["offset"])
        # Invading towards the ego's lane: the oncoming lane's left is -lateral.
        w.add_walker([back.position(s0, -off), back.position(L, -off)], v, "vehicle")
    w.scenario_zone = (0.0, L)
    return w


@scenario("SequentialLaneChange", length=Range(180.0, 240.0, default=210.0, unit="m"),
          speed_limit=SPEED_URBAN, traffic_gap=SIDE_GAP)
def sequential_lane_change(p, rng):
    """The route leaves the left lane of a three-lane road for the right lane, one lane at a
    time, through traffic in both target lanes."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=3, length=L)
    lanes = [("a", "b", i) for i in range(3)]
    w.set_route([Leg(lanes[0], 5.0, 50.0), Leg(lanes[1], 70.0, 110.0, Command.CHANGELANERIGHT),
                 Leg(lanes[2], 130.0, L - 5.0, Command.CHANGELANERIGHT)])
    w.spawn_ego()
    for i in (1, 2):
        fill_lane(w, lanes[i], 0.0, L - 30.0, 0.75 * p["speed_limit"], p["traffic_gap"], rng)
        w.add_flow([lanes[i]], speed=0.75 * p["speed_limit"], gap=p["traffic_gap"], t0=0.5)
    w.scenario_zone = (30.0, 150.0)
    return w


@scenario("ParkingExit", length=LENGTH, speed_limit=SPEED_URBAN, traffic_gap=SIDE_GAP)
def parking_exit(p, rng):
    """The ego starts parked between two cars at the kerb and must pull out into the traffic."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=1, n_back=1, length=L, parking=True)
    s0 = 40.0
    # The car in front leaves room to steer out (highway-env's bicycle turns on a 5.6 m radius).
    w.set_route([Leg(PARK, s0, s0 + 1.0), Leg(FWD0, s0 + 13.0, L - 5.0, Command.CHANGELANELEFT)],
                extra_lanes=[PARK])
    w.spawn_ego()
    w.add_prop_on_lane("parked", PARK, s0 + 13.0, 0.0)
    w.add_prop_on_lane("parked", PARK, s0 - 6.5, 0.0)
    v = 0.8 * p["speed_limit"]
    fill_lane(w, FWD0, 0.0, L - 30.0, v, p["traffic_gap"], rng)
    w.add_flow([FWD0], speed=v, gap=p["traffic_gap"], t0=0.5)
    w.scenario_zone = (0.0, 40.0)
    return w
