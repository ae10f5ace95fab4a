"""Every scenario type as a registered Gymnasium environment, and env construction from routes."""
from __future__ import annotations

import gymnasium

from eta_bench.scenarios import registry
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.world import RouteSpec

ENV_PREFIX = "eta_bench/"


def make_env(route: RouteSpec, camera_config=None, render_mode: str | None = None,
             config: dict | None = None) -> EtaEnv:
    """The env of one route: parameters checked against the type's ranges, defaults filled."""
    st = registry.get(route.type, f"route {route.route_id}")
    params = st.resolve(route.params, f"route {route.route_id}")
    params["town"] = route.town

    def build(_params, rng):
        return st.builder(dict(params), rng)

    return EtaEnv(route, build, camera_config=camera_config, render_mode=render_mode, config=config)


def make_type_env(scenario_type: str, params: dict | None = None, seed: int = 0,
                  render_mode: str | None = None, **kw) -> EtaEnv:
    """Entry point of the registered ids: one route of the type with default (or given) params."""
    st = registry.get(scenario_type)
    route = RouteSpec(route_id=f"{scenario_type}_gym", type=scenario_type, params=dict(params or {}),
                      seed=seed, town=st.towns[0])
    return make_env(route, render_mode=render_mode, **kw)


def env_id(scenario_type: str) -> str:
    return f"{ENV_PREFIX}{scenario_type}-v0"


def register_all() -> list[str]:
    ids = []
    for name in registry.all_types():
        eid = env_id(name)
        if eid not in gymnasium.registry:
            gymnasium.register(id=eid, entry_point="eta_bench.scenarios.gym:make_type_env",
                               kwargs={"scenario_type": name}, max_episode_steps=4000)
        ids.append(eid)
    return ids
