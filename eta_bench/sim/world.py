"""The world of one route: road, route path, actors, signals and scripted behaviour."""
from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from highway_env.road.lane import CircularLane, StraightLane
from highway_env.road.road import Road

from eta_bench.sim import actors as ac
from eta_bench.sim import physics
from eta_bench.sim import roads
from eta_bench.sim import scene as sc
from eta_bench.sim.traffic import BackgroundTraffic, FlowCar, safe_speed
from eta_bench.record import DT

LaneIndex = tuple[str, str, int]
BACKGROUND_ROLES = ("road", "opposite", "junction", "exit", "flow")  # efficiency reference


class Command(enum.IntEnum):
    """CARLA's RoadOption values, as route commands for agents."""

    LEFT = 1
    RIGHT = 2
    STRAIGHT = 3
    LANEFOLLOW = 4
    CHANGELANELEFT = 5
    CHANGELANERIGHT = 6


@dataclass(frozen=True)
class RouteSpec:
    """One route of a suite: what the world is built from."""

    route_id: str
    type: str  # Bench2Drive scenario type
    params: dict = field(default_factory=dict)  # builder parameters, see the type's ranges
    seed: int = 0
    town: str = "straight"  # road layout variant name
    weather: int = 0  # rendering variation index
    index: int = 0  # n in <Type>_<n>

    def to_dict(self) -> dict:
        return {"route_id": self.route_id, "type": self.type, "params": dict(self.params),
                "seed": self.seed, "town": self.town, "weather": self.weather, "index": self.index}


@dataclass
class Leg:
    """A stretch of the route along one lane, from s0 to s1 [m] of that lane."""

    lane: LaneIndex
    s0: float
    s1: float
    command: Command = Command.LANEFOLLOW


class RoutePath:
    """The route densified to 1 m points, with per-point forward vectors and commands."""

    SPACING = 1.0  # [m]
    TARGET_SPACING = 20.0  # [m] spacing of the sparse route (target points)

    def __init__(self, layout: roads.Layout, legs: list[Leg]):
        pts, cmds = [], []
        for leg in legs:
            lane = layout.lane(leg.lane)
            n = max(2, int(np.ceil(abs(leg.s1 - leg.s0) / 0.5)) + 1)
            for s in np.linspace(leg.s0, leg.s1, n):
                pts.append(lane.position(s, 0.0))
                cmds.append(int(leg.command))
        raw = np.array(pts)
        # Resample at exactly 1 m of arc length; a gap between two legs (a lane change) is
        # bridged by the straight segment between them.
        seg = np.linalg.norm(np.diff(raw, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-6])
        raw, cmds = raw[keep], np.array(cmds)[keep]
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(raw, axis=0), axis=1))])
        self.length = float(cum[-1])  # [m]
        s = np.arange(0.0, self.length + 1e-9, self.SPACING)
        if s[-1] < self.length - 1e-6:
            s = np.append(s, self.length)
        self.s = s  # Shape: (P,)
        self.points = np.stack([np.interp(s, cum, raw[:, 0]), np.interp(s, cum, raw[:, 1])], 1)
        d = np.gradient(self.points, axis=0)
        self.forward = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cmds) - 1)
        self.commands = cmds[idx]  # Shape: (P,)
        self.legs = legs
        sparse = list(np.arange(0.0, self.length, self.TARGET_SPACING)[1:]) + [self.length]
        self.target_s = np.array(sparse)

    def point_at(self, s: float) -> np.ndarray:
        return np.stack([np.interp(s, self.s, self.points[:, 0]),
                         np.interp(s, self.s, self.points[:, 1])], -1)

    def target_points(self, progress: float) -> np.ndarray:
        """The sparse route point >= 7.5 m ahead of the progress and the next one. Shape: (2, 2)."""
        i = int(np.searchsorted(self.target_s, progress + 7.5))
        i = min(i, len(self.target_s) - 1)
        j = min(i + 1, len(self.target_s) - 1)
        return np.stack([self.point_at(self.target_s[i]), self.point_at(self.target_s[j])])


@dataclass
class TrafficLight:
    """A fixed-cycle signal: green, yellow, red, starting at `offset` into its cycle."""

    light_id: int
    lanes: list[tuple[LaneIndex, float]]  # controlled lanes and the stop line s [m] on each
    green: float = 15.0  # [s]
    yellow: float = 3.0  # [s]
    red: float = 15.0  # [s]
    offset: float = 0.0  # [s]
    state_override: Callable[[float], str | None] | None = None

    def state(self, t: float) -> str:
        if self.state_override is not None:
            st = self.state_override(t)
            if st is not None:
                return st
        c = (t + self.offset) % (self.green + self.yellow + self.red)
        return "green" if c < self.green else ("yellow" if c < self.green + self.yellow else "red")


@dataclass
class StopSign:
    lane: LaneIndex
    s: float  # [m] stop line on the lane


@dataclass
class Flow:
    """A source of traffic on a lane path, in one of two forms.

    Distance form (Bench2Drive's ActorFlow): a car is spawned at the source whenever the last
    one is more than U(lo, hi) [m] away (redrawn after each spawn), at the constant flow speed,
    optionally ignoring lights, and removed within 2 m of the sink. Time form (older builders):
    a car every `gap` x U(0.8, 1.2) [s] between t0 and t1, when the source lane is clear.
    """

    route: list[LaneIndex]
    speed: float  # [m/s] initial and target speed
    gap: float | None = None  # [s] mean headway between spawned vehicles (time form)
    t0: float = 0.0  # [s] start time
    t1: float = 1e9  # [s] end time
    next_t: float = 0.0
    min_spacing: float = 12.0  # [m] from the last vehicle in that lane before a spawn (time form)
    lane_change: bool = False
    source_dist_interval: tuple[float, float] | None = None  # [m] (lo, hi), distance form
    prefill: bool = False  # distance form: fill the path at the start (junction lanes skipped)
    source_s: float = 0.0  # [m] source along route[0]
    sink_s: float | None = None  # [m] sink along route[-1]; None: its end
    ignore_lights: bool = False
    next_dist: float = 0.0  # [m] drawn spacing to the next spawn
    last: object = None  # the last car spawned
    cars: list = field(default_factory=list)

    def __post_init__(self):
        if self.source_dist_interval is None and self.gap is None:
            raise ValueError("a flow needs a time headway gap [s] or a source_dist_interval [m]")
        if self.source_dist_interval is not None:
            lo, hi = (float(x) for x in self.source_dist_interval)
            if not 0.0 < lo <= hi:
                raise ValueError(f"source_dist_interval must be 0 < lo <= hi, got {(lo, hi)}")
            self.source_dist_interval = (lo, hi)


@dataclass
class Trigger:
    """Runs `action(world)` once, the first tick `condition(world)` holds."""

    condition: Callable[["World"], bool]
    action: Callable[["World"], None]
    fired: bool = False


def _lane_coords(lane, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """highway-env's lane.local_coordinates for many points at once. Shape: (N, 2) -> 2 x (N,)."""
    if type(lane) is StraightLane:
        d = pts - lane.start
        return (d[:, 0] * lane.direction[0] + d[:, 1] * lane.direction[1],
                d[:, 0] * lane.direction_lateral[0] + d[:, 1] * lane.direction_lateral[1])
    if type(lane) is CircularLane:
        d = pts - lane.center
        phi = np.arctan2(d[:, 1], d[:, 0])
        phi = lane.start_phase + ((phi - lane.start_phase + np.pi) % (2 * np.pi) - np.pi)
        r = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (
            lane.radius - r)
    sr = np.array([lane.local_coordinates(p) for p in pts], dtype=float).reshape(-1, 2)
    return sr[:, 0], sr[:, 1]


def _u_turn(h_end: float, h_next: float) -> bool:
    """Does a lane starting with heading h_next [rad] run back against one ending with h_end?"""
    return abs((h_next - h_end + np.pi) % (2 * np.pi) - np.pi) > np.pi / 2


class _Road(Road):
    """highway-env's road, with U-turns hidden from the connected-lane neighbour search: on a
    two-way road "b"->"a" both follows and precedes "a"->"b", so every oncoming car would take
    the cars in the other direction for its leader; and where the two directions have their own
    nodes but share an end one ("k"->"a" ends where "a"->"j" starts, the interurban road), a
    lane that runs back from a lane's end (_u_turn) is no continuation of it either (its cars,
    projected on the oncoming lane, stood beside that lane's cars as their leaders: an oncoming
    flow stopped for the ego's queue, bench2drive220 0073). And a connected lane, or an arc,
    counts a car only between its ends (an arc's local coordinates extrapolate the circle beyond them).
    A car with a `leads(other)` test gets the nearest car ahead that passes it for its front
    vehicle, not just the nearest one.

    The neighbour search and the collision pass are highway-env's, vectorised over all
    vehicles with numpy (their per-pair Python loops make a tick cost grow with the square of
    the vehicle count): during `act()` every car's lane coordinates on a lane are computed once
    for all cars, and `step()` only calls highway-env's pairwise collision test for pairs close
    enough to touch; both give the same answers as the loops."""

    _snap = None  # during act(): (actors, positions, {lane index: (s, on-lane)})

    def act(self) -> None:
        self._snap = self._snapshot()
        try:
            super().act()
        finally:
            self._snap = None

    def _snapshot(self):
        actors = self.vehicles + self.objects
        pos = np.array([v.position for v in actors], dtype=float).reshape(-1, 2)
        return actors, pos, {}

    def _lane_view(self, snap, lane_index, lane):
        actors, pos, cache = snap
        hit = cache.get(lane_index)
        if hit is None:
            s, lat = _lane_coords(lane, pos)
            if type(lane) in (StraightLane, CircularLane):  # constant width
                on = (np.abs(lat) <= lane.width / 2 + 1) & (-lane.VEHICLE_LENGTH <= s) & (
                    s < lane.length + lane.VEHICLE_LENGTH)
            else:
                on = np.array([lane.on_lane(p, a, b, margin=1) for p, a, b in zip(pos, s, lat)],
                              dtype=bool)
            hit = cache[lane_index] = (s, on)
        return hit

    def neighbour_vehicles(self, vehicle, lane_index=None):
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        _from, _to, _id = lane_index
        offsets = [(lane_index, lane, 0.0)]
        if self.neighbour_vehicles_connected_lanes:
            for nxt_to, nxt in self.network.graph.get(_to, {}).items():
                if nxt_to != _from and nxt:
                    k = min(_id, len(nxt) - 1)
                    if not _u_turn(lane.heading_at(lane.length), nxt[k].heading_at(0.0)):
                        offsets.append(((_to, nxt_to, k), nxt[k], lane.length))
            for frm, to_dict in self.network.graph.items():
                if frm != _to and to_dict.get(_from):
                    k = min(_id, len(to_dict[_from]) - 1)
                    prev = to_dict[_from][k]
                    if not _u_turn(prev.heading_at(prev.length), lane.heading_at(0.0)):
                        offsets.append(((frm, _from, k), prev, -prev.length))
        snap = self._snap or self._snapshot()
        actors = snap[0]
        n = len(actors)
        if n == 0:
            return None, None
        sv = np.full(n, np.nan)
        free = np.ones(n, dtype=bool)
        for k, v in enumerate(actors):
            if v is vehicle:
                free[k] = False
        for li, ln, off in offsets:
            s_ln, on = self._lane_view(snap, li, ln)
            m = on & free
            if off != 0.0 or isinstance(ln, CircularLane):
                # Beyond the ends of a connected lane, or of an arc (whose local coordinates
                # extrapolate the circle): that car is on another lane, not this one.
                m &= (0.0 <= s_ln) & (s_ln <= ln.length)
            sv[m] = s_ln[m] + off
            free &= ~m
        v_front = v_rear = None
        fr = np.flatnonzero(sv >= s)
        leads = getattr(vehicle, "leads", None)
        if len(fr) and leads is None:
            best = sv[fr].min()
            v_front = actors[int(fr[sv[fr] == best][-1])]  # the loop kept the last of equals
        elif len(fr):
            # The nearest car ahead that this car takes for a leader (a cone beside its lane is
            # none); the ones behind a rejected car are still seen. Nearest first, the last of
            # equals first, as the loop keeps it.
            for k in fr[np.lexsort((-fr, sv[fr]))]:
                if leads(actors[int(k)]):
                    v_front = actors[int(k)]
                    break
        re = np.flatnonzero(sv < s)
        if len(re):
            best = sv[re].max()
            v_rear = actors[int(re[sv[re] == best][0])]
        return v_front, v_rear

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        vs, objs = self.vehicles, self.objects
        allv = vs + objs
        if len(vs) == 0:
            return
        pos = np.array([v.position for v in allv], dtype=float).reshape(-1, 2)
        diag = np.array([v.diagonal for v in allv], dtype=float)
        speed = np.array([abs(getattr(v, "speed", 0.0)) for v in vs], dtype=float)
        # Shape: (V, V + O) pair distances against highway-env's spherical pre-check, padded.
        d = np.sqrt(((pos[:len(vs), None, :] - pos[None, :, :]) ** 2).sum(-1))
        near = d <= (diag[:len(vs), None] + diag[None, :]) / 2 + speed[:, None] * dt + 1e-6
        for i, j in zip(*np.nonzero(near)):
            if j > i:  # the pairs highway-env's loops visit, in their order
                a, b = vs[i], allv[j]
                before = (a.impact, b.impact)
                a.handle_collisions(b, dt)
                if (a.impact is not before[0] or b.impact is not before[1]) and j < len(vs):
                    physics.exchange_momentum(a, b)  # highway-env moved them apart, not their momentum

class World:
    """What a scenario builder fills and the env steps. Builders call the add_* methods."""

    def __init__(self, layout: roads.Layout, np_random: np.random.RandomState):
        self.layout = layout
        self.road = _Road(network=layout.network, np_random=np_random, record_history=False,
                         neighbour_vehicles_connected_lanes=True)
        self.rng = np_random
        self.route: RoutePath | None = None
        self.route_lanes: list[LaneIndex] = []  # lanes where the ego is "on route"
        self.ego: ac.EgoVehicle | None = None
        self.lights: list[TrafficLight] = []
        self.stop_signs: list[StopSign] = []
        self.walkers: list[ac.Walker] = []
        self.flows: list[Flow] = []
        self.triggers: list[Trigger] = []
        self.emergency: list[ac.EmergencyVehicle] = []
        self.two_ways = False  # oncoming lanes count as route lanes (TwoWays scenarios)
        # [m] route progress from the scenario's trigger to its end: where its ScenarioTimeout
        # runs, if its type has one (metrics.tables.SCENARIO_TIMEOUT_TYPES)
        self.scenario_zone: tuple[float, float] | None = None
        self.scenario_timeout = 240.0  # [s] ScenarioTimeout (spec R11)
        self.junction_s: float | None = None  # [m] route progress of the first junction
        self.time = 0.0
        self.tick = 0
        self._next_id = 1
        self.ego_progress = 0.0  # kept up to date by the event monitor
        self._ground_extra: list[sc.GroundPolygon] = []
        self.background = BackgroundTraffic(self)  # Bench2Drive's BackgroundActivity (spec R1)
        # Optional callable (world, control) -> control: noise on the ego's control
        # (ControlLoss); EtaEnv applies it each tick.
        self.control_noise: Callable[["World", np.ndarray], np.ndarray] | None = None
        self.appearance_seed = 0  # the route seed (set by the env): actors' looks, scenery, noise
        self._scenery = None  # built on the first scene()
        self._speed_memo: dict = {}  # id(actor) -> (tick, speed, previous tick, its speed)

    # --- building -------------------------------------------------------------------------

    def _id(self, actor) -> None:
        actor.actor_id = self._next_id
        self._next_id += 1

    def set_route(self, legs: list[Leg], extra_lanes: list[LaneIndex] = ()) -> None:
        self.route = RoutePath(self.layout, legs)
        lanes = []
        for leg in legs:
            a, b, _ = leg.lane
            lanes += [(a, b, i) for i in range(len(self.layout.network.graph[a][b]))]
        self.route_lanes = list(dict.fromkeys(lanes + list(extra_lanes)))
        for jn in self.layout.junctions:
            on = [k for k, leg in enumerate(legs) if leg.lane in jn.connectors.values()]
            if on and self.junction_s is None:
                # Route progress where the connector leg starts.
                start = self.layout.lane(legs[on[0]].lane).position(legs[on[0]].s0, 0)
                d = np.linalg.norm(self.route.points - start, axis=1)
                self.junction_s = float(self.route.s[int(np.argmin(d))])

    def spawn_ego(self, speed: float = 0.0, s: float = 0.0) -> ac.EgoVehicle:
        pos = self.route.point_at(s)
        i = int(np.clip(s / RoutePath.SPACING, 0, len(self.route.forward) - 1))
        f = self.route.forward[i]
        self.ego = ac.EgoVehicle(self.road, pos, float(np.arctan2(f[1], f[0])), speed)
        self.ego.path_lanes = [leg.lane for leg in self.route.legs]  # for traffic giving way
        self.road.vehicles.insert(0, self.ego)
        return self.ego

    def add_car(self, lane: LaneIndex, s: float, speed: float, route: list[LaneIndex] | None = None,
                target_speed: float | None = None, lane_change: bool = False,
                cls=ac.TrafficCar, lateral: float = 0.0) -> ac.TrafficCar:
        ln = self.layout.lane(lane)
        v = cls(self.road, ln.position(s, lateral), ln.heading_at(s), speed, target_lane_index=lane,
                target_speed=speed if target_speed is None else target_speed,
                route=list(route) if route else None, enable_lane_change=lane_change)
        v.signals = self.stop_gap
        self._id(v)
        self.road.vehicles.append(v)
        if isinstance(v, ac.EmergencyVehicle):
            self.emergency.append(v)
        return v

    def add_prop(self, kind: str, pos, yaw: float = 0.0, length=None, width=None) -> ac.StaticProp:
        p = ac.StaticProp(self.road, np.asarray(pos, dtype=float), yaw, kind, length, width)
        self._id(p)
        self.road.objects.append(p)
        return p

    def add_prop_on_lane(self, kind: str, lane: LaneIndex, s: float, lateral: float = 0.0,
                         yaw_offset: float = 0.0, **kw) -> ac.StaticProp:
        ln = self.layout.lane(lane)
        return self.add_prop(kind, ln.position(s, lateral), ln.heading_at(s) + yaw_offset, **kw)

    def add_walker(self, path, speed: float, kind: str = "pedestrian",
                   trigger: float | None = None, accel: float | None = None,
                   profile: tuple | None = None) -> ac.Walker:
        w = ac.Walker(np.asarray(path, dtype=float), speed, kind, trigger, accel=accel,
                      profile=profile)
        self._id(w)
        self.walkers.append(w)
        return w

    def add_light(self, lanes: list[tuple[LaneIndex, float]], **timing) -> TrafficLight:
        tl = TrafficLight(len(self.lights), lanes, **timing)
        self.lights.append(tl)
        for lane, s in lanes:
            roads.add_stop_line(self.layout, lane, s)
        return tl

    def add_stop_sign(self, lane: LaneIndex, s: float) -> StopSign:
        st = StopSign(lane, s)
        self.stop_signs.append(st)
        roads.add_stop_line(self.layout, lane, s)
        return st

    def add_flow(self, route: list[LaneIndex], speed: float, gap: float | None = None,
                 source_dist_interval: tuple[float, float] | None = None, prefill: bool = False,
                 **kw) -> Flow:
        """A flow along `route` at `speed` [m/s]: by time headway `gap` [s] (older form, cars
        obey lights), or, Bench2Drive's ActorFlow, by a source distance interval (lo, hi) [m]
        with an optional pre-filled path (cars ignore lights unless ignore_lights=False).
        Other keywords: t0, t1 [s], source_s, sink_s [m], lane_change, min_spacing."""
        if source_dist_interval is not None:
            kw.setdefault("ignore_lights", True)
        f = Flow(route=[tuple(li) for li in route], speed=float(speed), gap=gap,
                 source_dist_interval=source_dist_interval, prefill=prefill, **kw)
        f.next_t = f.t0
        if f.source_dist_interval is not None:
            f.next_dist = float(self.rng.uniform(*f.source_dist_interval))
            if f.prefill:
                self._prefill(f)
        self.flows.append(f)
        return f

    def add_opposite_flow(self, lane: LaneIndex, s: float, frequency: tuple[float, float],
                          speed_limit: float | None = None) -> Flow:
        """Bench2Drive's OppositeActorFlow on `lane` around its point s [m]: with v the ego
        lane's speed limit in km/h, the source is 1.5 v + 30 [m] upstream and the sink as far
        downstream (both stop at the lane's ends, i.e. at junctions), cars spaced U(frequency)
        [m], driving at v km/h."""
        ln = self.layout.lane(lane)
        if speed_limit is None:
            ego_lane = self.ego.lane if self.ego is not None else None
            speed_limit = (getattr(ego_lane, "speed_limit", None) or ln.speed_limit or 13.9)
        v_kmh = 3.6 * float(speed_limit)
        reach = 1.5 * v_kmh + 30.0  # [m] km/h read as metres, as Bench2Drive does
        src = float(np.clip(s - reach, 2.5, ln.length - 2.5))
        sink = float(np.clip(s + reach, src + 1.0, ln.length))
        return self.add_flow([lane], v_kmh / 3.6, source_dist_interval=tuple(frequency),
                             source_s=src, sink_s=sink)

    def add_trigger(self, condition, action) -> None:
        self.triggers.append(Trigger(condition, action))

    def when_progress(self, s: float, action) -> None:
        """Run `action(world)` once the ego's route progress reaches s [m]."""
        self.add_trigger(lambda w: w.ego_progress >= s, action)

    def when_arrival(self, point, tta: float, distance: float, action) -> None:
        """Run `action(world)` once the ego's time to arrival at `point` (straight distance from
        its centre over its speed) is below `tta` [s], or its distance below `distance` [m],
        whichever comes first (Bench2Drive's InTimeToArrivalToLocation OR
        InTriggerDistanceToLocation; a standing ego's time to arrival is infinite)."""
        p = np.asarray(point, dtype=float)

        def arrived(w: "World") -> bool:
            d = float(np.linalg.norm(w.ego.position - p))
            v = float(w.ego.speed)
            return d < distance or (v > 0.001 and d / v < tta)

        self.add_trigger(arrived, action)

    def after(self, delay: float, action) -> None:
        """Run `action(world)` once `delay` [s] of simulated time have passed from now."""
        t = self.time + float(delay)
        self.add_trigger(lambda w: w.time >= t - 1e-9, action)

    # --- queries --------------------------------------------------------------------------

    def light_state(self, light: TrafficLight) -> str:
        return light.state(self.time)

    def stop_gap(self, v) -> float | None:
        """Distance [m] from a traffic car's front to the stop line of a red/yellow light ahead."""
        best = None
        lane_idx = v.lane_index
        if lane_idx is None:
            return None
        lane = self.layout.lane(lane_idx)
        s, _ = lane.local_coordinates(v.position)
        front = s + v.LENGTH / 2
        nxt = None
        if getattr(v, "route", None):
            for k, li in enumerate(v.route[:-1]):
                if li[:2] == lane_idx[:2]:
                    nxt = v.route[k + 1]
                    break
        for tl in self.lights:
            st = tl.state(self.time)
            if st == "green":
                continue
            for li, line in tl.lanes:
                if li == lane_idx:
                    gap = line - front
                elif nxt is not None and li[:2] == nxt[:2]:
                    gap = (lane.length - front) + line
                else:
                    continue
                if gap < -0.5:
                    continue
                # On yellow, go on when the stop cannot be made comfortably (< 3 m/s2).
                if st == "yellow" and v.speed ** 2 / (2 * max(gap, 0.1)) > 3.0:
                    continue
                best = gap if best is None else min(best, gap)
        return best

    def actors(self) -> list:
        """Every actor other than the ego: traffic, props and walkers."""
        return [v for v in self.road.vehicles if v is not self.ego] + list(self.road.objects) + [
            w for w in self.walkers]

    def background_speed(self) -> float:
        """Mean speed [m/s] of the background and flow cars, the efficiency reference (NaN when
        there are none)."""
        sp = [v.speed for v in self.road.vehicles
              if getattr(v, "role", None) in BACKGROUND_ROLES]
        return float(np.mean(sp)) if sp else float("nan")

    # --- stepping -------------------------------------------------------------------------

    def pre_step(self) -> None:
        """Scripted behaviour before the physics tick: triggers, background traffic, flows."""
        for tr in self.triggers:
            if not tr.fired and tr.condition(self):
                tr.fired = True
                tr.action(self)
        self.background.step()
        for fl in self.flows:
            if not fl.t0 <= self.time <= fl.t1:
                continue
            if fl.source_dist_interval is not None:
                self._flow_spawn_by_distance(fl)
            elif self.time >= fl.next_t:
                lane = fl.route[0]
                if self._lane_clear(lane, fl.min_spacing):
                    self._flow_car(fl, lane, fl.source_s)
                    fl.next_t = self.time + fl.gap * float(self.rng.uniform(0.8, 1.2))

    def _flow_car(self, fl: Flow, lane: LaneIndex, s: float) -> ac.TrafficCar:
        k = fl.route.index(lane)
        v = self.add_car(lane, s, fl.speed, route=fl.route[k:], lane_change=fl.lane_change,
                         cls=FlowCar)
        v.role = "flow"
        v.flow = fl
        v.connectors = self.background.connectors
        v.speed = min(float(v.speed), safe_speed(v))  # never onto a queue at the flow's speed
        v.ignore_signals = fl.ignore_lights
        fl.cars.append(v)
        fl.last = v
        return v

    def _flow_spawn_by_distance(self, fl: Flow) -> None:
        lane = fl.route[0]
        src = self.layout.lane(lane).position(fl.source_s, 0.0)
        alive = fl.last is not None and any(v is fl.last for v in self.road.vehicles)
        if alive and np.linalg.norm(fl.last.position - src) <= fl.next_dist:
            return
        if not self._lane_clear(lane, 6.0, fl.source_s):
            return
        self._flow_car(fl, lane, fl.source_s)
        fl.next_dist = float(self.rng.uniform(*fl.source_dist_interval))

    def _prefill(self, fl: Flow) -> None:
        """Cars along the flow's path from the sink back to the source, spaced U(lo, hi) [m],
        none on junction lanes; the one nearest the source becomes the last spawned."""
        connectors = {c for jn in self.layout.junctions for c in jn.connectors.values()}
        pieces, total = [], 0.0
        for k, li in enumerate(fl.route):
            ln = self.layout.lane(li)
            a = fl.source_s if k == 0 else 0.0
            b = fl.sink_s if (k == len(fl.route) - 1 and fl.sink_s is not None) else ln.length
            pieces.append((li, a, b, total))
            total += max(b - a, 0.0)
        d = total - 4.0
        placed = []
        while d > fl.next_dist * 0.5:
            for li, a, b, off in pieces:
                if off <= d <= off + (b - a):
                    if li not in connectors:
                        placed.append((li, a + d - off))
                    break
            d -= float(self.rng.uniform(*fl.source_dist_interval))
        for li, s in placed:
            self._flow_car(fl, li, s)

    def _lane_clear(self, lane: LaneIndex, spacing: float, at: float = 0.0) -> bool:
        ln = self.layout.lane(lane)
        for v in self.road.vehicles:
            s, r = ln.local_coordinates(v.position)
            if abs(r) < ln.width_at(0) and -spacing < s - at < spacing:
                return False
        return True

    def post_step(self) -> None:
        for w in self.walkers:
            w.update(DT, self.ego_progress)
        # Traffic at the end of its last lane leaves the world.
        keep = []
        for v in self.road.vehicles:
            if v is not self.ego and v.lane is not None:
                nxt = self.road.network.graph.get(v.lane_index[1], {})
                # The end of its route is its last lane too (else highway-env picks any next
                # lane: on a two-way road, a U-turn back into the ego's lane).
                route = getattr(v, "route", None)
                last = bool(route) and tuple(route[-1])[:2] == tuple(v.lane_index)[:2]
                if (not nxt or last) and v.lane.local_coordinates(v.position)[0] > v.lane.length - 1.0:
                    continue
            keep.append(v)
        # Flow cars within 2 m of their sink leave too.
        for fl in self.flows:
            if fl.sink_s is None or not fl.cars:
                continue
            fl.cars = [v for v in fl.cars if any(v is k for k in keep)]
            for v in list(fl.cars):
                if v.lane_index == fl.route[-1] and \
                        v.lane.local_coordinates(v.position)[0] > fl.sink_s - 2.0:
                    keep = [k for k in keep if k is not v]
                    fl.cars.remove(v)
        self.road.vehicles[:] = keep
        self.time += DT
        self.tick += 1

    # --- drawing --------------------------------------------------------------------------

    def scene(self) -> sc.Scene:
        # The ego's own box too: the bird's-eye view shows it; the camera, inside it, skips it.
        movers = self.actors() + [self.ego]
        boxes = [ac.to_box(a) for a in movers]
        boxes = [dataclasses.replace(b, actor_id=int(getattr(a, "actor_id", -1)), brake=self._braking(a),
                                     indicator=_indicator(a)) for a, b in zip(movers, boxes)]
        lights = []
        for tl in self.lights:
            st = tl.state(self.time)
            for lane_idx, s in tl.lanes:
                lane = self.layout.lane(lane_idx)
                w = lane.width_at(s)
                # Head on a pole at the right edge, 2 m past the stop line, facing the traffic.
                p = lane.position(s + 2.0, w / 2 + 0.3)
                lights.append(sc.LightHead(float(p[0]), float(p[1]), 5.0,
                                           float(lane.heading_at(s) + np.pi), st))
        signs = []
        for ss in self.stop_signs:
            lane = self.layout.lane(ss.lane)
            p = lane.position(ss.s, lane.width_at(ss.s) / 2 + 0.6)
            signs.append(sc.Sign(float(p[0]), float(p[1]), float(lane.heading_at(ss.s) + np.pi)))
        if self._scenery is None:
            from eta_bench.sim import scenery

            self._scenery = scenery.build(self.layout, self.appearance_seed)
        return sc.Scene(ground=self.layout.ground, boxes=boxes, lights=lights, signs=signs,
                        seed=self.appearance_seed, time=self.time, tick=self.tick,
                        scenery=self._scenery, ego_speed=float(self.ego.speed))

    def _braking(self, actor) -> bool:
        """Whether an actor's brake lights are lit: slowing by more than BRAKE_DECEL since the
        last tick it was drawn, or a car held standing."""
        v = float(getattr(actor, "speed", 0.0))
        aid = int(getattr(actor, "actor_id", -1))
        key = aid if aid >= 0 else id(actor)
        memo = self._speed_memo.get(key)
        if memo is None:
            prev_t, prev_v = self.tick, v
        elif memo[0] == self.tick:
            prev_t, prev_v = memo[2], memo[3]
        else:
            prev_t, prev_v = memo[0], memo[1]
        self._speed_memo[key] = (self.tick, v, prev_t, prev_v)
        dt = max(self.tick - prev_t, 1) * DT
        moving_kind = ac.actor_kind(actor) in ("vehicle", "emergency", "ego")
        return (prev_v - v) / dt > BRAKE_DECEL or (moving_kind and v < 0.1 and prev_t != self.tick)


BRAKE_DECEL = 1.0  # [m/s2] deceleration above which a vehicle's brake lights show


def _indicator(actor) -> int:
    """-1 / +1 while a traffic car changes lane to its left / right or drives a turning arc."""
    if not hasattr(actor, "target_lane_index"):  # props and walkers have no indicators to set
        return 0
    lane_index = getattr(actor, "lane_index", None)
    target = actor.target_lane_index
    road = getattr(actor, "road", None)
    if lane_index is None or road is None:
        return 0
    try:
        if target is not None and tuple(target) != tuple(lane_index):
            lat = road.network.get_lane(target).local_coordinates(actor.position)[1]
            return 1 if lat < -0.3 else (-1 if lat > 0.3 else 0)
        lane = getattr(actor, "lane", None)
        if isinstance(lane, CircularLane):
            return 1 if lane.direction > 0 else -1
    except (KeyError, IndexError, AttributeError):
        return 0
    return 0
