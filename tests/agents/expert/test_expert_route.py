"""Route and path layer: the smoothed path, the ego's place on it, stop lines, feeding lanes."""
from __future__ import annotations

import numpy as np
from conftest import snapshot_of

from eta_bench.agents.expert.route import RoutePlan, feasible, feeding_lanes, ramp


def _curvature(p):
    d1, d2 = np.gradient(p, axis=0), np.gradient(np.gradient(p, axis=0), axis=0)
    return np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3


def test_ramp_is_a_cosine_from_0_to_1():
    u = np.array([-1.0, 0.0, 0.5, 1.0, 2.0])
    assert np.allclose(ramp(u), [0.0, 0.0, 0.5, 1.0, 1.0])


def test_feasible_smooths_a_corner_to_the_radius():
    # A right-angle corner of 1 m points: curvature far above 1/6 at the corner.
    pts = np.array([[x, 0.0] for x in range(-20, 0)] + [[0.0, y] for y in range(0, 21)], float)
    assert _curvature(pts)[2:-2].max() > 1 / 6
    out = feasible(pts, 6.0)
    assert _curvature(out)[2:-2].max() <= 1 / 6 + 1e-9
    assert np.allclose(out[:5], pts[:5]) and np.allclose(out[-5:], pts[-5:])


def test_plan_of_a_junction_route(cfg):
    snap = snapshot_of("VanillaSignalizedTurnEncounterRedLight", {"turn": "left"})
    plan = RoutePlan(cfg, snap)
    assert np.allclose(np.diff(plan.s)[:-1], 1.0) and 0.0 < np.diff(plan.s)[-1] <= 1.0
    assert np.allclose(np.linalg.norm(plan.fwd, axis=1), 1.0)
    assert np.allclose(np.einsum("ij,ij->i", plan.fwd, plan.right), 0.0)
    # A left turn: the signed curvature is negative somewhere (yaw clockwise in this frame).
    assert plan.kappa.min() < -0.02
    # The light's stop line lies on the route, ahead of the start.
    assert plan.lights and all(0.0 < s < plan.s[-1] for _, s in plan.lights)
    # The ego's place: at the start, 0; a point beside the path projects to the right side.
    assert abs(plan.locate(snap.ego.position, 0.0) - 0.0) < 1.0
    k = 10
    p = plan.base[k] + 1.5 * plan.right[k]
    s, lat, dist = plan.project(p[None], plan.base, 0.0)
    assert abs(s[0] - plan.s[k]) < 0.1 and abs(lat[0] - 1.5) < 0.1 and abs(dist[0] - 1.5) < 0.1
    assert plan.s_of(plan.base[k] + 5.0 * plan.right[k]) is None


def test_feeding_lanes_leave_out_the_oncoming_lane():
    snap = snapshot_of("ParkedObstacleTwoWays")
    fwd = snap.ego.lane
    a, b, i = fwd
    feeders = feeding_lanes(snap.road, (b, a, 0))
    assert (a, b, 0) not in feeders
    assert (a, b, 0) in feeding_lanes(snap.road, (b, a, 0), from_lane=(a, b, 0))
