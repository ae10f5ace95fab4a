"""Every infraction factor alone, each kind on its own hand-built route record, against the
Bench2Drive values written out here (scoring.md), not read back from metrics.tables."""
import numpy as np
import pytest

from eta_bench.metrics import route
from eta_bench.metrics import tables as T
from eta_bench.record import TRACE_FIELDS, EpisodeLog, Event, EventKind, Termination
from eta_bench.results import make_record


def make_log(progress, *, off=None, termination=Termination.REACHED, events=()):
    """A straight run along x over a 100 m route; `progress` [m] per tick."""
    progress = np.asarray(progress, dtype=float)
    tr = {k: np.zeros(progress.size) for k in TRACE_FIELDS}
    tr.update(progress=progress, x=progress.copy(), speed=np.full(progress.size, 10.0),
              traffic_speed=np.full(progress.size, 10.0))
    if off is not None:
        tr["off_route"] = np.asarray(off, float)
    return EpisodeLog(route_id="7", scenario_type="Accident", scenario_index=0, town="straight",
                      weather=0, seed=0, agent="test", route_length=100.0,
                      termination=termination, trace=tr, events=tuple(events))


def ev(kind, tick=0, x=1.0, y=2.0):
    return Event(tick=tick, kind=kind, x=x, y=y)


# scoring.md's table, typed in by hand: a swapped or mistyped factor in tables.py fails here.
SPEC_FACTOR = {
    EventKind.COLLISION_PEDESTRIAN: 0.50,
    EventKind.COLLISION_VEHICLE: 0.60,
    EventKind.COLLISION_LAYOUT: 0.65,
    EventKind.RED_LIGHT: 0.70,
    EventKind.STOP_SIGN: 0.80,
    EventKind.SCENARIO_TIMEOUT: 0.70,
    EventKind.YIELD_EMERGENCY: 0.70,
}
REACHED = np.arange(1.0, 101.0)  # 1 m per tick over a 100 m route


@pytest.mark.parametrize("kind", list(SPEC_FACTOR), ids=lambda k: k.value)
def test_one_infraction_alone_gives_its_bench2drive_factor(kind):
    log = make_log(REACHED, events=[ev(kind, 10)])
    f = SPEC_FACTOR[kind]
    assert route.infraction_penalty(log) == f
    assert route.driving_score(log) == pytest.approx(100.0 * f)
    rec = make_record(log)
    assert rec["scores"] == {"score_route": 100.0, "score_penalty": f,
                             "score_composed": pytest.approx(100.0 * f)}
    # The event lands under its own key and nowhere else (min-speed strings aside).
    filled = {k for k, v in rec["infractions"].items() if v and k != "min_speed_infractions"}
    assert filled == {kind.value}
    assert len(rec["infractions"][kind.value]) == 1
    assert rec["status"] == "Completed" and not rec["eta_bench"]["success"]


@pytest.mark.parametrize("kind", list(SPEC_FACTOR), ids=lambda k: k.value)
def test_the_same_infraction_twice_multiplies(kind):
    log = make_log(REACHED, events=[ev(kind, 10), ev(kind, 60, x=60.0)])
    assert route.infraction_penalty(log) == pytest.approx(SPEC_FACTOR[kind] ** 2)


@pytest.mark.parametrize("kind", list(SPEC_FACTOR), ids=lambda k: k.value)
def test_a_failed_route_is_penalised_on_its_completion(kind):
    # 40 m of 100 m then blocked, one infraction: DS = 40 x factor.
    log = make_log(np.arange(1.0, 41.0), events=[ev(kind, 10)], termination=Termination.BLOCKED)
    assert route.route_completion(log) == 40.0
    assert route.driving_score(log) == pytest.approx(40.0 * SPEC_FACTOR[kind])


def test_min_speed_events_are_logged_without_a_penalty():
    log = make_log(REACHED, events=[ev(EventKind.MIN_SPEED, 3), ev(EventKind.MIN_SPEED, 9)])
    assert route.infraction_penalty(log) == 1.0
    s = route.score_route(log)
    assert s.success and s.driving_score == 100.0


@pytest.mark.parametrize("kind, term", [
    (EventKind.ROUTE_DEVIATION, Termination.ROUTE_DEVIATION),
    (EventKind.BLOCKED, Termination.BLOCKED),
    (EventKind.ROUTE_TIMEOUT, Termination.ROUTE_TIMEOUT),
])
def test_ending_events_end_the_route_but_carry_no_factor(kind, term):
    log = make_log(np.arange(1.0, 31.0), events=[ev(kind, 29, x=30.0, y=0.0)], termination=term)
    assert route.infraction_penalty(log) == 1.0
    assert route.driving_score(log) == 30.0
    infr = route.infractions(log)
    assert len(infr[kind.value]) == 1  # the event's string, not a second one from the end
    assert route.status(log) == T.FAILURE_STATUS[term]


def test_tick_runtime_carries_no_factor_and_no_string():
    log = make_log(np.arange(1.0, 31.0), termination=Termination.TICK_RUNTIME)
    assert route.infraction_penalty(log) == 1.0 and route.driving_score(log) == 30.0
    assert route.status(log) == "Failed - TickRuntime"
    assert all(not v for k, v in route.infractions(log).items() if k != "min_speed_infractions")


@pytest.mark.parametrize("n_off, factor", [(0, 1.0), (1, 0.99), (10, 0.9), (50, 0.5), (100, 0.0)])
def test_outside_route_lanes_factor_is_one_minus_the_share(n_off, factor):
    off = np.zeros(100)
    off[:n_off] = 1
    log = make_log(REACHED, off=off)
    assert route.infraction_penalty(log) == pytest.approx(factor)
    assert route.driving_score(log) == pytest.approx(100.0 * factor)
    strings = route.infractions(log)["outside_route_lanes"]
    assert len(strings) == (1 if n_off else 0)
    assert route.score_route(log).success == (n_off == 0)


def test_outside_route_lanes_is_applied_once_not_per_tick():
    # 20 separate off-lane ticks (20 % of the route): one factor 0.8, not 0.8 ** 20 or 0.99 ** 20.
    off = np.zeros(100)
    off[::5] = 1
    log = make_log(REACHED, off=off)
    assert route.infraction_penalty(log) == pytest.approx(0.8)


def test_all_factors_together_multiply_in_any_order():
    events = [ev(k, i) for i, k in enumerate(SPEC_FACTOR)]
    expected = 0.5 * 0.6 * 0.65 * 0.7 * 0.8 * 0.7 * 0.7
    assert route.infraction_penalty(make_log(REACHED, events=events)) == pytest.approx(expected)
    assert route.infraction_penalty(make_log(REACHED, events=events[::-1])) == pytest.approx(expected)


def test_the_table_has_exactly_the_spec_kinds():
    penalised = {k for k, v in T.PENALTY.items() if v != 1.0}
    assert penalised == set(SPEC_FACTOR)
    assert T.PENALTY.get(EventKind.MIN_SPEED, 1.0) == 1.0
