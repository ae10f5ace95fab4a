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


@pytest.fixture(scope="module")
def cfg() -> ExpertConfig:
    return ExpertConfig.load()
