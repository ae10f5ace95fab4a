"""Junction layer: where the ego waits, and whether a crossing car keeps it waiting."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import snapshot_of
from test_expert_forecast import actor

from eta_bench.agents.expert import junction as jc
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.sim.roads import LANE_WIDTH


def _setup(cfg, turn="left"):
    snap = snapshot_of("VanillaNonSignalizedTurn", {"turn": turn})
    snap = dataclasses.replace(snap, actors=())
    plan = RoutePlan(cfg, snap)
    (gate,) = jc.junction_gates(cfg, plan, snap)
    return snap, plan, gate


def test_gate_and_conflict_point(cfg):
    snap, plan, gate = _setup(cfg)
    assert 0.0 < gate.s_in < gate.s_out < plan.s[-1] and not gate.signalised
    assert gate.s_in - 10.0 <= gate.s_conflict <= gate.s_out
    # At the conflict point the ego's centre comes within highway-env's reach of another lane.
    p = plan.base[plan.index(gate.s_conflict)]
    d = min(abs(snap.road.lane(li).local_coordinates(p)[1]) for li in snap.road.lanes
            if snap.road.lane(li).on_lane(p, 5.0) and li not in {leg.lane for leg in plan.legs})
    assert d < 0.5 * LANE_WIDTH + 1.0 + cfg.junction_conflict_margin + 0.5


def test_clear_without_traffic_and_not_with_a_crossing_car(cfg):
    snap, plan, gate = _setup(cfg)
    s_e = gate.s_in - 8.0
    assert not jc.conflicts(cfg, plan, snap, plan.base, s_e, 5.0, 8.0, gate.s_out)
    # A car on another arm's approach, timed to reach the ego's path in the box when the ego does.
    k = plan.index(0.5 * (gate.s_in + gate.s_out))
    conflict = plan.base[k]
    for arm, li in dict(snap.road.junctions[0].approaches).items():
        ln = snap.road.lane(li)
        if li == snap.ego.lane:
            continue
        end = ln.position(ln.length, 0.0)
        if np.linalg.norm(end - conflict) > 25.0:
            continue
        t_ego = (plan.s[k] - s_e) / 6.0
        dist = t_ego * 8.0 - np.linalg.norm(end - conflict)
        p = ln.position(ln.length - dist, 0.0)
        car = actor(*p, heading=ln.heading_at(ln.length - dist), speed=8.0, lane=li)
        busy = dataclasses.replace(snap, actors=(car,))
        if jc.conflicts(cfg, plan, busy, plan.base, s_e, 5.0, 8.0, gate.s_out):
            break
    else:
        raise AssertionError("no crossing car kept the ego waiting")
    # The same car far away (beyond the forecast's reach) does not.
    far = dataclasses.replace(car, x=car.x - 200.0 * np.cos(car.heading),
                              y=car.y - 200.0 * np.sin(car.heading))
    assert not jc.conflicts(cfg, plan, dataclasses.replace(snap, actors=(far,)), plan.base, s_e,
                             5.0, 8.0, gate.s_out)


def test_gate_limit_stops_short_of_the_conflict(cfg):
    snap, plan, gate = _setup(cfg)
    s_e = gate.s_in - 20.0
    assert jc.gate_limits(cfg, plan, snap, [gate], lambda s: False, plan.base, s_e, 5.0, 8.0) == []
    # A stop sign not yet served: the sign's own line holds the ego, not the gate.
    assert jc.gate_limits(cfg, plan, snap, [gate], lambda s: True, plan.base, s_e, 5.0, 8.0) == []


def test_circle_gap_side_by_side_and_crossing():
    """Two cars side by side in adjacent lanes are a lane width apart; a car across the other's
    path is closer than two circle radii."""
    t = np.arange(3)
    a = np.stack([2.0 * t, np.zeros(3)], 1)
    b = np.stack([2.0 * t, np.full(3, LANE_WIDTH)], 1)
    d = jc.circle_gap(a, np.zeros(3), b, np.zeros(3))
    assert d.shape == (3, 3) and np.min(d) == pytest.approx(LANE_WIDTH)
    across = np.array([[2.0, 1.0]])
    d2 = jc.circle_gap(a, np.zeros(3), across, np.array([np.pi / 2]))
    assert d2[1, 0] < 1.0
    # Headings come from the steps, the last one held where the car stands.
    h = jc.headings(np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 1.0]]), 0.3)
    assert np.allclose(h, np.pi / 2)
    assert np.allclose(jc.headings(np.zeros((3, 2)), 0.3), 0.3)


def test_a_car_in_the_lane_beside_the_waiting_point_does_not_hold_the_ego(cfg):
    """A car driving past in the lane beside the ego's (the oncoming lane of a left turn) is no
    conflict while the ego still waits beside it; one crossing the ego's path is."""
    snap, plan, gate = _setup(cfg)
    s_e = gate.s_in - 3.0
    back = -plan.fwd[plan.index(s_e)]
    p_e = plan.base[plan.index(s_e)]
    # Beside the ego, driving away from the junction the way the ego came.
    side = p_e - LANE_WIDTH * plan.right[plan.index(s_e)] + 2.0 * back
    h = float(np.arctan2(back[1], back[0]))
    li = snap.road.closest_lane(side, h)
    car = actor(*side, heading=h, speed=8.0, lane=li)
    busy = dataclasses.replace(snap, actors=(car,))
    assert not jc.conflicts(cfg, plan, busy, plan.base, s_e, 0.0, 8.0, gate.s_out)


def test_a_committed_gate_is_asked_again_once_the_ego_stands_short_of_the_conflict(cfg):
    snap, plan, gate = _setup(cfg)
    gate.state = "go"
    s_e = gate.s_in - 3.0
    # Rolling on: the commitment holds.
    jc.gate_limits(cfg, plan, snap, [gate], lambda s: False, plan.base, s_e, 5.0, 8.0)
    assert gate.state == "go"
    # Standing short of the conflict (the box forecast stopped it): the gate asks again.
    jc.gate_limits(cfg, plan, snap, [gate], lambda s: False, plan.base, s_e, 0.0, 8.0)
    assert gate.state == "wait"


def _crossing_walker(plan, s_cross, t_meet, speed, kind):
    """A walker crossing the ego's path at route s s_cross, timed to be there after t_meet [s],
    perpendicular to the path."""
    k = plan.index(s_cross)
    across = plan.right[k]  # it comes from the left, walking right
    p = plan.base[k] - across * speed * t_meet
    length, width = (1.8, 0.6) if kind == "bicycle" else (0.6, 0.6)
    return actor(*p, heading=float(np.arctan2(across[1], across[0])), speed=speed, kind=kind,
                 length=length, width=width)


@pytest.mark.parametrize("kind,speed", [("bicycle", 8.0), ("pedestrian", 1.5)])
def test_a_crossing_walker_closes_the_gate(cfg, kind, speed):
    """A bicycle or pedestrian crossing the ego's path in the box when the ego gets there keeps
    it waiting; the same walker already past the path, or far from it, does not."""
    snap, plan, gate = _setup(cfg)
    s_e, v = gate.s_in - 8.0, 5.0
    s_cross = 0.5 * (gate.s_in + gate.s_out)
    # The ego's arrival there, as the gate's conflicts forecast it (speed capped at 8 m/s).
    t_ego = (np.sqrt(v * v + 2 * cfg.junction_go_acc * (s_cross - s_e)) - v) / cfg.junction_go_acc
    w = _crossing_walker(plan, s_cross, t_ego, speed, kind)
    assert jc.conflicts(cfg, plan, dataclasses.replace(snap, actors=(w,)), plan.base,
                                 s_e, v, 8.0, gate.s_out)
    for t_meet in (-3.0, 60.0 / speed):
        w = _crossing_walker(plan, s_cross, t_meet, speed, kind)
        assert not jc.conflicts(cfg, plan, dataclasses.replace(snap, actors=(w,)), plan.base,
                                 s_e, v, 8.0, gate.s_out), t_meet
    # Standing on the kerb it is not the gate's (the kerb cap's) business.
    w = dataclasses.replace(_crossing_walker(plan, s_cross, t_ego, speed, kind), speed=0.0,
                            vx=0.0, vy=0.0)
    assert not jc.conflicts(cfg, plan, dataclasses.replace(snap, actors=(w,)), plan.base, s_e,
                             v, 8.0, gate.s_out)


def test_standing_in_the_box_the_gate_asks_again(cfg):
    """A committed ego stopped in the box (by the box forecast) waits there while the crossing
    is not clear, and goes once it is."""
    snap, plan, gate = _setup(cfg)
    gate.state, gate.rolling = "go", True  # it went and has moved since
    s_e = 0.5 * (gate.s_in + gate.s_out) - 4.0
    s_cross = s_e + 6.0
    w = _crossing_walker(plan, s_cross, 2.5, 8.0, "bicycle")
    busy = dataclasses.replace(snap, actors=(w,))
    out = jc.gate_limits(cfg, plan, busy, [gate], lambda s: False, plan.base, s_e, 0.0, 8.0)
    assert gate.state == "wait" and [why for _, why in out] == ["junction_yield"]
    assert out[0][0] == pytest.approx(s_e + 2.5)  # hold where it stands
    assert jc.gate_limits(cfg, plan, snap, [gate], lambda s: False, plan.base, s_e, 0.0, 8.0) == []
