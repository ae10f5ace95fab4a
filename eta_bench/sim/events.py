"""Per-tick event detection in the simulation, by Bench2Drive's rules (see scoring.md)."""
from __future__ import annotations

import numpy as np

from eta_bench.record import DT, Event, EventKind, Termination
from eta_bench.sim import actors as ac
from eta_bench.sim.physics import Physics
from eta_bench.sim.world import World

# Rule constants (scoring.md).
COLLISION_SAME_ACTOR_S = 5.0  # [s] the same actor within this time counts once
COLLISION_SAME_PLACE_M = 5.0  # [m] a collision this close to the previous one counts once
STANDSTILL = 0.1  # [m/s] below this the ego is standing (collisions are not its fault)
BLOCKED_S = 60.0  # [s] ActorBlockedTest (spec R4), off while a ScenarioTimeout runs
TICK_CAP = 4000  # [ticks] at 20 Hz; the route ends as Failed - TickRuntime after this many (R3)
ROUTE_TIMEOUT_MIN = 300.0  # [s] route timeout (R2): this, plus for every metre advanced ...
ROUTE_TIMEOUT_SPEED_SHARE = 0.10  # ... 1 / (this share of the lane's speed limit) seconds
DEVIATION_M = 30.0  # [m] hard route deviation
DEVIATION_SOFT_M = 15.0  # [m]
DEVIATION_SOFT_SHARE = 0.30  # share of the route driven beyond the soft distance
OFF_LANE_MARGIN = 0.5  # [m] beyond the lane half-width
WRONG_WAY_ANGLE = np.radians(120.0)  # [rad] heading this far from a lane's is against it (CARLA's)
REACHED_RC = 99.0  # [%]
REACHED_DIST = 10.0  # [m] to the last route point
STOP_ZONE_BEFORE = 6.0  # [m] stop-sign zone before the line (ego front bumper)
STOP_ZONE_AFTER = 1.0  # [m] and past it
EV_BLOCK_AHEAD = 25.0  # [m] ego this close ahead of an emergency vehicle in its lane blocks it
EV_BLOCK_S = 4.0  # [s] accumulated blocking time that makes a failure to yield

PEDESTRIAN_KINDS = {"pedestrian"}
VEHICLE_KINDS = {"vehicle", "emergency", "parked", "accident", "bicycle", "door"}


def collision_kind(kind: str) -> EventKind:
    if kind in PEDESTRIAN_KINDS:
        return EventKind.COLLISION_PEDESTRIAN
    if kind in VEHICLE_KINDS:
        return EventKind.COLLISION_VEHICLE
    return EventKind.COLLISION_LAYOUT


class EventMonitor:
    """Watches the ego each tick; yields typed events and, eventually, a termination.

    `physics` gives the ego's contacts of each tick. `time_limit`: a fixed route timeout [s];
    None: Bench2Drive's (R2), 300 s plus the time the route advanced so far allows at 10 % of
    the speed limit. `scenario_timeout`: the route's type has a ScenarioTimeout (R11), which
    then runs while the ego's progress is inside `world.scenario_zone`.
    """

    def __init__(self, world: World, physics: Physics, time_limit: float | None = None,
                 scenario_timeout: bool = False):
        self.w = world
        self.physics = physics
        self.events: list[Event] = []
        self.progress_idx = 0
        self.last_collision: dict[int, float] = {}  # actor id -> time
        self.last_collision_pos: np.ndarray | None = None
        self.standstill_t = 0.0
        self.far_dist = 0.0  # [m] driven more than DEVIATION_SOFT_M from the route
        self.prev_pos = world.ego.position.copy()
        self.light_done: set[tuple[int, int]] = set()
        self.stop_state: dict[int, dict] = {}
        self.ev_block: dict[int, float] = {}
        self.ev_done: set[int] = set()
        self.zone_t = 0.0
        self.zone_done = False
        self.fixed_limit = time_limit is not None
        self.time_limit = float(time_limit) if self.fixed_limit else ROUTE_TIMEOUT_MIN  # [s]
        self.has_scenario_timeout = scenario_timeout
        self.termination: Termination | None = None
        self.off_route = False
        self._rear_s: dict[tuple[int, int], float] = {}

    @property
    def progress(self) -> float:
        return float(self.w.route.s[self.progress_idx])

    def _emit(self, kind: EventKind, detail: str = "", other=None) -> None:
        e = self.w.ego
        self.events.append(Event(self.w.tick, kind, float(e.position[0]), float(e.position[1]),
                                 detail, getattr(other, "actor_id", None),
                                 ac.actor_kind(other) if other is not None else None))

    def update(self) -> Termination | None:
        """Check everything after a physics tick. Returns a termination when the route ends."""
        w, ego = self.w, self.w.ego
        self._route_progress()
        self._collisions()
        self._lights()
        self._stop_signs()
        self._off_route()
        self._emergency()
        self._scenario_zone()
        step = float(np.linalg.norm(ego.position - self.prev_pos))
        self.prev_pos = ego.position.copy()
        # Route deviation.
        d = self._route_distance()
        if d > DEVIATION_SOFT_M:
            self.far_dist += step
        if d >= DEVIATION_M or self.far_dist > DEVIATION_SOFT_SHARE * w.route.length:
            self._emit(EventKind.ROUTE_DEVIATION, f"Agent deviated from the route at {self._xy()}")
            return self._end(Termination.ROUTE_DEVIATION)
        # Reached.
        rc = 100.0 * self.progress / w.route.length
        if rc > REACHED_RC and np.linalg.norm(ego.position - w.route.points[-1]) < REACHED_DIST:
            self.progress_idx = len(w.route.s) - 1
            return self._end(Termination.REACHED)
        # Blocked: off (its timer held at 0) while a ScenarioTimeout runs.
        moving = ego.speed >= STANDSTILL or self.scenario_timeout_running
        self.standstill_t = 0.0 if moving else self.standstill_t + DT
        if self.standstill_t > BLOCKED_S:
            self._emit(EventKind.BLOCKED, f"Agent got blocked at {self._xy()}")
            return self._end(Termination.BLOCKED)
        if w.time >= self.time_limit:
            self._emit(EventKind.ROUTE_TIMEOUT, "Route timeout.")
            return self._end(Termination.ROUTE_TIMEOUT)
        if w.tick >= TICK_CAP:
            return self._end(Termination.TICK_RUNTIME)
        return None

    def _end(self, t: Termination) -> Termination:
        self.termination = t
        return t

    def _xy(self) -> str:
        p = self.w.ego.position
        return f"(x={p[0]:.1f}, y={p[1]:.1f}, z=0.0)"

    @property
    def scenario_timeout_running(self) -> bool:
        """The route's ScenarioTimeout runs: its type has one, it has not fired, and the ego is
        between the scenario's trigger and its end (`world.scenario_zone`)."""
        z = self.w.scenario_zone
        return (self.has_scenario_timeout and z is not None and not self.zone_done
                and z[0] <= self.progress < z[1])

    def _route_progress(self) -> None:
        r, ego = self.w.route, self.w.ego
        p = ego.position
        i = self.progress_idx
        # A route point is passed once the ego is beyond it; look at most 2 points ahead.
        for j in (i + 1, i + 2):
            if j < len(r.s) and np.dot(p - r.points[j], r.forward[j]) > 0:
                self.progress_idx = j
        if not self.fixed_limit and self.progress_idx > i:
            limit = getattr(ego.lane, "speed_limit", None) or 13.9  # [m/s]
            advanced = float(r.s[self.progress_idx] - r.s[i])
            self.time_limit += advanced / (ROUTE_TIMEOUT_SPEED_SHARE * limit)
        self.w.ego_progress = self.progress

    def _route_distance(self) -> float:
        r, p = self.w.route, self.w.ego.position
        i0, i1 = max(0, self.progress_idx - 5), min(len(r.s), self.progress_idx + 40)
        return float(np.min(np.linalg.norm(r.points[i0:i1] - p, axis=1)))

    def _collisions(self) -> None:
        """The ego's contacts of this tick (from the physics), by CollisionTest's rules (R5)."""
        w, ego = self.w, self.w.ego
        for c in self.physics.contacts:
            a = c.actor
            aid = a.actor_id
            last = self.last_collision.get(aid)
            self.last_collision[aid] = w.time
            if last is not None and w.time - last < COLLISION_SAME_ACTOR_S:
                continue
            if c.ego_speed < STANDSTILL:
                continue  # hit while standing: not the ego's fault
            if (self.last_collision_pos is not None and
                    np.linalg.norm(ego.position - self.last_collision_pos) < COLLISION_SAME_PLACE_M):
                continue
            self.last_collision_pos = ego.position.copy()
            kind = collision_kind(ac.actor_kind(a))
            self._emit(kind, f"Agent collided against object with type={ac.actor_kind(a)} and "
                             f"id={aid} at {self._xy()}", a)

    def _lane_coords(self, lane_idx, pos) -> tuple[float, float]:
        return self.w.layout.lane(lane_idx).local_coordinates(pos)

    def _lights(self) -> None:
        ego = self.w.ego
        rear = ego.position - 0.5 * ego.LENGTH * np.array([np.cos(ego.heading), np.sin(ego.heading)])
        for tl in self.w.lights:
            for k, (lane_idx, line) in enumerate(tl.lanes):
                key = (tl.light_id, k)
                s, lat = self._lane_coords(lane_idx, rear)
                lane = self.w.layout.lane(lane_idx)
                prev = self._rear_s.get(key)
                # A car cutting the corner still crosses the line: a metre of slack.
                on = abs(lat) < lane.width_at(s) / 2 + 1.0
                self._rear_s[key] = s if on else None
                if key in self.light_done or prev is None or not on:
                    continue
                if prev < line <= s:
                    self.light_done.add(key)
                    if tl.state(self.w.time) == "red":
                        self._emit(EventKind.RED_LIGHT,
                                   f"Agent ran a red light {tl.light_id} at {self._xy()}")

    def _stop_signs(self) -> None:
        ego = self.w.ego
        front = ego.position + 0.5 * ego.LENGTH * np.array([np.cos(ego.heading), np.sin(ego.heading)])
        for i, ss in enumerate(self.w.stop_signs):
            st = self.stop_state.setdefault(i, {"inside": False, "stopped": False, "done": False})
            if st["done"]:
                continue
            s, lat = self._lane_coords(ss.lane, front)
            lane = self.w.layout.lane(ss.lane)
            inside = (ss.s - STOP_ZONE_BEFORE <= s <= ss.s + STOP_ZONE_AFTER
                      and abs(lat) < lane.width_at(s) / 2 + 1.0)
            if inside and ego.speed < STANDSTILL:
                st["stopped"] = True
            if st["inside"] and not inside:
                st["done"] = True
                if s > ss.s and not st["stopped"]:
                    self._emit(EventKind.STOP_SIGN, f"Agent ran a stop sign {i} at {self._xy()}")
            st["inside"] = inside

    def _off_route(self) -> None:
        ego, net = self.w.ego, self.w.layout.network
        # As in the CARLA leaderboard, lanes are not checked inside junctions.
        for jn in self.w.layout.junctions:
            if np.all(np.abs(ego.position - jn.center) <= jn.radius):
                self.off_route = False
                return
        lanes = list(self.w.route_lanes)
        if self.w.two_ways:
            lanes += [(b, a, i) for (a, b, _) in self.w.route_lanes
                      for i in range(len(net.graph.get(b, {}).get(a, [])))]
        off = True
        for li in lanes:
            lane = net.get_lane(li)
            s, lat = lane.local_coordinates(ego.position)
            if -1.0 <= s <= lane.length + 1.0 and abs(lat) <= lane.width_at(s) / 2 + OFF_LANE_MARGIN:
                # Against the lane's direction is off too, except where the oncoming lane is the task.
                turn = (ego.heading - lane.heading_at(s) + np.pi) % (2 * np.pi) - np.pi
                if self.w.two_ways or abs(turn) <= WRONG_WAY_ANGLE:
                    off = False
                    break
        self.off_route = off

    def _emergency(self) -> None:
        ego = self.w.ego
        f = np.array([np.cos(ego.heading), np.sin(ego.heading)])
        for ev in self.w.emergency:
            if ev.actor_id in self.ev_done or ev not in self.w.road.vehicles:
                continue
            d = ego.position - ev.position
            fe = np.array([np.cos(ev.heading), np.sin(ev.heading)])
            ahead = float(np.dot(d, fe))
            lateral = abs(float(fe[0] * d[1] - fe[1] * d[0]))
            if 0 < ahead < EV_BLOCK_AHEAD and lateral < 2.0 and np.dot(f, fe) > 0.5:
                self.ev_block[ev.actor_id] = self.ev_block.get(ev.actor_id, 0.0) + DT
                if self.ev_block[ev.actor_id] > EV_BLOCK_S:
                    self.ev_done.add(ev.actor_id)
                    self._emit(EventKind.YIELD_EMERGENCY,
                               f"Agent failed to yield to an emergency vehicle at {self._xy()}", ev)

    def _scenario_zone(self) -> None:
        if self.scenario_timeout_running:
            self.zone_t += DT
            if self.zone_t > self.w.scenario_timeout:
                self.zone_done = True
                self._emit(EventKind.SCENARIO_TIMEOUT, f"Agent timed out a scenario at {self._xy()}")
