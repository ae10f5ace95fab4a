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


def each_tick(w: World, fn) -> None:
    """Run `fn(world)` every tick, before the physics, until it returns True (scripted control
    that a one-shot trigger cannot express: a speed set each tick, a flow of walkers)."""
    w.add_trigger(lambda world: bool(fn(world)), lambda world: None)


def draw(rng, lo_hi) -> float:
    """A figure drawn uniformly from [lo, hi] (lo when hi <= lo)."""
    lo, hi = lo_hi
    return float(lo) if hi <= lo else float(rng.uniform(lo, hi))


def flow_ranges(speed: tuple, dmin: tuple, dmax: tuple) -> dict:
    """flow_speed and the two ends of source_dist_interval, as Bench2Drive's XML ranges give
    them (its flow_speed is in m/s already)."""
    return dict(
        flow_speed=Range(float(speed[0]), float(speed[1]), default=float(np.mean(speed)),
                         unit="m/s", doc="speed of the flow (the XML's flow_speed, in m/s)"),
        source_dist_min=Range(float(dmin[0]), float(dmin[1]), default=float(np.mean(dmin)),
                              unit="m", doc="lower end of source_dist_interval: a car spawns "
                                            "once the last one is U(min, max) m away"),
        source_dist_max=Range(float(dmax[0]), float(dmax[1]), default=float(np.mean(dmax)),
                              unit="m", doc="upper end of source_dist_interval"))



class PointFlow:
    """Bench2Drive's ActorFlow between two points of a lane: a car is placed at s_source [m]
    whenever the last one is more than U(spacing) [m] away from it, and removed once it is
    within 2 m of s_sink or past it; `stop` ends the flow and removes its cars. `make(world)`
    builds a car instead of a plain TrafficCar on the lane."""

    def __init__(self, w: World, lane, s_source: float, s_sink: float, speed: float,
                 spacing: tuple[float, float], rng, make=None):
        # A sink beyond the lane's end is moved onto it: there highway-env would turn the car
        # onto whatever lane follows.
        length = w.layout.lane(lane).length
        self.lane, self.s_source, self.s_sink = lane, float(s_source), min(float(s_sink), length - 3.0)
        self.speed, self.spacing, self.rng, self.make = float(speed), spacing, rng, make
        self.src = w.layout.lane(lane).position(s_source, 0.0)
        self.on = True
        self.cars: list = []
        self.gap = float(rng.uniform(*spacing))
        w.add_trigger(self._due, self._spawn)

    def _due(self, world: World) -> bool:
        # Checked every tick while the flow runs: the sink's removals happen here too.
        if not self.on:
            return False
        ln = world.layout.lane(self.lane)
        gone = [c for c in self.cars if ln.local_coordinates(c.position)[0] > self.s_sink - 2.0]
        self.stop_cars(world, gone)
        if float(np.linalg.norm(world.ego.position - self.src)) < 8.0:
            return False  # never onto the ego
        last = self.cars[-1] if self.cars else None
        return last is None or float(np.linalg.norm(last.position - self.src)) > self.gap

    def _spawn(self, world: World) -> None:
        car = self.make(world) if self.make else world.add_car(
            self.lane, self.s_source, self.speed, route=[self.lane])
        self.cars.append(car)
        self.gap = float(self.rng.uniform(*self.spacing))
        world.add_trigger(self._due, self._spawn)  # one-shot triggers, chained: the next car

    def stop_cars(self, world: World, cars) -> None:
        for c in list(cars):
            if c in world.road.vehicles:
                world.road.vehicles.remove(c)
            self.cars.remove(c)

    def stop(self, world: World) -> None:
        self.on = False
        self.stop_cars(world, self.cars)
