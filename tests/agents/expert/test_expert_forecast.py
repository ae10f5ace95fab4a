"""Forecast layer: constant velocity and yaw rate, lane following, red lines, box overlaps and
the hazards read from where actors stand and how they face."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import snapshot_of

from eta_bench.agents.expert import forecast as fc
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.sim.snapshot import ActorState


def actor(x, y, heading=0.0, speed=0.0, kind="vehicle", yaw_rate=0.0, lane=None, aid=50,
          length=4.6, width=1.9, brake=False, ax=0.0):
    return ActorState(aid, kind, float(x), float(y), float(heading), length, width,
                      speed * np.cos(heading), speed * np.sin(heading), float(speed),
                      ax * np.cos(heading), ax * np.sin(heading), float(yaw_rate), lane, brake)


def test_ctrv_straight_and_circle():
    t = np.array([0.0, 1.0, 2.0])
    p, h = fc.ctrv([[0.0, 0.0]], [0.0], [5.0], [0.0], t)
    assert np.allclose(p[0], [[0, 0], [5, 0], [10, 0]]) and np.allclose(h, 0.0)
    # Yaw rate w at speed v: a circle of radius v / w; after half a turn, 2 v / w to the side.
    w, v = 0.5, 4.0
    p, h = fc.ctrv([[0.0, 0.0]], [0.0], [v], [w], np.array([np.pi / w]))
    assert np.allclose(p[0, 0], [0.0, 2 * v / w], atol=1e-9) and h[0, 0] == pytest.approx(np.pi)


def test_ctrv_brakes_to_a_stop_along_its_arc():
    t = np.array([0.0, 1.0, 2.0, 4.0])
    # 10 m/s braking at 5 m/s2: 7.5 m after 1 s, stands after 10 m (2 s) and stays there.
    p, h = fc.ctrv([[0.0, 0.0]], [0.0], [10.0], [0.0], t, acc=[-5.0])
    assert np.allclose(p[0, :, 0], [0.0, 7.5, 10.0, 10.0]) and np.allclose(p[0, :, 1], 0.0)
    # Positive accelerations are not extrapolated: constant speed.
    p2, _ = fc.ctrv([[0.0, 0.0]], [0.0], [10.0], [0.0], t, acc=[2.0])
    assert np.allclose(p2[0, :, 0], 10.0 * t)
    # Braking on a circle stays on it: the heading turns by the arc driven over the radius.
    w, v = 0.5, 4.0
    p3, h3 = fc.ctrv([[0.0, 0.0]], [0.0], [v], [w], np.array([10.0]), acc=[-1.0])
    arc = v * v / 2.0
    assert h3[0, 0] == pytest.approx(arc * w / v)
    assert np.linalg.norm(p3[0, 0] - [0.0, v / w]) == pytest.approx(v / w)


def test_a_braking_car_is_forecast_to_stop_short_of_the_ego(cfg):
    """An oncoming car braking hard is forecast to stand before it reaches the ego's path; at
    constant speed the same car would meet the ego."""
    snap = snapshot_of("ParkingCutIn")
    plan = RoutePlan(cfg, snap)
    s_e = plan.locate(snap.ego.position, 0.0)
    p = plan.base[plan.index(s_e + 30.0)]
    h = float(np.arctan2(plan.fwd[30, 1], plan.fwd[30, 0])) + np.pi
    for ax, hits in ((0.0, True), (-6.0, False)):
        car = actor(*p, heading=h, speed=10.0, ax=ax)
        s2 = dataclasses.replace(snap, actors=(car,))
        acts = fc.actors_near(s2, s2.ego.position, 60.0)
        t_hit, _ = fc.first_overlap(cfg, plan, acts, s2.ego, plan.base, s_e, 2.0, 2.5)
        assert (t_hit is not None) == hits


def test_lane_following_keeps_the_lane_and_stops_at_a_red_line():
    snap = snapshot_of("VanillaSignalizedTurnEncounterRedLight", {"turn": "left"})
    tl = snap.lights[0]
    lane, s_line = tl.lanes[0]
    ln = snap.road.lane(lane)
    t = np.arange(0.0, 8.01, 0.25)
    red = tuple(dataclasses.replace(x, state="red") for x in snap.lights)
    snap = dataclasses.replace(snap, lights=red)
    # 30 m before the line at 6 m/s: 0.6 m/s2 to stop, so it stops at the line.
    p0 = ln.position(s_line - 30.0, 0.0)
    a = actor(*p0, heading=ln.heading_at(s_line - 30.0), speed=6.0, lane=lane)
    pts, lanes = fc.follow_lane(snap, a, t)
    front = [ln.local_coordinates(q)[0] + a.length / 2 for q in pts]
    assert max(front) == pytest.approx(s_line, abs=0.3)
    assert np.allclose([ln.local_coordinates(q)[1] for q in pts], 0.0, atol=1e-6)
    # 10 m before it at 12 m/s, not braking: 7.2 m/s2 needed, taken to run the light.
    p0 = ln.position(s_line - 10.0 - a.length / 2, 0.0)
    a = actor(*p0, heading=ln.heading_at(0.0), speed=12.0, lane=lane)
    pts, lanes = fc.follow_lane(snap, a, t)
    assert len(lanes) > 1 and lanes[1] in ln.successors
    # It keeps 12 m/s (3 m a step) past the line until its lanes run out, where it stands.
    road_left = ln.length - ln.local_coordinates(pts[0])[0] + sum(snap.road.lane(x).length for x in lanes[1:])
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert steps.sum() == pytest.approx(min(12.0 * 8.0, road_left), abs=0.05)
    moving = steps[steps > 1e-9]
    assert np.allclose(moving[:-1], 12.0 * 0.25) and moving[-1] <= 12.0 * 0.25 + 1e-9
    # Green: no stop either.
    assert fc.red_line_gap(dataclasses.replace(snap, lights=()), a) is None


def test_a_turning_car_off_its_lane_heading_is_rolled_out_with_its_yaw_rate():
    snap = snapshot_of("ParkingCutIn")
    ln = snap.road.lane(snap.ego.lane)
    p0 = ln.position(60.0, 2.0)
    a = actor(*p0, heading=ln.heading_at(60.0) - 0.4, speed=5.0, yaw_rate=0.3, lane=snap.ego.lane)
    t = np.array([0.0, 1.0, 2.0])
    pts, _ = fc.follow_lane(snap, a, t)
    want, _ = fc.ctrv(a.position, a.heading, 5.0, 0.3, t)
    assert np.allclose(pts, want[0])


def test_first_overlap_with_a_standing_car_ahead(cfg):
    snap = snapshot_of("ParkingCutIn")
    plan = RoutePlan(cfg, snap)
    s_e = plan.locate(snap.ego.position, 0.0)
    p = plan.base[plan.index(s_e + 20.0)]
    h = float(np.arctan2(plan.fwd[20, 1], plan.fwd[20, 0]))
    snap = dataclasses.replace(snap, actors=(actor(*p, heading=h),))
    acts = fc.actors_near(snap, snap.ego.position, 60.0)
    t_hit, who = fc.first_overlap(cfg, plan, acts, snap.ego, plan.base, s_e, 10.0, 2.5)
    # Ego box (x1.3 long) front meets the car box (x1.2 long) rear: 20 - 3.25 - 2.76 = 14 m at 10 m/s.
    assert who == "vehicle:50" and t_hit == pytest.approx(1.5, abs=cfg.forecast_dt)
    # The same car 3 lanes aside: no overlap.
    q = p + 10.5 * plan.right[20]
    snap2 = dataclasses.replace(snap, actors=(actor(*q, heading=h),))
    acts = fc.actors_near(snap2, snap2.ego.position, 60.0)
    assert fc.first_overlap(cfg, plan, acts, snap2.ego, plan.base, s_e, 10.0, 2.5) == (None, None)


def test_a_standing_pedestrian_is_forecast_where_it_stands(cfg):
    # A pedestrian at the kerb 8 m ahead, 3.5 m right of the path, facing it. Walking (even
    # slower than the floor speed) it is forecast into the path at ped_min_speed; standing it
    # stays put, and the kerb cap (kerb_hazards) is what slows the ego for it. Forecast walking
    # at the floor speed, a waiting pedestrian stopped the ego short of the 6 m that trigger
    # its walk (ParkingCrossingPedestrian).
    snap = snapshot_of("ParkingCutIn")
    plan = RoutePlan(cfg, snap)
    s_e = plan.locate(snap.ego.position, 0.0)
    k = plan.index(s_e + 8.0)
    h = float(np.arctan2(plan.fwd[k, 1], plan.fwd[k, 0])) - np.pi / 2  # facing the path
    kerb = plan.base[k] + 3.5 * plan.right[k]
    for speed, hit in ((0.0, False), (0.2, True), (1.0, True)):
        ped = actor(*kerb, heading=h, speed=speed, kind="pedestrian", aid=3, length=0.6,
                    width=0.6)
        s2 = dataclasses.replace(snap, actors=(ped,))
        acts = fc.actors_near(s2, s2.ego.position, 60.0)
        t_hit, who = fc.first_overlap(cfg, plan, acts, s2.ego, plan.base, s_e, 2.0, 2.5)
        assert (t_hit is not None) == hit, speed
        if hit:
            assert who == "pedestrian:3"
    ped = actor(*kerb, heading=h, kind="pedestrian", aid=3, length=0.6, width=0.6)
    s2 = dataclasses.replace(snap, actors=(ped,))
    assert fc.kerb_hazards(cfg, plan, fc.actors_near(s2, s2.ego.position, 60.0), plan.base, s_e)


def test_kerb_hazards_by_where_a_walker_stands_and_how_it_faces(cfg):
    snap = snapshot_of("ParkingCutIn")
    plan = RoutePlan(cfg, snap)
    k = 30
    h_path = float(np.arctan2(plan.fwd[k, 1], plan.fwd[k, 0]))
    kerb = plan.base[k] + 4.0 * plan.right[k]  # right of the path
    cases = {
        "facing the road": (actor(*kerb, heading=h_path - np.pi / 2, kind="pedestrian", aid=1,
                                  length=0.6, width=0.6), True),
        "facing along the road": (actor(*kerb, heading=h_path, kind="pedestrian", aid=2,
                                        length=0.6, width=0.6), False),
        "walking away": (actor(*kerb, heading=h_path + np.pi / 2, speed=1.5, kind="pedestrian",
                               aid=3, length=0.6, width=0.6), False),
        "far from the road": (actor(*(plan.base[k] + 12.0 * plan.right[k]),
                                    heading=h_path - np.pi / 2, kind="pedestrian", aid=4,
                                    length=0.6, width=0.6), False),
        "standing car in the next lane": (actor(*(plan.base[k] + 3.5 * plan.right[k]),
                                                heading=h_path, aid=5), True),
        "parked prop in the next lane": (actor(*(plan.base[k] + 3.5 * plan.right[k]),
                                               heading=h_path, kind="parked", aid=6), False),
        "oncoming car standing": (actor(*(plan.base[k] - 3.5 * plan.right[k]),
                                        heading=h_path + np.pi, aid=7), False),
    }
    for name, (a, flagged) in cases.items():
        s2 = dataclasses.replace(snap, actors=(a,))
        acts = fc.actors_near(s2, s2.ego.position, 60.0)
        out = fc.kerb_hazards(cfg, plan, acts, plan.base, 0.0)
        assert bool(out) == flagged, name
        if flagged:
            assert abs(out[0][0] - plan.s[k]) < 3.0, name


def test_headings_of_a_trajectory_are_its_tangents():
    """Central differences: on an arc each position's heading is the tangent there (a step's
    own heading turns half the step's angle ahead); where it stands, the last heading."""
    phi = np.arange(0.0, 1.6, 0.4)
    pts = 5.0 * np.stack([np.cos(phi), np.sin(phi)], 1)
    h = fc.headings(pts, 0.0)
    tangent = phi + np.pi / 2
    assert np.allclose(h[1:-1], tangent[1:-1], atol=1e-9)
    assert np.all(np.abs(h[[0, -1]] - tangent[[0, -1]]) < 0.21)  # one-sided at the ends
    still = fc.headings(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]), 0.3)
    assert np.allclose(still, [0.0, 0.0, 0.0, 0.0])
    assert np.allclose(fc.headings(np.zeros((3, 2)), 0.3), 0.3)
