"""Background traffic on every route, after Bench2Drive's BackgroundActivity, and the messages
scenarios steer it with (spec R1)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from highway_env.road.lane import CircularLane

from eta_bench.record import DT
from eta_bench.sim import actors as ac

if TYPE_CHECKING:  # pragma: no cover
    from eta_bench.sim.world import LaneIndex, World

# Road mode (spec R1).
ROAD_FRONT = 2  # cars ahead of the ego per lane at start
ROAD_BACK = 2  # cars behind
ROAD_SPACING = 15.0  # [m] between initial cars, and between spawns of a source
ROAD_MAX_PER_LANE = 4  # the source behind refills a lane up to this many cars
SOURCE_MIN_EGO = 15.0  # [m] no spawn closer than this to the ego
RMIN_BASE, RMAX_BASE = 30.0, 45.0  # [m] speed-control radii at a standing ego
RADIUS_RATIO = 1.7  # [s] the radii grow by this times the ego's speed
SPEED_CAP = 25.0  # [m/s] 90 km/h
BEHIND_DELETE = 80.0  # [m] cars further behind the ego than this leave the world
# Oncoming traffic.
OPP_AHEAD = 80.0  # [m] source along the route ahead of the ego
OPP_SPACING = 40.0  # [m] default spawn spacing
# Junction mode.
JUNCTION_BASE, JUNCTION_RATIO = 30.0, 1.5  # [m], [s] junction mode starts this far before it
JUNCTION_SOURCE_DIST = 40.0  # [m] sources up each non-route entry
JUNCTION_SOURCE_MIN = 15.0  # [m] entries shorter than this get no source
JUNCTION_ACTIVE_P = 0.8  # each junction source is active with this probability
JUNCTION_SPAWN_DIST = 15.0  # [m]
JUNCTION_MAX_ALIVE = 6  # cars per junction source
JUNCTION_EXIT_CARS = (30.0, 45.0)  # [m] along each route exit
EGO_CLAIM_S = 1.5  # [s] an ego standing this long at an unsignalled entry goes next
# Parked cars in the parking strips (R1's parked meshes, scale 0.9).
PARK_SLOT = 6.5  # [m] slot pitch
PARK_SCALE = 0.9
PARK_CLEAR = 10.0  # [m] from the scenario's own actors and the ego
SPAWN_CLEAR = 8.0  # [m] a spawn needs this much room around its point
CONNECT_TOL = 1.0  # [m] lane end to lane start for two lanes to be one chain


# Giving way in a junction (Traffic Manager's collision stage).
YIELD_REACH, YIELD_REACH_RATE = 15.0, 2.5  # [m], [s] a car looks this far along its path
YIELD_MARGIN = 0.3  # [m] a crossing car's box within the two half widths + this is in the path
YIELD_DECEL = 6.0  # [m/s2] a car that would need harder braking to stop short goes on
YIELD_PASS_SPEED = 3.0  # [m/s] above it, a car that cannot stop short of the room goes on too
YIELD_S0, YIELD_TAU = 2.0, 1.0  # [m], [s] bumper gap and headway kept to a crossing car
YIELD_LOOK = 2.0  # [s] a crossing car's box counts where it will be this far ahead, too
YIELD_LOOK_MIN_SPEED = 0.5  # [m/s] ... when it moves faster than this
FLOW_TIME_WANTED = 0.0  # [s] a distance-form flow's car behind one of its own flow at speed
FLOW_SLOW = 2.0  # [m/s] ... up to IDM's headway behind one this much below the flow's speed
CROSSING = np.radians(45)  # heading difference from which a car is crossing, not leading


def path_lanes_of(car) -> list:
    """The lanes a car will drive, from its current one: `path_lanes` (the ego's route lanes;
    highway-env's own `route` of the ego holds its current lane only) or its route (traffic;
    highway-env drops a lane from it at that lane's end), else its current lane alone."""
    li = car.lane_index
    if li is None:
        return []
    for path in (getattr(car, "path_lanes", None), getattr(car, "route", None)):
        if path and li in path:
            return list(path[path.index(li):])
        if path and path[0][0] == li[1]:
            return [li] + list(path)
        same_start = [k for k, p in enumerate(path or []) if p[0] == li[0]]
        if same_start:  # at a junction's entry, highway-env may take another connector for its lane
            return list(path[same_start[0]:])
    return [li]


# A 7 x 3 grid over a unit box, corners included: (along, across) in [-0.5, 0.5].
_GRID_U, _GRID_V = (g.ravel() for g in np.meshgrid(np.linspace(-0.5, 0.5, 7),
                                                    np.linspace(-0.5, 0.5, 3), indexing="ij"))


def _grid(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    u, v = _GRID_U * length, _GRID_V * width
    return np.stack([x + u * c - v * s, y + u * s + v * c], axis=1)


def _box_points(car, room: float = 0.0) -> np.ndarray:
    """A 7 x 3 grid over a car's box, corners included, and with `room` [m] the same grid
    moved on by room / 3, 2 room / 3 and room along the lanes it will drive (path_lanes_of; along
    its heading off them): where it will be. Shape: (21 or 84, 2)."""
    pts = [_grid(*car.position, car.heading, car.LENGTH, car.WIDTH)]
    if room <= 0.0:
        return pts[0]
    lanes = path_lanes_of(car)
    net = car.road.network if car.road is not None else None
    for k in (1, 2, 3):
        d = k * room / 3
        pose = None
        if lanes and net is not None:
            ln = net.get_lane(lanes[0])
            s = float(ln.local_coordinates(car.position)[0]) + d
            for li in lanes:
                ln = net.get_lane(li)
                if s <= ln.length or li == lanes[-1]:
                    pose = (*ln.position(s, 0.0), ln.heading_at(s))
                    break
                s -= ln.length
        if pose is None:
            pose = (car.position[0] + d * np.cos(car.heading),
                    car.position[1] + d * np.sin(car.heading), car.heading)
        pts.append(_grid(*pose, car.LENGTH, car.WIDTH))
    return np.concatenate(pts)


def path_gap(car, other, reach: float, room: float = 0.0) -> float | None:
    """Distance [m] along `car`'s path from its front bumper to the first point of `other`'s
    box (moved on up to `room` m along its path, _box_points) inside its corridor (its
    path's centre line +- half its width + YIELD_MARGIN, and on the outside of an arc as far
    again as its box's corners sweep beyond that band), looking `reach` m ahead; None if the
    box is not in it. Negative: the box is already beside the front bumper."""
    from eta_bench.sim.world import _lane_coords  # world.py imports this module

    net = car.road.network
    pts = _box_points(other, room)
    half = car.WIDTH / 2 + YIELD_MARGIN
    best, offset = None, 0.0
    for k, li in enumerate(path_lanes_of(car)):
        ln = net.get_lane(li)
        s0 = float(ln.local_coordinates(car.position)[0]) if k == 0 else 0.0
        s, r = _lane_coords(ln, pts)
        lim = half
        if type(ln) is CircularLane:
            # On an arc the box's outer corners sweep outside the band of its centre path.
            out = np.hypot(ln.radius + car.WIDTH / 2, car.LENGTH / 2) - (ln.radius + car.WIDTH / 2)
            lim = np.where(ln.direction * r < 0.0, half + out, half)
        hit = (np.abs(r) < lim) & (s >= s0) & (s <= ln.length)
        if hit.any():
            d = offset + float(s[hit].min()) - s0
            best = d if best is None else min(best, d)
        offset += ln.length - s0
        if offset > reach:
            break
    if best is None or best > reach + car.LENGTH / 2:
        return None
    return best - car.LENGTH / 2


class _Manners(ac.TrafficCar):
    """Junction manners for background and flow cars: only a car in its path and heading its way
    leads it, it gives way to a car crossing its path in a junction, and a scrape does not
    freeze it (highway-env freezes a crashed car for good; traffic that touched another car
    drives on once the contact's push has separated them, else one scrape blocks a junction).

    Giving way stands in for Traffic Manager's collision stage, which brakes for a vehicle whose
    box lies in the path ahead: a crossing car (heading 45 degrees or more off) whose box, now or
    where it will be within YIELD_LOOK at its speed, is in this car's corridor within
    YIELD_REACH + YIELD_REACH_RATE x speed, on a path that enters a
    junction there, is a standing point to stop short of, with the room that car needs to go
    on (its box moved on its length and YIELD_S0 along its lanes: a car turning across this
    car's lane sweeps it upstream of its nose). It goes on instead where it cannot stop short
    of the box at YIELD_DECEL, or, above YIELD_PASS_SPEED, not short of the room (it is at the
    conflict already; a car braking for it already brakes on), and where its own box is in the
    other's path too and nearer its conflict than the other's (the one further from the
    conflict waits: two crossing cars never wait for each other)."""

    connectors: frozenset = frozenset()  # the junction lanes of the world, set at spawn
    _giving_way = None  # the crossing car it brakes for

    def leads(self, other) -> bool:
        """In a junction, highway-env's lane test takes a car on a crossing or diverging
        connector for a leader (within a lane width of the arc), and two such cars wait for
        each other for good. There, only a car in this car's path (laterally within the two
        half widths and 0.3 m of its lane or the next lanes of its path, _path_lateral) and
        heading its way (within 45 degrees) leads it; a crossing car is given way to instead
        (`act`)."""
        if self.road is not None and other in self.road.objects and self.lane is not None:
            # A prop (cone, sign, debris) beside the lane is no leader: highway-env's lane test
            # reaches 1 m past the lane's edge, so a cone line at the next lane's edge would
            # stop this lane's traffic for good; CARLA's traffic brakes only for its own path.
            lat = abs(self.lane.local_coordinates(other.position)[1])
            return lat < (self.WIDTH + other.WIDTH) / 2 + 0.3
        lane = getattr(other, "lane_index", None)
        if lane == self.lane_index or (self.lane_index not in self.connectors
                                       and lane not in self.connectors):
            return True
        return _heading_gap(self, other) < CROSSING and \
            self._path_lateral(other.position) < (self.WIDTH + other.WIDTH) / 2 + 0.3

    def _path_lateral(self, p) -> float:
        """Least lateral offset [m] of point p from this car's path: its current lane, and the
        next two lanes of its path (path_lanes_of) between their ends. A car on its approach
        measured only against that lane's line would miss one turning ahead of it in the box
        (highway-env extrapolates the line), and drive into it."""
        if self.lane is None:
            return 0.0
        best = abs(float(self.lane.local_coordinates(p)[1]))
        for li in path_lanes_of(self)[1:3]:
            ln = self.road.network.get_lane(li)
            s, r = ln.local_coordinates(p)
            if 0.0 <= s <= ln.length:
                best = min(best, abs(float(r)))
        return best

    def act(self, action=None):
        self.crashed = False
        super().act(action)
        if self.crashed or self.road is None or not self.connectors:
            return
        acc = self._give_way()
        if acc is not None:
            self.action["acceleration"] = float(np.clip(
                min(self.action["acceleration"], acc), -self.ACC_MAX, self.ACC_MAX))

    def _give_way(self) -> float | None:
        """IDM's braking towards the nearest crossing car to give way to, or None."""
        v = max(float(self.speed), 0.0)
        reach = YIELD_REACH + YIELD_REACH_RATE * v
        if not self._junction_ahead(reach):
            return None
        best = None
        for other in self.road.vehicles:
            if other is self or getattr(other, "lane_index", None) is None:
                continue
            d = other.position - self.position
            if abs(d[0]) > reach + 10.0 or abs(d[1]) > reach + 10.0:
                continue
            if float(np.dot(d, self.direction)) < -(self.LENGTH + other.LENGTH) / 2:
                continue  # behind this car: never in its path ahead
            if _heading_gap(self, other) < CROSSING:
                continue
            v_o = max(float(getattr(other, "speed", 0.0)), 0.0)
            gap = path_gap(self, other, reach, room=_look(v_o))
            if gap is None:
                continue
            # It stops short of the room the crossing car needs to go on (its box moved on its
            # length and YIELD_S0 along its lanes), not of its box: a car turning across its
            # lane sweeps it upstream of its nose.
            room = path_gap(self, other, reach + other.LENGTH + YIELD_S0,
                            room=other.LENGTH + YIELD_S0)
            stop = gap if room is None else min(gap, room)
            # At the conflict already it goes on (once braking, it stops): it cannot stop short
            # of the box, or, moving on at speed, not short of the room (it would stand in it).
            short_of_room = v * v > 2.0 * YIELD_DECEL * max(stop - YIELD_S0, 0.0)
            if other is not self._giving_way and (
                    v * v > 2.0 * YIELD_DECEL * max(gap, 0.0) or
                    (v > YIELD_PASS_SPEED and short_of_room)):
                continue
            # Who is nearer their conflict: both measured with the same look ahead (the slower
            # car's), else the car that brakes sees the other later and they take turns.
            rt = _look(min(v, v_o))
            mine = gap if rt == _look(v_o) else path_gap(self, other, reach, room=rt)
            g_o = path_gap(other, self, YIELD_REACH + YIELD_REACH_RATE * v_o, room=rt)
            if g_o is not None and mine is not None and (
                    g_o > mine or (g_o == mine and other.actor_id > self.actor_id)):
                continue  # this car is nearer their conflict: it goes on, the other waits
            along = float(np.dot(other.velocity, self.direction))
            if best is None or stop < best[0]:
                best = (stop, max(along, 0.0), other)
        self._giving_way = None if best is None else best[2]
        if best is None:
            return None
        gap, v_lead, _ = best
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        d_star = YIELD_S0 + v * YIELD_TAU + v * (v - v_lead) / (2 * np.sqrt(ab))
        return self.COMFORT_ACC_MAX * (1 - (max(d_star, YIELD_S0) / max(gap, 0.1)) ** 2)

    def _junction_ahead(self, reach: float) -> bool:
        """Does this car's path enter or run through a junction within `reach` [m]?"""
        offset = 0.0
        for k, li in enumerate(path_lanes_of(self)):
            if li in self.connectors:
                return True
            ln = self.road.network.get_lane(li)
            s0 = float(ln.local_coordinates(self.position)[0]) if k == 0 else 0.0
            offset += ln.length - s0
            if offset > reach:
                return False
        return False


def _look(v: float) -> float:
    """How far on [m] a crossing car's box is tested along its path: where it will be within
    YIELD_LOOK at its speed. Two cars turning left from opposite arms at once sweep each
    other's arc; by their present boxes alone each found the other in its corridor only when
    neither could stop short, and they met nose to nose (Traffic Manager tests both cars'
    paths ahead, grown with their speeds, for the same reason). Within 1 s, two cars reaching
    a box together at 10-12 m/s each saw the other in its corridor only once neither could stop
    short (fresh suite F0089); within 2 s one of them waits."""
    return YIELD_LOOK * v if v > YIELD_LOOK_MIN_SPEED else 0.0


def _heading_gap(a, b) -> float:
    """Absolute heading difference [rad] of two actors, in [0, pi]."""
    return abs((b.heading - a.heading + np.pi) % (2 * np.pi) - np.pi)


def safe_speed(car) -> float:
    """The highest speed [m/s] at which a car just placed can still stop behind the car ahead
    of it (IDM's comfortable braking, keeping its standstill gap): a source must not put a car
    at the speed limit a few metres behind a standing queue (CARLA spawns its cars at rest)."""
    front, _ = car.road.neighbour_vehicles(car)
    if front is None:
        return np.inf
    gap = car.lane_distance_to(front) - (car.LENGTH + front.LENGTH) / 2 - (
        car.DISTANCE_WANTED - car.LENGTH)
    v_front = max(float(getattr(front, "speed", 0.0)), 0.0)
    return float(np.sqrt(v_front ** 2 + 2.0 * -car.COMFORT_ACC_MIN * max(gap, 0.0)))


class BackgroundCar(_Manners):
    """A background car: fixed lane (no lane changes), target speed set by the traffic manager
    each tick; `hold` brings it to a stop, `hold_at_end` stops it before the end of its lane."""

    DISTANCE_WANTED = 10.0 + ac.TrafficCar.LENGTH  # [m] centre to centre: 10 m bumper gap (TM)

    def __init__(self, *args, role: str = "road", **kw):
        super().__init__(*args, **kw)
        self.role = role  # "road", "opposite", "junction", "exit"
        self.hold = False
        self.hold_at_end = False
        self.source = None

    def act(self, action=None):
        super().act(action)
        if self.hold:
            self.action["acceleration"] = float(min(self.action["acceleration"],
                                                    -min(4.0, self.speed / 0.05)))
        elif self.hold_at_end and self.lane is not None:
            s = self.lane.local_coordinates(self.position)[0]
            gap = self.lane.length - 1.0 - (s + self.LENGTH / 2)
            if gap > -0.5:
                v = max(self.speed, 0.0)
                d_star = 2.0 + v + v * v / (2 * np.sqrt(self.COMFORT_ACC_MAX * -self.COMFORT_ACC_MIN))
                acc = self.COMFORT_ACC_MAX * (1 - (d_star / max(gap, 0.1)) ** 2)
                self.action["acceleration"] = float(np.clip(
                    min(self.action["acceleration"], acc), -self.ACC_MAX, self.ACC_MAX))


class FlowCar(_Manners):
    """A flow's car. In a distance-form flow (Bench2Drive's ActorFlow, constant speed) the cars
    of its own flow keep the spacing they were spawned at while they all drive at the flow's
    speed: behind one of them it brakes as IDM without a time headway (FLOW_TIME_WANTED),
    which grows to IDM's as that car falls FLOW_SLOW below the flow's speed, and it never speeds
    up for it (the lower of the free-road and the following acceleration). So the flow is not
    slowed by its own spacing (IDM's 1.5 s would slow a flow spaced 15 m at 9 m/s), and a
    queue behind a stopped car keeps IDM's standstill gap (DISTANCE_WANTED centre to centre).
    Anything else ahead (the ego, a car of another flow) it follows as IDM."""

    flow = None  # the Flow it belongs to

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        if ego_vehicle is self and front_vehicle is not None and self.flow is not None and \
                self.flow.source_dist_interval is not None and \
                getattr(front_vehicle, "flow", None) is self.flow:
            free = super().acceleration(ego_vehicle, None, rear_vehicle)
            d = self.lane_distance_to(front_vehicle)
            v = max(float(self.speed), 0.0)
            dv = float(np.dot(self.velocity - front_vehicle.velocity, self.direction))
            ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
            # The headway grows to IDM's as the leader falls below the flow's speed.
            slow = float(np.clip((self.flow.speed - front_vehicle.speed) / FLOW_SLOW, 0.0, 1.0))
            tau = FLOW_TIME_WANTED + (self.TIME_WANTED - FLOW_TIME_WANTED) * slow
            d_star = self.DISTANCE_WANTED + v * tau + v * dv / (2 * np.sqrt(ab))
            follow = self.COMFORT_ACC_MAX * (1 - (max(d_star, 0.0) / max(d, 0.1)) ** 2)
            return min(free, follow)
        return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)


class _Chain:
    """Lanes that continue one another end to start: one background lane of the route."""

    def __init__(self, layout, lanes: list):
        self.lanes = list(lanes)
        self.layout = layout
        self.offset: dict = {}
        s = 0.0
        for li in self.lanes:
            self.offset[li] = s
            s += layout.lane(li).length
        self.length = s
        self.roads = {li[:2]: li for li in self.lanes}

    def s_of(self, v) -> float | None:
        """Chain coordinate [m] of a vehicle on one of its lanes, else None."""
        off = self.offset.get(v.lane_index)
        if off is None:
            return None
        return off + float(self.layout.lane(v.lane_index).local_coordinates(v.position)[0])

    def project(self, pos, road=None) -> float:
        """Chain coordinate of a point: on the chain lane of `road` if the chain has one, else
        on the chain lane it lies closest to."""
        if road is not None and road in self.roads:
            li = self.roads[road]
            return self.offset[li] + float(self.layout.lane(li).local_coordinates(pos)[0])
        best, best_d = 0.0, np.inf
        for li in self.lanes:
            ln = self.layout.lane(li)
            s, r = ln.local_coordinates(pos)
            d = abs(r) + max(0.0, -s) + max(0.0, s - ln.length)
            if d < best_d:
                best, best_d = self.offset[li] + float(s), d
        return best

    def locate(self, s: float):
        """(lane, local s) of chain coordinate s, or None beyond its ends."""
        if s < 0.0 or s > self.length:
            return None
        for li in self.lanes:
            ln = self.layout.lane(li)
            if s <= self.offset[li] + ln.length:
                return li, s - self.offset[li]
        return None


@dataclass
class _Source:
    """A spawn point of background cars."""

    kind: str  # "road", "opposite", "junction"
    lane: tuple
    s: float = 0.0  # [m] along `lane` (opposite, junction) or along the chain (road)
    chain: _Chain | None = None
    active: bool = True
    last: object = None  # the last car it spawned
    route: list = field(default_factory=list)
    spawned: list = field(default_factory=list)


class BackgroundTraffic:
    """The route's background cars: per same-direction lane 2 ahead and 2 behind the ego,
    refilled from behind; oncoming sources; junction sources on the approach to a junction.

    Every world owns one (`world.background`). Builders steer it with the methods below, at
    the moments Bench2Drive's scenarios send the matching BackgroundManager message; a message
    takes effect at the next `step` (the same tick when a trigger sends it). Speeds are in m/s,
    distances in m along the route.
    """

    def __init__(self, world: "World"):
        self.world = world
        self.enabled = True  # False: no background car is ever spawned (hand-built test scenes)
        self.parked = True  # parked cars in the parking strips
        self.max_speed: float | None = None  # [m/s] SetMaxSpeed; None: no cap
        self.opposite_enabled = True
        self.opposite_spacing = OPP_SPACING  # [m] between oncoming spawns
        self.extra_front_space = 0.0  # [m] added to Rmin/Rmax ahead of the ego
        self.removed_lanes: set = set()  # lanes with no background cars
        self.removed_exits: set = set()
        self.removed_entries: set = set()
        self.sources_enabled = True  # route/junction sources
        self.front_stopped = False
        self.back_stopped = False
        self.entries_stopped = False
        self.cars: list[BackgroundCar] = []
        self.chains: list[_Chain] = []
        self._active: list[_Chain] = []
        self._road_sources: dict = {}  # id(chain) -> _Source
        self._opp: dict = {}  # ego road -> list of oncoming lanes
        self._opp_sources: dict = {}  # oncoming lane -> _Source
        self._junction_sources: list[_Source] = []
        self._junction = None
        self._ego_wait = 0.0  # [s] the ego has stood at an unsignalled junction entry
        self._junction_state = "before"  # "before", "on", "after"
        self._ego_road = None
        self._populated = False
        self._roads_cache, self._roads_for = None, None  # the route's roads, for that route
        self._rj, self._rj_for = (None, None, None), None  # the route's junction, for that route
        self._connectors = frozenset(c for jn in world.layout.junctions
                                     for c in jn.connectors.values())

    # --- lifecycle (called by World / EtaEnv) -------------------------------------------

    def populate(self) -> None:
        """Place the initial cars, once the builder has set the route and spawned the ego."""
        w = self.world
        if self._populated or w.route is None or w.ego is None:
            return
        self._populated = True
        if not self.enabled:
            return
        if self.parked:
            self._park()
        self._update_chains()
        ego_s = {id(c): self._ego_s(c) for c in self._active}
        for ch in self._active:
            if self._removed(ch):
                continue
            e = ego_s[id(ch)]
            for k in list(range(1, ROAD_FRONT + 1)) + [-k for k in range(1, ROAD_BACK + 1)]:
                # The cars behind start at the ego's speed (CARLA spawns them at rest beside a
                # standing ego): one placed at the limit 15 m behind a standing ego cannot stop.
                self._spawn_on_chain(ch, e + k * ROAD_SPACING, check_ego=False,
                                     speed=None if k > 0 else float(w.ego.speed))

    def step(self) -> None:
        """Once per tick before the physics: spawn, remove, set target speeds."""
        w = self.world
        if not self.enabled or w.ego is None or w.route is None:
            return
        if not self._populated:
            self.populate()
        alive = set(map(id, w.road.vehicles))
        self.cars = [c for c in self.cars if id(c) in alive]
        self._update_chains()
        self._junction_mode()
        self._road_step()
        self._opposite_step()
        self._junction_step()

    # --- BackgroundManager messages --------------------------------------------------------

    def leave_space_in_front(self, space: float) -> None:
        """Move the ego-lane cars ahead so that the first is at least `space` ahead."""
        ch = self._ego_chain()
        if ch is None:
            return
        e = self._ego_s(ch)
        ahead = sorted(((s, c) for c, s in self._chain_cars(ch) if s > e), key=lambda t: t[0])
        prev = e + float(space) - ROAD_SPACING
        for s, c in ahead:
            new = max(s, prev + ROAD_SPACING)
            if new != s and not self._teleport(c, ch, new):
                self._remove(c)
                continue
            prev = new

    def set_extra_front_space(self, space: float) -> None:
        self.extra_front_space = float(space)

    def stop_front(self) -> None:
        """Cars ahead of the ego on its road stop (target speed 0, brake lights)."""
        self.front_stopped = True

    def start_front(self) -> None:
        """Cars stopped by stop_front drive again."""
        self.front_stopped = False

    def stop_back(self) -> None:
        """Cars behind the ego stop."""
        self.back_stopped = True

    def start_back(self) -> None:
        """Cars stopped by stop_back drive again."""
        self.back_stopped = False

    def remove_lane(self, lane: "LaneIndex") -> None:
        """Remove the cars of that lane (and its continuation on the route); spawn none there."""
        lane = tuple(lane)
        self.removed_lanes.add(lane)
        chains = [ch for ch in self.chains if lane in ch.offset]
        for c in list(self.cars):
            if c.lane_index == lane or any(c.lane_index in ch.offset for ch in chains):
                self._remove(c)

    def readd_lane(self, lane: "LaneIndex") -> None:
        """Spawn on that lane again."""
        self.removed_lanes.discard(tuple(lane))

    def set_opposite(self, enabled: bool, spacing: float | None = None) -> None:
        """Oncoming traffic on or off (off also removes the oncoming cars), optionally with a
        new spawn spacing."""
        self.opposite_enabled = bool(enabled)
        if spacing is not None:
            self.opposite_spacing = float(spacing)
        if not self.opposite_enabled:
            for c in [c for c in self.cars if c.role == "opposite"]:
                self._remove(c)

    def set_max_speed(self, speed: float | None) -> None:
        """Cap every background car's target speed [m/s]; None lifts the cap."""
        self.max_speed = None if speed is None else float(speed)
        for c in self.cars:
            c.target_speed = self._cap(c.target_speed)

    def clear_junction(self) -> None:
        """Remove the cars inside the route's next junction and on the ego's entry to it."""
        jn, entry, _ = self._route_junction()
        if jn is None:
            return
        ego_fwd = self._ego_forward()
        for c in list(self.cars):
            inside = (c.lane_index in jn.connectors.values()
                      or np.max(np.abs(c.position - jn.center)) < jn.radius)
            on_entry = (c.lane_index == entry and
                        float(np.dot(c.position - self.world.ego.position, ego_fwd)) > 0)
            if inside or on_entry:
                self._remove(c)

    def clear_ahead(self, lanes: list) -> None:
        """Remove the cars ahead of the ego on these lanes (an entry that is no junction's: a
        ramp and its acceleration lane, whose cars cannot change lane and would stand at its
        end)."""
        lanes = {tuple(li) for li in lanes}
        fwd = self._ego_forward()
        for c in list(self.cars):
            if c.lane_index in lanes and float(np.dot(c.position - self.world.ego.position,
                                                      fwd)) > 0:
                self._remove(c)

    def stop_entries(self) -> None:
        """Cars on the other entries of the route's next junction stop before it."""
        self.entries_stopped = True

    def remove_entries(self, lanes: list) -> None:
        """No junction source on these entry lanes."""
        lanes = {tuple(li) for li in lanes}
        self.removed_entries |= lanes
        for src in self._junction_sources:
            if src.lane in lanes:
                src.active = False
        for c in list(self.cars):
            if c.role == "junction" and c.lane_index in lanes:
                self._remove(c)

    def remove_exits(self, lanes: list) -> None:
        """No background cars on these exit lanes."""
        lanes = {tuple(li) for li in lanes}
        self.removed_exits |= lanes
        for c in list(self.cars):
            if c.lane_index in lanes:
                self._remove(c)

    def push_exits(self, distance: float) -> None:
        """Route-exit cars of the next junction move `distance` further along their lane."""
        for c in list(self.cars):
            if c.role != "exit" or c.lane is None:
                continue
            s = c.lane.local_coordinates(c.position)[0] + float(distance)
            if s > c.lane.length - c.LENGTH:
                self._remove(c)
                continue
            self._place(c, c.lane_index, s)

    def set_sources(self, enabled: bool) -> None:
        """Route and junction sources on or off."""
        self.sources_enabled = bool(enabled)

    # --- queries --------------------------------------------------------------------------

    @property
    def connectors(self) -> frozenset:
        """The lanes inside the layout's junctions."""
        return self._connectors

    def counts(self, lane: "LaneIndex") -> tuple[int, int]:
        """(ahead, behind) of the ego: road-mode cars on the background lane holding `lane`."""
        for ch in self.chains:
            if tuple(lane) in ch.offset:
                e = self._ego_s(ch)
                ss = [s for _, s in self._chain_cars(ch)]
                return sum(s > e for s in ss), sum(s <= e for s in ss)
        return 0, 0

    def target_speed(self, d: float, ahead: bool, limit: float, ego_speed: float) -> float:
        """Bench2Drive's speed rule [m/s] for a car `d` m ahead of (or behind) the ego."""
        extra = self.extra_front_space if ahead else 0.0
        rmin = RMIN_BASE + RADIUS_RATIO * ego_speed + extra
        rmax = RMAX_BASE + RADIUS_RATIO * ego_speed + extra
        if ahead:
            p = float(np.clip((rmax - d) / (rmax - rmin), 0.0, 1.0))
        else:
            p = float(min(1.0 + d / (rmax - rmin), 2.0))
        return self._cap(limit * p)

    # --- road mode ------------------------------------------------------------------------

    def _cap(self, v: float) -> float:
        v = min(float(v), SPEED_CAP)
        if self.max_speed is not None:
            v = min(v, self.max_speed)
        return max(v, 0.0)

    def _route_roads(self) -> list:
        if self._roads_for is self.world.route:
            return self._roads_cache
        roads = []
        for leg in self.world.route.legs:
            if not roads or roads[-1] != leg.lane[:2]:
                roads.append(leg.lane[:2])
        self._roads_cache, self._roads_for = roads, self.world.route
        return roads

    def _build_chain(self, start) -> _Chain:
        net, lay = self.world.layout.network, self.world.layout
        roads = self._route_roads()
        lanes = [start]

        def step(cur, forward: bool):
            a, b, _ = cur
            ln = lay.lane(cur)
            here = ln.position(ln.length, 0) if forward else ln.position(0, 0)
            k = roads.index((a, b)) if (a, b) in roads else -1
            cands = []
            if k >= 0 and 0 <= k + (1 if forward else -1) < len(roads):
                cands.append(roads[k + (1 if forward else -1)])
            if forward:
                cands += [(b, c) for c in net.graph.get(b, {})]
            else:
                cands += [(f, a) for f, to in net.graph.items() if a in to]
            for road in cands:
                for j, other in enumerate(net.graph[road[0]][road[1]]):
                    li = (road[0], road[1], j)
                    if li in lanes or (li in self._connectors and (li[:2] not in roads)):
                        continue
                    there = other.position(0, 0) if forward else other.position(other.length, 0)
                    if np.linalg.norm(there - here) < CONNECT_TOL:
                        return li
            return None

        cur = start
        while (nxt := step(cur, True)) is not None:
            lanes.append(nxt)
            cur = nxt
        cur = start
        while (prv := step(cur, False)) is not None:
            lanes.insert(0, prv)
            cur = prv
        return _Chain(lay, lanes)

    def _update_chains(self) -> None:
        ego = self.world.ego
        li = ego.lane_index
        if li is None or li in self._connectors:
            return
        road = li[:2]
        parking = tuple(self.world.layout.notes.get("parking", ("", "")))[:2]
        if road == parking:  # a parking strip carries no traffic: the route's first road does
            if self._ego_road is not None:
                return
            road = next((r for r in self._route_roads() if r != parking), None)
            if road is None:
                return
        if road == self._ego_road or road not in self._route_roads():
            return  # the same road, or off the route (overtaking through the oncoming lane)
        self._ego_road = road
        net = self.world.layout.network
        active = []
        for j in range(len(net.graph[road[0]][road[1]])):
            lane = (road[0], road[1], j)
            ch = next((c for c in self.chains if lane in c.offset), None)
            if ch is None:
                ch = self._build_chain(lane)
                self.chains.append(ch)
            if ch not in active:
                active.append(ch)
        self._active = active

    def _ego_chain(self) -> _Chain | None:
        li = self.world.ego.lane_index
        for ch in self._active:
            if li in ch.offset:
                return ch
        return self._active[0] if self._active else None

    def _ego_s(self, ch: _Chain) -> float:
        ego = self.world.ego
        s = ch.s_of(ego)
        if s is not None:
            return s
        return ch.project(ego.position, ego.lane_index[:2] if ego.lane_index else None)

    def _ego_forward(self) -> np.ndarray:
        h = self.world.ego.heading
        return np.array([np.cos(h), np.sin(h)])

    def _removed(self, ch: _Chain) -> bool:
        return any(li in self.removed_lanes for li in ch.lanes)

    def _chain_cars(self, ch: _Chain):
        """(car, chain s) of the road-mode cars on a chain's lanes."""
        out = []
        for c in self.cars:
            if c.role in ("road", "exit"):
                s = ch.s_of(c)
                if s is not None:
                    out.append((c, s))
        return out

    def _room(self, lane, s: float, clear: float = SPAWN_CLEAR,
              ego_min: float = SOURCE_MIN_EGO) -> bool:
        """Is there room for a car at `s` on `lane`: nothing on that lane within `clear` [m],
        and the ego at least `ego_min` [m] away?"""
        w = self.world
        ln = w.layout.lane(lane)
        pos = ln.position(s, 0.0)
        half = ln.width_at(s) / 2
        if np.linalg.norm(w.ego.position - pos) < ego_min:
            return False
        pts = [v.position for v in w.road.vehicles if v is not w.ego] + [
            o.position for o in w.road.objects] + [wk.position for wk in w.walkers]
        for p in pts:
            if abs(p[0] - pos[0]) > clear + 4.0 or abs(p[1] - pos[1]) > clear + 4.0:
                continue
            sv, rv = ln.local_coordinates(p)
            if abs(rv) < half + 1.0 and abs(sv - s) < clear:
                return False
        return True

    def _new_car(self, lane, s: float, speed: float, route, role: str) -> BackgroundCar | None:
        w = self.world
        ln = w.layout.lane(lane)
        if s < BackgroundCar.LENGTH / 2 or s > ln.length - BackgroundCar.LENGTH / 2:
            return None
        c = w.add_car(lane, s, speed, route=route, target_speed=speed, cls=BackgroundCar)
        c.speed = min(float(c.speed), safe_speed(c))
        c.role = role
        c.connectors = self._connectors
        self.cars.append(c)
        return c

    def _spawn_on_chain(self, ch: _Chain, s: float, check_ego: bool = True,
                        speed: float | None = None):
        loc = ch.locate(s)
        if loc is None:
            return None
        lane, ls = loc
        if lane in self._connectors or lane in self.removed_lanes or lane in self.removed_exits:
            return None
        if not self._room(lane, ls, ego_min=SOURCE_MIN_EGO if check_ego else 10.0):
            return None
        k = ch.lanes.index(lane)
        limit = self.world.layout.lane(lane).speed_limit or 13.9
        v = self._cap(limit) if speed is None else min(float(speed), self._cap(limit))
        return self._new_car(lane, ls, v, ch.lanes[k:], "road")

    def _road_step(self) -> None:
        w = self.world
        ego = w.ego
        v_ego = max(float(ego.speed), 0.0)
        limit = (ego.lane.speed_limit if ego.lane is not None else None) or 13.9
        fwd = self._ego_forward()
        seen = set()
        for ch in self._active:
            e = self._ego_s(ch)
            cars = self._chain_cars(ch)
            for c, s in cars:
                if c.role == "exit":  # junction-mode cars on a route exit: speed rule only
                    d = 0.0 if self._past_junction(c) else abs(s - e)
                    c.target_speed = self.target_speed(d, s > e, limit, v_ego)
                    c.hold = self.front_stopped and s > e
                    seen.add(id(c))
            cars = [(c, s) for c, s in cars if c.role == "road"]
            ahead = sorted([(s, c) for c, s in cars if s > e], key=lambda t: t[0])
            behind = sorted([(s, c) for c, s in cars if s <= e], key=lambda t: -t[0])
            for s, c in ahead[ROAD_FRONT:]:
                self._remove(c)  # surplus front car
            ahead = ahead[:ROAD_FRONT]
            # Far behind: gone (beyond the source, which sits Rmax behind the ego).
            far = max(BEHIND_DELETE, RMAX_BASE + RADIUS_RATIO * v_ego + ROAD_SPACING)
            for s, c in behind:
                if e - s > far:
                    self._remove(c)
            behind = [(s, c) for s, c in behind if e - s <= far]
            for s, c in ahead:
                # Inside a junction, or past it while the ego has not crossed it yet, a car
                # drives at the limit: standing there, its queue would back up into the box
                # and hold every other entry.
                d = 0.0 if self._past_junction(c) else s - e
                c.target_speed = self.target_speed(d, True, limit, v_ego)
                c.hold = self.front_stopped
                seen.add(id(c))
            for s, c in behind:
                c.target_speed = self.target_speed(e - s, False, limit, v_ego)
                c.hold = self.back_stopped
                seen.add(id(c))
            # The source behind.
            if not self.sources_enabled or self._removed(ch):
                continue
            if len(ahead) + len(behind) >= ROAD_MAX_PER_LANE:
                continue
            src = self._road_sources.get(id(ch))
            rmax = RMAX_BASE + RADIUS_RATIO * v_ego
            s_src = max(e - rmax, BackgroundCar.LENGTH / 2)
            if e - s_src < SOURCE_MIN_EGO:
                continue
            if src is None:
                src = self._road_sources[id(ch)] = _Source("road", ch.lanes[0], chain=ch)
            src.s = s_src
            last_s = None if src.last is None or src.last not in self.cars else ch.s_of(src.last)
            if last_s is not None and abs(last_s - s_src) <= ROAD_SPACING:
                continue
            c = self._spawn_on_chain(ch, s_src)
            if c is not None:
                c.target_speed = self.target_speed(e - s_src, False, limit, v_ego)
                src.last = c
        # Road cars of lanes the ego has left: drive on, gone once far behind.
        for c in list(self.cars):
            if c.role in ("road", "exit") and id(c) not in seen:
                c.hold = False
                if float(np.dot(c.position - ego.position, fwd)) < -BEHIND_DELETE:
                    self._remove(c)

    # --- oncoming traffic -----------------------------------------------------------------

    def _opposite_lanes(self, road) -> list:
        if road in self._opp:
            return self._opp[road]
        lay = self.world.layout
        net = lay.network
        ref = lay.lane((road[0], road[1], 0))
        p, h = ref.position(ref.length / 2, 0), ref.heading_at(ref.length / 2)
        n = len(net.graph[road[0]][road[1]])
        out = []
        for a, tos in net.graph.items():
            for b, lanes in tos.items():
                if (a, b) == road:
                    continue
                for j, ln in enumerate(lanes):
                    li = (a, b, j)
                    if li in self._connectors:
                        continue
                    s, r = ln.local_coordinates(p)
                    if not (0.0 <= s <= ln.length) or abs(r) > (n + 3) * 3.5:
                        continue
                    dh = abs((ln.heading_at(s) - h + np.pi) % (2 * np.pi) - np.pi)
                    lat = ref.local_coordinates(ln.position(s, 0))[1]
                    if dh > np.radians(150) and lat < 0:
                        out.append(li)
        self._opp[road] = out
        return out

    def _opposite_step(self) -> None:
        w = self.world
        ego = w.ego
        fwd = self._ego_forward()
        for c in list(self.cars):
            if c.role == "opposite" and float(np.dot(c.position - ego.position, fwd)) < -OPP_AHEAD:
                self._remove(c)
        if not self.opposite_enabled or not self.sources_enabled or self._ego_road is None:
            return
        lanes = [li for li in self._opposite_lanes(self._ego_road) if li not in self.removed_lanes]
        if not lanes:
            return
        s_route = w.ego_progress + OPP_AHEAD
        if w.junction_s is not None and w.ego_progress < w.junction_s:
            s_route = min(s_route, w.junction_s)
        s_route = min(s_route, w.route.length)
        point = w.route.point_at(s_route)
        for li in lanes:
            ln = w.layout.lane(li)
            s = float(np.clip(ln.local_coordinates(point)[0], BackgroundCar.LENGTH / 2,
                              ln.length - BackgroundCar.LENGTH / 2))
            src = self._opp_sources.get(li)
            if src is None:
                src = self._opp_sources[li] = _Source("opposite", li)
            src.s = s
            pos = ln.position(s, 0.0)
            if src.last is not None and src.last in self.cars and \
                    np.linalg.norm(src.last.position - pos) <= self.opposite_spacing:
                continue
            if not self._room(li, s):
                continue
            c = self._new_car(li, s, self._cap(ln.speed_limit or 13.9), [li], "opposite")
            if c is not None:
                c.ignore_signals = True
                src.last = c

    # --- junction mode --------------------------------------------------------------------

    def _past_junction(self, c) -> bool:
        if c.lane_index in self._connectors:
            return True
        jn = self._junction
        return self._junction_state == "on" and jn is not None and \
            c.lane_index in jn.exits.values()

    def _route_junction(self):
        """(junction, route entry lane, route exit lane) of the route's first junction."""
        if self._rj_for is self.world.route:
            return self._rj
        self._rj_for = self.world.route
        self._rj = self._find_route_junction()
        return self._rj

    def _find_route_junction(self):
        w = self.world
        legs = [leg.lane for leg in w.route.legs]
        for jn in w.layout.junctions:
            for (k, m), con in jn.connectors.items():
                if con in legs:
                    return jn, jn.approaches.get(k), jn.exits.get(m)
        return None, None, None

    def _junction_mode(self) -> None:
        w = self.world
        if self._junction_state == "before" and w.junction_s is not None:
            if w.ego_progress >= w.junction_s - (JUNCTION_BASE + JUNCTION_RATIO * w.ego.speed):
                self._start_junction()
        elif self._junction_state == "on":
            jn = self._junction
            if (w.ego.lane_index not in self._connectors and
                    np.max(np.abs(w.ego.position - jn.center)) > jn.radius and
                    w.ego_progress > w.junction_s):
                self._junction_state = "after"
                for c in self.cars:
                    if c.role == "exit":  # back in road mode: they are the cars ahead now
                        c.role = "road"

    def _start_junction(self) -> None:
        jn, entry, exit_ = self._route_junction()
        if jn is None:
            self._junction_state = "after"
            return
        self._junction = jn
        self._junction_state = "on"
        lay, rng = self.world.layout, self.world.rng
        for k in sorted(jn.approaches):
            li = jn.approaches[k]
            if li == entry:
                continue
            ln = lay.lane(li)
            s = max(ln.length - JUNCTION_SOURCE_DIST, BackgroundCar.LENGTH / 2)
            active = float(rng.uniform(0.0, 1.0)) < JUNCTION_ACTIVE_P
            if ln.length - s < JUNCTION_SOURCE_MIN:
                continue
            exits = [(m, con) for (kk, m), con in sorted(jn.connectors.items()) if kk == k]
            self._junction_sources.append(_Source("junction", li, s, active=active,
                                                  route=exits))
        if exit_ is not None and self.sources_enabled:
            ch = next((c for c in self.chains if exit_ in c.offset), None)
            if ch is None:
                ch = self._build_chain(exit_)
                self.chains.append(ch)
            ln = lay.lane(exit_)
            for d in JUNCTION_EXIT_CARS:
                if exit_ in self.removed_exits or exit_ in self.removed_lanes or d > ln.length - 3:
                    continue
                if self._room(exit_, d):
                    self._new_car(exit_, d, self._cap(ln.speed_limit or 13.9),
                                      ch.lanes[ch.lanes.index(exit_):], "exit")

    def _junction_step(self) -> None:
        jn = self._junction or self._route_junction()[0]
        if jn is None:
            return
        w = self.world
        lay = w.layout
        box_busy = self._box_busy(jn)
        approaches = set(jn.approaches.values())
        for c in self.cars:
            if c.lane_index in approaches and c.role != "opposite":
                c.hold_at_end = (self.entries_stopped and c.role == "junction") or box_busy(c)
            else:
                c.hold_at_end = False
        if self._junction_state != "on" or not self.sources_enabled:
            return
        for src in self._junction_sources:
            src.spawned = [c for c in src.spawned if c in self.cars]
            if not src.active or src.lane in self.removed_entries or src.lane in self.removed_lanes:
                continue
            if len(src.spawned) >= JUNCTION_MAX_ALIVE:
                continue
            ln = lay.lane(src.lane)
            pos = ln.position(src.s, 0.0)
            if src.last is not None and src.last in self.cars and \
                    np.linalg.norm(src.last.position - pos) <= JUNCTION_SPAWN_DIST:
                continue
            exits = [(m, con) for m, con in src.route if jn.exits[m] not in self.removed_exits
                     and jn.exits[m] not in self.removed_lanes]
            if not exits or not self._room(src.lane, src.s):
                continue
            m, con = exits[min(int(w.rng.uniform(0.0, 1.0) * len(exits)), len(exits) - 1)]
            c = self._new_car(src.lane, src.s, self._cap(ln.speed_limit or 11.0),
                              [src.lane, con, jn.exits[m]], "junction")
            if c is not None:
                c.hold_at_end = self.entries_stopped
                c.source = src
                src.last = c
                src.spawned.append(c)

    def _box_busy(self, jn):
        """A test for a car at an entry: is a car from another entry (or the ego) in the box?
        Background cars enter one stream at a time, a stand-in for Traffic Manager's
        collision avoidance (cars of the same entry follow one another in)."""
        w = self.world
        inside = [v for v in w.road.vehicles
                  if np.max(np.abs(v.position - jn.center)) < jn.radius + 1.0]
        # An ego that has stood at an unsignalled entry for EGO_CLAIM_S has its turn next
        # (first come, first served, as at an all-way stop).
        ego = w.ego
        waiting = (ego.speed < 0.5 and ego.lane_index in jn.approaches.values() and
                   ego.lane_index not in {li for tl in w.lights for li, _ in tl.lanes} and
                   ego.lane.length - ego.lane.local_coordinates(ego.position)[0] < 12.0)
        self._ego_wait = self._ego_wait + DT if waiting else 0.0
        if self._ego_wait >= EGO_CLAIM_S:
            inside.append(ego)

        def busy(car) -> bool:
            node = car.lane_index[1]  # the approach's end node, where its connectors start
            return any(v is not car and (v.lane_index is None or v.lane_index[0] != node)
                       for v in inside)

        return busy

    # --- parked cars ----------------------------------------------------------------------

    def _park(self) -> None:
        w = self.world
        lane_idx = w.layout.notes.get("parking")
        if lane_idx is None:
            return
        ln = w.layout.lane(lane_idx)
        others = [v.position for v in w.road.vehicles] + [o.position for o in w.road.objects]
        for wk in w.walkers:
            others += list(wk.path)
        others = np.array(others).reshape(-1, 2)
        route = w.route.points
        length, width = 4.6 * PARK_SCALE, 1.9 * PARK_SCALE
        s = PARK_SLOT / 2
        while s <= ln.length - PARK_SLOT / 2:
            p = ln.position(s, 0.0)
            near_actor = len(others) and np.min(np.linalg.norm(others - p, axis=1)) < PARK_CLEAR
            on_route = np.min(np.linalg.norm(route - p, axis=1)) < ln.width_at(s) / 2 + width
            if not near_actor and not on_route:
                prop = w.add_prop("parked", p, ln.heading_at(s), length=length, width=width)
                prop.role = "parked"
            s += PARK_SLOT

    # --- helpers --------------------------------------------------------------------------

    def _remove(self, c) -> None:
        vs = self.world.road.vehicles
        if c in vs:
            vs.remove(c)
        if c in self.cars:
            self.cars.remove(c)

    def _place(self, c, lane, s: float) -> None:
        ln = self.world.layout.lane(lane)
        c.position = ln.position(s, 0.0)
        c.heading = ln.heading_at(s)
        c.lane_index = lane
        c.lane = ln

    def _teleport(self, c, ch: _Chain, s: float) -> bool:
        loc = ch.locate(s)
        if loc is None or loc[0] in self._connectors or loc[1] > self.world.layout.lane(
                loc[0]).length - c.LENGTH / 2:
            return False
        self._place(c, loc[0], loc[1])
        c.target_lane_index = loc[0]
        if c.route:
            c.route = ch.lanes[ch.lanes.index(loc[0]):]
        return True
