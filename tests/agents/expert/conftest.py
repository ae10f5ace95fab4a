"""Real snapshots of small scenarios for the expert's layer tests."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.agents.expert import ExpertConfig
from eta_bench.scenarios.registry import get
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.world import RouteSpec


def make_env(type_name: str, params: dict | None = None, seed: int = 1) -> EtaEnv:
    st = get(type_name)
    env = EtaEnv(RouteSpec("t", type_name, st.resolve(params or {}), seed=seed),
                 lambda pp, rng: st.builder(pp, rng))
    env.reset(seed=seed)
    return env


def snapshot_of(type_name: str, params: dict | None = None, seed: int = 1, ticks: int = 0):
    """The snapshot after `ticks` ticks of standing still."""
    env = make_env(type_name, params, seed)
    for _ in range(ticks):
        env.tick(np.array([-1.0, 0.0]))
    return env.observation((), privileged=True).snapshot


def drive_route(route_id: str, each=None):
    """Drive a bench2drive220 route with the expert to its end, as the runner seeds it;
    each(env, agent) after every act(). Returns the env."""
    from eta_bench.agents.expert import ExpertAgent
    from eta_bench.runner import env_seed
    from eta_bench.scenarios.gym import make_env as make_route_env
    from eta_bench.scenarios.suites import load_suite

    route = next(r for r in load_suite("bench2drive220").routes if r.route_id == route_id)
    env = make_route_env(route)
    env.reset(seed=env_seed(route, 0))
    agent = ExpertAgent()
    agent.reset(route)
    while env.termination is None:
        a = agent.act(env.observation((), privileged=True))
        if each is not None:
            each(env, agent)
        env.tick(a)
    return env


@pytest.fixture(scope="module")
def cfg() -> ExpertConfig:
    return ExpertConfig.load()
