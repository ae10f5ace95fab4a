"""A naive agent: follows its route at the speed limit and ignores everything else."""
from __future__ import annotations

import numpy as np

from eta_bench.agents import control
from eta_bench.agents.base import Agent, register_agent
from eta_bench.sim.env import Observation, to_ego_frame


@register_agent("cruise")
class CruiseAgent(Agent):
    """Pure pursuit on the route, P control to the lane's speed limit; blind to actors, lights
    and signs. A scenario that this agent passes does not test its ability."""

    name = "cruise"
    sensors = ()
    privileged = True  # only to read the lane speed limit, never other actors

    def act(self, obs: Observation) -> np.ndarray:
        route = obs.route
        target = control.point_ahead(route.points, route.s, obs.progress,
                                     control.lookahead(obs.speed) + 1.0)
        steer = control.pursuit_steer(to_ego_frame(obs.pose, target))
        snap = obs.snapshot
        lane = snap.ego.lane
        limit = snap.road.lane(lane).speed_limit if lane is not None else 11.0
        acc = control.accel_control(1.0 * (limit - obs.speed))
        return np.array([acc, steer])
