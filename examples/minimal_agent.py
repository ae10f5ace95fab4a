"""A minimal eta-bench agent: keep to the route at 8 m/s, looking at nothing else.

Run it with:  eta-bench run --agent examples/minimal_agent.py --suite smoke
"""
import numpy as np


class MinimalAgent:
    name = "minimal"
    sensors = ("camera",)  # images it wants in obs.images; here unused
    privileged = False

    def reset(self, route):
        self.route_id = route.route_id

    def act(self, obs):
        # Steer towards the first target point (ego frame: x forward, y right).
        x, y = obs.target_points[0]
        steer = float(np.clip(np.arctan2(y, x) / (np.pi / 4), -1.0, 1.0))
        acc = float(np.clip((8.0 - obs.speed) / 5.0, -1.0, 1.0))
        return np.array([acc, steer])  # both in [-1, 1]: +-5 m/s2, +-45 degrees
