"""The expert with noise injected into its controls, for demonstrations of recoveries (DART).

Behaviour cloning sees only the states the expert drives through; an agent that drifts a little
is off those states at once and nothing in the data says how to come back (a car that reached an
obstacle too fast, stands where the expert would have rolled, or sits across its lane). DART
(Laskey et al. 2017) collects with the expert's controls perturbed and records the expert's own
reaction to the state the perturbation left: those frames teach recovery.

Here the expert plans every tick as usual; in bursts the control it returns is replaced:

- "steer": its steering plus a constant offset (the ego leaves its lane line);
- "blind": at least a fixed throttle, whatever the plan says (the ego comes too close and too
  fast to what it should have slowed for);
- "brake": a fixed brake (the ego stands or rolls where the expert would have driven on).

Bursts start every few seconds, and blind ones also while the expert slows for a hazard, at
random on a per-route seed, so a collection is reproducible. `perturbed` says
whether the control of the last act() was perturbed; the collector drops from training the
frames whose labels (the driven future) hold a perturbed tick within LABEL_CLEAN_S, and the
frames from a contact on.
"""
from __future__ import annotations

import dataclasses
import zlib

import numpy as np

from eta_bench.agents.base import register_agent
from eta_bench.agents.expert.agent import ExpertAgent
from eta_bench.record import DT
from eta_bench.sim.env import Observation

_SLOWING = ("leader", "forecast")  # the expert's speed causes that trigger a hazard burst
LABEL_CLEAN_S = 2.0  # [s] a frame trains only when its next 2 s (4 waypoints) are unperturbed


@dataclasses.dataclass(frozen=True)
class DartConfig:
    gap_s: tuple[float, float] = (3.0, 7.0)  # [s] unperturbed driving between bursts
    burst_s: tuple[float, float] = (0.5, 1.5)  # [s] burst length
    first_s: float = 2.0  # [s] no burst before this time of the route
    kinds: tuple[tuple[str, float], ...] = (("steer", 0.4), ("blind", 0.35), ("brake", 0.25))
    steer: tuple[float, float] = (0.05, 0.15)  # |offset| of the steering control (x 45 deg)
    blind_acc: tuple[float, float] = (0.1, 0.25)  # throttle control floor (x 5 m/s2)
    brake_acc: tuple[float, float] = (0.3, 0.8)  # brake control (x -5 m/s2)
    # While the expert slows for something (a leader, an obstacle, a forecast hit), a "blind"
    # burst starts with this chance per tick once min_gap_s passed since the last: the
    # approaches that end too close, the states a camera agent that braked late is in.
    hazard_rate: float = 0.02
    min_gap_s: float = 1.5


@register_agent("expert-dart")
class DartExpert(ExpertAgent):
    """The expert, its controls perturbed in bursts (module docstring)."""

    name = "expert-dart"

    def __init__(self, config=None, dart: DartConfig | None = None):
        super().__init__(config)
        self.dart = dart or DartConfig()
        self.perturbed = False
        self._burst: tuple[str, float, int] | None = None  # kind, value, ticks left
        self._next = 0  # tick of the next burst
        self._last_end = 0  # tick the last burst ended
        self._rng = np.random.default_rng(0)

    def reset(self, route=None) -> None:
        super().reset(route)
        rid = getattr(route, "route_id", "") if route is not None else ""
        self._rng = np.random.default_rng(zlib.crc32(f"dart:{rid}".encode()))
        self._burst = None
        self.perturbed = False
        self._last_end = self._ticks(self.dart.first_s)
        self._next = self._ticks(self.dart.first_s) + self._ticks(self._uniform(self.dart.gap_s))

    def _uniform(self, lo_hi: tuple[float, float]) -> float:
        return float(self._rng.uniform(*lo_hi))

    @staticmethod
    def _ticks(seconds: float) -> int:
        return int(round(seconds / DT))

    def _start_burst(self) -> tuple[str, float, int]:
        d = self.dart
        names = [k for k, _ in d.kinds]
        p = np.array([w for _, w in d.kinds], dtype=float)
        kind = names[int(self._rng.choice(len(names), p=p / p.sum()))]
        if kind == "steer":
            value = self._uniform(d.steer) * (1.0 if self._rng.random() < 0.5 else -1.0)
        elif kind == "blind":
            value = self._uniform(d.blind_acc)
        else:
            value = -self._uniform(d.brake_acc)
        return kind, value, max(1, self._ticks(self._uniform(d.burst_s)))

    def act(self, obs: Observation) -> np.ndarray:
        ctrl = np.asarray(super().act(obs), dtype=float).copy()
        d = self.dart
        if self._burst is None and obs.tick >= self._next:
            self._burst = self._start_burst()
        elif self._burst is None and obs.tick >= self._last_end + self._ticks(d.min_gap_s) and \
                str(self._record.get("speed_cause", "")).startswith(_SLOWING) and \
                self._rng.random() < d.hazard_rate:
            self._burst = ("blind", self._uniform(d.blind_acc), max(1, self._ticks(self._uniform(d.burst_s))))
        self.perturbed = self._burst is not None
        if self._burst is not None:
            kind, value, left = self._burst
            if kind == "steer":
                ctrl[1] = ctrl[1] + value
            elif kind == "blind":
                ctrl[0] = max(ctrl[0], value)
            else:
                ctrl[0] = value
            self._burst = (kind, value, left - 1) if left > 1 else None
            if self._burst is None:
                self._last_end = obs.tick + 1
                self._next = obs.tick + 1 + self._ticks(self._uniform(d.gap_s))
            self._record["perturbation"] = kind
        return np.clip(ctrl, -1.0, 1.0)
