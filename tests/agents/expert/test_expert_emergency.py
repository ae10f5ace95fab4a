"""Yielding to an emergency vehicle (the lateral layer's lean, then the lane change) and the
routes of bench2drive220 that stood or failed to yield: the expert on the real builders."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import drive_route, snapshot_of
from test_expert_forecast import actor

from eta_bench.agents.expert import lateral as lt
from eta_bench.agents.expert.forecast import actors_near
from eta_bench.agents.expert.route import RoutePlan
from eta_bench.record import EventKind


def _yield_scene(cfg, side_car: bool):
    """YieldToEmergencyVehicle's road: the ego in the left lane at 8 m/s, an emergency vehicle
    20 m behind it, and (side_car) a car at 8 m/s beside it in the right lane."""
    snap = snapshot_of("YieldToEmergencyVehicle")
    ego = snap.ego
    a, b, i = ego.lane
    own, side = snap.road.lane(ego.lane), snap.road.lane((a, b, i + 1))
    s0, _ = own.local_coordinates(ego.position)
    h = own.heading_at(s0)
    ev = actor(*own.position(s0 - 20.0, 0.0), heading=h, speed=12.0, kind="emergency",
               lane=ego.lane, aid=60, length=6.0, width=2.2)
    cars = [ev]
    if side_car:
        cars.append(actor(*side.position(s0, 0.0), heading=h, speed=8.0, lane=(a, b, i + 1),
                          aid=61))
    snap = dataclasses.replace(snap, actors=tuple(cars))
    plan = RoutePlan(cfg, snap)
    return snap, plan, plan.locate(ego.position, 0.0)


def test_with_a_car_beside_it_leans_towards_the_side_lane_then_changes_from_the_lean(cfg):
    snap, plan, s_e = _yield_scene(cfg, side_car=True)
    lp = lt.LateralPlanner(cfg, plan)
    lp.update(snap, actors_near(snap, snap.ego.position, 60.0), s_e, 8.0, 8.0)
    assert not lp.ev_yield
    assert [(sh.kind, sh.offset) for sh in lp.shifts] == [("emergency_lean",
                                                           cfg.lane_change_nudge)]
    far = plan.index(s_e + 30.0)
    assert lp.shift[far] == pytest.approx(cfg.lane_change_nudge)  # right: towards the side lane
    # The car beside has dropped back (the lean): the ego changes lane, from the lean on.
    free, _, _ = _yield_scene(cfg, side_car=False)
    lp.update(free, actors_near(free, free.ego.position, 60.0), s_e, 8.0, 8.0)
    assert lp.ev_yield
    assert lp.shift[far] == pytest.approx(lt.LANE_SHIFT)
    # The change carries on from the lean: the path never turns back towards the own lane.
    assert np.all(np.diff(lp.shift[plan.index(s_e):far]) >= -1e-9)


def test_a_free_side_lane_is_taken_at_once(cfg):
    snap, plan, s_e = _yield_scene(cfg, side_car=False)
    lp = lt.LateralPlanner(cfg, plan)
    lp.update(snap, actors_near(snap, snap.ego.position, 60.0), s_e, 8.0, 8.0)
    assert lp.ev_yield and [sh.kind for sh in lp.shifts] == ["emergency"]


def _incidents(env) -> set:
    return {e.kind for e in env.monitor.events if e.kind != EventKind.MIN_SPEED}


@pytest.mark.slow
def test_yields_to_the_emergency_vehicle_through_background_traffic():
    # Route 0216: a background car rides beside the ego in the right lane; the ego had gone
    # on in front of the emergency vehicle, the gap test never passing.
    lanes = []
    env = drive_route("0216", lambda env, agent: lanes.append(env.world.ego.lane_index[2]))
    assert env.monitor.termination.value == "reached"
    assert not _incidents(env), _incidents(env)
    assert lanes[-1] == 1 and lanes[0] == 0


@pytest.mark.slow
def test_walks_up_to_a_waiting_pedestrian_until_it_crosses():
    # Route 0131: the ego stood 6.8 m from a pedestrian waiting at the kerb (its walk starts
    # at 6 m or 2.15 s) until blocked.
    walked = []
    env = drive_route("0131", lambda env, agent: walked.extend(
        w.speed for w in env.world.walkers if w.kind == "pedestrian" and w.speed > 0))
    assert env.monitor.termination.value == "reached"
    assert not _incidents(env), _incidents(env)
    assert walked  # the pedestrian crossed in front of it


@pytest.mark.slow
def test_the_priority_taking_emergency_vehicle_leaves_at_its_exit():
    # Route 0118: the emergency vehicle drove on past its exit into the ego's route, crashed
    # into a car there and stood in the ego's lane for good.
    lanes = []  # the emergency vehicle's lane each tick it is in the world

    def each(env, agent):
        lanes.extend(tuple(v.lane_index) for v in env.world.road.vehicles
                     if v.kind == "emergency")

    env = drive_route("0118", each)
    assert env.monitor.termination.value == "reached"
    assert not _incidents(env), _incidents(env)
    legs = env.world.route.legs
    shared_exit, continuation = tuple(legs[-2].lane), tuple(legs[-1].lane)
    assert shared_exit in lanes  # it crossed the junction into the ego's exit
    # It leaves there, 10 m past the junction (the tick it enters the continuation at most).
    assert lanes.count(continuation) <= 1
    assert not any(v.kind == "emergency" for v in env.world.road.vehicles)
