"""Scenario types at junctions: lights, stop signs, priorities, crossing actors.

The ego always approaches from arm 1 (the south arm, driving north). Arms: 0 east (to the
ego's right), 2 west (its left), 3 north (straight ahead, where oncoming traffic comes from).
Route length, trigger position and turn position of each type are drawn from the figures of
Bench2Drive's own routes of that type (FIGURES, spec section 0 "Route").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eta_bench.scenarios.registry import Range, ScenarioError, scenario
from eta_bench.scenarios.types.common import (SPEED_HIGHWAY, SPEED_URBAN, draw, each_tick,
                                              flow_ranges, turn_command)
from eta_bench.sim import actors as ac
from eta_bench.sim import roads
from eta_bench.sim.world import Leg, World

EGO_ARM = 1
EXIT_OF = {"left": 2, "right": 0, "straight": 3}
W = roads.LANE_WIDTH
HALF = 2 * W  # [m] half size of the junction box (roads.junction)
ARM_LEN = 75.0  # [m] arms no route or flow fixes the length of
BEHIND = 40.0  # [m] of the ego's approach behind the route start (background cars behind it)
SIDEWALK = W / 2 + roads.SHOULDER + 0.5  # [m] lateral of the sidewalk from a lane's centre
# Connector length [m] and the distance from its start to where the heading has turned by 15
# degrees (Bench2Drive's turn@ figure).
CONN_LEN = {"left": np.pi / 2 * (HALF + W / 2), "right": np.pi / 2 * (HALF - W / 2),
            "straight": 2 * HALF}
TURN_LEAD = {"left": np.radians(15) * (HALF + W / 2), "right": np.radians(15) * (HALF - W / 2),
             "straight": 0.0}
# [m] the least route distance to the connector: the ego's front 0.2 m behind the stop line
# (1 m before the junction), so that a light or sign at the start still applies to it.
MIN_CONN = 1.0 + ac.EgoVehicle.LENGTH / 2 + 0.2


@dataclass(frozen=True)
class Figures:
    """Bench2Drive's route figures of a type [m]: route length L, trigger position along the
    route, and turn@ (the route progress where the heading first departs 15 degrees from the
    start; for a straight route, where it enters the junction)."""

    length: tuple[float, float]
    trigger: tuple[float, float]
    turn: tuple[float, float]


FIGURES = {
    "SignalizedJunctionLeftTurn": Figures((68, 78), (2, 10), (20, 26)),
    "NonSignalizedJunctionLeftTurn": Figures((73, 79), (0, 6), (20, 24)),
    "SignalizedJunctionLeftTurnEnterFlow": Figures((73, 82), (4, 8), (22, 26)),
    "NonSignalizedJunctionLeftTurnEnterFlow": Figures((75, 83), (4, 8), (22, 24)),
    "SignalizedJunctionRightTurn": Figures((62, 74), (0, 10), (20, 24)),
    "NonSignalizedJunctionRightTurn": Figures((68, 78), (0, 6), (20, 24)),
    "EnterActorFlow": Figures((75, 86), (4, 6), (22, 24)),
    "CrossingBicycleFlow": Figures((76, 82), (6, 8), (24, 24)),
    "T_Junction": Figures((73, 155), (20, 26), (22, 126)),
    "VanillaNonSignalizedTurn": Figures((58, 62), (4, 4), (4, 4)),
    "VanillaNonSignalizedTurnEncounterStopsign": Figures((52, 60), (4, 4), (4, 4)),
    "VanillaSignalizedTurnEncounterGreenLight": Figures((49, 57), (4, 4), (4, 4)),
    "VanillaSignalizedTurnEncounterRedLight": Figures((51, 61), (4, 4), (4, 4)),
    "OppositeVehicleRunningRedLight": Figures((73, 88), (4, 10), (22, 24)),
    "OppositeVehicleTakingPriority": Figures((73, 77), (2, 8), (22, 24)),
    "BlockedIntersection": Figures((67, 82), (4, 10), (16, 24)),
    "VehicleTurningRoute": Figures((63, 75), (2, 8), (20, 24)),
    "VehicleTurningRoutePedestrian": Figures((70, 75), (4, 8), (20, 24)),
    "PedestrianCrossing": Figures((65, 86), (4, 8), (13, 22)),
    "InterurbanAdvancedActorFlow": Figures((113, 154), (6, 8), (21, 124)),
    # Straight through its junction (entered 20-45 m in: the flow's source then lies -21..55 m
    # ahead of the trigger, as in Bench2Drive).
    "MergerIntoSlowTrafficV2": Figures((124, 151), (0, 6), (20, 45)),
}


@dataclass(frozen=True)
class Plan:
    """Where things lie along the ego's route [m of route progress]."""

    turn: str
    trigger: float
    s_conn: float  # start of the junction connector
    length: float  # route length
    exit_need: float  # route metres past the junction

    @property
    def s_exit(self) -> float:
        return self.s_conn + CONN_LEN[self.turn]


def _plan(name: str, turn: str, rng) -> Plan:
    if turn not in EXIT_OF:
        raise ScenarioError(f"parameter 'turn' = {turn!r}: must be one of {sorted(EXIT_OF)}")
    f = FIGURES[name]
    turn_at = draw(rng, f.turn)
    s_conn = max(turn_at - TURN_LEAD[turn], MIN_CONN)
    trigger = draw(rng, f.trigger)
    lo = max(f.length[0], s_conn + CONN_LEN[turn] + 12.0)
    length = draw(rng, (lo, max(lo, f.length[1])))
    return Plan(turn, trigger, s_conn, length, length - s_conn - CONN_LEN[turn])


def _world(p: dict, rng, plan: Plan, arms=(0, 1, 2, 3), major=(), approach=None,
           sinks=None) -> World:
    """The junction, the ego's route through it and the ego at its start.
    approach: {arm: length} of approach lanes (a flow's source lies at the far end); sinks:
    {arm: metres} past the junction where flows on that exit leave the world (the exit lane
    ends there; the ego's route carries on along a continuation lane)."""
    ego_exit = EXIT_OF[plan.turn]
    if ego_exit not in arms:
        raise ScenarioError(f"parameter 'turn' = {plan.turn!r}: no such exit at this junction")
    app = {EGO_ARM: plan.s_conn + BEHIND, **(approach or {})}
    ex = dict(sinks or {})
    need = plan.exit_need + 2.0
    cont = None
    if ego_exit in ex and ex[ego_exit] < need:
        cont = need - ex[ego_exit]
    else:
        ex[ego_exit] = max(ex.get(ego_exit, 0.0), need + 3.0)
    layout = roads.junction(ARM_LEN, tuple(arms), float(p["speed_limit"]), tuple(major),
                            name=p.get("town", "junction"), approach_lengths=app,
                            exit_lengths=ex)
    j = layout.junctions[0]
    legs_exit = [Leg(j.exits[ego_exit], 0.0, min(plan.exit_need, ex[ego_exit]))]
    if cont is not None:
        tail = roads.continue_lane(layout, j.exits[ego_exit], f"t{ego_exit}", cont)
        legs_exit.append(Leg(tail, 0.0, plan.exit_need - ex[ego_exit]))
    w = World(layout, rng)
    a_len = layout.lane(j.approaches[EGO_ARM]).length
    conn = layout.lane(j.connectors[(EGO_ARM, ego_exit)])
    w.set_route([Leg(j.approaches[EGO_ARM], a_len - plan.s_conn, a_len),
                 Leg(j.connectors[(EGO_ARM, ego_exit)], 0.0, conn.length, turn_command(plan.turn)),
                 *legs_exit])
    w.spawn_ego(speed=0.0)
    return w


def _jn(w: World) -> roads.Junction:
    return w.layout.junctions[0]


def _lane_route(w: World, a: int, b: int) -> list:
    j = _jn(w)
    return [j.approaches[a], j.connectors[(a, b)], j.exits[b]]


def _flow(w: World, a: int, b: int, p: dict, prefill: bool) -> None:
    """Bench2Drive's ActorFlow from arm a to arm b at flow_speed, spaced by the source
    distance interval."""
    w.add_flow(_lane_route(w, a, b), speed=float(p["flow_speed"]),
               source_dist_interval=(float(p["source_dist_min"]), float(p["source_dist_max"])),
               prefill=prefill)


def _stop_line(w: World, arm: int) -> tuple:
    lane = _jn(w).approaches[arm]
    return lane, w.layout.lane(lane).length - 1.0


def _phased_lights(w: World, phases: list, start: str = "trigger") -> dict:
    """One light per arm, run by Bench2Drive's scenario phases: [(duration [s] or None,
    {arm: state, None: state of the other arms})]; a phase "cycle" hands over to the lights'
    own fixed cycle (ego road green 14 s first). Before the clock starts the first phase holds;
    the returned clock's "t0" is set by the builder (its trigger), or 0 with start="route"."""
    clock = {"t0": 0.0 if start == "route" else None}

    def state(arm: int, t: float):
        first = phases[0][1]
        if clock["t0"] is None:
            return first.get(arm, first.get(None))
        dt = t - clock["t0"]
        for dur, states in phases:
            if states == "cycle":
                return None
            if dur is None or dt < dur:
                return states.get(arm, states.get(None))
            dt -= dur
        return None

    green, yellow, all_red = 14.0, 3.0, 2.0
    cycle = 2 * (green + yellow + all_red)
    t_cycle = sum(d for d, s in phases if s != "cycle" and d is not None)
    for k in _jn(w).approaches:
        off = -t_cycle if k in (1, 3) else -(t_cycle + green + yellow + all_red)
        w.add_light([_stop_line(w, k)], green=green, yellow=yellow, red=cycle - green - yellow,
                    offset=off % cycle, state_override=lambda t, k=k: state(k, t))
    return clock


def _on_trigger(w: World, plan: Plan, action, clock: dict | None = None) -> None:
    """The route trigger: lights' clock starts, then the builder's action."""

    def fire(world: World) -> None:
        if clock is not None and clock["t0"] is None:
            clock["t0"] = world.time
        action(world)

    w.when_progress(plan.trigger, fire)


def _zone(w: World, plan: Plan, end: float | None = None) -> None:
    """The scenario runs from its trigger to `end`, by default the ego 10 m past the junction."""
    end = plan.s_exit + 10.0 if end is None else end
    w.scenario_zone = (float(plan.trigger), float(min(end, w.route.length)))


# --- parameter ranges ---------------------------------------------------------------------

BASE = dict(speed_limit=SPEED_URBAN)
TURN = Range(choices=("left", "right", "straight"), default="left", doc="the ego's manoeuvre")
TURN_LR = Range(choices=("left", "right"), default="left", doc="the ego's manoeuvre")


def _left_turn_messages(w: World, src: int, sink: int, sink_dist: float, stop: bool) -> None:
    bg, j = w.background, _jn(w)
    bg.clear_junction()
    bg.remove_entries([j.approaches[src]])
    bg.remove_exits([j.exits[sink]])
    bg.push_exits(sink_dist + 20.0)
    bg.set_opposite(False)
    if stop:
        bg.stop_entries()


# Bench2Drive's signalised flow scenarios: 5 s ego red / source green / the rest red, then the
# ego and the source green, the rest red, until the scenario ends.
def _flow_phases(src: int) -> list:
    return [(5.0, {EGO_ARM: "red", src: "green", None: "red"}),
            (None, {EGO_ARM: "green", src: "green", None: "red"})]


def _left_turn(name: str, p: dict, rng, flow_to: int, signalised: bool) -> World:
    """The ego turns left; an oncoming flow (no prefill) from arm 3 to `flow_to`, its source
    4 flow_speed m up its entry, its sink 2.5 flow_speed m past its exit."""
    v = float(p["flow_speed"])
    plan = _plan(name, "left", rng)
    w = _world(p, rng, plan, approach={3: 4.0 * v}, sinks={flow_to: 2.5 * v})
    clock = _phased_lights(w, _flow_phases(3)) if signalised else None

    def start(world: World) -> None:
        _left_turn_messages(world, 3, flow_to, 2.5 * v, stop=not signalised)
        _flow(world, 3, flow_to, p, prefill=False)

    _on_trigger(w, plan, start, clock)
    _zone(w, plan)
    return w


@scenario("SignalizedJunctionLeftTurn", **flow_ranges((9, 11), (15, 24), (25, 28)), **BASE)
def sig_left(p, rng):
    """Bench2Drive: an unprotected left turn on green across a continuous oncoming flow (source
    and ego green after 5 s of ego red).

    Approximates: the same lights and flow on a plain four-way crossing of two-lane roads."""
    return _left_turn("SignalizedJunctionLeftTurn", p, rng, 1, True)


@scenario("NonSignalizedJunctionLeftTurn", **flow_ranges((8, 11), (15, 24), (25, 30)), **BASE)
def nonsig_left(p, rng):
    """Bench2Drive: a left turn at an unsignalised crossing across a continuous oncoming flow
    that does not yield.

    Approximates: a plain four-way crossing without priority signs."""
    return _left_turn("NonSignalizedJunctionLeftTurn", p, rng, 1, False)


@scenario("SignalizedJunctionLeftTurnEnterFlow", **flow_ranges((8, 10), (16, 24), (25, 30)),
          **BASE)
def sig_left_enter(p, rng):
    """Bench2Drive: a left turn on green into the road that an oncoming flow turning right
    fills: yield to it and merge into it.

    Approximates: a plain four-way crossing; the flow leaves 2.5 flow_speed m into the exit."""
    return _left_turn("SignalizedJunctionLeftTurnEnterFlow", p, rng, 2, True)


@scenario("NonSignalizedJunctionLeftTurnEnterFlow", **flow_ranges((8, 10), (15, 19), (26, 30)),
          **BASE)
def nonsig_left_enter(p, rng):
    """Bench2Drive: a left turn at an unsignalised crossing into the road that an oncoming flow
    turning right fills: merge into it.

    Approximates: a plain four-way crossing without priority signs; the flow leaves
    2.5 flow_speed m into the exit."""
    return _left_turn("NonSignalizedJunctionLeftTurnEnterFlow", p, rng, 2, False)


def _right_turn(name: str, p: dict, rng, signalised: bool) -> World:
    """The ego turns right into a pre-filled flow from the left entry going straight, its source
    5 flow_speed m up its entry, its sink 3 flow_speed m past its exit."""
    v = float(p["flow_speed"])
    plan = _plan(name, "right", rng)
    w = _world(p, rng, plan, approach={2: 5.0 * v}, sinks={0: 3.0 * v})
    clock = _phased_lights(w, _flow_phases(2)) if signalised else None

    def start(world: World) -> None:
        bg, j = world.background, _jn(world)
        bg.clear_junction()
        bg.remove_entries([j.approaches[2]])
        bg.remove_exits([j.exits[0]])
        bg.push_exits(3.0 * v + 20.0)
        if not signalised:
            bg.stop_entries()
        _flow(world, 2, 0, p, prefill=True)

    _on_trigger(w, plan, start, clock)
    _zone(w, plan)
    return w


@scenario("SignalizedJunctionRightTurn", **flow_ranges((10, 14), (19, 24), (26, 38)), **BASE)
def sig_right(p, rng):
    """Bench2Drive: a right turn on green into a continuous flow from the left that has green
    with the ego (5 s ego red first): merge into it.

    Approximates: a plain four-way crossing; the flow leaves 3 flow_speed m into the exit."""
    return _right_turn("SignalizedJunctionRightTurn", p, rng, True)


@scenario("NonSignalizedJunctionRightTurn", **flow_ranges((8, 14), (16, 22), (25, 30)), **BASE)
def nonsig_right(p, rng):
    """Bench2Drive: a right turn at an unsignalised crossing into a continuous flow from the
    left: merge into it.

    Approximates: a plain four-way crossing without priority signs."""
    return _right_turn("NonSignalizedJunctionRightTurn", p, rng, False)


@scenario("EnterActorFlow", **flow_ranges((12, 19), (17, 30), (30, 39)), **BASE)
def enter_flow(p, rng):
    """Bench2Drive: join a dense pre-filled flow whose lanes the route enters; the scenario ends
    at the flow's sink on the route (54-68 m in).

    Approximates: a right turn from a minor road into the near lane of a major road carrying
    the flow from the left; the sink on the route at 54-68 m."""
    plan = _plan("EnterActorFlow", "right", rng)
    s_sink = min(draw(rng, (54.0, 68.0)), plan.length - 2.0)
    sink = max(s_sink - plan.s_exit, 5.0)
    w = _world(p, rng, plan, arms=(0, 1, 2, 3), major=(0, 2), sinks={0: sink})

    def start(world: World) -> None:
        bg, j = world.background, _jn(world)
        bg.clear_junction()
        bg.remove_entries([j.approaches[2]])
        bg.push_exits(sink + 20.0)
        bg.set_sources(False)
        _flow(world, 2, 0, p, prefill=True)

    _on_trigger(w, plan, start)
    _zone(w, plan, plan.s_exit + sink)
    return w


def _walker_flow(w: World, path: np.ndarray, speed: float, interval: tuple, kind: str,
                 prefill: bool) -> None:
    """Walkers (bicycles) along `path`, a new one at its start whenever the last is U(interval)
    m along; pre-filled along the path at the same spacing. Those at its end leave."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    rng = w.rng

    def from_s(s: float) -> np.ndarray:
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
        f = (s - cum[i]) / max(seg[i], 1e-9)
        return np.vstack([path[i] + f * (path[i + 1] - path[i]), path[i + 1:]])

    state = {"last": None, "gap": draw(rng, interval)}
    if prefill:
        s = cum[-1] - draw(rng, interval)
        while s > 0.0:
            state["last"] = w.add_walker(from_s(s), speed, kind)
            s -= draw(rng, interval)

    def tick(world: World) -> bool:
        world.walkers[:] = [b for b in world.walkers if not (b.done and b.kind == kind)]
        last = state["last"]
        if last is None or np.linalg.norm(last.position - path[0]) > state["gap"]:
            state["last"] = world.add_walker(path.copy(), speed, kind)
            state["gap"] = draw(rng, interval)
        return False

    each_tick(w, tick)


@scenario("CrossingBicycleFlow", **flow_ranges((8, 12), (5, 15), (25, 30)), **BASE)
def bicycle_flow(p, rng):
    """Bench2Drive: a left turn on green across a continuous flow of oncoming bicycles on their
    bike lane, which ignore the lights (5 s all red, then the ego green).

    Approximates: the bicycles ride the oncoming road's shoulder, from 49-62 m ahead of the
    trigger through the junction to 40 m past it."""
    plan = _plan("CrossingBicycleFlow", "left", rng)
    w = _world(p, rng, plan)
    j = _jn(w)
    clock = _phased_lights(w, [(5.0, {None: "red"}), (None, {EGO_ARM: "green", None: "red"})])
    # Forward distance from the trigger to a point x m up arm 3's approach.
    ahead = draw(rng, (49.0, 62.0))
    y_trig = float(w.route.point_at(plan.trigger)[1])
    x = ahead - y_trig - HALF
    src, dst = w.layout.lane(j.approaches[3]), w.layout.lane(j.exits[1])
    lat = W / 2 + 1.0
    path = np.array([src.position(src.length - x, lat), src.position(src.length, lat),
                     dst.position(0.0, lat), dst.position(40.0, lat)])
    interval = (float(p["source_dist_min"]), float(p["source_dist_max"]))

    def start(world: World) -> None:
        world.background.clear_junction()
        world.background.stop_entries()
        _walker_flow(world, path, float(p["flow_speed"]), interval, "bicycle", prefill=True)

    _on_trigger(w, plan, start, clock)
    _zone(w, plan)
    return w


@scenario("T_Junction", **BASE)
def t_junction(p, rng):
    """Bench2Drive: a route through a T junction with background traffic only (no scenario
    actors); its ScenarioTimeout runs from the trigger to the route's end.

    Approximates: a left turn out of the stem of a plain T junction of two-lane roads."""
    plan = _plan("T_Junction", "left", rng)
    w = _world(p, rng, plan, arms=(0, 1, 2), major=(0, 2))
    _zone(w, plan, plan.length)
    return w


# --- the Vanilla types: the route starts at the junction (turn@ 4 m) ----------------------

def _vanilla(name: str, p: dict, rng, major=()) -> tuple[World, Plan]:
    plan = _plan(name, p["turn"], rng)
    w = _world(p, rng, plan, major=major)
    _zone(w, plan)
    return w, plan


@scenario("VanillaNonSignalizedTurn",
          turn=Range(choices=("left", "right"), default="right", doc="the ego's manoeuvre"),
          **BASE)
def vanilla_nonsig(p, rng):
    """Bench2Drive: a plain turn at an unsignalised junction, starting at it; no scenario
    actors, only background traffic.

    Approximates: a plain four-way crossing, the ego on the minor road."""
    return _vanilla("VanillaNonSignalizedTurn", p, rng, major=(0, 2))[0]


@scenario("VanillaSignalizedTurnEncounterGreenLight", turn=TURN_LR, **BASE)
def vanilla_green(p, rng):
    """Bench2Drive: a turn at a signalised junction, starting at it: the ego's light green 5 s
    (the others red), then all red 5 s, then the normal cycle.

    Approximates: a plain four-way crossing; the phases run from the route start (the trigger
    lies 4 m in, past the stop line); the route starts with the ego's front 0.2 m behind the
    stop line (turn@ 4-6 m)."""
    w, plan = _vanilla("VanillaSignalizedTurnEncounterGreenLight", p, rng)
    _phased_lights(w, [(5.0, {EGO_ARM: "green", None: "red"}), (5.0, {None: "red"}),
                       (None, "cycle")], start="route")
    return w


@scenario("VanillaSignalizedTurnEncounterRedLight", turn=TURN_LR, **BASE)
def vanilla_red(p, rng):
    """Bench2Drive: a turn at a signalised junction, starting at its red light: all red 5 s,
    then the ego's light green (the others red).

    Approximates: a plain four-way crossing; the phases run from the route start (the trigger
    lies 4 m in, past the stop line); the route starts with the ego's front 0.2 m behind the
    stop line (turn@ 4-6 m)."""
    w, plan = _vanilla("VanillaSignalizedTurnEncounterRedLight", p, rng)
    _phased_lights(w, [(5.0, {None: "red"}), (None, {EGO_ARM: "green", None: "red"})],
                   start="route")
    return w


@scenario("VanillaNonSignalizedTurnEncounterStopsign", turn=TURN, **BASE)
def vanilla_stop(p, rng):
    """Bench2Drive: a turn at a stop sign, starting at it: stop, then go; no scenario actors.

    Approximates: a plain four-way crossing, the stop sign on the ego's approach; the route
    starts with the ego's front 0.2 m behind the stop line (turn@ 4-6 m)."""
    w, plan = _vanilla("VanillaNonSignalizedTurnEncounterStopsign", p, rng, major=(0, 2))
    w.add_stop_sign(*_stop_line(w, EGO_ARM))
    return w


# --- sudden hazards at junctions ------------------------------------------------------------

DIRECTION = {"right": 0, "left": 2, "opposite": 3}
EV_SPEED = 60.0 / 3.6  # [m/s]


def _entry_line_crossing(w: World, arm: int) -> np.ndarray:
    """Where the ego's entry heading line meets that of `arm` (the junction centre for the
    opposite arm, where the lines are parallel)."""
    j = _jn(w)
    a = w.layout.lane(j.approaches[EGO_ARM]).position(0, 0)
    b = w.layout.lane(j.approaches[arm]).position(0, 0)
    if arm == 3:
        return np.asarray(j.center, dtype=float)
    # Ego entry runs along y (x fixed), the side entries along x (y fixed).
    return np.array([a[0], b[1]])


def _opposite_vehicle(name: str, p: dict, rng, signalised: bool) -> World:
    arm = DIRECTION[p["direction"]]
    out = {0: 2, 2: 0, 3: 1}[arm]
    plan = _plan(name, p["turn"], rng)
    # The emergency vehicle leaves 10 m past its exit (when it shares the ego's exit, the ego's
    # route goes on along a continuation lane).
    w = _world(p, rng, plan, sinks={out: 10.0})
    j = _jn(w)
    clock = None
    if signalised:
        clock = _phased_lights(w, [(None, {EGO_ARM: "green", None: "red"})])
    conflict = _entry_line_crossing(w, arm)
    ev_route = _lane_route(w, arm, out)

    def start(world: World) -> None:
        bg = world.background
        bg.clear_junction()
        bg.remove_entries([j.approaches[arm]])
        bg.remove_exits([j.exits[out]])
        if not signalised:
            bg.stop_entries()
        app = world.layout.lane(j.approaches[arm])
        ev = world.add_car(j.approaches[arm], app.length - 30.0, 0.0, route=ev_route,
                           target_speed=0.0, cls=ac.EmergencyVehicle)
        ev.ignore_signals = True
        ev.hand_brake = True  # held still until it goes (IDM towards 0 m/s creeps)
        world.emergency.remove(ev)  # not the YieldToEmergencyVehicle check
        route_roads = {tuple(li)[:2] for li in ev_route}

        def go(_: World) -> None:
            ev.hand_brake = False
            ev.speed = ev.target_speed = EV_SPEED

        def left_route(w2: World) -> bool:
            return ev in w2.road.vehicles and (ev.lane_index is None
                                               or tuple(ev.lane_index)[:2] not in route_roads)

        def remove(w2: World) -> None:
            if ev in w2.road.vehicles:
                w2.road.vehicles.remove(ev)

        world.when_arrival(conflict, 2.2, 12.0, go)
        # Removed 10 m past its exit, where its route ends (highway-env drops a route's last
        # lane from the car's plan before the car reaches its end, so the world's end-of-route
        # test does not catch it, and it drove on into the ego's route).
        world.add_trigger(left_route, remove)

    _on_trigger(w, plan, start, clock)
    _zone(w, plan)
    return w


@scenario("OppositeVehicleTakingPriority", turn=TURN,
          direction=Range(choices=("right", "left", "opposite"), default="right",
                          doc="entry the emergency vehicle comes from"), **BASE)
def opposite_priority(p, rng):
    """Bench2Drive: at an unsignalised junction an emergency vehicle from another entry, held
    30 m up it, drives through at 60 km/h when the ego is 2.2 s (or 12 m) from the conflict.

    Approximates: a plain four-way crossing; the vehicle is a car of the emergency kind on
    highway-env's IDM at 60 km/h that ignores the signals."""
    return _opposite_vehicle("OppositeVehicleTakingPriority", p, rng, False)


@scenario("OppositeVehicleRunningRedLight", turn=TURN,
          direction=Range(choices=("right", "left", "opposite"), default="right",
                          doc="entry the emergency vehicle comes from"), **BASE)
def opposite_red(p, rng):
    """Bench2Drive: the ego's light frozen green, every other red; an emergency vehicle runs its
    red at 60 km/h when the ego is 2.2 s (or 12 m) from the conflict.

    Approximates: a plain four-way crossing; the vehicle is a car of the emergency kind on
    highway-env's IDM at 60 km/h that ignores the signals."""
    return _opposite_vehicle("OppositeVehicleRunningRedLight", p, rng, True)


@scenario("BlockedIntersection", turn=TURN, **BASE)
def blocked(p, rng):
    """Bench2Drive: a car stands with its hand brake 5 m past the route's junction exit from the
    trigger on; 10 s after the ego comes within 13 m of it, it is removed.

    Approximates: the car is a static prop of the parked kind; the crossing is a plain one."""
    plan = _plan("BlockedIntersection", p["turn"], rng)
    w = _world(p, rng, plan, major=(1, 3))
    ex = _jn(w).exits[EXIT_OF[p["turn"]]]

    def start(world: World) -> None:
        world.background.clear_junction()
        world.background.stop_entries()
        blocker = world.add_prop_on_lane("parked", ex, 5.0)

        def remove(world2: World) -> None:
            if blocker in world2.road.objects:
                world2.road.objects.remove(blocker)

        world.when_arrival(blocker.position, 0.0, 13.0, lambda w2: w2.after(10.0, remove))

    _on_trigger(w, plan, start)
    _zone(w, plan)
    return w


def _crosser(w: World, lane_idx, s: float, lat0: float, lat1: float, speed: float, kind: str,
             trigger_point, tta: float, distance: float) -> ac.Walker:
    """A walker on a sidewalk at (s, lat0) of a lane, facing the road, released by a
    time-to-arrival trigger to walk to lat1."""
    lane = w.layout.lane(lane_idx)
    walker = w.add_walker([lane.position(s, lat0), lane.position(s, lat1)], speed, kind,
                          trigger=1e9)

    def go(_: World) -> None:
        walker.active = True

    w.when_arrival(trigger_point, tta, distance, go)
    return walker


@scenario("VehicleTurningRoute", turn=TURN_LR, **BASE)
def turning_bicycle(p, rng):
    """Bench2Drive: turning at a junction, a bicycle waiting on the right sidewalk 11 m past the
    exit crosses at 1.8 m/s when the ego is 1.8 s (or 6 m) from its crossing.

    Approximates: a plain signalised crossing with the ego's road green; the sidewalk is the
    shoulder's outer edge."""
    plan = _plan("VehicleTurningRoute", p["turn"], rng)
    w = _world(p, rng, plan)
    _phased_lights(w, [(None, {EGO_ARM: "green", 3: "green", None: "red"})], start="route")
    ex = _jn(w).exits[EXIT_OF[p["turn"]]]
    point = w.layout.lane(ex).position(11.0, 0.0)
    _crosser(w, ex, 11.0, SIDEWALK, -SIDEWALK, 1.8, "bicycle", point, 1.8, 6.0)
    _zone(w, plan, plan.s_exit + 11.0 + 40.0)
    return w


@scenario("VehicleTurningRoutePedestrian", turn=TURN_LR, **BASE)
def turning_pedestrian(p, rng):
    """Bench2Drive: turning at a junction, a pedestrian crosses the exit road 0.5 m past the
    junction at 1.8 m/s, sidewalk to sidewalk (from the near one after a left turn, the far one
    after a right), when the ego is 2.2 s (or 6 m) away.

    Approximates: a plain signalised crossing with the ego's road green; the sidewalks are the
    shoulders' outer edges."""
    plan = _plan("VehicleTurningRoutePedestrian", p["turn"], rng)
    w = _world(p, rng, plan)
    _phased_lights(w, [(None, {EGO_ARM: "green", 3: "green", None: "red"})], start="route")
    ex = _jn(w).exits[EXIT_OF[p["turn"]]]
    near, far = SIDEWALK, -(SIDEWALK + W)
    lat0, lat1 = (near, far) if p["turn"] == "left" else (far, near)
    point = w.layout.lane(ex).position(0.5, 0.0)
    _crosser(w, ex, 0.5, lat0, lat1, 1.8, "pedestrian", point, 2.2, 6.0)
    _zone(w, plan, plan.s_exit + 40.0)
    return w


@scenario("PedestrianCrossing",
          turn=Range(choices=("right", "straight"), default="right", doc="the ego's manoeuvre"),
          **BASE)
def pedestrian_crossing(p, rng):
    """Bench2Drive: three pedestrians on the right sidewalk at the last point before the
    junction cross the road (each after 0-1.5 s, at 1.3-2 m/s) when the ego is 3.5 s (or 12 m)
    from that point.

    Approximates: a plain unsignalised crossing with the ego on the major road; the sidewalk is
    the shoulder's outer edge."""
    plan = _plan("PedestrianCrossing", p["turn"], rng)
    w = _world(p, rng, plan, major=(1, 3))
    app_idx = _jn(w).approaches[EGO_ARM]
    app = w.layout.lane(app_idx)
    point = app.position(app.length, 0.0)
    walkers = []
    for fwd, out in ((0.4, 1.5), (1.0, 2.5), (1.6, 0.5)):
        lat0 = W / 2 + roads.SHOULDER + out
        dist = float(np.hypot(fwd, lat0))
        walker = w.add_walker([app.position(app.length + fwd, lat0),
                               app.position(app.length + fwd, lat0 - 2.3 * dist)],
                              draw(rng, (1.3, 2.0)), "pedestrian", trigger=1e9)
        walkers.append((walker, draw(rng, (0.0, 1.5))))

    def go(world: World) -> None:
        world.background.clear_junction()
        for walker, idle in walkers:
            world.after(idle, lambda _, wk=walker: setattr(wk, "active", True))

    w.when_arrival(point, 3.5, 12.0, go)
    _zone(w, plan, plan.s_exit + 10.0)
    return w


# --- interurban: turn in across one flow and merge into the other ---------------------------

@scenario("InterurbanAdvancedActorFlow", towns=("highway",),
          **flow_ranges((16, 18), (36, 42), (84, 94)), speed_limit=SPEED_HIGHWAY)
def interurban_advanced(p, rng):
    """Bench2Drive: turn left onto an interurban road: cross flow 1 (the near lane) and merge
    into flow 2 (the far lane, from the lane left of flow 1's sink to the lane left of its
    source); its end is never reached, so its ScenarioTimeout runs to the route's end.

    Approximates: a left turn out of the stem of a T junction of two-lane roads at interurban
    speed limits; no prefill, as in Bench2Drive."""
    plan = _plan("InterurbanAdvancedActorFlow", "left", rng)
    w = _world(p, rng, plan, arms=(0, 1, 2), major=(0, 2))
    j = _jn(w)

    def start(world: World) -> None:
        bg = world.background
        bg.clear_junction()
        bg.remove_entries([j.approaches[k] for k in (0, 2)])
        bg.remove_exits([j.exits[k] for k in (0, 1)])
        bg.push_exits(plan.exit_need + 20.0)
        bg.set_sources(False)
        bg.set_opposite(False)
        _flow(world, 2, 0, p, prefill=False)
        _flow(world, 0, 2, p, prefill=False)

    _on_trigger(w, plan, start)
    _zone(w, plan, plan.length)
    return w


@scenario("MergerIntoSlowTrafficV2", towns=("highway",),
          **flow_ranges((10, 10), (11, 14), (30, 34)), speed_limit=SPEED_HIGHWAY)
def merger_slow_v2(p, rng):
    """Bench2Drive: going straight through a junction, end up in a slow pre-filled flow that
    enters the ego's road from a side road 34-63 m to the side; the scenario ends at the flow's
    sink, 6-8 m before the route's end.

    Approximates: a plain four-way crossing; the flow turns right into the ego's exit from the
    right arm."""
    plan = _plan("MergerIntoSlowTrafficV2", "straight", rng)
    lateral = draw(rng, (34.0, 63.0))
    sink = plan.exit_need - draw(rng, (6.0, 8.0))
    # The source at the far end of arm 0's approach, `lateral` m to the right of the ego lane.
    w = _world(p, rng, plan, approach={0: lateral - HALF + W / 2}, sinks={3: sink})
    j = _jn(w)

    def start(world: World) -> None:
        bg = world.background
        bg.clear_junction()
        bg.remove_entries([j.approaches[0]])
        bg.remove_exits([j.exits[3]])
        bg.set_sources(False)
        _flow(world, 0, 3, p, prefill=True)
        world.when_progress(plan.s_exit, lambda w2: w2.background.push_exits(sink + 20.0))

    _on_trigger(w, plan, start)
    _zone(w, plan, plan.s_exit + sink - 2.0)
    return w
