"""Background traffic on every route, after Bench2Drive's BackgroundActivity, and the messages
scenarios steer it with (spec R1)."""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from eta_bench.sim.world import LaneIndex, World


class BackgroundTraffic:
    """The route's background cars: per same-direction lane 2 ahead and 2 behind the ego,
    refilled from behind; oncoming sources; junction sources on the approach to a junction.

    Every world owns one (`world.background`). Builders steer it with the methods below, at
    the moments Bench2Drive's scenarios send the matching BackgroundManager message. Speeds are
    in m/s, distances in m along the route.
    """

    def __init__(self, world: "World"):
        self.world = world
        self.enabled = True  # False: no background car is ever spawned (hand-built test scenes)
        self.max_speed: float | None = None  # [m/s] SetMaxSpeed; None: no cap
        self.opposite_enabled = True
        self.opposite_spacing = 40.0  # [m] between oncoming spawns
        self.extra_front_space = 0.0  # [m] added to Rmin/Rmax ahead of the ego
        self.removed_lanes: set = set()  # lane groups with no background cars
        self.sources_enabled = True  # route/junction sources

    # --- lifecycle (called by World / EtaEnv) -------------------------------------------

    def populate(self) -> None:
        """Place the initial cars, once the builder has set the route and spawned the ego."""

    def step(self) -> None:
        """Once per tick before the physics: spawn, remove, set target speeds."""

    # --- BackgroundManager messages --------------------------------------------------------

    def leave_space_in_front(self, space: float) -> None:
        """Move the ego-lane cars ahead so that the first is at least `space` ahead."""

    def set_extra_front_space(self, space: float) -> None:
        self.extra_front_space = float(space)

    def stop_front(self) -> None:
        """Cars ahead of the ego on its road stop (target speed 0, brake lights)."""

    def start_front(self) -> None:
        """Cars stopped by stop_front drive again."""

    def stop_back(self) -> None:
        """Cars behind the ego stop."""

    def start_back(self) -> None:
        """Cars stopped by stop_back drive again."""

    def remove_lane(self, lane: "LaneIndex") -> None:
        """Remove the cars of that lane (and its continuation on the route); spawn none there."""

    def readd_lane(self, lane: "LaneIndex") -> None:
        """Spawn on that lane again."""

    def set_opposite(self, enabled: bool, spacing: float | None = None) -> None:
        """Oncoming traffic on or off (off also removes the oncoming cars), optionally with a
        new spawn spacing."""
        self.opposite_enabled = bool(enabled)
        if spacing is not None:
            self.opposite_spacing = float(spacing)

    def set_max_speed(self, speed: float | None) -> None:
        """Cap every background car's target speed [m/s]; None lifts the cap."""
        self.max_speed = None if speed is None else float(speed)

    def clear_junction(self) -> None:
        """Remove the cars inside the route's next junction and on the ego's entry to it."""

    def stop_entries(self) -> None:
        """Cars on the other entries of the route's next junction stop before it."""

    def remove_entries(self, lanes: list) -> None:
        """No junction source on these entry lanes."""

    def remove_exits(self, lanes: list) -> None:
        """No background cars on these exit lanes."""

    def push_exits(self, distance: float) -> None:
        """Route-exit cars of the next junction move `distance` further along their lane."""

    def set_sources(self, enabled: bool) -> None:
        """Route and junction sources on or off."""
        self.sources_enabled = bool(enabled)
