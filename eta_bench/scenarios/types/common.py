"""Shared pieces of scenario builders: roads, ego placement, traffic streams."""
from __future__ import annotations

import numpy as np

from eta_bench.scenarios.registry import Range
from eta_bench.sim import roads
from eta_bench.sim.world import Command, Leg, World

W = roads.LANE_WIDTH

# Parameter ranges shared by many types.
SPEED_URBAN = Range(8.0, 13.9, default=11.0, unit="m/s", doc="speed limit")
SPEED_HIGHWAY = Range(16.0, 25.0, default=20.0, unit="m/s", doc="speed limit")
TRAFFIC_GAP = Range(2.0, 8.0, default=4.0, unit="s", doc="mean headway of background traffic")


def straight_world(p: dict, rng, n_fwd: int, n_back: int = 0, length: float = 200.0,
                   parking: bool = False) -> World:
    layout = roads.straight_road(length, n_fwd, n_back, float(p.get("speed_limit", 11.0)),
                                 parking=parking, name=p.get("town", "straight"))
    return World(layout, rng)


def drive_lane(w: World, lane, s0: float, s1: float, speed: float = 0.0) -> None:
    """The route follows one lane from s0 to s1; the ego starts at s0."""
    w.set_route([Leg(lane, s0, s1)])
    w.spawn_ego(speed=speed)


def fill_lane(w: World, lane, s_from: float, s_to: float, speed: float, headway: float,
              rng, route=None, lane_change: bool = False, cls=None) -> list:
    """Place traffic along a lane between s_from and s_to, spaced by speed x headway."""
    from eta_bench.sim import actors as ac

    cars = []
    spacing = max(10.0, speed * headway)
    s = s_from + float(rng.uniform(0, spacing * 0.5))
    while s < s_to:
        cars.append(w.add_car(lane, s, speed, route=route or [lane], lane_change=lane_change,
                              cls=cls or ac.TrafficCar))
        s += spacing * float(rng.uniform(0.8, 1.25))
    return cars


def oncoming_stream(w: World, lane, length: float, speed: float, headway: float, rng) -> None:
    """Oncoming traffic already on the road plus a flow entering at its start."""
    fill_lane(w, lane, 0.0, length - 20.0, speed, headway, rng)
    w.add_flow([lane], speed=speed, gap=headway, t0=0.5)


def turn_command(turn: str) -> Command:
    return {"left": Command.LEFT, "right": Command.RIGHT, "straight": Command.STRAIGHT}[turn]


def point_flow(w: World, lane, s_source: float, speed: float, spacing: tuple[float, float],
               rng, make=None) -> dict:
    """Bench2Drive's ActorFlow from a point: a car is placed on `lane` at s_source [m] whenever
    the last one is more than U(spacing) [m] away from it; the cars follow the lane to its end,
    where they leave. `make(world)` builds a car instead of a plain TrafficCar. Returns the
    flow's state: set its "on" to False to stop it."""
    src = w.layout.lane(lane).position(s_source, 0.0)
    state = {"on": True, "last": None, "gap": float(rng.uniform(*spacing))}

    def due(world: World) -> bool:
        if not state["on"]:
            return False
        if float(np.linalg.norm(world.ego.position - src)) < 8.0:
            return False  # never onto the ego
        last = state["last"]
        return last is None or last not in world.road.vehicles or float(
            np.linalg.norm(last.position - src)) > state["gap"]

    def spawn(world: World) -> None:
        state["last"] = make(world) if make else world.add_car(lane, s_source, speed, route=[lane])
        state["gap"] = float(rng.uniform(*spacing))
        world.add_trigger(due, spawn)  # one-shot triggers, chained: the next car

    w.add_trigger(due, spawn)
    return state
