"""Known-answer tests of the per-route scores on tiny hand-built EpisodeLogs."""
import math

import numpy as np
import pytest

from eta_bench.metrics import route
from eta_bench.metrics import tables as T
from eta_bench.record import DT, TRACE_FIELDS, EpisodeLog, Event, EventKind, Termination


def make_log(progress, *, route_length=100.0, speed=10.0, traffic=20.0, off=None,
             termination=Termination.REACHED, events=(), x=None, junction=None):
    """A straight-line run along x; `progress` [m] per tick as the sim would store it."""
    progress = np.asarray(progress, dtype=float)
    n = progress.size
    tr = {k: np.zeros(n) for k in TRACE_FIELDS}
    tr["progress"] = progress
    tr["x"] = progress.copy() if x is None else np.asarray(x, float)
    tr["speed"] = np.broadcast_to(np.asarray(speed, float), (n,)).copy()
    tr["traffic_speed"] = np.broadcast_to(np.asarray(traffic, float), (n,)).copy()
    if off is not None:
        tr["off_route"] = np.asarray(off, float)
    return EpisodeLog(route_id="3", scenario_type="Accident", scenario_index=1, town="Town01",
                      weather=1, seed=0, agent="test", route_length=route_length,
                      termination=termination, trace=tr, events=tuple(events),
                      junction_progress=junction)


def ev(kind, tick=0, detail="", other_kind=None, other_id=None, x=1.0, y=2.0):
    return Event(tick=tick, kind=kind, x=x, y=y, detail=detail, other_kind=other_kind,
                 other_id=other_id)


# --- route completion -----------------------------------------------------------------------

def test_rc_is_progress_over_length():
    # 50 m passed of a 200 m route, timed out: RC = 100 * 50 / 200 = 25.
    log = make_log(np.linspace(0, 50, 60), route_length=200.0,
                   termination=Termination.ROUTE_TIMEOUT)
    assert route.route_completion(log) == 25.0


def test_rc_rounds_to_two_decimals_like_the_leaderboard():
    # 1 m of 3 m = 33.333... % -> 33.33
    log = make_log([0.0, 1.0], route_length=3.0, termination=Termination.BLOCKED)
    assert route.route_completion(log) == 33.33


def test_rc_is_100_when_reached_and_0_without_trace():
    # Reached 2 m short of the end (the sim's "RC > 99 and within 10 m" rule): RC = 100.
    assert route.route_completion(make_log(np.arange(99.0), route_length=100.0)) == 100.0
    empty = make_log([], termination=Termination.AGENT_SETUP_FAILED)
    assert route.route_completion(empty) == 0.0
    assert route.driving_score(empty) == 0.0
    assert route.status(empty) == "Failed - Agent couldn't be set up"


# --- infraction penalty ---------------------------------------------------------------------

def test_two_collisions_multiply():
    # vehicle 0.60 x layout 0.65 = 0.39; reached so RC = 100 and DS = 39.
    log = make_log(np.arange(1.0, 101.0), events=[ev(EventKind.COLLISION_VEHICLE, 10),
                                                  ev(EventKind.COLLISION_LAYOUT, 50)])
    assert route.infraction_penalty(log) == pytest.approx(0.6 * 0.65)
    assert route.driving_score(log) == pytest.approx(39.0)
    assert route.status(log) == "Completed"
    assert not route.is_success(route.score_route(log))


def test_every_penalty_factor_from_the_table():
    kinds = [EventKind.COLLISION_PEDESTRIAN, EventKind.RED_LIGHT, EventKind.STOP_SIGN,
             EventKind.SCENARIO_TIMEOUT, EventKind.YIELD_EMERGENCY]
    log = make_log(np.arange(1.0, 101.0), events=[ev(k) for k in kinds])
    # 0.5 x 0.7 x 0.8 x 0.7 x 0.7 = 0.13720
    assert route.infraction_penalty(log) == pytest.approx(0.1372)


def test_off_route_quarter_gives_factor_075():
    # 100 ticks, 1 m of route per tick; ticks 50..74 (25 m) outside the lanes: 25 %.
    off = np.zeros(100)
    off[50:75] = 1
    log = make_log(np.arange(1.0, 101.0), off=off)
    assert route.outside_route_pct(log) == pytest.approx(25.0)
    assert route.infraction_penalty(log) == pytest.approx(0.75)
    msg = route.infractions(log)["outside_route_lanes"]
    assert msg == ["Agent went outside its route lanes for about 25.0 meters "
                   "(25.0% of the completed route)"]
    assert float(msg[0].split(" ")[8]) == 25.0  # where the leaderboard parses the metres


def test_off_route_and_collision_combine():
    off = np.zeros(100)
    off[:25] = 1
    log = make_log(np.arange(1.0, 101.0), off=off, events=[ev(EventKind.COLLISION_VEHICLE)])
    assert route.infraction_penalty(log) == pytest.approx(0.6 * 0.75)


def test_off_route_counts_route_distance_not_own_path():
    # Ticks 0..49 pass 1 m each; ticks 50..99 the ego wanders off the lanes without advancing
    # along the route (progress stays 50): no completed-route distance is outside, so 0 %.
    progress = np.concatenate([np.arange(1.0, 51.0), np.full(50, 50.0)])
    off = np.r_[np.zeros(50), np.ones(50)]
    log = make_log(progress, off=off, termination=Termination.BLOCKED)
    assert route.outside_route_pct(log) == 0.0
    assert route.infractions(log)["outside_route_lanes"] == []


def test_outside_route_lanes_events_are_not_double_counted():
    off = np.zeros(100)
    off[:10] = 1
    log = make_log(np.arange(1.0, 101.0), off=off,
                   events=[ev(EventKind.OUTSIDE_ROUTE_LANES), ev(EventKind.MIN_SPEED)])
    assert route.infraction_penalty(log) == pytest.approx(0.9)
    assert len(route.infractions(log)["outside_route_lanes"]) == 1


# --- messages and status ----------------------------------------------------------------------

def test_event_detail_or_leaderboard_message():
    log = make_log(np.arange(1.0, 101.0), events=[
        ev(EventKind.COLLISION_VEHICLE, other_kind="vehicle", other_id=7, x=1.23456, y=-2.0),
        ev(EventKind.RED_LIGHT, detail="ran light 3"),
    ])
    infr = route.infractions(log)
    assert infr["collisions_vehicle"] == [
        "Agent collided against object with type=vehicle and id=7 at (x=1.235, y=-2.0, z=0.0)"]
    assert infr["red_light"] == ["ran light 3"]
    assert set(infr) == set(T.INFRACTION_KEYS)


def test_leaderboard_message_of_an_event_without_other_actor():
    # No detail, no other actor: type "unknown", id 0; both coordinates rounded to 3 decimals.
    log = make_log(np.arange(1.0, 101.0), events=[
        ev(EventKind.COLLISION_LAYOUT, x=-3.21049, y=2.12345),
        ev(EventKind.STOP_SIGN, x=4.0, y=5.55555)])
    infr = route.infractions(log)
    assert infr["collisions_layout"] == [
        "Agent collided against object with type=unknown and id=0 at (x=-3.21, y=2.123, z=0.0)"]
    assert infr["stop_infraction"] == ["Agent ran a stop with id=0 at (x=4.0, y=5.556, z=0.0)"]


@pytest.mark.parametrize("term, expected", [
    (Termination.ROUTE_DEVIATION, "Failed - Agent deviated from the route"),
    (Termination.BLOCKED, "Failed - Agent got blocked"),
    (Termination.ROUTE_TIMEOUT, "Failed - Agent timed out"),
    (Termination.TICK_RUNTIME, "Failed - TickRuntime"),
    (Termination.AGENT_CRASHED, "Failed - Agent crashed"),
    (Termination.SIMULATION_CRASHED, "Failed - Simulation crashed"),
    (Termination.AGENT_SETUP_FAILED, "Failed - Agent couldn't be set up"),
])
def test_failure_status(term, expected):
    log = make_log(np.arange(1.0, 51.0), termination=term)
    assert route.status(log) == expected
    assert not route.is_success(route.score_route(log))


def test_ending_infractions_are_filled_from_the_termination():
    dev = route.infractions(make_log(np.arange(1.0, 51.0), termination=Termination.ROUTE_DEVIATION))
    assert dev["route_dev"] == ["Agent deviated from the route at (x=50.0, y=0.0, z=0.0)"]
    blk = route.infractions(make_log(np.arange(1.0, 51.0), termination=Termination.BLOCKED))
    assert blk["vehicle_blocked"] == ["Agent got blocked at (x=50.0, y=0.0, z=0.0)"]
    tmo = route.infractions(make_log(np.arange(1.0, 51.0), termination=Termination.ROUTE_TIMEOUT))
    assert tmo["route_timeout"] == ["Route timeout."]


def test_completed_with_only_min_speed_strings_is_a_success():
    log = make_log(np.arange(1.0, 101.0))
    s = route.score_route(log)
    assert s.status == "Completed"  # the efficiency strings are infractions too
    assert s.infractions["min_speed_infractions"]
    assert s.success and route.is_success({"status": s.status, "infractions": s.infractions})


def test_perfect_needs_no_string_at_all():
    # Reached (termination) but progress only 5 m of 100 m: no checkpoint fired (5 <= 100/20)
    # and 5 % <= 95 % adds no last one, so there is no string at all: Perfect. (Artificial:
    # a real reached route passes 95 %, so it always carries efficiency strings.)
    log = make_log(np.linspace(0, 5, 10))
    assert route.status(log) == "Perfect"


# --- efficiency -----------------------------------------------------------------------------

def test_half_traffic_speed_is_50_percent():
    # 1 m per tick on a 200 m route: checkpoint distance 10 m, a checkpoint fires when
    # progress - last > 10, i.e. at 11, 22, ..., 198 (18) plus the last one at 200 m: 19.
    log = make_log(np.arange(1.0, 201.0), route_length=200.0, speed=5.0, traffic=10.0)
    cps = route.efficiency_checkpoints(log)
    assert cps == [50.0] * 19
    assert route.efficiency_value(cps) == 50.0
    assert route.score_route(log).efficiency == 50.0


def test_no_last_checkpoint_before_95_percent():
    # Stops at 150 of 200 m: fires at 11, 22, ..., 143 (13), 150/200 = 0.75 adds none.
    log = make_log(np.arange(1.0, 151.0), route_length=200.0,
                   termination=Termination.ROUTE_TIMEOUT)
    assert len(route.efficiency_checkpoints(log)) == 13


def test_checkpoint_tick_belongs_to_the_next_segment():
    # 200 m route, progress t + 1 at tick t: the first checkpoint fires at tick 10
    # (progress 11 > 10) before that tick's speeds are added, so it averages ticks 0..9
    # (ego 5, traffic 10) -> 50 %; from tick 10 on the ego matches traffic -> 100 %.
    speed = np.r_[np.full(10, 5.0), np.full(190, 10.0)]
    log = make_log(np.arange(1.0, 201.0), route_length=200.0, speed=speed, traffic=10.0)
    cps = route.efficiency_checkpoints(log)
    assert cps[0] == 50.0 and set(cps[1:]) == {100.0}


def test_ticks_without_traffic_are_ignored():
    # Traffic only on even ticks, where ego 5 vs traffic 10; on odd ticks the ego does 50 m/s
    # but there is no traffic, so those ticks do not count: 50 % everywhere.
    speed = np.tile([5.0, 50.0], 50)
    traffic = np.tile([10.0, np.nan], 50)
    log = make_log(np.arange(1.0, 101.0), speed=speed, traffic=traffic)
    assert set(route.efficiency_checkpoints(log)) == {50.0}


def test_no_traffic_gives_leaderboards_integer_100():
    log = make_log(np.arange(1.0, 101.0), traffic=np.nan)
    cps = route.efficiency_checkpoints(log)
    assert cps and all(v == 100 and isinstance(v, int) for v in cps)
    assert route.min_speed_strings(cps)[0] == \
        "Average speed is 100% of the surrounding traffic's one"


def test_min_speed_string_is_bench2drives():
    assert route.min_speed_strings([50.0, 123.45]) == [
        "Average speed is 50.0% of the surrounding traffic's one",
        "Average speed is 123.45% of the surrounding traffic's one",
    ]


def test_efficiency_value_drops_values_above_1000():
    assert route.efficiency_value([50.0, 2000.0, 70.0]) == 60.0
    assert route.efficiency_value([5000.0]) is None
    assert route.efficiency_value([]) is None


# --- bundle ---------------------------------------------------------------------------------

def test_score_route_bundles_everything():
    log = make_log(np.arange(1.0, 201.0), route_length=200.0, speed=5.0, traffic=10.0,
                   events=[ev(EventKind.COLLISION_VEHICLE)], junction=40.0)
    s = route.score_route(log, comfort_mode="physical")
    assert (s.route_completion, s.infraction_penalty, s.driving_score) == (100.0, 0.6, 60.0)
    assert s.km_driven == pytest.approx(0.2)  # 200 m x 100 % / 1000
    assert s.num_infractions == 1 + 19  # the collision and 19 efficiency strings
    assert s.comfort_mode == "physical" and s.comfort == s.comfort_physical == 1.0
    assert s.junction_progress == 40.0 and not s.success
    with pytest.raises(ValueError):
        route.score_route(log, comfort_mode="nope")
    assert math.isclose(s.efficiency, 50.0)


def test_efficiency_value_keeps_exactly_1000():
    assert route.efficiency_value([1000.0, 500.0]) == 750.0
    assert route.efficiency_value([1000.01, 500.0]) == 500.0


def test_score_route_copies_the_log_and_reports_both_comforts():
    # A 3 m route, 1 m of it driven, 0.5 m of that outside the lanes, a vehicle collision:
    # RC 33.33, IP 0.6 x (1 - 0.5) = 0.3, DS 9.999 (rounded to 6 decimals, not to an integer).
    # A steady 0.02 rad/s yaw rate: comfortable in physical units, not in Bench2Drive's deg/s.
    log = make_log([0.5, 1.0], route_length=3.0, off=[0.0, 1.0], termination=Termination.BLOCKED,
                   events=[ev(EventKind.COLLISION_VEHICLE)])
    log.trace["yaw_rate"][:] = 0.02
    assert math.isnan(route.comfort(log, mode="b2d"))  # 2 samples: too short to filter
    s = route.score_route(log, comfort_mode="physical")
    assert (s.route_id, s.scenario_type, s.seed, s.agent) == ("3", "Accident", 0, "test")
    assert (s.route_completion, s.infraction_penalty, s.driving_score) == (33.33, 0.3, 9.999)
    assert (s.outside_route_m, s.outside_route_pct) == (0.5, 50.0)
    assert s.route_length == 3.0 and isinstance(s.route_length, float)
    assert s.comfort_b2d is None and s.comfort_physical is None and s.comfort is None
    long = make_log(np.arange(1.0, 41.0), route_length=100.0, termination=Termination.BLOCKED)
    long.trace["yaw_rate"][:] = 0.02
    t = route.score_route(long, comfort_mode="physical")
    assert (t.comfort_b2d, t.comfort_physical, t.comfort) == (0.0, 1.0, 1.0)
    assert route.score_route(long).comfort == 0.0
    with pytest.raises(ValueError, match=r"comfort_mode must be one of \('b2d', 'physical'\), not 'nope'"):
        route.score_route(long, comfort_mode="nope")


def test_a_route_not_started_scores_0_not_1():
    s = route.score_route(make_log([0.0, 0.0, 0.0], termination=Termination.BLOCKED))
    assert (s.route_completion, s.driving_score) == (0.0, 0.0)


def test_trace_derived_events_are_skipped_not_the_ones_after_them():
    log = make_log(np.arange(1.0, 101.0), events=[
        ev(EventKind.MIN_SPEED), ev(EventKind.OUTSIDE_ROUTE_LANES), ev(EventKind.COLLISION_VEHICLE),
        ev(EventKind.ROUTE_TIMEOUT), ev(EventKind.RED_LIGHT, detail="ran light 1")])
    infr = route.infractions(log)
    assert len(infr["collisions_vehicle"]) == 1 and infr["red_light"] == ["ran light 1"]


def test_outside_lanes_message_rounds_metres_to_3_and_the_share_to_2_decimals():
    # 0.1237 m of a 3 m route passed outside the lanes: 0.124 m, 4.1233 % -> 4.12 %.
    log = make_log([0.1237, 3.0], route_length=3.0, off=[1.0, 0.0])
    assert route.infractions(log)["outside_route_lanes"] == [
        "Agent went outside its route lanes for about 0.124 meters (4.12% of the completed route)"]


def test_a_route_timeout_event_gives_the_string_whatever_the_termination():
    log = make_log([1.0, 2.0], termination=Termination.TICK_RUNTIME,
                   events=[ev(EventKind.ROUTE_TIMEOUT)])
    assert route.infractions(log)["route_timeout"] == ["Route timeout."]
    assert route.infractions(make_log([1.0, 2.0], termination=Termination.TICK_RUNTIME))[
        "route_timeout"] == []


def test_an_ending_string_is_at_the_last_position():
    log = make_log([1.0, 2.0, 3.0], x=[1.0, 2.0, 3.5], termination=Termination.ROUTE_DEVIATION)
    log.trace["y"][:] = [0.0, 1.0, -2.25]
    assert route.infractions(log)["route_dev"] == [
        "Agent deviated from the route at (x=3.5, y=-2.25, z=0.0)"]


def test_one_infraction_string_makes_a_reached_route_completed():
    assert route._status(Termination.REACHED, 1) == T.STATUS_COMPLETED
    assert route._status(Termination.REACHED, 0) == T.STATUS_PERFECT


def test_without_a_trace_the_ending_string_is_at_the_origin():
    log = EpisodeLog(route_id="3", scenario_type="Accident", scenario_index=1, town="Town01",
                     weather=1, seed=0, agent="test", route_length=100.0,
                     termination=Termination.BLOCKED, trace={}, events=())
    assert route.infractions(log)["vehicle_blocked"] == ["Agent got blocked at (x=0.0, y=0.0, z=0.0)"]


def test_checkpoint_values_round_to_2_decimals():
    # The ego at a third of the traffic's speed: 33.33 %, not 33 or 33.333.
    cps = route.efficiency_checkpoints(make_log(np.arange(1.0, 101.0), speed=5.0, traffic=15.0))
    assert cps and all(v == 33.33 for v in cps)


def test_standing_traffic_gives_the_integer_100_not_a_division_by_zero():
    cps = route.efficiency_checkpoints(make_log(np.arange(1.0, 101.0), traffic=0.0))
    assert cps and all(v == 100 for v in cps)


def test_the_last_checkpoint_needs_the_final_progress_over_95_percent():
    # Final progress 96 % after 95 %: a last checkpoint; ending at exactly 95 %: none.
    def n_final(progress):
        log = make_log(progress, termination=Termination.BLOCKED)
        return len(route.efficiency_checkpoints(log))
    assert n_final([50.0, 95.0, 96.0]) == n_final([50.0, 95.0]) + 1
    assert n_final([50.0, 90.0, 95.0]) == n_final([50.0, 90.0])


def test_short_and_empty_routes():
    # A 1 m route is scored like any other; a 0 m one gives RC 0 and no checkpoints.
    one = make_log([0.5, 0.97], route_length=1.0, termination=Termination.BLOCKED)
    assert route.route_completion(one) == 97.0
    assert route.efficiency_checkpoints(one) == [100, 50.0, 50.0]
    empty = make_log([0.5, 0.97], route_length=0.0, termination=Termination.BLOCKED)
    assert route.route_completion(empty) == 0.0 and route.efficiency_checkpoints(empty) == []
