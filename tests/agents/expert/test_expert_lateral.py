"""Lane-change and overtake layer: merge timing, gap tests, the route's lane changes, shifts."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import drive_route, snapshot_of
from test_expert_forecast import actor

from eta_bench.agents.expert import lateral as lt
from eta_bench.agents.expert.forecast import actors_near
from eta_bench.agents.expert.route import RoutePlan


def test_merge_time_known_answers(cfg):
    a = cfg.idm_acc
    # From standing over 4 m at a: t = sqrt(2 d / a).
    t, v = lt.merge_time(cfg, 4.0, 0.0, 20.0)
    assert t == pytest.approx(np.sqrt(8.0 / a)) and v == pytest.approx(a * t)
    # Already at the nominal speed: d / v.
    t, v = lt.merge_time(cfg, 30.0, 10.0, 10.0)
    assert t == pytest.approx(3.0) and v == 10.0


def test_lane_safe_against_cars_in_the_target_lane(cfg):
    snap = snapshot_of("SequentialLaneChange")
    snap = dataclasses.replace(snap, actors=())
    ego = snap.ego
    a, b, i = ego.lane
    lanes = snap.road.road_lanes(a, b)
    other = next(li for li in lanes if li != ego.lane)
    ln = snap.road.lane(other)
    s0, _ = ln.local_coordinates(ego.position)
    p_m = ln.position(s0 + 15.0, 0.0)
    assert lt.lane_safe(cfg, snap, actors_near(snap, ego.position, 60.0), {other}, p_m, 1.5, 10.0)
    beside = actor(*ln.position(s0, 0.0), heading=ln.heading_at(s0), speed=10.0, lane=other)
    s2 = dataclasses.replace(snap, actors=(beside,))
    assert not lt.lane_safe(cfg, s2, actors_near(s2, ego.position, 60.0), {other}, p_m, 1.5, 10.0)
    # The same car beside the ego, when the target is the lane on the other side: no matter.
    assert lt.lane_safe(cfg, s2, actors_near(s2, ego.position, 60.0), {("x", "y", 9)}, p_m, 1.5,
                        10.0)
    far = actor(*ln.position(s0 + 80.0, 0.0), heading=ln.heading_at(s0), speed=12.0, lane=other)
    s3 = dataclasses.replace(snap, actors=(far,))
    assert lt.lane_safe(cfg, s3, actors_near(s3, ego.position, 90.0), {other}, p_m, 1.5, 10.0)


def test_route_lane_changes_become_bridges(cfg):
    snap = snapshot_of("HighwayExit")
    plan = RoutePlan(cfg, snap)
    bridges = lt.route_bridges(cfg, plan)
    changes = [g for g in plan.legs if g.command in (5, 6)]
    assert len(bridges) == len(changes) > 0
    for br in bridges:
        assert br.s_early <= br.s_a < br.s_b <= br.deadline
        assert abs(abs(br.D) - 3.5) < 0.5


def test_shifts_ramp_in_and_out(cfg):
    snap = snapshot_of("ParkingCutIn")
    plan = RoutePlan(cfg, snap)
    lp = lt.LateralPlanner(cfg, plan)
    lp.bridges = []
    lp.shifts = [lt.Shift(20.0, 10.0, 50.0, 10.0, -3.5)]
    sh = lp._compute_shift()
    assert sh[plan.index(19.0)] == 0.0 and sh[plan.index(25.0)] == pytest.approx(-1.75)
    assert np.allclose(sh[plan.index(30.0):plan.index(50.0) + 1], -3.5)
    assert sh[plan.index(55.0)] == pytest.approx(-1.75) and sh[plan.index(61.0)] == 0.0


def test_oncoming_car_that_can_stop_short_of_the_zone_lets_the_ego_pass(cfg):
    """The pass through the oncoming lane: a car too close to arrive after the ego is back in
    its lane, braking already, still lets it go where, reacting and braking comfortably, it
    stands short of the zone's end; closer, or not braking, it does not."""
    snap = snapshot_of("AccidentTwoWays")
    plan = RoutePlan(cfg, snap)
    lp = lt.LateralPlanner(cfg, plan)
    s_e = plan.locate(snap.ego.position, 0.0)
    zone_end = s_e + 40.0
    f = plan.fwd[plan.index(zone_end)]
    p_end = plan.base[plan.index(zone_end)] - lt.LANE_SHIFT * plan.right[plan.index(zone_end)]
    h = float(np.arctan2(-f[1], -f[0]))
    v = 12.0
    stop = lt.oncoming_stop(cfg, v)
    assert stop == pytest.approx(v * cfg.overtake_oncoming_reaction + v * v / (2 * cfg.overtake_oncoming_decel))

    def clear(d_end, brake=True):
        car = actor(*(p_end + d_end * f), heading=h, speed=v, brake=brake)
        return lp._oncoming_clear(dataclasses.replace(snap, actors=(car,)), s_e, 0.0, 12.0, zone_end)

    assert clear(stop + cfg.overtake_oncoming_gap + 2.0)
    assert not clear(stop + cfg.overtake_oncoming_gap - 2.0)
    # Not braking (it may not have seen the ego): not yet, but the ego is to show itself.
    assert not clear(stop + cfg.overtake_oncoming_gap + 2.0, brake=False) and lp.show_to
    assert not clear(stop + cfg.overtake_oncoming_gap - 2.0, brake=False) and not lp.show_to
    # Standing in the zone: never.
    car = actor(*(p_end - 5.0 * f), heading=h, speed=0.0)
    assert not lp._oncoming_clear(dataclasses.replace(snap, actors=(car,)), s_e, 0.0, 12.0, zone_end)


def test_bicycles_at_the_lane_edge_are_passed_inside_the_own_lane(cfg):
    """Bicycles riding at the lane's right edge: the ego nudges left within its own lane (no pass
    through the oncoming lane, whatever comes there), keeps the margin to them, and keeps the
    nudge while they ride on beside its path."""
    snap = snapshot_of("HazardAtSideLaneTwoWays")
    plan = RoutePlan(cfg, snap)
    lp = lt.LateralPlanner(cfg, plan)
    lp.bridges = []
    s_e, v = plan.locate(snap.ego.position, 0.0), 8.0
    lat_bike = 0.275 * lt.LANE_SHIFT

    def bike(s, aid):
        k = plan.index(s)
        f = plan.fwd[k]
        return actor(*(plan.base[k] + lat_bike * plan.right[k]), heading=float(np.arctan2(f[1], f[0])),
                     speed=3.0, kind="bicycle", length=1.8, width=0.6, aid=aid)

    k = plan.index(s_e + 60.0)
    f = plan.fwd[k]
    oncoming = actor(*(plan.base[k] - lt.LANE_SHIFT * plan.right[k]),
                     heading=float(np.arctan2(-f[1], -f[0])), speed=10.0, aid=9)
    busy = dataclasses.replace(snap, actors=(bike(s_e + 25.0, 1), bike(s_e + 34.0, 2), oncoming))
    lp.update(busy, actors_near(busy, snap.ego.position, 80.0), s_e, v, 12.0)
    (sh,) = lp.shifts
    assert -cfg.overtake_nudge_max < sh.offset < 0
    # The ego's right side clears the bicycles' left side by the margin.
    assert -sh.offset + cfg.overtake_nudge_margin - 1e-6 >= 1.0 - (lat_bike - 0.3)
    # Overtaking at 12 m/s bicycles at 3 m/s, the nudge reaches past where they will be.
    assert sh.s1 > s_e + 34.0 + 3.0 * (34.0 - s_e + 10.0) / 9.0
    # They ride on further than planned: the nudge lasts until the ego is past them.
    s1, s_e2 = sh.s1, sh.s1 - 6.0
    later = dataclasses.replace(snap, actors=(bike(s1 + 1.0, 2),))
    lp.update(later, actors_near(later, plan.base[plan.index(s_e2)], 80.0), s_e2, v, 12.0)
    assert lp.shifts == [sh] and sh.s1 == pytest.approx(s1 + 1.0 + 0.9 + 2.5 + 2.0, abs=1.0)  # 1 m path steps


def _target_lane(snap):
    """The ego's lane on SequentialLaneChange's three-lane road and the one to its left."""
    a, b, i = snap.ego.lane
    other = (a, b, i - 1)
    return snap.road.lane(other), other


def test_lane_safe_follower_by_the_braking_it_needs(cfg):
    """A car behind in the target lane lets the ego in when it keeps the time gap and matches
    the ego's speed braking at most follower_brake; closing faster on the same gap, it does not."""
    snap = dataclasses.replace(snapshot_of("SequentialLaneChange"), actors=())
    ln, other = _target_lane(snap)
    s0, _ = ln.local_coordinates(snap.ego.position)
    p_m, t_m, v_m = ln.position(s0, 0.0), 0.0, 10.0
    vv = 12.0
    gap_t = vv * cfg.lane_change_follower_time_gap + lt.MERGE_GAP  # the time gap's least gap
    # Closing at 2 m/s: (2^2) / (2 (gap - MERGE_GAP)) <= follower_brake from gap_t on.
    ok_gap = max(gap_t, lt.MERGE_GAP + 4.0 / (2 * cfg.lane_change_follower_brake)) + 0.5

    def safe(gap, v_follow):
        c = 4.6 / 2 + 2.5 + gap  # centre distance behind the ego
        car = actor(*ln.position(s0 - c, 0.0), heading=ln.heading_at(s0), speed=v_follow,
                    lane=other)
        s2 = dataclasses.replace(snap, actors=(car,))
        return lt.lane_safe(cfg, s2, actors_near(s2, snap.ego.position, 60.0), {other}, p_m,
                            t_m, v_m)

    assert safe(ok_gap, vv)
    assert not safe(gap_t - 0.5, vv)  # inside the time gap
    # The same gap, closing at 10 m/s: 100 / (2 (gap - 2)) is far above follower_brake.
    assert not safe(ok_gap, 20.0)


def test_lean_only_where_no_car_is_beside_and_the_car_behind_can_brake(cfg):
    """A lean puts the ego within the target lane's reach: not while a car rides beside the ego
    or comes beside it before the lean is seen, nor when the car behind would need more than
    LEAN_BRAKE to stay behind it; a car far behind, or one ahead clear of the ego, is no bar."""
    snap = dataclasses.replace(snapshot_of("SequentialLaneChange"), actors=())
    plan = RoutePlan(cfg, snap)
    ln, other = _target_lane(snap)
    s_e = plan.locate(snap.ego.position, 0.0)
    s0, _ = ln.local_coordinates(snap.ego.position)
    v = 8.0

    def lean(d, speed, brake=False):
        car = actor(*ln.position(s0 + d, 0.0), heading=ln.heading_at(s0), speed=speed,
                    lane=other, ax=-3.0 if brake else 0.0)
        s2 = dataclasses.replace(snap, actors=(car,))
        return lt.lean_safe(cfg, s2, actors_near(s2, snap.ego.position, 60.0), plan, {other},
                            s_e, v)

    assert lean(0.0, v) is False  # beside
    assert lean(12.0, v) is True  # ahead, clear
    assert lean(-40.0, v + 2.0) is True  # far behind, a little faster
    # 9 m behind (centres) at 14 m/s: beside the ego before the lean is seen.
    assert lean(-9.0, 14.0) is False
    # 25 m behind at 20 m/s: not beside by then, but 12 m/s to shed in a few metres.
    t_l = max(lt.LEAN_SEEN * cfg.lane_change_ramp_min / v, lt.LEAN_TIME_MIN)
    d1 = -25.0 + 12.0 * t_l
    gap = -d1 - (4.6 + 5.0) / 2
    assert 144.0 / (2 * (gap - lt.MERGE_GAP)) > lt.LEAN_BRAKE and lean(-25.0, 20.0) is False


@pytest.mark.slow
@pytest.mark.parametrize("route_id", ["0067", "0089", "0153"])
def test_former_lane_change_collisions_drive_clean(route_id):
    """bench2drive220 routes where the ego leaned into a car beside it while waiting to change
    lane (HighwayExit 0067, MergerIntoSlowTraffic 0089, SequentialLaneChange 0153): they complete
    without a collision now."""
    from eta_bench.record import EventKind

    env = drive_route(route_id)
    assert env.monitor.termination.value == "reached"
    assert not [e for e in env.monitor.events if e.kind == EventKind.COLLISION_VEHICLE]
