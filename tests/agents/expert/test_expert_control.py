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


def test_pursuit_does_not_steer_out_of_a_turn_before_it(cfg):
    """On the straight before a tight junction turn, the look-ahead point already lies on the
    arc; the curve correction (meant for a car on the curve) must not push that point out of
    the turn, which steered the car 0.85 m towards the oncoming lane before its right turn."""
    snap = snapshot_of("NonSignalizedJunctionRightTurn")
    plan = RoutePlan(cfg, snap)
    curved = np.flatnonzero(np.abs(plan.kappa) > 0.1)
    assert curved.size, "the route has no junction turn"
    s_arc = float(plan.s[curved[0]])
    turn = np.sign(plan.kappa[curved[0]])
    for before in (1.0, 2.0, 3.0):
        s_e = s_arc - before
        i = plan.index(s_e)
        t = plan.base[min(i + 1, plan.P - 1)] - plan.base[max(i - 1, 0)]
        pose = np.array([*plan.base[i], np.arctan2(t[1], t[0])])
        c = Controller(cfg)
        for _ in range(40):
            c.lateral(plan, plan.base, pose, float(plan.s[i]), 5.6)
        assert c.steer_cmd * turn > -1e-6, (before, c.steer_cmd)
