"""Contacts between traffic cars on a small hand-built scene: momentum goes with the push, so a
car that was shoved moves at the speed it reports, and the one that shoved it slows at once
(highway-env alone moves a shoved car by the overlap each tick and leaves its speed alone)."""
from __future__ import annotations

import numpy as np

from eta_bench.record import DT
from eta_bench.sim import actors as ac
from eta_bench.sim import roads
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.traffic import BackgroundCar
from eta_bench.sim.world import Leg, RouteSpec, World

LANE = ("a", "b", 0)


def _scene(rng) -> World:
    """A standing car at x = 100 and, 6 m behind it, one at 20 m/s that cannot stop in time;
    the ego stands far behind both."""
    w = World(roads.straight_road(400.0, 1, 0, speed_limit=25.0), rng)
    w.background.enabled = False
    w.set_route([Leg(LANE, 0.0, 390.0)])
    w.spawn_ego()
    w.standing = w.add_car(LANE, 100.0, 0.0, target_speed=0.0, cls=BackgroundCar)
    w.rammer = w.add_car(LANE, 94.0, 20.0, target_speed=20.0, cls=BackgroundCar)
    return w


def test_a_shoved_car_moves_at_the_speed_it_reports_and_the_one_behind_slows():
    env = EtaEnv(RouteSpec("t", "Test", seed=0), lambda p, rng: _scene(rng))
    env.reset(seed=0)
    w = env.world
    front, rear = w.standing, w.rammer
    moved, reported, rear_speed = [], [], []
    for _ in range(int(4.0 / DT)):
        x0 = float(front.position[0])
        env.tick([-1.0, 0.0])
        moved.append((float(front.position[0]) - x0) / DT)
        reported.append(float(front.speed))
        rear_speed.append(float(rear.speed))
    moved, reported = np.array(moved), np.array(reported)
    hit = int(np.argmax(moved > 0.5))
    assert moved.max() > 3.0  # it was shoved
    # The speed it reports is the speed it moves at (within one tick's braking).
    assert np.all(np.abs(moved[hit + 1:] - reported[hit:-1]) < 1.0), (moved[hit:hit + 20], reported[hit:hit + 20])
    # The rear car lost about half its speed in the contact (equal masses), not over seconds.
    assert rear_speed[hit + 1] < 14.0
    # Neither slides on: both stand within 4 s.
    assert moved[-1] < 0.1 and rear_speed[-1] < 0.1
