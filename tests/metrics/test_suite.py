"""Known-answer tests of the suite aggregates on hand-written result records."""
import math

import pytest

from eta_bench.metrics import tables as T
from eta_bench.metrics.suite import aggregate_seeds, suite_scores, traffic_signs_credit

COMPLETED = "Completed"
BLOCKED = "Failed - Agent got blocked"


def rec(route, stype, ds, rc=None, ip=None, status=COMPLETED, infractions=None, length=100.0,
        checkpoints=None, comfort=None, junction=None, latency=None):
    """One result record as in the results file (only the fields scoring reads)."""
    rc = (100.0 if status == COMPLETED else ds) if rc is None else rc
    ip = ds / rc if ip is None and rc else (ip or 0.0)
    infr = {k: [] for k in T.INFRACTION_KEYS}
    infr.update(infractions or {})
    return {
        "route_id": f"RouteScenario_{route}_rep0",
        "scenario_name": f"{stype}_1",
        "status": status,
        "infractions": infr,
        "scores": {"score_route": rc, "score_penalty": ip, "score_composed": ds},
        "meta": {"route_length": length, "duration_game": 10.0, "duration_system": 1.0},
        "eta_bench": {"route": str(route), "scenario_type": stype, "seed": 0,
                      "efficiency_checkpoints": checkpoints if checkpoints is not None else [],
                      "comfort_b2d": comfort, "comfort_physical": comfort,
                      "junction_progress": junction, "route_length": length,
                      "latency": {"mean_ms": latency, "mode": "off"}},
    }


def test_ds_over_the_suite_count_with_a_missing_route():
    # N = 4, three records: DS 100 (success), 50 (collision), 30 (failed); the fourth route is
    # missing and counts as 0 and a failure. DS = 180 / 4 = 45, SR = 1 / 4 = 25 %.
    # Sample std of [100, 50, 30, 0]: deviations 55, 5, -15, -45 -> 5300 / 3 -> 42.03.
    records = [
        rec(1, "Accident", 100.0),
        rec(2, "Accident", 50.0, infractions={"collisions_vehicle": ["hit"]}),
        rec(3, "HardBreakRoute", 30.0, status=BLOCKED),
    ]
    s = suite_scores(records, n_routes=4, route_ids=["1", "2", "3", "4"])
    assert s.driving_score == pytest.approx(45.0)
    assert s.success_rate == pytest.approx(25.0)
    assert (s.n_evaluated, s.n_missing, s.missing_routes) == (3, 1, ("4",))
    assert s.driving_score_std == pytest.approx(math.sqrt(5300 / 3))
    assert s.route_completion == pytest.approx((100 + 100 + 30) / 4)


def test_abilities_leave_missing_routes_out():
    # Overtaking: 2 evaluated Accident routes, 1 success -> 50 %; Emergency_Brake: 1 of 1.
    # The two missing routes are not in any denominator. Mean over the abilities present.
    records = [rec(1, "Accident", 100.0), rec(2, "Accident", 0.0, status=BLOCKED),
               rec(3, "HardBreakRoute", 100.0)]
    s = suite_scores(records, n_routes=5)
    assert s.abilities["Overtaking"] == 50.0
    assert s.abilities["Emergency_Brake"] == 100.0
    assert s.abilities["Merging"] is None
    assert s.ability_counts["Overtaking"] == [1, 2]
    assert s.abilities["mean"] == 75.0


def test_traffic_signs_credit_for_passing_the_junction():
    # T_Junction route, 100 m, first junction at 40 m: credit when RC / 100 > (40 + 8) / 100.
    passed = rec(1, "T_Junction", 60.0, rc=60.0, status=BLOCKED, junction=40.0)
    short = rec(2, "T_Junction", 45.0, rc=45.0, status=BLOCKED, junction=40.0)
    red = rec(3, "T_Junction", 42.0, rc=60.0, ip=0.7, status=BLOCKED, junction=40.0,
              infractions={"red_light": ["ran"]})
    unknown = rec(4, "T_Junction", 60.0, rc=60.0, status=BLOCKED, junction=None)
    assert [traffic_signs_credit(r) for r in (passed, short, red, unknown)] == \
        [True, False, False, False]
    s = suite_scores([passed, short, red, unknown], n_routes=4)
    assert s.ability_counts["Traffic_Signs"] == [1, 4]
    assert s.success_rate == 0.0  # credit is for the ability only


def test_traffic_signs_credit_does_not_spill_into_the_other_ability():
    # PedestrianCrossing counts for Emergency_Brake and Traffic_Signs; a failed route that
    # passed its junction is credited for Traffic_Signs only.
    r = rec(1, "PedestrianCrossing", 70.0, rc=70.0, status=BLOCKED, junction=20.0)
    s = suite_scores([r], n_routes=1)
    assert s.abilities["Traffic_Signs"] == 100.0
    assert s.abilities["Emergency_Brake"] == 0.0
    # Plain success per ability carries no credit: 0 % for both.
    assert s.ability_success["Traffic_Signs"] == 0.0 and s.ability_success["Emergency_Brake"] == 0.0
    assert s.ability_success["Merging"] is None  # no route of that ability


def test_efficiency_over_routes_with_checkpoints():
    # Route 1: mean(50, 150) = 100; route 2: none -> left out; route 3: 2000 dropped -> 60.
    records = [rec(1, "Accident", 100.0, checkpoints=[50.0, 150.0]),
               rec(2, "Accident", 100.0, checkpoints=[]),
               rec(3, "Accident", 100.0, checkpoints=[2000.0, 60.0])]
    s = suite_scores(records, n_routes=3)
    assert s.efficiency == pytest.approx(80.0)
    assert s.n_efficiency == 2


def test_comfort_mean_times_100_and_override():
    records = [rec(1, "Accident", 100.0, comfort=0.5), rec(2, "Accident", 100.0, comfort=1.0),
               rec(3, "Accident", 100.0, comfort=None)]
    assert suite_scores(records, n_routes=3).comfort == pytest.approx(75.0)
    s = suite_scores(records, n_routes=3, comfort={"3": 0.0})
    assert s.comfort == pytest.approx(50.0) and s.n_comfort == 3


def test_infractions_per_km():
    # 1000 m route at RC 50 -> 0.5 km; two vehicle collisions -> 4 per km.
    r = rec(1, "Accident", 18.0, rc=50.0, ip=0.36, status=BLOCKED, length=1000.0,
            infractions={"collisions_vehicle": ["a", "b"]})
    s = suite_scores([r], n_routes=1)
    assert s.km_driven == pytest.approx(0.5)
    assert s.infractions_per_km["collisions_vehicle"] == pytest.approx(4.0)


def test_bench2drive_record_without_our_fields():
    # Type from scenario_name, efficiency parsed from the strings, route from route_id.
    r = {"route_id": "RouteScenario_2273_rep0", "scenario_name": "HardBreakRoute_3",
         "status": COMPLETED,
         "infractions": {**{k: [] for k in T.INFRACTION_KEYS}, "min_speed_infractions": [
             "Average speed is 80.0% of the surrounding traffic's one",
             "Average speed is 100% of the surrounding traffic's one"]},
         "scores": {"score_route": 100.0, "score_penalty": 1.0, "score_composed": 100.0},
         "meta": {"route_length": 300.0}}
    s = suite_scores([r], n_routes=2)
    assert s.efficiency == pytest.approx(90.0)
    assert s.abilities["Emergency_Brake"] == 100.0
    assert s.driving_score == 50.0 and s.n_missing == 1


def test_latency_mean():
    records = [rec(1, "Accident", 100.0, latency=40.0), rec(2, "Accident", 100.0, latency=60.0)]
    s = suite_scores(records, n_routes=2)
    assert (s.latency_ms, s.latency_mode) == (50.0, "off")


def test_seeds_mean_and_std():
    # Two seeds, DS 40 and 60: mean 50, sample std sqrt(((-10)^2 + 10^2) / 1) = 14.142.
    a = suite_scores([rec(1, "Accident", 40.0, status=BLOCKED)], n_routes=1)
    b = suite_scores([rec(1, "Accident", 60.0, status=BLOCKED)], n_routes=1)
    agg = aggregate_seeds([a, b])
    assert agg["driving_score"]["mean"] == pytest.approx(50.0)
    assert agg["driving_score"]["std"] == pytest.approx(math.sqrt(200))
    assert agg["n_seeds"] == 2 and agg["abilities"]["Overtaking"]["mean"] == 0.0


def test_errors():
    with pytest.raises(ValueError, match="more than one record"):
        suite_scores([rec(1, "Accident", 1.0), rec(1, "Accident", 2.0)], n_routes=3)
    with pytest.raises(ValueError, match="routes"):
        suite_scores([rec(1, "Accident", 1.0), rec(2, "Accident", 2.0)], n_routes=1)


def test_every_suite_field_of_two_routes_by_hand():
    # Route 1: a success, RC 100, IP 1. Route 2: blocked at RC 60 with IP 0.5 (DS 30), 250 m of
    # route driven outside the lanes. Means over N = 2; sample stds: RC sqrt(20^2 + 20^2) = 28.28,
    # IP sqrt(0.25^2 + 0.25^2) = 0.3536, DS sqrt(35^2 + 35^2) = 49.50.
    good = rec(1, "Accident", 100.0, comfort=1.0, latency=40.0)
    bad = rec(2, "Accident", 30.0, rc=60.0, ip=0.5, status=BLOCKED, comfort=0.5, latency=20.0)
    bad["eta_bench"]["outside_route_m"] = 250.0
    s = suite_scores([good, bad], n_routes=2, comfort_mode="physical")
    assert (s.driving_score, s.route_completion, s.infraction_penalty) == (65.0, 80.0, 0.75)
    assert s.driving_score_std == pytest.approx(math.sqrt(2 * 35.0 ** 2))
    assert s.route_completion_std == pytest.approx(math.sqrt(800.0))
    assert s.infraction_penalty_std == pytest.approx(math.sqrt(0.125))
    assert (s.n_success, s.success_rate) == (1, 50.0)
    assert s.outside_route_km == pytest.approx(0.25)
    assert s.km_driven == pytest.approx(0.16)  # 100 m x 100 % + 100 m x 60 %
    assert (s.comfort_mode, s.comfort, s.n_comfort) == ("physical", 75.0, 2)
    assert (s.latency_ms, s.latency_mode) == (30.0, "off")
    assert (s.n_routes, s.n_evaluated, s.n_missing) == (2, 2, 0)


def test_latency_mode_is_mixed_when_routes_disagree_and_none_when_unreported():
    a, b = rec(1, "Accident", 100.0, latency=10.0), rec(2, "Accident", 100.0, latency=30.0)
    b["eta_bench"]["latency"]["mode"] = "async"
    assert suite_scores([a, b], n_routes=2).latency_mode == "mixed"
    for r in (a, b):
        del r["eta_bench"]["latency"]
    s = suite_scores([a, b], n_routes=2)
    assert (s.latency_ms, s.latency_mode) == (None, None)
