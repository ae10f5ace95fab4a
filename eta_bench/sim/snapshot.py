"""A read-only snapshot of the present world state for privileged agents: never its script."""
from __future__ import annotations


import dataclasses
import types
from dataclasses import dataclass

import numpy as np

from eta_bench.record import DT
from eta_bench.sim.traffic import path_lanes_of

LaneIndex = tuple[str, str, int]
BRAKE_LIGHT_DECEL = 0.5  # [m/s2] brake lights are on while an actor decelerates faster than this
BLINK_DIST = 30.0  # [m] a car signals a turn at a junction this far before its connector, and on it
BLINK_TURN = 0.5  # [rad] a connector that turns the car this much or more is a turn
LANE_STEP = 0.5  # [m] spacing of the lane centre polylines
WALKER_LANE_MARGIN = 0.0  # [m] a walker counts as on a lane within its half width plus this


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class ActorState:
    """One actor as it is now. Box centre (x, y) [m], heading [rad] (CARLA frame: y right of x,
    clockwise), length and width [m]; velocity and acceleration [m/s], [m/s2] in the world frame;
    yaw rate [rad/s]; the lane it is on (None off the lanes); brake lights on while decelerating;
    the turn signal of a car whose path turns at a junction within BLINK_DIST."""

    actor_id: int
    kind: str  # vehicle | emergency | pedestrian | bicycle | parked | cone | accident | debris | door | ego
    x: float
    y: float
    heading: float
    length: float
    width: float
    vx: float
    vy: float
    speed: float
    ax: float
    ay: float
    yaw_rate: float
    lane: LaneIndex | None
    brake_lights: bool
    blinker: int = 0  # turn signal: +1 right, -1 left, 0 off

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y])

    @property
    def velocity(self) -> np.ndarray:
        return np.array([self.vx, self.vy])

    @property
    def accel_along(self) -> float:
        """Acceleration along the heading [m/s2]."""
        return float(self.ax * np.cos(self.heading) + self.ay * np.sin(self.heading))


@dataclass(frozen=True)
class LaneGeometry:
    """A lane as geometry: its centre polyline (Shape: (K, 2)) with arc length s and heading
    per point, width, speed limit, the lanes it leads into, and the junction it lies in (-1: none)."""

    index: LaneIndex
    points: np.ndarray
    s: np.ndarray
    headings: np.ndarray
    length: float
    width: float
    speed_limit: float
    successors: tuple[LaneIndex, ...]
    junction: int
    straight: bool

    def position(self, s: float, lateral: float = 0.0) -> np.ndarray:
        """The point at arc length s [m] and `lateral` [m] to the right; beyond the ends the end
        tangents are extended."""
        if s < 0.0 or s > self.length:
            end = 0 if s < 0.0 else -1
            h = self.headings[end]
            ds = s if s < 0.0 else s - self.length
            p = self.points[end] + ds * np.array([np.cos(h), np.sin(h)])
        else:
            p = np.array([np.interp(s, self.s, self.points[:, 0]),
                          np.interp(s, self.s, self.points[:, 1])])
            h = self.heading_at(s)
        return p + lateral * np.array([-np.sin(h), np.cos(h)])

    @property
    def turn(self) -> float:
        """Heading change [rad] from its start to its end (CARLA frame: > 0 turns right)."""
        return float((self.headings[-1] - self.headings[0] + np.pi) % (2 * np.pi) - np.pi)

    def heading_at(self, s: float) -> float:
        k = int(np.searchsorted(self.s, s, side="right")) - 1
        return float(self.headings[min(max(k, 0), len(self.s) - 2)])

    def local_coordinates(self, p) -> tuple[float, float]:
        """(s, lateral) [m] of a point; lateral positive to the right. Beyond the ends, along the
        end tangents."""
        p = np.asarray(p, dtype=float)
        a, b = self.points[:-1], self.points[1:]
        d = b - a
        L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
        u = np.einsum("ij,ij->i", p - a, d) / L2
        k_last = len(d) - 1
        uc = np.clip(u, 0.0, 1.0)
        q = a + uc[:, None] * d
        dist = np.linalg.norm(p - q, axis=1)
        k = int(np.argmin(dist))
        uk = u[k] if (k == 0 and u[k] < 0) or (k == k_last and u[k] > 1) else uc[k]
        seg = np.sqrt(L2[k])
        s = float(self.s[k] + uk * seg)
        rel = p - a[k]
        lat = float((d[k, 0] * rel[1] - d[k, 1] * rel[0]) / seg)
        return s, lat

    def on_lane(self, p, margin: float = 0.0) -> bool:
        s, lat = self.local_coordinates(p)
        return -1.0 <= s <= self.length + 1.0 and abs(lat) <= self.width / 2 + margin


@dataclass(frozen=True)
class JunctionGeometry:
    """An intersection: centre [m], half size of its box [m], each arm's incoming and outgoing
    lane, the connector lanes through it ((from arm, to arm), lane), and the arms with priority."""

    center: np.ndarray
    radius: float
    approaches: tuple[tuple[int, LaneIndex], ...]
    exits: tuple[tuple[int, LaneIndex], ...]
    connectors: tuple[tuple[tuple[int, int], LaneIndex], ...]
    major_arms: tuple[int, ...]


@dataclass(frozen=True)
class RoadMap:
    """The road network as geometry: lanes by index, junctions, and every lane's centre points
    stacked (sample_points, with the lane each belongs to in sample_lane) for nearest-lane look-ups."""

    lanes: types.MappingProxyType  # LaneIndex -> LaneGeometry
    junctions: tuple[JunctionGeometry, ...]
    sample_points: np.ndarray  # Shape: (M, 2)
    sample_lane: tuple[LaneIndex, ...]  # (M,)

    def lane(self, index: LaneIndex) -> LaneGeometry:
        return self.lanes[tuple(index)]

    def road_lanes(self, a: str, b: str) -> list[LaneIndex]:
        """The lanes of road a -> b, by id."""
        return sorted((li for li in self.lanes if li[0] == a and li[1] == b), key=lambda li: li[2])

    def closest_lane(self, p, heading: float | None = None) -> LaneIndex:
        """The lane whose centre is nearest to p (among those heading within 90 degrees of
        `heading` when given)."""
        d = np.linalg.norm(self.sample_points - np.asarray(p, dtype=float), axis=1)
        order = np.argsort(d)
        if heading is None:
            return self.sample_lane[int(order[0])]
        f = np.array([np.cos(heading), np.sin(heading)])
        for k in order[:200]:
            ln = self.lanes[self.sample_lane[int(k)]]
            s, _ = ln.local_coordinates(p)
            h = ln.heading_at(s)
            if np.cos(h) * f[0] + np.sin(h) * f[1] > 0.0:
                return ln.index
        return self.sample_lane[int(order[0])]


@dataclass(frozen=True)
class LightState:
    """A traffic light: its state now, how long it has held it [s], and the lanes it controls
    with the stop line's arc length on each [m]."""

    light_id: int
    state: str  # green | yellow | red
    held: float
    lanes: tuple[tuple[LaneIndex, float], ...]


@dataclass(frozen=True)
class StopSignState:
    lane: LaneIndex
    s: float  # [m] stop line on the lane


@dataclass(frozen=True)
class RouteLeg:
    """A stretch of the ego's route along one lane, from s0 to s1 [m] of that lane."""

    lane: LaneIndex
    s0: float
    s1: float
    command: int  # CARLA RoadOption


@dataclass(frozen=True)
class EgoRoute:
    """The ego's route: dense points (Shape: (P, 2), 1 m apart) with arc length s and the command
    per point, its legs, and the lanes where the ego counts as on its route."""

    points: np.ndarray
    s: np.ndarray
    commands: np.ndarray
    legs: tuple[RouteLeg, ...]
    lanes: tuple[LaneIndex, ...]
    length: float


@dataclass(frozen=True)
class Snapshot:
    """The present: time, the ego, every other actor, lights, stop signs, the map, the route."""

    tick: int
    time: float  # [s]
    ego: ActorState
    actors: tuple[ActorState, ...]
    lights: tuple[LightState, ...]
    stop_signs: tuple[StopSignState, ...]
    road: RoadMap
    route: EgoRoute


# --- building (the env's side) ---------------------------------------------------------------

def _lane_geometry(index, lane, successors, junction) -> LaneGeometry:
    L = float(lane.length)
    n = max(2, int(np.ceil(L / LANE_STEP)) + 1)
    s = np.linspace(0.0, L, n)
    pts = np.array([lane.position(si, 0.0) for si in s], dtype=float)
    d = np.diff(pts, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    h = np.append(h, h[-1])
    straight = bool(np.ptp(np.unwrap(h)) < 1e-3)
    return LaneGeometry(index=tuple(index), points=_frozen(pts), s=_frozen(s), headings=_frozen(h),
                        length=L, width=float(lane.width_at(0.0)),
                        speed_limit=float(lane.speed_limit or 0.0), successors=tuple(successors),
                        junction=int(junction), straight=straight)


def road_map(layout) -> RoadMap:
    """The road network of a roads.Layout as geometry."""
    net = layout.network
    in_junction = {}
    for j, jn in enumerate(layout.junctions):
        for li in jn.connectors.values():
            in_junction[tuple(li)] = j
    lanes = {}
    for a, tos in net.graph.items():
        for b, lst in tos.items():
            succ = [(b, c, i) for c, nxt in net.graph.get(b, {}).items() for i in range(len(nxt))]
            for i, ln in enumerate(lst):
                idx = (a, b, i)
                lanes[idx] = _lane_geometry(idx, ln, succ, in_junction.get(idx, -1))
    pts = np.concatenate([g.points for g in lanes.values()])
    owner = tuple(idx for idx, g in lanes.items() for _ in range(len(g.points)))
    juncs = tuple(JunctionGeometry(
        center=_frozen(jn.center), radius=float(jn.radius),
        approaches=tuple(sorted((int(k), tuple(v)) for k, v in jn.approaches.items())),
        exits=tuple(sorted((int(k), tuple(v)) for k, v in jn.exits.items())),
        connectors=tuple(sorted(((int(k[0]), int(k[1])), tuple(v)) for k, v in jn.connectors.items())),
        major_arms=tuple(int(a) for a in jn.major_arms)) for jn in layout.junctions)
    return RoadMap(lanes=types.MappingProxyType(lanes), junctions=juncs,
                   sample_points=_frozen(pts), sample_lane=owner)


def ego_route(world) -> EgoRoute:
    r = world.route
    lanes = list(world.route_lanes)
    if world.two_ways:
        lanes += [(b, a, i) for (a, b, _) in world.route_lanes
                  for i in range(len(world.layout.network.graph.get(b, {}).get(a, [])))]
    cmds = np.array(r.commands, dtype=int)
    cmds.flags.writeable = False
    return EgoRoute(points=_frozen(r.points), s=_frozen(r.s), commands=cmds,
                    legs=tuple(RouteLeg(tuple(g.lane), float(g.s0), float(g.s1), int(g.command))
                               for g in r.legs),
                    lanes=tuple(dict.fromkeys(tuple(x) for x in lanes)), length=float(r.length))


class SnapshotBuilder:
    """Builds a Snapshot from a World each tick. It keeps what the present needs of the past:
    each actor's previous velocity and heading (acceleration and yaw rate by difference over one
    tick) and when each light took its current state."""

    def __init__(self, world):
        self.road = road_map(world.layout)
        self.route = ego_route(world)
        self._two_ways = world.two_ways
        self.stop_signs = tuple(StopSignState(tuple(ss.lane), float(ss.s)) for ss in world.stop_signs)
        self._prev: dict[int, tuple[int, float, float, float]] = {}  # id -> (tick, vx, vy, yaw)
        self._light_since: dict[int, tuple[str, float]] = {}
        # id -> (x, y, heading, lane): a standing walker or prop keeps its lane (a parking strip
        # holds dozens of parked props, and the look-up is the snapshot's dearest part)
        self._object_lane: dict[int, tuple[float, float, float, LaneIndex | None]] = {}
        self.observe_lights(world)

    def observe_lights(self, world) -> None:
        """Note light state changes; called every tick."""
        for tl in world.lights:
            st = tl.state(world.time)
            old = self._light_since.get(tl.light_id)
            if old is None or old[0] != st:
                self._light_since[tl.light_id] = (st, float(world.time))

    def _actor(self, a, kind: str, tick: int, lane) -> ActorState:
        aid = int(getattr(a, "actor_id", -1))
        yaw = float(a.heading)
        v = max(float(getattr(a, "speed", 0.0)), 0.0)
        vx, vy = v * np.cos(yaw), v * np.sin(yaw)
        prev = self._prev.get(aid)
        if prev is not None and prev[0] == tick - 1:
            ax, ay = (vx - prev[1]) / DT, (vy - prev[2]) / DT
            yr = ((yaw - prev[3] + np.pi) % (2 * np.pi) - np.pi) / DT
        else:
            ax = ay = yr = 0.0
        self._prev[aid] = (tick, vx, vy, yaw)
        along = ax * np.cos(yaw) + ay * np.sin(yaw)
        return ActorState(actor_id=aid, kind=str(kind), x=float(a.position[0]),
                          y=float(a.position[1]), heading=yaw, length=float(a.LENGTH),
                          width=float(a.WIDTH), vx=float(vx), vy=float(vy), speed=v, ax=float(ax),
                          ay=float(ay), yaw_rate=float(yr), lane=lane,
                          brake_lights=bool(along < -BRAKE_LIGHT_DECEL),
                          blinker=self._blinker(a) if kind in ("vehicle", "emergency") else 0)

    def _blinker(self, car) -> int:
        """The turn signal of a car (+1 right, -1 left, 0 off): on where the first junction
        connector of its path (traffic.path_lanes_of) within BLINK_DIST turns it BLINK_TURN or
        more (CARLA frame: a clockwise heading change is a right turn), and on that connector."""
        if getattr(car, "lane_index", None) is None:
            return 0  # a scripted actor off the lane network (HighwayCutIn's cutter)
        offset = 0.0
        for k, li in enumerate(path_lanes_of(car)):
            try:
                ln = self.road.lane(tuple(li))
            except KeyError:
                return 0
            s0 = float(ln.local_coordinates(car.position)[0]) if k == 0 else 0.0
            if ln.junction >= 0:
                return int(np.sign(ln.turn)) if abs(ln.turn) >= BLINK_TURN else 0
            offset += ln.length - s0
            if offset > BLINK_DIST:
                return 0
        return 0

    def _walker_lane(self, a):
        """The lane a walker or prop stands on (centre within the lane's width), else None."""
        x, y, h = float(a.position[0]), float(a.position[1]), float(a.heading)
        key = id(a)
        known = self._object_lane.get(key)
        if known is not None and known[:3] == (x, y, h):
            return known[3]
        li = self.road.closest_lane(a.position, h)
        lane = li if self.road.lane(li).on_lane(a.position, WALKER_LANE_MARGIN) else None
        self._object_lane[key] = (x, y, h, lane)
        return lane

    def build(self, world) -> Snapshot:
        from eta_bench.sim import actors as ac

        self.observe_lights(world)
        if world.two_ways != self._two_ways:
            # The oncoming lanes count as route lanes while a TwoWays scenario runs.
            self._two_ways = world.two_ways
            self.route = dataclasses.replace(self.route, lanes=ego_route(world).lanes)
        t = int(world.tick)
        ego = self._actor(world.ego, "ego", t, _lane_of(world.ego))
        acts = []
        for a in world.road.vehicles:
            if a is not world.ego:
                acts.append(self._actor(a, ac.actor_kind(a), t, _lane_of(a)))
        for a in world.road.objects:
            acts.append(self._actor(a, ac.actor_kind(a), t, self._walker_lane(a)))
        for a in world.walkers:
            acts.append(self._actor(a, a.kind, t, self._walker_lane(a)))
        lights = tuple(LightState(int(tl.light_id), self._light_since[tl.light_id][0],
                                  float(world.time - self._light_since[tl.light_id][1]),
                                  tuple((tuple(li), float(s)) for li, s in tl.lanes))
                       for tl in world.lights)
        return Snapshot(tick=t, time=float(world.time), ego=ego, actors=tuple(acts), lights=lights,
                        stop_signs=self.stop_signs, road=self.road, route=self.route)


def _lane_of(v):
    li = getattr(v, "lane_index", None)
    return (str(li[0]), str(li[1]), int(li[2])) if li is not None else None
