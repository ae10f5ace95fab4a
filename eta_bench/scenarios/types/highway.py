"""Scenario types on highway and interurban roads: merging, cut-ins, exits, a left exit.

Route length, trigger position and turn position are drawn from the figures of Bench2Drive's
own routes of each type (spec section 4), as in junction.py.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from eta_bench.scenarios.registry import Range, scenario
from eta_bench.scenarios.types.common import SPEED_HIGHWAY, draw, each_tick, flow_ranges
from eta_bench.sim import roads
from eta_bench.sim.world import Command, Leg, World

W = roads.LANE_WIDTH


def _interval(p: dict) -> tuple[float, float]:
    return float(p["source_dist_min"]), float(p["source_dist_max"])


@scenario("MergerIntoSlowTraffic", **flow_ranges((9, 10), (14, 16), (33, 42)),
          speed_limit=SPEED_HIGHWAY)
def merger_slow(p, rng):
    """Bench2Drive: from an entry lane beside a two-lane road, merge into a slow pre-filled flow
    whose source is 26-29 m behind the trigger, 3-4 m to the side; the scenario ends at the
    flow's sink on the route (122-206 m in).

    Approximates: the entry lane runs parallel to the road behind a solid line for 20 m, then
    as a 60 m acceleration lane."""
    length = draw(rng, (138.0, 222.0))
    trig = draw(rng, (2.0, 6.0))
    s_sink = length - draw(rng, (14.0, 18.0))
    x_trig = draw(rng, (26.0, 29.0))  # the flow's source at x = 0
    x0 = x_trig - trig
    merge_at, accel = x0 + 20.0, 60.0
    x_sink = x0 + s_sink
    layout = roads.merge_road(x_sink, merge_at, merge_at - x0, n_main=2,
                              speed_limit=float(p["speed_limit"]), ramp_angle_deg=0.0,
                              accel_len=accel, name=p.get("town", "merge"))
    tails = [roads.continue_lane(layout, ("m1", "m2", i), "m3", length - s_sink + 10.0)
             for i in range(2)]
    w = World(layout, rng)
    right, acc = ("m1", "m2", 1), ("m1", "m2", 2)
    w.set_route([Leg(("r0", "m1", 0), 0.0, merge_at - x0), Leg(acc, 0.0, 30.0),
                 Leg(right, 45.0, x_sink - merge_at, Command.CHANGELANELEFT),
                 Leg(tails[1], 0.0, length - s_sink)], extra_lanes=[("r0", "m1", 0), acc])
    w.spawn_ego(speed=0.0)
    source = ("m0", "m1", 1)

    def start(world: World) -> None:
        bg = world.background
        bg.clear_junction()
        # The ego's entry: Bench2Drive clears it; here its background cars, unable to merge,
        # would stand at the acceleration lane's end across the flow's lane and stop the flow.
        bg.clear_ahead([("r0", "m1", 0), acc])
        bg.remove_entries([source])
        bg.set_sources(False)
        world.add_flow([source, right], speed=float(p["flow_speed"]),
                       source_dist_interval=_interval(p), prefill=True)

    w.when_progress(trig, start)
    w.scenario_zone = (trig, s_sink - 2.0)
    return w


SOURCE_PAST_EXIT = 80.0  # [m] InterurbanActorFlow's source lies at least this far past the exit


@scenario("InterurbanActorFlow", **flow_ranges((15, 16), (42, 53), (78, 98)),
          speed_limit=SPEED_HIGHWAY)
def interurban_flow(p, rng):
    """Bench2Drive: leave a two-way interurban road by a left turn across a continuous flow on
    the oncoming lane (no prefill), oncoming background traffic off.

    Approximates: one lane each way; the exit is a 35-degree arc of 30 m radius across the
    oncoming lane; the flow's source lies 84-135 m ahead of the trigger and at least 80 m past the
    exit (Bench2Drive's flow starts behind the ego: its cars are in view long before they reach
    the crossing; a source 40 m past the exit put cars 1.5-2 s from it after the ego had gone)."""
    length = draw(rng, (106.0, 159.0))
    trig = draw(rng, (4.0, 8.0))
    radius, angle = 30.0, 35.0
    lead = radius * np.radians(15.0)
    turn_at = draw(rng, (77.0, min(133.0, length - 20.0)))
    x0 = 40.0
    exit_at = x0 + turn_at - lead
    far = max(x0 + trig + draw(rng, (84.0, 135.0)), exit_at + SOURCE_PAST_EXIT)
    arc_len = radius * np.radians(angle)
    tail_len = length - (turn_at - lead) - arc_len
    layout = roads.left_exit_road(far, exit_at, float(p["speed_limit"]), exit_angle_deg=angle,
                                  exit_radius=radius, exit_length=tail_len + 10.0,
                                  name=p.get("town", "interurban"))
    # The arc crosses the oncoming lane 10-17 m past the exit's start, outside the layout's
    # 7 m box: the box (where the ego yields, and the traffic's junction rules apply) is made
    # to hold that crossing, from the approach's end to 1 m past the lane's far edge.
    jn0 = layout.junctions[0]
    x_far = float(np.sqrt(radius ** 2 - (radius - 1.5 * W) ** 2)) + 1.0
    half = 0.5 * (x_far + W)
    layout.junctions[0] = dataclasses.replace(
        jn0, center=np.array([exit_at - W + half, float(jn0.center[1])]), radius=half)
    w = World(layout, rng)
    j = layout.junctions[0]
    w.set_route([Leg(j.approaches[1], x0, exit_at),
                 Leg(j.connectors[(1, 2)], 0.0, arc_len, Command.LEFT),
                 Leg(j.exits[2], 0.0, tail_len)])
    w.spawn_ego(speed=0.0)

    def start(world: World) -> None:
        bg = world.background
        bg.clear_junction()
        bg.remove_entries([j.approaches[1], j.approaches[3]])
        bg.set_opposite(False)
        world.add_flow([j.approaches[3], j.exits[1]], speed=float(p["flow_speed"]),
                       source_dist_interval=_interval(p), prefill=False)

    w.when_progress(trig, start)
    w.scenario_zone = (trig, float(turn_at - lead + arc_len))
    return w


RAMP_ANGLE = 12.0  # [deg]
CUT_TIME = 0.3 + 2.0 + 3.0  # [s] in its lane, changing lane, in the ego's lane: then it leaves


@scenario("HighwayCutIn", speed_limit=SPEED_HIGHWAY)
def highway_cut_in(p, rng):
    """Bench2Drive: a car appears on the on-ramp 21-28 m ahead of the trigger, about 13 m to the
    right, paced to be 10 m past the ramp's end when the ego reaches it, then cuts into the
    ego's lane at 80 % of the ego's speed (2 s change, 3 s after) and leaves.

    Approximates: the car is a scripted body on a fixed path (its lane change 1.6 s x the speed
    limit long), its speed set every tick."""
    length = draw(rng, (106.0, 142.0))
    trig = draw(rng, (2.0, 10.0))
    ahead = draw(rng, (21.0, 28.0))
    ang = np.radians(RAMP_ANGLE)
    up_ramp = (13.0 - W) / np.sin(ang)  # [m] along the ramp, from its end
    x0 = 30.0
    merge_at = x0 + trig + ahead + up_ramp * np.cos(ang)
    ramp_len = up_ramp + 20.0
    main = x0 + length + 10.0
    layout = roads.merge_road(main, merge_at, ramp_len, n_main=2,
                              speed_limit=float(p["speed_limit"]), ramp_angle_deg=RAMP_ANGLE,
                              accel_len=min(70.0, main - merge_at - 5.0),
                              name=p.get("town", "merge"))
    w = World(layout, rng)
    ego_lane = ("m1", "m2", 1)
    w.set_route([Leg(("m0", "m1", 1), x0, merge_at), Leg(ego_lane, 0.0, length - (merge_at - x0))])
    w.spawn_ego(speed=0.0)
    ramp, acc, tgt = (w.layout.lane(i) for i in (("r0", "m1", 0), ("m1", "m2", 2), ego_lane))
    change = 1.6 * float(p["speed_limit"])  # [m] 2 s at 80 % of the limit
    pts = [ramp.position(ramp.length - up_ramp, 0), ramp.position(ramp.length, 0),
           acc.position(10.0, 0)]
    for u in np.linspace(0.0, 1.0, 12)[1:]:
        k = 0.5 - 0.5 * np.cos(np.pi * u)
        s = 10.0 + change * u
        pts.append((1 - k) * acc.position(s, 0) + k * tgt.position(s, 0))
    pts.append(tgt.position(min(10.0 + change + 3.0 * 0.8 * float(p["speed_limit"]), tgt.length),
                            0))
    path = np.array(pts)
    paced_to = up_ramp + 10.0  # [m] along the path: 10 m past the ramp's end
    merge_s = merge_at - x0  # [m] route progress of the ramp's end

    def start(world: World) -> None:
        bg = world.background
        bg.clear_junction()
        bg.remove_entries([("r0", "m1", 0)])
        bg.push_exits(170.0)
        car = world.add_walker(path, 0.0, "vehicle")
        cut = {"t": None}

        def pace(wd: World) -> bool:
            if car.done or (cut["t"] is not None and wd.time - cut["t"] > CUT_TIME):
                wd.walkers[:] = [x for x in wd.walkers if x is not car]
                return True
            v_ego = float(wd.ego.speed)
            ego_left = merge_s - wd.ego_progress
            if cut["t"] is None and car.s < paced_to and ego_left > 0.5:
                t = ego_left / max(v_ego, 0.5)
                car.cruise_speed = float(np.clip((paced_to - car.s) / t, 0.0, 40.0))
            elif cut["t"] is None:
                # The lane change, at 80 % of the ego's speed then; gone 5.3 s later.
                cut["t"] = wd.time
                car.cruise_speed = 0.8 * v_ego
            return False

        each_tick(world, pace)

    w.when_progress(trig, start)
    w.scenario_zone = (trig, min(merge_s + 40.0, w.route.length))
    return w


@scenario("HighwayExit", **flow_ranges((10, 15), (11, 20), (33, 46)), speed_limit=SPEED_HIGHWAY)
def highway_exit(p, rng):
    """Bench2Drive: take an exit on the right across a pre-filled flow in the lane between, its
    source 26-29 m behind the trigger, its sink 73-145 m ahead past the exit; background
    traffic leaves that lane.

    Approximates: a two-lane road, the ego in the left lane, the flow in the right one; the
    exit a 40 m deceleration lane and an arc of 60 m radius."""
    turn_at = draw(rng, (127.0, 148.0))
    length = draw(rng, (max(100.0, turn_at + 15.0), 166.0))
    trig = draw(rng, (0.0, 4.0))
    x0 = draw(rng, (26.0, 29.0)) - trig
    lead = 60.0 * np.radians(15.0)
    exit_at = x0 + turn_at - lead
    x_trig = x0 + trig
    far = x_trig + draw(rng, (max(73.0, exit_at - x_trig + 10.0), 145.0))
    layout = roads.exit_road(far, exit_at, 2, float(p["speed_limit"]), name=p.get("town", "exit"))
    w = World(layout, rng)
    lanes = [("e0", "e1", i) for i in range(2)]
    arc = layout.lane(("x0", "x1", 0))
    rest = length - (turn_at - lead)
    legs = [Leg(lanes[0], x0, x0 + 25.0), Leg(lanes[1], x0 + 40.0, exit_at - 45.0,
                                             Command.CHANGELANERIGHT),
            Leg(("e0", "x0", 0), 10.0, 40.0, Command.CHANGELANERIGHT),
            Leg(("x0", "x1", 0), 0.0, min(rest, arc.length), Command.RIGHT)]
    if rest > arc.length:
        legs.append(Leg(("x1", "x2", 0), 0.0, rest - arc.length))
    w.set_route(legs)
    w.spawn_ego(speed=0.0)

    def start(world: World) -> None:
        world.background.remove_lane(lanes[1])
        world.add_flow([lanes[1], ("e1", "e2", 1)], speed=float(p["flow_speed"]),
                       source_dist_interval=_interval(p), prefill=True)

    w.when_progress(trig, start)
    w.scenario_zone = (trig, float(turn_at - lead + 10.0))
    return w
