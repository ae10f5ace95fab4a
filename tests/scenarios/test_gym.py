"""The Gymnasium envs as a Gymnasium user meets them: ids, reward, info, spaces, vector envs."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import eta_bench  # noqa: F401
from eta_bench.agents.cruise import CruiseAgent
from eta_bench.metrics.route import driving_score, infraction_penalty, route_completion
from eta_bench.runner import run_route
from eta_bench.scenarios import registry
from eta_bench.scenarios.gym import SUITE_ENV_ID, env_id, register_all
from eta_bench.scenarios.suites import load_suite
from eta_bench.sim.world import RouteSpec

ROOT = Path(__file__).resolve().parents[2]
FAST = {"observation": {"type": "Dict", "keys": ["speed"]}}  # no rendering: replays run fast
# Cruise runs into the braking car of this type (a vehicle collision) and is blocked behind it
# after 70 s: a short route with an infraction. (Behind Accident's car it waits for the tick cap.)
CRASH = "HardBreakRoute"


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ), cwd=ROOT)


def test_import_alone_registers_every_id_without_the_simulator():
    ids = [env_id(t) for t in sorted(registry.all_types())] + [SUITE_ENV_ID]
    out = _python("import sys, gymnasium, eta_bench\n"
                  f"missing = [i for i in {ids!r} if i not in gymnasium.registry]\n"
                  "print(len(missing), 'highway_env' in sys.modules)")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["0", "False"]  # all 45 ids; registering imported no simulator


def test_make_with_the_module_prefix_in_a_fresh_process():
    out = _python("import gymnasium as gym\n"
                  "env = gym.make('eta_bench:eta_bench/Accident-v0')\n"
                  "obs, info = env.reset(seed=1)\n"
                  "obs, r, term, trunc, info = env.step(env.action_space.sample())\n"
                  "print(obs.shape, sorted(info))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ("(128, 256, 3) ['driving_score', 'events', 'infraction_penalty', "
                                  "'progress', 'route_completion', 'route_id', 'termination']")


def test_register_all_names_every_type_and_the_suite_id():
    assert register_all() == [env_id(t) for t in sorted(registry.all_types())] + [SUITE_ENV_ID]


def test_suite_env_passes_the_checker():  # the type ids: tests/scenarios/test_registry.py
    env = gymnasium.make(SUITE_ENV_ID).unwrapped
    check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (128, 256, 3) and obs.dtype.name == "uint8"


def _replay(env, actions: np.ndarray, seed=None, options=None):
    """Drive a gym env with recorded controls; returns (return, last info, steps, done)."""
    obs, info = env.reset(seed=seed, options=options)
    total, done = 0.0, False
    for k, a in enumerate(actions):
        assert not done, f"the env ended at step {k}, before the runner's route"
        obs, r, term, trunc, info = env.step(a)
        total += r
        done = term or trunc
    return total, info, done


def _cruise(route: RouteSpec):
    log = run_route(CruiseAgent(), route)
    actions = np.stack([log.trace["cmd_acc"], log.trace["cmd_steer"]], axis=1)
    return log, actions


def test_return_equals_the_runners_driving_score_on_a_type_id():
    st = registry.get(CRASH)
    route = RouteSpec(f"{CRASH}_gym", CRASH, {}, seed=3, town=st.towns[0])
    log, actions = _cruise(route)
    ds = driving_score(log)
    assert infraction_penalty(log) < 1.0 and 0.0 < ds < 100.0  # an infraction, so IP matters

    env = gymnasium.make(env_id(CRASH), config=FAST)
    total, info, done = _replay(env, actions, seed=3)
    assert done and info["termination"] == log.termination.value
    assert total == pytest.approx(ds, abs=1e-9)
    assert (info["driving_score"], info["route_completion"], info["infraction_penalty"]) == (
        ds, route_completion(log), infraction_penalty(log))

    env = gymnasium.make(env_id(CRASH), config={**FAST, "reward": "progress"})
    total, info, _ = _replay(env, actions, seed=3)
    assert total == pytest.approx(route_completion(log), abs=1e-9)


class _TargetPointAgent:
    """The README's minimal agent: the next target point at 8 m/s. It cuts junction corners, so
    its route scores carry outside-lanes shares as well as collisions."""

    name = "target-point"
    sensors = ()

    def act(self, obs):
        x, y = obs.target_points[0]
        return np.array([np.clip((8.0 - obs.speed) / 5.0, -1, 1),
                         np.clip(np.arctan2(y, x) / (np.pi / 4), -1, 1)])


def test_return_equals_the_runners_driving_score_on_a_suite_route():
    route = next(r for r in load_suite("mini").routes if r.type == "VehicleTurningRoute")
    log = run_route(_TargetPointAgent(), route)
    actions = np.stack([log.trace["cmd_acc"], log.trace["cmd_steer"]], axis=1)
    assert infraction_penalty(log) < 1.0
    env = gymnasium.make(SUITE_ENV_ID, suite="mini", config=FAST)
    total, info, done = _replay(env, actions, options={"route_id": route.route_id})
    assert done and info["route_id"] == route.route_id
    assert total == pytest.approx(driving_score(log), abs=1e-9)
    assert info["driving_score"] == driving_score(log)


def test_info_carries_the_ticks_events_and_the_penalty_reward_charges_them():
    st = registry.get(CRASH)
    log, actions = _cruise(RouteSpec(f"{CRASH}_gym", CRASH, {}, seed=3, town=st.towns[0]))
    env = gymnasium.make(env_id(CRASH), config={**FAST, "reward": "penalty"})
    env.reset(seed=3)
    seen = []
    for a in actions:
        _, r, _, _, info = env.step(a)
        seen += [(e["tick"], e["kind"]) for e in info["events"]]
        if any(e["kind"] == "collisions_vehicle" for e in info["events"]):
            assert r < -39.0  # a vehicle collision costs 100 x (1 - 0.60) = 40, less the RC gained
    assert seen == [(e.tick, e.kind.value) for e in log.events]
    assert any(k == "collisions_vehicle" for _, k in seen)


def test_dict_observation_and_suite_env_pass_the_checker():
    keys = ["camera", "bev", "speed", "target_points", "command"]
    env = gymnasium.make(SUITE_ENV_ID, suite="mini",
                         config={"observation": {"type": "Dict", "keys": keys}}).unwrapped
    check_env(env)
    obs, _ = env.reset(seed=0)
    assert sorted(obs) == sorted(keys)
    assert obs["camera"].shape == (128, 256, 3) and obs["bev"].shape == (256, 256, 3)
    assert obs["speed"].shape == (1,) and obs["target_points"].shape == (2, 2)
    assert obs["target_points"][0, 0] > 0.0  # the next target point is ahead of the ego


def test_suite_env_draws_routes_by_seed():
    env = gymnasium.make(SUITE_ENV_ID, config=FAST)  # suite="train" by default
    drawn = [env.reset(seed=s)[1]["route_id"] for s in (0, 1, 2, 0)]
    assert drawn[0] == drawn[3] and len(set(drawn)) == 3
    assert set(drawn) <= {r.route_id for r in load_suite("train").routes}


@pytest.mark.parametrize("config, match", [
    ({"reward": "ds"}, "reward must be one of driving_score, progress, penalty, got 'ds'"),
    ({"observation": {"type": "Dict", "keys": ["lidar"]}}, "observation keys must be some of"),
    ({"observation": {"type": "Kinematics"}}, "observation type must be Camera or Dict"),
    ({"observation": {"type": "Dict", "key": ["speed"]}}, "observation config: unknown field 'key'"),
])
def test_bad_config_is_one_clear_error(config, match):
    with pytest.raises(ValueError, match=match):
        gymnasium.make(env_id("Accident"), config=config)


def test_unknown_route_id_names_it():
    env = gymnasium.make(SUITE_ENV_ID, suite="mini", config=FAST)
    with pytest.raises(ValueError, match="suite mini: no route 'nosuch'"):
        env.reset(options={"route_id": "nosuch"})


@pytest.mark.slow
def test_vector_example_runs_and_is_deterministic_per_seed():
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import gym_vector
    finally:
        sys.path.pop(0)
    # On smoke (short routes for this policy); the README's test below runs the default suite.
    runs = [gym_vector.main(seed=s, suite="smoke") for s in (0, 0, 1)]
    first, again, other = runs
    assert first == again and len(first) == 2
    assert first != other
    for r in first:
        assert r["return"] == pytest.approx(r["driving_score"], abs=1e-9)


@pytest.mark.slow
def test_readme_example_runs_and_matches_the_examples_file():
    import re

    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import gym_vector
    finally:
        sys.path.pop(0)
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Gymnasium environments"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    out = _python(code)
    assert out.returncode == 0, out.stderr
    printed = re.search(r"returns \(each the DS of its route\): \[(.*)\]", out.stdout).group(1)
    assert [float(v) for v in printed.split()] == pytest.approx(
        [r["return"] for r in gym_vector.main(seed=0)], abs=1e-6)
