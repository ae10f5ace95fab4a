"""Scenario types on a straight urban road: obstacles to overtake, hazards to brake for.

Every route starts X0 m into its road (room for background traffic behind the ego); route
progress s is lane coordinate X0 + s. Positions follow Bench2Drive's placements from the route's
trigger point (spec b2d-scenarios.md sections 1-4), whose position along the route is the
`trigger` parameter.
"""
from __future__ import annotations

import numpy as np

from eta_bench.scenarios.registry import Range, ScenarioError, scenario
from eta_bench.scenarios.types.common import SPEED_URBAN, W, PointFlow, drive_lane, straight_world
from eta_bench.sim import actors as ac
from eta_bench.sim import scene as sc
from eta_bench.sim.world import Command, Leg, World

FWD0, FWD1, FWD2, BACK0 = ("a", "b", 0), ("a", "b", 1), ("a", "b", 2), ("b", "a", 0)
PARK = ("pa", "pb", 0)

X0 = 40.0  # [m] road behind the ego's start
TAIL = 40.0  # [m] road beyond the route's end, or beyond the farthest scenario actor
WAIT = 5.0  # [s] Bench2Drive's Idle before a speed cap or the opposite flow starts
END_DRIVE = 50.0  # [m] the obstacle scenarios end this far beyond their last obstacle
CAR_L, CAR_W = 4.6, 1.9  # [m] a parked or crashed car's box
DOOR_L = 1.2  # [m] a front door
EV_EXTRA = 25.0  # [m/s] YieldToEmergencyVehicle: the EV's speed above the ego's (90 km/h)


def _length(lo: float, hi: float) -> Range:
    return Range(float(lo), float(hi), default=float(round((lo + hi) / 2)), unit="m",
                 doc="route length (Bench2Drive's five routes of the type)")


def _trigger(lo: float, hi: float) -> Range:
    return Range(float(lo), float(hi), default=float(round((lo + hi) / 2)), unit="m",
                 doc="route progress of the scenario's trigger point")


def _kmh(lo: float, hi: float, doc: str) -> Range:
    """An XML speed given in km/h, here in m/s."""
    d = round((lo + hi) / 2)
    return Range(round(lo / 3.6, 3), round(hi / 3.6, 3), default=round(d / 3.6, 3), unit="m/s",
                 doc=f"{doc} (the XML's {lo}-{hi} km/h, here in m/s)")


def _dist(lo: float, hi: float, doc: str) -> Range:
    return Range(float(lo), float(hi), default=float(round((lo + hi) / 2)), unit="m", doc=doc)


def _freq(lo: tuple, hi: tuple) -> dict:
    """The XML's `frequency` interval of the opposite flow: its lower and upper ends."""
    return dict(frequency_min=_dist(*lo, "opposite flow: least spacing of its cars"),
                frequency_max=_dist(*hi, "opposite flow: largest spacing of its cars"))


# --- shared pieces -------------------------------------------------------------------------------

def _street(p: dict, rng, n_fwd: int, n_back: int = 0, parking: bool = False,
            ego_lane=FWD0, reach: float = 0.0) -> World:
    """A straight road with the route along `ego_lane` from X0 for p['length'] m; the road goes
    on TAIL m beyond the route's end or beyond route progress `reach`, whichever is farther."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=n_fwd, n_back=n_back, length=X0 + max(L, reach) + TAIL,
                       parking=parking)
    drive_lane(w, ego_lane, X0, X0 + L)
    return w


def _fits(p: dict, s_last: float, what: str) -> None:
    """The scenario's last actor must stand on the route with 10 m to spare."""
    L = float(p["length"])
    if s_last > L - 10.0:
        raise ScenarioError(f"parameter 'length' = {L:g} too short for this geometry: {what} at "
                            f"{s_last:.0f} m needs a route of at least {s_last + 10.0:.0f} m")


def _remove(w: World, *actors) -> None:
    for a in actors:
        for store in (w.walkers, w.road.objects, w.road.vehicles):
            if a in store:
                store.remove(a)


def _near(w: World, actor, distance: float):
    """Condition: the ego's centre is within `distance` of the actor's (current) centre."""
    return lambda ww: float(np.linalg.norm(ww.ego.position - actor.position)) < distance


def _warning(w: World, lane, s: float) -> None:
    """The warning sign Bench2Drive puts at the trigger's station beside the road."""
    w.add_prop_on_lane("cone", lane, s, W / 2 + 0.3 * W, length=0.8, width=1.2)


class OncomingCar(ac.TrafficCar):
    """A flow car that does not take a prop beside its lane for a leader: highway-env's IDM
    counts anything within a metre of the lane's edge (cones 0.425 W left in the ego's lane).
    The cars and props behind such a prop it still sees (`leads` filters the neighbour search):
    it brakes for the ego standing in its lane beyond a cone, as CARLA's traffic does."""

    def _ignores(self, prop) -> bool:
        lat = self.lane.local_coordinates(prop.position)[1]
        return abs(lat) > self.lane.width_at(0) / 2

    def leads(self, other) -> bool:
        return not (isinstance(other, ac.StaticProp) and self._ignores(other))


def _oncoming_car(world: World, lane, s: float, speed: float, cls=OncomingCar, lateral=0.0):
    ln = world.layout.lane(lane)
    car = cls(world.road, ln.position(s, lateral), ln.heading_at(s), speed,
              target_lane_index=lane, target_speed=speed, route=[lane], enable_lane_change=False)
    car.signals = world.stop_gap
    world._id(car)
    world.road.vehicles.append(car)
    return car


def _opposite_flow(w: World, p: dict, s_ref: float) -> PointFlow:
    """Bench2Drive's OppositeActorFlow beside route station s_ref: cars on the oncoming lane
    from 1.5 v + 30 m beyond it to as far before it (v the speed limit in km/h, read as
    metres), spaced by the `frequency` interval, at the speed limit."""
    v = float(p["speed_limit"])
    reach = 1.5 * v * 3.6 + 30.0
    b_ref = w.layout.lane(BACK0).length - (X0 + s_ref)
    return PointFlow(w, BACK0, b_ref - reach, b_ref + reach, v,
                     (float(p["frequency_min"]), float(p["frequency_max"])), w.rng,
                     make=lambda world: _oncoming_car(world, BACK0, b_ref - reach, v))


def _opposite_reach(p: dict, s_ref: float) -> float:
    return s_ref + 1.5 * float(p["speed_limit"]) * 3.6 + 30.0


def _two_ways(w: World, p: dict, near, s_ref: float, s_end: float) -> None:
    """TwoWays handling: once `near` holds, wait 5 s, then the wrong-direction check off, the
    background's opposite traffic off and an opposite flow beside s_ref; all back at s_end."""
    state: dict = {}

    def start(world: World) -> None:
        world.two_ways = True
        world.background.set_opposite(False)
        state["flow"] = _opposite_flow(world, p, s_ref)

    def end(world: World) -> None:
        if "flow" in state:
            state["flow"].stop(world)
        world.background.set_opposite(True)
        world.two_ways = False

    w.add_trigger(near, lambda ww: ww.after(WAIT, start))
    w.when_progress(s_end, end)


def _speed_cap(w: World, near, speed: float, s_end: float) -> None:
    """Once `near` holds, wait 5 s, then cap the background's speed; lifted at s_end."""
    w.add_trigger(near, lambda ww: ww.after(WAIT, lambda w2: w2.background.set_max_speed(speed)))
    w.when_progress(s_end, lambda ww: ww.background.set_max_speed(None))


# --- obstacles in the ego lane (Overtaking) ------------------------------------------------------

def _obstacle_street(p: dict, rng, two_ways: bool, s_ref: float) -> tuple[World, tuple]:
    """The street of an obstacle in the ego lane and that lane: one lane each way whose
    oncoming lane reaches past s_ref (TwoWays), else two one-way lanes, the ego on the right."""
    if two_ways:
        return _street(p, rng, 1, 1, reach=_opposite_reach(p, s_ref)), FWD0
    return _street(p, rng, 2, ego_lane=FWD1), FWD1


def _pass_obstacle(w: World, p: dict, two_ways: bool, near, s_ref: float, s_end: float) -> None:
    """Once `near` holds: an opposite flow beside s_ref (TwoWays), else the background's speed
    cap `speed`; both end at s_end."""
    if two_ways:
        _two_ways(w, p, near, s_ref, s_end)
    else:
        _speed_cap(w, near, float(p["speed"]), s_end)


def _accident_scene(w: World, lane, s: float) -> list:
    """Police car at s, crashed cars at +10 and +16 m, all 0.3 W right of the lane centre."""
    police = w.add_prop_on_lane("accident", lane, X0 + s, 0.3 * W, length=4.9, width=2.0)
    car1 = w.add_prop_on_lane("accident", lane, X0 + s + 10.0, 0.3 * W)
    car2 = w.add_prop_on_lane("accident", lane, X0 + s + 16.0, 0.3 * W)
    return [police, car1, car2]


def _accident(p: dict, rng, two_ways: bool) -> World:
    trig, d = float(p["trigger"]), float(p["distance"])
    s_last = trig + d + 16.0
    _fits(p, s_last, "the second crashed car")
    s_end = s_last + END_DRIVE
    w, lane = _obstacle_street(p, rng, two_ways, s_last)
    _warning(w, lane, X0 + trig)
    props = _accident_scene(w, lane, trig + d)
    w.when_progress(trig, lambda ww: ww.background.leave_space_in_front(d + 36.0))
    near = _near(w, props[1], 50.0)
    _pass_obstacle(w, p, two_ways, near, s_last, s_end)
    w.when_progress(s_end, lambda ww: _remove(ww, *props))
    w.scenario_zone = (trig, s_end)
    return w


@scenario("Accident", distance=_dist(40, 44, "trigger to the police car"),
          speed=_kmh(53, 57, "background speed cap near the accident"),
          length=_length(102, 134), trigger=_trigger(10, 14), speed_limit=SPEED_URBAN)
def accident(p, rng):
    """Bench2Drive: a police car and two crashed cars stand 0.3 W right in the ego's lane from
    `distance` past the trigger; the ego changes to the left lane to pass them.

    Approximates: a straight two-lane one-way road instead of the town's (one of Bench2Drive's
    five routes turns at 32 m)."""
    return _accident(p, rng, False)


@scenario("AccidentTwoWays", distance=_dist(40, 44, "trigger to the police car"),
          **_freq((32, 63), (109, 184)), length=_length(104, 134), trigger=_trigger(10, 14),
          speed_limit=SPEED_URBAN)
def accident_two_ways(p, rng):
    """Bench2Drive: the accident scene of Accident on a two-way road; 5 s after the ego comes
    within 50 m of it, a flow of oncoming cars spaced by `frequency` runs beside it, and the
    ego passes through the oncoming lane in one of its gaps.

    Approximates: a straight road."""
    return _accident(p, rng, True)


def _construction(p: dict, rng, two_ways: bool) -> World:
    trig, d = float(p["trigger"]), float(p["distance"])
    c = trig + d
    _fits(p, c + 8.0, "the last cone")
    s_end = c + END_DRIVE
    w, lane = _obstacle_street(p, rng, two_ways, c)
    _warning(w, lane, X0 + trig)
    props = [w.add_prop_on_lane("cone", lane, X0 + c - 5.0, 0.0, length=0.4, width=1.2),
             w.add_prop_on_lane("debris", lane, X0 + c + 2.0, 0.0)]
    for k in range(4):
        props.append(w.add_prop_on_lane("cone", lane, X0 + c + 2.0 * (k + 1), -0.425 * W))
    for k in range(3):
        props.append(w.add_prop_on_lane("cone", lane, X0 + c + 8.0, -0.425 * W + 1.0 * (k + 1)))
    # The props stand from the start (Bench2Drive moves them in at the trigger, where its
    # RemoveRoadLane clears the lane): cars ahead would queue at them before the trigger.
    w.when_progress(0.0, lambda ww: ww.background.remove_lane(lane))
    reference = w.layout.lane(lane).position(X0 + c, 0.0)
    near = lambda ww: float(np.linalg.norm(ww.ego.position - reference)) < 30.0  # noqa: E731
    _pass_obstacle(w, p, two_ways, near, c, s_end)

    def end(world: World) -> None:
        _remove(world, *props)
        world.background.readd_lane(lane)

    w.when_progress(s_end, end)
    w.scenario_zone = (trig, s_end)
    return w


@scenario("ConstructionObstacle", distance=_dist(40, 45, "trigger to the construction zone"),
          speed=_kmh(47, 55, "background speed cap near the zone"), length=_length(134, 146),
          trigger=_trigger(10, 14), speed_limit=SPEED_URBAN)
def construction(p, rng):
    """Bench2Drive: a warning sign, debris and seven cones (a line at the lane's left side,
    then across it) close the ego's lane `distance` past the trigger; change lanes to pass.

    Approximates: a straight two-lane one-way road; the props stand from the start instead of
    being moved in at the trigger."""
    return _construction(p, rng, False)


@scenario("ConstructionObstacleTwoWays",
          distance=_dist(40, 45, "trigger to the construction zone"),
          **_freq((43, 70), (129, 200)), length=_length(108, 134), trigger=_trigger(10, 14),
          speed_limit=SPEED_URBAN)
def construction_two_ways(p, rng):
    """Bench2Drive: ConstructionObstacle's zone on a two-way road; 5 s after the ego comes
    within 30 m of it an opposite flow runs beside it; pass through the oncoming lane.

    Approximates: a straight road; the props stand from the start."""
    return _construction(p, rng, True)


def _parked(p: dict, rng, two_ways: bool) -> World:
    trig, d = float(p["trigger"]), float(p["distance"])
    s_car = trig + d
    _fits(p, s_car, "the parked car")
    s_end = s_car + END_DRIVE
    w, lane = _obstacle_street(p, rng, two_ways, s_car)
    _warning(w, lane, X0 + trig)
    car = w.add_prop_on_lane("parked", lane, X0 + s_car, 0.35 * W)
    w.when_progress(trig, lambda ww: ww.background.leave_space_in_front(d + 20.0))
    near = _near(w, car, 50.0)
    _pass_obstacle(w, p, two_ways, near, s_car, s_end)
    w.when_progress(s_end, lambda ww: _remove(ww, car))
    w.scenario_zone = (trig, s_end)
    return w


@scenario("ParkedObstacle", distance=_dist(40, 43, "trigger to the parked car"),
          speed=_kmh(40, 59, "background speed cap near the car"), length=_length(134, 143),
          trigger=_trigger(10, 12), speed_limit=SPEED_URBAN)
def parked(p, rng):
    """Bench2Drive: a car with hazard lights parked 0.35 W right in the ego's lane `distance`
    past the trigger; change to the left lane to pass it.

    Approximates: a straight two-lane one-way road (two of Bench2Drive's routes turn left at
    39-63 m)."""
    return _parked(p, rng, False)


@scenario("ParkedObstacleTwoWays", distance=_dist(40, 44, "trigger to the parked car"),
          **_freq((31, 56), (106, 151)), length=_length(102, 134), trigger=_trigger(10, 14),
          speed_limit=SPEED_URBAN)
def parked_two_ways(p, rng):
    """Bench2Drive: ParkedObstacle's car on a two-way road; 5 s after the ego comes within 50 m
    an opposite flow runs beside it; pass through the oncoming lane in a gap.

    Approximates: a straight road (two of Bench2Drive's routes turn at 12-80 m)."""
    return _parked(p, rng, True)


def _hazard(p: dict, rng, two_ways: bool) -> World:
    trig, d = float(p["trigger"]), float(p["distance"])
    s1, drive = trig + d, float(p["bicycle_drive_distance"])
    _fits(p, s1 + 9.0, "the second bicycle")
    s_far = s1 + 9.0 + drive  # where bicycle 2 stops
    w = _street(p, rng, 1 if two_ways else 2, 1 if two_ways else 0,
                ego_lane=FWD0 if two_ways else FWD1, reach=s_far)
    lane = FWD0 if two_ways else FWD1
    ln = w.layout.lane(lane)
    bikes = []
    for s in (s1, s1 + 9.0):
        a, b = ln.position(X0 + s, 0.275 * W), ln.position(X0 + s + drive, 0.275 * W)
        bikes.append(w.add_walker([a, b], float(p["bicycle_speed"]), "bicycle", trigger=trig))
    w.when_progress(trig, lambda ww: (ww.background.leave_space_in_front(d + 29.0),
                                      ww.background.set_extra_front_space(30.0)))
    near = _near(w, bikes[0], 50.0)
    # Ends 50 m after the ego is past bicycle 2; until then the window reaches to 50 m beyond
    # where it stops.
    w.scenario_zone = (trig, s_far + END_DRIVE)

    def passed(ww: World) -> bool:
        e, b = ww.ego, bikes[1]
        ahead = float(np.dot(e.position - b.position, [np.cos(b.heading), np.sin(b.heading)]))
        return ahead > (e.LENGTH + b.LENGTH) / 2

    def end(ww: World) -> None:
        _remove(ww, *bikes)
        if two_ways:
            # Spacing back to 40 m; Bench2Drive leaves the wrong-direction check off.
            ww.background.set_opposite(True, 40.0)
        else:
            ww.background.set_max_speed(None)
        ww.background.set_extra_front_space(0.0)

    def on_pass(ww: World) -> None:
        s_end = ww.ego_progress + END_DRIVE
        ww.scenario_zone = (trig, s_end)
        ww.when_progress(s_end, end)

    w.add_trigger(passed, on_pass)
    if two_ways:
        def opposite(ww: World) -> None:
            ww.two_ways = True
            ww.background.set_opposite(True, float(p["frequency"]))

        w.add_trigger(near, lambda ww: ww.after(WAIT, opposite))
    else:
        w.add_trigger(near, lambda ww: ww.after(
            WAIT, lambda w2: w2.background.set_max_speed(float(p["speed"]))))
    return w


@scenario("HazardAtSideLane", distance=_dist(41, 45, "trigger to the first bicycle"),
          speed=_kmh(32, 59, "background speed cap near the bicycles"),
          bicycle_speed=_kmh(6, 12, "bicycle speed"),
          bicycle_drive_distance=_dist(40, 101, "how far each bicycle rides before it stops"),
          length=_length(120, 156), trigger=_trigger(10, 18), speed_limit=SPEED_URBAN)
def hazard_side(p, rng):
    """Bench2Drive: two bicycles 9 m apart ride 0.275 W right in the ego's lane from the
    trigger, `bicycle_drive_distance` m, then stop; the ego overtakes both in the left lane.

    Approximates: a straight two-lane one-way road; the bicycles follow a straight path at
    their set speed instead of a lane-following agent that obeys lights and vehicles."""
    return _hazard(p, rng, False)


@scenario("HazardAtSideLaneTwoWays", distance=_dist(41, 45, "trigger to the first bicycle"),
          frequency=_dist(75, 100, "background's oncoming spawn spacing during the scenario"),
          bicycle_speed=_kmh(7, 11, "bicycle speed"),
          bicycle_drive_distance=_dist(80, 116, "how far each bicycle rides before it stops"),
          length=_length(132, 136), trigger=_trigger(10, 12), speed_limit=SPEED_URBAN)
def hazard_side_two_ways(p, rng):
    """Bench2Drive: HazardAtSideLane's bicycles on a two-way road; 5 s after the ego comes
    within 50 m the background's oncoming traffic is spaced `frequency` m apart (no scripted
    flow); the ego overtakes through the oncoming lane.

    Approximates: a straight road (four of Bench2Drive's five routes turn at 12-68 m); the
    bicycles follow a straight path at their set speed."""
    return _hazard(p, rng, True)


@scenario("VehicleOpensDoorTwoWays", distance=_dist(37, 59, "trigger to the parked car"),
          **_freq((30, 40), (89, 98)), length=_length(102, 134), trigger=_trigger(10, 14),
          speed_limit=SPEED_URBAN)
def opens_door(p, rng):
    """Bench2Drive: a car parked in the lane right of the ego's, moved toward it, opens its
    front-left door when the ego is 3 s (or 10 m) from abreast of it; 5 s later an opposite flow
    runs, and the ego swerves around the door through the oncoming lane.

    Approximates: a straight road; Bench2Drive's code gives its opposite flow the ego's own lane
    as reference (a flow in the ego's direction), here the flow is the oncoming one the scenario
    is about; the door is a 1.2 m box swung out 70 degrees at once."""
    trig, d = float(p["trigger"]), float(p["distance"])
    s_car = trig + d
    _fits(p, s_car, "the parked car")
    s_end = s_car + END_DRIVE
    w = _street(p, rng, 1, 1, parking=True, reach=_opposite_reach(p, s_car))
    park, ln = w.layout.lane(PARK), w.layout.lane(FWD0)
    shift = -(park.width_at(0) - CAR_W / 2) / 4  # toward the ego's lane
    car = w.add_prop_on_lane("parked", PARK, X0 + s_car, shift)
    w.when_progress(trig, lambda ww: ww.background.leave_space_in_front(d + 20.0))
    state: dict = {}

    def open_door(world: World) -> None:
        # Hinge at the car's front-left corner, the door swung 70 degrees out into the lane.
        h = park.heading_at(X0 + s_car)
        hinge = park.position(X0 + s_car + 1.2, shift - CAR_W / 2)
        yaw = h - np.radians(110.0)
        centre = hinge + 0.5 * DOOR_L * np.array([np.cos(yaw), np.sin(yaw)])
        state["door"] = world.add_prop("door", centre, yaw, length=DOOR_L, width=0.2)
        world.background.stop_back()

        def flow(w2: World) -> None:
            w2.two_ways = True
            w2.background.set_opposite(False)
            state["flow"] = _opposite_flow(w2, p, s_car)

        world.after(WAIT, flow)

    def end(world: World) -> None:
        if "flow" in state:
            state["flow"].stop(world)
        world.two_ways = False
        world.background.set_opposite(True)
        world.background.start_back()
        _remove(world, car, state.get("door"))

    w.when_arrival(ln.position(X0 + s_car, 0.0), 3.0, 10.0, open_door)
    w.when_progress(s_end, end)
    w.scenario_zone = (trig, s_end)
    return w


# --- sudden hazards (Emergency_Brake) ------------------------------------------------------------

DEBRIS = (14.0, 48.0, 74.0)  # [m] past the trigger
NOISE_RADIUS = 2.0  # [m]
THROTTLE_NOISE = (0.03, 0.01)  # mean (sign drawn per debris), sigma, in control units
STEER_NOISE = (0.055, 0.015)


def control_noise(points: np.ndarray):
    """Bench2Drive's ControlLoss noise: while the ego's centre is within 2 m of a debris point,
    Gaussian noise is added to its control; the sign of each mean is drawn on entering."""
    state = {"near": None, "mean": (0.0, 0.0)}

    def noise(world: World, u: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(points - world.ego.position, axis=1)
        i = int(np.argmin(d))
        if d[i] > NOISE_RADIUS:
            state["near"] = None
            return u
        if state["near"] != i:
            state["near"] = i
            sign = world.rng.choice([-1.0, 1.0], size=2)
            state["mean"] = (sign[0] * THROTTLE_NOISE[0], sign[1] * STEER_NOISE[0])
        a = u[0] + world.rng.normal(state["mean"][0], THROTTLE_NOISE[1])
        s = u[1] + world.rng.normal(state["mean"][1], STEER_NOISE[1])
        return np.clip(np.array([a, s]), -1.0, 1.0)

    return noise


@scenario("ControlLoss", length=_length(102, 134), trigger=_trigger(10, 14),
          speed_limit=SPEED_URBAN)
def control_loss(p, rng):
    """Bench2Drive: three patches of dirt debris on the lane centre 14, 48 and 74 m past the
    trigger; within 2 m of each, noise is added to the ego's throttle and steering; hold the
    lane.

    Approximates: the debris is drawn on the road surface and cannot be hit (CARLA's dirt props
    have no collision); the noise is added to the (acceleration, steering) control in its
    [-1, 1] units, which map to +-5 m/s2 and +-45 degrees here instead of CARLA's throttle and
    steer; a straight road (two routes turn at 32-70 m)."""
    trig = float(p["trigger"])
    _fits(p, trig + DEBRIS[-1], "the third debris")
    w = _street(p, rng, 1, 1)
    ln = w.layout.lane(FWD0)
    points = []
    for k, s in enumerate(DEBRIS):
        x = X0 + trig + s
        pts = np.array([ln.position(x + dx, dy) for dx, dy in
                        ((-0.9, -0.7), (0.6, -0.9), (1.0, 0.5), (-0.4, 0.9), (-1.1, 0.2))])
        w.layout.ground.append(sc.GroundPolygon(pts, ac.COLORS["debris"], sc.LAYER_MARKING))
        points.append(ln.position(x, 0.0))
    w.control_noise = control_noise(np.array(points))
    w.scenario_zone = (trig, trig + 110.0)
    return w


@scenario("HardBreakRoute", length=_length(102, 146), trigger=_trigger(12, 14),
          speed_limit=SPEED_URBAN)
def hard_break(p, rng):
    """Bench2Drive: no actors of its own; at the trigger the background's cars ahead of the ego
    stop (brake lights), 10 s later they drive on; brake behind them.

    Approximates: a straight road (Bench2Drive's routes turn at 12-43 m); the leaders are the
    background traffic's, as in Bench2Drive."""
    trig = float(p["trigger"])
    w = _street(p, rng, 1, 1)

    def start(world: World) -> None:
        world.background.start_front()
        world.scenario_zone = (trig, world.ego_progress + 15.0)  # ends 15 m further

    def stop(world: World) -> None:
        world.background.stop_front()
        world.after(10.0, start)

    w.when_progress(trig, stop)
    # Until the restart, the window reaches as far as 10 s at the speed limit and 15 m.
    w.scenario_zone = (trig, trig + 10.0 * float(p["speed_limit"]) + 15.0)
    return w


BLOCKERS = {"advertisement": (2.6, 0.6), "container": (6.0, 2.4)}  # [m] length, width
WALKER_SPEED = 2.0  # [m/s]


def _crossing_walker(w: World, start: np.ndarray, heading: float, length: float):
    end = start + length * np.array([np.cos(heading), np.sin(heading)])
    wk = w.add_walker([start, end], WALKER_SPEED, "pedestrian", trigger=np.inf)
    return wk


@scenario("DynamicObjectCrossing", distance=_dist(40, 50, "trigger to the blocker"),
          blocker_model=Range(choices=tuple(BLOCKERS), default="advertisement",
                              doc="the prop the pedestrian steps out from behind"),
          crossing_angle=Range(0.0, 11.0, default=0.0, unit="deg",
                               doc="the walker's heading off square to the road"),
          length=_length(134, 135), trigger=_trigger(10, 12), speed_limit=SPEED_URBAN)
def dynamic_crossing(p, rng):
    """Bench2Drive: a pedestrian waits behind a blocker prop beside the road `distance` past the
    trigger and, when the ego is 2.1 s (or 6 m) from there, walks across at 2 m/s.

    Approximates: a straight two-way road without sidewalk: the blocker stands 1.5 m right of
    the lane as Bench2Drive places it where there is none; the background's clearing of oncoming
    cars near the crossing has no message here."""
    trig, d = float(p["trigger"]), float(p["distance"])
    s_p = trig + d
    _fits(p, s_p, "the crossing")
    w = _street(p, rng, 1, 1)
    ln = w.layout.lane(FWD0)
    bl, bw = BLOCKERS[p["blocker_model"]]
    lat = W / 2 + 1.5 + bw / 2
    blocker = w.add_prop_on_lane("parked", FWD0, X0 + s_p, lat, length=bl, width=bw)
    start = ln.position(X0 + s_p + bl / 2 + 0.5, lat)
    point = ln.position(X0 + s_p, 0.0)
    angle = float(p["crossing_angle"])
    heading = ln.heading_at(0.0) - np.pi / 2 + np.radians(angle)
    walker = _crossing_walker(w, start, heading, 2.0 * float(np.linalg.norm(start - point)))
    w.when_progress(trig, lambda ww: ww.background.leave_space_in_front(d + 10.0))
    tta = 2.1 + 0.1 * np.floor(angle / 5.0)

    def go(world: World) -> None:
        walker.active = True
        world.add_trigger(lambda w2: walker.done, lambda w2: _remove(w2, walker, blocker))

    w.when_arrival(point, tta, 6.0, go)
    w.scenario_zone = (trig, s_p + 40.0)
    return w


@scenario("ParkingCrossingPedestrian", distance=_dist(36, 45, "trigger to the parked car"),
          crossing_angle=Range(0.0, 12.0, default=0.0, unit="deg",
                               doc="the walker's heading off square to the road"),
          length=_length(104, 134), trigger=_trigger(10, 14), speed_limit=SPEED_URBAN)
def parking_crossing(p, rng):
    """Bench2Drive: a pedestrian steps out in front of a car parked one lane right of the ego,
    `distance` past the trigger, when the ego is 2.15 s (or 6 m) from abreast of it, and
    crosses 8 m at 2 m/s.

    Approximates: a straight two-way road with a parking strip (one route turns at 15 m)."""
    trig, d = float(p["trigger"]), float(p["distance"])
    s_car = trig + d
    _fits(p, s_car, "the parked car")
    w = _street(p, rng, 1, 1, parking=True)
    ln = w.layout.lane(FWD0)
    car = w.add_prop_on_lane("parked", FWD0, X0 + s_car, W)
    s_walk = X0 + s_car + CAR_L / 2 + 0.5
    start = ln.position(s_walk, W)
    angle = float(p["crossing_angle"])
    walker = _crossing_walker(w, start, ln.heading_at(0.0) - np.pi / 2 + np.radians(angle), 8.0)
    w.when_progress(trig, lambda ww: ww.background.leave_space_in_front(d + 15.0))

    def go(world: World) -> None:
        walker.active = True
        world.add_trigger(lambda w2: walker.done, lambda w2: _remove(w2, walker, car))

    w.when_arrival(ln.position(s_walk, 0.0), 2.15 + 0.1 * np.floor(angle / 5.0), 6.0, go)
    w.scenario_zone = (trig, s_car + 40.0)
    return w


def _lane_change_path(a, lat_a: float, b, s: float, length: float, tail: float) -> np.ndarray:
    """A smooth (cosine) move from lane a (at lateral lat_a) to lane b's centre over `length`
    metres from station s, then `tail` metres along lane b."""
    pts = []
    for u in np.linspace(0.0, 1.0, 12):
        k = 0.5 - 0.5 * np.cos(np.pi * u)
        pts.append((1 - k) * a.position(s + u * length, lat_a) + k * b.position(s + u * length, 0))
    pts.append(b.position(s + length + tail, 0))
    return np.array(pts)


@scenario("ParkingCutIn", direction=Range(choices=("right", "left"), default="right",
                                          doc="side of the parked cars"),
          length=_length(134, 137), trigger=_trigger(12, 14), speed_limit=SPEED_URBAN)
def parking_cut_in(p, rng):
    """Bench2Drive: in the side lane a parked car stands 28 m and another 35 m past the trigger;
    when the ego is 2.35 s (or 10 m) from abreast of the second, it pulls out into the ego's lane
    at 20 km/h and drives 30 m.

    Approximates: direction=left uses the left lane of a two-lane one-way road as the parking
    lane (taken out of the background traffic), right a parking strip; the car pulls out along
    a scripted path with a 3 m/s2 speed-up instead of a driving agent."""
    trig = float(p["trigger"])
    left = p["direction"] == "left"
    if left:
        w = _street(p, rng, 2, ego_lane=FWD1)
        ego_lane, side = FWD1, FWD0
        w.background.remove_lane(side)
    else:
        w = _street(p, rng, 1, 1, parking=True)
        ego_lane, side = FWD0, PARK
    sl, el = w.layout.lane(side), w.layout.lane(ego_lane)
    shift = (sl.width_at(0) - CAR_W / 2) / 4 * (-1.0 if left else 1.0)  # outward
    blocker = w.add_prop_on_lane("parked", side, X0 + trig + 28.0, shift)
    s_cut = X0 + trig + 35.0
    parked_car = w.add_prop_on_lane("parked", side, s_cut, shift)
    w.when_progress(trig, lambda ww: ww.background.leave_space_in_front(45.0))

    def cut(world: World) -> None:
        world.background.set_extra_front_space(20.0)
        _remove(world, parked_car)
        path = _lane_change_path(sl, shift, el, s_cut, 12.0, 18.0)
        car = world.add_walker(path, 20.0 / 3.6, "vehicle", accel=3.0)
        world.add_trigger(lambda w2: car.done, lambda w2: _remove(w2, car, blocker))

    w.when_arrival(el.position(s_cut, 0.0), 2.35, 10.0, cut)
    w.scenario_zone = (trig, trig + 35.0 + 30.0)
    return w


@scenario("StaticCutIn", distance=_dist(40, 45, "trigger to the first car of the queue"),
          length=_length(134, 139), trigger=_trigger(10, 14), speed_limit=SPEED_URBAN)
def static_cut_in(p, rng):
    """Bench2Drive: six cars stand 11 m apart in the lane right of the ego's from `distance`
    past the trigger; when the ego is 2.7 s (or 15 m) from abreast of the third, it changes into
    the ego's lane at the ego's speed (3 s), then drives on at 60 km/h.

    Approximates: a straight two-lane one-way road; the queue stands from the start instead of
    appearing at the trigger; the cutter follows a scripted path (4 m/s2 speed changes) instead
    of a driving agent."""
    trig, d = float(p["trigger"]), float(p["distance"])
    _fits(p, trig + d + 55.0, "the last queued car")
    w = _street(p, rng, 2, ego_lane=FWD0)
    side, el, sl = FWD1, w.layout.lane(FWD0), w.layout.lane(FWD1)
    cars = [w.add_prop_on_lane("parked", side, X0 + trig + d + 11.0 * k, 0.0) for k in range(6)]
    s_cut = X0 + trig + d + 22.0
    w.when_progress(trig, lambda ww: ww.background.leave_space_in_front(d + 66.0))
    state: dict = {}

    def end(world: World) -> None:
        _remove(world, *cars, state.get("car"))
        world.background.readd_lane(side)

    def cut(world: World) -> None:
        world.background.set_extra_front_space(30.0)
        world.background.remove_lane(side)
        v = max(float(world.ego.speed), 2.0)
        change = max(3.0 * v, 10.0)
        path = _lane_change_path(sl, 0.0, el, s_cut, change, 2.0 * v + 70.0)
        cruise = 60.0 / 3.6
        car = world.add_walker(path, cruise, "vehicle", accel=4.0,
                               profile=((0.0, v), (change + 2.0 * v, v),
                                        (change + 2.0 * v + 0.1, cruise), (1e4, cruise)))
        _remove(world, cars[2])
        cars[2] = car
        state["car"] = car
        t_end = world.time + 30.0
        world.add_trigger(lambda w2: car.done or w2.time >= t_end, end)

    w.when_arrival(el.position(s_cut, 0.0), 2.7, 15.0, cut)
    w.scenario_zone = (trig, trig + d + 22.0 + 70.0)
    return w


@scenario("YieldToEmergencyVehicle", distance=_dist(26, 30, "EV start behind the trigger"),
          length=_length(96, 105), trigger=_trigger(10, 10), speed_limit=SPEED_URBAN)
def yield_ev(p, rng):
    """Bench2Drive: at the trigger an emergency vehicle starts `distance` behind it in the ego's
    lane at the ego's speed + 90 km/h; the ego must leave its lane within about 10 s.

    Approximates: the EV starts at the ego's speed and speeds up at 4 m/s2 toward its target,
    braking (IDM) behind the ego when it is blocked, instead of CARLA's constant-velocity agent;
    a straight two-lane one-way road."""
    trig, d = float(p["trigger"]), float(p["distance"])
    w = _street(p, rng, 2, ego_lane=FWD0)
    w.scenario_zone = (trig, trig + 10.0 * float(p["speed_limit"]))

    def start(world: World) -> None:
        world.background.remove_lane(FWD0)
        v = float(world.ego.speed)
        ev = world.add_car(FWD0, X0 + trig - d, v, target_speed=v + EV_EXTRA,
                           cls=ac.EmergencyVehicle)
        ev.enable_lane_change = False

        def end(w2: World) -> None:
            w2.scenario_zone = (trig, max(w2.ego_progress, trig + 1.0))
            w2.background.readd_lane(FWD0)

        world.after(10.0, end)

    w.when_progress(trig, start)
    return w


# --- give way ------------------------------------------------------------------------------------

class InvadingCar(OncomingCar):
    """An oncoming car that keeps `offset` m off its lane centre (+: its right), and drives
    past the cones at its lane's side."""

    offset = 0.0  # [m]

    def _ignores(self, prop) -> bool:
        return True

    def steering_control(self, target_lane_index) -> float:
        lane = self.road.network.get_lane(target_lane_index)
        s, _ = lane.local_coordinates(self.position)
        true_position = self.position
        self.position = true_position - (lane.position(s, self.offset) - lane.position(s, 0.0))
        try:
            return super().steering_control(target_lane_index)
        finally:
            self.position = true_position


@scenario("InvadingTurn", distance=_dist(50, 60, "trigger to the cone line's end"),
          offset=Range(0.18, 0.34, default=0.25, unit="m",
                       doc="the cars run offset + W/2 - 0.7 m off their lane centre toward the ego"),
          length=_length(100, 114), trigger=_trigger(10, 14), speed_limit=SPEED_URBAN)
def invading_turn(p, rng):
    """Bench2Drive: cones along the outer side of the oncoming lane push an oncoming flow (a car
    every 40 m at the speed limit) offset + W/2 - 0.7 m toward the ego, from distance + 30 m past
    the trigger; keep right so that they pass.

    Approximates: a straight road instead of the bend the type is named after; the cars follow
    the lane at their offset with highway-env's IDM (they do not take the cones for leaders)."""
    trig, d = float(p["trigger"]), float(p["distance"])
    s_src = trig + d + 30.0
    w = _street(p, rng, 1, 1, reach=s_src)
    back = w.layout.lane(BACK0)
    b_src = back.length - (X0 + s_src)  # the source in the oncoming lane's coordinates
    b_sink = back.length - (X0 + trig)  # the sink: beside the trigger
    offset = float(p["offset"]) + W / 2 - 0.7
    cones = []
    k = 0
    while 5.0 * k < 0.5 * d:
        cones.append(w.add_prop_on_lane("cone", BACK0, b_src + 15.0 + 5.0 * k, 0.4 * W))
        k += 1
    state: dict = {}

    def make(world: World):
        car = _oncoming_car(world, BACK0, b_src, float(p["speed_limit"]), InvadingCar, -offset)
        car.offset = -offset  # toward the ego: the oncoming lane's left
        return car

    def start(world: World) -> None:
        world.background.remove_lane(FWD0)
        world.background.set_opposite(False)
        state["flow"] = PointFlow(world, BACK0, b_src, b_sink, float(p["speed_limit"]),
                                  (40.0, 40.0), world.rng, make=make)

    def end(world: World) -> None:
        state["flow"].stop(world)
        world.background.readd_lane(FWD0)
        world.background.set_opposite(True)
        _remove(world, *cones)

    w.when_progress(trig, start)
    w.when_progress(s_src, end)
    w.scenario_zone = (trig, s_src)
    return w


# --- merging -------------------------------------------------------------------------------------

@scenario("SequentialLaneChange", length=_length(117, 122), speed_limit=SPEED_URBAN)
def sequential_lane_change(p, rng):
    """Bench2Drive: no actors; the route itself changes one lane to the left twice (at about
    35-50 m and 80-100 m) through the background traffic; its window lasts the whole route.

    Approximates: a straight three-lane one-way road."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=3, length=X0 + L + TAIL)
    w.set_route([Leg(FWD2, X0, X0 + 35.0), Leg(FWD1, X0 + 50.0, X0 + 80.0, Command.CHANGELANELEFT),
                 Leg(FWD0, X0 + 100.0, X0 + L, Command.CHANGELANELEFT)])
    w.spawn_ego()
    w.scenario_zone = (0.0, 200.0)
    return w


PARK_GAP = 9.0  # [m] centre to centre, the XML's front/behind_vehicle_distance


@scenario("ParkingExit", length=_length(132, 136), speed_limit=SPEED_URBAN)
def parking_exit(p, rng):
    """Bench2Drive: the ego starts in the parking lane, moved toward its outer side, between
    cars parked 9 m ahead and 9 m behind; a car drives past in the lane beside it; pull out,
    yield and merge.

    Approximates: a straight road with a parking strip; the background's spawn spacing change
    (25 m during the scenario) has no message here."""
    L = float(p["length"])
    w = straight_world(p, rng, n_fwd=1, n_back=1, length=X0 + L + TAIL, parking=True)
    park = w.layout.lane(PARK)
    shift = (park.width_at(0) - CAR_W / 2) / 4
    w.set_route([Leg(PARK, X0, X0 + 1.0), Leg(FWD0, X0 + 14.0, X0 + L, Command.CHANGELANELEFT)],
                extra_lanes=[PARK])
    w.spawn_ego()
    w.ego.position = park.position(X0, shift)
    cars = [w.add_prop_on_lane("parked", PARK, X0 + PARK_GAP, shift),
            w.add_prop_on_lane("parked", PARK, X0 - PARK_GAP, shift)]
    passer = w.add_car(FWD0, X0, float(p["speed_limit"]), target_speed=float(p["speed_limit"]))
    w.add_trigger(lambda ww: float(np.linalg.norm(passer.position - park.position(X0, 0.0))) > 50.0,
                  lambda ww: _remove(ww, passer))
    s_end = PARK_GAP + 15.0
    w.when_progress(s_end, lambda ww: _remove(ww, *cars))
    w.scenario_zone = (0.0, s_end)
    return w
