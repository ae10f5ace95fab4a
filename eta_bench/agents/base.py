"""The agent interface, the registry of built-in agents, and loading of a user's agent file."""
from __future__ import annotations

import importlib.util
import inspect
import os
from typing import Callable

import numpy as np

from eta_bench.sim.env import Observation


class AgentError(ValueError):
    """An agent that cannot be found or set up; the message names the culprit."""


class Agent:
    """What every agent implements.

    sensors: which images it wants in `Observation.images` ("camera", "bev").
    privileged: whether it gets `Observation.snapshot`, a read-only snapshot of the present
      world state (eta_bench.sim.snapshot; the expert uses it).
    reset(route): called once before a route with its RouteSpec.
    act(obs): returns (acceleration, steering) in [-1, 1]; -1..1 maps to -5..5 m/s2 and
      -45..45 degrees of front-wheel angle.
    Optional: `predicted_path` (ego-frame points, for videos) and `latency()` figures.
    """

    name: str = "agent"
    sensors: tuple[str, ...] = ("camera",)
    privileged: bool = False

    def reset(self, route) -> None:  # noqa: B027 - optional hook
        pass

    def act(self, obs: Observation) -> np.ndarray:
        raise NotImplementedError

    def close(self) -> None:  # noqa: B027 - optional hook
        pass

    def info(self) -> dict:
        """Figures to store in the results (latency and such)."""
        return {}


_REGISTRY: dict[str, Callable[[], Agent]] = {}
_DEFAULT_BATCH: dict[str, int | Callable[[], int]] = {}


def register_agent(name: str, default_batch: int | Callable[[], int] = 1):
    """Register a built-in agent's factory; default_batch: the `--batch` a run of it takes when
    none is given (an int, or a callable giving it without building the agent)."""
    def deco(factory):
        _REGISTRY[name] = factory
        _DEFAULT_BATCH[name] = default_batch
        return factory

    return deco


def default_batch(spec: str) -> int:
    """The routes per worker a run of this agent drives in lockstep when `--batch` is not given:
    a built-in agent's registered default, a user class's `default_batch` attribute, else 1."""
    _load_builtins()
    if spec in _DEFAULT_BATCH:
        v = _DEFAULT_BATCH[spec]
        return int(v() if callable(v) else v)
    if spec.endswith(".py") or os.path.sep in spec:
        return int(getattr(_agent_class(spec), "default_batch", 1))
    raise _unknown(spec)


def builtin_agents() -> list[str]:
    _load_builtins()
    return sorted(_REGISTRY)


def _load_builtins() -> None:
    from eta_bench.agents import cruise, eta, expert  # noqa: F401


def load_agent(spec: str) -> Agent:
    """A built-in agent by name, or the agent class defined in a user's Python file."""
    _load_builtins()
    if spec in _REGISTRY:
        return _REGISTRY[spec]()
    if spec.endswith(".py") or os.path.sep in spec:
        return _from_file(spec)
    raise _unknown(spec)


def _unknown(spec: str) -> AgentError:
    return AgentError(f"unknown agent '{spec}' (built-in: {', '.join(builtin_agents())}; "
                      f"or give the path of a .py file defining an Agent class)")


def _agent_class(path: str) -> type:
    """The agent class a user's file defines (imported, not instantiated)."""
    if not os.path.isfile(path):
        raise AgentError(f"agent file not found: {path}")
    mod_name = "eta_bench_user_agent_" + os.path.splitext(os.path.basename(path))[0]
    spec = importlib.util.spec_from_file_location(mod_name, path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # a user's file may fail in any way: report it in one line
        raise AgentError(f"agent file {path} failed to import: {type(exc).__name__}: {exc}") from exc
    classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if c.__module__ == mod_name and callable(getattr(c, "act", None))
               and callable(getattr(c, "reset", None))]
    if not classes:
        raise AgentError(f"agent file {path} defines no agent class (a class with reset() and act())")
    if len(classes) > 1:
        named = [c for c in classes if getattr(c, "entry_point", False)]
        if len(named) != 1:
            raise AgentError(f"agent file {path} defines several agent classes "
                             f"({', '.join(c.__name__ for c in classes)}); mark one with entry_point = True")
        classes = named
    return classes[0]


def _from_file(path: str) -> Agent:
    cls = _agent_class(path)
    try:
        agent = cls()
    except Exception as exc:
        raise AgentError(f"agent {cls.__name__} in {path} couldn't be set up: {exc}") from exc
    if not getattr(agent, "name", None) or agent.name == "agent":
        agent.name = os.path.splitext(os.path.basename(path))[0]
    for attr, default in (("sensors", ("camera",)), ("privileged", False)):
        if not hasattr(agent, attr):
            setattr(agent, attr, default)
    return agent
