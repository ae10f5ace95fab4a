"""Actors highway-env lacks, and traffic that obeys lights, all with speeds clamped at 0."""
from __future__ import annotations

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from eta_bench.sim import scene as sc

COLORS = {
    "vehicle": (60, 90, 170),
    "ego": (200, 200, 40),
    "emergency": (230, 60, 40),
    "parked": (110, 110, 130),
    "cone": (255, 130, 20),
    "debris": (90, 70, 50),
    "pedestrian": (220, 80, 170),
    "bicycle": (40, 180, 180),
    "door": (140, 140, 160),
    "accident": (150, 40, 40),
}
HEIGHTS = {"vehicle": 1.5, "emergency": 2.2, "parked": 1.5, "cone": 0.8, "debris": 0.5,
           "pedestrian": 1.8, "bicycle": 1.6, "door": 1.2, "accident": 1.5, "ego": 1.5}


def local_lane_index(vehicle):
    """The closest lane among the vehicle's current road, its neighbours and the roads that
    follow it; highway-env's own lookup scans every lane of the map for every vehicle every
    tick (the cost that grows with the map). Falls back to the full scan when the vehicle is
    far from all of those (off the road, or just placed)."""
    road = vehicle.road
    net = road.network
    cur = vehicle.lane_index
    if cur is None:
        return net.get_closest_lane_index(vehicle.position, vehicle.heading)
    a, b, _ = cur
    cands = [(a, b, i) for i in range(len(net.graph[a][b]))]
    for c, lanes in net.graph.get(b, {}).items():
        cands += [(b, c, i) for i in range(len(lanes))]
    best, best_d = None, np.inf
    for li in cands:
        d = net.get_lane(li).distance_with_heading(vehicle.position, vehicle.heading)
        if d < best_d:
            best, best_d = li, d
    if best_d > 4.0:
        return net.get_closest_lane_index(vehicle.position, vehicle.heading)
    return best


def _update_lane(vehicle) -> None:
    vehicle.lane_index = local_lane_index(vehicle)
    vehicle.lane = vehicle.road.network.get_lane(vehicle.lane_index)


class EgoVehicle(Vehicle):
    """The agent's car: highway-env's kinematic bicycle; collisions are ours to record."""

    def __init__(self, road, position, heading=0.0, speed=0.0):
        super().__init__(road, position, heading, speed)
        # highway-env's collision freezes the car and ends stock episodes; Bench2Drive keeps
        # driving. So highway-env does not test the ego: eta_bench.sim.physics makes its
        # contacts solid and the event monitor records them.
        self.collidable = False
        self.kind = "ego"
        self.actor_id = 0

    def step(self, dt: float) -> None:
        super().step(dt)
        self.speed = max(self.speed, 0.0)  # braking never reverses the car

    def on_state_update(self) -> None:
        if self.road:
            _update_lane(self)


class TrafficCar(IDMVehicle):
    """Background traffic: highway-env's IDM/MOBIL, plus red lights and stop lines as leaders."""

    kind = "vehicle"

    def __init__(self, road, position, heading=0.0, speed=0.0, target_lane_index=None,
                 target_speed=None, route=None, enable_lane_change=True, timer=None):
        super().__init__(road, position, heading, speed, target_lane_index, target_speed, route,
                         enable_lane_change, timer)
        self.actor_id = -1
        self.signals = None  # set by the world: callable(vehicle) -> distance to a stop, or None
        self.ignore_signals = False
        self.finished = False
        self.hand_brake = False  # True: a solid body that never moves (eta_bench.sim.physics)

    def act(self, action=None):
        if self.crashed:
            return
        super().act(action)
        if self.signals is not None and not self.ignore_signals:
            gap = self.signals(self)
            if gap is not None:
                # IDM towards a standing virtual leader at the stop line.
                s0, tau = 2.0, 1.0
                v = max(self.speed, 0.0)
                ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
                d_star = s0 + v * tau + v * v / (2 * np.sqrt(ab))
                acc = self.COMFORT_ACC_MAX * (1 - (d_star / max(gap, 0.1)) ** 2)
                self.action["acceleration"] = float(
                    np.clip(min(self.action["acceleration"], acc), -self.ACC_MAX, self.ACC_MAX))

    def step(self, dt: float) -> None:
        if self.hand_brake:
            self.speed = 0.0
            return
        super().step(dt)
        self.speed = max(self.speed, 0.0)

    def on_state_update(self) -> None:
        if self.road:
            _update_lane(self)


class EmergencyVehicle(TrafficCar):
    """Fast vehicle approaching from behind in the ego's lane; it never changes lane itself
    and, unlike traffic, is not held to the lane's speed limit."""

    kind = "emergency"
    COMFORT_ACC_MAX = 4.0
    DISTANCE_WANTED = 8.0  # [m] it closes in on whoever blocks it
    TIME_WANTED = 0.5  # [s]
    LENGTH = 6.0
    WIDTH = 2.2

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        if ego_vehicle is not self:
            return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        acc = self.COMFORT_ACC_MAX * (1 - (max(self.speed, 0) / max(self.target_speed, 0.1)) ** 4)
        if front_vehicle is not None:
            gap = self.lane_distance_to(front_vehicle)
            acc -= self.COMFORT_ACC_MAX * (self.desired_gap(self, front_vehicle) / max(gap, 0.1)) ** 2
        return acc


class StaticProp(Obstacle):
    """A static object: parked car, cone, accident car, an open door (solid), debris (flat)."""

    def __init__(self, road, position, heading=0.0, kind="cone", length=None, width=None):
        size = {"cone": (0.5, 0.5), "parked": (4.6, 1.9), "accident": (4.6, 1.9),
                "debris": (1.2, 1.2), "door": (1.0, 0.2)}.get(kind, (1.0, 1.0))
        self.LENGTH = length or size[0]
        self.WIDTH = width or size[1]
        super().__init__(road, position, heading)
        self.kind = kind
        self.actor_id = -1


class Walker:
    """A pedestrian or a bicycle following a polyline at a set speed once triggered.

    Kept out of highway-env's vehicle list (it would treat them as lane-bound cars); the world
    steps them and checks their contacts with the ego.
    """

    SIZES = {"pedestrian": (0.6, 0.6), "bicycle": (1.8, 0.6), "vehicle": (4.6, 1.9)}

    def __init__(self, path: np.ndarray, speed: float, kind: str = "pedestrian",
                 trigger: float | None = None, wait: float = 0.0, accel: float | None = None,
                 profile: tuple | None = None):
        self.path = np.asarray(path, dtype=float)  # Shape: (K, 2)
        seg = np.diff(self.path, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.cruise_speed = float(speed)  # [m/s]
        self.kind = kind
        self.trigger = trigger  # [m] route progress of the ego that starts the walk (None: now)
        self.wait = wait  # [s] pause mid-path once started (a pedestrian hesitating), unused if 0
        self.accel = accel  # [m/s2] speed changes at this rate (None: at once)
        # Optional target speed along the path: ((s0, v0), (s1, v1), ...) [m], [m/s].
        self.profile = np.array(profile, dtype=float) if profile else None
        self.s = 0.0
        self.active = trigger is None
        self.speed = 0.0 if accel is not None else float(speed)
        self.actor_id = -1
        self.LENGTH, self.WIDTH = self.SIZES.get(kind, (1.0, 1.0))
        self.position = self.path[0].copy()
        self.heading = float(np.arctan2(seg[0][1], seg[0][0]))
        self.done = False
        self.hit = False  # hit by the ego: stopped where it was pushed to, for good

    def update(self, dt: float, ego_progress: float) -> None:
        if self.hit:
            self.speed = 0.0
            return
        if not self.active and self.trigger is not None and ego_progress >= self.trigger:
            self.active = True
        if not self.active or self.done:
            self.speed = 0.0
            return
        target = self.cruise_speed
        if self.profile is not None:
            target = float(np.interp(self.s, self.profile[:, 0], self.profile[:, 1]))
        if self.accel is None:
            self.speed = target
        else:
            step = self.accel * dt
            self.speed = float(np.clip(target, self.speed - step, self.speed + step))
        self.s = min(self.s + self.speed * dt, self.cum[-1])
        if self.s >= self.cum[-1]:
            self.done = True
            self.speed = 0.0
        i = int(np.clip(np.searchsorted(self.cum, self.s, side="right") - 1, 0, len(self.seg_len) - 1))
        f = (self.s - self.cum[i]) / max(self.seg_len[i], 1e-9)
        self.position = self.path[i] + f * (self.path[i + 1] - self.path[i])
        d = self.path[i + 1] - self.path[i]
        self.heading = float(np.arctan2(d[1], d[0]))

    @property
    def velocity(self) -> np.ndarray:
        return self.speed * np.array([np.cos(self.heading), np.sin(self.heading)])

    def polygon(self) -> np.ndarray:
        return box_polygon(self.position, self.heading, self.LENGTH, self.WIDTH)


def box_polygon(pos, yaw: float, length: float, width: float) -> np.ndarray:
    """Corners of an oriented rectangle. Shape: (4, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    f = np.array([c, s]) * length / 2
    r = np.array([-s, c]) * width / 2
    p = np.asarray(pos, dtype=float)
    return np.array([p + f - r, p + f + r, p - f + r, p - f - r])


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def actor_kind(actor) -> str:
    return getattr(actor, "kind", "vehicle")


def to_box(actor) -> sc.Box:
    kind = actor_kind(actor)
    return sc.Box(float(actor.position[0]), float(actor.position[1]), float(actor.heading),
                  float(actor.LENGTH), float(actor.WIDTH), HEIGHTS.get(kind, 1.5),
                  COLORS.get(kind, COLORS["vehicle"]), kind)
