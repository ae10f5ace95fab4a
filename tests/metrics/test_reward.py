"""Known answers for the per-tick rewards of the Gymnasium envs, worked out by hand."""
from __future__ import annotations

import numpy as np
import pytest

from eta_bench.metrics.reward import ScoreSoFar, infraction_cost, score_so_far, tick_reward
from eta_bench.record import TRACE_FIELDS, EpisodeLog, Event, EventKind, Termination

# A 100 m route driven 10 m per tick; a vehicle collision at tick 2; outside the lanes at tick 3.
PROGRESS = [10.0, 20.0, 30.0, 40.0]
OFF = [0.0, 0.0, 0.0, 1.0]
CRASH = Event(tick=2, kind=EventKind.COLLISION_VEHICLE, x=30.0, y=0.0)


def _log_after(n: int) -> EpisodeLog:
    """The log of the first n ticks, as the env scores a run in progress."""
    tr = {k: np.zeros(n) for k in TRACE_FIELDS}
    tr["progress"], tr["off_route"] = np.array(PROGRESS[:n]), np.array(OFF[:n])
    return EpisodeLog(route_id="r", scenario_type="Accident", scenario_index=0, town="urban",
                      weather=0, seed=0, agent="gym", route_length=100.0,
                      termination=Termination.TICK_RUNTIME, trace=tr,
                      events=(CRASH,) if n > 2 else ())


def _rewards(name: str) -> list[float]:
    scores = [score_so_far(_log_after(n)) for n in range(5)]
    return [tick_reward(name, scores[t], scores[t + 1], (CRASH,) if t == 2 else (), OFF[t] > 0.5)
            for t in range(4)]


def test_scores_so_far_by_hand():
    # RC 10, 20, 30, 40; IP 1, 1, 0.6, then 0.6 x (1 - 10/40) = 0.45; DS = RC x IP.
    assert [score_so_far(_log_after(n)) for n in range(5)] == [
        ScoreSoFar(0.0, 0.0, 1.0), ScoreSoFar(10.0, 10.0, 1.0), ScoreSoFar(20.0, 20.0, 1.0),
        ScoreSoFar(18.0, 30.0, 0.6), ScoreSoFar(18.0, 40.0, 0.45)]


def test_driving_score_reward_sums_to_the_ds():
    r = _rewards("driving_score")
    assert r == pytest.approx([10.0, 10.0, -2.0, 0.0])
    assert sum(r) == pytest.approx(18.0)  # the DS of the four ticks


def test_progress_reward_sums_to_the_rc():
    assert _rewards("progress") == pytest.approx([10.0, 10.0, 10.0, 10.0])


def test_penalty_reward_charges_each_infraction_and_no_progress_off_the_lanes():
    # tick 2: 10 gained - 100 x (1 - 0.60); tick 3: the 10 m outside the lanes count nothing
    assert _rewards("penalty") == pytest.approx([10.0, 10.0, -30.0, 0.0])
    assert infraction_cost(Event(0, EventKind.COLLISION_PEDESTRIAN, 0.0, 0.0)) == pytest.approx(50.0)
    assert infraction_cost(Event(0, EventKind.MIN_SPEED, 0.0, 0.0)) == 0.0
    # Kinds without a penalty factor (the route just ends) cost nothing either.
    for kind in (EventKind.ROUTE_DEVIATION, EventKind.BLOCKED, EventKind.ROUTE_TIMEOUT):
        assert infraction_cost(Event(0, kind, 0.0, 0.0)) == 0.0


def test_unknown_reward_is_named():
    with pytest.raises(ValueError, match="reward must be one of driving_score, progress, penalty, got 'x'"):
        tick_reward("x", ScoreSoFar(0, 0, 1), ScoreSoFar(0, 0, 1), (), False)
