"""The whole expert on small real scenarios: lights, stop signs, pedestrians, passes, turns."""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # each drives whole routes

from eta_bench.agents.base import load_agent
from eta_bench.agents.expert import ExpertAgent, ExpertConfig
from eta_bench.record import EventKind
from eta_bench.scenarios.registry import get
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.world import RouteSpec


def _drive(type_name: str, params: dict | None = None, seed: int = 1, max_ticks: int = 4000,
           each=None):
    st = get(type_name)
    p = st.resolve(params or {})
    env = EtaEnv(RouteSpec("t", type_name, p, seed=seed), lambda pp, rng: st.builder(pp, rng))
    env.reset(seed=seed)
    agent = ExpertAgent()
    agent.reset(env.route_spec)
    n = 0
    while env.termination is None and n < max_ticks:
        obs = env.observation(sensors=(), privileged=True)
        a = agent.act(obs)
        assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
        if each is not None:
            each(env, agent, obs)
        env.tick(a)
        n += 1
    return env, agent


def _kinds(env) -> set:
    return {e.kind for e in env.monitor.events if e.kind != EventKind.MIN_SPEED}


def test_config_loads_and_registers():
    cfg = ExpertConfig.load()
    assert cfg.idm_s0_vehicle > 0 and cfg.forecast_horizon > 0
    agent = load_agent("expert")
    assert agent.name == "expert" and agent.privileged and agent.sensors == ()


def test_stops_at_red_light_and_completes():
    standing = []

    def each(env, agent, obs):
        if agent.plan_record().get("speed_cause", "").startswith("light") and obs.speed < 0.1:
            standing.append(obs.tick)

    env, _ = _drive("VanillaSignalizedTurnEncounterRedLight", {"turn": "right"},
                    each=each)
    assert env.monitor.termination.value == "reached"
    assert EventKind.RED_LIGHT not in _kinds(env)
    assert len(standing) > 20  # it waited at the line


def test_stop_sign_full_stop_for_1_25_s():
    stopped = []

    def each(env, agent, obs):
        # World 2's Vanilla routes start with the front just behind the stop line.
        if obs.speed < 0.1 and env.world.junction_s and obs.progress < env.world.junction_s:
            stopped.append(obs.tick)

    env, _ = _drive("VanillaNonSignalizedTurnEncounterStopsign", {"turn": "straight"}, each=each)
    assert EventKind.STOP_SIGN not in _kinds(env)
    assert len(stopped) * 0.05 >= 1.25
    assert env.monitor.termination.value == "reached"


def test_brakes_for_crossing_pedestrian():
    causes = []

    def each(env, agent, obs):
        causes.append(agent.plan_record()["speed_cause"])

    env, _ = _drive("DynamicObjectCrossing", each=each)
    assert not _kinds(env), _kinds(env)
    assert any("pedestrian" in c for c in causes)


def test_vanilla_route_without_events_and_record():
    env, agent = _drive("VanillaSignalizedTurnEncounterGreenLight", {"turn": "left"})
    assert env.monitor.termination.value == "reached"
    assert not _kinds(env), _kinds(env)
    rec = agent.plan_record()
    assert np.asarray(rec["path"]).shape == (20, 2)
    assert np.asarray(rec["target_points"]).shape == (2, 2)
    for key in ("command", "speed_target", "speed_cause", "hazards"):
        assert key in rec
    assert agent.predicted_path.shape == (20, 2)


@pytest.mark.parametrize("type_name", ["ParkedObstacleTwoWays", "Accident"])
def test_passes_an_obstacle(type_name):
    env, _ = _drive(type_name)
    assert env.monitor.termination.value == "reached"
    assert not _kinds(env), _kinds(env)


def test_left_turn_across_a_flow_completes():
    """Waiting to turn left across a continuous flow, the ego edges in by its own box until a
    car of the flow gives way to it, then turns: the route completes without an incident."""
    env, _ = _drive("NonSignalizedJunctionLeftTurn", {}, seed=3)
    assert env.monitor.termination.value == "reached"
    assert not _kinds(env)


def test_left_turn_into_a_flow_completes():
    """Turning left into the road an oncoming flow turns right into (it signals its turn), the
    ego edges in by its own box until a car of the flow gives way to it, then merges in front of
    it: the route completes without an incident."""
    env, _ = _drive("NonSignalizedJunctionLeftTurnEnterFlow", {}, seed=1)
    assert env.monitor.termination.value == "reached"
    assert not _kinds(env)


def test_right_turn_into_a_flow_completes():
    """Turning right into a flow from the left: held by the box forecast short of its stop point
    (its nose would reach into the flow's lane there), the ego edges in by its own box from
    where it stands until a car of the flow gives way to it, then merges: the route completes
    without an incident."""
    env, _ = _drive("SignalizedJunctionRightTurn", {}, seed=3)
    assert env.monitor.termination.value == "reached"
    assert not _kinds(env)


def test_lane_changes_through_dense_traffic():
    env, _ = _drive("HighwayExit", {})
    assert env.monitor.termination.value == "reached"
    assert not _kinds(env)


def test_planned_path_is_drivable():
    """The path is smoothed to the car's turning radius and pursuit aims off a curve's inside, so
    the car stays on the planned path through a tight right turn."""
    err = []

    def each(env, agent, obs):
        path = agent.base + agent.shift[:, None] * agent.right
        err.append(float(np.min(np.linalg.norm(path - env.world.ego.position, axis=1))))

    env, _ = _drive("VanillaSignalizedTurnEncounterGreenLight", {"turn": "right"}, each=each)
    assert env.monitor.termination.value == "reached"
    assert np.percentile(err, 95) < 1.0


def test_pulls_out_of_a_parking_strip_beside_an_oncoming_queue():
    """bench2drive220's ParkingExit_2: a queue forms in the oncoming lane beside the exit. It
    feeds nothing into the lane the ego pulls into, so it must not hold the ego in the strip."""
    from eta_bench.runner import run_route
    from eta_bench.scenarios.suites import load_suite

    route = next(r for r in load_suite("bench2drive220").routes if r.route_id == "0143")
    assert route.type == "ParkingExit"
    log = run_route(ExpertAgent(), route)
    assert log.termination.value == "reached"
    assert not {e.kind for e in log.events if e.kind != EventKind.MIN_SPEED}


def test_waits_behind_a_blocker_in_a_junction_near_enough_for_it_to_be_removed():
    """BlockedIntersection (a fresh suite's F0008): the blocker stands in the junction, where no
    lane of the route passes it; the ego waits behind it at the vehicle gap, not the pass's
    standstill gap (there its centre stood 13.2 m from the blocker's, beyond the 13 m within
    which Bench2Drive removes the blocker after 10 s, and the route ended at the tick cap)."""
    from eta_bench.scenarios.gym import make_env

    route = RouteSpec("F0008", "BlockedIntersection", {"speed_limit": 10.01, "turn": "straight"},
                      seed=10002008, town="junction")
    env = make_env(route)
    env.reset(seed=route.seed)
    agent = ExpertAgent()
    agent.reset(route)
    blocked = []
    while env.termination is None:
        a = agent.act(env.observation(sensors=(), privileged=True))
        blocked.append(agent.lateral.pass_blocked)
        env.tick(a)
    assert any(blocked)
    assert env.monitor.termination.value == "reached"
    assert not _kinds(env), _kinds(env)
