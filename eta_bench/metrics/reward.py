"""Per-tick rewards of the Gymnasium environments, from the route's scores so far."""
from __future__ import annotations

from dataclasses import dataclass

from eta_bench.metrics import tables as T
from eta_bench.metrics.route import driving_score, infraction_penalty, route_completion
from eta_bench.record import EpisodeLog, Event

# The rewards an env config can name (`config["reward"]`):
# - driving_score: change of DS so far per tick; an episode's return is its DS (0..100)
# - progress: change of RC so far per tick; the return is the route completion (0..100)
# - penalty: RC gained on the route's lanes minus a fixed cost per infraction (INFRACTION_COST)
REWARDS = ("driving_score", "progress", "penalty")


@dataclass(frozen=True)
class ScoreSoFar:
    """The route's scores over the ticks driven so far, as the metrics compute them."""

    driving_score: float  # DS, 0..100
    route_completion: float  # RC, 0..100
    infraction_penalty: float  # IP, 0..1


def score_so_far(log: EpisodeLog) -> ScoreSoFar:
    """The scores of a run in progress: the log so far, scored as if the route ended now."""
    return ScoreSoFar(driving_score(log), route_completion(log), infraction_penalty(log))


def infraction_cost(event: Event) -> float:
    """What an infraction costs in the `penalty` reward [DS points]: the share of a full
    route's DS its penalty factor takes (vehicle collision 0.60 -> 40); 0 for events without one."""
    return 100.0 * (1.0 - T.PENALTY.get(event.kind, 1.0))


def check_reward(name: str) -> str:
    if name not in REWARDS:
        raise ValueError(f"reward must be one of {', '.join(REWARDS)}, got {name!r}")
    return name


def tick_reward(name: str, before: ScoreSoFar, after: ScoreSoFar, events: tuple[Event, ...] | list,
                off_route: bool) -> float:
    """The reward of one tick: `before` and `after` are the scores so far around it, `events`
    the events it logged, `off_route` whether the ego ended it outside the route's lanes."""
    check_reward(name)
    if name == "driving_score":
        return after.driving_score - before.driving_score
    gained = after.route_completion - before.route_completion
    if name == "progress":
        return gained
    return (0.0 if off_route else gained) - sum(infraction_cost(e) for e in events)
