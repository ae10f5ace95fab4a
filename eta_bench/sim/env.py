"""The eta-bench environment: one highway-env env class filled from a route spec."""
from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.action import action_factory
from highway_env.envs.common.observation import ObservationType

from eta_bench.metrics.reward import check_reward, score_so_far, tick_reward
from eta_bench.metrics.tables import has_scenario_timeout
from eta_bench.record import DT, TICK_HZ, TRACE_FIELDS, EpisodeLog, Termination
from eta_bench.sim.events import EventMonitor
from eta_bench.sim.physics import Physics
from eta_bench.sim.snapshot import Snapshot, SnapshotBuilder
from eta_bench.sim.world import Command, RouteSpec, World

ACC_RANGE = (-5.0, 5.0)  # [m/s2] control -1..1 maps to this (highway-env's ContinuousAction)
STEER_RANGE = (-np.pi / 4, np.pi / 4)  # [rad]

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


class _LiveTrace(Mapping):
    """A trace in progress (name -> list) read as float64 arrays, each made once, when first read."""

    def __init__(self, lists: dict):
        self._lists, self._arrays = lists, {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._arrays:
            self._arrays[name] = np.asarray(self._lists[name], dtype=np.float64)
        return self._arrays[name]

    def __contains__(self, name) -> bool:
        return name in self._lists

    def __iter__(self):
        return iter(self._lists)

    def __len__(self) -> int:
        return len(self._lists)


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


# The keys of the Dict observation (config "observation": {"type": "Dict", "keys": [...]}).
DICT_OBSERVATION_KEYS = ("camera", "bev", "speed", "target_points", "command")


class _DictObservation(ObservationType):
    """Gymnasium observation: a Dict of some of the camera frame, the bird's-eye view, the ego's
    speed [m/s], its two target points (ego frame, x forward, y right [m]) and the route command."""

    def __init__(self, env, keys=("camera", "speed", "target_points")):
        super().__init__(env)
        keys = tuple(keys)
        bad = [k for k in keys if k not in DICT_OBSERVATION_KEYS]
        if bad or not keys:
            raise ValueError(f"observation keys must be some of {', '.join(DICT_OBSERVATION_KEYS)}, "
                             f"got {list(keys)!r}")
        self.keys = keys

    def space(self) -> spaces.Space:
        cam, bev = self.env.camera.cfg, self.env.bev.cfg
        every = {
            "camera": spaces.Box(0, 255, (cam.height, cam.width, 3), dtype=np.uint8),
            "bev": spaces.Box(0, 255, (bev.height, bev.width, 3), dtype=np.uint8),
            "speed": spaces.Box(0.0, np.inf, (1,), dtype=np.float32),
            "target_points": spaces.Box(-np.inf, np.inf, (2, 2), dtype=np.float32),
            "command": spaces.Discrete(len(Command), start=int(min(Command))),
        }
        return spaces.Dict({k: every[k] for k in self.keys})

    def observe(self) -> dict:
        o = self.env.observation(sensors=self.keys)
        out = {k: o.images[k] for k in ("camera", "bev") if k in self.keys}
        if "speed" in self.keys:
            out["speed"] = np.array([o.speed], dtype=np.float32)
        if "target_points" in self.keys:
            out["target_points"] = o.target_points.astype(np.float32)
        if "command" in self.keys:
            out["command"] = np.int64(o.command)
        return out


def _observation_type(env, config: dict) -> ObservationType:
    kind = config.get("type") if isinstance(config, dict) else None
    if kind == "Camera":
        return _CameraObservation(env)
    if kind == "Dict":
        unknown = sorted(set(config) - {"type", "keys"})
        if unknown:
            raise ValueError(f"observation config: unknown field {unknown[0]!r} (known: type, keys)")
        return _DictObservation(env, config.get("keys", ("camera", "speed", "target_points")))
    raise ValueError(f"observation type must be Camera or Dict, got {config!r}")


class EtaEnv(AbstractEnv):
    """A route of one scenario type in highway-env at 20 Hz, driven by continuous controls.

    Bodies are solid (eta_bench.sim.physics); collisions do not end the route (Bench2Drive
    keeps driving), they are recorded as events.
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
        self.physics: Physics | None = None
        self.monitor: EventMonitor | None = None
        super().__init__(config=config, render_mode=render_mode)

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update({
            "action": {"type": "ContinuousAction", "acceleration_range": list(ACC_RANGE),
                       "steering_range": list(STEER_RANGE), "clip": True},
            # {"type": "Camera"}: the camera frame; {"type": "Dict", "keys": [...]}: a Dict of
            # some of DICT_OBSERVATION_KEYS
            "observation": {"type": "Camera"},
            "reward": "driving_score",  # one of metrics.reward.REWARDS
            "simulation_frequency": TICK_HZ,
            "policy_frequency": TICK_HZ,
            "neighbour_vehicles_connected_lanes": True,
            "time_limit": None,  # [s] a fixed route timeout; None: Bench2Drive's (spec R2)
        })
        return cfg

    def define_spaces(self) -> None:
        check_reward(self.config["reward"])
        self.observation_type = _observation_type(self, self.config["observation"])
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
        self._score = score_so_far(self.episode_log("gym", live_trace=True))
        self._tick_events = ()

    def _create_road(self) -> None:
        self.world = self.builder(dict(self.route_spec.params), self.np_random)
        self.world.appearance_seed = int(self.route_spec.seed)
        self.road = self.world.road

    def _create_vehicles(self) -> None:
        w = self.world
        w.background.populate()  # after the builder: its route, ego and actors are in place
        self.controlled_vehicles = [w.ego]
        self.physics = Physics(w)
        self.monitor = EventMonitor(w, self.physics, self.config["time_limit"],
                                    has_scenario_timeout(self.route_spec.type))
        self._trace = {k: [] for k in TRACE_FIELDS}
        self._prev_vel = w.ego.velocity.copy()
        self._prev_yaw = float(w.ego.heading)
        self._last_ctrl = np.zeros(2)
        self.termination: Termination | None = None
        self._snapshots: SnapshotBuilder | None = None  # made by the first privileged observation
        self._t_start = time.perf_counter()

    def _reward(self, action) -> float:
        """The configured reward of the tick just driven (see metrics.reward)."""
        before, self._score = self._score, score_so_far(self.episode_log("gym", live_trace=True))
        return float(tick_reward(self.config["reward"], before, self._score, self._tick_events,
                                 self.monitor.off_route))

    def _info(self, obs, action=None) -> dict:
        s = self._score
        return {"events": [e.to_dict() for e in self._tick_events],
                "driving_score": s.driving_score, "route_completion": s.route_completion,
                "infraction_penalty": s.infraction_penalty, "progress": self.monitor.progress,
                "termination": self.termination.value if self.termination else None,
                "route_id": self.route_spec.route_id}

    def _is_terminated(self) -> bool:
        return self.termination is not None and self.termination != Termination.TICK_RUNTIME

    def _is_truncated(self) -> bool:
        return self.termination == Termination.TICK_RUNTIME

    # --- stepping ---------------------------------------------------------------------------

    def step(self, action):
        n_events = len(self.monitor.events)
        self.tick(action)
        obs = self.observation_type.observe()
        self._tick_events = tuple(self.monitor.events[n_events:])
        reward = self._reward(action)
        return obs, reward, self._is_terminated(), self._is_truncated(), self._info(obs, action)

    def tick(self, action) -> Termination | None:
        """Advance one 20 Hz tick with a control (acceleration, steering) in [-1, 1]."""
        if self.termination is not None:
            return self.termination
        a = np.clip(np.nan_to_num(np.asarray(action, dtype=float).reshape(2)), -1.0, 1.0)
        w = self.world
        w.pre_step()
        self.physics.before()
        u = a if w.control_noise is None else np.clip(w.control_noise(w, a), -1.0, 1.0)
        self.action_type.act(u)
        self.road.act()
        self.road.step(DT)
        for v in self.road.vehicles:
            v.speed = max(v.speed, 0.0)
        w.post_step()
        self.physics.resolve()  # solid bodies, after the kinematic step (and the walkers')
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
        return self.camera.render(scene, float(e.position[0]), float(e.position[1]), float(e.heading),
                                  ego_box_id=len(scene.boxes) - 1, weather=self.weather)

    @property
    def weather(self):
        """The route's weather preset (sim.weather.PRESETS[route.weather])."""
        from eta_bench.sim.weather import preset

        return preset(self.route_spec.weather)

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
                    detail: str = "", extra: dict | None = None,
                    live_trace: bool = False) -> EpisodeLog:
        """The run's record. `live_trace`: a view of the growing trace that converts a field only
        when read, to score a run in progress every tick without copying all of it."""
        r = self.route_spec
        term = termination or self.termination or Termination.TICK_RUNTIME
        trace = _LiveTrace(self._trace) if live_trace else {
            k: np.asarray(v, dtype=np.float64) for k, v in self._trace.items()}
        return EpisodeLog(
            route_id=r.route_id, scenario_type=r.type, scenario_index=r.index, town=r.town,
            weather=r.weather, seed=getattr(self, "episode_seed", r.seed), agent=agent, route_length=float(self.world.route.length),
            termination=term, trace=trace,
            events=tuple(self.monitor.events), junction_progress=self.world.junction_s,
            duration_system=time.perf_counter() - self._t_start, detail=detail, extra=extra or {})
