"""Junction layer: cars that can stop for the ego yield to it, the ego edges in to wait, and the
box forecast takes the cars of a claimed crossing to brake."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import snapshot_of
from test_expert_forecast import actor

from eta_bench.agents.expert import forecast as fc
from eta_bench.agents.expert import junction as jc
from eta_bench.agents.expert.config import EGO_L, EGO_W
from eta_bench.agents.expert.route import RoutePlan


def _polyline_distance(pts: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Least distance [m] of each point (N, 2) to a polyline (K, 2)."""
    a, b = line[:-1], line[1:]
    d = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    u = np.clip(np.einsum("nkj,kj->nk", pts[:, None, :] - a[None], d) / L2, 0.0, 1.0)
    q = a[None] + u[..., None] * d[None]
    return np.linalg.norm(pts[:, None, :] - q, axis=-1).min(axis=1)


def _setup(cfg):
    """A left turn at a plain four-way crossing, no traffic; the oncoming approach lane."""
    snap = snapshot_of("VanillaNonSignalizedTurn", {"turn": "left"})
    snap = dataclasses.replace(snap, actors=())
    plan = RoutePlan(cfg, snap)
    (gate,) = jc.junction_gates(cfg, plan, snap)
    onc = dict(snap.road.junctions[0].approaches)[3]
    return snap, plan, gate, onc


def _oncoming(snap, lane, dist_to_end, speed=8.0, aid=50, ax=0.0):
    """A car on the oncoming approach, its centre dist_to_end [m] before the box."""
    ln = snap.road.lane(lane)
    s = ln.length - dist_to_end
    p = ln.position(s, 0.0)
    return actor(*p, heading=ln.heading_at(s), speed=speed, lane=lane, aid=aid, ax=ax)


def _with(snap, *cars):
    return dataclasses.replace(snap, actors=tuple(cars))


def _nose(cfg, snap, plan, gate, onc):
    """The route s of the ego's centre where it waits edged in for the oncoming lane."""
    near = _with(snap, _oncoming(snap, onc, 8.0))
    return jc.nose_s(cfg, plan, near, plan.base, gate.s_in - EGO_L / 2, gate.s_out)


def test_a_far_car_yields_a_near_one_does_not(cfg):
    """Standing edged in, the ego would meet an oncoming car 25 m out at 8 m/s: that car can
    stop comfortably once the ego is in its path, so it yields; 5 m out it cannot."""
    snap, plan, gate, onc = _setup(cfg)
    s_e = _nose(cfg, snap, plan, gate, onc)
    seen = {}
    for dist in (5.0, 25.0):
        busy = _with(snap, _oncoming(snap, onc, dist))
        conf = jc.conflicts(cfg, plan, busy, plan.base, s_e, 0.0, 6.0, gate.s_out)
        assert len(conf) == 1 and not conf[0].merge
        seen[dist] = conf[0].yields
        assert jc.conflicts(cfg, plan, busy, plan.base, s_e, 0.0, 6.0, gate.s_out)
    assert seen == {5.0: False, 25.0: True}
    # From the box's edge the ego takes longer to get into the car's path: 25 m is too near.
    busy = _with(snap, _oncoming(snap, onc, 25.0))
    (c,) = jc.conflicts(cfg, plan, busy, plan.base, gate.s_in - EGO_L / 2, 0.0, 6.0, gate.s_out)
    assert not c.yields


def test_the_gate_claims_a_yielding_car_and_waits_for_one_that_is_not(cfg):
    snap, plan, gate, onc = _setup(cfg)
    s_e = _nose(cfg, snap, plan, gate, onc)
    far = _with(snap, _oncoming(snap, onc, 25.0))
    assert jc.gate_limits(cfg, plan, far, [gate], lambda s: False, plan.base, s_e, 0.0, 6.0) == []
    assert gate.state == "go" and onc in gate.claimed
    # Not moved yet, the claim holds (the ego is about to go); a near car keeps a fresh gate
    # waiting, holding the ego where it stands.
    near = _with(snap, _oncoming(snap, onc, 5.0))
    assert jc.gate_limits(cfg, plan, near, [gate], lambda s: False, plan.base, s_e, 0.0, 6.0) == []
    fresh = dataclasses.replace(gate, state="wait", claimed=frozenset())
    out = jc.gate_limits(cfg, plan, near, [fresh], lambda s: False, plan.base, s_e, 0.0, 6.0)
    assert fresh.state == "wait" and not fresh.claimed and fresh.hold is not None
    assert [why for _, why in out] == ["junction_yield"]


def test_the_waiting_ego_edges_in_clear_of_the_crossing_cars(cfg):
    """Waiting for an oncoming car that does not yield, the ego's front may go past the static
    waiting point, up to where its box stays nose_clear clear of that car's swept body."""
    snap, plan, gate, onc = _setup(cfg)
    s_e = gate.s_in - EGO_L / 2 + 1.0
    near = _with(snap, _oncoming(snap, onc, 8.0))
    static = min(gate.s_conflict - cfg.junction_wait_back + EGO_L / 2,
                 gate.s_in + cfg.junction_creep)
    (stop, why), = jc.gate_limits(cfg, plan, near, [gate], lambda s: False, plan.base, s_e, 0.0,
                                  6.0)
    assert why == "junction_yield" and stop > static + 0.5
    # The ego's box at that point (centre stop - L/2) clears the oncoming lane's swept body.
    ln = snap.road.lane(onc)
    conn = [li for (k, m), li in snap.road.junctions[0].connectors if k == 3 and m == 1][0]
    body = np.concatenate([ln.points, snap.road.lane(conn).points])

    def clearance(s_c):
        k = plan.index(s_c)
        h = np.arctan2(plan.fwd[k, 1], plan.fwd[k, 0])
        box = fc.corners(plan.base[k], h, EGO_L, EGO_W)
        return _polyline_distance(box, body).min() - 1.9 / 2

    assert clearance(stop - EGO_L / 2) >= cfg.junction_nose_clear - 0.3
    assert clearance(stop - EGO_L / 2 + 1.5) < cfg.junction_nose_clear


def test_standing_with_its_heading_behind_its_path_the_ego_edges_on_by_its_own_box(cfg):
    """Standing mid-turn, the ego's heading lags its path's, so its own box is further from the
    crossing cars' swept body than the path's box at the same s: it edges on (the box forecast
    standing with its own box) while its own box is more than
    nose_clear clear of that body, its stop point ahead by the clearance left, not once it is
    nearer."""
    snap, plan, gate, onc = _setup(cfg)
    near = _with(snap, _oncoming(snap, onc, 8.0))
    s_e = _nose(cfg, snap, plan, gate, onc) + 0.75  # the path's box within nose_clear there
    k, k_lag = plan.index(s_e), plan.index(s_e - 4.0)

    def standing(k_heading):
        ego = dataclasses.replace(near.ego, x=float(plan.base[k, 0]), y=float(plan.base[k, 1]),
                                  heading=float(np.arctan2(plan.fwd[k_heading, 1],
                                                           plan.fwd[k_heading, 0])),
                                  vx=0.0, vy=0.0, speed=0.0)
        return dataclasses.replace(near, ego=ego)

    front = s_e + EGO_L / 2
    stops = {}
    for name, kh in (("along", k), ("lagging", k_lag)):
        g = dataclasses.replace(gate, state="wait", claimed=frozenset())
        view = standing(kh)
        clear = jc.own_clearance(cfg, view)
        (stop, why), = jc.gate_limits(cfg, plan, view, [g], lambda s: False, plan.base, s_e, 0.0,
                                      6.0)
        acts = fc.actors_near(view, view.ego.position, 60.0)
        stops[name] = (stop, g.edging, clear, jc.box_view(cfg, [g], acts, s_e, 0.0, 0.0)[1])
    stop, edging, clear, view_stop = stops["along"]
    assert clear < cfg.junction_nose_clear and not edging and stop < front + 0.5
    stop, edging, clear, view_stop = stops["lagging"]
    assert clear > cfg.junction_nose_clear + 0.05 and edging
    room = (clear - cfg.junction_nose_clear) / jc.EDGE_RATE
    assert stop == pytest.approx(front + cfg.idm_s0_gate + min(room, jc.NOSE_STEP))
    assert view_stop == s_e


def test_assume_yielding_brakes_the_claimed_lanes_only(cfg):
    """A claimed car not braking yet is taken to stand where it would braking at yield_decel
    from the time the claim counted on; other cars, and one braking harder, keep their state."""
    snap, plan, gate, onc = _setup(cfg)
    car = _oncoming(snap, onc, 20.0, aid=1)
    other = _oncoming(snap, dict(snap.road.junctions[0].approaches)[0], 20.0, aid=2)
    hard = _oncoming(snap, onc, 30.0, aid=3, ax=-6.0)
    acts = fc.actors_near(_with(snap, car, other, hard), snap.ego.position, 200.0)
    assert jc.assume_yielding(cfg, [gate], acts, 0.0) is acts  # nothing claimed
    gate.state, gate.claimed, gate.brake_at = "go", frozenset({onc}), 1.0
    v, b = car.speed, cfg.junction_yield_decel
    for now, t_b in ((0.0, 1.0), (0.5, 0.5), (3.0, 0.0)):
        got = {a.actor_id: a.accel_along for a in jc.assume_yielding(cfg, [gate], acts, now).states}
        room = v * t_b + v * v / (2 * b)  # where it stands
        assert abs(got[1] + v * v / (2 * room)) < 1e-9
        assert got[2] == 0.0 and abs(got[3] + 6.0) < 1e-9


def test_box_view_stops_the_ego_forecast_where_the_gate_holds_it(cfg):
    snap, plan, gate, onc = _setup(cfg)
    acts = fc.actors_near(snap, snap.ego.position, 200.0)
    gate.hold = gate.s_in + 2.0
    s_e = gate.s_in - 6.0
    _, stop = jc.box_view(cfg, [gate], acts, s_e, 2.0, 0.0)
    assert stop == gate.hold - EGO_L / 2
    # Too fast to stop there at idm_decel: the forecast runs on.
    assert jc.box_view(cfg, [gate], acts, s_e, 8.0, 0.0)[1] is None
    gate.hold = None
    assert jc.box_view(cfg, [gate], acts, s_e, 2.0, 0.0)[1] is None
    # The ego's boxes stand at that point: their centres go no further along the route.
    t, free = fc.ego_boxes(cfg, plan, plan.base, s_e, 2.0, 6.0)
    _, held = fc.ego_boxes(cfg, plan, plan.base, s_e, 2.0, 6.0, stop=stop)
    start = plan.points(plan.base, [s_e])[0]
    free_d, held_d = (float(np.max(np.linalg.norm(b.mean(-2) - start, axis=-1)))
                      for b in (free, held))
    assert held_d <= stop - s_e + 0.05 < free_d  # straight-line reach: at most the arc


def test_a_car_on_its_approach_may_take_every_connector(cfg):
    """On the oncoming approach a car's turn does not show yet: it is forecast along each
    connector out of its lane, the likeliest (straight on) first."""
    snap, plan, gate, onc = _setup(cfg)
    car = _oncoming(snap, onc, 20.0)
    t = np.arange(0.0, 8.0 + 1e-9, 0.25)
    paths = jc.car_paths(snap, car, t)
    jn = snap.road.junctions[0]
    conns = {li for (k, m), li in jn.connectors if k == 3}
    assert len(paths) == len(conns) and {lanes[1] for _, lanes in paths} == conns
    straight = dict(jn.connectors)[(3, 1)]
    assert paths[0][1][1] == straight
    for op, lanes in paths:  # each at the car's speed along its own lanes
        assert np.allclose(np.linalg.norm(np.diff(op, axis=0), axis=1), 8.0 * 0.25, atol=0.05)
        end = snap.road.lane(lanes[-1])
        assert min(abs(end.local_coordinates(op[-1])[1]), 99) < 0.1


def _lights(snap, state):
    return dataclasses.replace(snap, lights=tuple(dataclasses.replace(tl, state=state)
                                                  for tl in snap.lights))


def test_a_car_that_stops_for_its_red_light_does_so_on_every_connector(cfg):
    """At a signalised crossing, an oncoming car braking 20 m short of its line at 8 m/s stops
    there on red (forecast.red_line_gap: 1.6 m/s2), on every connector it may take: the ego
    turning left meets nobody. On green, or 3 m short (over 10 m/s2 to stop: it runs the red),
    it meets it."""
    snap = snapshot_of("VanillaSignalizedTurnEncounterGreenLight", {"turn": "left"})
    snap = dataclasses.replace(snap, actors=())
    plan = RoutePlan(cfg, snap)
    (gate,) = jc.junction_gates(cfg, plan, snap)
    onc = dict(snap.road.junctions[0].approaches)[3]
    (line,) = [s for tl in snap.lights for li, s in tl.lanes if tuple(li) == tuple(onc)]
    ln = snap.road.lane(onc)
    s_e = gate.s_in - EGO_L / 2
    t = np.arange(0.0, cfg.junction_horizon + 1e-9, 0.25)

    def car_short_of_line(gap):
        s = line - gap - 4.6 / 2
        return actor(*ln.position(s, 0.0), heading=ln.heading_at(s), speed=8.0, lane=onc,
                     brake=True, ax=-1.0)

    far, near = car_short_of_line(20.0), car_short_of_line(3.0)
    red = _lights(_with(snap, far), "red")
    paths = jc.car_paths(red, far, t)
    assert len(paths) == 3  # straight on, and both turns
    stop_at = ln.position(line - 4.6 / 2, 0.0)
    for op, _ in paths:
        assert np.linalg.norm(op[-1] - stop_at) < 0.05
    met = {}
    for name, car, state in (("red", far, "red"), ("green", far, "green"),
                             ("red_near", near, "red")):
        busy = _lights(_with(snap, car), state)
        met[name] = len(jc.conflicts(cfg, plan, busy, plan.base, s_e, 0.0, 6.0, gate.s_out))
    assert met == {"red": 0, "green": 1, "red_near": 1}


def test_a_car_crossing_the_path_ahead_holds_the_ego_until_it_has_crossed(cfg):
    """An oncoming car 25 m out yields to the ego setting off from where it waits edged in; a
    slow car crossing the ego's path just ahead (1.5 m/s, the speed layer follows it) holds the
    ego until it has crossed, and by then that oncoming car can no longer stop for it."""
    snap, plan, gate, onc = _setup(cfg)
    s_e = _nose(cfg, snap, plan, gate, onc)
    car = _oncoming(snap, onc, 25.0)
    (c,) = jc.conflicts(cfg, plan, _with(snap, car), plan.base, s_e, 0.0, 6.0, gate.s_out)
    assert c.yields
    k = plan.index(s_e + EGO_L / 2 + 3.0)
    h = float(np.arctan2(plan.fwd[k, 1], plan.fwd[k, 0])) + np.pi / 2
    p = plan.base[k] - 2.0 * np.array([np.cos(h), np.sin(h)])  # 2 m to one side, crossing
    cross = actor(*p, heading=h, speed=1.5, aid=51)
    busy = _with(snap, car, cross)
    found = {x.actor.actor_id: x for x in
             jc.conflicts(cfg, plan, busy, plan.base, s_e, 0.0, 6.0, gate.s_out)}
    assert not found[car.actor_id].yields


def test_a_box_swept_along_a_tight_arc_reaches_outside_its_lane_band():
    """A 5 x 2 m car turning on a 5.25 m arc: its box corners sweep about 0.48 m outside the band
    +- 1 m of its centre path. An ego box 0.6 m outside that band, facing the arc's centre, is
    0.6 m from the band but only about 0.12 m from the swept boxes; 3 m out, the two agree."""
    R, L, W = 5.25, 5.0, 2.0
    phi = np.linspace(0.0, np.pi / 2, 40)
    op = R * np.stack([np.cos(phi), np.sin(phi)], 1)
    oh = phi + np.pi / 2
    mid = np.pi / 4
    out = np.array([np.cos(mid), np.sin(mid)])
    bulge = np.hypot(R + W / 2, L / 2) - (R + W / 2)
    for beyond, want in ((0.6, 0.6 - bulge), (3.0, 3.0 - bulge)):
        centre = (R + W / 2 + beyond + EGO_L / 2) * out
        gap = jc.swept_gap(centre[None], np.array([mid + np.pi]), op, oh, L, W)[0]
        band = _polyline_distance(jc.corners_grid(centre, np.array(mid + np.pi)), op).min() - W / 2
        assert band == pytest.approx(beyond, abs=0.02)
        assert gap == pytest.approx(want, abs=0.05)


def test_a_car_on_a_plain_road_lane_is_never_taken_to_yield(cfg):
    """The world's cars give way on their way into a junction only. InterurbanActorFlow's exit
    crosses the oncoming lane off any junction lane: a flow car there far enough to stop for
    the ego drives on, and the ego, taking it to yield, met it in its lane (bench2drive220
    0075). It is a conflict that does not yield, and the gate does not edge in against it."""
    snap = snapshot_of("InterurbanActorFlow")
    snap = dataclasses.replace(snap, actors=())
    plan = RoutePlan(cfg, snap)
    (gate,) = jc.junction_gates(cfg, plan, snap)
    s_e = gate.s_conflict  # the ego stands at the box's edge
    x, y = plan.base[plan.index(s_e)]
    snap = dataclasses.replace(snap, ego=dataclasses.replace(snap.ego, x=float(x), y=float(y)))
    lane = ("b", "k", 0)
    assert snap.road.lane(lane).junction < 0
    ln = snap.road.lane(lane)
    x_cross = float(plan.base[plan.index(gate.s_out)][0])
    s = float(ln.local_coordinates(np.array([x_cross + 60.0, ln.position(0.0, 0.0)[1]]))[0])
    car = actor(*ln.position(s, 0.0), heading=ln.heading_at(s), speed=15.0, lane=lane, aid=50)
    busy = _with(snap, car)
    (c,) = jc.conflicts(cfg, plan, busy, plan.base, s_e, 0.0, 6.0, gate.s_out)
    assert c.plain and not c.yields
    jc.gate_limits(cfg, plan, busy, [gate], lambda s: False, plan.base, s_e, 0.0, 6.0)
    assert gate.state == "wait" and not gate.edging


def test_rolling_past_its_waiting_point_the_ego_stops_short_of_a_flow_lane_it_can_still_keep_out_of(cfg):
    """A flow's car appears at its source up the lane at any time. One that came into view
    after the ego set off, while it still rolls short of that car's lane, holds it where its
    centre stays out of the lane's reach (highway-env's lane test: width / 2 + 1 m), not in the
    box forecast's hands: that braked it across the lane, where the flow's car stopped for it
    and the two waited for each other for good (bench2drive220 0075, car 17)."""
    snap = snapshot_of("InterurbanActorFlow")
    snap = dataclasses.replace(snap, actors=())
    plan = RoutePlan(cfg, snap)
    (gate,) = jc.junction_gates(cfg, plan, snap)
    s_e, v = gate.s_in + 3.0, 3.0  # past its waiting point (the front 2.5 m in), rolling
    x, y = plan.base[plan.index(s_e)]
    snap = dataclasses.replace(snap, ego=dataclasses.replace(snap.ego, x=float(x), y=float(y),
                                                             speed=v))
    lane = ("b", "k", 0)
    ln = snap.road.lane(lane)
    x_cross = float(plan.base[plan.index(gate.s_out)][0])
    s = float(ln.local_coordinates(np.array([x_cross + 40.0, ln.position(0.0, 0.0)[1]]))[0])
    car = actor(*ln.position(s, 0.0), heading=ln.heading_at(s), speed=15.0, lane=lane, aid=50)
    busy = _with(snap, car)
    (c,) = jc.conflicts(cfg, plan, busy, plan.base, s_e, v, 6.0, gate.s_out)
    assert c.plain and not c.yields
    (stop, why), = jc.gate_limits(cfg, plan, busy, [gate], lambda s: False, plan.base, s_e, v, 6.0)
    centre = stop - EGO_L / 2
    assert why == "junction_yield" and s_e < centre
    assert v * v <= 2 * cfg.idm_decel * (centre - s_e)  # it can stop there comfortably
    # Out of the flow lane's reach where it stops, in it two metres on.
    lat = lambda q: abs(ln.local_coordinates(plan.points(plan.base, q))[1])
    assert lat(centre) >= ln.width / 2 + 1.0 > lat(centre + 2.0)
    # With no one in view it rolls on (the box forecast guards).
    gate.state = "wait"
    assert jc.gate_limits(cfg, plan, snap, [gate], lambda s: False, plan.base, s_e, v, 6.0) == []


def test_inside_a_flow_lane_it_cannot_stop_out_of_the_ego_goes_on_if_it_leaves_first(cfg):
    """Committed and already within the reach of a flow lane (whose cars do not give way) when
    the box forecast meets the flow's car, the ego goes on at full acceleration where it leaves
    the lane's reach ESCAPE_MARGIN before the car's front gets there: braking, it stood across the
    lane and the car ran into it (fresh suite F0043, car 14). A car too near, or an ego that can
    still stop out of the reach, brakes as before."""
    snap = snapshot_of("InterurbanActorFlow")
    snap = dataclasses.replace(snap, actors=())
    plan = RoutePlan(cfg, snap)
    (gate,) = jc.junction_gates(cfg, plan, snap)
    lane = ("b", "k", 0)
    ln = snap.road.lane(lane)
    reach = ln.width / 2 + 1.0 + jc.REACH_MARGIN
    lat = lambda q: abs(ln.local_coordinates(plan.points(plan.base, q))[1])
    ss = np.arange(gate.s_in, gate.s_out + 20.0, 0.25)
    first_in = float(next(s for s in ss if lat(s) < reach))
    out = float(next(s for s in ss if s > first_in and lat(s) >= reach))  # past the lane
    v, v0 = 5.5, 8.0

    def ask(s_e, gap_m, speed=v):
        x, y = plan.base[plan.index(s_e)]
        ego = dataclasses.replace(snap.ego, x=float(x), y=float(y), speed=speed)
        ls_ego = float(ln.local_coordinates(np.array([x, y]))[0])
        s = ls_ego - gap_m - 4.5 / 2 - EGO_L / 2  # the car's centre, gap_m from its front to the ego
        car = actor(*ln.position(s, 0.0), heading=ln.heading_at(s), speed=15.0, lane=lane, aid=50)
        busy = dataclasses.replace(snap, ego=ego, actors=(car,))
        acts = fc.actors_near(busy, ego.position, cfg.forecast_actor_range)
        return jc.escape(cfg, plan, busy, acts, ego, plan.base, s_e, speed, v0,
                         cfg.forecast_horizon, None, "vehicle:50")

    s_e = out - 9.0  # 9 m to go, as on F0043 (11 m)
    stop_at = s_e + v * v / (2 * cfg.control_decel_max)
    assert lat(s_e) < reach and lat(stop_at) < reach  # in the reach, and braking leaves it there
    assert ask(s_e, 35.0)  # 2.3 s out: it leaves first
    assert not ask(s_e, 12.0)  # 0.8 s out: it would not
    # Short of the reach, where it can still stop out of it, it brakes.
    assert not ask(first_in - 3.0, 35.0, speed=2.0)
