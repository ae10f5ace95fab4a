"""Scenario types on highway and interurban roads: merging from ramps, cut-ins, exits."""
from __future__ import annotations

import numpy as np

from eta_bench.scenarios.registry import Range, scenario
from eta_bench.scenarios.types.common import SPEED_HIGHWAY, fill_lane
from eta_bench.sim import roads
from eta_bench.sim.world import Command, Leg, World

RAMP = ("r0", "m1", 0)
MAIN_LEN = 300.0  # [m]
MERGE_AT = 130.0  # [m] x of the merge point
RAMP_LEN = 90.0  # [m]

FLOW_SPEED = Range(0.3, 0.9, default=0.7, doc="main-road traffic speed as a share of the limit")
FLOW_GAP = Range(2.0, 5.0, default=3.0, unit="s", doc="headway of main-road traffic")


def _merge_world(p: dict, rng, n_main: int) -> World:
    layout = roads.merge_road(MAIN_LEN, MERGE_AT, RAMP_LEN, n_main=n_main,
                              speed_limit=float(p["speed_limit"]), name=p.get("town", "merge"))
    return World(layout, rng)


def _main_traffic(w: World, lanes, speed: float, headway: float, rng) -> None:
    """Traffic on the main lanes around the merge point, fed by flows at the road's start.
    Only the right lane, the one merged into, gets the full density: every car costs time."""
    n = len(lanes)
    for lane0 in lanes:
        hw = headway if lane0[2] == n - 1 else 2.0 * headway
        route = [lane0, ("m1", "m2", lane0[2])]
        fill_lane(w, lane0, MERGE_AT - 100.0, MERGE_AT - 5.0, speed, hw, rng, route=route)
        fill_lane(w, route[1], 0.0, 110.0, speed, hw, rng, route=[route[1]])
        w.add_flow(route, speed=speed, gap=hw, t0=0.5)


def _ramp_merge(p: dict, rng, n_main: int, to_lane: int | None = None) -> World:
    """The ego drives up the ramp into the acceleration lane and merges into lane n_main - 1
    (and then on to `to_lane` when given), through the main road's traffic."""
    w = _merge_world(p, rng, n_main)
    acc = ("m1", "m2", n_main)
    right = ("m1", "m2", n_main - 1)
    legs = [Leg(RAMP, 5.0, RAMP_LEN), Leg(acc, 0.0, 35.0),
            Leg(right, 55.0, 120.0 if to_lane is not None else MAIN_LEN - MERGE_AT - 10.0,
                Command.CHANGELANELEFT)]
    if to_lane is not None:
        legs.append(Leg(("m1", "m2", to_lane), 140.0, MAIN_LEN - MERGE_AT - 10.0,
                        Command.CHANGELANELEFT))
    w.set_route(legs, extra_lanes=[RAMP, acc])
    w.spawn_ego(speed=0.5 * p["speed_limit"])
    speed = float(p["flow_speed"]) * p["speed_limit"]
    _main_traffic(w, [("m0", "m1", i) for i in range(n_main)], speed, p["flow_gap"], rng)
    w.scenario_zone = (RAMP_LEN - 20.0, RAMP_LEN + 120.0)
    w.scenario_timeout = 90.0
    return w


MERGE_RANGES = dict(speed_limit=SPEED_HIGHWAY, flow_speed=FLOW_SPEED, flow_gap=FLOW_GAP)


@scenario("MergerIntoSlowTraffic", speed_limit=SPEED_HIGHWAY,
          flow_speed=Range(0.2, 0.45, default=0.3, doc="jam speed as a share of the limit"),
          flow_gap=FLOW_GAP)
def merger_slow(p, rng):
    """Merge from an on-ramp into slow, dense traffic on a two-lane highway."""
    return _ramp_merge(p, rng, n_main=2)


@scenario("MergerIntoSlowTrafficV2", speed_limit=SPEED_HIGHWAY,
          flow_speed=Range(0.2, 0.45, default=0.3, doc="jam speed as a share of the limit"),
          flow_gap=FLOW_GAP)
def merger_slow_v2(p, rng):
    """Merge from an on-ramp into a slow single-lane queue (a narrowing interurban road)."""
    return _ramp_merge(p, rng, n_main=1)


@scenario("InterurbanActorFlow", **MERGE_RANGES)
def interurban_flow(p, rng):
    """Join a one-lane interurban road from a slip road, into a continuous flow of vehicles."""
    return _ramp_merge(p, rng, n_main=1)


@scenario("InterurbanAdvancedActorFlow", **MERGE_RANGES)
def interurban_advanced(p, rng):
    """Join a two-lane road from a slip road and cross to its left lane through both flows."""
    return _ramp_merge(p, rng, n_main=2, to_lane=0)


@scenario("HighwayCutIn", speed_limit=SPEED_HIGHWAY,
          cut_gap=Range(6.0, 14.0, default=9.0, unit="m", doc="how far ahead of the ego it cuts in"))
def highway_cut_in(p, rng):
    """A car from the on-ramp forces its way into the ego's lane just ahead of it."""
    w = _merge_world(p, rng, 2)
    right = ("m0", "m1", 1)
    # The ego starts as far before the merge point as the cutter, on the ramp at the same
    # speed, plus the gap: the cutter reaches the acceleration lane just ahead of the ego.
    x0 = MERGE_AT - RAMP_LEN - float(p["cut_gap"])
    w.set_route([Leg(right, x0, MERGE_AT), Leg(("m1", "m2", 1), 0.0, MAIN_LEN - MERGE_AT - 10.0)])
    v = 0.9 * p["speed_limit"]
    w.spawn_ego(speed=v)
    fill_lane(w, ("m0", "m1", 0), 0.0, MERGE_AT, v, 2.5, rng, route=[("m0", "m1", 0), ("m1", "m2", 0)])
    # A scripted car: up the ramp at the ego's speed, a few metres along the acceleration
    # lane, a swift cosine move into the ego's lane, then braking to 60 % of the limit.
    ramp, acc = w.layout.lane(RAMP), w.layout.lane(("m1", "m2", 2))
    tgt = w.layout.lane(("m1", "m2", 1))
    pts = [ramp.position(0, 0), ramp.position(ramp.length, 0), acc.position(8.0, 0)]
    for u in np.linspace(0.0, 1.0, 10)[1:]:
        k = 0.5 - 0.5 * np.cos(np.pi * u)
        pts.append((1 - k) * acc.position(8.0 + 22.0 * u, 0) + k * tgt.position(8.0 + 22.0 * u, 0))
    pts.append(tgt.position(tgt.length, 0))
    cut_end = ramp.length + 30.0
    w.add_walker(np.array(pts), v, "vehicle", accel=4.0,
                 profile=((0.0, v), (cut_end, v), (cut_end + 1.0, 0.6 * p["speed_limit"])))
    w.walkers[-1].speed = v
    w.scenario_zone = (MERGE_AT - 40.0, MERGE_AT + 40.0)
    return w


@scenario("HighwayExit", speed_limit=SPEED_HIGHWAY, flow_gap=Range(1.5, 3.0, default=2.0, unit="s"),
          flow_speed=Range(0.6, 0.9, default=0.75))
def highway_exit(p, rng):
    """Cross from the left lane of a three-lane highway to the exit lane through the traffic of
    the other two lanes, in time for the exit."""
    length, exit_at = 340.0, 240.0
    layout = roads.exit_road(length, exit_at, 3, float(p["speed_limit"]), name=p.get("town", "exit"))
    w = World(layout, rng)
    lanes = [("e0", "e1", i) for i in range(3)]
    w.set_route([Leg(lanes[0], 10.0, 60.0), Leg(lanes[1], 85.0, 120.0, Command.CHANGELANERIGHT),
                 Leg(lanes[2], 145.0, exit_at - 60.0, Command.CHANGELANERIGHT),
                 Leg(("e0", "x0", 0), 25.0, 40.0, Command.CHANGELANERIGHT),
                 Leg(("x0", "x1", 0), 0.0, layout.lane(("x0", "x1", 0)).length, Command.RIGHT),
                 Leg(("x1", "x2", 0), 0.0, 40.0)])
    v = float(p["flow_speed"]) * p["speed_limit"]
    w.spawn_ego(speed=v)
    for i in (1, 2):
        route = [lanes[i], ("e1", "e2", i)]
        fill_lane(w, lanes[i], 0.0, exit_at - 10.0, v, p["flow_gap"], rng, route=route)
        w.add_flow(route, speed=v, gap=p["flow_gap"], t0=0.5)
    w.scenario_zone = (30.0, 260.0)
    w.scenario_timeout = 90.0
    return w

