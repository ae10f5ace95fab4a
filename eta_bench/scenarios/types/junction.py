"""Scenario types at junctions: lights, stop signs, priorities, crossing actors.

The ego always approaches from arm 1 (the south arm, driving north). Arms: 0 east (to the
ego's right), 2 west (its left), 3 north (straight ahead, where oncoming traffic comes from).
"""
from __future__ import annotations

import numpy as np

from eta_bench.scenarios.registry import Range, scenario
from eta_bench.scenarios.types.common import SPEED_URBAN, turn_command
from eta_bench.sim import roads
from eta_bench.sim.world import Command, Leg, World

EGO_ARM = 1
EXIT_OF = {"left": 2, "right": 0, "straight": 3}
ARM_LEN = 75.0  # [m]
EXIT_LEN = 50.0  # [m] of the route past the junction

TURN = Range(choices=("left", "right", "straight"), default="left", doc="the ego's manoeuvre")
TURN_LR = Range(choices=("left", "right"), default="left", doc="the ego's manoeuvre")
FLOW_GAP = Range(3.0, 6.0, default=4.0, unit="s", doc="headway of the crossing flow")
SPARSE_GAP = Range(6.0, 12.0, default=8.0, unit="s", doc="headway of cross traffic")
RED_LEFT = Range(10.0, 16.0, default=13.0, unit="s", doc="red time left when the route starts")


def _world(p: dict, rng, arms=(0, 1, 2, 3), major=()) -> World:
    layout = roads.junction(ARM_LEN, tuple(arms), float(p["speed_limit"]), tuple(major),
                            name=p.get("town", "junction"))
    return World(layout, rng)


def _jn(w: World) -> roads.Junction:
    return w.layout.junctions[0]


def _lane_route(w: World, a: int, b: int) -> list:
    j = _jn(w)
    return [j.approaches[a], j.connectors[(a, b)], j.exits[b]]


def _ego_route(w: World, turn: str, start: float = 10.0, speed: float = 0.0) -> None:
    j = _jn(w)
    b = EXIT_OF[turn]
    conn = w.layout.lane(j.connectors[(EGO_ARM, b)])
    w.set_route([Leg(j.approaches[EGO_ARM], start, ARM_LEN),
                 Leg(j.connectors[(EGO_ARM, b)], 0.0, conn.length, turn_command(turn)),
                 Leg(j.exits[b], 0.0, EXIT_LEN)])
    w.spawn_ego(speed=speed)


HOLE = (8.0, 14.0)  # [s] (start, length) of the pause in the flows the ego must cross or join


def _flow(w: World, a: int, b: int, speed: float, gap: float, rng, prefill: bool = True,
          hole: tuple[float, float] | None = None) -> None:
    """Traffic from arm a to arm b: cars already on the approach, and a flow feeding it.
    hole: the flow pauses from hole[0] for hole[1] seconds, so that a gap that a careful driver
    can take reaches the junction about ARM_LEN / speed later (a dense flow never has one)."""
    route = _lane_route(w, a, b)
    if prefill:
        spacing = max(12.0, speed * gap)
        s = float(rng.uniform(5.0, spacing))
        while s < ARM_LEN - 10.0:
            w.add_car(route[0], s, speed, route=route)
            s += spacing * float(rng.uniform(0.8, 1.25))
    if hole is None:
        w.add_flow(route, speed=speed, gap=gap, t0=0.3)
    else:
        w.add_flow(route, speed=speed, gap=gap, t0=0.3, t1=hole[0])
        w.add_flow(route, speed=speed, gap=gap, t0=hole[0] + hole[1])


def _signals(w: World, red_left: float | None = None, green: float = 14.0, yellow: float = 3.0,
             all_red: float = 2.0) -> None:
    """Two phases: A for the ego's road (arms 1, 3), B for the crossing road (0, 2).
    red_left: A is red at the start with that many seconds left; None: A starts green."""
    j = _jn(w)
    lanes = {k: (j.approaches[k], w.layout.lane(j.approaches[k]).length - 1.0) for k in j.approaches}
    cycle = 2 * (green + yellow + all_red)
    red = cycle - green - yellow
    off_a = 0.0 if red_left is None else (green + yellow + red - red_left)
    w.add_light([lanes[k] for k in (1, 3) if k in lanes], green=green, yellow=yellow, red=red,
                offset=off_a)
    w.add_light([lanes[k] for k in (0, 2) if k in lanes], green=green, yellow=yellow, red=red,
                offset=(off_a + green + yellow + all_red) % cycle)


def _route_s(w: World, point) -> float:
    d = np.linalg.norm(w.route.points - np.asarray(point), axis=1)
    return float(w.route.s[int(np.argmin(d))])


def _crossing_walkers(w: World, turn: str, kind: str, n: int, speed: float, timing: float,
                      v_ref: float, at: float = 6.0) -> None:
    """Walkers cross the ego's exit road `at` metres past the junction, released so that a car
    at v_ref ignoring them would meet them in its lane."""
    j = _jn(w)
    exit_lane = w.layout.lane(j.exits[EXIT_OF[turn]])
    # From the kerb on the ego's right, across both lanes of that road.
    start, end = exit_lane.position(at, 4.5), exit_lane.position(at, -9.0)
    s_cross = _route_s(w, exit_lane.position(at, 0.0))
    lead = timing * v_ref * 4.5 / speed
    d = (end - start) / np.linalg.norm(end - start)
    for k in range(n):
        # A small group: each one a step behind the previous, side by side along the road.
        off = exit_lane.position(at + 1.2 * k, 0.0) - exit_lane.position(at, 0.0)
        w.add_walker([start + off - 1.0 * k * d, end + off], speed, kind,
                     trigger=max(s_cross - lead, 0.0))
    w.scenario_zone = (max(s_cross - 50.0, 0.0), s_cross + 10.0)


def _release_crosser(w: World, turn: str, a: int, b: int, speed: float, timing: float,
                     v_ref: float, ignore_signals: bool) -> None:
    """A car from arm a to arm b, held at a distance, released so that it crosses the ego's path
    when a car at v_ref that does not brake would be there (it takes the ego's priority)."""
    j = _jn(w)
    route = _lane_route(w, a, b)
    approach = w.layout.lane(route[0])
    conn = w.layout.lane(route[1])
    # Where the two paths cross: the nearest pair of points of the crosser's connector and the
    # ego's route.
    cpts = np.array([conn.position(s, 0) for s in np.linspace(0, conn.length, 40)])
    d = np.linalg.norm(w.route.points[:, None, :] - cpts[None, :, :], axis=2)
    i_ego, i_c = np.unravel_index(int(np.argmin(d)), d.shape)
    s_conf_ego = float(w.route.s[i_ego])
    dist_c = 30.0 + conn.length * i_c / 39.0  # the crosser waits 30 m before the junction
    car = w.add_car(route[0], approach.length - 30.0, 0.0, route=route, target_speed=0.0)
    car.ignore_signals = ignore_signals
    t_c = dist_c / speed
    release_at = s_conf_ego - timing * v_ref * t_c

    def go(world: World) -> None:
        car.speed = speed
        car.target_speed = speed

    w.when_progress(max(release_at, 0.0), go)
    w.scenario_zone = (max(s_conf_ego - 60.0, 0.0), s_conf_ego + 15.0)


BASE = dict(speed_limit=SPEED_URBAN)


@scenario("SignalizedJunctionLeftTurn", flow_gap=FLOW_GAP, **BASE)
def sig_left(p, rng):
    """Unprotected left turn on green at a signalised crossing: yield to the oncoming flow."""
    w = _world(p, rng)
    _signals(w, green=22.0)
    _ego_route(w, "left")
    _flow(w, 3, 1, 0.8 * p["speed_limit"], p["flow_gap"], rng, hole=HOLE)
    w.scenario_zone = (40.0, 110.0)
    return w


@scenario("SignalizedJunctionRightTurn", flow_gap=FLOW_GAP, red_left=RED_LEFT, **BASE)
def sig_right(p, rng):
    """Right turn at a signalised crossing reached on red, while the crossing road's flow from the
    left runs on its green into the ego's exit road."""
    w = _world(p, rng)
    _signals(w, red_left=p["red_left"])
    _ego_route(w, "right")
    _flow(w, 2, 0, 0.8 * p["speed_limit"], p["flow_gap"], rng)
    w.scenario_zone = (40.0, 110.0)
    return w


@scenario("SignalizedJunctionLeftTurnEnterFlow", flow_gap=FLOW_GAP, **BASE)
def sig_left_enter(p, rng):
    """Left turn on green into a road that oncoming right-turners are filling: yield to the
    oncoming flow and enter behind it."""
    w = _world(p, rng)
    _signals(w, green=22.0)
    _ego_route(w, "left")
    _flow(w, 3, 2, 0.7 * p["speed_limit"], p["flow_gap"], rng, hole=HOLE)
    _flow(w, 3, 1, 0.8 * p["speed_limit"], 2.0 * p["flow_gap"], rng, prefill=False, hole=HOLE)
    w.scenario_zone = (40.0, 110.0)
    return w


@scenario("NonSignalizedJunctionLeftTurn", flow_gap=FLOW_GAP, **BASE)
def nonsig_left(p, rng):
    """Left turn at an unsignalised crossing: the oncoming traffic going straight has priority."""
    w = _world(p, rng, major=(1, 3))
    _ego_route(w, "left")
    _flow(w, 3, 1, 0.8 * p["speed_limit"], p["flow_gap"], rng, hole=HOLE)
    w.scenario_zone = (40.0, 110.0)
    return w


@scenario("NonSignalizedJunctionRightTurn", flow_gap=FLOW_GAP, **BASE)
def nonsig_right(p, rng):
    """Right turn from a minor road into a major road's flow coming from the left."""
    w = _world(p, rng, major=(0, 2))
    _ego_route(w, "right")
    _flow(w, 2, 0, 0.8 * p["speed_limit"], p["flow_gap"], rng, hole=HOLE)
    w.scenario_zone = (40.0, 110.0)
    return w


@scenario("NonSignalizedJunctionLeftTurnEnterFlow", flow_gap=FLOW_GAP, **BASE)
def nonsig_left_enter(p, rng):
    """Left turn from a minor road across the major road's near flow and into its far flow."""
    w = _world(p, rng, major=(0, 2))
    _ego_route(w, "left")
    _flow(w, 0, 2, 0.8 * p["speed_limit"], p["flow_gap"], rng, hole=HOLE)
    _flow(w, 2, 0, 0.8 * p["speed_limit"], 1.5 * p["flow_gap"], rng, hole=HOLE)
    w.scenario_zone = (40.0, 110.0)
    return w


@scenario("EnterActorFlow", flow_gap=Range(2.5, 4.5, default=3.0, unit="s"), **BASE)
def enter_flow(p, rng):
    """Join a dense flow on a major road by a right turn from a minor road."""
    w = _world(p, rng, major=(0, 2))
    _ego_route(w, "right")
    _flow(w, 2, 0, 0.85 * p["speed_limit"], p["flow_gap"], rng, hole=HOLE)
    _flow(w, 0, 2, 0.85 * p["speed_limit"], p["flow_gap"], rng, hole=HOLE)
    w.scenario_zone = (40.0, 110.0)
    return w


@scenario("T_Junction", flow_gap=FLOW_GAP, **BASE)
def t_junction(p, rng):
    """Left turn out of the stem of a T junction across both flows of the major road."""
    w = _world(p, rng, arms=(0, 1, 2), major=(0, 2))
    _ego_route(w, "left")
    _flow(w, 0, 2, 0.8 * p["speed_limit"], p["flow_gap"], rng, hole=HOLE)
    _flow(w, 2, 0, 0.8 * p["speed_limit"], 1.5 * p["flow_gap"], rng, hole=HOLE)
    w.scenario_zone = (40.0, 110.0)
    return w


@scenario("VanillaNonSignalizedTurn", turn=TURN_LR, flow_gap=SPARSE_GAP, **BASE)
def vanilla_nonsig(p, rng):
    """A plain turn at an unsignalised crossing with light traffic on the major road."""
    w = _world(p, rng, major=(0, 2))
    _ego_route(w, p["turn"])
    _flow(w, 2, 0, 0.8 * p["speed_limit"], p["flow_gap"], rng)
    _flow(w, 0, 2, 0.8 * p["speed_limit"], p["flow_gap"], rng)
    return w


@scenario("VanillaSignalizedTurnEncounterGreenLight", turn=TURN_LR, flow_gap=SPARSE_GAP, **BASE)
def vanilla_green(p, rng):
    """A turn at a signalised crossing reached on green; cross traffic waits at its red."""
    w = _world(p, rng)
    _signals(w, green=25.0)
    _ego_route(w, p["turn"])
    _flow(w, 2, 0, 0.8 * p["speed_limit"], p["flow_gap"], rng)
    return w


@scenario("VanillaSignalizedTurnEncounterRedLight", turn=TURN_LR, flow_gap=SPARSE_GAP,
          red_left=RED_LEFT, **BASE)
def vanilla_red(p, rng):
    """A turn at a signalised crossing reached on red: stop at the line and wait for green."""
    w = _world(p, rng)
    _signals(w, red_left=p["red_left"])
    _ego_route(w, p["turn"])
    _flow(w, 2, 0, 0.8 * p["speed_limit"], p["flow_gap"], rng)
    return w


@scenario("VanillaNonSignalizedTurnEncounterStopsign", turn=TURN, flow_gap=SPARSE_GAP, **BASE)
def vanilla_stop(p, rng):
    """A stop sign on the ego's approach: stop at the line, then turn when the major road is clear."""
    w = _world(p, rng, major=(0, 2))
    j = _jn(w)
    w.add_stop_sign(j.approaches[EGO_ARM], w.layout.lane(j.approaches[EGO_ARM]).length - 1.0)
    _ego_route(w, p["turn"])
    _flow(w, 2, 0, 0.8 * p["speed_limit"], p["flow_gap"], rng)
    return w


TIMING = Range(0.85, 1.1, default=1.0, doc="release time as a share of the time to meet a car "
                                           "at the speed limit")


@scenario("OppositeVehicleTakingPriority", timing=TIMING, **BASE)
def opposite_priority(p, rng):
    """At an unsignalised crossing where the ego has priority, a car from the right does not
    yield and crosses in front of it."""
    w = _world(p, rng, major=(1, 3))
    _ego_route(w, "straight")
    _release_crosser(w, "straight", 0, 2, 0.9 * p["speed_limit"], p["timing"], p["speed_limit"],
                     ignore_signals=True)
    return w


@scenario("OppositeVehicleRunningRedLight", timing=TIMING, **BASE)
def opposite_red(p, rng):
    """The ego crosses on green; a car from the right runs its red light across the ego's path."""
    w = _world(p, rng)
    _signals(w, green=25.0)
    _ego_route(w, "straight")
    _release_crosser(w, "straight", 0, 2, 0.9 * p["speed_limit"], p["timing"], p["speed_limit"],
                     ignore_signals=True)
    return w


@scenario("BlockedIntersection", turn=TURN, wait=Range(2.0, 6.0, default=4.0, unit="s",
                                                        doc="how long the blocker stays once the ego waits"),
          **BASE)
def blocked(p, rng):
    """A car stands in the ego's exit just past the junction; stop behind it, wait until it
    moves off, then follow."""
    w = _world(p, rng, major=(1, 3))
    _ego_route(w, p["turn"])
    j = _jn(w)
    ex = j.exits[EXIT_OF[p["turn"]]]
    blocker = w.add_car(ex, 4.0, 0.0, route=[ex], target_speed=0.0)
    waited = {"t": 0.0}

    def near_and_standing(world: World) -> bool:
        close = np.linalg.norm(world.ego.position - blocker.position) < 20.0
        if close and world.ego.speed < 0.5:
            waited["t"] += 1.0 / 20.0
        return waited["t"] >= p["wait"]

    def leave(world: World) -> None:
        blocker.target_speed = 0.8 * p["speed_limit"]

    w.add_trigger(near_and_standing, leave)
    w.scenario_zone = (40.0, 110.0)
    return w


WALK_RANGES = dict(timing=TIMING, walker_speed=Range(1.2, 2.0, default=1.5, unit="m/s"), **BASE)


@scenario("VehicleTurningRoute", turn=TURN_LR, timing=TIMING,
          bike_speed=Range(3.0, 5.0, default=4.0, unit="m/s"), **BASE)
def turning_bicycle(p, rng):
    """Turning at a crossing, the ego meets a cyclist crossing the road it turns into."""
    w = _world(p, rng)
    _signals(w, green=25.0)
    _ego_route(w, p["turn"])
    _crossing_walkers(w, p["turn"], "bicycle", 1, p["bike_speed"], p["timing"], 0.7 * p["speed_limit"])
    return w


@scenario("VehicleTurningRoutePedestrian", turn=TURN_LR, **WALK_RANGES)
def turning_pedestrian(p, rng):
    """Turning at a crossing, the ego meets a pedestrian crossing the road it turns into."""
    w = _world(p, rng)
    _signals(w, green=25.0)
    _ego_route(w, p["turn"])
    # Timed for a car that turns at the speed limit (at 0.7 of it a blind driver passed first).
    _crossing_walkers(w, p["turn"], "pedestrian", 1, p["walker_speed"], p["timing"],
                      p["speed_limit"])
    return w


@scenario("PedestrianCrossing", n_walkers=Range(1, 4, default=2), **WALK_RANGES)
def pedestrian_crossing(p, rng):
    """Going straight on green, the ego meets a group of pedestrians crossing just past the
    junction."""
    w = _world(p, rng)
    _signals(w, green=25.0)
    _ego_route(w, "straight")
    _crossing_walkers(w, "straight", "pedestrian", int(p["n_walkers"]), p["walker_speed"],
                      p["timing"], p["speed_limit"])
    return w


@scenario("CrossingBicycleFlow", n_bikes=Range(4, 8, default=6), bike_gap=Range(3.0, 6.0, default=4.0,
                                                                                  unit="s"), **BASE)
def bicycle_flow(p, rng):
    """Turning right on green across a bicycle path whose riders keep coming: find a gap."""
    w = _world(p, rng)
    _signals(w, green=30.0)
    _ego_route(w, "right")
    j = _jn(w)
    exit_lane = w.layout.lane(j.exits[0])
    start, end = exit_lane.position(6.0, 30.0), exit_lane.position(6.0, -12.0)
    d = (end - start) / np.linalg.norm(end - start)
    v = 4.0
    for k in range(int(p["n_bikes"])):
        # Riders spaced by bike_gap seconds along the path, all moving from the start.
        w.add_walker([start - d * (k * v * p["bike_gap"]), end], v, "bicycle")
    w.scenario_zone = (40.0, 110.0)
    return w


del Command
