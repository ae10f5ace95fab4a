"""Control layer: jerk-limited acceleration, pure pursuit on the planned path."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import snapshot_of

from eta_bench.agents.expert.control import Controller
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.record import DT


def test_acceleration_is_rate_limited(cfg):
    c = Controller(cfg)
    assert c.longitudinal(2.0, 5.0) == pytest.approx(cfg.control_jerk * DT)
    c = Controller(cfg)
    # A hard brake uses the emergency jerk.
    assert c.longitudinal(-5.0, 5.0) == pytest.approx(-cfg.control_jerk_emergency * DT)
    c = Controller(cfg)
    for _ in range(100):
        c.longitudinal(9.0, 5.0)
    assert c.acc_cmd == pytest.approx(cfg.control_acc_max)


def test_a_standing_car_is_not_pushed_backwards(cfg):
    c = Controller(cfg)
    for _ in range(100):
        c.longitudinal(-5.0, 0.0)
    assert c.acc_cmd == pytest.approx(-1.0)
    c.longitudinal(0.5, 0.0)
    assert c.acc_cmd == 0.0


def test_pursuit_steers_towards_the_path(cfg):
    snap = snapshot_of("ParkingCutIn")
    plan = RoutePlan(cfg, snap)
    pose = np.array([snap.ego.x, snap.ego.y, snap.ego.heading])
    s_e = plan.locate(snap.ego.position, 0.0)
    right = plan.base + 2.0 * plan.right  # the path 2 m to the right: steer right (> 0)
    c = Controller(cfg)
    for _ in range(40):
        c.lateral(plan, right, pose, s_e, 8.0)
    assert c.steer_cmd > 0.05
    c = Controller(cfg)
    for _ in range(40):
        c.lateral(plan, plan.base, pose, s_e, 8.0)
    assert abs(c.steer_cmd) < 1e-6
    assert c.controls().shape == (2,)
