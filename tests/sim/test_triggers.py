"""Time-to-arrival triggers: Bench2Drive's InTimeToArrivalToLocation OR a trigger distance."""
import numpy as np

from eta_bench.sim import roads
from eta_bench.sim.world import Leg, World
from eta_bench.record import DT


def _fire_time(speed: float, tta: float = 2.0, distance: float = 5.0) -> float | None:
    w = World(roads.straight_road(200.0, 1), np.random.RandomState(0))
    w.set_route([Leg(("a", "b", 0), 0.0, 200.0)])
    ego = w.spawn_ego(speed=speed)
    fired = []
    w.when_arrival((100.0, 0.0), tta, distance, lambda wd: fired.append(wd.time))
    for _ in range(int(200 / DT)):
        w.pre_step()
        if fired:
            return fired[0]
        ego.position = ego.position + np.array([speed * DT, 0.0])
        w.time += DT
    return None


def test_time_to_arrival_fires_later_for_a_slower_ego():
    fast, slow = _fire_time(10.0), _fire_time(5.0)
    # 2 s to arrival: at 10 m/s 20 m before the point (x = 80, t = 8 s); at 5 m/s 10 m before
    # (x = 90, t = 18 s).
    assert abs(fast - 8.0) <= 2 * DT and abs(slow - 18.0) <= 2 * DT


def test_distance_fallback_fires_for_a_crawling_ego():
    # At 0.5 m/s the 2 s horizon is 1 m, so the 5 m trigger distance fires first (x = 95).
    t = _fire_time(0.5)
    assert abs(t - 190.0) <= 2 * DT


def test_a_standing_ego_never_fires_by_time():
    assert _fire_time(0.0) is None
