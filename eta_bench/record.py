"""The EpisodeLog: one frozen record per route run; everything downstream reads only it."""
from __future__ import annotations

import dataclasses
import enum
import json
from dataclasses import dataclass, field

import numpy as np

import eta_bench

TICK_HZ = 20  # [Hz] simulation rate, as CARLA in Bench2Drive
DT = 1.0 / TICK_HZ  # [s]


class EventKind(str, enum.Enum):
    """Typed events; the value is the CARLA-leaderboard infraction key."""

    COLLISION_PEDESTRIAN = "collisions_pedestrian"
    COLLISION_VEHICLE = "collisions_vehicle"
    COLLISION_LAYOUT = "collisions_layout"
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_infraction"
    SCENARIO_TIMEOUT = "scenario_timeouts"
    YIELD_EMERGENCY = "yield_emergency_vehicle_infractions"
    OUTSIDE_ROUTE_LANES = "outside_route_lanes"
    MIN_SPEED = "min_speed_infractions"
    ROUTE_DEVIATION = "route_dev"
    BLOCKED = "vehicle_blocked"
    ROUTE_TIMEOUT = "route_timeout"


class Termination(str, enum.Enum):
    """Why a route run ended."""

    REACHED = "reached"
    ROUTE_DEVIATION = "route_deviation"
    BLOCKED = "blocked"
    ROUTE_TIMEOUT = "route_timeout"
    TICK_RUNTIME = "tick_runtime"
    AGENT_CRASHED = "agent_crashed"
    SIMULATION_CRASHED = "simulation_crashed"
    AGENT_SETUP_FAILED = "agent_setup_failed"


@dataclass(frozen=True)
class Event:
    """One event detected in the simulation at a tick."""

    tick: int
    kind: EventKind
    x: float  # [m] ego position when it happened
    y: float  # [m]
    detail: str = ""  # human-readable, goes into the results file
    other_id: int | None = None  # actor involved, if any
    other_kind: str | None = None  # "vehicle", "pedestrian", "bicycle", "cone", ...

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["kind"] = self.kind.value
        return d

    @staticmethod
    def from_dict(d: dict) -> "Event":
        return Event(**{**d, "kind": EventKind(d["kind"])})


# Per-tick arrays of the ego trace; all of shape (T,).
TRACE_FIELDS = (
    "x",  # [m] world position, CARLA/highway-env frame (y to the right of x)
    "y",  # [m]
    "yaw",  # [rad] heading, clockwise seen from above (as CARLA)
    "speed",  # [m/s] >= 0
    "ax",  # [m/s2] world-frame acceleration, x
    "ay",  # [m/s2]
    "yaw_rate",  # [rad/s]
    "steering",  # [rad] front wheel angle applied
    "cmd_acc",  # [-1, 1] acceleration control from the agent
    "cmd_steer",  # [-1, 1] steering control from the agent
    "traffic_speed",  # [m/s] mean speed of background vehicles, NaN when there are none
    "progress",  # [m] route arc length passed (1 m route points)
    "off_route",  # {0, 1} ego outside the route's lanes at this tick
)


@dataclass(frozen=True)
class EpisodeLog:
    """Everything that happened in one route run."""

    route_id: str
    scenario_type: str
    scenario_index: int  # n in the CARLA scenario name <Type>_<n>
    town: str
    weather: int
    seed: int
    agent: str
    route_length: float  # [m]
    termination: Termination
    trace: dict  # name -> np.ndarray (T,), see TRACE_FIELDS
    events: tuple[Event, ...] = ()
    junction_progress: float | None = None  # [m] route distance of the first junction, if any
    duration_system: float = 0.0  # [s] wall clock
    detail: str = ""  # free text, e.g. an agent's traceback summary
    extra: dict = field(default_factory=dict)  # latency figures and such
    world_version: int = eta_bench.world_version  # the world it was driven in

    @property
    def ticks(self) -> int:
        return int(len(self.trace["x"])) if self.trace else 0

    @property
    def duration_game(self) -> float:
        return self.ticks * DT

    @property
    def reached(self) -> bool:
        return self.termination == Termination.REACHED

    def events_of(self, kind: EventKind) -> list[Event]:
        return [e for e in self.events if e.kind == kind]

    # --- serialisation -------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "route_id": self.route_id,
            "scenario_type": self.scenario_type,
            "scenario_index": self.scenario_index,
            "town": self.town,
            "weather": self.weather,
            "seed": self.seed,
            "agent": self.agent,
            "route_length": self.route_length,
            "termination": self.termination.value,
            "trace": {k: np.asarray(v).tolist() for k, v in self.trace.items()},
            "events": [e.to_dict() for e in self.events],
            "junction_progress": self.junction_progress,
            "duration_system": self.duration_system,
            "detail": self.detail,
            "extra": self.extra,
            "world_version": self.world_version,
        }

    @staticmethod
    def from_dict(d: dict) -> "EpisodeLog":
        d = dict(d)
        d["termination"] = Termination(d["termination"])
        d["trace"] = {k: np.asarray(v, dtype=np.float64) for k, v in d["trace"].items()}
        d["events"] = tuple(Event.from_dict(e) for e in d["events"])
        d.setdefault("world_version", 1)  # logs from before the version existed
        return EpisodeLog(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    def fingerprint(self) -> str:
        """A digest of the whole record except wall-clock fields, for determinism checks."""
        import hashlib

        d = self.to_dict()
        d.pop("duration_system")
        d.pop("extra")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def empty_trace() -> dict:
    return {k: np.zeros(0) for k in TRACE_FIELDS}
