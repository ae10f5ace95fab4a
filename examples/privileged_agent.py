"""A privileged eta-bench agent: follow the route at the lane's speed limit and brake for
whatever stands or drives ahead in the ego's corridor, read from obs.snapshot.

Run it with:  eta-bench run --agent examples/privileged_agent.py --suite smoke
"""
import numpy as np


class CorridorAgent:
    name = "corridor"
    sensors = ()
    privileged = True  # obs.snapshot: the present world state, read-only

    def reset(self, route):
        pass

    def act(self, obs):
        snap = obs.snapshot
        x, y = obs.target_points[0]  # ego frame: x forward, y right [m]
        steer = float(np.clip(np.arctan2(y, x) / (np.pi / 4), -1.0, 1.0))
        ego = snap.ego
        limit = snap.road.lane(ego.lane).speed_limit if ego.lane is not None else 8.0
        c, s = np.cos(ego.heading), np.sin(ego.heading)
        gap = np.inf
        for a in snap.actors:  # each an ActorState: id, kind, box, velocity, lane, ...
            dx, dy = a.x - ego.x, a.y - ego.y
            ahead, side = dx * c + dy * s, -dx * s + dy * c
            if 0.0 < ahead and abs(side) < (ego.width + a.width) / 2 + 0.5:
                gap = min(gap, ahead - (ego.length + a.length) / 2)
        target = min(limit, max(0.0, (gap - 4.0) / 1.5))  # about 1.5 s behind, 4 m at rest
        acc = float(np.clip((target - obs.speed) / 5.0, -1.0, 1.0))
        return np.array([acc, steer])
