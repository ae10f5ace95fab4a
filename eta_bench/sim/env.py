"""The eta-bench environment: one highway-env env class filled from a route spec."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.action import action_factory
from highway_env.envs.common.observation import ObservationType

from eta_bench.record import DT, TICK_HZ, TRACE_FIELDS, EpisodeLog, EventKind, Termination
from eta_bench.sim.events import EventMonitor
from eta_bench.sim.snapshot import Snapshot, SnapshotBuilder
from eta_bench.sim.world import RouteSpec, World

ACC_RANGE = (-5.0, 5.0)  # [m/s2] control -1..1 maps to this (highway-env's ContinuousAction)
STEER_RANGE = (-np.pi / 4, np.pi / 4)  # [rad]
ROUTE_TIMEOUT_BASE = 30.0  # [s] route timeout = base + length / min average speed
ROUTE_MIN_AVG_SPEED = 2.0  # [m/s]

# Rendering variations ("weather"): per-channel RGB gain applied to camera frames.
WEATHER_GAIN = {0: (1.0, 1.0, 1.0), 1: (0.85, 0.85, 0.9), 2: (0.75, 0.6, 0.5), 3: (0.7, 0.75, 0.8)}

Builder = Callable[[dict, np.random.Generator], World]


@dataclass
class Observation:
    """What an agent gets each tick. `images` holds the sensors it asked for."""

    tick: int
    time: float  # [s]
    speed: float  # [m/s]
    pose: np.ndarray  # (x [m], y [m], yaw [rad]) world frame
    target_points: np.ndarray  # Shape: (2, 2) ego frame (x forward, y right) [m]
    command: int  # CARLA RoadOption of the route at the ego
    progress: float  # [m] route progress
    route: object  # the RoutePath (the global plan, as CARLA hands to agents)
    images: dict = field(default_factory=dict)  # sensor name -> (H, W, 3) uint8
    snapshot: Snapshot | None = None  # the present world state, only for privileged agents


def to_ego_frame(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """World points (N, 2) to the ego frame: x forward, y right."""
    x, y, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    d = np.asarray(pts, dtype=float) - np.array([x, y])
    return np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], -1)


class _CameraObservation(ObservationType):
    """Gymnasium observation: the front camera frame."""

    def space(self) -> spaces.Space:
        cam = self.env.camera
        return spaces.Box(0, 255, (cam.cfg.height, cam.cfg.width, 3), dtype=np.uint8)

    def observe(self) -> np.ndarray:
        return self.env.render_camera()


class EtaEnv(AbstractEnv):
    """A route of one scenario type in highway-env at 20 Hz, driven by continuous controls.

    Collisions do not end the route (Bench2Drive keeps driving); they are recorded as events.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": TICK_HZ}

    def __init__(self, route: RouteSpec, builder: Builder, camera_config=None,
                 render_mode: str | None = None, config: dict | None = None):
        from eta_bench.sim.camera import Camera, CameraConfig
        from eta_bench.sim.bev import BevConfig, BirdsEye

        self.route_spec = route
        self.builder = builder
        self.camera = Camera(camera_config or CameraConfig())
        self.bev = BirdsEye(BevConfig())
        self.world: World | None = None
        self.monitor: EventMonitor | None = None
        super().__init__(config=config, render_mode=render_mode)

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update({
            "action": {"type": "ContinuousAction", "acceleration_range": list(ACC_RANGE),
                       "steering_range": list(STEER_RANGE), "clip": True},
            "simulation_frequency": TICK_HZ,
            "policy_frequency": TICK_HZ,
            "neighbour_vehicles_connected_lanes": True,
            "time_limit": None,  # [s] route timeout; None: derived from the route length
        })
        return cfg

    def define_spaces(self) -> None:
        self.observation_type = _CameraObservation(self)
        self.action_type = action_factory(self, self.config["action"])
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.episode_seed = int(seed) if seed is not None else int(self.route_spec.seed)
        return super().reset(seed=seed, options=options)

    # --- highway-env hooks ------------------------------------------------------------------

    def _reset(self) -> None:
        self._create_road()
        self._create_vehicles()

    def _create_road(self) -> None:
        self.world = self.builder(dict(self.route_spec.params), self.np_random)
        self.road = self.world.road

    def _create_vehicles(self) -> None:
        w = self.world
        self.controlled_vehicles = [w.ego]
        limit = self.config["time_limit"]
        if limit is None:
            limit = ROUTE_TIMEOUT_BASE + w.route.length / ROUTE_MIN_AVG_SPEED
        self.monitor = EventMonitor(w, limit)
        self._trace = {k: [] for k in TRACE_FIELDS}
        self._prev_vel = w.ego.velocity.copy()
        self._prev_yaw = float(w.ego.heading)
        self._last_ctrl = np.zeros(2)
        self.termination: Termination | None = None
        self._snapshots: SnapshotBuilder | None = None  # made by the first privileged observation
        self._t_start = time.perf_counter()

    def _reward(self, action) -> float:
        return 0.0

    def _is_terminated(self) -> bool:
        return self.termination is not None and self.termination != Termination.TICK_RUNTIME

    def _is_truncated(self) -> bool:
        return self.termination == Termination.TICK_RUNTIME

    # --- stepping ---------------------------------------------------------------------------

    def step(self, action):
        n_events = len(self.monitor.events)
        progress0 = self.monitor.progress
        self.tick(action)
        obs = self.observation_type.observe()
        new = self.monitor.events[n_events:]
        reward = 0.1 * (self.monitor.progress - progress0) - sum(
            1.0 for e in new if e.kind != EventKind.MIN_SPEED)
        return obs, float(reward), self._is_terminated(), self._is_truncated(), {
            "progress": self.monitor.progress, "events": [e.kind.value for e in new]}

    def tick(self, action) -> Termination | None:
        """Advance one 20 Hz tick with a control (acceleration, steering) in [-1, 1]."""
        if self.termination is not None:
            return self.termination
        a = np.clip(np.nan_to_num(np.asarray(action, dtype=float).reshape(2)), -1.0, 1.0)
        w = self.world
        w.pre_step()
        self.action_type.act(a)
        self.road.act()
        self.road.step(DT)
        for v in self.road.vehicles:
            v.speed = max(v.speed, 0.0)
        w.post_step()
        self.steps += 1
        self.time = w.time
        self.termination = self.monitor.update()
        if self._snapshots is not None:
            self._snapshots.observe_lights(w)
        self._last_ctrl = a
        self._record()
        return self.termination

    def _record(self) -> None:
        ego, t = self.world.ego, self._trace
        vel = ego.velocity.copy()
        acc = (vel - self._prev_vel) / DT
        yaw_rate = float((ego.heading - self._prev_yaw + np.pi) % (2 * np.pi) - np.pi) / DT
        self._prev_vel, self._prev_yaw = vel, float(ego.heading)
        for k, v in (("x", ego.position[0]), ("y", ego.position[1]), ("yaw", ego.heading),
                     ("speed", ego.speed), ("ax", acc[0]), ("ay", acc[1]), ("yaw_rate", yaw_rate),
                     ("steering", ego.action["steering"]), ("cmd_acc", self._last_ctrl[0]),
                     ("cmd_steer", self._last_ctrl[1]),
                     ("traffic_speed", self.world.background_speed()),
                     ("progress", self.monitor.progress), ("off_route", float(self.monitor.off_route))):
            t[k].append(float(v))

    # --- sensors ------------------------------------------------------------------------------

    def render_camera(self) -> np.ndarray:
        e = self.world.ego
        scene = self.world.scene()
        img = self.camera.render(scene, float(e.position[0]), float(e.position[1]),
                                 float(e.heading), ego_box_id=len(scene.boxes) - 1)
        gain = WEATHER_GAIN.get(self.route_spec.weather % len(WEATHER_GAIN))
        if gain != (1.0, 1.0, 1.0):
            img = (img * np.array(gain, dtype=np.float32)).astype(np.uint8)
        return img

    def render_bev(self) -> np.ndarray:
        e = self.world.ego
        return self.bev.render(self.world.scene(), float(e.position[0]), float(e.position[1]),
                               float(e.heading))

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self.render_bev()
        return None

    def observation(self, sensors=("camera",), privileged: bool = False) -> Observation:
        e, w = self.world.ego, self.world
        pose = np.array([e.position[0], e.position[1], e.heading])
        prog = self.monitor.progress
        images = {}
        if "camera" in sensors:
            images["camera"] = self.render_camera()
        if "bev" in sensors:
            images["bev"] = self.render_bev()
        i = min(int(prog / w.route.SPACING), len(w.route.commands) - 1)
        snap = None
        if privileged:
            if self._snapshots is None:
                self._snapshots = SnapshotBuilder(w)
            snap = self._snapshots.build(w)
        return Observation(
            tick=w.tick, time=w.time, speed=float(e.speed), pose=pose,
            target_points=to_ego_frame(pose, w.route.target_points(prog)),
            command=int(w.route.commands[i]), progress=prog, route=w.route, images=images,
            snapshot=snap)

    # --- the record ---------------------------------------------------------------------------

    def episode_log(self, agent: str, termination: Termination | None = None,
                    detail: str = "", extra: dict | None = None) -> EpisodeLog:
        r = self.route_spec
        term = termination or self.termination or Termination.TICK_RUNTIME
        return EpisodeLog(
            route_id=r.route_id, scenario_type=r.type, scenario_index=r.index, town=r.town,
            weather=r.weather, seed=getattr(self, "episode_seed", r.seed), agent=agent, route_length=float(self.world.route.length),
            termination=term, trace={k: np.asarray(v, dtype=np.float64) for k, v in self._trace.items()},
            events=tuple(self.monitor.events), junction_progress=self.world.junction_s,
            duration_system=time.perf_counter() - self._t_start, detail=detail, extra=extra or {})
