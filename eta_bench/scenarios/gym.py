"""Env construction from routes: one env per route or scenario type, and one over a suite."""
from __future__ import annotations

import numpy as np

from eta_bench.scenarios import registry
from eta_bench.scenarios.registration import ENV_PREFIX, SUITE_ENV_ID, env_id, register_all  # noqa: F401
from eta_bench.scenarios.suites import load_suite
from eta_bench.sim.env import EtaEnv
from eta_bench.sim.world import RouteSpec


def route_builder(route: RouteSpec):
    """The world builder of one route: parameters checked against the type's ranges, defaults
    filled."""
    st = registry.get(route.type, f"route {route.route_id}")
    params = st.resolve(route.params, f"route {route.route_id}")
    params["town"] = route.town

    def build(_params, rng):
        return st.builder(dict(params), rng)

    return build


def make_env(route: RouteSpec, camera_config=None, render_mode: str | None = None,
             config: dict | None = None) -> EtaEnv:
    """The env of one route."""
    return EtaEnv(route, route_builder(route), camera_config=camera_config,
                  render_mode=render_mode, config=config)


def make_type_env(scenario_type: str, params: dict | None = None, seed: int = 0,
                  render_mode: str | None = None, **kw) -> EtaEnv:
    """Entry point of the registered ids: one route of the type with default (or given) params."""
    st = registry.get(scenario_type)
    route = RouteSpec(route_id=f"{scenario_type}_gym", type=scenario_type, params=dict(params or {}),
                      seed=seed, town=st.towns[0])
    return make_env(route, render_mode=render_mode, **kw)


class SuiteEnv(EtaEnv):
    """Every route of a suite in one env (`eta_bench/Suite-v0`): each reset draws a route
    uniformly and builds it with the route's own seed, so an episode is the route as the
    benchmark drives it (`eta-bench run`, first seed). `reset(seed=...)` seeds the draw;
    `reset(options={"route_id": ID})` picks a route instead. `info["route_id"]` names it."""

    def __init__(self, suite: str = "train", camera_config=None, render_mode: str | None = None,
                 config: dict | None = None):
        self.suite = load_suite(suite)
        self._routes = {r.route_id: r for r in self.suite.routes}
        self._draw: np.random.Generator | None = None
        first = self.suite.routes[0]
        super().__init__(first, route_builder(first), camera_config=camera_config,
                         render_mode=render_mode, config=config)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None or self._draw is None:
            self._draw = np.random.default_rng(seed)
        route_id = (options or {}).get("route_id")
        if route_id is not None:
            if route_id not in self._routes:
                raise ValueError(f"suite {self.suite.name}: no route {route_id!r}")
            route = self._routes[route_id]
        else:
            route = self.suite.routes[int(self._draw.integers(len(self.suite.routes)))]
        self.route_spec, self.builder = route, route_builder(route)
        return super().reset(seed=route.seed, options=options)
