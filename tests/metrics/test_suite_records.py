"""Known answers of the record readers behind the suite aggregates, on ours and on Bench2Drive's
own records (which lack our `eta_bench` block), and the Traffic_Signs credit at its edge."""
import math

import pytest

from eta_bench.metrics import suite as S
from eta_bench.metrics import tables as T


def b2d(route_id="RouteScenario_2273_rep1", name="HardBreakRoute_3", rc=100.0, infractions=None,
        meta_length=300.0, **top):
    """A Bench2Drive result record: no eta_bench block."""
    infr = {k: [] for k in T.INFRACTION_KEYS}
    infr.update(infractions or {})
    return {"route_id": route_id, "scenario_name": name, "status": "Completed", "infractions": infr,
            "scores": {"score_route": rc, "score_penalty": 1.0, "score_composed": rc},
            "meta": {"route_length": meta_length}, **top}


@pytest.mark.parametrize("rid, want", [
    ("RouteScenario_0046_rep2", ("0046", 2)), ("RouteScenario_a_b_rep0", ("a_b", 0)),
    ("RouteScenario_0046_rep", ("RouteScenario_0046_rep", 0)), ("0046", ("0046", 0)),
    ("xRouteScenario_1_rep1", ("xRouteScenario_1_rep1", 0)), ("RouteScenario_1_rep12", ("1", 12)),
])
def test_parse_route_id(rid, want):
    assert S.parse_route_id(rid) == want


def test_record_route_from_ours_or_from_the_route_id():
    assert S.record_route(b2d()) == "2273"
    assert S.record_route({**b2d(), "eta_bench": {"route": "17"}}) == "17"


@pytest.mark.parametrize("name, want", [
    ("HardBreakRoute_3", "HardBreakRoute"), ("MergerIntoSlowTrafficV2_12", "MergerIntoSlowTrafficV2"),
    ("T_Junction_4", "T_Junction"), ("T_Junction", "T_Junction"), ("Accident", "Accident"),
    ("_3", "_3"), ("", ""), (None, ""),
])
def test_scenario_type_from_the_scenario_name(name, want):
    assert S.record_scenario_type(b2d(name=name)) == want


def test_scenario_type_stored_wins_over_the_name():
    r = {**b2d(name=None), "eta_bench": {"scenario_type": "ParkingCutIn"}}
    assert S.record_scenario_type(r) == "ParkingCutIn"
    assert S.suite_scores([r], n_routes=1).ability_counts["Emergency_Brake"] == [1, 1]
    assert S.suite_scores([b2d(name=None)], n_routes=1).ability_counts["Emergency_Brake"] == [0, 0]


def test_checkpoints_ours_or_parsed_from_the_strings():
    strings = ["Average speed is 80.5% of the surrounding traffic's one",
               "Average speed is 100% of the surrounding traffic's one", "no number here"]
    assert S.record_checkpoints(b2d(infractions={"min_speed_infractions": strings})) == [80.5, 100.0]
    r = b2d()
    del r["infractions"]["min_speed_infractions"]
    assert S.record_checkpoints(r) == []
    del r["infractions"]
    assert S.record_checkpoints(r) == []
    assert S.record_checkpoints({**b2d(), "eta_bench": {"efficiency_checkpoints": [1, 2.5]}}) == [1.0, 2.5]
    assert S.record_checkpoints({**b2d(infractions={"min_speed_infractions": strings}),
                                 "eta_bench": {"efficiency_checkpoints": []}}) == []


def test_route_length_ours_then_top_level_then_meta():
    assert S.record_route_length({**b2d(meta_length=456.0), "eta_bench": {"route_length": 123.0}}) == 123.0
    assert S.record_route_length(b2d(meta_length=456.0, route_length=77.0)) == 77.0
    assert S.record_route_length(b2d(meta_length=456.0)) == 456.0
    r = b2d()
    del r["meta"]
    assert S.record_route_length(r) == 0.0


def test_comfort_reader():
    assert S.record_comfort({"eta_bench": {"comfort_b2d": 0.25}}, "b2d") == 0.25
    assert S.record_comfort({"eta_bench": {"comfort_b2d": 0.25}}, "physical") is None
    assert S.record_comfort({"eta_bench": {"comfort_b2d": math.nan}}, "b2d") is None


def test_outside_route_metres_stored_or_parsed():
    msg = T.OUTSIDE_LANES_MESSAGE.format(meters=12.5, pct=10.0)
    assert S.record_outside_route_m(b2d(infractions={"outside_route_lanes": [msg]})) == 12.5
    assert S.record_outside_route_m(b2d()) == 0.0
    assert S.record_outside_route_m({**b2d(), "eta_bench": {"outside_route_m": 3.0}}) == 3.0
    r = b2d()
    del r["infractions"]["outside_route_lanes"]
    assert S.record_outside_route_m(r) == 0.0
    del r["infractions"]
    assert S.record_outside_route_m(r) == 0.0


# --- Traffic_Signs credit: RC strictly past (first junction + 8 m) / length --------------------

def _ts(rc, junction=40.0, length=100.0, infractions=None, where="eta"):
    r = b2d(name="T_Junction_1", rc=rc, infractions=infractions, meta_length=length)
    if where == "eta":
        r["eta_bench"] = {"junction_progress": junction, "route_length": length}
    else:
        r["junction_progress"] = junction
    return r


@pytest.mark.parametrize("where", ["eta", "top"])
def test_traffic_signs_credit_edge(where):
    # (40 + 8) / 100 = 48 %: RC 48 is not past it, 48.01 is.
    assert not S.traffic_signs_credit(_ts(48.0, where=where))
    assert S.traffic_signs_credit(_ts(48.01, where=where))
    # RC 99 with the junction at 90 m of 100: (90 + 8) / 100 = 98 % -> credit; at 92 m -> none.
    assert S.traffic_signs_credit(_ts(99.0, junction=90.0, where=where))
    assert not S.traffic_signs_credit(_ts(99.0, junction=92.0, where=where))


def test_traffic_signs_credit_needs_no_light_or_stop_infraction_and_a_junction():
    assert not S.traffic_signs_credit(_ts(90.0, infractions={"red_light": ["x"]}))
    assert not S.traffic_signs_credit(_ts(90.0, infractions={"stop_infraction": ["x"]}))
    assert S.traffic_signs_credit(_ts(90.0, infractions={"collisions_vehicle": ["x"]}))
    assert not S.traffic_signs_credit(_ts(90.0, junction=None))
    assert not S.traffic_signs_credit(_ts(90.0, length=0.0))
    r = _ts(90.0)
    del r["infractions"]
    assert S.traffic_signs_credit(r)


# --- the small aggregates -----------------------------------------------------------------------

def test_mean_std():
    assert S.mean_std([]) == {"mean": None, "std": None, "n": 0}
    assert S.mean_std([None, None]) == {"mean": None, "std": None, "n": 0}
    assert S.mean_std([5.0, None]) == {"mean": 5.0, "std": 0.0, "n": 1}
    got = S.mean_std([1.0, 2.0, 6.0])
    assert got["mean"] == 3.0 and got["std"] == pytest.approx(math.sqrt(7.0)) and got["n"] == 3


def test_aggregate_seeds_lists_missing_records_per_seed():
    a = S.suite_scores([b2d()], n_routes=2)
    b = S.suite_scores([b2d(), b2d(route_id="RouteScenario_9_rep1")], n_routes=2)
    agg = S.aggregate_seeds([a, b])
    assert agg["n_missing"] == [1, 0] and agg["n_seeds"] == 2
    assert agg["driving_score"] == {"mean": 75.0, "std": pytest.approx(math.sqrt(1250.0)), "n": 2}
    assert agg["abilities"]["Emergency_Brake"]["mean"] == 100.0
    assert agg["abilities"]["Give_Way"] == {"mean": None, "std": None, "n": 0}


def test_suite_score_to_dict():
    s = S.suite_scores([b2d()], n_routes=3, route_ids=["2273", "5", "4"])
    d = s.to_dict()
    assert d["missing_routes"] == ["4", "5"] and isinstance(d["missing_routes"], list)
    assert d["n_missing"] == 2 and d["driving_score"] == pytest.approx(100.0 / 3)
    assert set(d) == {f.name for f in S.SuiteScore.__dataclass_fields__.values()}


# --- the suite aggregate's other fields -------------------------------------------------------

def test_ability_success_counts_each_route_once_and_credits_no_junction():
    # Three Accident routes (Overtaking), two successes -> 66.67 %; one HardBreakRoute failure
    # (Emergency_Brake) -> 0 %. A T_Junction route past its junction but blocked: Traffic_Signs
    # credit for the ability, but not a success.
    ok = [b2d(route_id=f"RouteScenario_{i}_rep0", name="Accident_1") for i in (1, 2)]
    bad = b2d(route_id="RouteScenario_3_rep0", name="Accident_1", rc=40.0)
    bad["status"] = "Failed - Agent got blocked"
    brake = b2d(route_id="RouteScenario_4_rep0", name="HardBreakRoute_1", rc=50.0)
    brake["status"] = "Failed - Agent got blocked"
    ts = _ts(60.0)
    ts["status"] = "Failed - Agent got blocked"
    s = S.suite_scores([*ok, bad, brake, ts], n_routes=6)
    assert s.ability_success["Overtaking"] == pytest.approx(200.0 / 3)
    assert s.ability_success["Emergency_Brake"] == 0.0
    assert s.ability_success["Traffic_Signs"] == 0.0 and s.abilities["Traffic_Signs"] == 100.0
    assert s.ability_success["Merging"] is None
    assert s.n_routes == 6 and s.n_evaluated == 5


def test_large_encoder_throughput_is_the_mean_over_routes_that_report_it():
    def fps(i, v):
        r = b2d(route_id=f"RouteScenario_{i}_rep0")
        r["eta_bench"] = {"latency": {"mean_ms": 10.0, "mode": "async",
                                      **({} if v is None else {"large_encoder_frames_per_s": v})}}
        return r
    s = S.suite_scores([fps(1, 4.0), fps(2, 8), fps(3, None)], n_routes=3)
    assert s.large_fps == 6.0 and isinstance(s.large_fps, float)
    assert S.suite_scores([fps(1, None)], n_routes=1).large_fps is None
    assert S.suite_scores([b2d()], n_routes=1).large_fps is None


def test_outside_lanes_has_no_per_km_rate():
    s = S.suite_scores([b2d()], n_routes=1)
    assert "outside_route_lanes" not in s.infractions_per_km
    assert set(s.infractions_per_km) == set(T.INFRACTION_KEYS) - {"outside_route_lanes"}


def test_bad_suite_arguments_are_named():
    with pytest.raises(ValueError, match="comfort_mode must be one of .* not 'x'"):
        S.suite_scores([b2d()], n_routes=1, comfort_mode="x")
    with pytest.raises(ValueError, match="0 records but the suite has 0 routes"):
        S.suite_scores([], n_routes=0)
    # The duplicate message names at most five routes.
    dup = [b2d(route_id=f"RouteScenario_{i}_rep{k}") for i in range(6) for k in (0, 1)]
    with pytest.raises(ValueError, match=r"route\(s\) \['0', '1', '2', '3', '4'\]:"):
        S.suite_scores(dup, n_routes=20)
