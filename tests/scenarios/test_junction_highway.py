"""The junction and highway builders: every range end builds and runs, and the built routes
have Bench2Drive's route figures (spec b2d-scenarios.md sections 2-5)."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.scenarios import registry
from eta_bench.scenarios.gym import make_env
from eta_bench.scenarios.registry import ScenarioError
from eta_bench.sim.world import RouteSpec
from eta_bench.sim.traffic import FlowCar

# Bench2Drive's route figures per type, from the spec: route length L, trigger position, turn@
# and its sign (+1 right, -1 left, 0 straight; None: either). Where this world draws a figure
# the spec gives only as a few values, the range spans them.
SPEC = {
    "SignalizedJunctionLeftTurn": ((68, 78), (2, 10), (20, 26), -1),
    "NonSignalizedJunctionLeftTurn": ((73, 79), (0, 6), (20, 24), -1),
    "SignalizedJunctionLeftTurnEnterFlow": ((73, 82), (4, 8), (22, 26), -1),
    "NonSignalizedJunctionLeftTurnEnterFlow": ((75, 83), (4, 8), (22, 24), -1),
    "SignalizedJunctionRightTurn": ((62, 74), (0, 10), (20, 24), 1),
    "NonSignalizedJunctionRightTurn": ((68, 78), (0, 6), (20, 24), 1),
    "EnterActorFlow": ((75, 86), (4, 6), (22, 24), None),
    "CrossingBicycleFlow": ((76, 82), (6, 8), (24, 24), -1),
    "T_Junction": ((73, 155), (20, 26), (22, 126), None),
    "VanillaNonSignalizedTurn": ((58, 62), (4, 4), (4, 4), None),
    "VanillaNonSignalizedTurnEncounterStopsign": ((52, 60), (4, 4), (4, 4), None),
    "VanillaSignalizedTurnEncounterGreenLight": ((49, 57), (4, 4), (4, 4), None),
    "VanillaSignalizedTurnEncounterRedLight": ((51, 61), (4, 4), (4, 4), None),
    "OppositeVehicleRunningRedLight": ((73, 88), (4, 10), (22, 24), None),
    "OppositeVehicleTakingPriority": ((73, 77), (2, 8), (22, 24), None),
    "BlockedIntersection": ((67, 82), (4, 10), (16, 24), None),
    "VehicleTurningRoute": ((63, 75), (2, 8), (20, 24), None),
    "VehicleTurningRoutePedestrian": ((70, 75), (4, 8), (20, 24), None),
    "PedestrianCrossing": ((65, 86), (4, 8), (13, 22), None),
    "HighwayExit": ((100, 166), (0, 4), (127, 163), 1),
    "MergerIntoSlowTraffic": ((138, 222), (2, 6), None, 0),
    "MergerIntoSlowTrafficV2": ((124, 151), (0, 6), None, 0),
    "InterurbanActorFlow": ((106, 159), (4, 8), (77, 133), -1),
    "InterurbanAdvancedActorFlow": ((113, 154), (6, 8), (21, 124), -1),
    "HighwayCutIn": ((106, 142), (2, 10), None, 0),
}
TYPES = sorted(SPEC)
TOL = 2.5  # [m] the 1 m route sampling and the lane-change bridges


def _build(name: str, params: dict, seed: int = 3):
    st = registry.get(name)
    env = make_env(RouteSpec("x", name, st.resolve(params), seed=seed, town=st.towns[0]))
    env.reset(seed=seed)
    return env


def _turn_at(route) -> tuple[float | None, int]:
    """Route progress where the heading first departs 15 degrees from the start, and the
    sign of that turn (+1 right: the frame's yaw is clockwise)."""
    h = np.arctan2(route.forward[:, 1], route.forward[:, 0])
    d = (h - h[0] + np.pi) % (2 * np.pi) - np.pi
    i = np.nonzero(np.abs(d) > np.radians(15.0))[0]
    return (None, 0) if len(i) == 0 else (float(route.s[i[0]]), int(np.sign(d[i[0]])))


def _corners(st) -> list[dict]:
    """The defaults, every range at its lower end, at its upper end, and each choice."""
    lo = {k: (r.choices[0] if r.choices else r.lo) for k, r in st.ranges.items()}
    hi = {k: (r.choices[-1] if r.choices else r.hi) for k, r in st.ranges.items()}
    out = [{}, lo, hi]
    for k, r in st.ranges.items():
        out += [{k: c} for c in r.choices[1:-1]]
    return out


@pytest.mark.parametrize("name", TYPES)
def test_every_range_end_builds_and_runs_5_s(name):
    for params in _corners(registry.get(name)):
        env = _build(name, params)
        for _ in range(100):
            env.tick([0.3, 0.0])
        assert env.world.time == pytest.approx(5.0)
        assert env.monitor.progress > 5.0, (name, params)


@pytest.mark.parametrize("name", TYPES)
def test_route_figures_lie_in_bench2drive_ranges(name):
    (l_lo, l_hi), (t_lo, t_hi), turn, sign = SPEC[name]
    st = registry.get(name)
    for seed in range(3):
        for params in _corners(st):
            w = _build(name, params, seed).world
            assert l_lo - TOL <= w.route.length <= l_hi + TOL, (seed, params, w.route.length)
            s0, s1 = w.scenario_zone
            assert t_lo - TOL <= s0 <= t_hi + TOL and s0 < s1 <= w.route.length + 1e-6
            at, sgn = _turn_at(w.route)
            if st.resolve(params).get("turn") == "straight":
                # Straight through: where the route enters the junction instead.
                at, sgn = w.junction_s, None
            if turn is None:
                assert at is None
                continue
            assert at is not None and turn[0] - TOL <= at <= turn[1] + TOL, (seed, params, at)
            if sgn is None:
                continue
            if sign is not None:
                assert sgn == sign
            elif "turn" in params and params["turn"] != "straight":
                assert sgn == {"left": -1, "right": 1}[params["turn"]]


def _ahead_of_trigger(w, point) -> float:
    """Distance of a point ahead of the trigger along the ego's start heading."""
    f = w.route.forward[0]
    return float(np.dot(np.asarray(point) - w.route.point_at(w.scenario_zone[0]), f))


def _run_until(env, cond, seconds: float = 20.0, acc: float = 0.3):
    for _ in range(int(seconds * 20)):
        if cond(env.world):
            return True
        env.tick([acc if env.world.ego.speed < 6.0 else 0.0, 0.0])
    return cond(env.world)


def test_flow_sources_and_sinks_lie_where_bench2drive_puts_them():
    for name, k_src, k_sink in (("SignalizedJunctionLeftTurn", 4.0, 2.5),
                                ("SignalizedJunctionRightTurn", 5.0, 3.0)):
        env = _build(name, {})
        w = env.world
        v = registry.get(name).ranges["flow_speed"].default
        assert _run_until(env, lambda wd: wd.flows)
        route = w.flows[0].route
        assert w.layout.lane(route[0]).length == pytest.approx(k_src * v)
        assert w.layout.lane(route[-1]).length == pytest.approx(k_sink * v)


def test_left_turn_enter_flow_goes_into_the_ego_exit_and_right_turn_flow_has_green():
    for name in ("SignalizedJunctionLeftTurnEnterFlow", "NonSignalizedJunctionLeftTurnEnterFlow"):
        env = _build(name, {})
        w = env.world
        assert _run_until(env, lambda wd: wd.flows)
        j = w.layout.junctions[0]
        # From the oncoming arm, turning right into the road the ego turns left into.
        assert w.flows[0].route[:2] == [j.approaches[3], j.connectors[(3, 2)]]
        assert j.exits[2][:2] == [leg.lane for leg in w.route.legs][2][:2]
    env = _build("SignalizedJunctionRightTurn", {})
    w = env.world
    j = w.layout.junctions[0]
    src_light = next(tl for tl in w.lights if tl.lanes[0][0] == j.approaches[2])
    ego_light = next(tl for tl in w.lights if tl.lanes[0][0] == j.approaches[1])
    assert _run_until(env, lambda wd: wd.flows)
    t0 = w.time
    assert src_light.state(t0 + 1.0) == "green" and ego_light.state(t0 + 1.0) == "red"
    for dt in (6.0, 30.0, 120.0):
        assert src_light.state(t0 + dt) == "green" and ego_light.state(t0 + dt) == "green"


def test_interurban_flow_is_oncoming_across_a_left_exit():
    env = _build("InterurbanActorFlow", {})
    w = env.world
    assert _run_until(env, lambda wd: wd.flows)
    fwd = w.route.forward[0]
    for _ in range(200):
        env.tick([0.0, 0.0])
    # The flow's cars, not the background traffic that drives beside the ego.
    cars = [v for v in w.road.vehicles if isinstance(v, FlowCar)]
    assert cars and all(np.dot([np.cos(c.heading), np.sin(c.heading)], fwd) < -0.9 for c in cars)
    assert _turn_at(w.route)[1] == -1


def test_interurban_advanced_crosses_one_flow_and_merges_into_the_other():
    env = _build("InterurbanAdvancedActorFlow", {})
    w = env.world
    assert _run_until(env, lambda wd: len(wd.flows) == 2)
    j = w.layout.junctions[0]
    f1, f2 = (f.route for f in w.flows)
    # Flow 2 runs from the lane left of flow 1's sink to the lane left of its source: the
    # same road, the other way; the ego ends on flow 2's exit.
    assert (f1[0], f1[-1]) == (j.approaches[2], j.exits[0])
    assert (f2[0], f2[-1]) == (j.approaches[0], j.exits[2])
    assert w.route.legs[2].lane == j.exits[2]


def test_hazards_stand_where_bench2drive_puts_them():
    env = _build("VehicleTurningRoute", {"turn": "left"})
    w = env.world
    bike = w.walkers[0]
    ex = w.layout.lane(w.route.legs[2].lane)
    s, lat = ex.local_coordinates(bike.position)
    assert s == pytest.approx(11.0) and lat > ex.width_at(0) / 2 + 1.0  # right sidewalk
    env = _build("PedestrianCrossing", {})
    w = env.world
    app = w.layout.lane(w.route.legs[0].lane)
    for walker in w.walkers:
        s, lat = app.local_coordinates(walker.position)
        assert 0.0 < s - app.length < 2.0 and lat > 2.0
    env = _build("BlockedIntersection", {"turn": "right"})
    w = env.world
    assert _run_until(env, lambda wd: wd.road.objects)
    ex = w.layout.lane(w.route.legs[2].lane)
    assert ex.local_coordinates(w.road.objects[0].position)[0] == pytest.approx(5.0)
    env = _build("CrossingBicycleFlow", {})
    w = env.world
    assert _run_until(env, lambda wd: wd.walkers)
    # The pre-filled bicycles start part-way along the path; the first one the flow spawns
    # after them starts at its source.
    prefilled = list(w.walkers)  # the objects, not their ids: a removed one's id is reused
    spawned = lambda wd: [b for b in wd.walkers if all(b is not o for o in prefilled)]
    assert _run_until(env, spawned, 5.0)
    new = spawned(w)
    source = _ahead_of_trigger(w, new[0].path[0])
    assert 47.0 <= source <= 64.0
    assert all(_ahead_of_trigger(w, b.path[0]) < source for b in w.walkers if b is not new[0])


def test_highway_cut_in_car_appears_on_the_ramp_ahead_and_right():
    env = _build("HighwayCutIn", {})
    w = env.world
    assert _run_until(env, lambda wd: wd.walkers)
    car = w.walkers[0]
    rel = car.path[0] - w.route.point_at(w.scenario_zone[0])
    assert 19.0 <= rel[0] <= 30.0 and 11.0 <= rel[1] <= 15.0  # x forward, y right


def test_a_turn_the_junction_cannot_make_is_a_scenario_error():
    st = registry.get("VanillaNonSignalizedTurnEncounterStopsign")
    with pytest.raises(ScenarioError, match=r"^parameter 'turn' = 'uturn'"):
        st.builder({**st.defaults(), "turn": "uturn"}, np.random.default_rng(0))


def test_merger_into_slow_traffic_keeps_its_flow_moving_while_the_ego_waits_on_the_ramp():
    """The ego's entry is cleared at the trigger: background cars on the ramp, which cannot
    change lane, would stand at the acceleration lane's end across the flow's lane, or in it
    (waiting for the ego beyond Rmax), and stop the slow flow for good (smoke route 0086: the
    ego then waited for a gap that never came)."""
    params = {"flow_speed": 9.096, "source_dist_max": 39.196, "source_dist_min": 14.141,
              "speed_limit": 22.303}  # smoke route 0086
    env = make_env(RouteSpec("0086", "MergerIntoSlowTraffic", params=params, seed=1086,
                             town="highway"))
    env.reset(seed=1086)
    w = env.world
    while w.ego_progress < 45.0:  # onto the acceleration lane, where it stands (as the expert)
        env.tick([0.3 if w.ego.speed < 5.0 else 0.0, 0.0])
    for _ in range(int(20.0 / 0.05)):
        env.tick([-1.0, 0.0])
    assert w.ego.lane_index == ("m1", "m2", 2)
    flow = [v for v in w.road.vehicles if isinstance(v, FlowCar)]
    assert len(flow) >= 4
    assert min(v.speed for v in flow) > params["flow_speed"] - 0.5
