"""Declared scenario types: one frozen spec per Bench2Drive type, registered by name."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from eta_bench.metrics.tables import abilities_of
from eta_bench.sim.world import World

Builder = Callable[[dict, np.random.Generator], World]


class ScenarioError(ValueError):
    """A route or suite that cannot be built; the message names the culprit."""


@dataclass(frozen=True)
class Range:
    """The allowed values of one builder parameter: a closed interval or a set of choices."""

    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    default: object = None
    unit: str = ""
    doc: str = ""

    def check(self, value) -> bool:
        if self.choices:
            return value in self.choices
        try:
            v = float(value)
        except (TypeError, ValueError):
            return False
        return self.lo <= v <= self.hi

    def describe(self) -> str:
        if self.choices:
            return f"one of {list(self.choices)}"
        return f"in [{self.lo}, {self.hi}] {self.unit}".strip()

    def sample(self, rng: np.random.Generator):
        if self.choices:
            return self.choices[int(rng.integers(len(self.choices)))]
        if isinstance(self.default, int) and isinstance(self.lo, int) and isinstance(self.hi, int):
            return int(rng.integers(self.lo, self.hi + 1))
        return round(float(rng.uniform(self.lo, self.hi)), 3)


@dataclass(frozen=True)
class ScenarioType:
    name: str
    builder: Builder
    ranges: dict = field(default_factory=dict)  # param name -> Range
    towns: tuple[str, ...] = ("urban",)
    doc: str = ""

    @property
    def abilities(self) -> tuple[str, ...]:
        return abilities_of(self.name)

    @property
    def bench2drive(self) -> str:
        """What Bench2Drive's version of the type does: the docstring's `Bench2Drive:`
        paragraph ("" without one)."""
        return _paragraph(self.doc, "Bench2Drive:")

    @property
    def approximates(self) -> str:
        """What this builder does differently from Bench2Drive's, and why: the docstring's
        `Approximates:` paragraph ("" without one)."""
        return _paragraph(self.doc, "Approximates:")

    def defaults(self) -> dict:
        return {k: r.default for k, r in self.ranges.items()}

    def resolve(self, params: dict, where: str = "") -> dict:
        """Defaults filled in, each value checked against its range."""
        unknown = sorted(set(params) - set(self.ranges))
        if unknown:
            raise ScenarioError(f"{where}: unknown parameter '{unknown[0]}' for {self.name} "
                                f"(known: {', '.join(sorted(self.ranges)) or 'none'})")
        out = self.defaults()
        for k, v in params.items():
            if not self.ranges[k].check(v):
                raise ScenarioError(f"{where}: parameter '{k}' = {v!r} out of range for "
                                    f"{self.name}: must be {self.ranges[k].describe()}")
            out[k] = v
        return out

    def sample_params(self, rng: np.random.Generator) -> dict:
        return {k: r.sample(rng) for k, r in sorted(self.ranges.items())}


def _paragraph(doc: str, label: str) -> str:
    """The docstring paragraph that starts with `label`, without it, on one line."""
    for para in doc.split("\n\n"):
        text = " ".join(line.strip() for line in para.strip().splitlines())
        if text.startswith(label):
            return text[len(label):].strip()
    return ""


REGISTRY: dict[str, ScenarioType] = {}


def scenario(name: str, towns: tuple[str, ...] | None = None, **ranges: Range):
    """Register a builder under its Bench2Drive type name. Its town (road layout family) is
    named after its module unless given."""

    def deco(fn: Builder) -> Builder:
        if name in REGISTRY:
            raise ValueError(f"scenario type {name} registered twice")
        family = (fn.__module__.rsplit(".", 1)[-1],)
        REGISTRY[name] = ScenarioType(name, fn, dict(ranges), tuple(towns or family),
                                      (fn.__doc__ or "").strip())
        return fn

    return deco


def get(name: str, where: str = "") -> ScenarioType:
    _load()
    if name not in REGISTRY:
        raise ScenarioError(f"{where + ': ' if where else ''}unknown scenario type '{name}'")
    return REGISTRY[name]


def all_types() -> dict[str, ScenarioType]:
    _load()
    return dict(sorted(REGISTRY.items()))


def _load() -> None:
    # The builder modules register themselves on import; the list is explicit, not globbed.
    from eta_bench.scenarios.types import junction, highway, urban  # noqa: F401
